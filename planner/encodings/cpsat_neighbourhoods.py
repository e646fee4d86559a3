"""Good plans early for big teams: the large-neighbourhood search of the ``cpsat`` encoding (docs/design.md
§4.1; issue 10, item 5).

:func:`_improve_by_neighbourhoods` re-plans a few agents at a time (an unsatisfied agent and the helpers
nearest to it, :func:`_neighbourhoods`) with every other agent's path given, keeping a step's answer when the
evaluator scores the team higher. It runs alone on problems too large for the team model in their time, or
after the team model's search (the polish); :mod:`planner.encodings.cpsat` decides which.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

from ortools.sat.python import cp_model

from planner.encodings.base import (
    SolveParams,
    StopCheck,
    StopWatcher,
    build_check,
)
from planner.encodings.cpsat_config import AgentFacts, BuildInterrupted, CpsatConfig, ParamValue
from planner.encodings.cpsat_model import (
    _Builder,
    _capabilities_read,
    _distances,
    _problem_start,
    _scores,
    _value,
    _Variables,
)
from planner.encodings.cpsat_run import _apply, _parameters, _search_margin_s
from planner.formula import (
    AgentAt,
    signed_cats,
    team_atoms,
)
from planner.problem import Problem, TeamTask

# One logger for the whole encoding, as before it was split into modules.
log = logging.getLogger("planner.encodings.cpsat")


# -- good plans early: large-neighbourhood search over the agents --------------------------------------------


def _start_distances(problem: Problem) -> list[dict[int, int]]:
    """Each agent's BFS distances from its start (what the neighbourhoods are ranked by)."""
    return [_distances(problem, agent.start) for agent in problem.agents]


def _capabilities_helping(problem: Problem, params: SolveParams) -> list[set[str]]:
    """Per agent, the capabilities whose holders can make one of its CATs help its task: that of the aug part
    of a CAT occurring positively, and that of the al part of one occurring negatively (crowding it then
    helps). The al part of a positive CAT (the ground agents' ``{wheels,1}``) is read but can only hinder."""
    helping: list[set[str]] = [set() for _ in problem.agents]
    if params.collaboration:
        for j, agent in enumerate(problem.agents):
            for cat, positive in signed_cats(agent.task):
                part = cat.aug if positive else cat.al
                if part is not None:
                    helping[j].add(part.capability)
    return helping


def _helpers_by_distance(
    problem: Problem, params: SolveParams, reach: Sequence[Mapping[int, int]]
) -> list[list[int]]:
    """For each agent j, the other agents that have a capability j's task reads and can reach a node j can
    reach (``reach``: :func:`_start_distances`): the agents whose moves can change j's CATs. Those that can
    help come first (a capability of :func:`_capabilities_helping`: the carriers of a ground agent), then
    those that can only hinder (the other ground agents, which only crowd its carrier); nearest start first
    within each, ties by index. So a neighbourhood of two re-plans an agent with the nearest agent that can
    help it (docs/design.md §4.1)."""
    reads = _capabilities_read(problem, params)
    helping = _capabilities_helping(problem, params)
    helpers: list[list[int]] = []
    for j, dist in enumerate(reach):
        near: list[tuple[bool, int, int]] = []
        for i, other in enumerate(problem.agents):
            if i == j or not reads[j] & other.capabilities:
                continue
            common = reach[i].keys() & dist.keys()
            if common:
                hinders_only = not helping[j] & other.capabilities
                near.append((hinders_only, dist.get(other.start, 2 * problem.horizon), i))
        helpers.append([i for *_, i in sorted(near)])
    return helpers


