"""The decoupled bound of the ``cpsat`` encoding (docs/design.md §4.1; issue 10, item 2).

Each agent planned alone with every CAT's collaboration part free does at least as well as in any team
plan (:func:`relaxed_facts`, one small CP-SAT solve per distinct agent); the visits each task implies
whatever the others do give the same kind of facts without a solve (:func:`visit_facts`). Both yield
:class:`~planner.encodings.cpsat_config.AgentFacts`: agents decided unsatisfied, motion floors, and a bound
on the team objective.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Hashable, Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import TypeAlias

from ortools.sat.python import cp_model

from planner.encodings.base import (
    SolveParams,
    StopCheck,
    build_check,
)
from planner.encodings.cpsat_config import AgentFacts, BudgetSpent, CpsatConfig
from planner.encodings.cpsat_model import _Builder, _collaboration_never, _distances, _presence
from planner.encodings.cpsat_run import _apply, _bound, _parameters
from planner.formula import (
    Always,
    And,
    Cat,
    Eventually,
    FalseF,
    Formula,
    Implies,
    Not,
    Or,
    TrueF,
    Until,
)
from planner.problem import Problem

# One logger for the whole encoding, as before it was split into modules.
log = logging.getLogger("planner.encodings.cpsat")


# -- the decoupled bound: every agent planned alone with free helpers ----------------------------------------


Visit: TypeAlias = tuple[frozenset[int], int, int]
"""``(nodes, lo, hi)``: the agent stands on one of ``nodes`` at some time in ``[k + lo, k + hi]`` (k: the time
the formula is judged at)."""


def visits(
    problem: Problem, params: SolveParams, others: Mapping[str, int], f: Formula, positive: bool = True
) -> list[Visit]:
    """Visits that ``f`` (``positive``) or ``not f`` implies for an agent in every team plan, whatever the
    others do: the requirements behind :func:`visit_facts`. ``others`` counts, per capability, the OTHER
    agents that have it (:func:`_others_with`).

    A CAT implies its label's nodes only where collaboration can never make it hold (collaboration off, no
    aug part, more helpers asked for than the team has, or an al part with m <= 0); a negated CAT occurrence
    (``not <pi, ...>``) implies the nodes without pi's label, since it needs the label part false. ``and``
    collects both sides, ``F[a,b]`` widens its child's windows by [a, b], ``G[a,b]`` keeps them at a and at
    b, ``U[a,b]`` its right side's widened and its left side's at 0; ``or``, ``->`` and the other mixed
    cases imply nothing here (a sound under-approximation). An empty node set means the formula cannot
    hold. Absence (docs/design.md §9) is for :func:`visit_facts` to rule out: a CAT of an absent agent is
    false, so only a present agent's ``not <...>`` needs the complement.
    """

    def of(child: Formula, polarity: bool = True) -> list[Visit]:
        return visits(problem, params, others, child, polarity)

    match f:
        case Cat():
            every = frozenset(range(len(problem.nodes)))
            carriers = frozenset(problem.labels.get(f.label, ()))
            nodes = every - carriers if f.negated else carriers  # where the label part holds
            if not positive:
                return [(every - nodes, 0, 0)]
            if params.collaboration and f.aug is not None and not _collaboration_never(f, others):
                return []
            return [(nodes, 0, 0)]
        case TrueF():
            return [] if positive else [(frozenset(), 0, 0)]
        case FalseF():
            return [(frozenset(), 0, 0)] if positive else []
        case Not(child):
            return of(child, not positive)
        case And(left, right) if positive:
            return of(left) + of(right)
        case Or(left, right) if not positive:
            return of(left, False) + of(right, False)
        case Implies(left, right) if not positive:
            return of(left) + of(right, False)
        case Eventually(a, b, child) if positive:
            return [(nodes, a + lo, b + hi) for nodes, lo, hi in of(child)]
        case Always(a, b, child) if not positive:
            return [(nodes, a + lo, b + hi) for nodes, lo, hi in of(child, False)]
        case Always(a, b, child) | Eventually(a, b, child):
            # G positive or F negated: the child (negated for F) holds at every time in [a, b], so at a and b.
            inner = of(child, isinstance(f, Always))
            return [(nodes, t + lo, t + hi) for nodes, lo, hi in inner for t in dict.fromkeys((a, b))]
        case Until(a, b, left, right) if positive:
            right_visits = of(right)
            return of(left) + [(n, a + lo, b + hi) for n, lo, hi in right_visits]
    return []


def _others_with(problem: Problem, j: int) -> dict[str, int]:
    """Per capability of the team, how many agents other than j have it."""
    team = [agent.capabilities for agent in problem.agents]
    return {c: sum(c in caps for i, caps in enumerate(team) if i != j) for c in set().union(*team)}


def visit_facts(problem: Problem, params: SolveParams) -> AgentFacts:
    """The decoupled bound without a solve: what the visits each task implies (:func:`visits`) prove.

    A visit of ``nodes`` in ``[lo, hi]`` needs at least ``d = min BFS distance`` from the agent's anchor to
    those nodes in moves (every move changes the distance by at most one), and is impossible when
    ``d > hi - first`` (``first``: the anchor's time) or no such node is reachable: the task then holds in no
    team plan. So floor_j = the largest such d bounds a satisfied agent's moves, and UB_j = M - floor_j its
    performance (an unsatisfied agent scores at most -M). Cheap (BFS only), so it serves every problem size,
    where :func:`relaxed_facts` serves only small ones. A replanned agent's executed prefix (docs/design.md
    §9) either makes a visit (then it needs nothing) or leaves it to the times from the anchor on. Agents
    absent at some time (joining late, departing) get no facts: an absent agent's CATs are false, so a
    ``not <...>`` of its task holds without any visit.
    """
    m = params.M
    unsat: set[int] = set()
    floors: dict[int, int] = {}
    bounds: dict[int, float] = {}
    for j, agent in enumerate(problem.agents):
        if agent.departs is not None or agent.joins > 0:
            continue  # absent at some time: its CATs are false there, so a `not <...>` holds with no visit
        first, node = agent.anchor
        dist = _distances(problem, node)
        floor = 0
        for nodes, lo, hi in visits(problem, params, _others_with(problem, j), agent.task):
            if any(agent.fixed(t) in nodes for t in range(lo, min(hi, first - 1) + 1)):
                continue  # made in the executed prefix
            reach = [dist[q] for q in nodes if q in dist]
            d = min(reach, default=None)
            if d is None or d > min(hi, problem.horizon) - first:
                unsat.add(j)
                break
            floor = max(floor, d)
        if j in unsat:
            bounds[j] = float(-m)
        elif floor > 0:
            floors[j] = floor
            bounds[j] = float(max(m - floor, -m))
    return AgentFacts(frozenset(unsat), floors, bounds)


def _merged(one: AgentFacts, other: AgentFacts) -> AgentFacts:
    """Both sets of facts at once: every unsatisfiable agent, the larger floor and the smaller bound of each
    agent; ``one``'s trajectories and hint."""
    floors = dict(one.motion_floor)
    for j, floor in other.motion_floor.items():
        floors[j] = max(floor, floors.get(j, 0))
    bounds = dict(one.upper_bounds)
    for j, bound in other.upper_bounds.items():
        bounds[j] = min(bound, bounds.get(j, bound))
    return dataclasses.replace(
        one, unsatisfiable=one.unsatisfiable | other.unsatisfiable, motion_floor=floors, upper_bounds=bounds
    )


