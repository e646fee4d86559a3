"""The job store, in-process: idempotency, claims, leases, fencing, paging.

Every test runs twice, on a migrated SQLite file and on a fresh PostgreSQL database (``any_database``).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterator
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import Engine, event

from planner.plan import AgentPlan, Plan
from service.jobs import migrations
from service.jobs import store as store_module
from service.jobs.db import make_engine
from service.jobs.store import (
    Claim,
    IdempotencyConflict,
    InvalidCursor,
    JobNotFound,
    NewJob,
    PlanNotAvailable,
    QueueFull,
    Store,
)
from service.jobs.tables import utcnow
from service.settings import Settings
from tests.service.conftest import Database


class Clock:
    """A clock the test moves by hand, so leases expire without waiting."""

    def __init__(self) -> None:
        self.now = utcnow()

    def __call__(self) -> datetime:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += timedelta(seconds=seconds)


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def make_store(any_database: Database, clock: Clock) -> Iterator[Callable[..., Store]]:
    engine = make_engine(Settings(database_url=any_database.url))

    def make(max_attempts: int = 3) -> Store:
        return Store(engine, max_attempts=max_attempts, clock=clock)

    yield make
    engine.dispose()


@pytest.fixture
def store(make_store: Callable[..., Store]) -> Store:
    return make_store()


def new_job(tag: str = "a") -> NewJob:
    return NewJob(
        request=f'{{"tag":"{tag}"}}',
        request_hash=f"hash-{tag}",
        options="{}",
        time_limit_s=5,
        encoding="cpsat",
    )


def plan(objective: int = 9, status: str = "optimal", agents: int = 1) -> Plan:
    members = [
        AgentPlan(
            id=f"a{i}", satisfied=True, rho=1, motion_cost=1, performance=objective, trajectory=["0,0", "0,1"]
        )
        for i in range(agents)
    ]
    return Plan(
        status=status,
        objective=objective if agents else None,
        bound=float(objective),
        gap=0.0,
        horizon=1,
        encoding="cpsat",
        solve_seconds=0.3,
        agents=members,
    )


def test_create_and_get(store: Store) -> None:
    job, created = store.create(new_job())
    assert created and job.status == "queued" and job.attempts == 0
    assert store.get(job.id).request == '{"tag":"a"}'
    with pytest.raises(JobNotFound):
        store.get("missing")
    assert [e.type for e in store.events_after(job.id)] == ["status"]


def test_idempotency(store: Store) -> None:
    first, created = store.create(new_job("a"), idempotency_key="k")
    again, created_again = store.create(new_job("a"), idempotency_key="k")
    assert created and not created_again and again.id == first.id
    with pytest.raises(IdempotencyConflict) as info:
        store.create(new_job("b"), idempotency_key="k")
    assert info.value.job_id == first.id
    other, created_other = store.create(new_job("a"), idempotency_key="k2")
    assert created_other and other.id != first.id
    assert store.counts()["queued"] == 2


def test_racing_first_uses_of_one_key_make_one_job(make_store: Callable[..., Store]) -> None:
    """Eight submissions with one new Idempotency-Key at the same moment, each with its own store (as API
    processes on several hosts would have): one job, and every caller gets it."""
    stores = [make_store() for _ in range(8)]
    barrier = threading.Barrier(len(stores))
    results: list[tuple[str, bool]] = []
    lock = threading.Lock()

    def submit(store: Store) -> None:
        barrier.wait()
        job, created = store.create(new_job("same"), idempotency_key="race")
        with lock:
            results.append((job.id, created))

    threads = [threading.Thread(target=submit, args=(s,)) for s in stores]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert len(results) == 8 and len({job_id for job_id, _ in results}) == 1
    assert sorted(created for _, created in results) == [False] * 7 + [True]
    assert stores[0].counts()["queued"] == 1


def test_queue_full(store: Store) -> None:
    for tag in "ab":
        store.create(new_job(tag), queue_max=2)
    with pytest.raises(QueueFull):
        store.create(new_job("c"), queue_max=2)
    claim = store.claim_next("w", 10)
    assert claim is not None
    store.create(new_job("c"), queue_max=2)  # a running job does not count against the queue


def test_claims_are_fifo_and_exclusive(store: Store, clock: Clock) -> None:
    ids = []
    for tag in "abc":
        ids.append(store.create(new_job(tag))[0].id)
        clock.advance(0.001)
    claims = [store.claim_next(f"w{i}", 10) for i in range(4)]
    assert [c.job_id for c in claims if c] == ids
    assert claims[3] is None
    job = store.get(ids[0])
    assert job.status == "running" and job.attempts == 1 and job.lease_owner == "w0"
    assert job.started_at is not None


def test_fencing_after_reclaim(store: Store, clock: Clock) -> None:
    job_id = store.create(new_job())[0].id
    first = store.claim_next("w1", 5)
    assert first is not None and first.attempt == 1
    assert store.heartbeat(job_id, "w1", 1, 5).held
    assert store.claim_next("w2", 5) is None  # the lease is still live

    clock.advance(6)  # w1 stopped heartbeating: its lease expired
    second = store.claim_next("w2", 5)
    assert second is not None and second.job_id == job_id and second.attempt == 2

    # Every write of the old claim is refused...
    assert not store.heartbeat(job_id, "w1", 1, 5).held
    assert not store.write_progress(job_id, "w1", 1, {"objective": 1})
    assert store.finish(job_id, "w1", 1, plan(5)) is None
    assert not store.fail(job_id, "w1", 1, "boom")
    assert not store.release(job_id, "w1", 1)
    # ...and so is a forged one with the right attempt but the wrong owner.
    assert store.finish(job_id, "w1", 2, plan(5)) is None
    assert store.get(job_id).status == "running"

    assert store.finish(job_id, "w2", 2, plan(9)) == "succeeded"
    assert store.finish(job_id, "w2", 2, plan(9)) is None  # never finished twice
    done = store.get(job_id)
    assert done.status == "succeeded" and done.objective == 9 and done.attempts == 2
    assert len(store.trajectories(job_id)) == 1
    events = store.events_after(job_id)
    assert [e.type for e in events].count("end") == 1
    assert '"reclaimed":true' in events[2].data


def test_attempts_are_capped(make_store: Callable[..., Store], clock: Clock) -> None:
    store = make_store(max_attempts=2)
    job_id = store.create(new_job())[0].id
    for attempt in (1, 2):
        claim = store.claim_next(f"w{attempt}", 5)
        assert claim is not None and claim.attempt == attempt
        clock.advance(6)
    assert store.claim_next("w3", 5) is None
    job = store.get(job_id)
    assert job.status == "failed"
    assert job.error is not None and "2 attempts" in job.error and "max_attempts = 2" in job.error
    with pytest.raises(PlanNotAvailable):
        store.plan_json(job_id)


def test_progress_is_the_current_attempts_and_none_once_failed(
    make_store: Callable[..., Store], clock: Clock
) -> None:
    """A reclaimed job showed the lost attempt's incumbent until the new attempt wrote one, and a job failed
    after its attempts kept an incumbent beside ``objective: null`` (and no plan to fetch)."""
    store = make_store(max_attempts=2)
    job_id = store.create(new_job())[0].id
    store.claim_next("w1", 5)
    assert store.write_progress(job_id, "w1", 1, {"objective": -382, "bound": 9.0})
    clock.advance(6)
    assert store.claim_next("w2", 5) is not None
    assert store.get(job_id).progress is None  # attempt 2 has reported nothing yet
    assert store.write_progress(job_id, "w2", 2, {"objective": 5, "bound": 9.0})
    assert store.get(job_id).progress == '{"bound":9.0,"objective":5}'
    assert store.release(job_id, "w2", 2)  # a shutdown cuts the attempt short: its incumbent goes too
    assert store.get(job_id).progress is None
    claim = store.claim_next("w3", 5)
    assert claim is not None and store.write_progress(job_id, "w3", claim.attempt, {"objective": 7})
    clock.advance(6)
    assert store.claim_next("w4", 5) is None  # attempts spent: failed
    failed = store.get(job_id)
    assert failed.status == "failed" and failed.objective is None and failed.progress is None
    kinds = [e.type for e in store.events_after(job_id)]
    assert kinds.count("progress") == 3  # the stream keeps what was reported when it was


def test_heartbeat_extends_the_lease(store: Store, clock: Clock) -> None:
    job_id = store.create(new_job())[0].id
    store.claim_next("w1", 5)
    for _ in range(3):
        clock.advance(4)
        assert store.heartbeat(job_id, "w1", 1, 5).held
    assert store.claim_next("w2", 5) is None
    assert store.lease_state(job_id, "w1", 1).held
    assert not store.lease_state(job_id, "w2", 1).held


def test_cancel_queued_and_running(store: Store, clock: Clock) -> None:
    running = store.create(new_job("r"))[0].id
    clock.advance(0.001)
    queued = store.create(new_job("q"))[0].id
    assert store.claim_next("w", 5) is not None  # FIFO: claims `running`, the older one

    cancelled = store.cancel(queued)
    assert cancelled.status == "cancelled" and cancelled.finished_at is not None
    assert store.claim_next("w2", 5) is None  # a cancelled job is never claimed

    asked = store.cancel(running)
    assert asked.status == "running" and asked.cancel_requested
    state = store.heartbeat(running, "w", 1, 5)
    assert state.held and state.cancel_requested
    assert store.finish(running, "w", 1, plan(7, status="feasible")) == "cancelled"
    job = store.get(running)
    assert job.status == "cancelled" and job.objective == 7
    assert '"objective":7' in store.plan_json(running)  # the incumbent stays readable
    assert _status_reasons(store, running)[-1] == "cancelled while running; the best plan found is kept"
    with pytest.raises(JobNotFound):
        store.cancel("missing")


def test_cancelled_without_incumbent_has_no_plan(store: Store) -> None:
    job_id = store.create(new_job())[0].id
    store.claim_next("w", 5)
    store.cancel(job_id)
    assert store.finish(job_id, "w", 1, plan(status="unknown", agents=0)) == "cancelled"
    with pytest.raises(PlanNotAvailable, match="before the solver found a plan"):
        store.plan_json(job_id)
    # The stream says so too: it said "the best plan found is kept" where there was none.
    assert _status_reasons(store, job_id)[-1] == "cancelled while running; no plan had been found"
    # A proven conflict (required tasks) is kept and served like a plan, and said so.
    proven = store.create(new_job("c"))[0].id
    store.claim_next("w", 5)
    store.cancel(proven)
    assert store.finish(proven, "w", 1, plan(status="infeasible", agents=0)) == "cancelled"
    assert '"status":"infeasible"' in store.plan_json(proven)
    assert _status_reasons(store, proven)[-1] == "cancelled while running; the conflict found is kept"


def _status_reasons(store: Store, job_id: str) -> list[str | None]:
    """The ``reason`` of each of the job's status events, in order."""
    statuses = [json.loads(e.data) for e in store.events_after(job_id) if e.type == "status"]
    return [data.get("reason") for data in statuses]


