"""The job status enum and its transition table are the single source; everything else agrees with them."""

from __future__ import annotations

import re
from typing import get_args

import pytest

from planner.plan import PLAN_STATUSES_WITH_TRAJECTORIES, PlanStatus, has_plan
from service.http.schemas import JobOut
from service.jobs.status import TERMINAL_STATUSES, TRANSITIONS, InvalidTransition, JobStatus, check_move
from tests.conftest import ROOT


def test_the_public_schema_uses_the_enums_themselves() -> None:
    assert JobOut.model_fields["status"].annotation is JobStatus
    assert get_args(JobOut.model_fields["plan_status"].annotation) == (PlanStatus, type(None))


def test_every_status_has_a_row_in_the_transition_table() -> None:
    assert set(TRANSITIONS) == set(JobStatus)


def test_the_terminal_statuses_are_succeeded_failed_and_cancelled() -> None:
    assert {JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED} == TERMINAL_STATUSES


def test_only_a_running_job_can_go_back_to_the_queue() -> None:
    assert [s for s in JobStatus if JobStatus.QUEUED in TRANSITIONS[s]] == [JobStatus.RUNNING]


@pytest.mark.parametrize("terminal", sorted(TERMINAL_STATUSES))
@pytest.mark.parametrize("target", list(JobStatus))
def test_a_finished_job_never_moves_again(terminal: JobStatus, target: JobStatus) -> None:
    with pytest.raises(InvalidTransition, match=f"from {terminal} to {target}"):
        check_move("j1", terminal.value, target)


def test_a_queued_job_cannot_finish_without_running() -> None:
    with pytest.raises(InvalidTransition):
        check_move("j1", "queued", JobStatus.SUCCEEDED)
    assert check_move("j1", "queued", JobStatus.CANCELLED) is JobStatus.CANCELLED


def test_has_a_plan_means_optimal_or_feasible() -> None:
    assert [s for s in PlanStatus if has_plan(s)] == ["optimal", "feasible"]
    assert not has_plan(None)


def test_the_viewer_script_uses_the_same_plan_statuses() -> None:
    script = (ROOT / "service" / "static" / "viewer.js").read_text(encoding="utf-8")
    match = re.search(r"PLAN_STATUSES = new Set\(\[([^\]]*)\]\)", script)
    assert match is not None, "viewer.js no longer defines PLAN_STATUSES"
    assert set(re.findall(r'"(\w+)"', match.group(1))) == PLAN_STATUSES_WITH_TRAJECTORIES
