"""The ``cpsat`` encoding (docs/design.md §4.1): the CAT-MTL team planning problem as a CP-SAT model.

The paper solves its problem (Sect. IV) as a MIP over transition variables, node indices and big-M
co-location constraints; :mod:`planner.encodings.paper` reproduces that. This module encodes the same
optimisation (docs/design.md §3.3: maximise sum_j M * rho_j - J_j under the motion rules, with the semantics
of §3.2) as a Boolean model that CP-SAT propagates and learns on directly, built so that its size grows
linearly with the team. Build steps, in order:

1. reachability: one position literal ``x[j][k][q]`` per (agent, time, node), kept only where ``q`` is
   within ``k`` moves of the agent's start (BFS distances); exactly-one per (agent, time);
2. the motion rule (the paper's ``q_j(k+1) in adj(q_j(k))``): one clause per (agent, time, node);
3. the motion cost J_j: a ``moved`` literal per (agent, step);
4. redundant distance cuts: moves made by time k >= BFS distance of the node at k;
5. tasks: every sub-formula reified once per (agent, structurally distinct sub-formula, time), constants
   folded, polarity-aware (Plaisted-Greenbaum: a literal gets only the implication directions its
   occurrences need; :class:`_Builder` argues why the optimum is unchanged, :func:`_exact_objective` makes
   a non-proven incumbent's objective exact). CAT atoms (paper Definition 2) read the helpers through
   counts per node (``helpers = "count"``, the default; CaTL's counting abstraction): one threshold literal
   "at least m agents with capability c are at node q at time k" per (c, m, q, k) some formula reads,
   shared by every agent that reads it, and one clause per (agent, time, node) tying the CAT to it
   (:meth:`_Builder.cat_by_counts`). The first encoding's pairwise co-location literals (quadratic in the
   team) remain as ``helpers = "pairwise"`` for comparison;
6. team tasks (docs/design.md §10): each team task reified once at time 0, its ``count(c @ pi) >= m`` atoms
   an OR over the nodes carrying pi of the same threshold literals "at least m agents with c at q at k" the
   CATs use, ``<= m`` the negation of ``>= m + 1``, ``agent(a @ pi)`` agent a's label literal; required
   tasks (agents' and team tasks') as assumptions, so that an infeasible model names a conflicting set
   (:func:`_conflict`);
7. motion floors from the relaxed solves and the visits (below); 8. the objective; 9. symmetry breaking
   between interchangeable agents; 10. a hint (a replan's parent plan, else everyone stays).

Around the model (:func:`solve_with_config`):

- independent groups: agents that cannot interact (no task reads a capability of the other, or they can
  never share a node within the horizon) are solved apart, and the team optimum is the sum;
- the decoupled bound (:func:`relaxed_facts`): each agent planned alone with every CAT's collaboration part
  free bounds its performance in every team plan; agents that cannot be satisfied even so get no task
  model, the others a cut ``J_j >= floor_j * sat_j``, and the sum (plus the team tasks' weights) bounds
  the team objective;
- the same bound without a solve (:func:`visit_facts`), on every problem size: the visits each task implies
  whatever the others do, each at least its BFS distance in moves, give motion floors and agents decided
  unsatisfied;
- optionally (``neighbourhoods``, off by default: measured, it gives first plans sooner but worse final
  ones), a large-neighbourhood search before the team model (:func:`_solve_neighbourhoods_first`): a few
  agents re-planned at a time with the others' paths given (constants in the model);
- problems too large for the team model in their time limit (over ``neighbourhoods_alone_above`` position
  cells per second of it, a rate that falls with the size past ``team_model_square_from`` cells:
  :func:`team_model_too_large`) get that neighbourhood search alone, bounded by the visits;
- agents whose task is decided whatever the plan and whom no open task reads are frozen at their start
  (:meth:`_Builder.idle_agents`); when M makes the objective lexicographic, the model is first solved with
  every task required;
- the time limit covers all of it: every build loop checks the clock and the stop request
  (:func:`planner.encodings.base.build_check`), so a problem at the size caps ends within its limit, and a
  cancel during the build is honoured at once.

``bench/tune_cpsat.py`` and ``bench/team_scale.py`` measured each of these choices (numbers in their
docstrings and bench/README.md); the defaults of :class:`CpsatConfig` are what paid. The public entry point
is :func:`solve_cpsat`; :func:`solve_with_config` lets benchmarks and tests switch the choices.

This module is the solve flow (groups, escalation, the team solve, the polish); its parts live beside it,
each importing only those below it:

- :mod:`planner.encodings.cpsat_config`: :class:`CpsatConfig`, :class:`AgentFacts`, :class:`SearchStats`;
- :mod:`planner.encodings.cpsat_model`: the model builder (steps 1-10 above) and the evaluator's scores;
- :mod:`planner.encodings.cpsat_run`: one CP-SAT solve of a built model, its parameters and reports;
- :mod:`planner.encodings.cpsat_bounds`: the decoupled bound (relaxed solves and visits);
- :mod:`planner.encodings.cpsat_neighbourhoods`: the large-neighbourhood search.

Their public names are re-exported here (``__all__``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

from ortools.sat.python import cp_model

from planner.encodings.base import (
    Progress,
    ProgressCallback,
    RawSolution,
    RawStatus,
    SolveParams,
    StopCheck,
    build_check,
    gap_of,
)
from planner.encodings.cpsat_bounds import _merged, relaxed_facts, visit_facts, visits
from planner.encodings.cpsat_config import (
    BACKEND,
    DEFAULT_CONFIG,
    AgentFacts,
    BudgetSpent,
    BuildInterrupted,
    CpsatConfig,
    ParamValue,
    SearchStats,
)
from planner.encodings.cpsat_model import (
    _build,
    _capabilities_read,
    _distances,
    _exact_objective,
    _problem_start,
    _score_of,
    _team_weight,
)
from planner.encodings.cpsat_neighbourhoods import _improve_by_neighbourhoods, _Incumbent
from planner.encodings.cpsat_run import (
    _bound,
    _conflict,
    _parameters,
    _ProgressReporter,
    _Run,
    _search_margin_s,
    _solve,
    _stay_put,
)
from planner.problem import Problem

log = logging.getLogger(__name__)

__all__ = [
    "BACKEND",
    "DEFAULT_CONFIG",
    "AgentFacts",
    "BudgetSpent",
    "BuildInterrupted",
    "CpsatConfig",
    "ParamValue",
    "SearchStats",
    "independent_groups",
    "position_cells",
    "relaxed_facts",
    "solve_cpsat",
    "solve_with_config",
    "team_config",
    "team_model_polished",
    "team_model_too_large",
    "visit_facts",
    "visits",
]
"""The encoding's public names: its entry points, its configuration and the bound's facts (defined in the
``cpsat_*`` modules, whose private parts tests and benchmarks import from where they are defined)."""

BUILD_SHARE = 0.9
"""The share of the time limit after which an unfinished model build is abandoned (see _solve_team)."""

SOLVE_SHARE = 0.95
"""The share of the time limit the CP-SAT search may take: it stops up to half a second late under load,
and extracting the plan and its exact objective follow. Measured on 6- to 15-agent teams with 3-10 s limits
at load average 3-4: the solve ended 5-11% past the limit with the whole limit, 1-5% past it (or within
it) with this share."""


def _search_deadline(started: float, time_limit_s: float, n_variables: int) -> float:
    """When the team model's search must end: at 95% of the limit (:data:`SOLVE_SHARE`), and for a model of
    more than ``SOLVE_MARGIN_FROM_VARIABLES`` variables no later than the limit less its margin
    (:func:`planner.encodings.cpsat_run._search_margin_s`)."""
    return min(started + SOLVE_SHARE * time_limit_s, started + time_limit_s - _search_margin_s(n_variables))


def solve_cpsat(
    problem: Problem,
    params: SolveParams,
    on_progress: ProgressCallback | None = None,
    stop: StopCheck | None = None,
) -> RawSolution:
    """Solve ``problem`` with the CP-SAT encoding of docs/design.md §4 and the default model choices."""
    return solve_with_config(problem, params, DEFAULT_CONFIG, on_progress, stop)


def solve_with_config(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    on_progress: ProgressCallback | None = None,
    stop: StopCheck | None = None,
    stats: SearchStats | None = None,
) -> RawSolution:
    """Solve ``problem`` with ``config``: each independent group of agents on its own (``config.decompose``).

    Two agents interact when one's task reads a capability the other has and both can reach a common node
    within the horizon; the connected groups of that relation share nothing (no count one reads can change
    with the other's moves), so the team optimum is the sum of the groups' optima. By default the groups are
    solved one after the other, each with the call's workers. With ``config.parallel_groups`` they run on as
    many threads as the call has workers (its thread budget: at most the cores and the groups), each group
    with the workers left to its thread. Measured and off (bench/README.md): on 2 cores, 6-agent groups on
    one worker each, two at a time, bounded far worse than one after the other on two. A group starting when
    ``R`` seconds are left and ``F`` threads are free (its own included) gets ``R * F * (its agents / agents
    of the groups not yet started, its own included)``, at most ``R``: on one thread, its share of what is
    left. Progress reports the whole team's objective (each group's latest, a group not yet reporting
    counted as staying put), the solutions of all groups and the time since the call began.
    """
    stats = SearchStats() if stats is None else stats
    config = team_config(problem, config)
    groups = independent_groups(problem, params) if config.decompose else [list(range(len(problem.agents)))]
    if len(groups) == 1:
        return _solve_team(problem, params, config, on_progress, stop, stats)
    threads = 1
    if config.parallel_groups:
        threads = max(1, min(params.num_workers, os.cpu_count() or 1, len(groups)))
    workers = max(1, params.num_workers // threads)
    started = time.perf_counter()
    deadline = started + params.time_limit_s
    subproblems = [dataclasses.replace(problem, agents=tuple(problem.agents[j] for j in g)) for g in groups]
    stay_scores = [_stay_put_score(sub, params) for sub in subproblems]
    latest = list(stay_scores)
    """Per group: its latest reported objective, its answer's once it has one (staying put before)."""
    found = [0] * len(groups)
    """Per group: the solutions it has reported (its answer's count once it has one)."""
    parts = [SearchStats() for _ in groups]
    lock = threading.Lock()
    waiting_agents = len(problem.agents)  # of the groups not yet started
    running = 0  # groups being solved
    failed = threading.Event()

    def stopped() -> bool:
        return failed.is_set() or (stop is not None and stop())

    # One after the other, a failure ends the call by itself: the caller's own stop check then.
    group_stop = stopped if threads > 1 else stop

    def solve_group(index: int) -> RawSolution:
        nonlocal waiting_agents, running
        sub, group = subproblems[index], groups[index]
        with lock:
            left = deadline - time.perf_counter()
            free = threads - running
            share = max(0.01, min(left, left * free * len(group) / waiting_agents))
            waiting_agents -= len(group)
            running += 1

        def relay(progress: Progress) -> None:
            # The whole call's report: the team's objective, its solutions and its time so far (a group's
            # own count and clock start again with it).
            with lock:
                total = None
                if progress.objective is not None:
                    latest[index] = progress.objective
                    total = sum(latest)
                found[index] = max(found[index], progress.solutions)
                if on_progress is not None:
                    team = dataclasses.replace(
                        progress,
                        objective=total,
                        bound=None,
                        gap=None,
                        elapsed_s=time.perf_counter() - started,
                        solutions=sum(found),
                    )
                    on_progress(team)

        warm = {i: params.warm_start[g] for i, g in enumerate(group) if g in params.warm_start}
        part = dataclasses.replace(params, time_limit_s=share, warm_start=warm, num_workers=workers)
        alone = dataclasses.replace(config, decompose=False)
        try:
            answer = _solve_team(sub, part, alone, relay, group_stop, parts[index])
        except BaseException:
            failed.set()  # the other groups stop at their next check, and the error reaches the caller
            raise
        finally:
            with lock:
                running -= 1
        if answer.trajectories is None:
            stay = [agent.stay_path(problem.horizon) for agent in sub.agents]
            answer = RawSolution("feasible", stay, stay_scores[index], None, 1, BACKEND, answer.parameters)
        assert answer.objective is not None
        with lock:
            latest[index] = answer.objective
            found[index] = max(found[index], answer.solutions)
        return answer

    def unless_failed(index: int) -> RawSolution | None:
        # A group not yet started when another failed is not started at all.
        return None if failed.is_set() else solve_group(index)

    try:
        if threads == 1:
            answers = [solve_group(index) for index in range(len(groups))]
        else:
            with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="cpsat-group") as pool:
                futures = [pool.submit(unless_failed, index) for index in range(len(groups))]
            errors = [error for future in futures if (error := future.exception()) is not None]
            if errors:
                raise errors[0]
            answers = [answer for future in futures if (answer := future.result()) is not None]
    finally:
        _merge_stats(stats, parts)  # what the groups spent, also when one of them failed
    trajectories: list[list[int]] = [[] for _ in problem.agents]
    for group, answer in zip(groups, answers, strict=True):
        assert answer.trajectories is not None
        for j, path in zip(group, answer.trajectories, strict=True):
            trajectories[j] = path
    optimal = all(a.status == "optimal" for a in answers)
    bounds = [a.bound if a.status != "optimal" else a.objective for a in answers]
    bound = None if any(b is None for b in bounds) else float(sum(b for b in bounds if b is not None))
    return RawSolution(
        status="optimal" if optimal else "feasible",
        trajectories=trajectories,
        objective=sum(a.objective for a in answers if a.objective is not None),
        bound=bound,
        solutions=sum(a.solutions for a in answers),
        backend=BACKEND,
        parameters={
            **answers[0].parameters,
            "max_time_in_seconds": params.time_limit_s,
            "num_workers": params.num_workers,
            "groups": len(groups),
            "group_threads": threads,
            "group_workers": workers,
        },
    )


