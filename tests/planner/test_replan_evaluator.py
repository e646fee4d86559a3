"""The reference evaluator on replanned problems (docs/design.md §9), against cases worked by hand.

The world: a line ``a - b - c - d`` (undirected), ``Goal`` on d, ``Lift`` on no node (so a
``<Lift, {carry,1}>`` CAT holds only through collaboration: a ``carry`` agent on the same node). M = 50
throughout, T_p as the tasks give it. Every expected value is derived in the comment beside it.
"""

from __future__ import annotations

from typing import Any

import pytest

from planner.errors import TrajectoryError
from planner.evaluator import check_trajectories, evaluate
from planner.plan import Assist
from planner.problem import Problem, load_problem


def world(*agents: dict[str, Any]) -> Problem:
    return load_problem(
        {
            "environment": {
                "graph": {
                    "nodes": ["a", "b", "c", "d"],
                    "edges": [["a", "b"], ["b", "c"], ["c", "d"]],
                    "undirected": True,
                },
                "labels": {"Goal": ["d"], "Lift": []},
            },
            "agents": list(agents),
            "options": {"M": 50},
        }
    )


def agent(
    agent_id: str, start: str, task: str, caps: list[str] | None = None, **extra: Any
) -> dict[str, Any]:
    return {"id": agent_id, "start": start, "task": task, "capabilities": caps or [], **extra}


def scores(problem: Problem, trajectories: dict[str, list[str]]) -> dict[str, tuple[bool, int]]:
    """Per agent (satisfied, performance)."""
    return {r.id: (r.satisfied, r.performance) for r in evaluate(problem, trajectories).agents}


LIFTED = "G[0,2] <Lift, {carry,1}>"


def test_a_departed_helper_helps_no_one_after_it_leaves() -> None:
    stay = {"g": ["a", "a", "a"], "h": ["a", "a", "a"]}
    # h present throughout: Lift holds at 0, 1, 2 through h; g satisfied (50), h's task true (50): 100.
    present = world(agent("g", "a", LIFTED), agent("h", "a", "true", ["carry"]))
    assert evaluate(present, stay).objective == 100
    # h departs at 1: present at 0..1, absent at 2, so Lift fails at 2 and g's G fails: -50 + 50 = 0.
    gone = world(agent("g", "a", LIFTED), agent("h", "a", "true", ["carry"], departs=1))
    assert scores(gone, stay) == {"g": (False, -50), "h": (True, 50)}
    # At time 1 h still helps: G[0,1] holds.
    short = world(
        agent("g", "a", "G[0,1] <Lift, {carry,1}> & F[0,2] true"),
        agent("h", "a", "true", ["carry"], departs=1),
    )
    assert scores(short, stay)["g"] == (True, 50)


def test_an_absent_agent_is_counted_by_no_one() -> None:
    # <Lift, {carry,1}, {wheels,1}>: available only while fewer than 1 other wheels agent stands there.
    # w (wheels) departs at 0 but its padding keeps repeating "a": at 1 and 2 it is not counted, so g is
    # lifted at 1 by h. At 0 w is present, so the CAT fails at 0: F[0,2] holds at 1.
    problem = world(
        agent("g", "a", "F[0,2] <Lift, {carry,1}, {wheels,1}>"),
        agent("h", "a", "true", ["carry"]),
        agent("w", "a", "true", ["wheels"], departs=0),
    )
    result = evaluate(problem, {"g": ["a"] * 3, "h": ["a"] * 3, "w": ["a"] * 3})
    g = result.agents[0]
    assert g.satisfied and g.assists == [Assist(time=1, cat="<Lift, {carry,1}, {wheels,1}>", helpers=["h"])]


