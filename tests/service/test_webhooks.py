"""Webhooks end to end: a real server delivers to a real receiver on 127.0.0.1 started by the test.

The receiver (:class:`Receiver`) is a small HTTP server in a thread of the test process that records every
request, verifies its signature with the server's secret and drops duplicates by ``webhook-id``, as the
Standard Webhooks convention asks a receiver to. The refusals at submission run in-process.
"""

from __future__ import annotations

import asyncio
import base64
import json
import threading
import time
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

from service.http.app import create_app
from service.jobs.webhooks import signing_key, verify
from service.settings import Settings
from tests.service.conftest import ENGINES, Server, ServerFactory, free_port, tiny_problem, wait_for

SECRET = "whsec_" + base64.b64encode(b"catplan-test-webhook-key-32bytes").decode()
KEY = signing_key(SECRET)
HOOK_ENV = {
    "CATPLAN_WEBHOOK_ALLOWED_HOSTS": "127.0.0.1",
    "CATPLAN_WEBHOOK_SECRET": SECRET,
    "CATPLAN_WEBHOOK_BACKOFF_S": "0.3",
    "CATPLAN_WEBHOOK_POLL_S": "0.1",
    "CATPLAN_WEBHOOK_TIMEOUT_S": "5",
    "CATPLAN_WEBHOOK_RETRY_FOR_S": "120",
}


@dataclass
class Received:
    """One request the receiver got."""

    headers: dict[str, str]
    body: bytes
    at: float

    @property
    def json(self) -> Any:
        return json.loads(self.body)

    @property
    def signed(self) -> bool:
        h = self.headers
        return verify(KEY, h["webhook-id"], int(h["webhook-timestamp"]), self.body, h["webhook-signature"])


@dataclass
class Receiver:
    """A webhook receiver on 127.0.0.1:``port``; ``answers`` are the status codes of the next requests
    (then 200), ``delay_s`` how long it takes to answer."""

    port: int = field(default_factory=free_port)
    answers: list[int] = field(default_factory=list)
    delay_s: float = 0.0
    received: list[Received] = field(default_factory=list)
    handled_ids: set[str] = field(default_factory=set)
    duplicates: int = 0
    answering: threading.Event = field(default_factory=threading.Event)
    _server: ThreadingHTTPServer | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/hooks/catplan"

    def start(self) -> None:
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers["Content-Length"]))
                got = Received({k.lower(): v for k, v in self.headers.items()}, body, time.monotonic())
                receiver.received.append(got)
                receiver.answering.set()
                time.sleep(receiver.delay_s)
                code = receiver.answers.pop(0) if receiver.answers else 200
                if got.signed and 200 <= code < 300:
                    if got.headers["webhook-id"] in receiver.handled_ids:
                        receiver.duplicates += 1  # seen before: acknowledged, not handled again
                    receiver.handled_ids.add(got.headers["webhook-id"])
                self.send_response(code)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, format: str, *args: Any) -> None:
                pass

        self._server = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        threading.Thread(target=self._server.serve_forever, daemon=True).start()

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    made = Receiver()
    yield made
    made.stop()


def webhook_of(client: httpx.Client, job_id: str, status: str, timeout: float = 30.0) -> dict[str, Any]:
    job = wait_for(client, job_id, lambda j: (j.get("webhook") or {}).get("status") == status, timeout)
    webhook: dict[str, Any] = job["webhook"]
    return webhook


def submit(client: httpx.Client, callback: str | None, tag: int = 0) -> dict[str, Any]:
    headers = {"Callback-URL": callback} if callback else {}
    response = client.post("/v1/jobs", json=tiny_problem(tag), headers=headers)
    assert response.status_code == 202, response.text
    body: dict[str, Any] = response.json()
    return body


# -- refused at submission (in-process) ----------------------------------------------------------------------


def in_process(app: FastAPI, requests: Callable[[httpx.AsyncClient], Awaitable[None]]) -> None:
    """Run ``requests`` against ``app`` inside its lifespan (the store opened), without a server."""

    async def run() -> None:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
                await requests(client)

    asyncio.run(run())


