"""``catplan_client`` against a real server (uvicorn, 2 workers), on SQLite and on PostgreSQL.

The dropped-connection test puts a TCP proxy between client and server that cuts each of the first few
responses after a number of bytes, mid-event: the client must reconnect with ``Last-Event-ID`` and deliver
every event exactly once, in order, the same events a direct read gets.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field

import httpx
import pytest

from catplan_client import (
    AsyncClient,
    CatplanError,
    Client,
    EndEvent,
    JobEvent,
    Observation,
    ProgressEvent,
    StatusEvent,
)
from tests.service.conftest import Server, case_study, long_problem, tiny_problem

pytestmark = pytest.mark.processes


def client_of(server: Server, url: str | None = None) -> Client:
    return Client(url or server.url, token=server.token, timeout=30)


# -- a proxy that drops connections --------------------------------------------------------------------------


@dataclass
class CuttingProxy:
    """Forwards 127.0.0.1:port to ``upstream``; the first ``cuts`` responses are cut ``after`` bytes after
    the end of their head (so inside the body; ``after=0`` right after the head)."""

    upstream: int
    after: int
    cuts: int
    requests: list[bytes] = field(default_factory=list)
    port: int = 0

    def __post_init__(self) -> None:
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def close(self) -> None:
        self._listener.close()

    def _accept(self) -> None:
        while True:
            try:
                downstream, _ = self._listener.accept()
            except OSError:
                return
            with self._lock:
                index = len(self.requests)
                self.requests.append(b"")
            threading.Thread(target=self._serve, args=(downstream, index), daemon=True).start()

    def _serve(self, downstream: socket.socket, index: int) -> None:
        upstream = socket.create_connection(("127.0.0.1", self.upstream))
        limit = self.after if index < self.cuts else None

        def forward_requests() -> None:
            with contextlib.suppress(OSError):
                while data := downstream.recv(65536):
                    with self._lock:
                        self.requests[index] += data
                    upstream.sendall(data)

        threading.Thread(target=forward_requests, daemon=True).start()
        seen = b""
        try:
            while data := upstream.recv(65536):
                if limit is not None:
                    head = (seen + data).find(b"\r\n\r\n")
                    if head >= 0 and len(seen) + len(data) >= head + 4 + limit:
                        downstream.sendall(data[: head + 4 + limit - len(seen)])
                        break
                    seen += data
                downstream.sendall(data)
        except OSError:
            pass
        finally:
            for sock in (downstream, upstream):
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)
                sock.close()


@pytest.fixture
def proxy_factory() -> Iterator[list[CuttingProxy]]:
    made: list[CuttingProxy] = []
    yield made
    for proxy in made:
        proxy.close()


# -- the blocking client -------------------------------------------------------------------------------------


def test_submit_wait_plan_evaluate_list(shared_server: Server) -> None:
    with client_of(shared_server) as client:
        job = client.submit(case_study(3), wait=3)
        job = client.wait_for(job.id, timeout=60)
        assert job.status == "succeeded" and job.objective == 140
        assert client.get(job.id) == job
        # No time left still looks once: the job finished ("is not finished after 0 s" before).
        assert client.wait_for(job.id, timeout=0) == job
        assert client.wait_for(job.id, timeout=-1) == job

        plan = client.plan(job.id)
        assert plan.objective == 140 and [a.id for a in plan.agents] == ["aerial1", "ground1", "ground2"]
        with shared_server.client() as raw:
            assert client.plan_raw(job.id) == raw.get(f"/v1/jobs/{job.id}/plan").content
        assert "<svg" in client.plan_svg(job.id)
        scored = client.evaluate(case_study(3), plan)
        assert scored.objective == 140 and all(a.satisfied for a in scored.agents)

        # Cursor pagination, one job a page, as far as this job.
        second = client.submit(tiny_problem(3), wait=3)
        page = client.list("succeeded", limit=1)
        assert len(page.items) == 1 and page.next_cursor is not None
        ids = [j.id for j in client.iter_jobs(["succeeded"], page_size=1)]
        assert ids.index(second.id) < ids.index(job.id) and len(ids) == len(set(ids))


def test_idempotency_key_gives_the_same_job(shared_server: Server) -> None:
    with client_of(shared_server) as client:
        key = f"client-{id(client)}"
        first = client.submit(tiny_problem(4), idempotency_key=key)
        assert client.submit(tiny_problem(4), idempotency_key=key).id == first.id
        with pytest.raises(CatplanError) as conflict:
            client.submit(tiny_problem(5), idempotency_key=key)
        assert conflict.value.status == 422 and conflict.value.slug == "idempotency-conflict"
        assert conflict.value.job_id == first.id


def test_errors_carry_the_problem_details(shared_server: Server) -> None:
    with client_of(shared_server) as client:
        with pytest.raises(CatplanError) as missing:
            client.get("no-such-job")
        error = missing.value
        assert (error.status, error.slug, error.job_id) == (404, "job-not-found", "no-such-job")
        assert error.title == "No such job" and "no-such-job" in error.detail
        assert error.type == "https://catplan.dev/problems/job-not-found" and error.request_id

        bad = case_study(3)
        bad["agents"][1]["start"] = "9,9"
        bad["agents"][0]["task"] = "F[0,6] (<Scenic> &"
        with pytest.raises(CatplanError) as invalid:
            client.submit(bad)
        assert invalid.value.status == 422 and invalid.value.slug == "validation-error"
        paths = {issue.path: issue for issue in invalid.value.errors}
        assert set(paths) == {"agents[0].task", "agents[1].start"}
        assert paths["agents[0].task"].position is not None and "^" in (paths["agents[0].task"].snippet or "")

        checked = client.validate(bad)
        assert checked.valid is False and {i.path for i in checked.errors} == set(paths)

        done = client.submit(tiny_problem(6), wait=3)
        with pytest.raises(CatplanError) as finished:
            client.cancel(done.id)
        assert finished.value.status == 409 and finished.value.slug == "job-finished"

    with Client(shared_server.url, token="wrong") as intruder, pytest.raises(CatplanError) as refused:
        intruder.list()
    assert refused.value.status == 401 and refused.value.slug == "unauthorized"


def test_cancel_a_running_job(shared_server: Server) -> None:
    with client_of(shared_server) as client:
        job = client.submit(long_problem(30))
        events = client.events(job.id)
        for event in events:
            if isinstance(event, ProgressEvent):
                break  # running, with an incumbent
        with pytest.raises(TimeoutError, match=f"job {job.id} is still running after 0 s"):
            client.wait_for(job.id, timeout=0)
        cancelled = client.cancel(job.id)
        assert cancelled.status in ("running", "cancelled")
        rest = list(events)
        assert isinstance(rest[-1], EndEvent) and rest[-1].status == "cancelled"
        assert client.plan(job.id).objective is not None  # its best plan stays readable


def ids(events: list[JobEvent]) -> list[int]:
    return [event.id for event in events]


def test_events_are_typed_and_end_with_the_final_event(shared_server: Server) -> None:
    with client_of(shared_server) as client:
        job = client.submit(case_study(3))
        events = list(client.events(job.id))
        assert ids(events) == list(range(1, len(events) + 1))
        assert isinstance(events[0], StatusEvent) and events[0].status == "queued"
        assert any(isinstance(e, StatusEvent) and e.status == "running" and e.attempt == 1 for e in events)
        end = events[-1]
        assert isinstance(end, EndEvent) and end.status == "succeeded" and end.objective == 140
        # Resuming after an id gives exactly the rest; after the end, nothing (and the iterator stops).
        assert list(client.events(job.id, last_event_id=2)) == events[2:]
        assert list(client.events(job.id, last_event_id=end.id)) == []


def test_events_resume_after_dropped_connections(
    shared_server: Server, proxy_factory: list[CuttingProxy]
) -> None:
    """The first 4 responses are cut 100 bytes into their body (inside an event): 4 reconnections."""
    with client_of(shared_server) as direct:
        job = direct.submit(case_study(3))
        proxy = CuttingProxy(shared_server.port, after=100, cuts=4)
        proxy_factory.append(proxy)
        with client_of(shared_server, proxy.url) as client:
            through_proxy = list(client.events(job.id, reconnect_delay=0.05))
        expected = list(direct.events(job.id))
    assert through_proxy == expected  # nothing lost, nothing repeated, in order
    assert isinstance(expected[-1], EndEvent) and len(expected) >= 4
    streams = [r for r in proxy.requests if b"/events" in r]
    assert len(streams) >= 5, [r[:80] for r in proxy.requests]
    assert b"last-event-id" not in streams[0].lower()
    resumed = [r for r in streams[1:] if b"last-event-id:" in r.lower()]
    assert resumed, "no reconnection sent Last-Event-ID"


def test_events_give_up_after_max_reconnects(
    shared_server: Server, proxy_factory: list[CuttingProxy]
) -> None:
    with client_of(shared_server) as direct:
        job = direct.submit(long_problem(30))
        proxy = CuttingProxy(shared_server.port, after=0, cuts=100)  # right after the head: no event ever
        proxy_factory.append(proxy)
        try:
            with client_of(shared_server, proxy.url) as client, pytest.raises(httpx.TransportError):
                list(client.events(job.id, reconnect_delay=0.01, max_reconnects=3))
            assert len(proxy.requests) == 4
        finally:
            direct.cancel(job.id)


def test_events_of_an_unknown_job_raise_at_once(shared_server: Server) -> None:
    with client_of(shared_server) as client, pytest.raises(CatplanError) as missing:
        next(client.events("no-such-job"))
    assert missing.value.status == 404


# -- the asyncio client --------------------------------------------------------------------------------------


def test_the_async_client(shared_server: Server) -> None:
    async def scenario() -> None:
        async with AsyncClient(shared_server.url, token=shared_server.token) as client:
            job = await client.submit(case_study(3))
            events = [event async for event in client.events(job.id)]
            assert isinstance(events[-1], EndEvent) and events[-1].status == "succeeded"
            assert ids(events) == list(range(1, len(events) + 1))
            done = await client.wait_for(job.id, timeout=30)
            assert done.objective == 140
            assert await client.wait_for(job.id, timeout=0) == done
            plan = await client.plan(job.id)
            assert (await client.evaluate(case_study(3), plan)).objective == 140
            assert job.id in [j.id async for j in client.iter_jobs("succeeded", page_size=2)]
            with pytest.raises(CatplanError) as missing:
                await client.plan("no-such-job")
            assert missing.value.status == 404 and missing.value.slug == "job-not-found"

    asyncio.run(scenario())


# -- replanning (issue 14) -------------------------------------------------------------------------------


def test_replan_with_the_client_and_the_async_client(shared_server: Server) -> None:
    with Client(shared_server.url, token=shared_server.token) as client:
        parent = client.submit(case_study(3), wait=30)
        parent = client.wait_for(parent.id, timeout=60)
        before = client.plan(parent.id)
        child = client.replan(parent.id, Observation(time=3), options={"time_limit_s": 8}, wait=30)
        assert child.parent == parent.id and child.time_limit_s == 8
        again = client.replan(parent.id, {"time": 3}, options={"time_limit_s": 8}, idempotency_key="k-r")
        assert again.id != child.id  # no key the first time: a second replan
        assert (
            client.replan(parent.id, {"time": 3}, options={"time_limit_s": 8}, idempotency_key="k-r").id
            == again.id
        )
        done = client.wait_for(child.id, timeout=60)
        assert done.status == "succeeded"
        plan = client.plan(child.id)
        assert plan.executed_until == 3
        assert [a.trajectory[:4] for a in plan.agents] == [a.trajectory[:4] for a in before.agents]
        assert {j.id for j in client.replans(parent.id).items} == {child.id, again.id}
        with pytest.raises(CatplanError) as refused:
            client.replan(parent.id, {"time": 3, "departed": ["nobody"]})
        assert refused.value.status == 422 and refused.value.errors[0].path == "observation.departed[0]"

    async def scenario() -> None:
        async with AsyncClient(shared_server.url, token=shared_server.token) as client:
            child = await client.replan(parent.id, {"time": 2, "departed": ["ground2"]})
            assert child.parent == parent.id
            done = await client.wait_for(child.id, timeout=60)
            assert done.status == "succeeded", done.error
            assert child.id in {j.id for j in (await client.replans(parent.id)).items}
            with pytest.raises(CatplanError) as missing:
                await client.replan("no-such-job", {"time": 1})
            assert missing.value.status == 404 and missing.value.slug == "job-not-found"

    asyncio.run(scenario())
