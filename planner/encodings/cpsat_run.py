"""Running CP-SAT on a built model for the ``cpsat`` encoding (docs/design.md §4.1): the solver's
parameters (:func:`_parameters`, :func:`_apply`), one solve with its stop watcher and progress reports
(:func:`_solve`), the conflicting required tasks of an infeasible model (:func:`_conflict`), and the
everyone-stays answer when no solve found a plan (:func:`_stay_put`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ortools.sat.python import cp_model

from planner.encodings.base import (
    Progress,
    ProgressCallback,
    ProgressThrottle,
    RawSolution,
    SolveParams,
    StopCheck,
    StopWatcher,
    gap_of,
    integral_bound,
)
from planner.encodings.cpsat_config import (
    BACKEND,
    REPEATED_PARAMETERS,
    CpsatConfig,
    Lit,
    ParamValue,
    SearchStats,
)
from planner.encodings.cpsat_model import _acyclic, _Builder, _evaluation
from planner.errors import SolveError

# One logger for the whole encoding, as before it was split into modules.
log = logging.getLogger("planner.encodings.cpsat")


@dataclass
class _Run:
    """One CP-SAT solve: its status, the solver holding the response, and whether the user stopped it."""

    status: Any
    solver: cp_model.CpSolver
    user_stopped: bool

    @property
    def has_solution(self) -> bool:
        return bool(self.status in (cp_model.OPTIMAL, cp_model.FEASIBLE))


SOLVE_MARGIN_S_PER_VARIABLE = 15e-6
"""On big models CP-SAT stops later than its time limit, by more than the 5% the team model's search leaves
(``cpsat.SOLVE_SHARE``): once its main search has started, a stop (the limit or ``stop_search``) waited
1.6-4.2 s on 20 agents (270k variables, one worker; limits of 6 and 12 s) and 4.2-8.9 s on 50 agents (600k
variables, limits of 12.5-14.3 s; one worker and a required task, or two workers), measured with the solve
alone and inside the team solve (12 s ended at 14.5-16.2 s, 14 s at 21.2-21.9 s). A neighbourhood step's
model at the size caps (346k variables, 2026-12-24) did the same: limits of 4 and 6 s took 6.3 and 9.4 s;
and loading it alone took 0.55-0.9 s whatever the limit (0.01 to 1 s). So the search of a model of more
than ``SOLVE_MARGIN_FROM_VARIABLES`` variables must end this much per variable before the limit (4 s and
9 s at those sizes, 5.2 s for that step)."""

SOLVE_MARGIN_FROM_VARIABLES = 150_000
"""Models up to this size keep the 95% share alone: the overrun was measured on bigger ones only (where
presolve is off, ``CpsatConfig.presolve_max_variables``), and on small models the margin would take most of
a short limit (a 1 s quick solve of 8k variables would lose an eighth of it)."""


def _search_margin_s(n_variables: int) -> float:
    """How long before its deadline the search of a model of ``n_variables`` must be told to end: the margin
    per variable above ``SOLVE_MARGIN_FROM_VARIABLES``, else none. The team model's search
    (``cpsat._search_deadline``) and the neighbourhood search's steps (bench/README.md, "The neighbourhood
    steps' margin") both keep it."""
    return SOLVE_MARGIN_S_PER_VARIABLE * n_variables if n_variables > SOLVE_MARGIN_FROM_VARIABLES else 0.0


