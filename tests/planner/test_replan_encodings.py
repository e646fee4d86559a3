"""Both encodings on replanned problems (docs/design.md §9): history, departures and joins, checked against
brute force on tiny random instances (the generators of tests/planner/test_cpsat.py with an executed
prefix added), and the fast encoding's model shrinking with the prefix."""

from __future__ import annotations

import dataclasses
import itertools
import random
from collections import Counter
from collections.abc import Iterator

import pytest

from planner.encodings.cpsat import DEFAULT_CONFIG, solve_with_config
from planner.encodings.cpsat_model import _Builder
from planner.encodings.paper import solve_paper
from planner.errors import TrajectoryError
from planner.evaluator import check_trajectories
from planner.problem import Agent, Problem
from planner.solve import solve
from tests.planner.seeds import over_seeds, seeds
from tests.planner.test_cpsat import ALTERNATIVES, params_for, paths, score, tiny_problem
from tests.planner.test_replan_evaluator import agent as spec
from tests.planner.test_replan_evaluator import world


def walk_from(rng: random.Random, problem: Problem, start: int, steps: int) -> list[int]:
    """A random trajectory of ``steps`` moves from ``start`` (stays included)."""
    found = [start]
    for _ in range(steps):
        found.append(rng.choice(problem.successors[found[-1]]))
    return found


def with_presence(problem: Problem, seed: int) -> Problem:
    """``problem`` replanned at a random k: random histories, some agents departing, some joining."""
    rng = random.Random(seed * 7919 + 1)
    horizon = problem.horizon
    k = rng.randint(1, horizon - 1) if horizon >= 2 else 0
    agents: list[Agent] = []
    for agent in problem.agents:
        roll = rng.random()
        joins = rng.randint(1, horizon) if roll < 0.25 and horizon >= 1 else 0
        departs = rng.randint(joins, horizon) if 0.25 <= roll < 0.55 else None
        end = k if departs is None else min(k, departs)
        history: tuple[int, ...] = ()
        if joins <= end:
            history = tuple(walk_from(rng, problem, agent.start, end - joins))
        agents.append(dataclasses.replace(agent, history=history, departs=departs, joins=joins))
    return dataclasses.replace(problem, agents=tuple(agents))


def valid_paths(problem: Problem, j: int) -> list[tuple[int, ...]]:
    """Agent j's trajectories that keep its history and padding (the evaluator decides)."""
    alone = dataclasses.replace(problem, agents=(problem.agents[j],))
    agent = problem.agents[j]
    found = []
    for path in paths(problem, agent.start):
        try:
            check_trajectories(alone, {agent.id: [problem.nodes[q] for q in path]})
        except TrajectoryError:
            continue
        found.append(path)
    return found


def group_trajectories(problem: Problem) -> Iterator[tuple[tuple[int, ...], ...]]:
    return itertools.product(*(valid_paths(problem, j) for j in range(len(problem.agents))))


def brute_force_optimum(problem: Problem) -> int:
    return max(score(problem, group) for group in group_trajectories(problem))


SEEDS = seeds(30)


def test_the_replanned_instances_exercise_history_departures_and_joins() -> None:
    seen: Counter[str] = Counter()
    for seed in SEEDS:
        problem = with_presence(tiny_problem(seed), seed)
        for agent in problem.agents:
            seen["history"] += len(agent.history) > 1
            seen["departs"] += agent.departs is not None and agent.departs < problem.horizon
            seen["joins"] += agent.joins > 0
            seen["departed before k"] += bool(agent.history) and agent.departs == agent.anchor[0]
        seen["k > 0"] += (problem.executed_until or 0) > 0
    assert all(seen[key] >= 3 for key in ("history", "departs", "joins", "departed before k", "k > 0")), seen


