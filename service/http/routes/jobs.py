"""``/v1/jobs``: submit a problem, follow the job, read its plan, cancel it (docs/design.md §6.1)."""

from __future__ import annotations

import math
import time
from collections.abc import AsyncIterator, Hashable
from typing import Annotated

from fastapi import APIRouter, Body, Depends, Header, Path, Query, Response
from fastapi.responses import StreamingResponse
from pydantic import WithJsonSchema
from starlette.concurrency import run_in_threadpool

from planner.plan import Plan
from planner.problem import ProblemSpec
from service.http.deps import DrainingDep, Reader, SettingsDep, StoreDep, Submitter, require_json
from service.http.draining import Draining
from service.http.errors import ApiProblem
from service.http.responses import SVG_CSP, SVG_MEDIA_TYPE, SvgResponse
from service.http.routes import error_responses
from service.http.schemas import JobOut, JobPage, ReplanRequest, case_study
from service.jobs import operations
from service.jobs import store as jobs_store
from service.jobs.status import TERMINAL_STATUSES, JobStatus
from service.jobs.store import Store
from service.jobs.tables import Job
from service.settings import Settings

router = APIRouter(prefix="/v1", tags=["jobs"])

SSE_EVENT = {
    "type": "object",
    "description": "One Server-Sent Event; `data` is a JSON object as text.",
    "properties": {
        "id": {"type": "string", "description": "The event's sequence number (resume with Last-Event-ID)."},
        "event": {"type": "string", "enum": ["status", "progress", "end"]},
        "data": {"type": "string", "contentMediaType": "application/json"},
        "retry": {"type": "integer", "description": "Reconnection delay (ms) for EventSource clients."},
    },
    "required": ["id", "event", "data"],
}

LAST_EVENT_ID_SCHEMA = {"type": "integer", "minimum": 0, "maximum": 2**31 - 1, "title": "Last-Event-Id"}

JobId = Annotated[str, Path(description="Job id, as returned by `POST /v1/jobs`.", max_length=64)]

IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,  # an empty key was stored as one: every empty-keyed submission of a tenant collided
        max_length=255,
        description="Same key and same body: the same job again. Same key, other body: 422.",
    ),
]
Wait = Annotated[
    float | None,
    Query(ge=0, description="Block up to this many seconds (capped by the server) for the job to finish."),
]
CallbackUrl = Annotated[
    str | None,
    Header(
        alias="Callback-URL",
        max_length=2048,
        description=(
            "POST the job resource to this URL when the job finishes, signed per Standard Webhooks "
            "(docs/design.md §6.7). Its host must be in the server's CATPLAN_WEBHOOK_ALLOWED_HOSTS "
            "(empty by default: 422 `webhook-not-allowed`)."
        ),
    ),
]


@router.post(
    "/jobs",
    operation_id="create_job",
    summary="Submit a planning problem",
    status_code=202,
    response_model=JobOut,
    dependencies=[Depends(require_json)],
    responses={
        200: {"model": JobOut, "description": "With `wait`: the job finished within the wait."},
        **error_responses(400, 401, 403, 413, 415, 422, 429),
    },
)
async def create_job(
    problem: Annotated[
        ProblemSpec,
        Body(
            description="The problem (docs/design.md §2): environment, agents with CAT-MTL tasks, options.",
            openapi_examples={
                "case_study": {
                    "summary": "The paper's case study: 1 aerial and 2 ground agents, with CATs",
                    "value": case_study(),
                }
            },
        ),
    ],
    response: Response,
    store: StoreDep,
    settings: SettingsDep,
    caller: Submitter,
    draining: DrainingDep,
    idempotency_key: IdempotencyKey = None,
    wait: Wait = None,
    callback_url: CallbackUrl = None,
) -> JobOut:
    """Validate the problem, persist it and queue it for a worker.

    Answers 202 with the queued job and `Location: /v1/jobs/{id}`; with `wait` the request blocks until the
    job finishes (200 with the finished job) or the wait ends (202). Invalid problems are refused with 422
    listing every error with its field path; nothing invalid is ever queued.
    """
    job, created = await run_in_threadpool(
        operations.submit, store, settings, problem, idempotency_key, callback_url, caller
    )
    return await _accepted(store, settings, job, created, wait, response, draining)


