"""Project-wide rules: planner/ is free of web and database code; fixtures copies are faithful."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import FIXTURES, ROOT, SHARED_FIXTURES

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
    for package in ("planner", "service"):
        for path in (ROOT / package).rglob("*.py"):
            if path.name == "cli.py":
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders


@pytest.mark.skipif(not SHARED_FIXTURES.is_dir(), reason="../shared/fixtures is not beside this clone")
def test_fixture_copies_match_shared() -> None:
    for original in SHARED_FIXTURES.glob("*.json"):
        assert (FIXTURES / original.name).read_bytes() == original.read_bytes(), original.name
