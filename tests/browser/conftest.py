"""Browser-test plumbing: headless Debian Chromium driven by Playwright, and a screenshot when a test fails.

Chromium comes from Debian (``tests/browser/install.sh`` installs it), never from a test tool's own download
(no ``playwright install``): Playwright only drives ``/usr/bin/chromium``. Without it, or without the
``playwright`` package, the browser tests fail in CI (``CI=true``) and are skipped elsewhere, with the
reason.
"""

from __future__ import annotations

import importlib.util
import os
import re
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from tests.conftest import ROOT

if TYPE_CHECKING:
    from playwright.sync_api import Browser, ConsoleMessage, Page

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = ROOT / "test-artifacts"
# Headless, and no traffic of Chromium's own (updates, sync, safe browsing): the machine has no network.
LAUNCH_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1440, "height": 1000}


def missing_browser() -> str | None:
    """Why the browser tests cannot run here, or None."""
    if not CHROMIUM.exists():
        return (
            f"{CHROMIUM} is missing: `sudo bash tests/browser/install.sh` installs Debian's chromium "
            "(README: Running the tests)"
        )
    if importlib.util.find_spec("playwright") is None:
        return "the playwright package is missing: install the dev extras (`pip install -e '.[dev]'`)"
    return None


@pytest.fixture(scope="module")  # closed after the module: its event loop must not outlive it
def browser() -> Iterator[Browser]:
    reason = missing_browser()
    if reason is not None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"browser tests must run in CI: {reason}", pytrace=False)
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(executable_path=str(CHROMIUM), args=LAUNCH_ARGS)
        try:
            yield launched
        finally:
            launched.close()


@dataclass
class Tab:
    """A fresh browser page and what it reported on its console (errors and warnings) or threw."""

    page: Page
    problems: list[str] = field(default_factory=list)

    def unexpected_problems(self) -> list[str]:
        """Console problems other than failed requests (which a test about errors provokes on purpose)."""
        return [p for p in self.problems if not re.search(r"Failed to load resource", p)]


@pytest.fixture
def tab(browser: Browser, request: pytest.FixtureRequest) -> Iterator[Tab]:
    context = browser.new_context(viewport=VIEWPORT)  # type: ignore[arg-type]
    page = context.new_page()
    page.set_default_timeout(20_000)
    opened = Tab(page)

    def on_console(message: ConsoleMessage) -> None:
        if message.type in ("error", "warning"):
            opened.problems.append(f"console {message.type}: {message.text}")

    page.on("console", on_console)
    page.on("pageerror", lambda error: opened.problems.append(f"page error: {error}"))
    try:
        yield opened
    finally:
        report = getattr(request.node, "report_call", None)
        if report is not None and report.failed:
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / f"{request.node.name}-failed.png"), full_page=True)
        context.close()


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Generator[None, Any, Any]:
    """Keep the call phase's report on the test item, so the tab fixture can see whether the test failed."""
    report = yield
    if report.when == "call":
        item.report_call = report  # type: ignore[attr-defined]
    return report
