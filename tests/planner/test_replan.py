"""Replanning's problem model (docs/design.md §9): history, departs and joins validated with field paths, and
:func:`planner.replan.replan_problem` building the problem at time k from a plan and an observation."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from planner.errors import ProblemError
from planner.plan import Plan
from planner.problem import load_problem
from planner.replan import Observation, replan_problem, warm_trajectories


def base() -> dict[str, Any]:
    """A 2 x 3 grid, T_p = 4: two agents that go for Goal at 0,2."""
    return {
        "environment": {"grid": {"rows": 2, "cols": 3}, "labels": {"Goal": ["0,2"]}},
        "agents": [
            {"id": "a", "start": "0,0", "task": "F[0,4] <Goal>"},
            {"id": "b", "start": "1,0", "task": "F[0,4] <Goal>"},
        ],
    }


def with_agents(**fields: dict[str, Any]) -> dict[str, Any]:
    data = base()
    for agent in data["agents"]:
        agent.update(fields.get(agent["id"], {}))
    return data


def errors_of(data: dict[str, Any]) -> list[tuple[str, str]]:
    with pytest.raises(ProblemError) as info:
        load_problem(data)
    return [(issue.path, issue.message) for issue in info.value.issues]


# -- validation --------------------------------------------------------------------------------------------


def test_history_departs_and_joins_compile_to_indices() -> None:
    data = with_agents(a={"history": ["0,0", "0,1"]}, b={"history": ["1,0", "1,1"], "departs": 3})
    data["agents"].append(
        {"id": "c", "start": "1,2", "task": "F[0,4] <Goal>", "joins": 1, "history": ["1,2"]}
    )
    problem = load_problem(data)
    a, b, c = problem.agents
    assert a.history == (0, 1) and a.joins == 0 and a.departs is None and a.anchor == (1, 1)
    assert b.departs == 3 and b.present(3) and not b.present(4)
    assert c.joins == 1 and not c.present(0) and c.present(1) and c.fixed(1) == 5 and c.fixed(2) is None
    assert problem.executed_until == 1


def test_no_history_means_todays_problem() -> None:
    problem = load_problem(base())
    assert all(agent.history == () and agent.joins == 0 and agent.departs is None for agent in problem.agents)
    assert problem.executed_until is None
    assert problem.agents[0].fixed(0) == 0 and problem.agents[0].fixed(1) is None


def test_history_breaking_the_motion_rule() -> None:
    assert errors_of(with_agents(a={"history": ["0,0", "0,2"]})) == [
        (
            "agents[0].history[1]",
            "step from '0,0' at time 0 to '0,2' at time 1 is neither a stay nor along an edge",
        )
    ]


def test_history_starting_elsewhere() -> None:
    assert errors_of(with_agents(a={"history": ["0,1", "0,1"]})) == [
        ("agents[0].history[0]", "history starts at '0,1' but the agent starts at '0,0' (time 0)")
    ]


def test_history_longer_than_the_horizon() -> None:
    errors = errors_of(with_agents(a={"history": ["0,0"] * 6}))
    assert errors == [
        (
            "agents[0].history",
            "history of 6 nodes from time 0 reaches time 5, longer than the horizon: times run 0..T_p = 4",
        )
    ]


def test_history_naming_an_unknown_node() -> None:
    assert errors_of(with_agents(a={"history": ["0,0", "9,9"]})) == [
        ("agents[0].history[1]", "unknown node '9,9'")
    ]


def test_histories_disagreeing_on_k() -> None:
    errors = errors_of(with_agents(a={"history": ["0,0", "0,1"]}, b={"history": ["1,0", "1,1", "1,2"]}))
    assert [path for path, _ in errors] == ["agents[1].history"]
    assert "covers times 0..2, but agents[0]'s history ends at time k = 1" in errors[0][1]


def test_a_departed_agents_history_ends_at_its_departure() -> None:
    ok = with_agents(a={"history": ["0,0", "0,1", "0,2"]}, b={"history": ["1,0"], "departs": 0})
    assert load_problem(ok).agents[1].departs == 0
    late = with_agents(a={"history": ["0,0", "0,1", "0,2"]}, b={"history": ["1,0"], "departs": 1})
    assert [path for path, _ in errors_of(late)] == ["agents[1].history"]
    beyond = with_agents(b={"history": ["1,0", "1,1"], "departs": 0})
    assert errors_of(beyond) == [
        ("agents[1].history", "history reaches time 1, after the agent departs at 0")
    ]


@pytest.mark.parametrize(
    ("fields", "expected"),
    [
        ({"departs": 5}, [("agents[0].departs", "departs = 5 is out of range: times run 0..T_p = 4")]),
        ({"joins": 7}, [("agents[0].joins", "joins = 7 is out of range: times run 0..T_p = 4")]),
        ({"joins": 3, "departs": 2}, [("agents[0].joins", "joins at 3, after the agent departs at 2")]),
        ({"departs": -1}, [("agents[0].departs", "Input should be greater than or equal to 0")]),
        (
            {"history": []},
            [("agents[0].history", "List should have at least 1 item after validation, not 0")],
        ),
    ],
)
def test_departs_and_joins_out_of_range(fields: dict[str, Any], expected: list[tuple[str, str]]) -> None:
    assert errors_of(with_agents(a=fields)) == expected


def test_joins_with_an_inconsistent_history() -> None:
    # b joins at 2 with a history of two nodes: times 2..3, but a's history ends at 1.
    data = with_agents(a={"history": ["0,0", "0,1"]}, b={"joins": 2, "history": ["1,0", "1,1"]})
    errors = errors_of(data)
    assert [path for path, _ in errors] == ["agents[1].history"]
    assert errors[0][1].startswith("joins at 2, so its history covers times 2..3, but agents[0]'s history")
    # A joiner's history starts at its start node, at its join.
    wrong = with_agents(a={"history": ["0,0", "0,1"]}, b={"joins": 1, "history": ["1,1"]})
    assert errors_of(wrong) == [
        (
            "agents[1].history[0]",
            "history starts at '1,1' but the agent starts at '1,0' (time 1, when it joins)",
        )
    ]
    consistent = with_agents(a={"history": ["0,0", "0,1"]}, b={"joins": 1, "history": ["1,0"]})
    assert load_problem(consistent).agents[1].anchor == (1, 3)


def test_every_presence_error_at_once() -> None:
    data = with_agents(a={"history": ["0,0", "x"]}, b={"departs": 9, "history": ["1,1"]})
    assert [path for path, _ in errors_of(data)] == [
        "agents[0].history[1]",
        "agents[1].departs",
        "agents[1].history[0]",
    ]


# -- replan_problem ------------------------------------------------------------------------------------------


def plan_of(problem: dict[str, Any], trajectories: dict[str, list[str]]) -> Plan:
    """A plan carrying the given trajectories (scores as the evaluator gives them)."""
    from planner.evaluator import evaluate

    loaded = load_problem(problem)
    scored = evaluate(loaded, trajectories)
    return Plan(
        executed_until=loaded.executed_until,  # as a solve of that problem writes it
        status="feasible",
        objective=scored.objective,
        bound=None,
        gap=None,
        horizon=4,
        encoding="cpsat",
        solve_seconds=0.0,
        agents=[{"trajectory": trajectories[r.id], **r.model_dump()} for r in scored.agents],
    )


PLAN = {"a": ["0,0", "0,1", "0,2", "0,2", "0,2"], "b": ["1,0", "1,1", "1,2", "0,2", "0,2"]}


def test_replan_following_the_plan_fixes_its_prefix() -> None:
    spec = replan_problem(base(), plan_of(base(), PLAN), Observation(time=2))
    agents = spec.problem["agents"]
    assert [agent["history"] for agent in agents] == [PLAN["a"][:3], PLAN["b"][:3]]
    assert spec.warm_start == PLAN
    problem = load_problem(spec.problem)
    assert problem.executed_until == 2
    assert warm_trajectories(problem, spec.warm_start) == {0: [0, 1, 2, 2, 2], 1: [3, 4, 5, 2, 2]}


def test_replan_with_positions_history_departure_join_and_task() -> None:
    observation = Observation(
        time=2,
        positions={"a": "0,1"},
        departed=["b"],
        joined=[{"id": "c", "start": "1,2", "task": "F[0,4] <Goal>"}],
        tasks={"a": "F[0,4] <Goal> & G[0,4] <!Water>"},
    )
    spec = replan_problem(base(), plan_of(base(), PLAN), observation)
    a, b, c = spec.problem["agents"]
    assert a["history"] == ["0,0", "0,1", "0,1"] and a["task"] == "F[0,4] <Goal> & G[0,4] <!Water>"
    assert b["history"] == PLAN["b"][:3] and b["departs"] == 2
    assert c == {
        "id": "c",
        "capabilities": [],
        "start": "1,2",
        "task": "F[0,4] <Goal>",
        "joins": 2,
        "history": ["1,2"],
    }
    problem = load_problem(spec.problem)
    # a was delayed: its warm start catches up with its old plan; c has none and stays; b is padded.
    assert warm_trajectories(problem, spec.warm_start) == {
        0: [0, 1, 1, 2, 2],
        1: [3, 4, 5, 5, 5],
        2: [5, 5, 5, 5, 5],
    }


def test_replan_of_a_replan_keeps_the_earlier_departure() -> None:
    first = replan_problem(base(), plan_of(base(), PLAN), Observation(time=1, departed=["b"])).problem
    later = {"a": PLAN["a"], "b": ["1,0", "1,1", "1,1", "1,1", "1,1"]}
    second = replan_problem(first, plan_of(first, later), Observation(time=3)).problem
    assert second["agents"][1]["history"] == ["1,0", "1,1"] and second["agents"][1]["departs"] == 1
    assert second["agents"][0]["history"] == PLAN["a"][:4]


def test_a_replan_of_a_replan_cannot_rewrite_what_its_problem_already_fixed() -> None:
    """The replanned problem fixes a's times 0..2 (0,0 0,1 0,2); an observation of its replan that puts a
    elsewhere at one of those times was accepted, and the new plan's past differed from the parent's."""
    first = replan_problem(base(), plan_of(base(), PLAN), Observation(time=2)).problem
    plan = plan_of(first, PLAN)
    cases = [
        (
            {"time": 3, "history": {"a": ["0,0", "0,0", "0,1", "0,2"]}},
            "observation.history.a[1]",
            "time 1 was executed already: the problem's history has 'a' at '0,1' then, not '0,0'",
        ),
        (
            {"time": 2, "positions": {"b": "1,1"}},
            "observation.positions.b",
            "time 2 was executed already: the problem's history has 'b' at '1,2' then, not '1,1'",
        ),
    ]
    for observation, path, message in cases:
        with pytest.raises(ProblemError) as info:
            replan_problem(first, plan, Observation.model_validate(observation))
        assert [(issue.path, issue.message) for issue in info.value.issues] == [(path, message)]
    # Agreeing with the fixed times, and changing only what came after them, is a replan like any other.
    agreed = {"time": 3, "history": {"a": ["0,0", "0,1", "0,2", "1,2"]}, "positions": {"b": "1,2"}}
    spec = replan_problem(first, plan, Observation.model_validate(agreed))
    assert spec.problem["agents"][0]["history"] == ["0,0", "0,1", "0,2", "1,2"]
    assert spec.problem["agents"][1]["history"] == ["1,0", "1,1", "1,2", "1,2"]


def test_the_plan_of_a_replan_is_refused_with_the_problem_before_that_replan() -> None:
    """Read with the original problem, the plan of a replan in which b departed fits its trajectories, but
    a further replan then brought b back (the departure is in the replanned problem, not in the plan)."""
    first = replan_problem(base(), plan_of(base(), PLAN), Observation(time=1, departed=["b"])).problem
    plan = plan_of(first, {"a": PLAN["a"], "b": ["1,0", "1,1", "1,1", "1,1", "1,1"]})
    assert plan.executed_until == 1
    with pytest.raises(ProblemError) as info:
        replan_problem(base(), plan, Observation(time=3))
    assert [(issue.path, issue.message) for issue in info.value.issues] == [
        (
            "plan.executed_until",
            "the plan is of a problem executed up to time 1, but this problem has no executed history: give "
            "the problem that plan solved (`catplan replan --problem-out FILE` writes it)",
        )
    ]
    with pytest.raises(ProblemError) as info:  # and the other way round
        replan_problem(first, plan_of(base(), PLAN), Observation(time=3))
    assert [issue.path for issue in info.value.issues] == ["plan.executed_until"]


@pytest.mark.parametrize(
    ("observation", "expected"),
    [
        ({"time": 5}, [("observation.time", "time 5 is after the horizon: times run 0..T_p = 4")]),
        (
            {"time": 1, "history": {"zed": ["0,0"]}},
            [("observation.history.zed", "unknown agent id 'zed'; the problem's agents are 'a', 'b'")],
        ),
        ({"time": 1, "departed": ["a", "a"]}, [("observation.departed[1]", "agent 'a' is named twice")]),
        (
            {"time": 1, "history": {"a": ["0,0", "0,1"]}, "positions": {"a": "0,1"}},
            [("observation.positions.a", "give either a history or a position, not both")],
        ),
        (
            {"time": 1, "joined": [{"id": "b", "start": "0,0", "task": "true"}]},
            [("observation.joined[0].id", "agent id 'b' is taken")],
        ),
    ],
)
def test_observation_errors_name_their_path(
    observation: dict[str, Any], expected: list[tuple[str, str]]
) -> None:
    with pytest.raises(ProblemError) as info:
        replan_problem(base(), plan_of(base(), PLAN), Observation.model_validate(observation))
    assert [(issue.path, issue.message) for issue in info.value.issues] == expected


def test_observation_errors_found_by_validation_point_into_the_observation() -> None:
    plan = plan_of(base(), PLAN)
    cases = [
        ({"time": 2, "history": {"a": ["0,0", "0,1", "1,2"]}}, "observation.history.a[2]"),
        ({"time": 2, "history": {"b": ["1,0", "1,1"]}}, "observation.history.b"),
        ({"time": 2, "positions": {"a": "1,2"}}, "observation.positions.a"),
        ({"time": 2, "joined": [{"id": "c", "start": "7,7", "task": "true"}]}, "observation.joined[0].start"),
        ({"time": 2, "tasks": {"a": "F[0,4] <Goal"}}, "observation.tasks.a"),
    ]
    for observation, path in cases:
        with pytest.raises(ProblemError) as info:
            replan_problem(base(), plan, Observation.model_validate(observation))
        assert path in [issue.path for issue in info.value.issues], (observation, info.value.issues)


def covers(nodes: int, given: str, times: str, until: str, expected: int) -> str:
    return (
        f"{nodes} node{'s' * (nodes != 1)} cover {given}, but a history gives the agent's nodes at times "
        f"{times}, {until}: {expected} node{'s' * (expected != 1)}"
    )


AT_3 = "up to the observation's time 3"


@pytest.mark.parametrize(
    ("history", "expected"),
    [
        # Every agent's history ends at 2 while the observation says 3: taken as given, times 0..2 were fixed
        # and 3 planned again (executed_until 2), with no word.
        (
            {"a": PLAN["a"][:3], "b": PLAN["b"][:3]},
            [
                ("observation.history.a", covers(3, "times 0..2", "0..3", AT_3, 4)),
                ("observation.history.b", covers(3, "times 0..2", "0..3", AT_3, 4)),
            ],
        ),
        # One history too long among the plan's: the error was at agents[1].history, blaming b, which the
        # request never named ("b's history covers times 0..3, but agents[0]'s ends at time k = 4").
        (
            {"a": PLAN["a"]},
            [("observation.history.a", covers(5, "times 0..4", "0..3", AT_3, 4))],
        ),
        ({"b": []}, [("observation.history.b", covers(0, "no time", "0..3", AT_3, 4))]),
    ],
)  # fmt: skip
def test_an_observed_history_covers_the_times_up_to_the_observation(
    history: dict[str, list[str]], expected: list[tuple[str, str]]
) -> None:
    with pytest.raises(ProblemError) as info:
        replan_problem(base(), plan_of(base(), PLAN), Observation(time=3, history=history))
    assert [(issue.path, issue.message) for issue in info.value.issues] == expected
    spec = replan_problem(base(), plan_of(base(), PLAN), Observation(time=3, history={"a": PLAN["a"][:4]}))
    assert load_problem(spec.problem).executed_until == 3


def test_a_history_runs_from_the_join_to_an_earlier_departure() -> None:
    """b joined at 1 and departed at 2 (a replan of a replan): at 3 its history covers times 1..2."""
    data = base()
    data["agents"][1].update(start="1,1", joins=1, departs=2, history=["1,1", "1,2"])
    plan = plan_of(data, {"a": PLAN["a"], "b": ["1,1", "1,1", "1,2", "1,2", "1,2"]})
    too_long = Observation(time=3, history={"b": ["1,1", "1,2", "1,2"]})
    with pytest.raises(ProblemError) as info:
        replan_problem(data, plan, too_long)
    assert [(issue.path, issue.message) for issue in info.value.issues] == [
        ("observation.history.b", covers(3, "times 1..3", "1..2", "up to its departure at 2", 2))
    ]
    spec = replan_problem(data, plan, Observation(time=3, history={"b": ["1,1", "1,2"]}))
    assert spec.problem["agents"][1]["history"] == ["1,1", "1,2"]


def test_the_warnings_of_a_replan_point_into_the_observation() -> None:
    """A joined agent's task naming a label no node carries was warned of at ``agents[2].task``, an index
    the client never sent; the errors of the same fields were at the observation's paths already."""
    observation = Observation.model_validate(
        {
            "time": 2,
            "joined": [{"id": "c", "start": "1,2", "task": "F[0,4] <Gaol>"}],
            "tasks": {"b": "F[0,4] <Goal> | F[0,4] <Nowhere>"},
        }
    )
    spec = replan_problem(base(), plan_of(base(), PLAN), observation)
    paths = sorted(issue.path for issue in spec.warnings)
    assert paths == ["observation.joined[0].task", "observation.tasks.b"]
    assert len(spec.warnings) == len(load_problem(spec.problem).warnings)