def test_no_plan_within_the_time_limit_fails(store: Store) -> None:
    job_id = store.create(new_job())[0].id
    store.claim_next("w", 5)
    assert store.finish(job_id, "w", 1, plan(status="unknown", agents=0)) == "failed"
    assert "no plan within the time limit" in (store.get(job_id).error or "")


def test_release_requeues_without_spending_an_attempt(store: Store) -> None:
    job_id = store.create(new_job())[0].id
    store.claim_next("w1", 5)
    assert store.release(job_id, "w1", 1)
    job = store.get(job_id)
    assert job.status == "queued" and job.attempts == 0 and job.lease_owner is None
    claim = store.claim_next("w2", 5)
    assert claim is not None and claim.attempt == 1
    store.cancel(job_id)
    assert store.release(job_id, "w2", 1)  # cancel requested: released means cancelled
    assert store.get(job_id).status == "cancelled"


def test_fail_records_the_reason(store: Store) -> None:
    job_id = store.create(new_job())[0].id
    store.claim_next("w", 5)
    assert store.fail(job_id, "w", 1, "solver error: boom")
    job = store.get(job_id)
    assert job.status == "failed" and job.error == "solver error: boom"
    assert [e.type for e in store.events_after(job_id)][-2:] == ["status", "end"]


def test_progress_and_events(store: Store) -> None:
    job_id = store.create(new_job())[0].id
    store.claim_next("w", 5)
    assert store.write_progress(job_id, "w", 1, {"objective": 3, "bound": 9.0})
    assert store.write_progress(job_id, "w", 1, {"objective": 5, "bound": 9.0})
    assert store.get(job_id).progress == '{"bound":9.0,"objective":5}'
    events = store.events_after(job_id)
    assert [e.seq for e in events] == [1, 2, 3, 4]
    assert [e.type for e in events] == ["status", "status", "progress", "progress"]
    assert [e.seq for e in store.events_after(job_id, 2)] == [3, 4]