def _merge_stats(into: SearchStats, parts: Sequence[SearchStats]) -> None:
    """Add the groups' search statistics to the call's, in group order (the model: that of the last group
    that built one); ``relaxed_s`` is their sum."""
    for part in parts:
        into.phases.extend(part.phases)
        into.relaxed_s += part.relaxed_s
        into.build_s += part.build_s
        into.model = part.model or into.model
        into.wall_s += part.wall_s
        into.deterministic_s += part.deterministic_s
        into.conflicts += part.conflicts
        into.branches += part.branches


def team_config(problem: Problem, config: CpsatConfig) -> CpsatConfig:
    """``config`` with the steps off whose soundness argument assumes one task per agent and an objective that
    is a sum over agents, when the problem has team tasks or required tasks (docs/design.md §10.3): the
    independent groups, freezing idle agents and the all-satisfied-first phase. The decoupled bound stays:
    its facts are about each agent's own task in every plan (a team task only adds its weight to the bound,
    :meth:`AgentFacts.team_bound`; required tasks only remove plans), and its single-agent solves leave the
    team tasks and the required flags out (:func:`_solve_relaxed`). Required
    tasks also turn off the neighbourhood search (before the team model, and in its place for large
    problems): a required task must go through the team model's assumptions, and from a start that breaks it
    no step of a few agents may be feasible. Team tasks that are not required keep it (its steps re-plan the
    agents a team task counts, :func:`_team_helpers`)."""
    required = bool(problem.required_ids())
    if not problem.team_tasks and not required:
        return config
    return dataclasses.replace(
        config,
        decompose=False,
        neighbourhoods_alone_above=None if required else config.neighbourhoods_alone_above,
        neighbourhoods=config.neighbourhoods and not required,
        polish_above=None if required else config.polish_above,
        freeze_idle=False,
        all_satisfied_first=False,
    )


