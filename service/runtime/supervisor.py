"""Keeps N worker processes alive: spawns them, restarts the ones that die, stops them all on shutdown.

Each worker is a fresh interpreter (``python -m service.runtime.worker_main``), not a fork of the server, so
it shares no state with the API but the database (issue 4: "spawned, not forked"); the settings reach it as
``CATPLAN_*`` variables (:meth:`Settings.to_env`). A worker that dies (a crash, ``kill -9``, the OOM killer)
is restarted after a back-off that doubles while workers keep dying young; the job it held is reclaimed by
any worker once its lease expires. :meth:`Supervisor.stop` sends SIGTERM (workers release their jobs), waits
``grace`` seconds, then kills what is left.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import FrameType

from service.jobs.migrations import prepare_database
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


@dataclass
class _Slot:
    index: int
    process: subprocess.Popen[bytes] | None = None
    started: float = 0.0
    backoff: float = MIN_BACKOFF_S
    restart_at: float = 0.0
    restarts: int = 0
    history: list[int] = field(default_factory=list)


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
        """Spawn every worker."""
        with self._lock:
            for slot in self._slots:
                self._spawn(slot)

    def poll(self) -> None:
        """Restart workers that exited (after their back-off)."""
        with self._lock:
            if self._stopped:
                return
            now = time.monotonic()
            for slot in self._slots:
                proc = slot.process
                if proc is not None and proc.poll() is None:
                    continue
                if proc is not None:
                    lived = now - slot.started
                    slot.backoff = (
                        MIN_BACKOFF_S if lived >= HEALTHY_AFTER_S else min(slot.backoff * 2, MAX_BACKOFF_S)
                    )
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