def test_the_event_stream_ends_on_the_final_progress(store: Store) -> None:
    """A solve that ended before the worker wrote any progress still leaves one progress event, before the
    end; a final progress equal to the last one written adds none."""
    quick = store.create(new_job("quick"))[0].id
    store.claim_next("w", 5)
    assert store.finish(quick, "w", 1, plan(5), {"objective": 5, "bound": 5.0}) == "succeeded"
    types = [e.type for e in store.events_after(quick)]
    assert types[types.index("progress") :] == ["progress", "status", "end"]
    assert json.loads(store.events_after(quick)[types.index("progress")].data)["objective"] == 5

    slow = store.create(new_job("slow"))[0].id
    store.claim_next("w", 5)
    assert store.write_progress(slow, "w", 1, {"objective": 5, "bound": 5.0})
    assert store.finish(slow, "w", 1, plan(5), {"objective": 5, "bound": 5.0}) == "succeeded"
    assert [e.type for e in store.events_after(slow)].count("progress") == 1


def test_cursor_pagination(store: Store, clock: Clock) -> None:
    ids = []
    for i in range(7):
        ids.append(store.create(new_job(str(i)))[0].id)
        if i % 3:
            clock.advance(0.001)  # some jobs share a timestamp: the id breaks the tie
    claim = store.claim_next("w", 5)
    assert claim is not None and claim.job_id in ids[:2]  # the two oldest share a timestamp
    pages = []
    cursor = None
    while True:
        page, cursor = store.list_jobs(cursor=cursor, limit=3)
        pages.append([j.id for j in page])
        if cursor is None:
            break
    assert [len(p) for p in pages] == [3, 3, 1]
    flat = [i for p in pages for i in p]
    assert sorted(flat) == sorted(ids) and len(set(flat)) == 7
    created = [store.get(i).created_at for i in flat]
    assert created == sorted(created, reverse=True)

    running, _ = store.list_jobs(statuses=["running"])
    assert [j.id for j in running] == [claim.job_id]
    both, _ = store.list_jobs(statuses=["running", "queued"], limit=100)
    assert len(both) == 7
    with pytest.raises(InvalidCursor):
        store.list_jobs(cursor="garbage!")
    with pytest.raises(InvalidCursor):
        store.list_jobs(cursor="WyJ4Il0")  # base64 of '["x"]': well-formed, not ours


