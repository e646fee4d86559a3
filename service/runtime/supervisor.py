"""Keeps N worker processes alive: spawns them, restarts the ones that die, stops them all on shutdown.

Each worker is a fresh interpreter (``python -m service.runtime.worker_main``), not a fork of the server, so
it shares no state with the API but the database (issue 4: "spawned, not forked"); the settings reach it as
``CATPLAN_*`` variables (:meth:`Settings.to_env`). A worker that dies (a crash, ``kill -9``, the OOM killer)
is restarted after a back-off that doubles while workers keep dying young; the job it held is reclaimed by
any worker once its lease expires. :meth:`Supervisor.stop` sends SIGTERM (workers release their jobs), waits
``grace`` seconds, then kills what is left.

**Memory bound** (``CATPLAN_WORKER_MEMORY_MB``, issue 13). A watchdog thread reads every worker's resident
set size from ``/proc/<pid>/statm`` every :data:`WATCH_INTERVAL_S`; a worker above the bound is killed with
SIGKILL and the supervisor settles its job at once (:meth:`Store.abandon_worker_jobs`): queued again, the
attempt spent, or failed with the reason ("exceeded the worker memory bound ...") once it had
``max_attempts`` claims. The host and the other workers carry on, and the slot is restarted without
back-off. A watchdog rather than ``setrlimit(RLIMIT_AS)`` in the worker: the address-space limit counts
what OR-Tools' solver threads reserve but never touch (a glibc arena of 64 MiB per thread, thread stacks),
so a bound tight enough to protect the host refuses harmless reservations, and an allocation that fails
inside the solver's C++ code aborts the process without a reason anyone can read; ``RLIMIT_RSS`` is not
enforced by Linux, and cgroups need privileges the service does not have. The resident size is what
actually takes a host down, and only the supervisor can kill a process and still record why.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import FrameType

from service.jobs.db import make_engine
from service.jobs.migrations import prepare_database
from service.jobs.store import Store, StoreUnavailable
from service.runtime.logs import configure_logging
from service.settings import SECRET_FIELDS, Settings

log = logging.getLogger(__name__)

WORKER_MODULE = "service.runtime.worker_main"
"""What a worker process runs: ``python -m service.runtime.worker_main``."""
PARENT_PID_ENV = "CATPLAN_WORKER_PARENT_PID"
"""Set for every spawned worker: it exits when its parent is no longer this process."""

MIN_BACKOFF_S = 0.5
MAX_BACKOFF_S = 30.0
HEALTHY_AFTER_S = 30.0
"""A worker that ran this long before dying is restarted without back-off."""
WATCH_INTERVAL_S = 0.1
"""How often the memory watchdog reads the workers' resident size (a model build can grow 50 MiB/s)."""
PAGE_SIZE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def resident_bytes(pid: int) -> int | None:
    """The resident set size of process ``pid`` (None if it is gone or /proc is not there)."""
    try:
        with open(f"/proc/{pid}/statm", encoding="ascii") as statm:
            return int(statm.read().split()[1]) * PAGE_SIZE
    except (OSError, ValueError, IndexError):
        return None


@dataclass
class _Slot:
    index: int
    process: subprocess.Popen[bytes] | None = None
    started: float = 0.0
    backoff: float = MIN_BACKOFF_S
    restart_at: float = 0.0
    restarts: int = 0
    history: list[int] = field(default_factory=list)
    memory_killed: bool = False
    settling: bool = False
    """Killed over the memory bound, its job being settled: :meth:`Supervisor.poll` leaves the slot alone
    until :meth:`Supervisor.check_memory` has decided whose fault the kill was (the job's: restart at once; an
    idle young worker's: back off)."""