def independent_groups(problem: Problem, params: SolveParams) -> list[list[int]]:
    """The connected groups of interacting agents (see :func:`solve_with_config`), in agent order."""
    n = len(problem.agents)
    reads = _capabilities_read(problem, params)
    reach = [_distances(problem, agent.start).keys() for agent in problem.agents]
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(n):
        for j in range(n):
            if i != j and reads[j] & problem.agents[i].capabilities and reach[i] & reach[j]:
                parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for j in range(n):
        groups.setdefault(root(j), []).append(j)
    return sorted(groups.values())


def _stay_put_score(problem: Problem, params: SolveParams) -> int:
    """The objective of every agent staying at its start."""
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    return _score_of(problem, params, stay)[0]


def _team_weights(problem: Problem, params: SolveParams) -> int:
    """The most the team tasks add to the objective: every one holding, each worth its weight."""
    return sum(_team_weight(params, task) for task in problem.team_tasks)


def _solve_escalating(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    on_progress: ProgressCallback | None,
    stop: StopCheck | None,
    stats: SearchStats,
) -> RawSolution:
    """A quick solve without the relaxed bounds first; only if it proves nothing, the relaxed solves and a
    second solve that starts from the first one's plan. Teams of ``relaxed_first_min_agents`` or more, and
    problems with required tasks, have no quick solve: the relaxed solves, then one solve.

    Measured (``bench/tune_cpsat.py``): the relaxed solves first made the Figure 3 worlds, which CP-SAT proves
    at once, 3-4x slower (1.02-2.55x in the run of 2026-12-23, whose case study searched the same with and
    without them, 1.08-1.10x the time with their cost; an earlier run had found them halving the case
    study's time to proof). The answer is the better plan of the two
    solves; progress reports only improvements, so it stays monotone across them. A problem with required
    tasks gets the relaxed solves first and one solve (its conflict is shrunk within that solve's limit).
    """
    started = time.perf_counter()
    best: list[int] = []
    offset = {"solutions": 0, "elapsed_s": 0.0}
    """What the second solve's own reports do not count: the first's solutions and the time before it."""

    def improving(progress: Progress) -> None:
        if progress.objective is not None and (not best or progress.objective > best[0]):
            best[:] = [progress.objective]
            if on_progress is not None:
                on_progress(
                    dataclasses.replace(
                        progress,
                        solutions=progress.solutions + int(offset["solutions"]),
                        elapsed_s=progress.elapsed_s + offset["elapsed_s"],
                    )
                )

    quick = dataclasses.replace(params, time_limit_s=min(config.quick_solve_s, params.time_limit_s))
    # The problem went here because it is small; the threshold of the search alone is for the whole limit,
    # not the quick solve's 1 s.
    plain = dataclasses.replace(
        config, relaxed_bounds=False, neighbourhoods_alone_above=None, polish_above=None
    )
    required = bool(problem.required_ids())
    least = config.relaxed_first_min_agents
    large = least is not None and len(problem.agents) >= least
    if config.quick_solve_s <= 0 or required or large:
        # The relaxed solves first, then one solve. With required tasks always: that one solve keeps the whole
        # limit for shrinking a conflict (docs/design.md §10.3), which a quick solve would cut to its 1 s. A
        # large team: the quick solve rarely proves it, and its second is lost (relaxed_first_min_agents).
        first = RawSolution("unknown", None, None, None, 0, BACKEND, _parameters(params, config))
    else:
        hurried = plain
        if config.quick_all_satisfied_full:
            # The all-satisfied phase keeps the time it has in the whole solve: cut at its share of the quick
            # limit, a proof that needed a little more was thrown away and redone after the relaxed solves.
            share = config.all_satisfied_share * params.time_limit_s / quick.time_limit_s
            hurried = dataclasses.replace(plain, all_satisfied_share=min(1.0, share))
        first = _solve_team(problem, quick, hurried, improving, stop, stats)
    left = params.time_limit_s - (time.perf_counter() - started)
    # The parameters that reproduce the run are the call's: its time limit, not a phase's share.
    first = dataclasses.replace(
        first, parameters={**first.parameters, "max_time_in_seconds": params.time_limit_s}
    )
    if first.status == "optimal" or left <= 0 or (stop is not None and stop()):
        return first
    relaxed_started = time.perf_counter()
    budget = relaxed_started + config.relaxed_share * params.time_limit_s
    try:
        facts = relaxed_facts(problem, params, config, budget, stop)
    except BuildInterrupted:
        return first
    stats.relaxed_s = time.perf_counter() - relaxed_started
    if first.trajectories is not None:
        facts = dataclasses.replace(facts, hint=dict(enumerate(first.trajectories)))
    rest = dataclasses.replace(params, time_limit_s=params.time_limit_s - (time.perf_counter() - started))
    if rest.time_limit_s <= 0:
        return first
    offset.update(solutions=first.solutions, elapsed_s=time.perf_counter() - started)
    second = _solve_team(problem, rest, plain, improving, stop, stats, facts)
    found = [a for a in (second, first) if a.trajectories is not None and a.objective is not None]
    if not found:
        return second
    chosen = max(found, key=lambda a: (a.objective or 0, a.status == "optimal"))
    bounds = [b for b in (first.bound, second.bound) if b is not None]
    bound = min(bounds) if bounds else None
    parameters = {**chosen.parameters, "max_time_in_seconds": params.time_limit_s}
    # The quick solve's plan may reach the bound the second solve proved without that solve finding it again.
    return _proven_by_bound(
        dataclasses.replace(
            chosen, bound=bound, solutions=first.solutions + second.solutions, parameters=parameters
        )
    )


