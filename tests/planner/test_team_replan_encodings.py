"""Team tasks and replanning together (docs/design.md §9 and §10): both encodings against brute force on the
tiny team-task instances of ``test_team_encodings.py`` replanned at a random time (histories, departures,
joins) as ``test_replan_encodings.py`` does. An absent agent is counted by no team count and is at no node
for an ``agent(...)`` atom, negated labels included; brute force scores every group trajectory that keeps
the histories with the reference evaluator.
"""

from __future__ import annotations

from collections import Counter
from functools import cache

import pytest

from planner.evaluator import Evaluation, evaluate
from planner.formula import AgentAt, Count, walk
from planner.problem import Problem, load_problem
from tests.planner.seeds import over_seeds, seeds
from tests.planner.test_cpsat import named
from tests.planner.test_replan_encodings import group_trajectories, with_presence
from tests.planner.test_team_encodings import check_against_brute_force, solved, team_problem

SEEDS = seeds(24)


def line_world(team_task: str, **h_presence: int) -> Problem:
    """Line a - b - c - d (Goal on d), M = 50: g (wheels) stays on d, h (carry) on a, joining or departing as
    given; one team task of weight 10 beside two agents' tasks that hold when they stay (T_p = 2)."""
    return load_problem(
        {
            "environment": {
                "graph": {"nodes": ["a", "b", "c", "d"], "edges": [["a", "b"], ["b", "c"], ["c", "d"]]},
                "labels": {"Goal": ["d"]},
            },
            "agents": [
                {"id": "g", "capabilities": ["wheels"], "start": "d", "task": "F[0,2] <Goal>"},
                {"id": "h", "capabilities": ["carry"], "start": "a", "task": "true", **h_presence},
            ],
            "team_tasks": [{"id": "t", "task": team_task, "weight": 10}],
            "options": {"M": 50},
        }
    )


STAY = {"g": ["d", "d", "d"], "h": ["a", "a", "a"]}


@pytest.mark.parametrize(
    ("team_task", "presence", "holds"),
    [
        # h counts on a non-Goal node while present...
        ("G[0,2] count(carry @ !Goal) >= 1", {}, True),
        # ...and by no one once it has departed at 1 (nowhere at time 2).
        ("G[0,2] count(carry @ !Goal) >= 1", {"departs": 1}, False),
        ("F[2,2] count(carry @ !Goal) <= 0", {"departs": 1}, True),
        # An absent agent is at no node: agent(...) is false, the negated label's too.
        ("F[2,2] agent(h @ !Goal)", {"departs": 1}, False),
        ("F[2,2] !agent(h @ Goal)", {"departs": 1}, True),
        ("agent(h @ !Goal)", {"joins": 1}, False),
        ("F[1,1] agent(h @ !Goal)", {"joins": 1}, True),
    ],
)
def test_team_atoms_see_absent_agents_as_nowhere(
    team_task: str, presence: dict[str, int], holds: bool
) -> None:
    problem = line_world(team_task, **presence)
    scored = evaluate(problem, STAY)
    (result,) = scored.team_tasks
    assert result.satisfied is holds
    # Both agents' tasks hold (+50 each), nobody moves; the team task adds +10 or -10.
    assert scored.objective == 100 + (10 if holds else -10)


@cache
def case(seed: int) -> tuple[Problem, list[Evaluation]]:
    problem = with_presence(team_problem(seed), seed)
    return problem, [evaluate(problem, named(problem, group)) for group in group_trajectories(problem)]


def test_the_instances_have_absent_agents_that_team_atoms_read() -> None:
    seen: Counter[str] = Counter()
    for seed in SEEDS:
        problem, _ = case(seed)
        absent = {a.id for a in problem.agents if a.joins > 0 or a.departs is not None}
        capabilities = {c for a in problem.agents if a.id in absent for c in a.capabilities}
        for task in problem.team_tasks:
            for node in walk(task.task):
                seen["agent atom on an absent agent"] += isinstance(node, AgentAt) and node.agent in absent
                seen["count of an absent agent's capability"] += (
                    isinstance(node, Count) and node.capability in capabilities
                )
        seen["required"] += bool(problem.required_ids())
    assert all(value >= 3 for value in seen.values()) and len(seen) == 3, seen


@over_seeds(SEEDS)
def test_cpsat_agrees_with_brute_force_on_replanned_team_tasks(seed: int) -> None:
    problem, scored = case(seed)
    check_against_brute_force(problem, scored, solved(problem, "cpsat"))


@over_seeds(SEEDS[::2])
def test_paper_agrees_with_brute_force_on_replanned_team_tasks(seed: int) -> None:
    problem, scored = case(seed)
    check_against_brute_force(problem, scored, solved(problem, "paper"))