class Supervisor:
    """Runs ``count`` worker processes for ``settings``; :meth:`poll` restarts dead ones."""

    def __init__(self, settings: Settings, count: int, command: Sequence[str] | None = None) -> None:
        self.settings = settings
        self.count = count
        self.command = list(command) if command else [sys.executable, "-m", WORKER_MODULE]
        self._slots = [_Slot(i) for i in range(count)]
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        self._stopped = False
        self._watchdog: threading.Thread | None = None
        self._store: Store | None = None

    def _env(self) -> dict[str, str]:
        secrets = {f"CATPLAN_{name.upper()}" for name in SECRET_FIELDS}
        env = {k: v for k, v in os.environ.items() if k not in secrets}
        env.update(self.settings.to_env())
        env[PARENT_PID_ENV] = str(os.getpid())
        return env

    def _spawn(self, slot: _Slot) -> None:
        slot.process = subprocess.Popen(self.command, env=self._env(), stdin=subprocess.DEVNULL)
        slot.started = time.monotonic()
        slot.history.append(slot.process.pid)
        log.info("worker slot %d: started pid %d", slot.index, slot.process.pid)

    def start(self) -> None:
        """Spawn every worker (and the memory watchdog, if the memory is bounded)."""
        with self._lock:
            for slot in self._slots:
                self._spawn(slot)
        if self.settings.worker_memory_mb > 0 and self._watchdog is None:
            self._watchdog = threading.Thread(target=self._watch, name="catplan-memory-watchdog", daemon=True)
            self._watchdog.start()

    # -- the memory bound ----------------------------------------------------------------------------------

    def _watch(self) -> None:
        while not self._done.wait(WATCH_INTERVAL_S):
            try:
                self.check_memory()
            except Exception:  # the watchdog's outermost loop: keep watching whatever one check did
                log.exception("memory watchdog check failed")

    def check_memory(self) -> list[int]:
        """Kill the workers above the memory bound and settle their jobs; the pids killed."""
        limit = self.settings.worker_memory_mb * 2**20
        over: list[tuple[int, int, _Slot, float]] = []
        with self._lock:
            if self._stopped:
                return []
            for slot in self._slots:
                proc = slot.process
                if proc is None or proc.poll() is not None:
                    continue
                rss = resident_bytes(proc.pid)
                if rss is not None and rss > limit:
                    with contextlib.suppress(ProcessLookupError):
                        proc.kill()
                    proc.wait()
                    slot.settling = True
                    over.append((proc.pid, rss, slot, time.monotonic() - slot.started))
        for pid, rss, slot, lived in over:
            reason = (
                f"the worker exceeded the memory bound of {self.settings.worker_memory_mb} MiB "
                f"(CATPLAN_WORKER_MEMORY_MB): killed at {rss // 2**20} MiB"
            )
            log.warning("worker pid %d killed: %s", pid, reason)
            # Over the bound within seconds of its start, holding no job: the bound is below what an idle
            # worker takes, not a job's fault. Restarting at once looped forever (a new worker every 3 s)
            # while every job failed; the back-off grows as after a crash instead. Decided before poll() may
            # restart the slot: deciding after let a poll in between take the kill as a job's and reset the
            # back-off to the minimum. Whatever the settling raised, the slot is released to poll() again.
            idle = False
            try:
                idle = self._settle(pid, reason) == [] and lived < HEALTHY_AFTER_S
            finally:
                with self._lock:
                    slot.memory_killed, slot.settling = not idle, False
            if idle:
                log.error(
                    "worker pid %d went over the memory bound of %d MiB %.1f s after its start, holding no "
                    "job: CATPLAN_WORKER_MEMORY_MB is below an idle worker's size (%d MiB here); raise it",
                    pid,
                    self.settings.worker_memory_mb,
                    lived,
                    rss // 2**20,
                )
        return [pid for pid, _, _, _ in over]

    def _settle(self, pid: int, reason: str) -> list[str] | None:
        """Queue again (or fail) the job the killed worker ``pid`` held, without waiting for its lease; the
        jobs settled, or None if the database did not answer."""
        try:
            if self._store is None:
                settings = self.settings
                self._store = Store(
                    make_engine(settings),
                    max_attempts=settings.max_attempts,
                    webhook_retry_for_s=settings.webhook_retry_for_s,
                )
            settled = self._store.abandon_worker_jobs(f"{socket.gethostname()}:{pid}:", reason)
        except (
            StoreUnavailable
        ) as error:  # its lease lapses instead and the job is reclaimed as after a crash
            log.warning("could not record why worker pid %d was killed: %s", pid, error)
            return None
        for job_id in settled:
            log.warning("job %s: %s", job_id, reason)
        return settled

    def poll(self) -> None:
        """Restart workers that exited (after their back-off)."""
        with self._lock:
            if self._stopped:
                return
            now = time.monotonic()
            for slot in self._slots:
                proc = slot.process
                if slot.settling or (proc is not None and proc.poll() is None):
                    continue
                if proc is not None:
                    lived = now - slot.started
                    healthy = (
                        lived >= HEALTHY_AFTER_S or slot.memory_killed
                    )  # the job's fault, not the worker's
                    slot.memory_killed = False
                    slot.backoff = MIN_BACKOFF_S if healthy else min(slot.backoff * 2, MAX_BACKOFF_S)
                    slot.restart_at = now + slot.backoff
                    log.warning(
                        "worker slot %d: pid %d exited with %s after %.1f s; restarting in %.1f s",
                        slot.index,
                        proc.pid,
                        proc.returncode,
                        lived,
                        slot.backoff,
                    )
                    slot.process = None
                if now >= slot.restart_at:
                    slot.restarts += 1
                    self._spawn(slot)

    def pids(self) -> list[int]:
        """Pids of the workers running now."""
        with self._lock:
            return [s.process.pid for s in self._slots if s.process is not None and s.process.poll() is None]

    def start_background(self, interval: float = 0.5) -> None:
        """Spawn the workers and restart them from a daemon thread every ``interval`` seconds."""
        self.start()

        def loop() -> None:
            while not self._done.wait(interval):
                try:
                    self.poll()
                except Exception:  # keep supervising whatever one restart did
                    log.exception("supervisor poll failed")

        self._thread = threading.Thread(target=loop, name="catplan-supervisor", daemon=True)
        self._thread.start()

    def stop(self, grace: float) -> None:
        """SIGTERM every worker, wait up to ``grace`` seconds, SIGKILL the rest."""
        with self._lock:
            self._stopped = True
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._watchdog is not None:
            self._watchdog.join(timeout=5)
        running = [s.process for s in self._slots if s.process is not None and s.process.poll() is None]
        for proc in running:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for proc in running:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("worker pid %d did not stop within %.1f s: killing it", proc.pid, grace)
                proc.kill()
                proc.wait()
        if self._store is not None:
            self._store.engine.dispose()
        log.info("all workers stopped")


def run_workers(concurrency: int, settings: Settings | None = None) -> None:
    """Run ``concurrency`` supervised worker processes against the configured database until SIGTERM/SIGINT.

    This is ``catplan worker``: no API, only workers (typically against PostgreSQL via ``DATABASE_URL``).
    """
    settings = settings or Settings()
    configure_logging(settings.log_level, "supervisor")
    prepare_database(settings)
    supervisor = Supervisor(settings, concurrency)
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("supervisor got %s: stopping workers", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    supervisor.start()
    try:
        while not stop.wait(0.5):
            supervisor.poll()
    finally:
        supervisor.stop(settings.shutdown_grace_s)
