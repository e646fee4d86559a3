"""The worker loop in-process, with its monitor thread, on a SQLite file and on PostgreSQL.

The solver is the real one for the plain case, and a stub elsewhere, so that cancel, shutdown, a lost lease,
solver failures and a database outage happen at a moment the test controls.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from planner.encodings.base import Progress
from planner.errors import SolveError
from planner.instances import team_problem
from planner.plan import AgentPlan, Plan
from planner.problem import Options, Problem, ProblemSpec, load_problem
from service.jobs.db import make_engine
from service.jobs.operations import effective_options, issue_json, submit, validate
from service.jobs.status import JobStatus
from service.jobs.store import Store, StoreUnavailable
from service.runtime import worker as worker_module
from service.runtime.worker import Worker
from service.settings import Settings
from tests.service.conftest import Database, tiny_problem


@pytest.fixture
def settings(tmp_path: Path, any_database: Database) -> Settings:
    return Settings(
        data_dir=tmp_path,
        database_url=any_database.url,
        lease_s=2,
        heartbeat_s=0.1,
        cancel_poll_s=0.05,
        worker_poll_s=0.02,
        progress_interval_s=0.1,
        max_solver_threads=1,
    )


@pytest.fixture
def store(settings: Settings) -> Iterator[Store]:
    engine = make_engine(settings)
    yield Store(engine, max_attempts=settings.max_attempts)
    engine.dispose()


def enqueue(store: Store, settings: Settings, tag: int = 0) -> str:
    job, _ = submit(store, settings, ProblemSpec.model_validate(tiny_problem(tag)), None)
    return job.id


def stub_plan(problem: Problem, status: str = "feasible") -> Plan:
    return Plan(
        status=status,
        objective=7,
        bound=9.0,
        gap=0.2,
        horizon=problem.horizon,
        encoding="cpsat",
        solve_seconds=0.1,
        agents=[
            AgentPlan(
                id="a", satisfied=True, rho=1, motion_cost=2, performance=7, trajectory=["0,0", "0,1", "0,2"]
            )
        ],
    )


class SlowSolver:
    """Reports an incumbent every 20 ms until ``stop()`` says so (or 30 s pass), then returns a plan."""

    def __init__(self) -> None:
        self.started = threading.Event()
        self.stopped_after: float | None = None
        self.options: Options | None = None

    def __call__(
        self,
        problem: Problem,
        options: Options,
        on_progress: Callable[[Progress], None],
        stop: Callable[[], bool],
    ) -> Plan:
        self.options = options
        began = time.monotonic()
        self.started.set()
        solutions = 0
        while not stop() and time.monotonic() - began < 30:
            solutions += 1
            on_progress(
                Progress(objective=solutions, bound=9.0, gap=None, elapsed_s=0.0, solutions=solutions)
            )
            time.sleep(0.02)
        self.stopped_after = time.monotonic() - began
        return stub_plan(problem)


@pytest.fixture
def run_worker() -> Iterator[Callable[[Worker], threading.Thread]]:
    started: list[tuple[Worker, threading.Thread]] = []

    def start(worker: Worker) -> threading.Thread:
        thread = threading.Thread(target=worker.run, daemon=True)
        thread.start()
        started.append((worker, thread))
        return thread

    yield start
    for worker, thread in started:
        worker.request_stop()
        thread.join(timeout=10)
        assert not thread.is_alive()


def wait_status(store: Store, job_id: str, statuses: set[str], timeout: float = 20) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = store.get(job_id)
        if job.status in statuses:
            return job
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} stayed {store.get(job_id).status}")


def wait_logged(caplog: pytest.LogCaptureFixture, text: str, timeout: float = 10) -> None:
    """Wait until a record containing ``text`` has been logged (by the worker's thread)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(text in record.getMessage() for record in caplog.records):
            return
        time.sleep(0.02)
    logged = [record.getMessage() for record in caplog.records]
    raise AssertionError(f"no record with {text!r} in {timeout} s: {logged}")


def test_solves_a_job_with_the_real_solver(store: Store, settings: Settings, run_worker: Any) -> None:
    job_id = enqueue(store, settings, tag=5)
    worker = Worker(store, settings)
    thread = run_worker(worker)
    job = wait_status(store, job_id, {"succeeded", "failed"})
    assert job.status == "succeeded", job.error
    assert job.objective == 15 - 2 and job.attempts == 1 and job.lease_owner is None
    assert store.live_workers(5) == 1
    worker.request_stop()
    thread.join(timeout=10)
    assert store.live_workers(5) == 0  # deregistered on a clean exit


def test_no_job_is_claimed_before_the_encodings_are_imported(
    store: Store, settings: Settings, run_worker: Any
) -> None:
    """The worker registers while its encodings are imported (``preload``), so readiness does not wait for
    them, but claims its first job only after: a job claimed during the import would spend its time limit
    waiting for it. A stop during the import ends the worker at once."""
    imported = threading.Event()
    preload = threading.Thread(target=imported.wait, args=(30,), daemon=True)
    preload.start()
    job_id = enqueue(store, settings)

    def stub(problem: Problem, options: Options, **_: Any) -> Plan:
        return stub_plan(problem)

    worker = Worker(store, settings, solve_fn=stub, preload=preload)
    first = run_worker(worker)
    deadline = time.monotonic() + 10
    while store.live_workers(5) == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert store.live_workers(5) == 1
    time.sleep(0.5)  # 25 of the worker's polls
    assert store.get(job_id).status == "queued"
    done_importing = time.monotonic()
    imported.set()
    job = wait_status(store, job_id, {"succeeded", "failed"})
    assert job.status == "succeeded", job.error
    assert job.started_at is not None and time.monotonic() - done_importing < 10
    worker.request_stop()
    first.join(timeout=10)

    blocked = threading.Thread(target=threading.Event().wait, args=(30,), daemon=True)
    blocked.start()
    second = enqueue(store, settings, tag=1)
    waiting = Worker(store, settings, solve_fn=stub, preload=blocked)
    thread = run_worker(waiting)
    time.sleep(0.3)
    asked = time.monotonic()
    waiting.request_stop()
    thread.join(timeout=5)
    assert not thread.is_alive() and time.monotonic() - asked < 1.0
    assert store.get(second).status == "queued"


def test_cancel_stops_the_solve_and_keeps_the_plan(store: Store, settings: Settings, run_worker: Any) -> None:
    job_id = enqueue(store, settings)
    solver = SlowSolver()
    run_worker(Worker(store, settings, solve_fn=solver))
    assert solver.started.wait(10)
    time.sleep(0.3)
    assert store.get(job_id).progress is not None  # progress was written while solving
    store.cancel(job_id)
    job = wait_status(store, job_id, {"cancelled", "succeeded", "failed"})
    assert job.status == "cancelled"
    assert solver.stopped_after is not None and solver.stopped_after < 30
    assert '"objective":7' in store.plan_json(job_id)
    kinds = [e.type for e in store.events_after(job_id)]
    assert "progress" in kinds and kinds[-1] == "end"
    # Progress writes are throttled: 20 ms incumbents, at most one write per 0.1 s.
    assert kinds.count("progress") <= solver.stopped_after / 0.1 + 2


def test_shutdown_releases_the_job(store: Store, settings: Settings, run_worker: Any) -> None:
    job_id = enqueue(store, settings)
    solver = SlowSolver()
    worker = Worker(store, settings, solve_fn=solver)
    thread = run_worker(worker)
    assert solver.started.wait(10)
    worker.request_stop()  # what SIGTERM does
    thread.join(timeout=10)
    job = store.get(job_id)
    assert job.status == "queued" and job.attempts == 0 and job.lease_owner is None
    assert solver.stopped_after is not None and solver.stopped_after < 2


def test_a_solve_that_ended_before_the_shutdown_reached_it_is_recorded(
    store: Store, settings: Settings, run_worker: Any
) -> None:
    """A SIGTERM arriving as the solve returns (it never read ``stop`` after the request) no longer throws
    the finished plan away: the job was released and solved again from scratch, with another plan."""
    job_id = enqueue(store, settings)
    asked: list[bool] = []
    worker: Worker

    def solve_then_shutdown(problem: Problem, options: Options, **kwargs: Any) -> Plan:
        asked.append(kwargs["stop"]())
        worker.request_stop()  # the signal, after the solve's last look at stop
        return stub_plan(problem, "optimal")

    worker = Worker(store, settings, solve_fn=solve_then_shutdown)
    run_worker(worker).join(timeout=10)
    job = store.get(job_id)
    assert asked == [False]
    assert job.status == "succeeded" and job.attempts == 1, job
    assert json.loads(store.plan_json(job_id))["status"] == "optimal"


def test_a_worker_that_lost_its_lease_discards_its_result(
    store: Store, settings: Settings, run_worker: Any
) -> None:
    slow = settings.model_copy(update={"lease_s": 0.3, "heartbeat_s": 60})  # the lease is never extended
    job_id = enqueue(store, settings)
    solver = SlowSolver()
    run_worker(Worker(store, slow, worker_id="w1", solve_fn=solver))
    assert solver.started.wait(10)
    time.sleep(0.5)
    # The lease expired: another worker takes the job. A claim skips a row another transaction holds locked
    # (FOR UPDATE SKIP LOCKED on PostgreSQL), such as the old worker's progress write of the moment, so w2
    # tries again as a worker's poll loop does (one try failed a suite run on a loaded machine).
    claim = store.claim_next("w2", 30)
    deadline = time.monotonic() + 5
    while claim is None and time.monotonic() < deadline:
        time.sleep(0.05)
        claim = store.claim_next("w2", 30)
    assert claim is not None and claim.job_id == job_id and claim.attempt == 2
    deadline = time.monotonic() + 5
    while solver.stopped_after is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert solver.stopped_after is not None, "the old worker kept solving a job it lost"
    time.sleep(0.2)
    job = store.get(job_id)
    assert job.status == "running" and job.lease_owner == "w2" and job.plan is None
    assert store.finish(job_id, "w2", 2, stub_plan(solver_problem(store, job_id))) == "succeeded"


def solver_problem(store: Store, job_id: str) -> Problem:
    return load_problem(json.loads(store.get(job_id).request))


def test_solver_errors_fail_the_job(store: Store, settings: Settings, run_worker: Any) -> None:
    def broken(problem: Problem, options: Options, **_: Any) -> Plan:
        raise SolveError("SCIP failed")

    def buggy(problem: Problem, options: Options, **_: Any) -> Plan:
        raise KeyError("oops")

    first = enqueue(store, settings, 1)
    worker = Worker(store, settings, solve_fn=broken)
    thread = run_worker(worker)
    assert wait_status(store, first, {"failed"}).error == "solver error: SCIP failed"
    worker.request_stop()  # so that the next job goes to the next worker
    thread.join(timeout=10)

    second = enqueue(store, settings, 2)
    run_worker(Worker(store, settings, solve_fn=buggy))
    failed = wait_status(store, second, {"failed"})
    assert failed.error == "internal error in the worker (KeyError)"


def test_time_limit_is_capped_and_threads_limited(store: Store, settings: Settings, run_worker: Any) -> None:
    capped = settings.model_copy(update={"max_time_limit_s": 4.0})
    problem = tiny_problem()
    problem["options"]["time_limit_s"] = 500
    job, _ = submit(store, capped, ProblemSpec.model_validate(problem), None)
    assert job.time_limit_s == 4.0
    solver = SlowSolver()
    run_worker(Worker(store, capped, solve_fn=solver))
    assert solver.started.wait(10)
    assert solver.options is not None
    assert solver.options.time_limit_s == 4.0 and solver.options.num_workers == 1
    store.cancel(job.id)
    wait_status(store, job.id, {"cancelled"})


def test_an_option_the_caps_lower_is_a_warning_of_the_job(store: Store, settings: Settings) -> None:
    """A job asked for more time or threads than the server allows is solved with the caps, and says so in
    its warnings (it said nothing: 86400 s came back as 300 s with ``warnings: []``)."""
    capped = settings.model_copy(update={"max_time_limit_s": 4.0, "max_solver_threads": 2})
    problem = tiny_problem()
    problem["options"].update(time_limit_s=500, num_workers=8)
    job, _ = submit(store, capped, ProblemSpec.model_validate(problem), None)
    assert [(w["path"], w["message"]) for w in json.loads(job.warnings)] == [
        (
            "options.time_limit_s",
            "500 s is above this server's cap of 4 s (CATPLAN_MAX_TIME_LIMIT_S): the job is solved with 4 s",
        ),
        (
            "options.num_workers",
            "8 threads is above this server's cap of 2 (CATPLAN_MAX_SOLVER_THREADS): the job is solved "
            "with at most 2",
        ),
    ]
    assert json.loads(job.options)["num_workers"] == 2 and job.time_limit_s == 4.0
    # /v1/validate says what the job would (it said nothing of the caps).
    checked = validate(problem, capped)
    assert checked.valid and [issue_json(w) for w in checked.warnings] == json.loads(job.warnings)
    # At the caps, or under them: nothing to say.
    problem["options"].update(time_limit_s=4, num_workers=2)
    job, _ = submit(store, capped, ProblemSpec.model_validate(problem), None)
    assert json.loads(job.warnings) == []
    assert validate(problem, capped).warnings == []
    # Just above the cap, the figures still tell the two apart (":g" wrote "4 s is above ... of 4 s").
    problem["options"].update(time_limit_s=4.0000001)
    (warning,) = validate(problem, capped).warnings
    assert warning.message.startswith("4.0000001 s is above this server's cap of 4 s"), warning.message


def test_a_worker_runs_no_more_threads_than_its_cores(
    store: Store, settings: Settings, run_worker: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With no cap of the server's, a job asking for 64 threads on a 2-core worker is solved on 2 (it ran 64:
    -24 where 2 reached 156 in the same 5 s), and a larger team's default of 2 on a 1-core worker on 1."""
    uncapped = settings.model_copy(update={"max_solver_threads": None})
    for cores, asked, problem, used in ((2, 64, tiny_problem(), 2), (1, None, team_problem(6, 10, 15, 0), 1)):
        monkeypatch.setattr(worker_module, "machine_cores", lambda cores=cores: cores, raising=False)
        problem["options"]["num_workers"] = asked
        job, _ = submit(store, uncapped, ProblemSpec.model_validate(problem), None)
        assert json.loads(job.options).get("num_workers") == asked  # the job keeps what it asked for
        solver = SlowSolver()
        worker = Worker(store, uncapped, solve_fn=solver)
        thread = run_worker(worker)
        assert solver.started.wait(10)
        assert solver.options is not None and solver.options.num_workers == used
        store.cancel(job.id)
        wait_status(store, job.id, {"cancelled"})
        # Stopped before the next job is submitted: left running, it could claim that job (CI, 2026-12-25).
        worker.request_stop()
        thread.join(timeout=10)
        assert not thread.is_alive()


def test_the_thread_cap_keeps_the_planners_default_below_it(settings: Settings) -> None:
    """``CATPLAN_MAX_SOLVER_THREADS`` caps; a job that names no thread count gets the planner's default for
    its size (one for a small team, two for a larger one), not the cap itself."""
    capped = settings.model_copy(update={"max_solver_threads": 4})

    def threads(problem: dict[str, Any], cap: Settings = capped) -> int | None:
        spec = ProblemSpec.model_validate(problem)
        return effective_options(spec, cap, load_problem(problem).options).num_workers

    small = tiny_problem()
    large = team_problem(6, 10, 15, 0)
    assert (threads(small), threads(large)) == (1, 2)
    large["options"]["num_workers"] = 8
    assert threads(large) == 4
    large["options"]["num_workers"] = 3
    assert threads(large) == 3
    small["options"]["encoding"] = "paper"
    assert threads(small) == 1
    required = team_problem(6, 10, 15, 0)
    required["agents"][0]["required"] = True
    assert threads(required) == 1  # required tasks are CP-SAT assumptions: one thread (planner.solve)
    assert threads(team_problem(6, 10, 15, 0), settings.model_copy(update={"max_solver_threads": 1})) == 1


def test_default_time_limit_applies_only_when_unset(store: Store, settings: Settings) -> None:
    custom = settings.model_copy(update={"default_time_limit_s": 7.0})
    problem = tiny_problem()
    del problem["options"]["time_limit_s"]
    job, _ = submit(store, custom, ProblemSpec.model_validate(problem), None)
    assert job.time_limit_s == 7.0
    problem["options"]["time_limit_s"] = 30
    job, _ = submit(store, custom, ProblemSpec.model_validate(problem), None)
    assert job.time_limit_s == 30


def outage() -> StoreUnavailable:
    """What the store raises while the database is away (see :class:`StoreUnavailable`)."""
    return StoreUnavailable("OperationalError: server closed the connection unexpectedly")


class FlakyStore(Store):
    """A store whose ``finish`` and ``claim_next`` fail as if the database were away, a given number of
    times, before they reach the database."""

    def __init__(self, engine: Any, *, finish_failures: int = 0, claim_failures: int = 0) -> None:
        super().__init__(engine)
        self.finish_failures = finish_failures
        self.claim_failures = claim_failures
        self.finish_calls = 0
        self.claim_calls = 0

    def finish(self, *args: Any, **kwargs: Any) -> JobStatus | None:
        self.finish_calls += 1
        if self.finish_calls <= self.finish_failures:
            raise outage()
        return super().finish(*args, **kwargs)

    def claim_next(self, worker_id: str, lease_s: float) -> Any:
        self.claim_calls += 1
        if self.claim_calls <= self.claim_failures:
            raise outage()
        return super().claim_next(worker_id, lease_s)


def test_the_result_is_written_once_the_database_is_back(
    store: Store, settings: Settings, run_worker: Any, caplog: pytest.LogCaptureFixture
) -> None:
    flaky = FlakyStore(store.engine, finish_failures=3)
    job_id = enqueue(store, settings, tag=3)
    with caplog.at_level(logging.INFO, logger="service.runtime.worker"):
        run_worker(Worker(flaky, settings, solve_fn=lambda problem, options, **_: stub_plan(problem)))
        job = wait_status(store, job_id, {"succeeded", "failed"})
        # The worker logs the success after the write that made the job succeeded: wait for that line
        # too (a fresh-clone run once read the records in between).
        wait_logged(caplog, "finish went through after 4 tries")
    assert job.status == "succeeded" and job.attempts == 1  # retried, not reclaimed
    assert flaky.finish_calls == 4
    assert len(store.trajectories(job_id)) == 1
    down = [r for r in caplog.records if "database unavailable (finish)" in r.getMessage()]
    assert len(down) == 1, "an outage is logged once, not once per try"
    assert down[0].exc_info is None and "server closed the connection" in down[0].getMessage()


@pytest.mark.timing
def test_an_idle_worker_backs_off_while_the_database_is_away(
    store: Store, settings: Settings, run_worker: Any
) -> None:
    flaky = FlakyStore(store.engine, claim_failures=4)
    run_worker(Worker(flaky, settings, solve_fn=lambda problem, options, **_: stub_plan(problem)))
    started = time.monotonic()
    while flaky.claim_calls <= 4 and time.monotonic() - started < 10:
        time.sleep(0.01)
    took = time.monotonic() - started
    # worker_poll_s is 0.02: without the back-off four failures would pass in about 0.08 s; with it the
    # pauses grow 0.1, 0.2, 0.4, 0.8 s.
    assert 1.0 < took < 5.0, took
    job_id = enqueue(store, settings, tag=4)
    assert wait_status(store, job_id, {"succeeded", "failed"}, timeout=10).status == "succeeded"
