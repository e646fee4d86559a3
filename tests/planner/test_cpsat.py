"""The ``cpsat`` encoding (docs/design.md §4.1) against brute force, the case study, and its anytime contract.

Evidence, in the three kinds of docs/design.md §8.10:

- property tests: on 30 seeded tiny random instances (every operator, negated CATs, aug/al parts with counts
  0..2, a label no node carries, a capability nobody has, collaboration on and off, M just above T_p or 50;
  a test counts that the seeds really cover all of these), EVERY group trajectory is scored with the
  reference evaluator and the solver's optimum, bound and returned plan must match, under the default
  model and under every model switch turned the other way. (A seeded generator rather than the Hypothesis
  strategies of ``formula_strategies.py``: derandomised Hypothesis drew nearly only tiny, collaboration-off
  cases at this example count.)
- the exact-objective recomputation used for unproven incumbents, on random valid trajectories;
- a table of cases: the four case-study fixtures give exactly the expected objective, satisfied count and
  total motion;
- anytime behaviour: a stop after the first solution, a stop while nothing new is found, a tiny time
  limit, throttled monotone progress reports.
"""

from __future__ import annotations

import itertools
import random
import threading
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import replace
from typing import Any

import pytest
from ortools.sat.python import cp_model

from planner.encodings.base import Progress, SolveParams
from planner.encodings.cpsat import DEFAULT_CONFIG, SearchStats, solve_cpsat, solve_with_config
from planner.encodings.cpsat_model import _build, _Builder, _exact_objective, _fix, _Variables
from planner.encodings.cpsat_run import _ProgressReporter, _stay_put
from planner.errors import SolveError
from planner.evaluator import evaluate
from planner.formula import (
    FALSE,
    TRUE,
    Always,
    And,
    Cat,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Part,
    Until,
    walk,
)
from planner.problem import Problem, load_problem
from planner.syntax import to_text
from tests.conftest import EXPECTED, fixture
from tests.planner.seeds import over_seeds, seeds

LABELS = ("A", "B", "Z")
"""Z is carried by no node: such a label never holds (docs/design.md §2)."""
CAPABILITIES = ("c1", "c2", "c3")
"""c3 is held by no agent: its CAT parts follow the paper's special cases."""
MAX_GROUP_TRAJECTORIES = 4000
"""Brute force scores every group trajectory with the evaluator; this keeps each example well under 1 s."""

ALTERNATIVES = {
    "everything-off": replace(
        DEFAULT_CONFIG,
        polarity=False,
        transitions="both",
        symmetry="none",
        distance_bounds=False,
        freeze_idle=False,
        all_satisfied_first=False,
        hint=False,
        helpers="pairwise",
        relaxed_bounds=False,
    ),
    "forward": replace(DEFAULT_CONFIG, transitions="forward"),
    "pairwise": replace(DEFAULT_CONFIG, helpers="pairwise"),
    "no-relaxed-bounds": replace(DEFAULT_CONFIG, relaxed_bounds=False),
}
"""Every model switch of CpsatConfig the other way round from the defaults (each must keep the optimum)."""


def params_for(problem: Problem, *, time_limit_s: float = 30.0, workers: int = 1) -> SolveParams:
    return SolveParams(
        time_limit_s=time_limit_s,
        random_seed=0,
        num_workers=workers,
        collaboration=problem.options.collaboration,
        M=problem.options.M,
    )


def named(problem: Problem, trajectories: Sequence[Sequence[int]]) -> dict[str, list[str]]:
    return problem.named(trajectories)


def score(problem: Problem, trajectories: Sequence[Sequence[int]]) -> int:
    """The reference evaluator's objective; it also rejects a trajectory that breaks the motion rules."""
    return evaluate(problem, named(problem, trajectories)).objective


def paths(problem: Problem, start: int) -> list[tuple[int, ...]]:
    """Every trajectory of T_p steps from ``start`` along ``problem.successors``."""
    found: list[tuple[int, ...]] = [(start,)]
    for _ in range(problem.horizon):
        found = [(*path, nxt) for path in found for nxt in problem.successors[path[-1]]]
    return found


