"""The API's public Pydantic schemas (docs/design.md §8.6), apart from the tables
(:mod:`service.jobs.tables`).

What a client sends and receives is defined here, with a description on every field because the OpenAPI
document is generated from these classes (and SDKs from that document). The problem itself is the planner's
:class:`planner.problem.ProblemSpec` and the plan its :class:`planner.plan.Plan` (docs/design.md §2, §5).
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from functools import cache
from importlib import resources
from typing import TYPE_CHECKING, Any, Literal

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, field_validator

from planner.errors import Issue
from planner.plan import AgentResult, PlanStatus, TeamTaskResult
from planner.problem import OptionsSpec, ProblemSpec
from planner.replan import Observation
from service.jobs.keys import MAX_KEY_NAME, TENANT_PATTERN, Scope
from service.jobs.status import JobStatus

if TYPE_CHECKING:  # the tables only type JobOut.of and WebhookOut.of: importing the schemas loads no
    # database code (catplan_client imports them; tests/client/test_imports.py)
    from service.jobs.tables import ApiKey, AuditEvent, Job, WebhookAttempt, WebhookDelivery

# JobStatus (service.jobs.status) and PlanStatus (planner.plan) are the public types of every status field
# and parameter, so the OpenAPI document has one named enum component of each that SDKs share.


@cache
def case_study() -> dict[str, Any]:
    """The paper's 3-agent case study (with CATs), the example request of the OpenAPI document."""
    text = resources.files("planner").joinpath("examples/case_study_3_agents.json").read_text("utf-8")
    data: dict[str, Any] = json.loads(text)
    return data


class IssueOut(BaseModel):
    """One validation finding: where it is (a field path) and what is wrong."""

    path: str = Field(
        description="Field path in the request, such as `agents[1].task` or `environment.grid`."
    )
    message: str = Field(description="What is wrong, as a sentence.")
    position: int | None = Field(
        default=None, description="0-based character position inside a formula's text, for syntax errors."
    )
    snippet: str | None = Field(
        default=None, description="The formula text around the error with a caret line under the position."
    )

    @classmethod
    def of(cls, issue: Issue, prefix: str = "") -> IssueOut:
        """An issue of the planner, its path optionally under ``prefix`` (e.g. ``problem``)."""
        path = issue.path
        if prefix:
            path = prefix if path == "(root)" else prefix + (path if path.startswith("[") else "." + path)
        return cls(path=path, message=issue.message, position=issue.position, snippet=issue.snippet)


class ProgressOut(BaseModel):
    """The solver's latest anytime report for a running (or finished) job."""

    objective: int | None = Field(description="Objective of the best plan found so far (the incumbent).")
    bound: float | None = Field(description="Proven upper bound on the optimal objective.")
    gap: float | None = Field(description="(bound - objective) / max(1, |objective|).")
    elapsed_s: float = Field(description="Seconds since the solve started.")
    solutions: int = Field(description="Improving solutions found so far.")


class JobLinks(BaseModel):
    """Where to read more about the job."""

    self: str = Field(description="This job.")
    plan: str = Field(description="The job's plan, once it finished.")
    events: str = Field(description="The job's progress as Server-Sent Events.")
    replans: str = Field(description="The jobs replanned from this one (`GET /v1/jobs?parent={id}`).")
    parent: str | None = Field(
        default=None, description="The job this one replans (`POST /v1/jobs/{id}/replan`); null for none."
    )


# -- webhooks (issue 13, docs/design.md §6.7) ------------------------------------------------------------


class WebhookAttemptOut(BaseModel):
    """One attempt to deliver a job's webhook."""

    number: int = Field(description="1 for the first attempt.")
    started_at: datetime = Field(description="When the attempt started (UTC).")
    duration_s: float = Field(description="Seconds until the receiver answered, or the attempt failed.")
    status_code: int | None = Field(description="The receiver's HTTP status; null if it did not answer.")
    error: str | None = Field(description="Why the attempt failed; null for a 2xx answer.")


