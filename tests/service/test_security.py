"""Security properties: bearer tokens compared in constant time, CORS off unless configured, request ids in
the log, and no secrets or problem payloads in the log at info level (database errors carry no statement
parameters either).

The log checks run a real server (API + worker processes, SQLite and PostgreSQL with a password in
``DATABASE_URL``), send it requests carrying a token, a wrong token and problems with a marker string, stop
it, and grep the whole log it wrote. The header and CORS tables run in-process (the guard and CORS
middleware answer before any route needs the database).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError

from service.http.app import create_app
from service.jobs import migrations
from service.jobs.db import describe_error, is_transient, make_engine
from service.jobs.keys import key_hash
from service.settings import Settings
from tests.service.conftest import (
    ENGINES,
    Database,
    Server,
    children_of,
    finished,
    postgres_database,
    start_server,
    tiny_problem,
    wait_for,
)

TOKEN = "tok-3f9c1d2e-do-not-log"
WRONG = "wrong-77aa-do-not-log"
DB_SECRET = "dbpw-5b1e-do-not-log"
MARKER = "PayloadMarker7f3a"


def marked_problem(tag: int = 0) -> dict[str, Any]:
    """A tiny problem whose agent, label and formula all carry :data:`MARKER`."""
    problem = tiny_problem(tag)
    problem["environment"]["labels"] = {MARKER: ["0,2"]}
    problem["agents"][0]["id"] = f"agent-{MARKER}"
    problem["agents"][0]["task"] = f"F[0,2] <{MARKER}>"
    return problem


def with_password(url: str, password: str) -> str:
    scheme, rest = url.split("://", 1)
    user, host = rest.split("@", 1)
    return f"{scheme}://{user}:{password}@{host}"


@pytest.fixture(params=ENGINES)
def logged_server(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Server]:
    """A server with a bearer token, the access log on and one worker; on PostgreSQL its URL has a password
    (the test server trusts local connections, so any password is accepted and never checked)."""
    with contextlib.ExitStack() as stack:
        database = None
        if request.param == "postgresql":
            url = stack.enter_context(postgres_database())
            database = Database("postgresql", with_password(url, DB_SECRET))
        server = start_server(
            tmp_path / "data",
            workers=1,
            token=TOKEN,
            database=database,
            env={"CATPLAN_ACCESS_LOG": "true", "CATPLAN_LOG_LEVEL": "info"},
        )
        stack.callback(server.stop)
        yield server


@pytest.mark.processes
def test_the_log_has_request_ids_and_no_secrets_or_payloads(logged_server: Server) -> None:
    server = logged_server
    with server.client() as client:
        submitted = client.post("/v1/jobs", json=marked_problem(1), headers={"X-Request-ID": "sec-req-0001"})
        assert submitted.status_code == 202 and submitted.headers["x-request-id"] == "sec-req-0001"
        job_id = submitted.json()["id"]
        done = wait_for(client, job_id, finished, timeout=60)
        assert done["status"] == "succeeded", done
        read = client.get(f"/v1/jobs/{job_id}")  # no X-Request-ID: the server makes one
        generated = read.headers["x-request-id"]
        assert re.fullmatch(r"[0-9a-f]{32}", generated)

        missing = client.get("/v1/jobs/nope", headers={"X-Request-ID": "sec-req-0002"})
        assert missing.status_code == 404 and missing.json()["request_id"] == "sec-req-0002"
        bad = marked_problem(2)
        bad["agents"][0]["start"] = f"node-{MARKER}"
        invalid = client.post("/v1/jobs", json=bad, headers={"X-Request-ID": "sec-req-0003"})
        assert invalid.status_code == 422 and MARKER in invalid.text  # the client is told, the log is not
        wrong = client.post(
            "/v1/jobs",
            json=marked_problem(3),
            headers={"Authorization": f"Bearer {WRONG}", "X-Request-ID": "sec-req-0004"},
        )
        assert wrong.status_code == 401

        # Nothing the API serves without a token shows a secret either.
        for path in ("/readyz", "/metrics", "/openapi.json", "/healthz"):
            text = client.get(path).text
            assert TOKEN not in text and DB_SECRET not in text, path
    workers = children_of(server.process.pid)
    assert workers
    for pid in workers:  # the workers never get the token (they serve no HTTP)
        environ = Path(f"/proc/{pid}/environ").read_bytes()
        assert b"CATPLAN_AUTH_TOKEN" not in environ and TOKEN.encode() not in environ

    assert server.stop() == 0
    log = server.log_path.read_text()
    lines = log.splitlines()

    def line_of(request_id: str) -> str:
        found = [line for line in lines if f"[request {request_id}]" in line and "service.access" in line]
        assert len(found) == 1, (request_id, found)
        return found[0]

    assert " INFO [api] service.access: POST /v1/jobs 202 " in line_of("sec-req-0001")
    assert f"GET /v1/jobs/{job_id} 200 " in line_of(generated)
    assert "GET /v1/jobs/nope 404 " in line_of("sec-req-0002")
    assert "POST /v1/jobs 422 " in line_of("sec-req-0003")
    assert "POST /v1/jobs 401 " in line_of("sec-req-0004")
    assert any("worker" in line and job_id in line for line in lines)  # the log is not empty of detail

    for secret in (TOKEN, WRONG, DB_SECRET, MARKER):
        assert secret not in log, f"{secret!r} reached the log"
    assert "Traceback" not in log


# -- in-process: the guard and CORS -------------------------------------------------------------------------


def request(app: FastAPI, method: str, path: str, headers: dict[str, Any], **kwargs: Any) -> httpx.Response:
    async def call() -> httpx.Response:
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://catplan.test") as client:
            return await client.request(method, path, headers=headers, **kwargs)

    return asyncio.run(call())


BEARER_CASES: list[tuple[str, dict[str, Any], int]] = [
    ("none", {}, 401),
    ("right", {"Authorization": f"Bearer {TOKEN}"}, 200),
    ("scheme in lower case", {"Authorization": f"bearer {TOKEN}"}, 200),
    ("prefix of the token", {"Authorization": f"Bearer {TOKEN[:-1]}"}, 401),
    ("token plus a character", {"Authorization": f"Bearer {TOKEN}x"}, 401),
    ("empty token", {"Authorization": "Bearer "}, 401),
    ("basic scheme", {"Authorization": f"Basic {TOKEN}"}, 401),
    ("token without scheme", {"Authorization": TOKEN}, 401),
    ("latin-1 bytes", {"Authorization": "Bearer tök-ünïcode".encode("latin-1")}, 401),
    ("utf-8 bytes", {"Authorization": "Bearer tök-ünïcode".encode()}, 401),
]


@pytest.mark.parametrize(
    ("headers", "status"), [c[1:] for c in BEARER_CASES], ids=[c[0] for c in BEARER_CASES]
)
def test_bearer_tokens(headers: dict[str, Any], status: int, tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path, auth_token=TOKEN))
    response = request(app, "POST", "/v1/validate", headers, json=tiny_problem())
    assert response.status_code == status, response.text
    if status == 401:
        assert response.headers["content-type"] == "application/problem+json"
        assert response.headers["www-authenticate"] == 'Bearer realm="catplan"'
        assert TOKEN not in response.text
    else:
        assert response.json()["valid"] is True


def test_the_token_is_compared_in_constant_time(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every check goes through hmac.compare_digest, whose time does not depend on where the bytes differ,
    on the SHA-256 digests of the given and the real token: equal lengths, so a guess of another length does
    not return early either (docs/design.md §6.10)."""
    calls: list[tuple[bytes, bytes]] = []
    real = hmac.compare_digest

    def spy(a: bytes, b: bytes) -> bool:
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(hmac, "compare_digest", spy)
    app = create_app(Settings(data_dir=tmp_path, auth_token=TOKEN))
    for given in (WRONG, TOKEN[:5], TOKEN):
        request(app, "POST", "/v1/validate", {"Authorization": f"Bearer {given}"}, json=tiny_problem())
    digest = key_hash(TOKEN).encode()
    assert calls == [
        (key_hash(WRONG).encode(), digest),
        (key_hash(TOKEN[:5]).encode(), digest),
        (digest,) * 2,
    ]