def group_trajectories(problem: Problem) -> Iterator[tuple[tuple[int, ...], ...]]:
    return itertools.product(*(paths(problem, agent.start) for agent in problem.agents))


def count_group_trajectories(problem: Problem) -> int:
    total = 1
    for agent in problem.agents:
        total *= len(paths(problem, agent.start))
    return total


def brute_force_optimum(problem: Problem) -> int:
    return max(score(problem, group) for group in group_trajectories(problem))


# -- tiny random instances -----------------------------------------------------------------------------------

SHAPES: dict[str, dict[str, Any]] = {
    "grid 2x2": {"grid": {"rows": 2, "cols": 2}},
    "grid 1x3": {"grid": {"rows": 1, "cols": 3}},
    "grid 2x3": {"grid": {"rows": 2, "cols": 3}},
    "directed cycle": {"graph": {"nodes": ["p", "q", "r"], "edges": [["p", "q"], ["q", "r"], ["r", "p"]]}},
    "path with a sink": {
        "graph": {"nodes": ["p", "q", "r", "s"], "edges": [["p", "q"], ["q", "r"], ["r", "q"]]}
    },
}


def node_ids(shape: dict[str, Any]) -> list[str]:
    if "grid" in shape:
        rows, cols = shape["grid"]["rows"], shape["grid"]["cols"]
        return [f"{r},{c}" for r in range(rows) for c in range(cols)]
    return list(shape["graph"]["nodes"])


def random_cat(rng: random.Random) -> Cat:
    """A CAT over labels A, B, Z (Z carried nowhere) and capabilities c1, c2, c3 (c3 held by nobody)."""

    def part() -> Part:
        return Part(rng.choice(CAPABILITIES), rng.randint(0, 2))

    aug = part() if rng.random() < 0.7 else None
    al = part() if rng.random() < 0.5 else None
    return Cat(rng.choice(LABELS), rng.random() < 0.3, aug, al)