def _solve_team(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    on_progress: ProgressCallback | None,
    stop: StopCheck | None,
    stats: SearchStats,
    facts: AgentFacts | None = None,
) -> RawSolution:
    """Build the model with ``config``, solve it anytime, and return the best group trajectory found.

    The status is ``optimal`` when CP-SAT proved it (or the polish's plan reaches the bound), ``feasible`` for
    an unproven incumbent (time limit or ``stop``), ``unknown`` when no solution was found in time. The
    objective is always the exact value of the returned trajectory (docs/design.md §4: the evaluator re-checks
    it).

    With ``config.all_satisfied_first``, and when M is large enough for the objective to be lexicographic
    (see :meth:`_Builder.lexicographic`), the model is first solved with every task required; only if that
    is proven impossible (or finds nothing within its share of the time) is the full model solved. Where the
    problem is large for its limit (``config.polish_above``) both solves end ``polish_share`` of the limit
    early and :func:`_polish` takes the rest. ``stats`` receives what the solves cost.
    """
    started = time.perf_counter()
    cells = len(problem.agents) * len(problem.nodes) * (problem.horizon + 1)
    if config.relaxed_bounds and cells <= config.relaxed_max_cells:
        return _solve_escalating(problem, params, config, on_progress, stop, stats)
    polish = False
    """Whether the team model's search leaves the end of the limit to :func:`_polish`."""
    large = facts is None and cells > config.relaxed_max_cells
    """Past ``relaxed_max_cells`` (the small problems come back here with their facts, or come with
    ``relaxed_bounds`` off: neither is watched for :func:`not_clicked`)."""
    if facts is None and (config.neighbourhoods_alone_above is not None or config.polish_above is not None):
        positions = position_cells(problem)  # those the model would have, not the upper bound above
        # A limit under a second counts as one: a problem of at most ``neighbourhoods_alone_above`` cells
        # builds in a few tenths of a second and keeps the team model however short its limit.
        seconds = max(1.0, params.time_limit_s)
        polish = team_model_polished(config, positions, seconds)
        if team_model_too_large(config, positions, seconds):
            alone = dataclasses.replace(config, neighbourhood_share=1.0, neighbourhood_hint=True)
            stats.phases.append("neighbourhoods-alone")
            return _solve_neighbourhoods_first(
                problem, params, alone, on_progress, stop, stats, positions, started
            )
    if config.neighbourhoods and len(problem.agents) >= config.neighbourhood_min_agents and facts is None:
        return _solve_neighbourhoods_first(problem, params, config, on_progress, stop, stats)
    parameters = _parameters(params, config)
    # The build stops at 90% of the limit: freeing a partial model at the size caps took another 15% of the
    # time it had been building (0.6 s after 4 s), and the answer must come within the limit.
    check = build_check(started + BUILD_SHARE * params.time_limit_s, stop)
    facts = AgentFacts() if facts is None else facts
    if config.visit_bounds:
        facts = _merged(facts, visit_facts(problem, params))
    try:
        builder, variables = _build(problem, params, config, facts, check)
    except BuildInterrupted as interrupted:
        log.info("cpsat model build stopped after %.3f s: %s", time.perf_counter() - started, interrupted)
        return RawSolution("unknown", None, None, None, 0, BACKEND, parameters)
    stats.build_s += time.perf_counter() - started
    log.debug("cpsat model built in %.3f s: %s", stats.build_s, builder.stats())
    stats.model = builder.stats()
    n_variables = len(builder.model.proto.variables)
    deadline = _search_deadline(started, params.time_limit_s, n_variables)
    limit = config.presolve_max_variables
    if limit is not None and n_variables > limit:
        parameters["cp_model_presolve"] = False
    reporter = _ProgressReporter(on_progress, started, builder.sat)
    if builder.refuted:
        # A required task folded to false: it cannot hold in any plan, a conflict on its own.
        return RawSolution("infeasible", None, None, None, 0, BACKEND, parameters, [builder.refuted[0]])
    run: _Run | None = None
    not_all = False
    """Proven: the tasks cannot all hold together."""
    polish_from = started + (1 - config.polish_share) * params.time_limit_s
    """Where the polish's share of the limit begins: the team model's search ends there when it is polished,
    and from there on it is watched for :func:`not_clicked` when it is not."""
    full_deadline = deadline
    """When the team model's search ends: before ``deadline`` where it leaves the rest to the polish."""
    if polish:
        full_deadline = min(deadline, polish_from)
    if (
        config.all_satisfied_first
        and builder.lexicographic()
        and all(sat is not False for sat in builder.sat)
        and time.perf_counter() < full_deadline
    ):
        give_up = time.perf_counter() + config.all_satisfied_share * params.time_limit_s
        model = builder.all_satisfied_model()
        run = _solve("all_satisfied", model, parameters, full_deadline, reporter, stop, give_up, stats)
        if run.status == cp_model.INFEASIBLE:
            builder.forbid_all_satisfied()
            not_all = True
    stopped = run is not None and run.user_stopped
    handed_over = False
    """Whether the team model's search was cut for the polish because it had not clicked."""
    possible = sum(sat is not False for sat in builder.sat)

    def unclicked() -> bool:
        """From the polish's share of the limit on, whether the team model hands the rest over to the polish
        (:func:`not_clicked`)."""
        nonlocal handed_over
        if time.perf_counter() < polish_from:
            return False
        handed_over = not_clicked(*reporter.standing(), possible, params.M)
        return handed_over

    watch = large and not polish and config.polish_unclicked and config.polish_above is not None
    if (run is None or not run.has_solution) and not stopped and time.perf_counter() < full_deadline:
        hand_over = unclicked if watch else None
        run = _solve("full", builder.model, parameters, full_deadline, reporter, stop, None, stats, hand_over)
        if handed_over:
            log.debug("team model cut at %d of %d tasks for the polish", reporter.standing()[0], possible)
            stats.phases.append("handed-over")
    polish = polish or handed_over
    reporter.flush()

    if run is not None and run.status == cp_model.INFEASIBLE and builder.assumed:
        conflict = _conflict(builder, run.solver, parameters, deadline, stop)
        return RawSolution("infeasible", None, None, None, 0, BACKEND, parameters, conflict)
    if run is None or not run.has_solution:
        answer = _stay_put(builder, reporter, parameters)
        if polish and answer.trajectories is not None:
            # Nothing found in time: the search from its own start (a replan's warm start, else everyone
            # staying put), with the bound the facts give.
            weights = _team_weights(problem, params)
            bound = facts.team_bound(len(problem.agents), params.M, not_all, team_weights=weights)
            answer = dataclasses.replace(answer, bound=bound)
            start = _problem_start(problem, params)
            answer = _polish(
                problem, params, config, deadline, stop, answer, on_progress, started, stats, start
            )
        return answer
    trajectories = variables.extract(run.solver)
    objective = round(run.solver.objective_value)
    if run.status == cp_model.OPTIMAL:
        raw_status: RawStatus = "optimal"
    else:
        raw_status = "feasible"
        if config.polarity:
            objective = _exact_objective(builder, trajectories)
    bound = _bound(run.solver)
    weights = _team_weights(problem, params)
    relaxed_bound = facts.team_bound(len(problem.agents), params.M, not_all, team_weights=weights)
    if relaxed_bound is not None:
        bound = relaxed_bound if bound is None else min(bound, relaxed_bound)
    answer = RawSolution(
        status=raw_status,
        trajectories=trajectories,
        objective=objective,
        bound=bound,
        solutions=max(reporter.solutions, 1),
        backend=BACKEND,
        parameters=parameters,
    )
    if polish:
        answer = _polish(problem, params, config, deadline, stop, answer, on_progress, started, stats)
    return answer