@pytest.mark.parametrize(
    ("settings", "url", "says"),
    [
        ({}, "http://127.0.0.1:9/hook", "CATPLAN_WEBHOOK_ALLOWED_HOSTS is empty"),
        (
            {"webhook_allowed_hosts": ["hooks.fleet.example"], "webhook_secret": "s"},
            "http://169.254.169.254/latest/meta-data",
            "'169.254.169.254' is not in CATPLAN_WEBHOOK_ALLOWED_HOSTS",
        ),
        ({"webhook_allowed_hosts": ["hooks.fleet.example"]}, "https://hooks.fleet.example/", "SECRET"),
    ],
)
def test_a_callback_the_server_will_not_call_is_refused(
    tmp_path: Path, settings: dict[str, Any], url: str, says: str
) -> None:

    async def requests(client: httpx.AsyncClient) -> None:
        response = await client.post("/v1/jobs", json=tiny_problem(), headers={"Callback-URL": url})
        assert response.status_code == 422
        body = response.json()
        assert body["type"].endswith("/webhook-not-allowed") and says in body["detail"]
        assert body["errors"][0]["path"] == "header.Callback-URL"
        assert (await client.get("/v1/jobs")).json()["items"] == []  # nothing was queued

    in_process(create_app(Settings(data_dir=tmp_path, **settings)), requests)


def test_the_callback_is_part_of_the_idempotent_request(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, webhook_allowed_hosts=["127.0.0.1"], webhook_secret="s")

    async def requests(client: httpx.AsyncClient) -> None:
        headers = {"Idempotency-Key": "k1", "Callback-URL": "http://127.0.0.1:9/a"}
        first = await client.post("/v1/jobs", json=tiny_problem(), headers=headers)
        assert first.status_code == 202
        assert first.json()["webhook"] == {
            "url": "http://127.0.0.1:9/a",
            "status": "waiting",
            "delivery_id": None,
            "next_attempt_at": None,
            "attempts": [],
        }
        again = await client.post("/v1/jobs", json=tiny_problem(), headers=headers)
        assert again.status_code == 202 and again.json()["id"] == first.json()["id"]
        other_url = {**headers, "Callback-URL": "http://127.0.0.1:9/b"}
        other = await client.post("/v1/jobs", json=tiny_problem(), headers=other_url)
        assert other.status_code == 422 and other.json()["type"].endswith("/idempotency-conflict")
        # The same body: the answer names what differs ("with a different body" sent clients looking for
        # a difference in a body that was byte for byte the same).
        job_id = first.json()["id"]
        said = f"Idempotency-Key 'k1' was already used for job {job_id} with"
        assert other.json()["detail"] == f"{said} another Callback-URL"
        none = await client.post("/v1/jobs", json=tiny_problem(), headers={"Idempotency-Key": "k1"})
        assert none.json()["detail"] == f"{said} no Callback-URL (the first request had one)"
        both = await client.post("/v1/jobs", json=tiny_problem(2), headers={"Idempotency-Key": "k1"})
        assert (
            both.json()["detail"]
            == f"{said} a different body and no Callback-URL (the first request had one)"
        )
        body = await client.post("/v1/jobs", json=tiny_problem(2), headers=headers)
        assert body.json()["detail"] == f"{said} a different body"

    in_process(create_app(settings), requests)


# -- delivered by a real server ------------------------------------------------------------------------------


@pytest.mark.processes
@pytest.mark.parametrize("db_kind", ENGINES, indirect=True)
def test_signed_delivery_retried_until_the_receiver_is_up(
    server_factory: ServerFactory, receiver: Receiver
) -> None:
    """Receiver down (connection refused), then up but answering 500 once, then 200: every attempt is on the
    job, the two requests it got carry one webhook-id (the receiver drops the second) and valid signatures."""
    server = server_factory(workers=1, env=HOOK_ENV)
    with server.client() as client:
        outside = client.post("/v1/jobs", json=tiny_problem(), headers={"Callback-URL": "http://10.9.8.7/h"})
        assert outside.status_code == 422 and "CATPLAN_WEBHOOK_ALLOWED_HOSTS" in outside.json()["detail"]

        job = submit(client, receiver.url)
        assert job["webhook"]["status"] == "waiting"
        done = wait_for(client, job["id"], lambda j: len((j.get("webhook") or {}).get("attempts", [])) >= 2)
        assert done["status"] == "succeeded" and done["webhook"]["status"] == "pending"
        refused = done["webhook"]["attempts"]
        assert all(a["status_code"] is None and "ConnectError" in a["error"] for a in refused)
        assert [a["number"] for a in refused] == list(range(1, len(refused) + 1))

        receiver.answers = [500]
        receiver.start()
        webhook = webhook_of(client, job["id"], "delivered")
        final = client.get(f"/v1/jobs/{job['id']}").json()
        metrics = client.get("/metrics").text.splitlines()

    attempts = webhook["attempts"]
    assert [a["status_code"] for a in attempts[-2:]] == [500, 200]
    assert attempts[-2]["error"] == "HTTP 500" and attempts[-1]["error"] is None
    assert all(a["duration_s"] >= 0 for a in attempts)
    first, second = receiver.received
    assert first.headers["webhook-id"] == second.headers["webhook-id"] == webhook["delivery_id"]
    assert first.signed and second.signed and first.body == second.body  # the same body, resent
    assert receiver.handled_ids == {webhook["delivery_id"]} and receiver.duplicates == 0
    assert abs(int(second.headers["webhook-timestamp"]) - time.time()) < 60
    sent = first.json
    assert (
        sent["id"] == job["id"] and sent["status"] == "succeeded" and sent["objective"] == final["objective"]
    )
    assert {k: v for k, v in sent.items() if k != "webhook"} == {
        k: v for k, v in final.items() if k != "webhook"
    }
    assert sent["webhook"]["delivery_id"] == webhook["delivery_id"]

    assert 'catplan_webhook_deliveries{status="delivered"} 1' in metrics
    assert 'catplan_webhook_attempts_total{outcome="ok"} 1' in metrics
    assert 'catplan_webhook_attempts_total{outcome="http_error"} 1' in metrics
    assert f'catplan_webhook_attempts_total{{outcome="error"}} {len(refused)}' in metrics
    assert 'catplan_solve_gap_bucket{le="0"} 1' in metrics  # the tiny problem is solved to optimality
    assert "catplan_model_cells_sum 9" in metrics  # 1 agent x 3 nodes x (horizon 2 + 1)


