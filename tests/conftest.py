"""Shared test paths and helpers.

The case study's problems have one source, ``examples/`` (shipped as ``planner/examples``). The copies under
the names the tests use, ``tests/fixtures/case_study_*_agents_{cat,nocat}.json``, and the one the viewer
serves, ``service/static/case_study_3_agents_cat.json``, are byte-for-byte copies that
``tests/test_layout.py`` checks against :data:`CASE_STUDY_SOURCES`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures"
EXAMPLES = ROOT / "examples"
CASE_STUDY_SOURCES: dict[Path, Path] = {
    FIXTURES / "case_study_3_agents_cat.json": EXAMPLES / "case_study_3_agents.json",
    FIXTURES / "case_study_3_agents_nocat.json": EXAMPLES / "case_study_3_agents_nocat.json",
    FIXTURES / "case_study_5_agents_cat.json": EXAMPLES / "case_study_5_agents.json",
    FIXTURES / "case_study_5_agents_nocat.json": EXAMPLES / "case_study_5_agents_nocat.json",
    ROOT / "service" / "static" / "case_study_3_agents_cat.json": EXAMPLES / "case_study_3_agents.json",
}
"""Every copy of a case-study problem and the file in ``examples/`` it copies."""
EXPECTED: dict[str, dict[str, Any]] = json.loads((FIXTURES / "case_study_expected.json").read_text())


def fixture(name: str) -> dict[str, Any]:
    """A fresh copy of one case-study problem as a dict."""
    data: dict[str, Any] = json.loads((FIXTURES / name).read_text())
    return data
