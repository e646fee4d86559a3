"""Shared test paths and helpers.

The case study's problems have one source, ``examples/`` (shipped as ``planner/examples``). The copies under
the names the tests use, ``tests/fixtures/case_study_*_agents_{cat,nocat}.json``, and the one the viewer
serves, ``service/static/case_study_3_agents_cat.json``, are byte-for-byte copies that
``tests/test_layout.py`` checks against :data:`CASE_STUDY_SOURCES`.

Tests that start real processes (uvicorn servers, workers, the ``catplan`` script, a browser) carry the
``processes`` marker, so ``make test-fast`` (``pytest -m "not processes"``) is an inner loop that starts
none. Two hooks here keep the marker honest: a test without it that asks for a process-starting fixture
(:data:`PROCESS_FIXTURES`) fails at set-up, and one that starts a process anyway (``subprocess.Popen``,
which ``subprocess.run`` and asyncio use too) fails at that call. Modules whose every test starts
processes are listed once in :data:`PROCESS_MODULES` instead of marking each test.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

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


PROCESS_FIXTURES = frozenset({"server_factory", "shared_server", "browser", "tab"})
"""Fixtures that start processes: a test using one must be marked ``processes``."""

PROCESS_MODULES = frozenset(
    {
        "tests/planner/test_cli.py",  # runs the installed catplan script for every command
        "tests/browser/test_viewer_browser.py",
        "tests/service/test_faults.py",
        "tests/service/test_many_hosts.py",
        "tests/service/test_resilience.py",
        "tests/service/test_generated_client.py",
        "tests/test_dockerfile.py",
    }
)
"""Modules whose every test starts processes (marked ``processes`` as a whole by the hook below)."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.relative_to(ROOT).as_posix() in PROCESS_MODULES:
            item.add_marker(pytest.mark.processes)


def pytest_runtest_setup(item: pytest.Item) -> None:
    used = PROCESS_FIXTURES.intersection(getattr(item, "fixturenames", ()))
    if used and item.get_closest_marker("processes") is None:
        pytest.fail(f"{item.nodeid} uses {sorted(used)}, which start processes: mark it processes")


@pytest.fixture(autouse=True)
def _processes_need_the_marker(
    request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch
) -> Iterator[None]:
    """Outside tests marked ``processes``, starting a process fails the test."""
    if request.node.get_closest_marker("processes") is None:

        def refuse(self: subprocess.Popen[Any], args: Any, *rest: Any, **kwargs: Any) -> None:
            self._child_created = False  # type: ignore[attr-defined]  # what Popen.__del__ looks at
            self.args, self.returncode = args, None  # what its repr shows
            pytest.fail(f"{request.node.nodeid} starts a process ({args!r}): mark it processes")

        monkeypatch.setattr(subprocess.Popen, "__init__", refuse)
    yield
