"""What every encoding takes and returns, so :mod:`planner.solve` can treat them alike."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

RawStatus = Literal["optimal", "feasible", "infeasible", "unknown"]


@dataclass(frozen=True)
class Progress:
    """An anytime report: the incumbent so far and the proven bound."""

    objective: int | None
    bound: float | None
    gap: float | None
    elapsed_s: float
    solutions: int


ProgressCallback = Callable[[Progress], None]
StopCheck = Callable[[], bool]
"""Polled by the encoding (at least every 0.2 s); returning True stops the search, keeping the incumbent."""

PROGRESS_INTERVAL_S = 0.25
"""The least time between two progress reports a caller of :func:`planner.solve.solve` receives."""


class BuildInterrupted(Exception):
    """Raised inside a model build (of either encoding) once the time limit has passed or a stop was asked
    for."""


def build_check(
    deadline: float,
    stop: StopCheck | None,
    late: type[BuildInterrupted] = BuildInterrupted,
    clock: Callable[[], float] = time.perf_counter,
) -> Callable[[], None]:
    """A check for the build loops: raises ``late`` once ``clock()`` passes ``deadline``, BuildInterrupted
    once ``stop()`` says so.

    ``stop`` is polled at most every 50 ms (it may take a lock); the clock on every call.
    """
    polled = [0.0]

    def check() -> None:
        now = clock()
        if now > deadline:
            raise late("time limit reached while building the model")
        if stop is not None and now - polled[0] >= 0.05:
            polled[0] = now
            if stop():
                raise BuildInterrupted("stop requested while building the model")

    return check


class ProgressThrottle:
    """Relays progress reports to ``on_progress``: the first at once, then at most one per ``interval_s``.

    A report that comes sooner is held back: the next report that is due replaces it, and :meth:`flush`
    sends it if none came, so the stream ends on the last one. An encoding throttles its own solver's
    reports, but a solve made of several (a quick solve, then another, docs/design.md §4.1) has several
    such streams; this one, around the whole solve, keeps the caller's interval across their seams.
    Thread-safe (CP-SAT reports from its own threads).
    """

    def __init__(
        self,
        on_progress: ProgressCallback,
        interval_s: float = PROGRESS_INTERVAL_S,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self._on_progress = on_progress
        self._interval_s = interval_s
        self._clock = clock if clock is not None else time.perf_counter
        self._last: float | None = None
        self._pending: Progress | None = None
        self._lock = threading.Lock()

    def __call__(self, progress: Progress) -> None:
        with self._lock:
            now = self._clock()
            if self._last is not None and now - self._last < self._interval_s:
                self._pending = progress
                return
            self._last, self._pending = now, None
            self._on_progress(progress)

    def flush(self) -> None:
        """Send the report held back, if any."""
        with self._lock:
            if self._pending is not None:
                self._last = self._clock()
                self._on_progress(self._pending)
                self._pending = None


@dataclass(frozen=True)
class SolveParams:
    """Solver parameters, already resolved (no None left) by :mod:`planner.solve`."""

    time_limit_s: float
    random_seed: int
    num_workers: int
    collaboration: bool
    M: int
    warm_start: Mapping[int, Sequence[int]] = field(default_factory=dict)
    """Per agent position, a motion-feasible trajectory consistent with the history (docs/design.md §9): the
    search's hint (:func:`planner.replan.warm_trajectories` made it)."""


@dataclass
class RawSolution:
    """An encoding's answer: node indices per agent (in problem.agents order) at times 0..T_p."""

    status: RawStatus
    trajectories: list[list[int]] | None
    objective: int | None
    bound: float | None
    solutions: int
    backend: str
    parameters: dict[str, str | int | float | bool] = field(default_factory=dict)
    conflict: list[str] | None = None
    """With status ``infeasible``: required task ids that cannot all hold together (docs/design.md §10.3)."""


NO_BOUND = 1e30
"""A solver bound this large or larger stands for "no bound" (an infinity in effect)."""


def integral_bound(bound: float, objective: int | None = None) -> float | None:
    """A solver's bound on the objective, rounded down to an integer: every objective value is one (M, rho_j,
    J_j and the team tasks' weights are integers, docs/design.md §3.3), and the solver's float may carry a
    rounding error on either side of the integer it stands for (CP-SAT reported 198.99999999999997 with an
    optimum of 199 on a small instance). Never below ``objective`` (a plan's exact score cannot exceed a
    valid bound); None where the solver has no bound (not finite, or at least :data:`NO_BOUND`)."""
    if not math.isfinite(bound) or abs(bound) >= NO_BOUND:
        return None
    tightened = float(math.floor(bound + 1e-6))
    return tightened if objective is None else max(tightened, float(objective))


def gap_of(objective: int | None, bound: float | None) -> float | None:
    """Relative gap ``(bound - objective) / max(1, |objective|)``, clipped at 0."""
    if objective is None or bound is None:
        return None
    return max(0.0, (bound - objective) / max(1.0, abs(objective)))


class StopWatcher:
    """Runs ``on_stop`` from a daemon thread once ``stop()`` returns True (polled every ``interval`` s).

    Solvers' own callbacks fire only on new solutions; a cooperative stop must also work while the search
    finds nothing, so this polls on the side. Use as a context manager around the solve call.
    """

    def __init__(self, stop: StopCheck | None, on_stop: Callable[[], None], interval: float = 0.1) -> None:
        self._stop = stop
        self._on_stop = on_stop
        self._interval = interval
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self.triggered = False

    def __enter__(self) -> StopWatcher:
        if self._stop is not None:
            self._thread = threading.Thread(target=self._run, name="catplan-stop-watcher", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        assert self._stop is not None
        while not self._done.wait(self._interval):
            if self._stop():
                self.triggered = True
                self._on_stop()
                return

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join()