def _team_helpers(problem: Problem, reach: Sequence[Mapping[int, int]]) -> list[list[int]]:
    """For each team task, the agents whose moves can change it, in the order a neighbourhood takes them.

    A ``count(c @ pi)`` atom counts the agents with capability c, nearest to a node carrying pi first (BFS
    from the start; any node for ``!pi``); an ``agent(a @ pi)`` atom reads agent a. The atoms' lists are
    interleaved (the first of each, then the second, ...), so that a neighbourhood of a few agents holds
    some of each kind a task counts. ``reach``: :func:`_start_distances`.
    """
    index = {agent.id: j for j, agent in enumerate(problem.agents)}
    result: list[list[int]] = []
    for task in problem.team_tasks:
        per_atom: list[list[int]] = []
        for atom in dict.fromkeys(team_atoms(task.task)):
            if isinstance(atom, AgentAt):
                per_atom.append([index[atom.agent]] if atom.agent in index else [])
                continue
            carriers = problem.labels.get(atom.label, frozenset())
            near: list[tuple[int, int]] = []
            for j, agent in enumerate(problem.agents):
                if atom.capability in agent.capabilities:
                    hits = [d for q, d in reach[j].items() if (q in carriers) != atom.negated]
                    near.append((min(hits, default=2 * problem.horizon + 1), j))
            per_atom.append([j for _, j in sorted(near)])
        order: list[int] = []
        for rank in itertools.zip_longest(*per_atom):
            for j in rank:
                if j is not None and j not in order:
                    order.append(j)
        result.append(order)
    return result


def _team_need(task: TeamTask) -> int:
    """How many agents a team task may need on the move at once: each ``count(c @ pi) >= m`` atom's m, each
    ``agent(a @ pi)`` atom's one (an ``at most`` count needs nobody: staying away satisfies it)."""
    need = 0
    for atom in dict.fromkeys(team_atoms(task.task)):
        if isinstance(atom, AgentAt):
            need += 1
        elif not atom.at_most:
            need += max(0, atom.count)
    return need


def _neighbourhoods(
    problem: Problem,
    helpers: Sequence[Sequence[int]],
    satisfied: Sequence[bool],
    size: int,
    team_helpers: Sequence[Sequence[int]] = (),
    team_satisfied: Sequence[bool] = (),
    rotation: int = 0,
) -> list[tuple[int, ...]]:
    """The neighbourhoods of one pass: for each unsatisfied team task, its first agents (see
    :func:`_team_helpers`), ``size`` of them or as many as its counts ask for (:func:`_team_need`) if more;
    then each unsatisfied agent with ``size - 1`` of its helpers, then each satisfied one with its nearest
    (its moves may shrink), duplicates dropped.

    ``rotation``: how many passes at this size came before. An agent still unsatisfied after them takes the
    helpers after those it was given then (wrapping around its list): re-planned again with the same nearest
    helper, it mostly found nothing, that helper being busy with others (docs/design.md §4.1)."""
    groups = [
        tuple(sorted(team_helpers[t][: max(size, _team_need(problem.team_tasks[t]))]))
        for t, held in enumerate(team_satisfied)
        if not held and team_helpers[t]
    ]
    first = rotation * (size - 1)  # where this pass's window of helpers starts
    for j, near in enumerate(helpers):
        if not satisfied[j]:
            chosen = [near[(first + i) % len(near)] for i in range(min(size - 1, len(near)))]
            groups.append(tuple(sorted({j, *chosen})))
    groups += [tuple(sorted({j, *helpers[j][: size - 1]})) for j, held in enumerate(satisfied) if held]
    return list(dict.fromkeys(groups))


@dataclass
class _Incumbent:
    """The best group trajectory of the neighbourhood search, its exact objective and satisfied tasks."""

    trajectories: list[list[int]]
    objective: int
    satisfied: list[bool]
    solutions: int = 0
    """Improvements found (0: still the start)."""
    steps: int = 0
    """Neighbourhood models built, each searched or, when no time was left for its search (the margin of
    ``cpsat_run._search_margin_s``), skipped (0: none was built in time)."""
    team_satisfied: list[bool] = field(default_factory=list)
    """Each team task's satisfaction, in ``problem.team_tasks`` order."""


