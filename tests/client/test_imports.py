"""Fleet software imports ``catplan_client`` without the server: no web framework, database or solver."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT

SERVER_ONLY = ("fastapi", "starlette", "uvicorn", "sqlalchemy", "sqlmodel", "alembic", "ortools", "psycopg")


@pytest.mark.processes
def test_importing_the_client_loads_no_server_code() -> None:
    code = (
        "import json, sys, catplan_client; print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True, timeout=60
    )
    loaded = set(json.loads(done.stdout))
    assert "httpx" in loaded and "pydantic" in loaded
    assert not loaded & set(SERVER_ONLY), sorted(loaded & set(SERVER_ONLY))