def test_a_joined_agent_named_as_a_team_task_is_an_error_at_its_id() -> None:
    """Found only by the new problem's check, it was named at ``team_tasks[0].id`` "also the id of
    agents[2]", an index the request never sent."""
    data = {**base(), "team_tasks": [{"id": "both", "task": "F[0,4] count(c @ Goal) >= 0"}]}
    joined = {"id": "both", "start": "1,2", "task": "true"}
    with pytest.raises(ProblemError) as info:
        replan_problem(data, plan_of(data, PLAN), Observation.model_validate({"time": 2, "joined": [joined]}))
    assert [(issue.path, issue.message) for issue in info.value.issues] == [
        (
            "observation.joined[0].id",
            "agent id 'both' is taken by a team task: a conflict names tasks by id, so they must differ",
        )
    ]


def test_the_paths_an_error_message_names_point_into_the_observation() -> None:
    """A similar-name error lists where the other spelling is used: a joined agent's capability was named
    ``agents[2].capabilities[0]``, an index the request never sent."""
    observation = Observation.model_validate(
        {"time": 2, "joined": [{"id": "c", "capabilities": ["WiFi"], "start": "1,2", "task": "true"}],
         "tasks": {"a": "F[0,4] <Goal, {wifi,1}>"}}
    )  # fmt: skip
    with pytest.raises(ProblemError) as info:
        replan_problem(base(), plan_of(base(), PLAN), observation)
    ((path, message),) = [(issue.path, issue.message) for issue in info.value.issues]
    assert path == "observation.tasks.a"
    assert "(used at observation.joined[0].capabilities[0])" in message, message
    assert "agents[2]" not in message