@dataclass
class _Step:
    """One neighbourhood's model, built from the incumbent ``base``, and the solver that searches it."""

    group: tuple[int, ...]
    builder: _Builder
    variables: _Variables
    base: _Incumbent
    solver: cp_model.CpSolver = field(default_factory=cp_model.CpSolver)


@dataclass
class _StepAnswer:
    """What a neighbourhood's search found: the whole team's trajectories (the step's agents re-planned, the
    others as in the step's base) and their exact score."""

    trajectories: list[list[int]]
    objective: int
    satisfied: list[bool]
    team_satisfied: list[bool]


def _improve_by_neighbourhoods(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    deadline: float,
    stop: StopCheck | None,
    report: Callable[[_Incumbent], None],
    start: Sequence[Sequence[int]] | None = None,
) -> _Incumbent:
    """Large-neighbourhood search from ``start`` (by default everyone staying put; a replan: its warm start),
    until ``deadline``, ``stop`` or a pass at the largest neighbourhood size that improves nothing
    (docs/design.md §4.1).

    Each step re-plans a few agents (an unsatisfied agent and its nearest helpers, :func:`_neighbourhoods`)
    with every other agent's trajectory fixed (:class:`_Builder` ``fixed``): the model then holds only the
    free agents' positions, while every task that their moves can change stays in the objective, so the
    step's optimum is the team objective with the others fixed. The incumbent is hinted, so a step never
    returns worse; a better one replaces it and is reported at once. Sizes grow from
    ``config.neighbourhood_size`` to ``config.neighbourhood_max_size`` when a pass finds nothing.

    Pipelined (``config.neighbourhood_pipeline`` with two threads or more): step i + 1's model is built while
    step i searches on one worker. It is built from the incumbent before step i's answer, so its answer,
    which re-plans only its own agents, is put into the current incumbent and scored by the evaluator there
    (another step may have moved the agents it counted on). Either way the steps taken are a function of
    the problem and the parameters alone, as long as no search reaches its wall-clock cap
    (``config.neighbourhood_solve_s``) before its deterministic one; how many of them fit before the
    deadline is the machine's.
    """
    n = len(problem.agents)
    first = _problem_start(problem, params) if start is None else [list(path) for path in start]
    check = build_check(deadline, stop)
    objective, satisfied, team_satisfied = _scores(problem, params, first)
    best = _Incumbent(first, objective, satisfied, team_satisfied=team_satisfied)
    reach = _start_distances(problem)
    helpers = _helpers_by_distance(problem, params, reach)
    team_helpers = _team_helpers(problem, reach)
    step_config = dataclasses.replace(config, all_satisfied_first=False, freeze_idle=False, hint=True)
    pipelined = config.neighbourhood_pipeline and params.num_workers >= 2
    one_worker = pipelined or params.num_workers == 1
    # No presolve: on these small models it took the whole step before the hint was even tried.
    parameters: dict[str, ParamValue] = {
        **_parameters(dataclasses.replace(params, num_workers=1) if pipelined else params, step_config),
        **(config.neighbourhood_step_parameters if one_worker else {}),
        "cp_model_presolve": False,
        "max_deterministic_time": config.neighbourhood_solve_det,
    }

    def build(group: tuple[int, ...]) -> _Step | None:
        """The group's model from the incumbent ``best``; None once the deadline or a stop interrupts it."""
        if time.perf_counter() >= deadline or (stop is not None and stop()):
            return None
        fixed = {i: best.trajectories[i] for i in range(n) if i not in group}
        hint = {j: best.trajectories[j] for j in group}
        try:
            builder = _Builder(
                problem, params, step_config, facts=AgentFacts(hint=hint), check=check, fixed=fixed
            )
            variables = builder.build()
        except BuildInterrupted:
            return None
        return _Step(group, builder, variables, best)

    def search(step: _Step) -> _StepAnswer | None:
        """Search the step's model (in the pipeline's thread when pipelined): its answer if it beats its
        base, else None."""
        solver = step.solver
        # A step model at the size caps (346k variables) overran its time limit as the team model does (4 s
        # and 6 s took 6.3 and 9.4 s; bench/README.md): its search keeps the team model's margin per
        # variable, and does not start without it.
        margin = _search_margin_s(len(step.builder.model.proto.variables))
        limit = min(config.neighbourhood_solve_s, deadline - margin - time.perf_counter())
        if limit <= 0:
            log.debug("neighbourhood %s: %s, no time left to search it", step.group, step.builder.stats())
            return None
        _apply(solver, {**parameters, "max_time_in_seconds": max(0.01, limit)})
        with StopWatcher(stop, solver.stop_search):
            status = solver.solve(step.builder.model)
        found = status in (cp_model.OPTIMAL, cp_model.FEASIBLE)
        log.debug(
            "neighbourhood %s: %s, %s in %.3f s, objective %s (base %d)",
            step.group,
            step.builder.stats(),
            solver.status_name(status),
            solver.wall_time,
            round(solver.objective_value) if found else None,
            step.base.objective,
        )
        if not found:
            return None
        trajectories = step.variables.extract(solver)
        if status != cp_model.OPTIMAL and config.polarity:
            # Unproven, the solver's task literals may be below the truth (as its objective may): the
            # evaluator's verdict, so that the next pass does not re-plan tasks that already hold.
            objective, satisfied, team_satisfied = _scores(problem, params, trajectories)
        else:
            objective = round(solver.objective_value)
            satisfied = [_value(solver, sat) for sat in step.builder.sat]
            team_satisfied = [_value(solver, sat) for sat in step.builder.team_sat]
        if objective <= step.base.objective:
            return None
        return _StepAnswer(trajectories, objective, satisfied, team_satisfied)

    def take(step: _Step, answer: _StepAnswer | None) -> bool:
        """Count the step and keep its answer if it beats the incumbent; whether it did."""
        nonlocal best
        best.steps += 1
        if answer is None:
            return False
        if step.base is not best:
            # Built from an older incumbent: its agents' new paths in the current one, scored there.
            trajectories = [list(path) for path in best.trajectories]
            for j in step.group:
                trajectories[j] = answer.trajectories[j]
            answer = _StepAnswer(trajectories, *_scores(problem, params, trajectories))
        if answer.objective <= best.objective:
            return False
        best = _Incumbent(
            answer.trajectories,
            answer.objective,
            answer.satisfied,
            best.solutions + 1,
            best.steps,
            answer.team_satisfied,
        )
        report(best)
        return True

    size = min(config.neighbourhood_size, n)
    with contextlib.ExitStack() as cleanup:
        pool = None
        if pipelined:
            pool = cleanup.enter_context(ThreadPoolExecutor(max_workers=1, thread_name_prefix="catplan-step"))
        running: tuple[_Step, Future[_StepAnswer | None]] | None = None

        def settle() -> bool:
            """Wait for the running step's search and take its answer; whether it improved the incumbent."""
            nonlocal running
            if running is None:
                return False
            step, future = running
            running = None
            return take(step, future.result())

        def abandon() -> None:
            # Should the build of the next model fail, the running search is told to stop before the pool
            # waits for it (the pool's exit runs after this callback).
            if running is not None:
                running[0].solver.stop_search()

        cleanup.callback(abandon)
        rotation = 0  # passes taken at the current size (see _neighbourhoods)
        while size <= min(config.neighbourhood_max_size, n):
            improved = False
            for group in _neighbourhoods(
                problem, helpers, best.satisfied, size, team_helpers, best.team_satisfied, rotation
            ):
                step = build(group)
                if pool is None:
                    if step is None:
                        return best
                    improved |= take(step, search(step))
                    continue
                improved |= settle()
                if step is None:
                    return best
                running = (step, pool.submit(search, step))
            improved |= settle()
            rotation += 1
            if not improved:
                size, rotation = size + 1, 0
    return best