def not_clicked(satisfied: int, room: int | None, possible: int, m: int) -> bool:
    """Whether a team model's search whose incumbent satisfies ``satisfied`` of the ``possible`` tasks
    (those not proven unsatisfiable; none found yet counts as none satisfied), with its current bound
    ``room`` above it (None: no incumbent or no bound), is to be cut for the polish
    (``CpsatConfig.polish_unclicked``): fewer than half satisfied, and a bound at least ``m`` (M) above it,
    room for another task (a search near its proof keeps going). ``satisfied`` counts the incumbent's
    satisfaction literals, which may undercount where polarity leaves a literal false on a task that
    holds: a heuristic, never a claim about the plan."""
    return 2 * satisfied < possible and (room is None or room >= m)


def _polish(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    deadline: float,
    stop: StopCheck | None,
    answer: RawSolution,
    on_progress: ProgressCallback | None,
    started: float,
    stats: SearchStats,
    start: Sequence[Sequence[int]] | None = None,
) -> RawSolution:
    """The team model's ``answer`` improved by the neighbourhood search from its plan (or from ``start``)
    until ``deadline`` (``CpsatConfig.polish_above``), unless it is proven, has no plan, or the time is up
    or a stop came.

    The search's improvements are reported with the answer's bound (valid for every plan), so progress stays
    monotone: each is above the start's exact objective, which is at least what the team model reported
    (nothing, when ``start`` is given: the team model found no plan).
    """
    objective = answer.objective
    start = answer.trajectories if start is None else start
    if answer.status != "feasible" or start is None or objective is None:
        return answer
    if time.perf_counter() >= deadline or (stop is not None and stop()):
        return answer

    def report(incumbent: _Incumbent) -> None:
        if on_progress is not None:
            gap = gap_of(incumbent.objective, answer.bound)
            elapsed = time.perf_counter() - started
            solutions = answer.solutions + incumbent.solutions
            on_progress(Progress(incumbent.objective, answer.bound, gap, elapsed, solutions))

    searched = _improve_by_neighbourhoods(problem, params, config, deadline, stop, report, start)
    stats.phases.append(f"polish:{searched.solutions}")
    if searched.objective <= objective:
        return answer
    better = dataclasses.replace(
        answer,
        trajectories=searched.trajectories,
        objective=searched.objective,
        solutions=answer.solutions + searched.solutions,
    )
    return _proven_by_bound(better)