def _solve(
    phase: str,
    model: cp_model.CpModel,
    parameters: Mapping[str, ParamValue],
    deadline: float,
    reporter: _ProgressReporter,
    stop: StopCheck | None,
    give_up: float | None,
    stats: SearchStats,
    hand_over: Callable[[], bool] | None = None,
) -> _Run:
    """Solve ``model`` until ``deadline``, ``stop``, (``give_up``) a time with no solution found yet, or
    (``hand_over``) once that returns True (polled every 0.1 s, as ``stop`` is)."""
    solver = cp_model.CpSolver()
    _apply(solver, {**parameters, "max_time_in_seconds": max(0.01, deadline - time.perf_counter())})
    found_before = reporter.solutions
    user_stopped = False

    def should_stop() -> bool:
        nonlocal user_stopped
        if stop is not None and stop():
            user_stopped = True
            return True
        if hand_over is not None and hand_over():
            return True
        return give_up is not None and reporter.solutions == found_before and time.perf_counter() > give_up

    watched = stop is not None or give_up is not None or hand_over is not None
    if hand_over is not None:
        reporter.forget_bound()
        solver.best_bound_callback = reporter.on_bound
    with StopWatcher(should_stop if watched else None, solver.stop_search):
        status = solver.solve(model, reporter)
    stats.phases.append(f"{phase}:{solver.status_name(status)}")
    stats.wall_s += solver.wall_time
    stats.deterministic_s += solver.deterministic_time
    stats.conflicts += solver.num_conflicts
    stats.branches += solver.num_branches
    log.debug(
        "cpsat %s phase: %s in %.3f s wall, %.3f deterministic, %d conflicts",
        phase,
        solver.status_name(status),
        solver.wall_time,
        solver.deterministic_time,
        solver.num_conflicts,
    )
    if status == cp_model.MODEL_INVALID:
        raise SolveError(f"internal error: invalid CP-SAT model: {model.validate()}")
    return _Run(status, solver, user_stopped)


def _conflict(
    builder: _Builder,
    solver: cp_model.CpSolver,
    parameters: Mapping[str, ParamValue],
    deadline: float,
    stop: StopCheck | None,
) -> list[str]:
    """A set of required task ids that cannot hold together, none removable (docs/design.md §10.3).

    Starts from CP-SAT's ``SufficientAssumptionsForInfeasibility`` (all required tasks if it gives none),
    then drops each id in turn and keeps it out when the rest is still infeasible. Without any required task
    the model is feasible (everyone may stay put), so one id left is a conflict on its own. When the time runs
    out the set found so far is returned: still proven conflicting, perhaps not minimal.
    """
    by_index = {lit.index: task_id for task_id, lit in builder.assumed}
    core = [by_index[i] for i in solver.sufficient_assumptions_for_infeasibility() if i in by_index]
    lits = dict(builder.assumed)
    core = core or list(lits)
    i = 0
    while i < len(core) and len(core) > 1:
        trial = core[:i] + core[i + 1 :]
        model = _acyclic(builder.model.clone())
        model.clear_assumptions()
        model.add_assumptions([lits[task_id] for task_id in trial])
        check = cp_model.CpSolver()
        left = deadline - time.perf_counter()
        if left <= 0 or (stop is not None and stop()):
            return core  # infeasible as it stands; not shown minimal in time
        _apply(check, {**parameters, "max_time_in_seconds": left, "stop_after_first_solution": True})
        status = check.solve(model)
        if status == cp_model.INFEASIBLE:
            core = trial
        else:
            i += 1  # feasible without it (or not proven otherwise in time): it stays in the conflict
    log.debug("required tasks in conflict: %s", core)
    return core


def _stay_put(
    builder: _Builder, reporter: _ProgressReporter, parameters: dict[str, ParamValue]
) -> RawSolution:
    """No solve produced a solution (stopped or out of time early): every agent staying put, scored by the
    evaluator, unless it breaks a required task (then no plan)."""
    trajectories = [agent.stay_path(builder.horizon) for agent in builder.problem.agents]
    scored = _evaluation(builder.problem, builder.params, trajectories)
    if scored.unmet_required:
        return RawSolution("unknown", None, None, None, reporter.solutions, BACKEND, parameters)
    return RawSolution(
        "feasible", trajectories, scored.objective, None, reporter.solutions + 1, BACKEND, parameters
    )


def _bound(solver: cp_model.CpSolver) -> float | None:
    """The solver's bound on the objective, as an integer (:func:`integral_bound`), or None."""
    return integral_bound(float(solver.best_objective_bound))


