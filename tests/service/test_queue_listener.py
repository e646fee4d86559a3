"""The queue's wake-up call on PostgreSQL (service/jobs/listen.py, docs/design.md §6.4): an idle worker reads
the database only after a notification that a job was queued, its second's recheck, or the loss of its
listening connection. Real PostgreSQL databases (``CATPLAN_TEST_POSTGRES_URL``; skipped where it is unset,
required with CI=true); the SQLite side of the idle look is in test_store.py."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from sqlalchemy import Engine, event, text

from service.jobs import listen as listen_module
from service.jobs import store as store_module
from service.jobs.db import make_engine
from service.jobs.listen import EVENTS, QUEUE, Listener
from service.jobs.store import Store
from service.settings import Settings
from tests.service.conftest import admin_connection, postgres_database
from tests.service.test_store import Clock, claimed_within, counting_reads, new_job

pytestmark = pytest.mark.postgres


@dataclasses.dataclass
class Pair:
    """A worker's store and an API's store on one database, each on an engine of its own (two processes)."""

    url: str
    worker: Store
    api: Store
    worker_engine: Engine
    api_engine: Engine

    def listeners(self) -> list[int]:
        """The backend pids of the sessions listening on the queue's channel."""
        database = self.worker_engine.url.database
        with admin_connection() as admin:
            rows = admin.execute(
                "SELECT pid FROM pg_stat_activity WHERE datname = %s AND query = %s",
                (database, f"LISTEN {QUEUE}"),
            ).fetchall()
        return [row[0] for row in rows]

    def idle(self) -> None:
        """Bring the worker to a trusted idle look: its listener open and a look since that found nothing."""
        for _ in range(3):  # the first opens the listener, the second reads and remembers, the third trusts
            assert self.worker.claim_next("w1", 30) is None
        reads = counting_reads(self.worker_engine)
        assert self.worker.claim_next("w1", 30) is None
        assert reads == []


@pytest.fixture
def pair(monkeypatch: pytest.MonkeyPatch) -> Iterator[Pair]:
    # No recheck within a test (unless it says so): what a look reads is then what the listener made it read.
    monkeypatch.setattr(store_module, "IDLE_RECHECK_S", 60.0)
    with postgres_database() as url:
        settings = Settings(database_url=url)
        worker_engine, api_engine = make_engine(settings), make_engine(settings)
        clock = Clock()
        try:
            worker, api = Store(worker_engine, clock=clock), Store(api_engine, clock=clock)
            yield Pair(url, worker, api, worker_engine, api_engine)
        finally:
            worker_engine.dispose()
            api_engine.dispose()


def test_only_a_store_that_looks_for_work_listens_and_disposing_of_its_engine_closes_it(pair: Pair) -> None:
    job_id = pair.api.create(new_job())[0].id
    assert pair.listeners() == []  # an API process's store opens no connection for it
    claim = pair.worker.claim_next("w1", 30)  # opens the listener, and reads (nothing heard yet)
    assert claim is not None and claim.job_id == job_id
    pair.idle()
    assert len(pair.listeners()) == 1
    pair.worker_engine.dispose()
    deadline = time.monotonic() + 5
    while pair.listeners() and time.monotonic() < deadline:
        time.sleep(0.05)  # the server ends the session a moment after the client closed it
    assert pair.listeners() == []


def released(pair: Pair) -> str:
    job_id = pair.api.create(new_job())[0].id
    other = Store(pair.api_engine)
    claim = other.claim_next("w2", 30)
    assert claim is not None and claim.job_id == job_id
    pair.idle()  # the running job's lease (30 s of the store's clock) has not ended: nothing to read
    assert other.release(job_id, "w2", claim.attempt)
    return job_id


def abandoned(pair: Pair) -> str:
    job_id = pair.api.create(new_job())[0].id
    other = Store(pair.api_engine)
    claim = other.claim_next("host:1:w2", 30)
    assert claim is not None and claim.job_id == job_id
    pair.idle()
    assert other.abandon_worker_jobs("host:1:", "its worker process was killed") == [job_id]
    return job_id