def test_tasks_that_end_before_the_observation_are_one_error_at_the_tasks() -> None:
    """Every task changed to one ending at 2, observed at 3: each agent's history was reported "longer than
    the horizon" under ``agents[i].history``, paths the request never sent, the cause unnamed."""
    observation = Observation(time=3, tasks={"a": "F[0,2] <Goal>", "b": "true"})
    with pytest.raises(ProblemError) as info:
        replan_problem(base(), plan_of(base(), PLAN), observation)
    assert [(issue.path, issue.message) for issue in info.value.issues] == [
        (
            "observation.tasks",
            "with these tasks the planning horizon is T_p = 2, before the observation's time 3: a replan "
            "keeps times 0..3, so some task must reach time 3 at least",
        )
    ]
    # One task still reaching 3 keeps the horizon: a replan like any other.
    spec = replan_problem(base(), plan_of(base(), PLAN), Observation(time=3, tasks={"b": "true"}))
    assert load_problem(spec.problem).horizon == 4


def test_too_many_joined_agents_are_one_error_at_the_joined_agents() -> None:
    """Joining agents past the cap gave the cap under ``agents`` and, since no task was then read (T_p = 0),
    a spurious "out of range" for every join and history."""
    joined = [{"id": f"j{i}", "start": "0,0", "task": "true"} for i in range(63)]
    with pytest.raises(ProblemError) as info:
        replan_problem(
            base(), plan_of(base(), PLAN), Observation.model_validate({"time": 2, "joined": joined})
        )
    assert [(issue.path, issue.message) for issue in info.value.issues] == [
        ("observation.joined", "65 agents exceeds the limit 64")
    ]