class WebhookOut(BaseModel):
    """The job's webhook: where it goes and how its delivery is going."""

    url: str = Field(description="The callback URL given as `Callback-URL` when the job was submitted.")
    status: Literal["waiting", "pending", "delivered", "failed"] = Field(
        description=(
            "`waiting` until the job finishes; then `pending` while it is sent and retried, `delivered` "
            "after a 2xx answer, `failed` once the retries ran out."
        )
    )
    delivery_id: str | None = Field(
        description="The `webhook-id` header, the same on every attempt (null while `waiting`)."
    )
    next_attempt_at: datetime | None = Field(description="When the next attempt is due, while `pending`.")
    attempts: list[WebhookAttemptOut] = Field(description="Every attempt so far, oldest first.")

    @classmethod
    def of(cls, url: str, delivery: WebhookDelivery | None, attempts: list[WebhookAttempt]) -> WebhookOut:
        """The public view of a job's callback URL, its delivery row and attempt rows."""
        if delivery is None:
            return cls(url=url, status="waiting", delivery_id=None, next_attempt_at=None, attempts=[])
        return cls(
            url=url,
            status=delivery.status,
            delivery_id=delivery.id,
            next_attempt_at=delivery.next_attempt_at if delivery.status == "pending" else None,
            attempts=[
                WebhookAttemptOut(
                    number=a.number,
                    started_at=a.started_at,
                    duration_s=a.duration_s,
                    status_code=a.status_code,
                    error=a.error,
                )
                for a in attempts
            ],
        )


class JobOut(BaseModel):
    """A planning job: its status, progress and, once finished, its result summary."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "3f2b8c1e-4d7a-4d8e-9a53-0c6f1b2a7e90",
                    "status": "succeeded",
                    "tenant": "fleet-a",
                    "created_at": "2025-01-01T12:00:00Z",
                    "started_at": "2025-01-01T12:00:00.05Z",
                    "finished_at": "2025-01-01T12:00:00.20Z",
                    "attempts": 1,
                    "cancel_requested": False,
                    "time_limit_s": 30.0,
                    "encoding": "cpsat",
                    "progress": {
                        "objective": 140,
                        "bound": 140,
                        "gap": 0.0,
                        "elapsed_s": 0.1,
                        "solutions": 3,
                    },
                    "objective": 140,
                    "plan_status": "optimal",
                    "error": None,
                    "warnings": [],
                    "links": {
                        "self": "/v1/jobs/3f2b8c1e-4d7a-4d8e-9a53-0c6f1b2a7e90",
                        "plan": "/v1/jobs/3f2b8c1e-4d7a-4d8e-9a53-0c6f1b2a7e90/plan",
                        "events": "/v1/jobs/3f2b8c1e-4d7a-4d8e-9a53-0c6f1b2a7e90/events",
                        "replans": "/v1/jobs?parent=3f2b8c1e-4d7a-4d8e-9a53-0c6f1b2a7e90",
                        "parent": None,
                    },
                    "parent": None,
                }
            ]
        }
    )

    id: str = Field(description="Job id (a UUID).")
    status: JobStatus = Field(
        description="queued -> running -> succeeded | failed | cancelled (a lost worker's job runs again)."
    )
    tenant: str = Field(
        description=(
            "The tenant of the key that created the job (`default` on a service without keys). A key sees "
            "only its own tenant's jobs, so only an admin key ever reads another tenant here."
        )
    )
    created_at: datetime = Field(description="When the job was accepted (UTC).")
    started_at: datetime | None = Field(description="When a worker first claimed it.")
    finished_at: datetime | None = Field(description="When it reached its final status.")
    attempts: int = Field(description="How many times a worker claimed it (more than 1 after a lost worker).")
    cancel_requested: bool = Field(description="Cancellation was asked while the job ran.")
    time_limit_s: float = Field(
        description="Solver time limit in effect (the request's, capped by the server)."
    )
    encoding: str = Field(description="Solver encoding: `cpsat` or `paper`.")
    progress: ProgressOut | None = Field(
        description="The latest solver progress of the current attempt, once it reported any; null again "
        "when another attempt starts (after a lost worker) and once the job failed."
    )
    objective: int | None = Field(description="Objective of the final plan, once finished with a plan.")
    plan_status: PlanStatus | None = Field(
        description="Status of the final plan: optimal, feasible, infeasible, unknown."
    )
    error: str | None = Field(description="Why the job failed.")
    warnings: list[IssueOut] = Field(
        description="Validation warnings (legal but suspicious input), and options the server's caps lowered."
    )
    links: JobLinks = Field(description="Related resources.")
    parent: str | None = Field(
        default=None,
        description="Id of the job this one replans (docs/design.md §6.11); null for a submitted problem.",
    )
    webhook: WebhookOut | None = Field(
        default=None, description="The job's webhook, if it was submitted with a `Callback-URL`."
    )

    @classmethod
    def of(
        cls, job: Job, delivery: WebhookDelivery | None = None, attempts: list[WebhookAttempt] | None = None
    ) -> JobOut:
        """The public view of a job row (with its webhook delivery and attempts, if it has a callback)."""
        base = f"/v1/jobs/{job.id}"
        return cls(
            id=job.id,
            status=job.status,
            tenant=job.tenant,
            created_at=job.created_at,
            started_at=job.started_at,
            finished_at=job.finished_at,
            attempts=job.attempts,
            cancel_requested=job.cancel_requested,
            time_limit_s=job.time_limit_s,
            encoding=job.encoding,
            progress=ProgressOut.model_validate_json(job.progress) if job.progress else None,
            objective=job.objective,
            plan_status=job.plan_status,
            error=job.error,
            warnings=[IssueOut.model_validate(w) for w in json.loads(job.warnings)],
            links=JobLinks(
                self=base,
                plan=f"{base}/plan",
                events=f"{base}/events",
                replans=f"/v1/jobs?parent={job.id}",
                parent=f"/v1/jobs/{job.parent_id}" if job.parent_id else None,
            ),
            parent=job.parent_id,
            webhook=WebhookOut.of(job.callback_url, delivery, attempts or []) if job.callback_url else None,
        )


class JobPage(BaseModel):
    """One page of jobs, newest first."""

    items: list[JobOut] = Field(description="The jobs of this page.")
    next_cursor: str | None = Field(
        description="Pass as `cursor` to get the next page; null on the last page."
    )


class ReplanRequest(BaseModel):
    """A replan of a job (docs/design.md §6.11): what was observed, and solve options to change."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "observation": {"time": 3, "departed": ["ground2"]},
                    "options": {"time_limit_s": 10},
                }
            ]
        },
    )

    observation: Observation = Field(
        description="What happened up to time `time`: per-agent `history` (or current `positions` when the "
        "agents followed the plan), `departed` and `joined` agents, changed `tasks`."
    )
    options: OptionsSpec | None = Field(
        default=None,
        description="Solve options to change: each one given replaces the parent's, the others stay (the "
        "time limit too, unless given).",
    )


