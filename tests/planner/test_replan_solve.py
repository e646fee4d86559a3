"""Replanning end to end (docs/design.md §9): replan_problem, then solve with the parent plan as warm start,
on the paper's case study and a river world built on it. Every plan is re-scored by the evaluator."""

from __future__ import annotations

import json
from typing import Any

import pytest

from planner.encodings.base import Progress, gap_of
from planner.evaluator import evaluate
from planner.instances import team_problem
from planner.plan import Plan
from planner.problem import load_problem
from planner.replan import Observation, replan_problem
from planner.solve import _floored, solve
from tests.conftest import EXAMPLES, EXPECTED


def example(name: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((EXAMPLES / name).read_text())
    return data


def river(*agent_ids: str) -> dict[str, Any]:
    """The case-study grid with all of row 1 Water and Goal on 0,2 and 0,3: a ground agent at 2,2 reaches
    Goal only if a carrier takes it over the river (``<!Water, {carry,1}, {wheels,1}>``)."""
    data = example("case_study_5_agents.json")
    data["environment"]["labels"]["Water"] = [f"1,{c}" for c in range(5)]
    data["environment"]["labels"]["Goal"] = ["0,2", "0,3"]
    data["agents"] = [a for a in data["agents"] if a["id"] in agent_ids]
    return data


def solved(data: dict[str, Any], warm_start: dict[str, list[str]] | None = None, limit: float = 30) -> Plan:
    problem = load_problem(data)
    plan = solve(problem, problem.options.model_copy(update={"time_limit_s": limit}), warm_start=warm_start)
    rescored = evaluate(problem, {a.id: a.trajectory for a in plan.agents})
    assert plan.objective == rescored.objective
    return plan


def trajectories(plan: Plan) -> dict[str, list[str]]:
    return {a.id: a.trajectory for a in plan.agents}


def replanned(data: dict[str, Any], plan: Plan, observation: Observation, limit: float = 30) -> Plan:
    spec = replan_problem(data, plan, observation)
    new = solved(spec.problem, spec.warm_start, limit)
    k = observation.time
    assert new.executed_until == k
    for agent in spec.problem["agents"]:
        history = agent.get("history")
        if history is not None:
            start = agent.get("joins", 0)
            assert trajectories(new)[agent["id"]][start : start + len(history)] == history
    return new


@pytest.mark.parametrize("k", [0, 3, 6, 10])
def test_replanning_along_the_plans_own_prefix_keeps_its_objective(k: int) -> None:
    data = example("case_study_3_agents.json")
    parent = solved(data)
    assert (
        parent.status == "optimal"
        and parent.objective == EXPECTED["case_study_3_agents_cat.json"]["objective"]
    )
    new = replanned(data, parent, Observation(time=k))
    # The parent is optimal and its prefix is kept, so the replan's optimum is the parent's objective.
    assert new.status == "optimal" and new.objective == parent.objective


def test_a_replan_cut_short_is_never_worse_than_its_parent() -> None:
    data = example("case_study_3_agents.json")
    parent = solved(data)
    spec = replan_problem(data, parent, Observation(time=2))
    problem = load_problem(spec.problem)
    options = problem.options.model_copy(update={"time_limit_s": 0.001})
    quick = solve(problem, options, warm_start=spec.warm_start)
    assert quick.status in ("feasible", "optimal") and quick.objective == parent.objective
    assert evaluate(problem, trajectories(quick)).objective == parent.objective


def test_a_delay_is_repaired() -> None:
    data = example("case_study_3_agents.json")
    parent = solved(data)
    plan = trajectories(parent)
    # The ground agent that moves first did not make that move: it is still at its start at that time.
    k, late = min(
        (path.index(next(q for q in path if q != path[0])), g) for g, path in plan.items() if "ground" in g
    )
    observation = Observation(time=k, history={late: [plan[late][0]] * (k + 1)})
    assert plan[late][k] != plan[late][0]
    new = replanned(data, parent, observation)
    assert new.status == "optimal"
    cold = solved(replan_problem(data, parent, observation).problem)
    assert new.objective == cold.objective  # the warm start changes the search, not the optimum
    # Everyone is still satisfied: the carrier waits for ground1 (a delay costs at most motion here).
    assert all(a.satisfied for a in new.agents)
    assert new.objective is not None and parent.objective is not None and new.objective <= parent.objective


def test_a_departure_frees_the_agents_it_helped_to_find_other_helpers() -> None:
    data = river("aerial1", "aerial2", "ground1", "ground2")
    parent = solved(data)
    assert parent.status == "optimal" and all(a.satisfied for a in parent.agents)
    # Each ground agent's first step on the river, where one carrier alone takes it: that carrier leaves one
    # step before it, so the agent (still south of the river, its Goal north) must cross with another.
    # The first step, not any: a later one may be a wait on the water that an equally good plan skips.
    first = {
        (a.id, a.assists[0].time): a.assists[0].helpers
        for a in parent.agents
        if a.id.startswith("ground") and a.assists and len(a.assists[0].helpers) == 1
    }
    assert first, "the parent plan has no crossing with a single carrier"
    (ground, when), helpers = max(first.items())
    gone, k = helpers[0], when - 1
    new = replanned(data, parent, Observation(time=k, departed=[gone]))
    assert new.status == "optimal"
    by_id = {a.id: a for a in new.agents}
    assert by_id[ground].satisfied
    after = [assist for assist in by_id[ground].assists if assist.time > k]
    assert after and all(gone not in assist.helpers for assist in after)
    assert all(trajectories(new)[gone][t] == trajectories(new)[gone][k] for t in range(k, new.horizon + 1))


def test_a_joining_carrier_lets_a_stranded_ground_agent_reach_its_goal() -> None:
    data = river("ground1")
    parent = solved(data)
    assert parent.status == "optimal" and not parent.agents[0].satisfied  # no carrier: stranded
    carrier = {"id": "aerial9", "capabilities": ["carry"], "start": "2,2", "task": "F[0,10] <Goal>"}
    new = replanned(data, parent, Observation(time=3, joined=[carrier]))
    assert new.status == "optimal"
    ground, joined = new.agents
    assert ground.satisfied and joined.satisfied
    assert [assist.helpers for assist in ground.assists] == [["aerial9"]]
    assert all(assist.time > 3 for assist in ground.assists)
    assert joined.trajectory[:4] == ["2,2"] * 4  # padding before it joins at 3, at its start then


@pytest.mark.parametrize("encoding", ["cpsat", "paper"])
def test_a_replan_whose_required_task_can_no_longer_hold_is_infeasible_with_its_conflict(
    encoding: str,
) -> None:
    """The bridge (docs/design.md §10) with the inspection and the rover's task required: once the drone,
    the only inspector, departs at time 1 the inspection cannot happen. The warm start (the parent plan,
    which breaks the required inspection now) is no answer: the replan is infeasible and names the task."""
    data = example("bridge_inspection.json")
    data["agents"][0]["required"] = True
    data["team_tasks"][0]["required"] = True
    data["options"] = {**data.get("options", {}), "encoding": encoding}
    parent = solved(data)
    assert parent.status == "optimal"
    spec = replan_problem(data, parent, Observation(time=1, departed=["drone"]))
    problem = load_problem(spec.problem)
    plan = solve(problem, problem.options.model_copy(update={"time_limit_s": 30}), warm_start=spec.warm_start)
    assert (plan.status, plan.conflict, plan.agents) == ("infeasible", ["inspect-first"], [])


def test_progress_never_reports_less_than_the_warm_start_a_replan_returns_at_least() -> None:
    """A 6-agent team's replan: the search's first solutions score far below the parent plan (made
    consistent), which the solve returns where the search ends below it; so no report says less, and each
    report's gap is the one of the objective it reports."""
    data = team_problem(6, 10, 15, 0)
    problem = load_problem(data)
    parent = solve(problem, problem.options.model_copy(update={"time_limit_s": 3}))
    spec = replan_problem(data, parent, Observation(time=2))
    replanned_problem = load_problem(spec.problem)
    warm = evaluate(replanned_problem, spec.warm_start).objective
    events: list[Progress] = []
    options = replanned_problem.options.model_copy(update={"time_limit_s": 3})
    new = solve(replanned_problem, options, on_progress=events.append, warm_start=spec.warm_start)
    assert new.objective is not None and new.objective >= warm
    assert events and all(e.objective is not None and e.objective >= warm for e in events)
    assert all(e.gap == gap_of(e.objective, e.bound) for e in events)
    assert events[-1].objective == new.objective


def test_floored_progress_lifts_only_the_reports_below_the_floor() -> None:
    seen: list[Progress] = []
    report = _floored(seen.append, 156)
    report(Progress(objective=-355, bound=200.0, gap=2.0, elapsed_s=0.7, solutions=1))
    report(Progress(objective=None, bound=None, gap=None, elapsed_s=0.8, solutions=0))
    report(Progress(objective=170, bound=200.0, gap=0.5, elapsed_s=1.0, solutions=3))  # passed as it came
    assert seen == [
        Progress(objective=156, bound=200.0, gap=(200 - 156) / 156, elapsed_s=0.7, solutions=1),
        Progress(objective=156, bound=None, gap=None, elapsed_s=0.8, solutions=0),
        Progress(objective=170, bound=200.0, gap=0.5, elapsed_s=1.0, solutions=3),
    ]