def relaxed_facts(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    budget: float,
    stop: StopCheck | None = None,
) -> AgentFacts:
    """Plan every agent alone, each CAT's collaboration part free, until the clock time ``budget``.

    The relaxed optimum UB_j bounds agent j's performance in every team plan (see :class:`AgentFacts`), so:
    UB_j < M - T_p means no team plan satisfies j (a satisfied agent scores at least M - T_p); otherwise a
    satisfied j moves at least M - UB_j times. Agents with the same start, capabilities and task share one
    solve. An agent whose solve is cut short by the budget keeps the solver's proven bound, or no fact; the
    facts found when the budget is spent are kept. A ``stop`` raises :class:`BuildInterrupted`.

    The solves are independent, one CP-SAT worker each, so they run on as many threads as the call has
    workers (``params.num_workers``, at most the machine's cores; ``config.relaxed_threads``): CP-SAT
    solves without Python's lock, and on 2 cores the 6-agent worlds' six solves took 0.51-0.58x the time of
    one after the other, with the same bounds (2026-12-24, bench/README.md, "The relaxed solves on two
    threads").
    """
    check = build_check(budget, stop, BudgetSpent)
    m, horizon = params.M, problem.horizon
    first_of: dict[Hashable, int] = {}
    """Each distinct solve's key and the first agent that asks for it."""
    keys: list[Hashable] = []
    others_of: list[dict[str, int]] = []
    for j, agent in enumerate(problem.agents):
        others = _others_with(problem, j)
        key: Hashable = (
            agent.start,
            agent.capabilities,
            agent.task,
            _presence(agent),
            tuple(sorted(others.items())),
        )
        first_of.setdefault(key, j)
        keys.append(key)
        others_of.append(others)
    threads = max(1, min(params.num_workers, os.cpu_count() or 1, len(first_of)))
    if not config.relaxed_threads:
        threads = 1
    waiting = [len(first_of)]
    lock = threading.Lock()

    def solve(key: Hashable) -> tuple[float | None, list[int] | None]:
        """One distinct solve, with an even share of the budget left among the solves not yet started (each
        thread takes its own share), never past the budget itself."""
        with lock:
            share = max(0.01, (budget - time.perf_counter()) * min(1.0, threads / max(1, waiting[0])))
            waiting[0] -= 1
        j = first_of[key]
        check()
        return _solve_relaxed(
            problem, j, others_of[j], params, config, min(share, config.relaxed_agent_s), check
        )

    solved: dict[Hashable, tuple[float | None, list[int] | None]] = {}
    if threads == 1:
        for key in first_of:
            try:
                solved[key] = solve(key)
            except BudgetSpent:
                break
    else:
        pool = ThreadPoolExecutor(threads, thread_name_prefix="catplan-relaxed")
        try:
            futures = {key: pool.submit(solve, key) for key in first_of}
            for key, future in futures.items():
                with contextlib.suppress(BudgetSpent):  # a stop (BuildInterrupted) propagates
                    solved[key] = future.result()
        finally:
            # After a stop the solves not yet started are dropped, as the loop above drops them on one thread;
            # the running ones end at their next check (or their own time limit, at most relaxed_agent_s).
            pool.shutdown(wait=True, cancel_futures=True)
    unsat: set[int] = set()
    floors: dict[int, int] = {}
    bounds: dict[int, float] = {}
    paths: dict[int, list[int]] = {}
    for j, key in enumerate(keys):
        upper, path = solved.get(key, (None, None))
        if upper is None:
            continue
        bounds[j] = upper
        if path is not None:
            paths[j] = path
        if upper < m - horizon:
            unsat.add(j)
        elif m - upper > 0:
            floors[j] = math.ceil(m - upper - 1e-9)
    log.debug("relaxed facts: %d unsatisfiable, floors %s (%d threads)", len(unsat), floors, threads)
    return AgentFacts(frozenset(unsat), floors, bounds, paths)