def position_cells(problem: Problem) -> int:
    """The (agent, time, node) cells the team model gets a position literal for: the nodes within reach of
    each agent's anchor by each time it is present (:meth:`_Builder._step_positions`), from BFS distances
    alone. The build's cost is about proportional to it (bench/README.md)."""
    total = 0
    for agent in problem.agents:
        first, node = agent.anchor
        within = [0] * (problem.horizon + 1)
        for d in _distances(problem, node).values():
            if d <= problem.horizon:
                within[d] += 1
        reach = 0
        for k in range(problem.horizon + 1):
            if k >= first:
                reach += within[k - first]
            if k > first and agent.present(k):
                total += reach
    return total


def team_model_too_large(config: CpsatConfig, cells: int, seconds: float) -> bool:
    """Whether a problem of ``cells`` position cells (:func:`position_cells`) is too large for the team model
    in ``seconds`` (docs/design.md §4.1): over ``config.neighbourhoods_alone_above`` cells a second, a rate
    that past ``config.team_model_square_from`` cells falls as ``team_model_square_from / cells``
    (:func:`_over_scaled_rate`). The first None: never too large; the second: the rate alone."""
    return _over_scaled_rate(config, config.neighbourhoods_alone_above, cells, seconds)


def team_model_polished(config: CpsatConfig, cells: int, seconds: float) -> bool:
    """Whether the team model's search of a problem of ``cells`` position cells leaves the end of a limit of
    ``seconds`` to :func:`_polish`: over ``config.polish_above`` cells a second, scaled as in
    :func:`team_model_too_large` (which decides first whether the team model runs at all). None: never."""
    return _over_scaled_rate(config, config.polish_above, cells, seconds)


