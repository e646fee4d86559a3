"""Shared test paths and helpers.

The paper's case-study fixtures are copied into ``tests/fixtures`` so the suite runs from a clone alone;
``tests/test_layout.py`` checks the copies still equal ``../shared/fixtures`` wherever that folder exists.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures"
EXAMPLES = ROOT / "examples"
SHARED_FIXTURES = ROOT.parent / "shared" / "fixtures"
EXPECTED: dict[str, dict[str, Any]] = json.loads((FIXTURES / "case_study_expected.json").read_text())


def fixture(name: str) -> dict[str, Any]:
    """A fresh copy of one case-study problem as a dict."""
    data: dict[str, Any] = json.loads((FIXTURES / name).read_text())
    return data
