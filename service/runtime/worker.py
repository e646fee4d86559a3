"""Worker processes: claim a job, solve it under a lease, record the result fenced (docs/design.md §6.4).

A worker is one OS process (``python -m service.runtime.worker_main``), spawned by
:mod:`service.runtime.supervisor` as a fresh interpreter, never forked from the server. Its main thread
loops: claim the next job (:meth:`Store.claim_next`), reload the job from the store by id, validate the
problem again and run :func:`planner.solve.solve` under the job's time limit (capped by the server's
maximum). A monitor thread beside it, every ``cancel_poll_s`` (0.5 s by default):

- checks whether cancel was requested or the lease lost (the solve's ``stop`` callback then returns True,
  and the planner stops within ~0.1 s keeping its incumbent, so a cancel takes well under 2 s);
- every ``heartbeat_s`` extends the lease (fenced by worker id and attempt) and marks the worker alive;
- writes the latest progress, at most once per ``progress_interval_s``, which also appends an SSE event.

The result is written with :meth:`Store.finish`, fenced: a worker that lost its lease has its result refused,
so a job is recorded once even if two workers solved it. SIGTERM (or SIGINT) makes the worker stop taking
jobs, stop the current solve and give the job back to the queue (:meth:`Store.release`), then exit. A worker
whose supervisor died (its parent pid changed, checked on every monitor tick) shuts down the same way.

The database may go away under a running worker (PostgreSQL restarted, connections terminated, SQLite
locked past its busy timeout). The worker then keeps its solve going, logs the outage once (one line, no
traceback) and its end once, polls for jobs with a growing back-off, and retries the writes that matter:
reloading the claimed job and recording its result, for up to :data:`FINAL_WRITE_RETRY_S`. Those retries
are safe because every write is fenced: a retried result whose first try did commit is simply refused.
A job whose result could not be written at all stays ``running`` until its lease expires and is solved
again; no accepted job is lost.

Before it claims anything a worker process checks its storage and schema
(:func:`service.jobs.migrations.prepare_database`); a problem there ends it with exit code 1 and one line.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict
from typing import Any, TypeVar

from planner.encodings.base import Progress
from planner.errors import PlannerError, ProblemError, SolveError
from planner.plan import Plan
from planner.problem import Options, Problem, load_problem
from planner.solve import load_encodings, solve, workers_for
from service.jobs.db import make_engine
from service.jobs.migrations import prepare_database
from service.jobs.store import Claim, JobNotFound, LeaseState, PlanNotAvailable, Store, StoreUnavailable
from service.runtime.logs import configure_logging
from service.settings import Settings, machine_cores

log = logging.getLogger(__name__)

SolveFn = Callable[..., Plan]
T = TypeVar("T")

FINAL_WRITE_RETRY_S = 30.0
"""How long a worker retries reloading its job or recording its result while the database is away."""
MAX_BACKOFF_S = 2.0
"""Longest pause between two tries of an idle worker while the database is away."""


def new_worker_id() -> str:
    """A worker id unique across hosts and restarts: ``host:pid:random``."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


class _ActiveJob:
    """What the monitor thread and the solve share about the job being solved."""

    def __init__(self, claim: Claim) -> None:
        self.claim = claim
        self.lock = threading.Lock()
        self.stop_reason: str | None = None
        self.stop_seen = False
        """The solve was told to stop (:meth:`should_stop` answered True): its result may be cut short."""
        self.latest: Progress | None = None
        self.latest_version = 0
        self.written_version = 0
        self.last_write = 0.0

    def on_progress(self, progress: Progress) -> None:
        with self.lock:
            self.latest = progress
            self.latest_version += 1

    def request_stop(self, reason: str) -> None:
        with self.lock:
            if self.stop_reason is None:
                self.stop_reason = reason

    def should_stop(self) -> bool:
        if self.stop_reason is None:
            return False
        self.stop_seen = True
        return True