@pytest.mark.processes
def test_a_duplicate_delivery_is_recognised_by_its_id(
    server_factory: ServerFactory, receiver: Receiver
) -> None:
    """The receiver handles the webhook but its answer is lost (it takes longer than the sender waits):
    the retry carries the same webhook-id, so the receiver acknowledges it without handling it again."""
    receiver.delay_s = 2.5
    receiver.start()
    server = server_factory(workers=1, env={**HOOK_ENV, "CATPLAN_WEBHOOK_TIMEOUT_S": "1"})
    with server.client() as client:
        job = submit(client, receiver.url)
        done = wait_for(client, job["id"], lambda j: len((j.get("webhook") or {}).get("attempts", [])) >= 1)
        assert "ReadTimeout" in done["webhook"]["attempts"][0]["error"]
        receiver.delay_s = 0.0
        webhook = webhook_of(client, job["id"], "delivered")
    ids = [r.headers["webhook-id"] for r in receiver.received]
    assert len(ids) >= 2 and set(ids) == {webhook["delivery_id"]}
    time.sleep(max(0.0, receiver.received[0].at + 2.6 - time.monotonic()))  # the slow first answer is done
    assert receiver.duplicates >= 1 and receiver.handled_ids == {webhook["delivery_id"]}


@pytest.mark.processes
def test_a_slow_receiver_blocks_no_worker(server_factory: ServerFactory, receiver: Receiver) -> None:
    """While the receiver sits on a delivery, the only worker solves the next job."""
    receiver.delay_s = 4.0
    receiver.start()
    server = server_factory(workers=1, env=HOOK_ENV)
    with server.client() as client:
        hooked = submit(client, receiver.url, tag=1)
        assert receiver.answering.wait(30), "the webhook was not sent"
        answered_by = receiver.received[0].at + receiver.delay_s
        other = submit(client, None, tag=2)
        wait_for(client, other["id"], lambda j: j["status"] == "succeeded", timeout=30)
        assert time.monotonic() < answered_by, "the second job waited for the receiver"
        webhook = webhook_of(client, hooked["id"], "delivered")
    assert webhook["attempts"][0]["duration_s"] >= 3.5


@pytest.mark.processes
@pytest.mark.parametrize("db_kind", ENGINES, indirect=True)
def test_a_pending_delivery_survives_a_restart(
    server_factory: ServerFactory, receiver: Receiver, tmp_path: Path
) -> None:
    """The sending server stops while the receiver is down; the next server delivers what was pending."""
    env = {**HOOK_ENV, "CATPLAN_WEBHOOK_BACKOFF_S": "1"}
    first = server_factory(workers=1, env=env)
    with first.client() as client:
        job = submit(client, receiver.url)
        wait_for(client, job["id"], lambda j: len((j.get("webhook") or {}).get("attempts", [])) >= 1)
    first.stop()
    receiver.start()
    second: Server = server_factory(workers=0, env=env)
    with second.client() as client:
        webhook = webhook_of(client, job["id"], "delivered")
    assert [r.headers["webhook-id"] for r in receiver.received] == [webhook["delivery_id"]]
    assert receiver.received[0].signed and receiver.received[0].json["id"] == job["id"]
    assert webhook["attempts"][0]["error"] is not None and webhook["attempts"][-1]["status_code"] == 200
