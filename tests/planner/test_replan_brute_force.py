"""The replanning scenarios of issue 14 on tiny instances, each checked against brute force (docs/design.md
§9): replanning along the plan's own prefix, after a deviation (an agent observed elsewhere at k) and after a
departure, the replan's optimum (warm-started, as a service job is) equals the best objective over every group
trajectory that keeps what was executed; along the own prefix that is the original optimum itself."""

from __future__ import annotations

import random
from typing import Any

from planner.evaluator import evaluate
from planner.plan import Plan
from planner.problem import Problem, load_problem
from planner.replan import Observation, replan_problem
from planner.solve import solve
from planner.syntax import to_text
from tests.planner.seeds import over_seeds, seeds
from tests.planner.test_cpsat import tiny_problem
from tests.planner.test_replan_encodings import brute_force_optimum
from tests.planner.test_team_encodings import environment_of

SEEDS = [seed for seed in seeds(30) if tiny_problem(seed).horizon >= 2]


def as_json(problem: Problem) -> dict[str, Any]:
    """The problem JSON of a compiled tiny problem (replan_problem takes the JSON a client sent)."""
    return {
        "environment": environment_of(problem),
        "agents": [
            {
                "id": agent.id,
                "capabilities": sorted(agent.capabilities),
                "start": problem.nodes[agent.start],
                "task": to_text(agent.task),
            }
            for agent in problem.agents
        ],
        "options": {"M": problem.options.M, "collaboration": problem.options.collaboration},
    }


def solved(problem: Problem, warm_start: dict[str, list[str]] | None = None) -> Plan:
    plan = solve(problem, problem.options.model_copy(update={"num_workers": 1}), warm_start=warm_start)
    assert plan.status == "optimal"
    assert evaluate(problem, {a.id: a.trajectory for a in plan.agents}).objective == plan.objective
    return plan


def replanned(data: dict[str, Any], parent: Plan, observation: Observation) -> tuple[Plan, int]:
    """The replan's plan (warm-started from the parent) and the brute-force optimum of the replan."""
    spec = replan_problem(data, parent, observation)
    problem = load_problem(spec.problem)
    plan = solved(problem, spec.warm_start)
    return plan, brute_force_optimum(problem)


def test_most_tiny_problems_are_long_enough_to_replan() -> None:
    assert len(SEEDS) >= 20


@over_seeds(SEEDS)
def test_replanning_along_the_own_prefix_keeps_the_optimum(seed: int) -> None:
    data = as_json(tiny_problem(seed))
    parent = solved(load_problem(data))
    k = random.Random(seed).randint(1, parent.horizon - 1)
    plan, best = replanned(data, parent, Observation(time=k))
    assert plan.objective == best == parent.objective


@over_seeds(SEEDS)
def test_a_deviation_is_replanned_to_the_best_plan_from_where_the_agent_is(seed: int) -> None:
    problem = tiny_problem(seed)
    data = as_json(problem)
    parent = solved(problem)
    rng = random.Random(seed)
    k = rng.randint(1, parent.horizon - 1)
    mover = rng.choice(parent.agents)
    before = problem.index[mover.trajectory[k - 1]]
    elsewhere = [q for q in problem.successors[before] if problem.nodes[q] != mover.trajectory[k]]
    if not elsewhere:  # on a node with no other move: the agent stayed where the plan went
        elsewhere = [problem.index[mover.trajectory[k]]]
    observed = problem.nodes[rng.choice(elsewhere)]
    plan, best = replanned(data, parent, Observation(time=k, positions={mover.id: observed}))
    assert plan.objective == best
    assert {a.id: a.trajectory[k] for a in plan.agents}[mover.id] == observed


@over_seeds(SEEDS)
def test_a_departure_is_replanned_to_the_best_plan_of_those_who_stay(seed: int) -> None:
    data = as_json(tiny_problem(seed))
    parent = solved(load_problem(data))
    rng = random.Random(seed)
    k = rng.randint(1, parent.horizon - 1)
    leaving = rng.choice(parent.agents).id
    plan, best = replanned(data, parent, Observation(time=k, departed=[leaving]))
    assert plan.objective == best
