"""``/docs`` in headless Chromium with no network: Swagger UI, served by the service itself, renders every
operation of the document (issue 12: it used to load from a CDN and stay blank offline)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import TYPE_CHECKING

import pytest

from tests.browser.conftest import ARTIFACTS, Tab
from tests.conftest import ROOT
from tests.service.conftest import Server, start_server

if TYPE_CHECKING:
    from playwright.sync_api import Route

pytestmark = [pytest.mark.timeout(120), pytest.mark.processes]

DOCUMENT = json.loads((ROOT / "openapi.json").read_text(encoding="utf-8"))
OPERATIONS = [
    (method.upper(), path, operation["summary"])
    for path, item in DOCUMENT["paths"].items()
    for method, operation in item.items()
]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    started = start_server(tmp_path_factory.mktemp("docs"), workers=0)
    yield started
    started.stop()


def test_docs_render_every_operation_with_no_network(tab: Tab, server: Server) -> None:
    from playwright.sync_api import expect

    page = tab.page
    elsewhere: list[str] = []

    def only_this_host(route: Route) -> None:
        if route.request.url.startswith(server.url + "/"):
            route.continue_()
        else:  # what a machine without internet access would not reach
            elsewhere.append(route.request.url)
            route.abort()

    page.route("**/*", only_this_host)
    response = page.goto(server.url + "/docs")
    assert response is not None and response.status == 200
    blocks = page.locator(".opblock")
    expect(blocks).to_have_count(len(OPERATIONS))
    for method, path, summary in OPERATIONS:
        block = page.locator(f".opblock-{method.lower()}", has=page.locator(f"[data-path='{path}']"))
        expect(block).to_have_count(1)
        expect(block.locator(".opblock-summary-description")).to_have_text(summary)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "docs.png"), full_page=True)
    assert elsewhere == [], f"/docs asked another host for {elsewhere}"
    assert tab.unexpected_problems() == []
