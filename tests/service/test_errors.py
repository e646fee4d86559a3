"""Failures no client request can provoke on purpose, checked in-process: a bug in a route answers a bare 500
problem (the traceback stays in the log), a database outage a 503 problem with Retry-After."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI
from sqlalchemy.exc import OperationalError

from service.http.app import create_app
from service.http.errors import TITLES, problem_type
from service.jobs.store import StoreUnavailable
from service.settings import Settings


@pytest.fixture
def app(tmp_path: Path) -> FastAPI:
    app = create_app(Settings(data_dir=tmp_path))

    @app.get("/v1/boom")
    def boom() -> None:
        raise RuntimeError("secret internals: /etc/passwd")

    @app.get("/v1/db-down")
    def db_down() -> None:
        raise OperationalError("SELECT 1", {}, Exception("connection refused"))

    return app


def get(app: FastAPI, path: str) -> httpx.Response:
    async def call() -> httpx.Response:
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            return await client.get(path)

    return asyncio.run(call())


def test_a_bug_is_a_bare_500(app: FastAPI, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.ERROR):
        response = get(app, "/v1/boom")
    assert response.status_code == 500
    assert response.headers["content-type"] == "application/problem+json"
    body = response.json()
    assert body["type"] == problem_type("internal-error") and body["title"] == TITLES["internal-error"]
    assert (
        "secret" not in response.text
        and "Traceback" not in response.text
        and "RuntimeError" not in response.text
    )
    assert "secret internals" in caplog.text  # the log has it


def test_an_app_made_by_create_app_tags_its_log_lines_with_the_request_id(
    app: FastAPI, caplog: pytest.LogCaptureFixture
) -> None:
    async def call() -> httpx.Response:
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            return await client.get("/v1/boom", headers={"X-Request-ID": "req-42"})

    with caplog.at_level(logging.ERROR):
        assert asyncio.run(call()).status_code == 500
    (record,) = [r for r in caplog.records if "unhandled error" in r.getMessage()]
    assert record.getMessage().endswith("[request req-42]")
    logging.getLogger("after").warning("outside any request")
    assert caplog.records[-1].getMessage() == "outside any request"


def test_a_store_outage_is_a_503_that_names_the_driver_error_only_in_the_log(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    app = create_app(Settings(data_dir=tmp_path))

    @app.get("/v1/store-down")
    def store_down() -> None:
        raise StoreUnavailable("OperationalError: connection refused")

    with caplog.at_level(logging.ERROR):
        response = get(app, "/v1/store-down")
    assert response.status_code == 503 and response.headers["retry-after"] == "1"
    assert response.json()["type"] == problem_type("database-unavailable")
    assert "connection refused" not in response.text


def test_a_database_outage_is_a_503(app: FastAPI) -> None:
    response = get(app, "/v1/db-down")
    assert response.status_code == 503
    assert response.json()["type"] == problem_type("database-unavailable")
    assert response.headers["retry-after"] == "1"
    assert "connection refused" not in response.text


def test_every_problem_type_has_a_title() -> None:
    assert all(title and title[0].isupper() for title in TITLES.values())
    assert len({problem_type(slug) for slug in TITLES}) == len(TITLES)