async def _accepted(
    store: Store,
    settings: Settings,
    job: Job,
    created: bool,
    wait: float | None,
    response: Response,
    draining: Draining,
) -> JobOut:
    """The answer to a submission: the job (once finished, with ``wait``), ``Location``, 202 or 200."""
    if wait:
        job = await _wait_for(store, job.id, min(wait, settings.max_wait_s), draining)
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    if not created:
        response.headers["Idempotent-Replayed"] = "true"
    response.status_code = 200 if job.status in TERMINAL_STATUSES else 202
    return await run_in_threadpool(_job_out, store, job)


def _job_out(store: Store, job: Job) -> JobOut:
    """The job resource, with its webhook's delivery read when it has a callback URL."""
    if not job.callback_url:
        return JobOut.of(job)
    return JobOut.of(job, *store.webhook(job.id))


class Polls:
    """Whether a poller of a job's events (an event stream, a waiting submission) must read the database
    now, or may skip the read: nothing says an event was written since its last read found nothing new
    (:meth:`Store.event_signal`: the SQLite files unchanged, no PostgreSQL notification), and that read is
    less than :data:`service.jobs.store.IDLE_RECHECK_S` old. A stream polled with two queries four times a
    second, and a submission waiting with ``?wait=`` once every 10 ms in its first second, each whatever
    happened."""

    def __init__(self, store: Store) -> None:
        self._store = store
        self._remembered: Hashable | None = None
        """The signal just before the last read that found nothing new (None: nothing to trust)."""
        self._read_at = -math.inf
        self._signal: Hashable | None = None
        self._quiet = False

    async def due(self) -> bool:
        """Whether to read now; the signal is taken here, before the read."""
        # In the thread pool: on PostgreSQL the listener may have to open its connection, which can wait.
        self._signal = await run_in_threadpool(self._store.event_signal)
        self._quiet = self._signal is not None and self._signal == self._remembered
        return not self._quiet or time.monotonic() - self._read_at >= jobs_store.IDLE_RECHECK_S

    async def read(self, found: bool) -> None:
        """After a read: whether it ``found`` what the poller waits for (new events, the job's end)."""
        if found:
            if self._quiet:  # found on a recheck, though the signal had not changed: it missed a write
                await run_in_threadpool(self._store.event_signal_missed)  # it takes the listener's lock
            self._remembered = None
            return
        self._remembered, self._read_at = self._signal, time.monotonic()


async def _wait_for(store: Store, job_id: str, seconds: float, draining: Draining) -> Job:
    """The job once it finished, or as it is when ``seconds`` have passed or the server began to stop
    (``draining``: a wait held the stop for uvicorn's 5 s grace, and was then cut with the job unnamed)."""
    deadline = time.monotonic() + seconds
    started = time.monotonic()
    polls = Polls(store)
    await polls.due()
    job = await run_in_threadpool(store.get, job_id)
    await polls.read(job.status in TERMINAL_STATUSES)
    while job.status not in TERMINAL_STATUSES and not draining.is_set():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        # Every 10 ms for the first second (a trivial job finishes within it), then backing off to 0.5 s.
        delay = 0.01 if time.monotonic() - started < 1.0 else 0.5
        await draining.wait(min(delay, remaining))
        if await polls.due():
            job = await run_in_threadpool(store.get, job_id)
            await polls.read(job.status in TERMINAL_STATUSES)
    return job


@router.get(
    "/jobs",
    operation_id="list_jobs",
    summary="List jobs, newest first",
    response_model=JobPage,
    responses=error_responses(401, 403, 404, 422),
)
def list_jobs(
    store: StoreDep,
    caller: Reader,
    status: Annotated[list[JobStatus] | None, Query(description="Only jobs in these statuses.")] = None,
    parent: Annotated[
        str | None,
        Query(max_length=64, description="Only the replans of this job (its `links.replans`)."),
    ] = None,
    cursor: Annotated[str | None, Query(description="`next_cursor` of the previous page.")] = None,
    limit: Annotated[int, Query(ge=1, le=200, description="Jobs per page.")] = 50,
) -> JobPage:
    """The caller's tenant's jobs (every tenant's for an admin key), newest first, optionally filtered by
    status and by parent, one page at a time.

    With `parent`, a job the caller cannot see answers 404 exactly as an unknown id does."""
    tenant = caller.visible_tenant
    if parent is not None:
        store.get(parent, tenant)  # 404 for an unknown parent, or another tenant's
    rows, next_cursor = store.list_jobs(status or (), cursor, limit, tenant=tenant, parent=parent)
    hooks = store.webhooks([row.id for row in rows if row.callback_url])
    items = [JobOut.of(row, *hooks.get(row.id, (None, []))) for row in rows]
    return JobPage(items=items, next_cursor=next_cursor)