def random_formula(rng: random.Random, budget: int, max_horizon: int) -> Formula:
    """A random task of at most ``budget`` nodes and horizon at most ``max_horizon``, any operator."""
    if budget <= 1 or rng.random() < 0.15:
        roll = rng.random()
        return TRUE if roll < 0.05 else FALSE if roll < 0.1 else random_cat(rng)
    op = rng.choice(("!", "&", "|", "->", "F", "G", "U", "F", "G", "U"))
    if op == "!":
        return Not(random_formula(rng, budget - 1, max_horizon))
    if op in ("&", "|", "->") or max_horizon == 0:
        left = random_formula(rng, budget // 2, max_horizon)
        right = random_formula(rng, budget - budget // 2 - 1, max_horizon)
        return And(left, right) if op == "&" else Or(left, right) if op == "|" else Implies(left, right)
    b = rng.randint(0, max_horizon)
    a = rng.randint(0, b)
    if op == "U":
        half = budget // 2
        inner = max_horizon - b
        return Until(a, b, random_formula(rng, half, inner), random_formula(rng, budget - half - 1, inner))
    child = random_formula(rng, budget - 1, max_horizon - b)
    return Eventually(a, b, child) if op == "F" else Always(a, b, child)


def tiny_problem(seed: int) -> Problem:
    """1-3 agents on a tiny grid or graph with random labels, capabilities, tasks, collaboration and M,
    small enough that every group trajectory can be scored."""
    rng = random.Random(seed)
    # Every fifth seed: three agents on the directed cycle, where horizon 3 still fits the brute force and
    # M = T_p + 1 makes the objective non-lexicographic (2 M < n T_p).
    crowded = seed % 5 == 4
    environment = dict(SHAPES["directed cycle" if crowded else rng.choice(sorted(SHAPES))])
    nodes = node_ids(environment)
    environment["labels"] = {
        "A": rng.sample(nodes, rng.randint(0, len(nodes))),
        "B": rng.sample(nodes, rng.randint(1, 2)),
        "Z": [],
    }
    n_agents = 3 if crowded else rng.choice((1, 2, 2, 3, 3))
    caps = [sorted(c for c in ("c1", "c2") if rng.random() < 0.6) for _ in range(n_agents)]
    starts = [rng.choice(nodes) for _ in range(n_agents)]
    for max_horizon in (3, 2, 1, 0):
        tasks = [random_formula(rng, rng.randint(3, 8), max_horizon) for _ in range(n_agents)]
        agents = [
            {"id": f"r{i}", "capabilities": caps[i], "start": starts[i], "task": to_text(task)}
            for i, task in enumerate(tasks)
        ]
        problem = load_problem({"environment": environment, "agents": agents})
        if count_group_trajectories(problem) <= MAX_GROUP_TRAJECTORIES:
            break
    # M just above T_p makes the objective non-lexicographic for several agents (the single-phase path).
    m = rng.choice((problem.horizon + 1, 50))
    return problem.with_options(M=m, collaboration=rng.random() < 0.7)


SEEDS = seeds(30)


def test_the_random_instances_exercise_every_feature() -> None:
    """So that a change to the generator cannot silently thin the brute-force check below."""
    seen: Counter[str] = Counter()
    for seed in SEEDS:
        problem = tiny_problem(seed)
        n = len(problem.agents)
        seen[f"{n} agents"] += 1
        seen["collaboration" if problem.options.collaboration else "no collaboration"] += 1
        seen["lexicographic" if 2 * problem.options.M >= n * problem.horizon else "not lexicographic"] += 1
        seen["horizon >= 2"] += problem.horizon >= 2
        for agent in problem.agents:
            for node in walk(agent.task):
                seen[type(node).__name__] += 1
                if isinstance(node, Cat):
                    seen["negated"] += node.negated
                    seen["aug and al"] += node.aug is not None and node.al is not None
                    seen[f"label {node.label}"] += 1
                    for part in (node.aug, node.al):
                        if part is not None:
                            seen[f"count {part.count}"] += 1
                            seen[f"capability {part.capability}"] += 1
    wanted = [
        *(f"{n} agents" for n in (1, 2, 3)),
        *("collaboration", "no collaboration", "lexicographic", "not lexicographic", "horizon >= 2"),
        *("TrueF", "FalseF", "Cat", "Not", "And", "Or", "Implies", "Eventually", "Always", "Until"),
        *("negated", "aug and al"),
        *(f"count {c}" for c in (0, 1, 2)),
        *(f"capability {c}" for c in CAPABILITIES),
        *(f"label {label}" for label in LABELS),
    ]
    assert [w for w in wanted if seen[w] == 0] == []


@over_seeds(SEEDS)
def test_optimum_equals_brute_force_under_every_model_choice(seed: int) -> None:
    problem = tiny_problem(seed)
    best = brute_force_optimum(problem)
    for config in (DEFAULT_CONFIG, *ALTERNATIVES.values()):
        raw = solve_with_config(problem, params_for(problem), config)
        assert raw.status == "optimal", config
        assert raw.objective == best, config
        assert raw.bound == best, config
        assert raw.trajectories is not None
        assert score(problem, raw.trajectories) == raw.objective, config
        assert raw.backend == "CP-SAT"
        assert raw.solutions >= 1


def model_objective_of(builder: _Builder, variables: _Variables, trajectories: list[list[int]]) -> int:
    """The model's optimum with every position fixed to ``trajectories`` and the symmetry order lifted."""
    fixed = builder.model.clone()
    _fix(fixed, builder.symmetry_switch, False)
    for path, per_time in zip(trajectories, variables.x, strict=True):
        for k, at in enumerate(per_time):
            for q, lit in at.items():
                if not isinstance(lit, bool):
                    _fix(fixed, lit, q == path[k])
    fixed.proto.clear_solution_hint()
    solver = cp_model.CpSolver()
    solver.parameters.num_workers = 1
    assert solver.solve(fixed) == cp_model.OPTIMAL
    return round(solver.objective_value)


@over_seeds(SEEDS)
def test_the_model_with_the_positions_fixed_scores_any_trajectory_as_the_evaluator(seed: int) -> None:
    """The polarity argument of ``_Builder`` on which an unproven incumbent's exact objective rests
    (``_exact_objective`` takes the evaluator's score for it): with the positions fixed and the symmetry
    order lifted, the model's optimum is the trajectory's true score."""
    problem = tiny_problem(seed)
    rng = random.Random(seed)
    builder, variables = _build(problem, params_for(problem), DEFAULT_CONFIG)
    stay = [[agent.start] * (problem.horizon + 1) for agent in problem.agents]
    everything = list(group_trajectories(problem))
    for group in [stay, *(rng.choice(everything) for _ in range(4))]:
        # A frozen (idle) agent has no position variables: it can only stay at its start.
        trajectories = [stay[j] if j in builder.frozen else list(path) for j, path in enumerate(group)]
        assert model_objective_of(builder, variables, trajectories) == score(problem, trajectories)
        assert _exact_objective(builder, trajectories) == score(problem, trajectories)


def test_the_stay_put_answer_is_scored_by_the_evaluator_and_refused_when_it_breaks_a_required_task() -> None:
    """When no solve found anything (out of time, stopped), everyone staying put is the answer: with its
    exact objective, or none at all if staying put breaks a required task."""
    problem = line_problem(["F[0,2] <A>", "G[0,2] !<A>"], [[], []], M=10)
    builder, _ = _build(problem, params_for(problem), replace(DEFAULT_CONFIG, freeze_idle=False))
    answer = _stay_put(builder, _ProgressReporter(None, time.perf_counter()), {})
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    assert (answer.status, answer.trajectories) == ("feasible", stay)
    assert answer.objective == score(problem, stay) == -10 + 10
    required = replace(problem, agents=(replace(problem.agents[0], required=True), problem.agents[1]))
    builder, _ = _build(required, params_for(required), replace(DEFAULT_CONFIG, freeze_idle=False))
    answer = _stay_put(builder, _ProgressReporter(None, time.perf_counter()), {})
    assert (answer.status, answer.trajectories, answer.objective) == ("unknown", None, None)


# -- hand-made cases -----------------------------------------------------------------------------------------


def line_problem(
    tasks: Sequence[str], capabilities: Sequence[Sequence[str]], starts: Sequence[str] = (), **options: Any
) -> Problem:
    """Agents on a 1x3 grid "0,0" - "0,1" - "0,2", starting at ``starts`` (default "0,0"); only "0,2"
    carries A."""
    starts = list(starts) or ["0,0"] * len(tasks)
    agents = [
        {"id": f"r{i}", "capabilities": list(caps), "start": start, "task": task}
        for i, (task, caps, start) in enumerate(zip(tasks, capabilities, starts, strict=True))
    ]
    environment = {"grid": {"rows": 1, "cols": 3}, "labels": {"A": ["0,2"]}}
    return load_problem({"environment": environment, "agents": agents, "options": options})


def test_a_walk_to_a_label_costs_its_moves() -> None:
    problem = line_problem(["F[0,3] <A>"], [[]])
    raw = solve_cpsat(problem, params_for(problem))
    assert (raw.status, raw.objective) == ("optimal", 50 - 2)
    assert raw.trajectories is not None
    assert raw.trajectories[0][:3] == [0, 1, 2] or raw.trajectories[0][-1] == 2


def test_an_unreachable_task_stays_put() -> None:
    problem = line_problem(["F[0,1] <A>"], [[]])
    raw = solve_cpsat(problem, params_for(problem))
    assert (raw.status, raw.objective, raw.trajectories) == ("optimal", -50, [[0, 0]])


def test_an_idle_agent_nobody_reads_stays_at_its_start() -> None:
    # r1's task is decided (false) whatever it does and no CAT reads it: it is frozen and must not move.
    problem = line_problem(["F[0,2] <A>", "false"], [[], ["c1"]])
    raw = solve_cpsat(problem, params_for(problem))
    assert raw.objective == (50 - 2) + (-50)
    assert raw.trajectories is not None
    assert raw.trajectories[1] == [0, 0, 0]


def test_a_helper_that_a_cat_reads_moves_to_help() -> None:
    # r0 needs the c1 agent r1 with it at time 1 (B is carried nowhere). r1 starts at "0,2", two steps
    # away: both must step to "0,1".
    problem = line_problem(["F[1,1] <B, {c1,1}>", "true"], [[], ["c1"]], ["0,0", "0,2"])
    raw = solve_cpsat(problem, params_for(problem))
    assert raw.trajectories is not None
    assert raw.objective == 50 + 50 - 2
    assert raw.trajectories[0][1] == raw.trajectories[1][1] == 1
    off = solve_cpsat(problem, replace(params_for(problem), collaboration=False))
    assert off.objective == -50 + 50  # without collaboration nobody moves for a task that cannot hold
    assert off.trajectories == [[0, 0], [2, 2]]


def test_reported_parameters_make_the_run_reproducible() -> None:
    problem = line_problem(["F[0,3] <A>"], [[]])
    params = replace(params_for(problem, time_limit_s=7.5, workers=2), random_seed=11)
    raw = solve_cpsat(problem, params)
    assert raw.parameters["num_workers"] == 2
    assert raw.parameters["random_seed"] == 11
    assert raw.parameters["max_time_in_seconds"] == 7.5
    for name, value in DEFAULT_CONFIG.solver_parameters.items():
        assert raw.parameters[name] == value


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_case_study_numbers(name: str, workers: int) -> None:
    """With 2 workers the full-problem solver is the core-based search (CpsatConfig.portfolio; CP-SAT's log
    on these models says "1 full problem subsolver: [core]"): it must reach the same proven optimum."""
    problem = load_problem(fixture(name))
    raw = solve_cpsat(problem, params_for(problem, workers=workers))
    expected = EXPECTED[name]
    assert raw.status == "optimal"
    assert raw.objective == expected["objective"]
    assert raw.trajectories is not None
    scored = evaluate(problem, named(problem, raw.trajectories))
    assert scored.objective == raw.objective
    assert sum(agent.satisfied for agent in scored.agents) == expected["satisfied"]
    assert sum(agent.motion_cost for agent in scored.agents) == expected["total_motion"]


# -- anytime: stop, time limit, progress ---------------------------------------------------------------------


def hard_problem() -> Problem:
    """The case-study team, doubled, on a 7x7 grid with a wall of Water and longer tasks: CP-SAT needs far
    more than a few seconds to prove it, so stops and limits are exercised mid-search."""
    agents = [
        {
            "id": f"a{i}",
            "capabilities": ["carry"],
            "start": "3,3",
            "task": "F[0,8] (<Scenic> & F[0,6] <Upload, {WiFi,1}>)",
        }
        for i in range(2)
    ] + [
        {
            "id": f"g{i}",
            "capabilities": ["WiFi", "wheels"],
            "start": "3,3",
            "task": "F[0,14] <Goal> & G[0,14] <!Water, {carry,1}, {wheels,1}>",
        }
        for i in range(4)
    ]
    labels = {
        "Water": [f"2,{c}" for c in range(7)],
        "Goal": ["0,6", "0,0"],
        "Scenic": ["6,0"],
        "Upload": ["6,6"],
    }
    return load_problem({"environment": {"grid": {"rows": 7, "cols": 7}, "labels": labels}, "agents": agents})


def assert_valid_incumbent(problem: Problem, status: str, trajectories: Any, objective: int | None) -> None:
    assert status in ("feasible", "optimal")
    assert trajectories is not None and objective is not None
    assert score(problem, trajectories) == objective  # a valid plan, and its objective is exact


def test_stop_after_the_first_solution_keeps_a_valid_incumbent() -> None:
    problem = hard_problem()
    seen = threading.Event()
    started = time.perf_counter()
    raw = solve_cpsat(problem, params_for(problem, time_limit_s=60), lambda _: seen.set(), seen.is_set)
    assert time.perf_counter() - started < 20  # the stop ended the search, not the 60 s limit
    assert seen.is_set()
    assert_valid_incumbent(problem, raw.status, raw.trajectories, raw.objective)
    assert raw.status == "feasible"


def test_stop_while_no_new_solution_comes() -> None:
    """A stop one second after the first incumbent (the search goes on finding nothing better) keeps it."""
    problem = hard_problem()
    first: list[float] = []

    def on_progress(_: Progress) -> None:
        if not first:
            first.append(time.perf_counter())

    started = time.perf_counter()
    raw = solve_cpsat(
        problem,
        params_for(problem, time_limit_s=60),
        on_progress,
        lambda: bool(first) and time.perf_counter() > first[0] + 1.0,
    )
    assert first and time.perf_counter() - first[0] < 5
    assert time.perf_counter() - started < 20
    assert_valid_incumbent(problem, raw.status, raw.trajectories, raw.objective)


def test_a_tiny_time_limit_never_claims_optimality() -> None:
    problem = hard_problem()
    raw = solve_cpsat(problem, params_for(problem, time_limit_s=0.05))
    assert raw.status in ("feasible", "unknown")
    if raw.status == "feasible":
        assert_valid_incumbent(problem, raw.status, raw.trajectories, raw.objective)
        assert raw.bound is None or raw.objective is None or raw.bound >= raw.objective
    else:
        assert raw.trajectories is None and raw.objective is None


def test_progress_is_throttled_and_monotone() -> None:
    problem = hard_problem()
    reports: list[tuple[float, Progress]] = []
    stats = SearchStats()
    raw = solve_with_config(
        problem,
        params_for(problem, time_limit_s=5.0),  # room for the relaxed solves and the build on a busy machine
        DEFAULT_CONFIG,
        lambda p: reports.append((time.perf_counter(), p)),
        stats=stats,
    )
    assert reports, "the first solution is always reported"
    objectives = [p.objective for _, p in reports]
    assert all(o is not None for o in objectives)
    assert objectives == sorted(objectives)  # type: ignore[type-var]
    counts = [p.solutions for _, p in reports]
    assert counts == sorted(set(counts))
    assert [p.elapsed_s for _, p in reports] == sorted(p.elapsed_s for _, p in reports)
    for _, p in reports:
        assert p.bound is not None and p.objective is not None and p.bound >= p.objective
        assert p.gap is not None and p.gap >= 0
    # Between reports at least ~0.25 s, except the last one, which flushes a held-back final incumbent.
    stamps = [t for t, _ in reports[:-1]]
    assert all(b - a >= 0.2 for a, b in itertools.pairwise(stamps))
    assert raw.objective is not None and raw.objective >= objectives[-1]  # type: ignore[operator]


@pytest.mark.timing
def test_a_stop_requested_before_the_search_ends_the_build_with_no_plan() -> None:
    """The build polls ``stop`` too: a stop that is already requested ends it before any search."""
    problem = hard_problem()
    started = time.perf_counter()
    raw = solve_cpsat(problem, params_for(problem, time_limit_s=60), None, lambda: True)
    assert time.perf_counter() - started < 2
    assert (raw.status, raw.trajectories, raw.objective, raw.solutions) == ("unknown", None, None, 0)


def test_config_solver_parameters_reach_cp_sat() -> None:
    problem = line_problem(["F[0,3] <A>"], [[]])
    config = replace(
        DEFAULT_CONFIG, solver_parameters={"search_branching": "FIXED_SEARCH", "cp_model_presolve": False}
    )
    raw = solve_with_config(problem, params_for(problem), config)
    assert raw.parameters["search_branching"] == "FIXED_SEARCH"
    assert raw.parameters["cp_model_presolve"] is False
    assert raw.objective == 48
    with pytest.raises(SolveError, match="no_such_field"):
        solve_with_config(
            problem, params_for(problem), replace(config, solver_parameters={"no_such_field": 1})
        )