def _parameters(params: SolveParams, config: CpsatConfig) -> dict[str, ParamValue]:
    """The CP-SAT parameters of a solve: time limit, workers and seed from ``params``, then the config's."""
    chosen: dict[str, ParamValue] = {
        "max_time_in_seconds": params.time_limit_s,
        "num_workers": params.num_workers,
        "random_seed": params.random_seed,
    }
    subsolvers = config.portfolio.get(params.num_workers)
    if subsolvers:
        chosen["subsolvers"] = subsolvers
    chosen.update(config.solver_parameters)
    return chosen


def _apply(solver: cp_model.CpSolver, parameters: Mapping[str, ParamValue]) -> None:
    for name, value in parameters.items():
        if name in REPEATED_PARAMETERS:
            values = [part.strip() for part in str(value).split(",") if part.strip()]
            text = " ".join(f'{name}: "{part}"' for part in values)
        else:
            # The text format takes every field kind alike, enums by name ("search_branching: FIXED_SEARCH").
            text = f"{name}: {str(value).lower() if isinstance(value, bool) else value}"
        if not solver.parameters.merge_text_format(text):
            raise SolveError(f"invalid CP-SAT parameter {name} = {value!r}")


# -- anytime reporting ---------------------------------------------------------------------------------------


class _ProgressReporter(cp_model.CpSolverSolutionCallback):
    """Reports each new incumbent to ``on_progress`` through a :class:`ProgressThrottle`: the first at once,
    then at most one per ``PROGRESS_INTERVAL_S``, and :meth:`flush` sends the last one held back."""

    def __init__(
        self, on_progress: ProgressCallback | None, started: float, tasks: Sequence[Lit] = ()
    ) -> None:
        super().__init__()
        self._throttle = ProgressThrottle(on_progress) if on_progress is not None else None
        self._started = started
        self._lock = threading.Lock()
        self.solutions = 0
        self._tasks = [lit for lit in tasks if not isinstance(lit, bool)]
        self._sure = sum(lit is True for lit in tasks)
        self._satisfied = 0
        self._objective: int | None = None
        self._bound: float | None = None

    def on_solution_callback(self) -> None:
        objective = round(self.objective_value)
        bound = integral_bound(float(self.best_objective_bound), objective)
        elapsed = time.perf_counter() - self._started
        satisfied = self._sure + sum(bool(self.boolean_value(lit)) for lit in self._tasks)
        with self._lock:  # counted and relayed in one step, so that the reports keep their order
            self.solutions += 1
            self._satisfied, self._objective = satisfied, objective
            self._tighten(bound)  # a solution without a bound keeps the one known (on_bound's)
            if self._throttle is not None:
                progress = Progress(objective, bound, gap_of(objective, bound), elapsed, self.solutions)
                self._throttle(progress)

    def on_bound(self, bound: float) -> None:
        """CP-SAT's ``best_bound_callback``: the bound moves between solutions too (a search closing in on its
        proof finds no new one)."""
        with self._lock:
            self._tighten(integral_bound(bound))

    def _tighten(self, bound: float | None) -> None:
        """Keep the tighter of ``bound`` and the one known (None: none new); the caller holds the lock."""
        if bound is not None:
            self._bound = bound if self._bound is None else min(bound, self._bound)

    def forget_bound(self) -> None:
        """Drop the bound (a new phase's model: the last one's bound is not this one's)."""
        with self._lock:
            self._bound = None

    def standing(self) -> tuple[int, int | None]:
        """The last incumbent's satisfied tasks (of the ``tasks`` given; 0 before the first) and how far the
        bound is above its objective (None before the first incumbent, or without a bound), read together."""
        with self._lock:
            if self._objective is None or self._bound is None:
                return self._satisfied, None
            return self._satisfied, round(self._bound) - self._objective

    def flush(self) -> None:
        """Report the last incumbent if throttling held it back, so the stream ends on the final one."""
        if self._throttle is not None:
            self._throttle.flush()
