"""/docs is served from this host (issue 12): the page, Swagger UI's files from the installed package and the
start-up script; nothing names another host. In-process (the browser test renders it)."""

from __future__ import annotations

import asyncio
import re

import httpx
import pytest
from fastapi import FastAPI

from service.http.app import create_app
from service.settings import Settings


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> FastAPI:
    return create_app(Settings(data_dir=tmp_path_factory.mktemp("docs")))


def get(app: FastAPI, path: str) -> httpx.Response:
    async def send() -> httpx.Response:
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            return await client.get(path)

    return asyncio.run(send())


def test_the_docs_page_loads_only_from_this_host(app: FastAPI) -> None:
    page = get(app, "/docs")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "default-src 'none'" in page.headers["content-security-policy"]
    assert not re.search(r"(src|href)=\"(https?:)?//", page.text), page.text  # no absolute URL anywhere
    for link in re.findall(r'(?:src|href)="([^"]+)"', page.text):
        answer = get(app, "/" + link)
        assert answer.status_code == 200, link
        assert b"//cdn" not in answer.content.lower()
    assert "validatorUrl: null" in get(app, "/static/docs.js").text  # no online validator badge


def test_swagger_ui_files_come_from_the_package(app: FastAPI) -> None:
    from swagger_ui_bundle import swagger_ui_path

    served = get(app, "/docs/assets/swagger-ui-bundle.js")
    assert served.headers["content-type"].startswith("text/javascript")
    assert served.content == (swagger_ui_path / "swagger-ui-bundle.js").read_bytes()
    again = asyncio.run(_conditional(app, served.headers["etag"]))
    assert again.status_code == 304
    missing = get(app, "/docs/assets/index.html")
    assert missing.status_code == 404 and missing.headers["content-type"] == "application/problem+json"


async def _conditional(app: FastAPI, etag: str) -> httpx.Response:
    transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
        return await client.get("/docs/assets/swagger-ui-bundle.js", headers={"If-None-Match": etag})