def test_an_agent_not_yet_in_the_team_has_no_observation() -> None:
    data = base()
    data["agents"][1]["joins"] = 3
    plan = plan_of(data, {**PLAN, "b": ["1,0"] * 5})
    for observation, path in [
        ({"time": 2, "history": {"b": ["1,0"]}}, "observation.history.b"),
        ({"time": 2, "positions": {"b": "1,0"}}, "observation.positions.b"),
        ({"time": 2, "departed": ["b"]}, "observation.departed[0]"),
    ]:
        with pytest.raises(ProblemError) as info:
            replan_problem(data, plan, Observation.model_validate(observation))
        assert [issue.path for issue in info.value.issues] == [path]
    # Without an observation of it, it joins later as planned, with no history yet.
    spec = replan_problem(data, plan, Observation(time=2))
    assert "history" not in spec.problem["agents"][1] and spec.problem["agents"][1]["joins"] == 3


def test_replan_needs_a_plan_with_trajectories_that_fit() -> None:
    plan = plan_of(base(), PLAN)
    empty = plan.model_copy(update={"status": "unknown", "agents": []})
    with pytest.raises(ProblemError) as info:
        replan_problem(base(), empty, Observation(time=1))
    assert [issue.path for issue in info.value.issues] == ["plan"]
    other = copy.deepcopy(base())
    other["agents"][0]["start"] = "0,1"
    with pytest.raises(ProblemError) as info:
        replan_problem(other, plan, Observation(time=1))
    assert [issue.path for issue in info.value.issues] == ["plan.agents[0].trajectory[0]"]