class _Outage:
    """When one thread's database calls started failing (None: they work)."""

    def __init__(self) -> None:
        self.since: float | None = None

    def failed(self) -> bool:
        """Record a failure; True if it is the first of an outage."""
        if self.since is None:
            self.since = time.monotonic()
            return True
        return False

    def ended(self) -> float | None:
        """Record a success; the outage's length if one just ended."""
        since, self.since = self.since, None
        return None if since is None else time.monotonic() - since


def progress_dict(progress: Progress) -> dict[str, Any]:
    """A progress report as the JSON object stored on the job and sent as an SSE event."""
    return asdict(progress)


class Worker:
    """One worker loop on a store. ``solve_fn`` is injectable so tests can run it with a stub solver."""

    def __init__(
        self,
        store: Store,
        settings: Settings,
        *,
        worker_id: str | None = None,
        solve_fn: SolveFn | None = None,
        parent_pid: int | None = None,
        preload: threading.Thread | None = None,
    ) -> None:
        """``preload``: the import of the encodings, started beside the registration; no job is claimed
        before it ends (:meth:`_await_preload`)."""
        self.store = store
        self.settings = settings
        self.id = worker_id or new_worker_id()
        self._solve: SolveFn = solve_fn or _planner_solve
        self._parent_pid = parent_pid
        self._preload = preload
        self._stopping = threading.Event()
        self._monitor_done = threading.Event()
        self._active: _ActiveJob | None = None
        # The claim loop and the monitor thread each notice an outage (and its end) on their own.
        self._loop_outage = _Outage()
        self._monitor_outage = _Outage()
        self._backoff = settings.worker_poll_s
        self._cores = machine_cores()

    # -- lifecycle ---------------------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Stop taking jobs; stop the current solve and release its job (safe from a signal handler)."""
        self._stopping.set()
        active = self._active
        if active is not None:
            active.request_stop("shutdown")

    @property
    def stopping(self) -> bool:
        return self._stopping.is_set()

    def run(self) -> None:
        """Claim and solve jobs until :meth:`request_stop` (or the parent's death)."""
        while not self._register():
            if self._stopping.wait(self._backoff):
                return
        monitor = threading.Thread(target=self._monitor, name="catplan-worker-monitor", daemon=True)
        monitor.start()
        log.info("worker %s started", self.id)
        try:
            self._await_preload()
            while not self.stopping:
                if self._orphaned():
                    log.warning("worker %s: supervisor is gone, shutting down", self.id)
                    self.request_stop()
                    break
                if not self.run_once():
                    self._stopping.wait(self._backoff)
        finally:
            self._monitor_done.set()
            monitor.join(timeout=5)
            try:
                self.store.remove_worker(self.id)
            except StoreUnavailable as error:  # the database may be the reason we stop; the row then ages out
                log.warning("worker %s could not deregister: %s", self.id, error)
            log.info("worker %s stopped", self.id)

    def _await_preload(self) -> None:
        """Wait for the encodings' import before the first claim, registered and beating meanwhile (so
        readiness does not wait for it). A job claimed during the import spent its time limit waiting for
        it, which a worker that has it could have solved; under load that import takes seconds. A job at the
        size caps with a 4 s limit, the first job of a new server, took 5.06-5.96 s from its start to its
        end with six busy loops beside it, 4.36-4.66 s with this wait (three runs each); with nothing else
        running, 4.16-4.20 s and 3.93-3.97 s (two runs each; 2026-12-24, 2 cores)."""
        preload = self._preload
        if preload is None or not preload.is_alive():
            return
        log.debug("worker %s waits for the encodings' import before its first claim", self.id)
        while preload.is_alive() and not self._stopping.wait(0.05):
            pass

    def _register(self) -> bool:
        try:
            self.store.register_worker(self.id, socket.gethostname(), os.getpid())
        except StoreUnavailable as error:
            self._db_failed(self._loop_outage, "register", error)
            return False
        self._db_ok(self._loop_outage)
        return True

    def run_once(self) -> bool:
        """Claim one job and solve it; False if there was none to claim."""
        try:
            claim = self.store.claim_next(self.id, self.settings.lease_s)
        except StoreUnavailable as error:  # try again after the back-off
            self._db_failed(self._loop_outage, "claim", error)
            return False
        self._db_ok(self._loop_outage)
        if claim is None:
            return False
        try:
            self.run_job(claim)
        except StoreUnavailable as error:  # the database stayed away: the lease lapses, the job is reclaimed
            log.warning(
                "worker %s: job %s interrupted, the database is away (%s); it is solved again once its "
                "lease expires",
                self.id,
                claim.job_id,
                error,
            )
        except Exception as error:  # the outermost loop: a bug in the solver or here; record it on the job
            log.exception("worker %s: job %s crashed", self.id, claim.job_id)
            self._fail_after_crash(claim, f"internal error in the worker ({error.__class__.__name__})")
        return True

    def _fail_after_crash(self, claim: Claim, error: str) -> None:
        try:
            self._fail(claim, error)
        except StoreUnavailable as outage:
            log.warning("worker %s: could not record the crash of job %s: %s", self.id, claim.job_id, outage)

    def _orphaned(self) -> bool:
        return self._parent_pid is not None and os.getppid() != self._parent_pid

    # -- one job -----------------------------------------------------------------------------------------

    def run_job(self, claim: Claim) -> None:
        """Solve the claimed job and record the outcome (fenced by the claim's attempt)."""
        active = _ActiveJob(claim)
        self._active = active
        if self.stopping:
            active.request_stop("shutdown")
        job_id, attempt = claim.job_id, claim.attempt
        log.info("worker %s solving job %s (attempt %d)", self.id, job_id, attempt)
        try:
            job = self._retrying("reload", lambda: self.store.get(job_id))
            try:
                problem, options = self._reload(job.request, job.options)
            except ProblemError as exc:
                self._fail(claim, f"the problem is no longer valid: {exc}")
                return
            hints = self._warm_start(job.parent_id)
            try:
                plan = self._solve(
                    problem, options, on_progress=active.on_progress, stop=active.should_stop, **hints
                )
            except SolveError as exc:
                self._fail(claim, f"solver error: {exc}")
                return
            except PlannerError as exc:
                self._fail(claim, f"planner error: {exc}")
                return
            self._record(active, plan, len(problem.agents) * len(problem.nodes) * (problem.horizon + 1))
        finally:
            self._active = None

    def _warm_start(self, parent_id: str | None) -> dict[str, Any]:
        """For a replan, the parent's plan trajectories as the solve's ``warm_start`` (docs/design.md
        §6.11); nothing for a job without a parent (solver stubs in tests need not take the argument)."""
        if parent_id is None:
            return {}
        try:
            raw = self._retrying("parent plan", lambda: self.store.plan_json(parent_id))
        except (JobNotFound, PlanNotAvailable):  # cannot happen for a replan's parent; solved cold then
            log.warning("worker %s: the parent %s of a replan has no plan; solving cold", self.id, parent_id)
            return {}
        parent = Plan.model_validate_json(raw)
        return {"warm_start": {agent.id: list(agent.trajectory) for agent in parent.agents}}

    def _reload(self, request: str, options_json: str) -> tuple[Problem, Options]:
        """The job's problem and options, with this worker's caps: the time limit, and solver threads at
        most this machine's cores (:func:`machine_cores`) and ``max_solver_threads``. A 6-agent job given
        64 threads on 2 cores ended at -24 where 2 reached 156 in the same 5 s, 6% past the limit (8 threads:
        9%; a review saw 20% under load; 2026-12-24); the plan's ``solver.num_workers`` says what was used."""
        problem = load_problem(json.loads(request), self.settings.limits)
        options = Options.model_validate_json(options_json)
        capped = min(options.time_limit_s, self.settings.max_time_limit_s)
        if capped != options.time_limit_s:
            options = options.model_copy(update={"time_limit_s": capped})
        asked = options.num_workers or workers_for(problem, options.encoding)  # None: the planner's default
        cap = min(self._cores, self.settings.max_solver_threads or asked)
        if asked > cap:
            log.info("worker %s: %d solver threads asked, %d used (cores or cap)", self.id, asked, cap)
            options = options.model_copy(update={"num_workers": cap})
        return problem, options

    def _record(self, active: _ActiveJob, plan: Plan, model_cells: int) -> None:
        claim = active.claim
        reason = active.stop_reason
        if reason == "lost":
            log.warning("worker %s lost the lease of job %s; its result is discarded", self.id, claim.job_id)
            return
        if reason == "shutdown" and active.stop_seen:  # cut short: the next attempt gets the whole limit
            released = self._retrying(
                "release", lambda: self.store.release(claim.job_id, self.id, claim.attempt)
            )
            log.info("worker %s %s job %s", self.id, "released" if released else "lost", claim.job_id)
            return
        if reason == "shutdown":
            log.info("worker %s: job %s ended before the shutdown reached its solve", self.id, claim.job_id)
        final = _final_progress(plan, active.latest)
        status = self._retrying(
            "finish",
            lambda: self.store.finish(claim.job_id, self.id, claim.attempt, plan, final, model_cells),
        )
        if status is None:
            log.warning(
                "worker %s: finishing job %s was refused (lease lost, or recorded by an earlier try)",
                self.id,
                claim.job_id,
            )
        else:
            log.info("worker %s: job %s %s (objective %s)", self.id, claim.job_id, status, plan.objective)

    def _fail(self, claim: Claim, error: str) -> None:
        if not self._retrying("fail", lambda: self.store.fail(claim.job_id, self.id, claim.attempt, error)):
            log.warning("worker %s: failing job %s was refused (lease lost)", self.id, claim.job_id)

    # -- database outages --------------------------------------------------------------------------------

    def _retrying(self, what: str, call: Callable[[], T]) -> T:
        """``call()``, retried while the database is away, for up to :data:`FINAL_WRITE_RETRY_S`.

        The first failure is logged (one line), and the success after it; the tries between are not.
        """
        deadline = time.monotonic() + FINAL_WRITE_RETRY_S
        pause = 0.05
        tries = 0
        while True:
            tries += 1
            try:
                result = call()
            except StoreUnavailable as error:
                if time.monotonic() + pause > deadline:
                    raise
                if tries == 1:
                    log.warning("worker %s: database unavailable (%s): %s; retrying", self.id, what, error)
                time.sleep(pause)
                pause = min(pause * 2, 1.0)
                continue
            if tries > 1:
                log.info("worker %s: %s went through after %d tries", self.id, what, tries)
            return result

    def _db_failed(self, outage: _Outage, what: str, error: StoreUnavailable) -> None:
        """Note a failed database call: an outage's first is logged (one line); the claim loop backs off."""
        if outage.failed():
            log.warning("worker %s: database unavailable (%s): %s; retrying", self.id, what, error)
        if outage is self._loop_outage:
            self._backoff = min(max(self._backoff * 2, 0.1), MAX_BACKOFF_S)

    def _db_ok(self, outage: _Outage) -> None:
        lasted = outage.ended()
        if outage is self._loop_outage:
            self._backoff = self.settings.worker_poll_s
        if lasted is not None:
            log.info("worker %s: database reachable again after %.1f s", self.id, lasted)

    # -- the monitor thread ------------------------------------------------------------------------------

    def _monitor(self) -> None:
        settings = self.settings
        tick = min(settings.cancel_poll_s, settings.heartbeat_s)
        next_beat = 0.0
        while not self._monitor_done.wait(tick):
            if self._orphaned() and not self.stopping:
                log.warning("worker %s: supervisor is gone, shutting down", self.id)
                self.request_stop()
            active = self._active
            now = time.monotonic()
            try:
                if now >= next_beat:
                    next_beat = now + settings.heartbeat_s
                    self.store.touch_worker(self.id, active.claim.job_id if active else None)
                    if active is not None:
                        c = active.claim
                        self._apply(
                            active, self.store.heartbeat(c.job_id, self.id, c.attempt, settings.lease_s)
                        )
                elif active is not None:
                    c = active.claim
                    self._apply(active, self.store.lease_state(c.job_id, self.id, c.attempt))
                if active is not None:
                    self._flush_progress(active, now)
                self._db_ok(self._monitor_outage)
            except StoreUnavailable as error:  # keep the solve going, the next tick retries
                self._db_failed(self._monitor_outage, "heartbeat", error)
            except Exception:  # the monitor thread's outermost loop: a bug here must not stop the heartbeat
                log.exception("worker %s: monitor tick failed", self.id)

    def _apply(self, active: _ActiveJob, state: LeaseState) -> None:
        if self._active is not active:
            return  # the job finished while we asked
        if not state.held:
            active.request_stop("lost")
        elif state.cancel_requested:
            active.request_stop("cancel")

    def _flush_progress(self, active: _ActiveJob, now: float) -> None:
        with active.lock:
            latest, version = active.latest, active.latest_version
        if latest is None or version == active.written_version:
            return
        if now - active.last_write < self.settings.progress_interval_s:
            return
        c = active.claim
        if self.store.write_progress(c.job_id, self.id, c.attempt, progress_dict(latest)):
            active.written_version = version
            active.last_write = now
        elif self._active is active:
            active.request_stop("lost")


