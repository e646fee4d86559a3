"""The committed openapi.json is exactly what the app serves (regenerate with `make openapi`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from service.http.app import openapi_document
from tests.conftest import ROOT


def test_committed_openapi_json_equals_the_served_document() -> None:
    committed = json.loads((ROOT / "openapi.json").read_text())
    assert committed == openapi_document(), "openapi.json is stale: run `make openapi` and commit it"


@pytest.mark.processes
def test_catplan_openapi_prints_the_same_document() -> None:
    catplan = Path(sys.executable).parent / "catplan"
    done = subprocess.run([str(catplan), "openapi"], capture_output=True, text=True, check=True, timeout=60)
    assert json.loads(done.stdout) == json.loads((ROOT / "openapi.json").read_text())