def _solve_relaxed(
    problem: Problem,
    j: int,
    others: Mapping[str, int],
    params: SolveParams,
    config: CpsatConfig,
    time_limit_s: float,
    check: Callable[[], None],
) -> tuple[float | None, list[int] | None]:
    """Agent j alone, helpers free: (UB_j, its trajectory), or (None, None) when nothing was proven.

    Alone means without the team tasks (UB_j bounds agent j's own performance P_j; the team tasks' part of
    the objective is bounded apart, :meth:`AgentFacts.team_bound`) and not required: a task that cannot
    hold is then found unsatisfiable (UB_j = -M, staying put) instead of leaving an infeasible model that
    proves nothing; the team model refutes it (docs/design.md §10.3)."""
    agent = dataclasses.replace(problem.agents[j], required=False)
    alone = dataclasses.replace(problem, agents=(agent,), team_tasks=())
    warm = {0: params.warm_start[j]} if j in params.warm_start else {}
    params = dataclasses.replace(params, warm_start=warm)
    single = dataclasses.replace(
        config, relaxed_bounds=False, symmetry="none", freeze_idle=False, all_satisfied_first=False
    )
    builder = _Builder(alone, params, single, check=check, relaxed=others)
    variables = builder.build()
    log.debug("relaxed model of agent %s built: %s", problem.agents[j].id, builder.stats())
    solver = cp_model.CpSolver()
    one = dataclasses.replace(params, num_workers=1)
    _apply(solver, {**_parameters(one, single), "max_time_in_seconds": time_limit_s})
    status = solver.solve(builder.model)
    if status == cp_model.OPTIMAL:
        return float(round(solver.objective_value)), variables.extract(solver)[0]
    if status == cp_model.FEASIBLE:
        return _bound(solver), variables.extract(solver)[0]
    return None, None
