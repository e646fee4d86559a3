"""``/v1/validate`` and ``/v1/evaluate``: check a problem or score trajectories, without queueing anything."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Request
from starlette.concurrency import run_in_threadpool

from service.http.deps import SettingsDep, require_json
from service.http.errors import ApiProblem, issues_out
from service.http.routes import error_responses
from service.http.schemas import EvaluateRequest, EvaluationOut, IssueOut, ValidationResult, case_study
from service.jobs import operations

router = APIRouter(prefix="/v1", tags=["tools"])


@router.post(
    "/validate",
    operation_id="validate_problem",
    summary="Check a problem without solving it",
    response_model=ValidationResult,
    dependencies=[Depends(require_json)],
    responses=error_responses(400, 401, 413, 415, 422),
    openapi_extra={
        "requestBody": {
            "required": True,
            "description": "A problem (docs/design.md §2), as for `POST /v1/jobs`.",
            "content": {
                "application/json": {
                    "schema": {"$ref": "#/components/schemas/ProblemSpec"},
                    "examples": {"case_study": {"summary": "The paper's case study", "value": case_study()}},
                }
            },
        }
    },
)
async def validate_problem(request: Request, settings: SettingsDep) -> ValidationResult:
    """Validate a problem: 200 with `valid`, every error (with field paths and formula positions) and the
    warnings a job of it would carry, an option this server's caps lower included. Refused: a body that is
    not JSON at all (400), not declared JSON (415), or JSON that no problem can be, nested too deeply to
    decode or holding an unpaired UTF-16 surrogate (422)."""
    raw = await request.body()
    try:
        data: Any = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        position = getattr(exc, "pos", None)
        issue = IssueOut(path="(body)", message=f"JSON decode error: {exc}", position=position)
        raise ApiProblem(400, "malformed-json", issue.message, errors=[issue]) from exc
    found = await run_in_threadpool(operations.validate, data, settings)
    return ValidationResult(
        valid=found.valid,
        errors=issues_out(found.errors),
        warnings=issues_out(found.warnings),
        horizon=found.horizon,
    )


@router.post(
    "/evaluate",
    operation_id="evaluate_plan",
    summary="Score trajectories with the reference semantics",
    response_model=EvaluationOut,
    dependencies=[Depends(require_json)],
    responses=error_responses(400, 401, 413, 415, 422),
)
async def evaluate_plan(
    body: Annotated[EvaluateRequest, Body(description="The problem and one trajectory per agent.")],
    settings: SettingsDep,
) -> EvaluationOut:
    """Score a group trajectory: per-agent satisfaction, motion cost, performance, assists.

    The semantics are those of docs/design.md §3.2. 422 for an invalid problem (paths under `problem`) or
    trajectories that break the motion rules (paths under `trajectories`, e.g. `trajectories.ground1[3]`).
    """
    result = await run_in_threadpool(operations.evaluate_plan, body.problem, body.trajectories, settings)
    return EvaluationOut(
        objective=result.objective,
        agents=list(result.agents),
        team_tasks=list(result.team_tasks),
        unmet_required=list(result.unmet_required),
    )