def test_a_departed_agents_own_atoms_are_false_after_it_leaves() -> None:
    # d reaches Goal at 3 (a b c d: 3 moves), so F[0,3] <Goal> holds... unless it departed at 2: then time 3
    # is absent and the agent stayed at c (padding), so it never was at Goal: -50 - 2 moves = -52.
    reach = ["a", "b", "c", "d"]
    assert scores(world(agent("d", "a", "F[0,3] <Goal>")), {"d": reach})["d"] == (True, 47)
    gone = world(agent("d", "a", "F[0,3] <Goal>", departs=2))
    assert scores(gone, {"d": ["a", "b", "c", "c"]})["d"] == (False, -52)
    # A negated atom is false too where the agent is absent, so G[0,3] <!Goal> fails at 3 (-50 - 2 = -52),
    # while the negation of an atom, !<Goal>, holds there: G[0,3] !<Goal> is satisfied (50 - 2 = 48).
    assert scores(world(agent("d", "a", "G[0,3] <!Goal>", departs=2)), {"d": ["a", "b", "c", "c"]})["d"] == (
        False,
        -52,
    )
    assert scores(world(agent("d", "a", "G[0,3] !<Goal>", departs=2)), {"d": ["a", "b", "c", "c"]})["d"] == (
        True,
        48,
    )


def test_a_joining_agent_is_nowhere_before_it_joins() -> None:
    # j joins at 2 on d: <Goal> at time 0 is false (absent), F[0,2] <Goal> holds at 2 (50, no moves).
    assert scores(world(agent("j", "d", "<Goal> & F[2,2] true", joins=2)), {"j": ["d", "d", "d"]})["j"] == (
        False,
        -50,
    )
    assert scores(world(agent("j", "d", "F[0,2] <Goal>", joins=2)), {"j": ["d", "d", "d"]})["j"] == (True, 50)
    # A carrier joining at 2 on a cannot lift g at 0 or 1 (nowhere then), only at 2.
    late = world(
        agent("g", "a", "F[0,1] <Lift, {carry,1}>"), agent("h", "a", "F[2,2] true", ["carry"], joins=2)
    )
    both = {"g": ["a", "a", "a"], "h": ["a", "a", "a"]}
    assert scores(late, both)["g"] == (False, -50)
    later = world(
        agent("g", "a", "F[0,2] <Lift, {carry,1}>"), agent("h", "a", "F[2,2] true", ["carry"], joins=2)
    )
    result = evaluate(later, both)
    assert result.agents[0].satisfied and result.agents[0].assists == [
        Assist(time=2, cat="<Lift, {carry,1}>", helpers=["h"])
    ]


def test_what_is_done_stays_done_and_what_was_violated_stays_violated() -> None:
    # Tasks stay anchored at time 0 over 0..T_p: d's history already visited Goal (a b c d) at 3, so
    # F[0,4] <Goal> holds whatever comes after; e's history stood on Goal at 0, violating G[0,4] <!Goal>.
    problem = world(
        agent("d", "a", "F[0,4] <Goal>", history=["a", "b", "c", "d"]),
        agent("e", "d", "G[0,4] <!Goal>", history=["d", "c", "b", "a"]),
    )
    result = scores(problem, {"d": ["a", "b", "c", "d", "c"], "e": ["d", "c", "b", "a", "a"]})
    assert result == {"d": (True, 46), "e": (False, -53)}  # 50 - 4 moves; -50 - 3 moves


def test_the_history_is_fixed_and_absent_steps_are_padding() -> None:
    problem = world(
        agent("d", "a", "F[0,3] <Goal>", history=["a", "b"]),
        agent("x", "c", "true", history=["c", "d"], departs=1),
        agent("y", "b", "true", joins=2),
    )
    ok = {"d": ["a", "b", "c", "d"], "x": ["c", "d", "d", "d"], "y": ["b", "b", "b", "c"]}
    check_trajectories(problem, ok)
    cases = [
        (
            {**ok, "d": ["a", "a", "b", "c"]},
            "agents[0].trajectory[1]",
            "is at 'a' at time 1, but agent 'd' was at 'b'",
        ),
        (
            {**ok, "x": ["c", "d", "c", "c"]},
            "agents[1].trajectory[2]",
            "agent 'x' is absent at time 2 (after it departs at 1)",
        ),
        (
            {**ok, "y": ["b", "a", "b", "c"]},
            "agents[2].trajectory[1]",
            "agent 'y' is absent at time 1 (before it joins at 2)",
        ),
    ]
    for trajectories, path, message in cases:
        with pytest.raises(TrajectoryError) as info:
            check_trajectories(problem, trajectories)
        assert info.value.path == path and info.value.message.startswith(message), info.value
