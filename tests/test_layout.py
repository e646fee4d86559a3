"""Project-wide rules: planner/ is free of web and database code; case-study copies equal their source.

The rules for service/'s layers are in ``tests/test_service_layers.py``.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import catplan_client
from service.runtime import remote_cli
from tests.conftest import CASE_STUDY_SOURCES, FIXTURES, ROOT

FORBIDDEN = ("fastapi", "sqlmodel", "sqlalchemy", "starlette", "uvicorn", "service", "psycopg", "httpx")


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found


@pytest.mark.parametrize(
    "path", sorted((ROOT / "planner").rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT))
)
def test_planner_imports_no_web_or_database_code(path: Path) -> None:
    bad = imported_modules(path) & set(FORBIDDEN)
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_import_rule_detects_a_violation(tmp_path: Path) -> None:
    sample = tmp_path / "x.py"
    sample.write_text("import os\nfrom fastapi import FastAPI\ndef f():\n    import sqlmodel\n")
    assert imported_modules(sample) & set(FORBIDDEN) == {"fastapi", "sqlmodel"}


def test_no_print_in_library_code() -> None:
    offenders = []
    for package in ("planner", "service", "catplan_client"):
        for path in (ROOT / package).rglob("*.py"):
            if path.name in ("cli.py", "remote_cli.py", "keys_cli.py"):  # the command lines own the terminal
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders


@pytest.mark.parametrize("copy", sorted(CASE_STUDY_SOURCES), ids=lambda p: str(p.relative_to(ROOT)))
def test_case_study_copies_equal_their_source_in_examples(copy: Path) -> None:
    source = CASE_STUDY_SOURCES[copy]
    assert copy.read_bytes() == source.read_bytes(), f"copy {source.relative_to(ROOT)} over it again"


def test_every_case_study_fixture_has_a_source() -> None:
    assert set(FIXTURES.glob("case_study_*_agents_*.json")) <= set(CASE_STUDY_SOURCES)


@pytest.mark.processes
def test_the_command_line_starts_without_the_database_layer() -> None:
    """Every ``catplan`` command builds the whole parser; building it loads no SQLAlchemy, Alembic or web
    framework (they took most of a second of each ``catplan validate`` when the keys command imported
    them at its top), nor the HTTP client the remote commands use when they run. Checked in a fresh
    interpreter, whose ``sys.modules`` nothing else has filled."""
    script = (
        "import sys\n"
        "from planner import cli\n"
        "from service.runtime.cli import add_service_commands\n"
        "cli.build_parser(add_service_commands)\n"
        "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    loaded = set(done.stdout.split())
    assert "planner" in loaded and "argparse" in loaded, done.stdout
    heavy = {"sqlalchemy", "alembic", "sqlmodel", "fastapi", "uvicorn", "psycopg", "httpx", "catplan_client"}
    assert not loaded & heavy, sorted(loaded & heavy)


def test_the_remote_commands_default_server_is_the_client_s() -> None:
    """The remote commands spell out the client's default server (so that their parser needs no client)."""
    assert remote_cli.DEFAULT_SERVER == catplan_client.DEFAULT_SERVER