def _over_scaled_rate(config: CpsatConfig, rate: float | None, cells: int, seconds: float) -> bool:
    """Whether ``cells`` position cells are more than ``rate`` cells a second over ``seconds``, the rate (one
    of ``neighbourhoods_alone_above``, ``polish_above``; None: never) multiplied by 1 up to
    ``config.team_model_square_from`` cells and by ``team_model_square_from / cells`` past it."""
    if rate is None:
        return False
    square_from = config.team_model_square_from
    scale = 1.0 if square_from is None or cells <= square_from else square_from / cells
    return cells > rate * scale * seconds


def _solve_neighbourhoods_first(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    on_progress: ProgressCallback | None,
    stop: StopCheck | None,
    stats: SearchStats,
    cells: int | None = None,
    started: float | None = None,
) -> RawSolution:
    """The neighbourhood search for ``config.neighbourhood_share`` of the time, then the team model (hinted
    with its plan where ``config.neighbourhood_hint``) for the rest (docs/design.md §4.1). The answer is the
    better plan of the two, with the team model's bound; progress stays monotone across them. A search that
    improved nothing on everyone staying put leaves the answer to the team model alone (as without it).

    Alone (share 1: problems too large for the team model, ``cells`` of them): the search runs to 90% of the
    limit, growing its neighbourhoods while time is left; the team model follows only if the time left is no
    longer too short for it, which never happens where the caller counted the ``cells`` (it chose the search
    alone because the whole limit was too short, so what is left is too), only where it passes none (the
    settings ``neighbourhoods`` with ``neighbourhood_share`` 1). Its answer is the search's best plan (its
    start if nothing was better, none if no step's model was built in time) with the visits' bound (M per
    agent where they are off) plus each team task's weight, optimal where it reaches that bound.

    ``started``: when the caller's clock began (the time limit counts from there; counting the cells takes
    a few tenths of a second at the size caps)."""
    started = time.perf_counter() if started is None else started
    best_reported: list[int | None] = [None]
    visited = visit_facts(problem, params) if config.visit_bounds else AgentFacts()
    team_weights = _team_weights(problem, params)
    visit_bound = visited.team_bound(len(problem.agents), params.M, team_weights=team_weights)
    trivial = float(len(problem.agents) * params.M + team_weights) if visit_bound is None else visit_bound
    """A bound before any model (the team model's may never come): the visits' (P_j <= M for an agent they
    say nothing of), plus each team task's weight (weight * rho_t <= weight). Reported with the search's
    progress, so that a client watching it sees its gap (it saw none until the end)."""

    def report(incumbent: _Incumbent) -> None:
        best_reported[0] = incumbent.objective
        if on_progress is not None:
            elapsed = time.perf_counter() - started
            gap = gap_of(incumbent.objective, trivial)
            on_progress(Progress(incumbent.objective, trivial, gap, elapsed, incumbent.solutions))

    def improving(progress: Progress) -> None:
        if progress.objective is not None and progress.objective > (best_reported[0] or -math.inf):
            best_reported[0] = progress.objective
            if on_progress is not None:
                # The team model's bound, never above the one reported with the search's plans.
                bound = trivial if progress.bound is None else min(progress.bound, trivial)
                on_progress(
                    dataclasses.replace(
                        progress,
                        bound=bound,
                        gap=gap_of(progress.objective, bound),
                        elapsed_s=time.perf_counter() - started,
                    )
                )

    parameters = {**_parameters(params, config), "max_time_in_seconds": params.time_limit_s}
    alone = config.neighbourhood_share >= 1
    if alone:
        # Alone, the search stops where the team model's build would (BUILD_SHARE: freeing a step's partial
        # model and scoring the answer take the rest), and grows its neighbourhoods while time is left.
        deadline = started + BUILD_SHARE * params.time_limit_s
        # At least the first size (CpsatConfig checks that it does not exceed the largest).
        config = dataclasses.replace(
            config, neighbourhood_max_size=max(len(problem.agents), config.neighbourhood_size)
        )
    else:
        deadline = started + config.neighbourhood_share * params.time_limit_s
    searched = _improve_by_neighbourhoods(problem, params, config, deadline, stop, report)
    stats.phases.append(f"neighbourhoods:{searched.solutions}")
    rest = params.time_limit_s - (time.perf_counter() - started)
    # The team model after the search alone only where it is no longer too large for the time left (its
    # ``cells``, counted by the caller). With cells this is never so (the caller's test was on the whole
    # limit); it is kept as a test rather than assumed, so that a caller counting otherwise stays right.
    team_fits = not alone or cells is None or not team_model_too_large(config, cells, rest)
    if alone and not team_fits and searched.steps == 0:
        # No neighbourhood model was built in time (at the size caps): no plan, like an unfinished build.
        return RawSolution("unknown", None, None, None, 0, BACKEND, parameters)
    if searched.solutions == 0 and team_fits:
        if rest <= 0 or (stop is not None and stop()):
            return RawSolution("unknown", None, None, None, 0, BACKEND, parameters)
        team = _solve_team(
            problem,
            dataclasses.replace(params, time_limit_s=rest),
            config,
            improving,
            stop,
            stats,
            AgentFacts(),
        )
        bound = trivial if team.bound is None else min(team.bound, trivial)
        return _proven_by_bound(
            dataclasses.replace(
                team,
                bound=bound if team.trajectories is not None else team.bound,
                parameters={**team.parameters, "max_time_in_seconds": params.time_limit_s},
            )
        )
    # With no improvement (the search alone, steps searched), the start: everyone staying put, or a replan's
    # warm start, scored exactly like any plan.
    found = RawSolution(
        "feasible",
        searched.trajectories,
        searched.objective,
        trivial,
        max(searched.solutions, 1),
        BACKEND,
        parameters,
    )
    if rest <= 0 or (stop is not None and stop()) or not team_fits:
        return _proven_by_bound(found)
    facts = AgentFacts(hint=dict(enumerate(searched.trajectories)) if config.neighbourhood_hint else {})
    team = _solve_team(
        problem, dataclasses.replace(params, time_limit_s=rest), config, improving, stop, stats, facts
    )
    if team.trajectories is None or team.objective is None or team.objective < searched.objective:
        bound = trivial if team.bound is None else min(trivial, team.bound)
        return _proven_by_bound(
            dataclasses.replace(found, bound=bound, solutions=searched.solutions + team.solutions)
        )
    return dataclasses.replace(
        team,
        solutions=searched.solutions + team.solutions,
        parameters={**team.parameters, "max_time_in_seconds": params.time_limit_s},
    )


def _proven_by_bound(answer: RawSolution) -> RawSolution:
    """A feasible answer whose objective reaches its (valid) bound is optimal: nothing can score more."""
    bound, objective = answer.bound, answer.objective
    if answer.status == "feasible" and bound is not None and objective is not None and objective >= bound:
        return dataclasses.replace(answer, status="optimal")
    return answer
