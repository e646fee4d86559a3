"""One entry point for solving: pick the encoding, run it anytime, verify the plan, build the Plan.

Every plan an encoding returns is re-scored by the reference evaluator (docs/design.md §4.3: "such a plan is
a bug, never a result"); a disagreement raises :class:`VerificationError` with both numbers.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from importlib.metadata import version

from planner.encodings.base import (
    Progress,
    ProgressCallback,
    ProgressThrottle,
    RawSolution,
    SolveParams,
    StopCheck,
    gap_of,
)
from planner.errors import SolveError, TrajectoryError, VerificationError
from planner.evaluator import evaluate
from planner.plan import AgentPlan, Plan, SolverInfo
from planner.problem import Encoding, Options, Problem
from planner.replan import warm_trajectories

log = logging.getLogger(__name__)

DEFAULT_NUM_WORKERS = 1
"""CP-SAT threads when the problem does not say, for teams of up to :data:`SMALL_TEAM` agents. One worker
searches the same way each time for a given ``random_seed``, so a plan proven within its limit is reproduced
by its reported parameters (a solve cut by the wall-clock limit may end elsewhere); two do not. (Measured,
bench/README.md: CP-SAT's own lists of 2, 4 and 8 workers were 1.8 to 7 times slower on the case study than 1;
2 workers with the core-based search, ``CpsatConfig.portfolio``, prove it 2-4x faster, and a client that
prefers that sets ``num_workers`` to 2.)"""
SMALL_TEAM = 5
LARGE_TEAM_WORKERS = 2
"""CP-SAT threads for larger teams: two, the core-based search as the full-problem solver and CP-SAT's
heuristics on the second thread (``CpsatConfig.portfolio``). Measured with ``bench/team_scale.py --encodings
default:1 default:2 cpsat-portfolio:2`` (bench/README.md): on 6- and 10-agent teams the two close most of the
gap that one leaves open."""


def workers_for(problem: Problem, encoding: Encoding | None = None) -> int:
    """The number of CP-SAT workers for ``problem`` (solved with ``encoding``, by default its options') when
    its options do not set one (measured by size)."""
    chosen = problem.options.encoding if encoding is None else encoding
    return default_workers(len(problem.agents), chosen, bool(problem.required_ids()))


def default_workers(n_agents: int, encoding: Encoding = "cpsat", required: bool = False) -> int:
    """The solver threads a problem of ``n_agents`` gets when its options do not say: measured per team size
    for ``cpsat``; one for ``paper`` (SCIP through pywraplp solves on one thread) and for a problem with
    ``required`` tasks (docs/design.md §10.3: they are CP-SAT assumptions, and with assumptions CP-SAT
    searches on one thread whatever it is given, and reports every assumption as the conflict of an
    infeasible model, so the conflict search would start from all of them)."""
    if encoding != "cpsat" or required:
        return 1
    return DEFAULT_NUM_WORKERS if n_agents <= SMALL_TEAM else LARGE_TEAM_WORKERS


EncodingFn = Callable[[Problem, SolveParams, ProgressCallback | None, StopCheck | None], RawSolution]


def load_encodings() -> None:
    """Import both encodings now (OR-Tools takes about a second to import on a loaded 2-core machine).

    A worker process calls this at start so that its first job's time limit is not spent importing.
    """
    _encoding("cpsat")
    _encoding("paper")


def _encoding(name: Encoding) -> EncodingFn:
    if name == "cpsat":
        from planner.encodings.cpsat import solve_cpsat

        return solve_cpsat
    from planner.encodings.paper import solve_paper

    return solve_paper


def resolve_params(problem: Problem, options: Options) -> SolveParams:
    """Fill in every solver parameter so the plan can say exactly what was used."""
    workers = options.num_workers
    if workers is None:
        workers = workers_for(problem, options.encoding)
    return SolveParams(
        time_limit_s=options.time_limit_s,
        random_seed=options.random_seed,
        num_workers=workers,
        collaboration=options.collaboration,
        M=options.M,
    )


def solve(
    problem: Problem,
    options: Options | None = None,
    on_progress: ProgressCallback | None = None,
    stop: StopCheck | None = None,
    warm_start: Mapping[str, Sequence[str]] | None = None,
) -> Plan:
    """Solve ``problem`` and return a verified plan (docs/design.md §5).

    ``options`` overrides ``problem.options`` (M and collaboration included, so the plan is scored with the
    options it was solved with). ``on_progress`` receives throttled incumbent reports; ``stop`` is polled
    and, once it returns True, the search ends keeping the incumbent. ``warm_start`` (trajectories by agent
    id, e.g. a replan's parent plan, docs/design.md §9) is made consistent with the problem's history and
    given to the encoding as its hint; the plan returned is never worse than that trajectory.
    """
    if options is not None and options != problem.options:
        problem = problem.with_options(**options.model_dump())
    opts = problem.options
    params = resolve_params(problem, opts)
    if warm_start is not None:
        params = dataclasses.replace(params, warm_start=warm_trajectories(problem, warm_start))
    encoding = _encoding(opts.encoding)  # importing OR-Tools the first time is not part of the solve
    throttle = ProgressThrottle(on_progress) if on_progress is not None else None
    started = time.perf_counter()
    warm = _warm_plan(problem, params)
    report = throttle if throttle is None or warm is None else _floored(throttle, warm[1])
    raw = _not_worse_than_warm(encoding(problem, params, report, stop), warm)
    if throttle is not None:
        throttle.flush()
    elapsed = time.perf_counter() - started
    info = SolverInfo(
        backend=raw.backend,
        ortools_version=version("ortools"),
        random_seed=params.random_seed,
        num_workers=params.num_workers,
        time_limit_s=params.time_limit_s,
        parameters=raw.parameters,
    )
    if raw.trajectories is None:
        if raw.status in ("optimal", "feasible"):
            raise SolveError(f"{opts.encoding} reported status {raw.status} without a trajectory")
        return Plan(
            status=raw.status,
            objective=None,
            bound=raw.bound,
            gap=None,
            horizon=problem.horizon,
            encoding=opts.encoding,
            solve_seconds=round(elapsed, 4),
            agents=[],
            solver=info,
            collaboration=opts.collaboration,
            M=opts.M,
            executed_until=problem.executed_until,
            conflict=raw.conflict if raw.status == "infeasible" else None,
        )
    named = problem.named(raw.trajectories)
    try:
        scored = evaluate(problem, named)
    except TrajectoryError as exc:
        raise VerificationError(
            f"{opts.encoding} returned a trajectory that breaks the motion rules: {exc}", raw.objective, None
        ) from exc
    if raw.objective != scored.objective:
        raise VerificationError(
            f"{opts.encoding} objective disagrees with the reference evaluator",
            raw.objective,
            scored.objective,
        )
    if scored.unmet_required:
        raise VerificationError(
            f"{opts.encoding} returned a plan that breaks required tasks {scored.unmet_required}",
            raw.objective,
            scored.objective,
        )
    bound = raw.bound
    if raw.status == "optimal":
        bound = float(scored.objective)
    elif bound is None:
        # No proven bound from the solver (stopped before it had one): every agent satisfied with no motion,
        # M per agent, and every team task satisfied is always a valid upper bound.
        bound = float(opts.M * len(problem.agents) + sum(problem.team_weight(t) for t in problem.team_tasks))
    gap = 0.0 if raw.status == "optimal" else gap_of(scored.objective, bound)
    agents = [AgentPlan(trajectory=named[result.id], **result.model_dump()) for result in scored.agents]
    log.info(
        "solved with %s: status %s, objective %s, bound %s in %.3f s",
        opts.encoding,
        raw.status,
        scored.objective,
        bound,
        elapsed,
    )
    return Plan(
        status=raw.status,
        objective=scored.objective,
        bound=bound,
        gap=gap,
        horizon=problem.horizon,
        encoding=opts.encoding,
        solve_seconds=round(elapsed, 4),
        agents=agents,
        team_tasks=scored.team_tasks,
        solver=info,
        collaboration=opts.collaboration,
        M=opts.M,
        executed_until=problem.executed_until,
    )


def _warm_plan(problem: Problem, params: SolveParams) -> tuple[list[list[int]], int] | None:
    """The warm start as paths in agent order with its score, or None without one, or where it breaks a
    required task (docs/design.md §10.3: what was observed may have made that impossible), so is no plan."""
    if not params.warm_start:
        return None
    paths = [list(params.warm_start[j]) for j in range(len(problem.agents))]
    scored = evaluate(problem, problem.named(paths))
    return None if scored.unmet_required else (paths, scored.objective)


def _floored(on_progress: ProgressCallback, floor: int) -> ProgressCallback:
    """``on_progress`` reporting at least ``floor`` (the warm start's score) as the incumbent, its gap
    recomputed: the solve returns the warm start where the search ends below it
    (:func:`_not_worse_than_warm`), so that is what a stop at any moment gets. A search's first solutions may
    score far less (a 6-agent replan's first report was -355 against its parent plan's 159), which a client
    watching a replan would read as the plan getting worse."""

    def report(progress: Progress) -> None:
        if progress.objective is None or progress.objective < floor:
            progress = dataclasses.replace(progress, objective=floor, gap=gap_of(floor, progress.bound))
        on_progress(progress)

    return report


def _not_worse_than_warm(raw: RawSolution, warm: tuple[list[list[int]], int] | None) -> RawSolution:
    """The encoding's answer, or the warm start (:func:`_warm_plan`) where that scores better (docs/design.md
    §9: a replan's first incumbent is its parent plan made consistent, so a search cut short never returns
    less). Where the search proved the problem infeasible (a required task), its answer stands, with its
    conflict."""
    if warm is None or raw.status == "infeasible":
        return raw
    paths, score = warm
    if raw.trajectories is not None and raw.objective is not None and raw.objective >= score:
        return raw
    log.info("the warm start (%s) beats the search's answer (%s): returned instead", score, raw.objective)
    return dataclasses.replace(raw, status="feasible", trajectories=paths, objective=score)


def progress_line(progress: Progress) -> str:
    """A one-line human summary of a progress report (for logs and the CLI)."""
    obj = "-" if progress.objective is None else str(progress.objective)
    bound = "-" if progress.bound is None else f"{progress.bound:g}"
    gap = "-" if progress.gap is None else f"{100 * progress.gap:.1f}%"
    return (
        f"incumbent {obj}  bound {bound}  gap {gap}  {progress.elapsed_s:.2f} s  ({progress.solutions} sol.)"
    )