@router.get(
    "/jobs/{job_id}",
    operation_id="get_job",
    summary="Get a job's status and progress",
    response_model=JobOut,
    responses=error_responses(401, 403, 404, 422),
)
def get_job(job_id: JobId, store: StoreDep, caller: Reader) -> JobOut:
    """The job: status, progress (incumbent, bound, gap, elapsed), timestamps, attempts, error, webhook.

    Another tenant's job answers 404 exactly as an unknown id does."""
    return _job_out(store, store.get(job_id, caller.visible_tenant))


@router.get(
    "/jobs/{job_id}/plan",
    operation_id="get_plan",
    summary="Get a job's plan",
    response_model=Plan,
    responses=error_responses(401, 403, 404, 409, 422),
)
def get_plan(job_id: JobId, store: StoreDep, caller: Reader) -> Response:
    """The plan of docs/design.md §5: every agent's trajectory, satisfaction, assists and motion cost.

    409 while the job is queued or running, and for a job that ended without a plan. A job cancelled while
    running returns the best plan found before it stopped.
    """
    plan = store.plan_json(job_id, caller.visible_tenant)
    return Response(content=plan, media_type="application/json")


@router.get(
    "/jobs/{job_id}/plan.svg",
    operation_id="get_plan_svg",
    summary="Get a job's plan as a picture",
    response_class=Response,  # errors stay JSON (then problem+json) in the document; 200 is set below
    responses={
        200: {
            "description": "The plan drawn on the environment (issue 6), as a standalone SVG document.",
            "content": {SVG_MEDIA_TYPE: {"schema": {"type": "string"}}},
        },
        **error_responses(401, 403, 404, 409, 422),
    },
)
def get_plan_svg(job_id: JobId, store: StoreDep, settings: SettingsDep, caller: Reader) -> SvgResponse:
    """The plan as SVG, as `catplan render` draws it: labelled cells with a legend, every agent's path and
    the time steps it spent at each node, and the collaboration events marked and listed.

    409 (the same problem as `GET /v1/jobs/{job_id}/plan`) while the job has no plan.
    """
    svg = operations.plan_svg(store, settings, job_id, caller.visible_tenant)
    return SvgResponse(content=svg, headers={"Content-Security-Policy": SVG_CSP})


