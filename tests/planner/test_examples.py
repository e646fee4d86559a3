"""The files in examples/: each loads as it is, the case-study copies match the paper fixtures, and the
disaster-response scenarios are satisfiable, shown by hand-made plans scored by the reference evaluator.

Disaster-response layout (examples/README.md), row 0 at the top, everybody starting at "2,1"::

    row 0:  "Village 1"  "Village 2"  .
    row 1:  Water        Water        Bridge
    row 2:  Supply       @            .
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import pytest

from planner.evaluator import evaluate
from planner.plan import Assist
from planner.problem import Problem, load_problem
from planner.solve import solve
from tests.conftest import EXAMPLES, fixture
from tests.planner.test_evaluator import hold, result

EXAMPLE_FILES = sorted(p.name for p in EXAMPLES.glob("*.json"))
WATER_CARRY = "<!Water, {carry,1}, {wheels,1}>"


def load(name: str) -> Problem:
    return load_problem(json.loads((EXAMPLES / name).read_text()))


def test_the_examples_directory_holds_what_the_readme_describes() -> None:
    assert EXAMPLE_FILES == [
        "bridge_inspection.json",
        "case_study_3_agents.json",
        "case_study_3_agents_nocat.json",
        "case_study_5_agents.json",
        "case_study_5_agents_nocat.json",
        "disaster_response.json",
        "disaster_response_carry.json",
        "disaster_response_inspection.json",
    ]
    assert sorted(p.name for p in EXAMPLES.iterdir()) == sorted([*EXAMPLE_FILES, "README.md"])
    readme = (EXAMPLES / "README.md").read_text()
    for name in EXAMPLE_FILES:
        assert f"`{name}`" in readme, name


@pytest.mark.parametrize("name", EXAMPLE_FILES)
def test_every_example_loads_without_errors_or_warnings(name: str) -> None:
    problem = load(name)
    assert problem.horizon == 10
    assert problem.options.M == 50
    # Every label a task names is carried by some node, every capability it names is held by some agent.
    assert problem.warnings == ()


@pytest.mark.parametrize(
    ("example", "fixture_name"),
    [
        ("case_study_3_agents.json", "case_study_3_agents_cat.json"),
        ("case_study_3_agents_nocat.json", "case_study_3_agents_nocat.json"),
        ("case_study_5_agents.json", "case_study_5_agents_cat.json"),
        ("case_study_5_agents_nocat.json", "case_study_5_agents_nocat.json"),
    ],
)
def test_case_study_copies_equal_the_fixtures(example: str, fixture_name: str) -> None:
    copy: Any = json.loads((EXAMPLES / example).read_text())
    assert copy == fixture(fixture_name)


# -- disaster response: hand-made plans ----------------------------------------------------------------------

#   t:            0      1      2      3      4      5      6      7
WALK = {
    # Aerial agents fly over the river: Supply "2,0" at t=1, then "1,0" to Village 1 "0,0" (3 moves);
    # aerial2 goes on to Village 2 "0,1" (4 moves). They satisfy <!V> U <Supply> at t=1 (start "2,1" is
    # no village) and F <V> afterwards.
    "aerial1": hold(["2,1", "2,0", "1,0", "0,0"]),
    "aerial2": hold(["2,1", "2,0", "1,0", "0,0", "0,1"]),
    # Ground agents: Supply at t=1, back, then the only dry crossing, the Bridge "1,2". Village 1 agents:
    # 7 moves, on the bridge together at t=4 (each sees 1 other wheeled agent there: 1 < 2, allowed).
    "ground3": hold(["2,1", "2,0", "2,1", "2,2", "1,2", "0,2", "0,1", "0,0"]),
    "ground4": hold(["2,1", "2,0", "2,1", "2,2", "1,2", "0,2", "0,1", "0,0"]),
    # Village 2 agents wait one step at "2,2" so the bridge holds two at a time: on it at t=5; 6 moves.
    "ground5": hold(["2,1", "2,0", "2,1", "2,2", "2,2", "1,2", "0,2", "0,1"]),
    "ground6": hold(["2,1", "2,0", "2,1", "2,2", "2,2", "1,2", "0,2", "0,1"]),
}

#   t:            0      1      2      3      4      5
CARRIED = {
    # aerial1 waits over the Water "1,0" at t=2..3 to carry the Village 1 agents, one per step (3 moves).
    "aerial1": hold(["2,1", "2,0", "1,0", "1,0", "0,0"]),
    # aerial2 waits over the Water "1,1" at t=3..4 for the Village 2 agents (4 moves).
    "aerial2": hold(["2,1", "2,0", "2,1", "1,1", "1,1", "0,1"]),
    # Carried over "1,0" at t=2 (ground4 still at Supply): n_carry = 1, n_wheels = 0. 3 moves.
    "ground3": hold(["2,1", "2,0", "1,0", "0,0"]),
    # Waits at Supply, carried over "1,0" at t=3 (ground3 has reached "0,0"). 3 moves.
    "ground4": hold(["2,1", "2,0", "2,0", "1,0", "0,0"]),
    # Carried over "1,1" at t=3 (ground6 still at "2,1"). 4 moves.
    "ground5": hold(["2,1", "2,0", "2,1", "1,1", "0,1"]),
    # Carried over "1,1" at t=4 (ground5 has reached "0,1"). 4 moves.
    "ground6": hold(["2,1", "2,0", "2,1", "2,1", "1,1", "0,1"]),
}


def test_disaster_response_is_solvable_by_walking_over_the_bridge() -> None:
    evaluation = evaluate(load("disaster_response.json"), WALK)
    # Nobody relies on collaboration: the bridge clause's CAT sits under a negation.
    assert evaluation.agents == [
        result("aerial1", True, 3),
        result("aerial2", True, 4),
        result("ground3", True, 7),
        result("ground4", True, 7),
        result("ground5", True, 6),
        result("ground6", True, 6),
    ]
    assert evaluation.objective == 6 * 50 - (3 + 4 + 7 + 7 + 6 + 6)  # 267


def test_disaster_response_bridge_holds_two_ground_agents_at_a_time() -> None:
    # ground5 does not wait: three wheeled agents on the bridge at t=4, each seeing 2 others (not < 2).
    crowded = {**WALK, "ground5": hold(["2,1", "2,0", "2,1", "2,2", "1,2", "0,2", "0,1"])}
    satisfied = {r.id: r.satisfied for r in evaluate(load("disaster_response.json"), crowded).agents}
    assert satisfied == {
        "aerial1": True,
        "aerial2": True,
        "ground3": False,
        "ground4": False,
        "ground5": False,
        "ground6": True,  # on the bridge at t=5 alone: the others have moved on to "0,2"
    }
    # Judged by labels alone, <!Bridge, {wheels,2}> never holds on the bridge, so the cap disappears.
    no_collaboration = evaluate(load("disaster_response.json"), crowded, collaboration=False)
    assert all(r.satisfied for r in no_collaboration.agents)


def test_disaster_response_carry_saves_motion_through_carrying() -> None:
    evaluation = evaluate(load("disaster_response_carry.json"), CARRIED)
    assert evaluation.agents == [
        result("aerial1", True, 3),
        result("aerial2", True, 4),
        result("ground3", True, 3, [Assist(time=2, cat=WATER_CARRY, helpers=["aerial1"])]),
        result("ground4", True, 3, [Assist(time=3, cat=WATER_CARRY, helpers=["aerial1"])]),
        result("ground5", True, 4, [Assist(time=3, cat=WATER_CARRY, helpers=["aerial2"])]),
        result("ground6", True, 4, [Assist(time=4, cat=WATER_CARRY, helpers=["aerial2"])]),
    ]
    assert evaluation.objective == 6 * 50 - (3 + 4 + 3 + 3 + 4 + 4)  # 279, 12 more than walking
    # The walking plan is still valid in the carry variant (it never touches Water) ...
    assert evaluate(load("disaster_response_carry.json"), WALK).objective == 267
    # ... but the carrying plan is not valid without it: every ground agent touches Water on its own.
    walk_only = evaluate(load("disaster_response.json"), CARRIED)
    assert [r.satisfied for r in walk_only.agents] == [True, True, False, False, False, False]


def test_disaster_response_carry_one_ground_agent_per_carrier() -> None:
    # ground4 does not wait: ground3 and ground4 over "1,0" together at t=2 with aerial1; each sees one other
    # wheeled agent there (1 is not < 1), so the carrier is unavailable to both.
    together = {**CARRIED, "ground4": hold(["2,1", "2,0", "1,0", "0,0"])}
    satisfied = [r.satisfied for r in evaluate(load("disaster_response_carry.json"), together).agents]
    assert satisfied == [True, True, False, False, True, True]


# -- team tasks (docs/design.md §10) ------------------------------------------------------------------------

#   t:            0      1      2      3      4      5      6      7      8
INSPECTED = {
    **WALK,
    # aerial2 flies over the Bridge "1,2" at t=4 on its way from Supply to Village 2: 6 moves (2 more).
    "aerial2": hold(["2,1", "2,0", "2,1", "2,2", "1,2", "0,2", "0,1"]),
    # The ground agents wait one more step at "2,2": on the bridge at t=5 (Village 1) and t=6 (Village 2).
    "ground3": hold(["2,1", "2,0", "2,1", "2,2", "2,2", "1,2", "0,2", "0,1", "0,0"]),
    "ground4": hold(["2,1", "2,0", "2,1", "2,2", "2,2", "1,2", "0,2", "0,1", "0,0"]),
    "ground5": hold(["2,1", "2,0", "2,1", "2,2", "2,2", "2,2", "1,2", "0,2", "0,1"]),
    "ground6": hold(["2,1", "2,0", "2,1", "2,2", "2,2", "2,2", "1,2", "0,2", "0,1"]),
}


def test_disaster_response_inspection_holds_with_the_inspection_first() -> None:
    evaluation = evaluate(load("disaster_response_inspection.json"), INSPECTED)
    assert all(r.satisfied for r in evaluation.agents)
    (team,) = evaluation.team_tasks
    assert (team.id, team.satisfied, team.score) == ("inspect-bridge-first", True, 50)
    assert [(w.time, w.node, w.agents) for w in team.witness] == [(4, "1,2", ["aerial2"])]
    assert evaluation.objective == 6 * 50 - (3 + 6 + 7 + 7 + 6 + 6) + 50  # 315


def test_disaster_response_inspection_fails_when_the_ground_agents_cross_first() -> None:
    # The walking plan of disaster_response.json: ground agents on the bridge at t=4, nobody inspects.
    evaluation = evaluate(load("disaster_response_inspection.json"), WALK)
    assert evaluation.team_tasks[0].satisfied is False
    assert evaluation.objective == 267 - 50


def test_bridge_inspection_is_solved_as_the_examples_readme_says() -> None:
    plan = solve(load("bridge_inspection.json"))
    assert (plan.status, plan.objective) == ("optimal", 144)
    assert [(a.id, a.motion_cost) for a in plan.agents] == [("rover", 2), ("drone", 4)]
    (team,) = plan.team_tasks
    crossing = plan.agents[0].trajectory.index("bridge")
    assert team.witness[0].time < crossing  # the inspection comes first
    # Without the team task the drone stays home and the rover may cross at once: 48 + 50.
    without = dataclasses.replace(load("bridge_inspection.json"), team_tasks=())
    assert solve(without).objective == 98
    rushed = {"rover": ["west", "bridge", *["east"] * 9], "drone": ["pad"] * 11}
    assert evaluate(without, rushed).objective == 98
