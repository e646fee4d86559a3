"""The plan reports the M it was scored with, whether the problem set M or left it to the default."""

from __future__ import annotations

from typing import Any

import pytest

from planner.plan import Plan, conflict_text
from planner.problem import load_problem
from planner.solve import solve


def corridor(task_horizon: int, options: dict[str, Any]) -> dict[str, Any]:
    return {
        "environment": {"grid": {"rows": 1, "cols": 3}, "labels": {"Goal": ["0,2"]}},
        "agents": [{"id": "a", "start": "0,0", "task": f"F[0,{task_horizon}] <Goal>"}],
        "options": {"num_workers": 1, **options},
    }


@pytest.mark.parametrize(
    ("task_horizon", "options", "expected_m"), [(60, {}, 61), (10, {}, 50), (60, {"M": 70}, 70)]
)
def test_a_plan_reports_the_m_it_was_solved_with(
    task_horizon: int, options: dict[str, Any], expected_m: int
) -> None:
    plan = solve(load_problem(corridor(task_horizon, options)))
    assert plan.status == "optimal" and plan.horizon == task_horizon
    assert plan.M == expected_m
    assert plan.objective == expected_m - 2  # satisfied, two moves


def test_m_read_back_from_json_is_kept() -> None:
    plan = solve(load_problem(corridor(3, {"M": 9})))
    assert Plan.model_validate_json(plan.model_dump_json()).M == 9


def test_a_conflict_of_one_task_and_of_several_reads_right() -> None:
    assert conflict_text(["rover"]) == "the required task rover cannot hold"
    assert conflict_text(["rover"], quote=True) == "the required task 'rover' cannot hold"
    assert conflict_text(["rover", "keep-off"], quote=True) == (
        "the required tasks 'rover', 'keep-off' cannot all hold together"
    )