def test_concurrent_claims_never_share_a_job(store: Store) -> None:
    ids = {store.create(new_job(str(i)))[0].id for i in range(60)}
    claimed: list[str] = []
    lock = threading.Lock()

    def work(name: str) -> None:
        while (claim := store.claim_next(name, 30)) is not None:
            with lock:
                claimed.append(claim.job_id)

    threads = [threading.Thread(target=work, args=(f"w{i}",)) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(claimed) == sorted(ids)


def test_workers_and_metrics(store: Store, clock: Clock) -> None:
    store.register_worker("w1", "host", 1)
    store.register_worker("w2", "host", 2)
    assert store.live_workers(5) == 2
    clock.advance(10)
    store.touch_worker("w1", None)
    assert store.live_workers(5) == 1
    store.remove_worker("w1")
    assert store.live_workers(60) == 1

    for objective in (1, 2):
        job_id = store.create(new_job(str(objective)))[0].id
        claim = store.claim_next("w", 5)
        assert claim is not None
        store.finish(job_id, "w", claim.attempt, plan(objective))
    store.create(new_job("queued"))
    assert store.counts() == {"queued": 1, "running": 0, "succeeded": 2, "failed": 0, "cancelled": 0}
    assert store.queue_depth() == 1
    hist = store.solve_time_histogram([0.1, 0.5])
    assert hist.cumulative == (0, 2) and hist.count == 2 and hist.total == pytest.approx(0.6)


def _claim_all(url: str, name: str, start: Any, results: Any) -> None:
    """A worker host: its own engine on ``url``; once ``start`` is set, claims until the queue is empty."""
    engine = make_engine(Settings(database_url=url))
    store = Store(engine)
    store.queue_depth()  # connected and ready
    results.put(("ready", name))
    start.wait(60)
    claimed = []
    while (claim := store.claim_next(name, 60)) is not None:
        claimed.append(claim.job_id)
        # A real worker runs what it claimed before claiming again. Without this pause, one host that
        # loops claim after claim can drain the whole queue on SQLite while the others sleep in the busy
        # handler's backoff (seen in CI: one host took all 90), and the test no longer makes them compete.
        time.sleep(0.005)
    engine.dispose()
    results.put((name, claimed))


def test_claims_from_several_processes_never_share_a_job(store: Store, any_database: Database) -> None:
    """Three processes, each with its own engine and connections (as three hosts would), drain one queue
    at the same moment."""
    ids = {store.create(new_job(str(i)))[0].id for i in range(90)}
    context = multiprocessing.get_context("spawn")
    start = context.Event()
    results = context.Queue()
    assert any_database.url is not None
    hosts = [
        context.Process(target=_claim_all, args=(any_database.url, f"host{i}", start, results))
        for i in range(3)
    ]
    for host in hosts:
        host.start()
    assert sorted(results.get(timeout=60) for _ in hosts) == [("ready", f"host{i}") for i in range(3)]
    start.set()
    claimed = dict(results.get(timeout=60) for _ in hosts)
    for host in hosts:
        host.join(timeout=30)
        assert host.exitcode == 0
    flat = [job_id for part in claimed.values() for job_id in part]
    assert sorted(flat) == sorted(ids)  # every job claimed, none twice
    assert sum(1 for part in claimed.values() if part) >= 2, "the hosts did not compete"
    assert store.counts()["running"] == 90
    owners = {row.lease_owner for row in store.list_jobs(limit=200)[0]}
    assert owners == {name for name, part in claimed.items() if part}


@pytest.fixture
def sqlite_store(tmp_path: Path) -> Iterator[Store]:
    engine = make_engine(Settings(data_dir=tmp_path))
    migrations.upgrade(engine)
    yield Store(engine)
    engine.dispose()


def test_sqlite_pragmas(sqlite_store: Store) -> None:
    store = sqlite_store
    with store.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 10_000


def test_a_database_that_does_not_answer_leaves_the_store_as_one_error(tmp_path: Path) -> None:
    from sqlalchemy import create_engine
    from sqlalchemy.exc import OperationalError

    from service.jobs.store import StoreError, StoreUnavailable

    unreachable = Store(create_engine(f"sqlite:///{tmp_path}/no/such/dir/catplan.db"))
    with pytest.raises(StoreUnavailable) as info:
        unreachable.get("some-job")
    assert isinstance(info.value, StoreError)
    assert isinstance(info.value.__cause__, OperationalError)
    assert str(info.value) == "OperationalError: unable to open database file"


def counting_reads(engine: Engine) -> list[str]:
    """The statements ``engine`` runs from now on (appended as they run)."""
    statements: list[str] = []
    event.listen(engine, "before_cursor_execute", lambda _c, _cur, sql, *_: statements.append(sql))
    return statements


def settle() -> None:
    """Wait until the files' last change is older than ``RACY_MTIME_NS``, so that a look may trust them."""
    time.sleep(2 * store_module.RACY_MTIME_NS / 1e9)


def reads_of_idle_looks(worker: Store, engine: Engine) -> list[str]:
    """What five idle looks of ``worker`` (on ``engine``) read, once a first look has opened the engine's
    first connection (which creates the write-ahead log, a change) and the files have settled."""
    assert worker.claim_next("w1", 30) is None
    settle()
    assert worker.claim_next("w1", 30) is None
    reads = counting_reads(engine)
    assert [worker.claim_next("w1", 30) for _ in range(5)] == [None] * 5
    return reads


def claimed_within(worker: Store, seconds: float) -> Claim | None:
    """The first claim of ``worker``'s looks, 10 ms apart as a worker's, over at most ``seconds``."""
    deadline = time.monotonic() + seconds
    while True:
        claim = worker.claim_next("w1", 30)
        if claim is not None or time.monotonic() > deadline:
            return claim
        time.sleep(0.01)


def test_an_idle_look_reads_the_database_only_once_something_changed(
    any_database: Database, clock: Clock, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An idle worker looks every 10 ms. Looks with nothing queued since the last one read nothing: on a
    SQLite file two ``stat`` calls answer, on PostgreSQL the listener's socket (no notification came). A job
    created by another process's engine is claimed as soon as its commit shows: at the next look on SQLite,
    once its notification has come on PostgreSQL (it travels after the commit), long before the recheck."""
    monkeypatch.setattr(store_module, "IDLE_RECHECK_S", 60.0)  # a slow machine's looks take no second read
    settings = Settings(database_url=any_database.url)
    worker_engine, api_engine = make_engine(settings), make_engine(settings)
    try:
        worker, api = Store(worker_engine, clock=clock), Store(api_engine, clock=clock)
        reads = reads_of_idle_looks(worker, worker_engine)
        assert reads == []
        job_id = api.create(new_job())[0].id
        claim = claimed_within(worker, 5.0)
        assert claim is not None and claim.job_id == job_id
    finally:
        worker_engine.dispose()
        api_engine.dispose()


def sqlite_engine(path: Path) -> Engine:
    """A migrated SQLite database at ``path``."""
    engine = make_engine(Settings(database_url=f"sqlite:///{path}"))
    migrations.upgrade(engine)
    return engine


def test_an_idle_look_trusts_unchanged_files_for_at_most_a_second(tmp_path: Path, clock: Clock) -> None:
    """A commit whose write-ahead log write comes just before a look's ``stat`` and whose snapshot comes after
    its read leaves the files as the look saw them: a look trusts them for less than ``IDLE_RECHECK_S``
    (1 s), and the look after that reads the database. (SQLite here; PostgreSQL: test_queue_listener.py.)"""
    engine = sqlite_engine(tmp_path / "catplan.db")
    try:
        store = Store(engine, clock=clock)
        assert store.claim_next("w1", 30) is None  # opens the first connection, which creates the log
        settle()
        assert store.claim_next("w1", 30) is None
        store.create(new_job())
        settle()
        remembered = store._idle
        assert remembered is not None
        # That race, made by hand: the last look saw the files of after the commit, and not the job.
        files = store_module._file_states(store._watched)
        assert files is not None and files != remembered.signal
        store._idle = dataclasses.replace(remembered, signal=files, at=time.monotonic() - 0.9)
        assert store.claim_next("w1", 30) is None
        store._idle = dataclasses.replace(remembered, signal=files, at=time.monotonic() - 1.0)
        assert store.claim_next("w1", 30) is not None
    finally:
        engine.dispose()


def test_an_idle_look_through_a_symbolic_link_watches_the_log_beside_its_target(
    tmp_path: Path, clock: Clock, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SQLite puts the write-ahead log next to the file a link points to: watched next to the link, the log
    was never found, no look was trusted, and each look read the database."""
    monkeypatch.setattr(store_module, "IDLE_RECHECK_S", 60.0)
    (tmp_path / "data").mkdir()
    sqlite_engine(tmp_path / "data" / "catplan.db").dispose()
    (tmp_path / "link.db").symlink_to(tmp_path / "data" / "catplan.db")
    worker_engine, api_engine = sqlite_engine(tmp_path / "link.db"), sqlite_engine(tmp_path / "link.db")
    try:
        worker, api = Store(worker_engine, clock=clock), Store(api_engine, clock=clock)
        assert reads_of_idle_looks(worker, worker_engine) == []
        api.create(new_job())
        assert worker.claim_next("w1", 30) is not None
    finally:
        worker_engine.dispose()
        api_engine.dispose()


def test_files_changed_within_the_racy_margin_are_not_trusted(tmp_path: Path) -> None:
    """A file changed within ``RACY_MTIME_NS`` may change again in the same tick of a coarse clock at the same
    size, which ``stat`` would not show; a missing file (the log before the first connection) is not
    trusted either."""
    files = (str(tmp_path / "catplan.db"), str(tmp_path / "catplan.db-wal"))
    for path in files:
        Path(path).write_bytes(b"x")
    assert store_module._file_states(files) is None  # both just written
    old = time.time_ns() - 10 * store_module.RACY_MTIME_NS
    for path in files:
        os.utime(path, ns=(old, old))
    states = store_module._file_states(files)
    assert states is not None and [state[:2] for state in states] == [(old, 1), (old, 1)]
    Path(files[1]).unlink()
    assert store_module._file_states(files) is None