def _final_progress(plan: Plan, latest: Progress | None) -> dict[str, Any]:
    return {
        "objective": plan.objective,
        "bound": plan.bound,
        "gap": plan.gap,
        "elapsed_s": plan.solve_seconds,
        "solutions": latest.solutions if latest is not None else (1 if plan.agents else 0),
    }


def _planner_solve(problem: Problem, options: Options, **kwargs: Any) -> Plan:
    return solve(problem, options, **kwargs)


STOP_SIGNALS = frozenset({signal.SIGTERM, signal.SIGINT})


def _signal_taker() -> Callable[[Callable[[int], None]], None]:
    """Block :data:`STOP_SIGNALS` in this thread (and so in every thread started after it) and return a
    function that starts a daemon thread calling its handler with each one as it arrives.

    Not ``signal.signal``: a Python handler runs in the main thread only, between two bytecodes, and with
    two or more CP-SAT workers the main thread sits in CP-SAT's C++ search for the whole solve (CP-SAT's
    own threads make its callbacks), so a SIGTERM waited for the solve's end. Past the supervisor's grace
    the worker was killed with the attempt spent, and a third restart failed the job as "abandoned"
    (docs/design.md §6.4). ``sigwait`` on a thread of its own takes the signal at once, whatever the main
    thread is doing. The handler is also installed the usual way: it is what runs without
    ``pthread_sigmask`` (not POSIX), or should a thread started before this one take a signal.
    """
    blocking = hasattr(signal, "pthread_sigmask")
    if blocking:
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)

    def start(handler: Callable[[int], None]) -> None:
        for signum in STOP_SIGNALS:
            signal.signal(signum, lambda number, _frame: handler(number))
        if not blocking:
            return

        def take() -> None:
            while True:
                handler(signal.sigwait(STOP_SIGNALS))

        threading.Thread(target=take, name="catplan-signals", daemon=True).start()

    return start


