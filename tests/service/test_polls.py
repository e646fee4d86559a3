"""What an event stream and a waiting submission read while nothing happens (service/http/routes/jobs.py,
``Polls``; docs/design.md §6.4): the database about once a second, not at every poll, on SQLite (the files
unchanged) and on PostgreSQL (no notification on the events' channel); and what another process writes still
reaches them within a poll or two. The app is served by a real uvicorn in this process, so that the test can
count its statements; there is no worker: the job stays queued until another store (as another process
would) cancels it."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn

from service.http.app import create_app
from service.http.routes.jobs import Polls
from service.jobs import store as store_module
from service.jobs.db import make_engine
from service.jobs.store import Store
from service.settings import Settings
from tests.service.conftest import Database, free_port, tiny_problem
from tests.service.test_store import counting_reads, new_job


@dataclass
class Served:
    client: httpx.Client
    store: Store
    """The app's own store (its engine's statements are the app's reads)."""
    other: Store
    """A store on an engine of its own: another process's writes."""


@pytest.fixture
def served(any_database: Database, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Served]:
    # No recheck within a test: what reaches a poller is what the signal (files, notifications) told it.
    monkeypatch.setattr(store_module, "IDLE_RECHECK_S", 60.0)
    settings = Settings(data_dir=tmp_path, database_url=any_database.url)
    app = create_app(settings)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert server.started, "the in-process server did not start"
    other_engine = make_engine(Settings(data_dir=tmp_path, database_url=any_database.service_url))
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            yield Served(client, app.state.store, Store(other_engine))
    finally:
        server.should_exit = True
        thread.join(30)
        other_engine.dispose()


def test_an_idle_event_stream_reads_about_once_a_second_and_still_sees_the_end(
    served: Served,
) -> None:
    """Four polls a second (``sse_poll_s`` 0.25 s), two reads each, ran 23 statements in 3 s on PostgreSQL
    and 44 on SQLite (a read there is BEGIN and SELECT) in the old code; now a poll that nothing could have
    changed reads nothing. The job's end, written by another engine, still ends the stream within
    moments: its commit changed the files, or its notification came."""
    client, store, other = served.client, served.store, served.other
    job_id = other.create(new_job())[0].id
    lines: list[str] = []
    ended: list[float] = []

    def stream() -> None:
        with client.stream("GET", f"/v1/jobs/{job_id}/events") as response:
            assert response.status_code == 200
            for line in response.iter_lines():
                lines.append(line)
        ended.append(time.monotonic())

    reader = threading.Thread(target=stream, daemon=True)
    reader.start()
    deadline = time.monotonic() + 5
    while "event: status" not in lines and time.monotonic() < deadline:
        time.sleep(0.01)  # the stream is open and has sent the queued status
    assert "event: status" in lines
    reads = counting_reads(store.engine)
    time.sleep(3.0)
    idle_reads = len(reads)
    cancelled = time.monotonic()
    other.cancel(job_id)
    reader.join(10)
    assert not reader.is_alive() and ended
    # At most two polls at the start: one while the files are too fresh to trust (SQLite) or the event
    # listener is opening (PostgreSQL: its first answer trusts nothing), one to remember a signal it trusts.
    # Each is two reads, two statements apiece on SQLite (BEGIN, SELECT), one on PostgreSQL.
    assert idle_reads <= 8, reads
    assert ended[0] - cancelled < 2.0  # a poll or two (the recheck is a minute here)
    assert lines.count("event: end") == 1


def test_a_waiting_submission_reads_its_job_about_once_a_second(served: Served) -> None:
    """``?wait=`` looked every 10 ms in its first second: a hundred reads of a job nothing changed (the old
    code: 73 and 83 in this test's 2 s). It is answered 202 with the queued job when its wait ends, and at
    once when another process ends the job."""
    client, store, other = served.client, served.store, served.other
    reads = counting_reads(store.engine)
    response = client.post("/v1/jobs?wait=2", json=tiny_problem())
    assert response.status_code == 202 and response.json()["status"] == "queued"
    job_reads = [sql for sql in reads if "FROM jobs" in sql and "WHERE jobs.id" in sql]
    # The wait's first look; on SQLite also its polls within 50 ms of the submission's own commit, when the
    # files are too fresh to trust (RACY_MTIME_NS): five at most, at 10 ms apart.
    assert len(job_reads) <= 8, job_reads

    answer: list[Any] = []
    waiter = threading.Thread(
        target=lambda: answer.append(client.post("/v1/jobs?wait=30", json=tiny_problem(1))), daemon=True
    )
    waiter.start()
    deadline = time.monotonic() + 10
    queued: list[str] = []
    while not queued and time.monotonic() < deadline:
        time.sleep(0.05)
        queued = [job.id for job in other.list_jobs(["queued"])[0] if job.id != response.json()["id"]]
    assert len(queued) == 1
    time.sleep(1.5)  # the wait is past its first second, its polls 0.5 s apart
    other.cancel(queued[0])
    cancelled = time.monotonic()
    waiter.join(10)
    assert answer and answer[0].status_code == 200 and answer[0].json()["status"] == "cancelled"
    assert time.monotonic() - cancelled < 2.0


class FakeStore:
    """What :class:`Polls` asks of a store: its event signal, and whether it was told of a miss."""

    def __init__(self) -> None:
        self.signal: Any = ("files", 1)
        self.missed = 0

    def event_signal(self) -> Any:
        return self.signal

    def event_signal_missed(self) -> None:
        self.missed += 1


def due(polls: Polls) -> bool:
    return asyncio.run(polls.due())


def read(polls: Polls, found: bool) -> None:
    asyncio.run(polls.read(found))


def test_polls_read_when_the_signal_changes_is_unknown_or_the_recheck_is_due(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(store_module, "IDLE_RECHECK_S", 0.2)
    fake = FakeStore()
    polls = Polls(fake)  # type: ignore[arg-type]
    assert due(polls)  # never read yet
    read(polls, found=False)
    assert not due(polls)  # the same signal, the last read 0 s old
    fake.signal = ("files", 2)
    assert due(polls)  # a commit changed it
    read(polls, found=False)
    assert not due(polls)
    fake.signal = None
    assert due(polls)  # nothing to trust: a file just written, a listener not connected
    read(polls, found=False)
    assert due(polls)  # and a read under None remembers nothing
    fake.signal = ("files", 3)
    assert due(polls)
    read(polls, found=False)
    assert not due(polls)
    time.sleep(0.25)
    assert due(polls)  # the recheck
    assert fake.missed == 0
    read(polls, found=True)  # found on the recheck though nothing had changed: the signal missed a write
    assert fake.missed == 1
    assert due(polls)  # found: nothing remembered, the next poll reads


def test_a_read_that_found_something_after_a_change_is_no_miss(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeStore()
    polls = Polls(fake)  # type: ignore[arg-type]
    assert due(polls)
    read(polls, found=False)
    fake.signal = ("files", 2)
    assert due(polls)
    read(polls, found=True)
    assert fake.missed == 0