@over_seeds(SEEDS)
def test_cpsat_optimum_equals_brute_force_with_history_departures_and_joins(seed: int) -> None:
    problem = with_presence(tiny_problem(seed), seed)
    best = brute_force_optimum(problem)
    for config in (DEFAULT_CONFIG, *ALTERNATIVES.values()):
        raw = solve_with_config(problem, params_for(problem), config)
        assert raw.status == "optimal", config
        assert raw.trajectories is not None
        assert score(problem, raw.trajectories) == raw.objective == best, config


def test_a_replan_at_k_has_fewer_variables_than_the_original() -> None:
    problem = tiny_problem(3)
    assert problem.horizon >= 2
    rng = random.Random(3)
    sizes = []
    for k in range(problem.horizon + 1):
        agents = tuple(
            dataclasses.replace(a, history=tuple(walk_from(rng, problem, a.start, k))) for a in problem.agents
        )
        builder = _Builder(dataclasses.replace(problem, agents=agents), params_for(problem), DEFAULT_CONFIG)
        builder.build()
        sizes.append(len(builder.model.proto.variables))
    assert sizes == sorted(sizes, reverse=True) and sizes[-1] < sizes[0], sizes


@over_seeds(SEEDS)
def test_paper_optimum_equals_brute_force_with_history_departures_and_joins(seed: int) -> None:
    problem = with_presence(tiny_problem(seed), seed)
    raw = solve_paper(problem, params_for(problem))
    assert raw.status == "optimal" and raw.trajectories is not None
    assert score(problem, raw.trajectories) == raw.objective == brute_force_optimum(problem)


def hand_worked() -> dict[str, Problem]:
    """The worlds of tests/planner/test_replan_evaluator.py, where absence decides the optimum."""
    lifted = "G[0,2] <Lift, {carry,1}>"
    return {
        "helper departs": world(spec("g", "a", lifted), spec("h", "a", "true", ["carry"], departs=1)),
        "limiter departs": world(
            spec("g", "a", "G[1,2] <Lift, {carry,1}, {wheels,1}>"),
            spec("h", "a", "true", ["carry"]),
            spec("w", "a", "true", ["wheels"], departs=0),
        ),
        "helper joins": world(
            spec("g", "a", "F[0,2] <Lift, {carry,1}>", history=["a"]),
            spec("h", "b", "F[2,2] true", ["carry"], joins=1),
        ),
        "departed goal": world(spec("d", "a", "F[0,3] <Goal>", departs=2)),
        "negated atom": world(spec("d", "c", "G[0,3] <!Goal> | F[2,3] <Goal>", departs=2)),
        "history": world(
            spec("d", "a", "F[0,4] <Goal>", history=["a", "b"]),
            spec("e", "d", "G[0,4] <!Goal>", history=["d", "c"]),
        ),
    }


@pytest.mark.parametrize("name", sorted(hand_worked()))
def test_both_encodings_agree_with_brute_force_where_absence_decides(name: str) -> None:
    problem = hand_worked()[name]
    best = brute_force_optimum(problem)
    for raw in (
        solve_with_config(problem, params_for(problem), DEFAULT_CONFIG),
        solve_paper(problem, params_for(problem)),
    ):
        assert raw.status == "optimal" and raw.trajectories is not None, raw.backend
        assert score(problem, raw.trajectories) == raw.objective == best, raw.backend


@pytest.mark.parametrize("encoding", ["cpsat", "paper"])
@over_seeds(SEEDS[::5])
def test_a_warm_start_changes_no_optimum(encoding: str, seed: int) -> None:
    """Hinted with random walks (made consistent with the history), both encodings still prove the
    brute-force optimum, and a hint that is the optimum itself is kept."""
    problem = with_presence(tiny_problem(seed), seed).with_options(encoding=encoding)
    best = brute_force_optimum(problem)
    rng = random.Random(seed)
    walks = {
        a.id: [problem.nodes[q] for q in walk_from(rng, problem, a.start, problem.horizon)]
        for a in problem.agents
    }
    plan = solve(problem, warm_start=walks)
    assert plan.status == "optimal" and plan.objective == best
    again = solve(problem, warm_start={a.id: a.trajectory for a in plan.agents})
    assert again.status == "optimal" and again.objective == best