@router.get(
    "/jobs/{job_id}/events",
    operation_id="job_events",
    summary="Follow a job as Server-Sent Events",
    response_class=StreamingResponse,
    responses={
        200: {
            "description": (
                "An `text/event-stream`. Events: `status` (each status change), `progress` (new incumbents, "
                "at most about one per second) and a final `end`; each has an `id` (resume with "
                "`Last-Event-ID`) and JSON `data`. Comment lines keep idle connections open."
            ),
            "content": {"text/event-stream": {"schema": SSE_EVENT}},
        },
        **error_responses(401, 403, 404, 422),
    },
)
async def job_events(
    job_id: JobId,
    store: StoreDep,
    draining: DrainingDep,
    settings: SettingsDep,
    caller: Reader,
    last_event_id: Annotated[
        int | None,
        Header(
            alias="Last-Event-ID",
            ge=0,
            le=2**31 - 1,
            description=(
                "Resume after this event id (sent by EventSource). Leave it out to start at the first."
            ),
        ),
        # An optional header, typed without `null`: absent means "from the start", and generated SDKs then
        # leave it out instead of sending `Last-Event-ID: None` (issue 13).
        WithJsonSchema(LAST_EVENT_ID_SCHEMA),
    ] = None,
) -> StreamingResponse:
    """The job's history and live progress; the stream ends after the `end` event."""
    await run_in_threadpool(store.get, job_id, caller.visible_tenant)  # 404 before the stream starts
    stream = _events(
        store, job_id, last_event_id or 0, settings.sse_poll_s, settings.sse_keepalive_s, draining
    )
    return StreamingResponse(
        stream,
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


async def _events(
    store: Store,
    job_id: str,
    after: int,
    poll_s: float,
    keepalive_s: float,
    draining: Draining,
) -> AsyncIterator[str]:
    """Events of ``job_id`` numbered above ``after``, read from the database (written by any process).

    Once ``draining`` is set (the server is stopping) the stream ends with a comment saying so, before the
    job's end: a client resumes with ``Last-Event-ID`` from another server or after the restart, as after a
    dropped connection. Held open, a stream kept the stop waiting 5 s for it, and then uvicorn cancelled it
    with an error and a traceback in the log, before the workers were even told to stop.
    """
    yield "retry: 2000\n\n"
    last_sent = time.monotonic()
    polls = Polls(store)
    while True:
        if draining.is_set():
            yield ": the server is stopping: reconnect with Last-Event-ID\n\n"
            return
        if await polls.due():
            events = await run_in_threadpool(store.events_after, job_id, after)
            for event in events:
                after = event.seq
                yield f"id: {event.seq}\nevent: {event.type}\ndata: {event.data}\n\n"
                if event.type == "end":
                    return
            await polls.read(bool(events))
            if events:
                last_sent = time.monotonic()
                continue
            job = await run_in_threadpool(store.get, job_id)
            if job.status in TERMINAL_STATUSES and job.event_seq <= after:
                return  # resumed after the end: nothing more will come
        now = time.monotonic()
        if now - last_sent >= keepalive_s:
            yield ": keep-alive\n\n"
            last_sent = now
        await draining.wait(poll_s)


@router.delete(
    "/jobs/{job_id}",
    operation_id="cancel_job",
    summary="Cancel a job",
    response_model=JobOut,
    status_code=200,
    responses={
        202: {"model": JobOut, "description": "The job is running: its worker stops within 2 s."},
        **error_responses(401, 403, 404, 409, 422),
    },
)
def cancel_job(job_id: JobId, store: StoreDep, response: Response, caller: Submitter) -> JobOut:
    """Cancel: a queued job at once (200); a running one stops within 2 s keeping its best plan (202).

    Cancelling a cancelled job is a no-op (200); a job that succeeded or failed cannot be cancelled (409).
    """
    job = store.cancel(job_id, caller)
    if job.status in (JobStatus.SUCCEEDED, JobStatus.FAILED):
        raise ApiProblem(409, "job-finished", f"job {job_id} already {job.status}", job_id=job_id)
    response.status_code = 202 if job.status == JobStatus.RUNNING else 200
    return _job_out(store, job)


@router.post(
    "/jobs/{job_id}/replan",
    operation_id="replan_job",
    summary="Replan a job from what was observed",
    status_code=202,
    response_model=JobOut,
    dependencies=[Depends(require_json)],
    responses={
        200: {"model": JobOut, "description": "With `wait`: the replan finished within the wait."},
        **error_responses(400, 401, 403, 404, 409, 413, 415, 422, 429),
    },
)
async def replan_job(
    job_id: JobId,
    body: Annotated[
        ReplanRequest,
        Body(description="What was observed up to time `observation.time`, and optional solve options."),
    ],
    response: Response,
    store: StoreDep,
    settings: SettingsDep,
    caller: Submitter,
    draining: DrainingDep,
    idempotency_key: IdempotencyKey = None,
    wait: Wait = None,
    callback_url: CallbackUrl = None,
) -> JobOut:
    """A new job that replans this one (docs/design.md §6.11): the parent's problem with the executed
    prefix fixed (history, departures, arrivals, changed tasks), solved from the parent's plan.

    Answers as `POST /v1/jobs` does (202 with `Location`, `wait`, `Idempotency-Key`, `Callback-URL`, 429);
    the new job's `parent` names this one, and this job's `links.replans` lists it. 404 for an unknown job
    or another tenant's (the same body), 409 while this job has no plan, 422 with the field path
    (`observation.history.ground1[3]`, ...) for an observation that does not fit its problem and plan.
    """
    job, created = await run_in_threadpool(
        operations.replan,
        store,
        settings,
        job_id,
        body.observation,
        body.options,
        idempotency_key,
        callback_url,
        caller,
    )
    return await _accepted(store, settings, job, created, wait, response, draining)