class ValidationResult(BaseModel):
    """The outcome of checking a problem without solving it."""

    valid: bool = Field(description="True if the problem can be submitted as it is.")
    errors: list[IssueOut] = Field(description="Every error found, each with its field path.")
    warnings: list[IssueOut] = Field(description="Legal but suspicious input (e.g. a label no node carries).")
    horizon: int | None = Field(description="The planning horizon T_p, if the problem is valid.")


class EvaluateRequest(BaseModel):
    """A problem and a group trajectory to score with the reference semantics (docs/design.md §3.2)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "problem": {
                        "environment": {"grid": {"rows": 1, "cols": 3}, "labels": {"Goal": ["0,2"]}},
                        "agents": [{"id": "a", "capabilities": [], "start": "0,0", "task": "F[0,2] <Goal>"}],
                    },
                    "trajectories": {"a": ["0,0", "0,1", "0,2"]},
                }
            ]
        },
    )

    problem: ProblemSpec = Field(description="The problem (docs/design.md §2).")
    trajectories: dict[str, list[str]] = Field(
        description="Agent id to its node ids at times 0..T_p (T_p + 1 entries, starting at its start node)."
    )


class EvaluationOut(BaseModel):
    """The score of a group trajectory: one result per agent and the objective."""

    objective: int = Field(
        description="Sum over agents of P_j = M * rho_j - J_j, plus weight * rho per team task."
    )
    agents: list[AgentResult] = Field(description="Per-agent results, in the problem's agent order.")
    team_tasks: list[TeamTaskResult] = Field(
        default_factory=list,
        description="Per-team-task results, in the problem's order (docs/design.md §10).",
    )
    unmet_required: list[str] = Field(
        default_factory=list, description="Ids of the required tasks these trajectories do not satisfy."
    )


class ProblemDetails(BaseModel):
    """An error, as RFC 9457 problem details (media type `application/problem+json`)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "type": "https://catplan.dev/problems/validation-error",
                    "title": "The problem is invalid",
                    "status": 422,
                    "detail": "1 problem error",
                    "errors": [
                        {
                            "path": "agents[0].task",
                            "message": "expected a formula",
                            "position": 7,
                            "snippet": "F[0,6] \n       ^",
                        }
                    ],
                }
            ]
        }
    )

    type: str = Field(description="A stable URI naming the kind of error; clients branch on it.")
    title: str = Field(description="A short summary of the kind of error.")
    status: int = Field(description="The HTTP status code.")
    detail: str = Field(description="What went wrong in this request.")
    instance: str | None = Field(default=None, description="The request path.")
    errors: list[IssueOut] | None = Field(
        default=None, description="For validation errors: every issue found."
    )
    job_id: str | None = Field(default=None, description="The job concerned, where there is one.")
    request_id: str | None = Field(default=None, description="Request id (also the X-Request-ID header).")


class Health(BaseModel):
    """Liveness: the API process answers."""

    status: Literal["ok"] = Field(description="Always `ok`.")