def test_no_token_configured_means_no_auth(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path))
    response = request(app, "POST", "/v1/validate", {"Authorization": "Bearer anything"}, json=tiny_problem())
    assert response.status_code == 200


PREFLIGHT = {"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"}


def cors_headers(response: httpx.Response) -> dict[str, str]:
    return {k: v for k, v in response.headers.items() if k.lower().startswith("access-control-")}


def test_cors_is_off_by_default(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path))
    simple = request(app, "GET", "/healthz", {"Origin": "https://evil.example"})
    assert simple.status_code == 200 and cors_headers(simple) == {}
    preflight = request(app, "OPTIONS", "/v1/jobs", PREFLIGHT)
    assert cors_headers(preflight) == {}
    assert preflight.status_code == 405  # no CORS layer: OPTIONS is just a method /v1/jobs does not have


def test_cors_allows_only_the_configured_origins(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path, cors_origins=["https://fleet.example"]))
    allowed = request(app, "OPTIONS", "/v1/jobs", {**PREFLIGHT, "Origin": "https://fleet.example"})
    assert allowed.status_code == 200
    assert allowed.headers["access-control-allow-origin"] == "https://fleet.example"
    assert "POST" in allowed.headers["access-control-allow-methods"]
    simple = request(app, "GET", "/healthz", {"Origin": "https://fleet.example"})
    assert simple.headers["access-control-allow-origin"] == "https://fleet.example"
    assert "X-Request-ID" in simple.headers["access-control-expose-headers"]

    other = request(app, "GET", "/healthz", {"Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in other.headers
    refused = request(app, "OPTIONS", "/v1/jobs", PREFLIGHT)
    assert "access-control-allow-origin" not in refused.headers and refused.status_code >= 400


def test_database_errors_do_not_carry_statement_parameters(tmp_path: Path) -> None:
    """A failed write's error (which a worker or the API may log) names the statement, not its values."""
    engine = make_engine(Settings(data_dir=tmp_path))
    migrations.upgrade(engine)
    try:
        with pytest.raises(IntegrityError) as info, engine.begin() as conn:
            conn.execute(  # the same worker id twice: the primary key refuses the second row
                text(
                    "INSERT INTO workers (id, hostname, pid, started_at, heartbeat_at)"
                    " VALUES (:i, :h, 1, :t, :t)"
                ),
                [{"i": "w", "h": MARKER, "t": "2025-01-01"}] * 2,
            )
        assert MARKER not in str(info.value) and "parameters hidden" in str(info.value)
        assert MARKER not in describe_error(info.value) and "\n" not in describe_error(info.value)
    finally:
        engine.dispose()


TRANSIENT = [
    ("refused", OperationalError("SELECT 1", {}, Exception("connection refused")), True),
    ("closed", InterfaceError("SELECT 1", {}, Exception("connection already closed")), True),
    ("pool", PoolTimeoutError("QueuePool limit reached"), True),
    ("integrity", IntegrityError("INSERT", {}, Exception("duplicate key")), False),
    ("bug", ValueError("not a database error"), False),
]


@pytest.mark.parametrize(("error", "transient"), [c[1:] for c in TRANSIENT], ids=[c[0] for c in TRANSIENT])
def test_transient_database_errors(error: Exception, transient: bool) -> None:
    assert is_transient(error) is transient