# -- processes ---------------------------------------------------------------------------------------------


def run_worker_process(settings: Settings | None = None, parent_pid: int | None = None) -> None:
    """Run one worker loop in this process until SIGTERM or SIGINT (the unit the supervisor spawns).

    With ``parent_pid`` the worker also stops once its parent process is no longer that one.
    """
    # First, before any thread exists: every thread made later inherits the blocked signals.
    take_signals = _signal_taker()
    settings = settings or Settings()
    configure_logging(settings.log_level, f"worker-{os.getpid()}")
    # Import the encodings (OR-Tools: about a second) beside registering, so that readiness is not delayed
    # by it; the worker claims no job before it ends, so that no job's time limit pays for it.
    preload = threading.Thread(target=load_encodings, name="catplan-preload", daemon=True)
    preload.start()
    prepare_database(settings)
    engine = make_engine(settings)
    store = Store(
        engine, max_attempts=settings.max_attempts, webhook_retry_for_s=settings.webhook_retry_for_s
    )
    worker = Worker(store, settings, parent_pid=parent_pid, preload=preload)

    def on_signal(signum: int) -> None:
        log.info("worker %s got %s: finishing up", worker.id, signal.Signals(signum).name)
        worker.request_stop()

    take_signals(on_signal)
    try:
        worker.run()
    finally:
        store.close()
        engine.dispose()