class Readiness(BaseModel):
    """Readiness: the database answers and workers are alive to solve jobs."""

    status: Literal["ready"] = Field(description="Always `ready` (otherwise the answer is a 503 problem).")
    database: bool = Field(description="The database answered a query.")
    workers: int = Field(description="Workers that sent a heartbeat recently.")
    queue_depth: int | None = Field(description="Queued jobs (null if the database did not answer).")


class ExampleOut(BaseModel):
    """One shipped example problem, summarised so a client can choose without downloading all of them."""

    name: str = Field(description="The example's name: its file name in `examples/` without `.json`.")
    agents: int = Field(description="Number of agents.")
    environment: str = Field(description="The environment in words, e.g. `5x5 grid` or `graph, 12 nodes`.")
    horizon: int = Field(description="The planning horizon T_p of its tasks.")
    collaboration: bool = Field(description="Whether CATs may hold through collaboration.")
    href: str = Field(description="Where to get the problem (`GET /v1/examples/{name}`).")


class ExampleList(BaseModel):
    """The shipped example problems, by name."""

    items: list[ExampleOut] = Field(description="Every example, sorted by name.")


# -- API keys and the audit trail (issue 16) -------------------------------------------------------------

KeyScopeText = Literal["read", "submit", "admin"]


class KeyCreate(BaseModel):
    """A key to create: who holds it, for which tenant, with what scope, until when."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=MAX_KEY_NAME, description="Who or what holds the key.")
    tenant: str = Field(pattern=TENANT_PATTERN, description="The tenant whose jobs the key creates and sees.")
    scope: KeyScopeText = Field(
        description="`read` < `submit` (and cancel) < `admin` (everything, every tenant)."
    )
    expires_at: AwareDatetime | None = Field(
        default=None, description="When the key stops working (RFC 3339, with a zone); none: until revoked."
    )

    @field_validator("expires_at", mode="before")
    @classmethod
    def _text_only(cls, value: Any) -> Any:
        if value is not None and not isinstance(value, str | datetime):
            raise ValueError("expires_at is an RFC 3339 date-time text, such as 2030-01-01T00:00:00Z")
        return value

    @field_validator("expires_at")
    @classmethod
    def _in_the_future(cls, value: datetime | None) -> datetime | None:
        if value is None:
            return value
        try:
            value.astimezone(UTC)  # stored in UTC, where 9999-12-31T23:59:59-14:00 is past the calendar
        except OverflowError:
            raise ValueError(
                "expires_at is after 9999-12-31T23:59:59Z, the last time the store can hold"
            ) from None
        if value <= datetime.now(UTC):
            raise ValueError("expires_at is in the past: a key that has already expired would work nowhere")
        return value


class KeyOut(BaseModel):
    """An API key as listed: everything but the key, which the server does not have."""

    id: str = Field(description="Key id (the part after `cpk_` of the key).")
    name: str
    tenant: str
    scope: KeyScopeText
    created_at: datetime
    expires_at: datetime | None
    revoked_at: datetime | None

    @classmethod
    def of(cls, row: ApiKey) -> KeyOut:
        return cls(
            id=row.id,
            name=row.name,
            tenant=row.tenant,
            scope=Scope(row.scope).value,
            created_at=row.created_at,
            expires_at=row.expires_at,
            revoked_at=row.revoked_at,
        )


class KeyCreated(KeyOut):
    """A new key, with the key itself: shown this once, never again."""

    key: str = Field(description="The key (`cpk_<id>_<secret>`): send it as `Authorization: Bearer <key>`.")


class KeyList(BaseModel):
    items: list[KeyOut]


class AuditOut(BaseModel):
    """One audited action: who (key name, id, tenant) created, cancelled or replanned which job."""

    id: int
    at: datetime
    action: str = Field(
        description="`job.created`, `job.cancelled` or `job.replanned` (the parent of a replan, whose new "
        "job has its own `job.created`)."
    )
    job_id: str
    job_tenant: str
    key_id: str | None = Field(description="The key used; null for CATPLAN_AUTH_TOKEN or an open service.")
    key_name: str
    key_tenant: str
    as_admin: bool = Field(description="An admin key acted on another tenant's job.")

    @classmethod
    def of(cls, row: AuditEvent) -> AuditOut:
        assert row.id is not None
        return cls(
            id=row.id,
            at=row.at,
            action=row.action,
            job_id=row.job_id,
            job_tenant=row.job_tenant,
            key_id=row.key_id,
            key_name=row.key_name,
            key_tenant=row.key_tenant,
            as_admin=row.as_admin,
        )


class AuditPage(BaseModel):
    items: list[AuditOut]
    next_before: int | None = Field(description="Pass as `before` for the next (older) page.")
