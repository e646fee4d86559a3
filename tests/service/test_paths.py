"""Unknown paths and trailing slashes (issue 12): a 404 problem that names the path meant, never a bare 404 or
an empty 307. Checked in-process: routing needs no database."""

from __future__ import annotations

import asyncio

import httpx
import pytest
from fastapi import FastAPI

from service.http.app import create_app
from service.http.errors import problem_type
from service.settings import Settings


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> FastAPI:
    return create_app(Settings(data_dir=tmp_path_factory.mktemp("paths")))


def call(app: FastAPI, method: str, path: str) -> httpx.Response:
    async def send() -> httpx.Response:
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            return await client.request(method, path, json={})

    return asyncio.run(send())


@pytest.mark.parametrize(
    ("method", "path", "meant"),
    [
        ("POST", "/jobs", "/v1/jobs"),
        ("GET", "/jobs", "/v1/jobs"),
        ("POST", "/v1/jobs/", "/v1/jobs"),
        ("GET", "/v1/jobs/some-id/plan/", "/v1/jobs/some-id/plan"),
        ("POST", "/validate/", "/v1/validate"),
        ("GET", "/healthz/", "/healthz"),
        ("GET", "/nothing-here", None),
        ("GET", "/v1/nothing", None),
    ],
)
def test_an_unknown_path_is_a_problem_naming_the_path_meant(
    app: FastAPI, method: str, path: str, meant: str | None
) -> None:
    response = call(app, method, path)
    assert response.status_code == 404, response.text
    assert response.headers["content-type"] == "application/problem+json"
    body = response.json()
    assert body["type"] == problem_type("not-found") and body["instance"] == path
    if meant is None:
        assert body["detail"] == f"no resource at {path}"
    else:
        assert body["detail"] == f"no resource at {path}: did you mean {meant}?"