def created(pair: Pair) -> str:
    pair.idle()
    return pair.api.create(new_job())[0].id


@pytest.mark.parametrize("queue", [created, released, abandoned])
def test_each_way_a_job_is_queued_wakes_an_idle_worker(pair: Pair, queue: Any) -> None:
    """A job created, given back by a worker shutting down, or put back when its worker process was killed
    is claimed within moments by an idle worker whose looks had stopped reading (the recheck is 60 s here)."""
    job_id = queue(pair)
    claim = claimed_within(pair.worker, 5.0)
    assert claim is not None and claim.job_id == job_id


def test_a_notification_of_a_rolled_back_transaction_never_comes(pair: Pair) -> None:
    pair.idle()
    with pair.api_engine.connect() as conn:
        conn.execute(text(f"NOTIFY {QUEUE}"))
        conn.rollback()
    reads = counting_reads(pair.worker_engine)
    for _ in range(20):
        assert pair.worker.claim_next("w1", 30) is None
        time.sleep(0.01)
    assert reads == []


def test_a_commit_that_does_not_notify_is_seen_within_the_recheck(
    pair: Pair, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A writer that sends no notification (an older release's API) leaves the worker's looks trusted: the
    job is seen once the last read is ``IDLE_RECHECK_S`` old, as on SQLite."""
    monkeypatch.setattr(store_module, "IDLE_RECHECK_S", 1.0)
    pair.idle()
    monkeypatch.setattr(store_module, "notify", lambda session, channel: None)
    pair.api.create(new_job())
    time.sleep(0.2)  # where a notification would have come by now
    remembered = pair.worker._idle
    assert remembered is not None
    pair.worker._idle = dataclasses.replace(remembered, at=time.monotonic() - 0.5)
    assert pair.worker.claim_next("w1", 30) is None
    pair.worker._idle = dataclasses.replace(remembered, at=time.monotonic() - 1.0)
    assert pair.worker.claim_next("w1", 30) is not None


def test_a_lost_listener_trusts_nothing_and_comes_back(pair: Pair) -> None:
    """Its session terminated (a restart, an administrator), the listener hears nothing more: the looks read
    again from the one that finds it gone, and a new listener is opened ``retry_s`` later."""
    pair.idle()
    (pid,) = pair.listeners()
    with admin_connection() as admin:
        admin.execute("SELECT pg_terminate_backend(%s)", (pid,))
    time.sleep(0.2)  # the server's goodbye reaches the listener's socket
    job_id = pair.api.create(new_job())[0].id  # its notification goes to nobody
    claim = claimed_within(pair.worker, 5.0)
    assert claim is not None and claim.job_id == job_id
    listener = pair.worker._listener
    assert listener is not None
    reads = counting_reads(pair.worker_engine)
    for _ in range(3):
        assert pair.worker.claim_next("w1", 30) is None
    assert len(reads) == 3  # no listener (it is tried again after 60 s here): every look reads
    listener._next_try = 0.0  # that minute has passed
    pair.idle()
    assert [p for p in pair.listeners() if p != pid] == pair.listeners() != []


def test_a_commit_just_after_a_looks_read_wakes_the_worker(pair: Pair) -> None:
    """The listener is drained before the read: a job committed after the read's snapshot (here from inside
    the read's own statement hook) is announced to the next look. Drained after the read, its notification
    counted as already seen and the job waited for the recheck."""
    pair.idle()
    pair.worker._idle = None  # the next look reads
    late: list[str] = []

    def after_read(*_: Any) -> None:
        if not late:
            late.append(pair.api.create(new_job("late"))[0].id)
            time.sleep(0.2)  # its notification reaches the listener's socket before the look goes on

    event.listen(pair.worker_engine, "after_cursor_execute", after_read)
    try:
        assert pair.worker.claim_next("w1", 30) is None  # its read did not see the job
    finally:
        event.remove(pair.worker_engine, "after_cursor_execute", after_read)
    claim = claimed_within(pair.worker, 5.0)
    assert claim is not None and claim.job_id == late[0]


def test_a_listener_that_hears_nothing_is_opened_again_once_the_recheck_finds_a_job(
    pair: Pair, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A connection that the network dropped without a word looks alive and hears nothing (made here by
    ``UNLISTEN``). The recheck finds the job no notification announced; the listener is then opened again,
    and the next job is heard at once."""
    pair.idle()
    (deaf,) = pair.listeners()
    listener = pair.worker._listener
    assert listener is not None
    listener._connection.execute("UNLISTEN *")
    missed = pair.api.create(new_job("missed"))[0].id
    time.sleep(0.2)
    assert pair.worker.claim_next("w1", 30) is None  # nothing heard: the look trusts the last one
    remembered = pair.worker._idle
    assert remembered is not None
    recheck_due = time.monotonic() - store_module.IDLE_RECHECK_S
    pair.worker._idle = dataclasses.replace(remembered, at=recheck_due)
    claim = pair.worker.claim_next("w1", 30)
    assert claim is not None and claim.job_id == missed
    pair.idle()
    assert deaf not in pair.listeners() and len(pair.listeners()) == 1
    heard = pair.api.create(new_job("heard"))[0].id
    claim = claimed_within(pair.worker, 5.0)
    assert claim is not None and claim.job_id == heard


def test_a_listener_nobody_asks_of_closes_its_connection(pair: Pair, monkeypatch: pytest.MonkeyPatch) -> None:
    """Undrained, a listener holds back the server's notification queue (shared by every listener of the
    database): a worker busy with a long job, an API whose last stream ended. Once nobody has asked for
    ``UNUSED_CLOSE_S`` its connection closes, and the next look opens another."""
    monkeypatch.setattr(listen_module, "UNUSED_CLOSE_S", 0.4)
    pair.idle()
    assert len(pair.listeners()) == 1
    listener = pair.worker._listener
    assert listener is not None
    deadline = time.monotonic() + 5
    while listener._connection is not None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert listener._connection is None
    job_id = pair.api.create(new_job())[0].id  # its notification goes to nobody: the look reads anyway
    claim = claimed_within(pair.worker, 5.0)
    assert claim is not None and claim.job_id == job_id


def test_opening_a_listener_makes_no_other_caller_wait(pair: Pair, monkeypatch: pytest.MonkeyPatch) -> None:
    """The event streams of an API share one listener: while one caller opens its connection (which can wait
    the whole connect timeout on a server that does not answer), the others answer None at once and read."""
    listener = Listener(pair.api_engine, EVENTS, 1.0)
    connect = Listener._connect
    opening = threading.Event()

    def slow_connect(self: Listener) -> Any:
        opening.set()
        time.sleep(1.0)
        return connect(self)

    monkeypatch.setattr(Listener, "_connect", slow_connect)
    first = threading.Thread(target=listener.state)
    first.start()
    assert opening.wait(5)
    started = time.monotonic()
    assert listener.state() is None
    assert time.monotonic() - started < 0.5
    first.join(5)
    assert listener.state() is not None  # opened by the first caller
    listener.close()


def test_a_listener_is_opened_again_for_a_miss_at_most_every_ten_seconds(pair: Pair) -> None:
    """A writer that never notifies makes every recheck a miss: one new connection, not one per miss."""
    pair.idle()
    listener = pair.worker._listener
    assert listener is not None
    listener.reopen()
    assert pair.worker.claim_next("w1", 30) is None  # opens the new connection
    opened = listener._opened
    assert listener._connection is not None
    listener.reopen()  # a second miss within the ten seconds
    assert listener._connection is not None and listener._opened == opened
