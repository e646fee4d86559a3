"""Every error the API returns, as RFC 9457 problem details, mapped in this one module (docs/design.md §8.3).

Each kind of failure has a stable ``type`` URI (``https://catplan.dev/problems/<slug>``) that clients branch
on, a fixed ``title`` and a ``detail`` about this request. Planner errors (:class:`ProblemError`,
:class:`TrajectoryError`), store errors (:mod:`service.jobs.store`), FastAPI's request validation and
Starlette's routing errors are all translated here; anything else becomes a 500 whose body says nothing about
the code (the traceback goes to the log, never to the client).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy.exc import OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import BaseRoute, Match, Route

from planner.errors import Issue, ProblemError, TrajectoryError
from planner.problem import ProblemSpec, load_problem, validation_message
from service.http.schemas import EvaluateRequest, IssueOut, ProblemDetails
from service.jobs.store import (
    IdempotencyConflict,
    InvalidCursor,
    JobNotFound,
    KeyNotFound,
    PlanNotAvailable,
    QueueFull,
    StoreUnavailable,
    TenantQuotaFull,
)
from service.jobs.webhooks import WebhookRefused

log = logging.getLogger(__name__)

PROBLEM_MEDIA_TYPE = "application/problem+json"
REQUEST_ID_KEY = "catplan.request_id"
"""Where :class:`service.http.middleware.GuardMiddleware` leaves the request's id in the ASGI scope."""
PROBLEM_BASE = "https://catplan.dev/problems/"

TITLES: dict[str, str] = {
    "malformed-json": "The request body is not valid JSON",
    "validation-error": "The request is invalid",
    "trajectory-error": "The trajectories are invalid",
    "idempotency-conflict": "The Idempotency-Key was used with another request",
    "webhook-not-allowed": "The callback URL is not allowed",
    "not-found": "No such resource",
    "job-not-found": "No such job",
    "method-not-allowed": "Method not allowed",
    "plan-not-available": "The job has no plan",
    "job-finished": "The job has finished",
    "payload-too-large": "The request body is too large",
    "unsupported-media-type": "Unsupported media type",
    "unauthorized": "Authentication required",
    "forbidden": "The key's scope does not allow this",
    "key-not-found": "No such API key",
    "tenant-quota-full": "The tenant has too many queued and running jobs",
    "queue-full": "The job queue is full",
    "database-unavailable": "The database is unavailable",
    "not-ready": "The service is not ready",
    "internal-error": "Internal server error",
    "http-error": "HTTP error",
}
"""Every problem type the API uses, by slug, with its title."""

_SLUG_OF_STATUS = {
    400: "malformed-json",
    401: "unauthorized",
    403: "forbidden",
    404: "not-found",
    405: "method-not-allowed",
    413: "payload-too-large",
    415: "unsupported-media-type",
}


def problem_type(slug: str) -> str:
    """The ``type`` URI of a problem slug."""
    return PROBLEM_BASE + slug


class ApiProblem(Exception):
    """Raise from a route or dependency to answer with a problem of ``slug``."""

    def __init__(
        self,
        status: int,
        slug: str,
        detail: str,
        *,
        errors: Sequence[IssueOut] | None = None,
        headers: Mapping[str, str] | None = None,
        job_id: str | None = None,
    ) -> None:
        assert slug in TITLES, slug
        self.status = status
        self.slug = slug
        self.detail = detail
        self.errors = list(errors) if errors is not None else None
        self.headers = dict(headers or {})
        self.job_id = job_id
        super().__init__(detail)


def problem_body(
    status: int,
    slug: str,
    detail: str,
    *,
    instance: str | None = None,
    errors: Sequence[IssueOut] | None = None,
    job_id: str | None = None,
    request_id: str | None = None,
) -> dict[str, Any]:
    """The JSON body of a problem (the shape of :class:`service.http.schemas.ProblemDetails`)."""
    body = ProblemDetails(
        type=problem_type(slug),
        title=TITLES[slug],
        status=status,
        detail=detail,
        instance=instance,
        errors=list(errors) if errors is not None else None,
        job_id=job_id,
        request_id=request_id,
    )
    return body.model_dump(mode="json", exclude_none=True)


def problem_response(
    request: Request | None,
    status: int,
    slug: str,
    detail: str,
    *,
    errors: Sequence[IssueOut] | None = None,
    headers: Mapping[str, str] | None = None,
    job_id: str | None = None,
) -> JSONResponse:
    """A problem+json response for ``request``."""
    instance = request.url.path if request is not None else None
    request_id = request.scope.get(REQUEST_ID_KEY) if request is not None else None
    body = problem_body(
        status, slug, detail, instance=instance, errors=errors, job_id=job_id, request_id=request_id
    )
    return JSONResponse(body, status_code=status, headers=dict(headers or {}), media_type=PROBLEM_MEDIA_TYPE)


def issues_out(issues: Sequence[Issue], prefix: str = "") -> list[IssueOut]:
    """Planner issues as public ones, their paths under ``prefix``."""
    return [IssueOut.of(issue, prefix) for issue in issues]


def _loc_path(loc: Sequence[int | str]) -> str:
    """A Pydantic error location as a field path in the planner's style: ``agents[0].start``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif _is_union_tag(part):
            continue  # Pydantic names the union member it tried (``str``, ``dict[str,any]``): not a field
        else:
            out += ("." if out else "") + part
    return out or "(root)"


def _is_union_tag(part: str) -> bool:
    return part in {"str", "int", "float", "bool", "list", "dict", "none"} or (
        "[" in part and part.split("[", 1)[0] in {"dict", "list", "tuple", "set"}
    )


def request_validation_issues(
    exc: RequestValidationError, body_model: type[BaseModel] | None = None
) -> tuple[bool, list[IssueOut]]:
    """Whether the body was malformed JSON, and FastAPI's validation errors as issues with field paths, in
    the planner's words (no library prefix; an unknown field of ``body_model`` names the field meant)."""
    malformed = False
    issues: list[IssueOut] = []
    for err in exc.errors():
        loc = list(err.get("loc", ()))
        kind = err.get("type", "")
        if kind == "json_invalid":
            malformed = True
            position = loc[1] if len(loc) > 1 and isinstance(loc[1], int) else None
            reason = (err.get("ctx") or {}).get("error", "invalid JSON")
            issues.append(IssueOut(path="(body)", message=f"JSON decode error: {reason}", position=position))
            continue
        where = loc[0] if loc else "body"
        rest = loc[1:] if where in ("body", "query", "path", "header") else loc
        path = _loc_path(rest)
        if where in ("query", "header", "path") and rest:
            path = f"{where}.{path}"
        model = body_model if where == "body" else None
        message = validation_message({**err, "loc": tuple(rest)}, model)
        issues.append(IssueOut(path=path, message=message))
    return malformed, issues


PROBLEM_AT: dict[type[BaseModel], tuple[str, ...]] = {ProblemSpec: (), EvaluateRequest: ("problem",)}
"""Body models holding a problem, and the keys to it: their problem's errors are all answered at once."""


def _member(body: object, keys: tuple[str, ...]) -> object:
    for key in keys:
        body = body.get(key) if isinstance(body, dict) else None
    return body


def body_model(request: Request) -> type[BaseModel] | None:
    """The model the body of the request's route is read into, if it is one."""
    field = getattr(request.scope.get("route"), "body_field", None)
    annotation = getattr(getattr(field, "field_info", None), "annotation", None)
    return annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None


def path_meant(request: Request) -> str | None:
    """The path a request that matched no route most likely meant: the same without a trailing slash,
    under ``/v1``, or both, where one of the app's routes answers it (for any method); None if none does."""
    path = request.url.path
    bare = path.rstrip("/") or "/"
    candidates = [bare] if path.startswith("/v1/") else [bare, "/v1" + bare]
    for candidate in dict.fromkeys(c for c in candidates if c != path):
        scope = {**request.scope, "path": candidate, "raw_path": candidate.encode()}
        for route in request.app.router.routes:
            if route.matches(scope)[0] is not Match.NONE:
                return candidate
    return None


def too_deep_response(request: Request) -> JSONResponse:
    """422 for a body nested deeper than Python's JSON decoder recurses (issue 7: deep input is a 4xx).

    The JSON is well-formed, so this is not ``malformed-json``; no valid problem nests anywhere near this
    deep (a formula may nest at most ``Limits.max_formula_depth`` levels). The planner checks formula depth
    before it walks a tree, so a :class:`RecursionError` while serving a request comes from input this deep.
    """
    message = "the JSON nests too deeply to be read (a few hundred levels at most)"
    issue = IssueOut(path="(body)", message=message)
    return problem_response(request, 422, "validation-error", message, errors=[issue])


STREAMING_PATHS = frozenset({"/v1/jobs/{job_id}/events"})
"""GET routes that answer with a stream (Server-Sent Events): no HEAD, which would hold the connection
open until the stream ends, for a body it then drops."""


@dataclass(frozen=True)
class RouteMethods:
    """A route's path (its template and the compiled pattern Starlette matches) and its methods."""

    pattern: re.Pattern[str]
    path: str
    methods: frozenset[str]

    @property
    def head(self) -> bool:
        """Whether HEAD is answered here as GET (:class:`service.http.middleware.HeadMiddleware`)."""
        return "GET" in self.methods and self.path not in STREAMING_PATHS


def route_table(routes: Iterable[BaseRoute]) -> tuple[RouteMethods, ...]:
    """The paths and methods of ``routes`` (the app's routers' own, read once when the app is made)."""
    return tuple(
        RouteMethods(route.path_regex, route.path, frozenset(route.methods))
        for route in routes
        if isinstance(route, Route) and route.methods
    )


def methods_at(table: Iterable[RouteMethods], path: str) -> list[str]:
    """The methods some route takes at ``path``, sorted, with HEAD where it is answered.

    Starlette's 405 names only the first route the path matched: ``/v1/jobs`` said ``Allow: POST`` although
    GET lists the jobs there, and ``/v1/jobs/{id}`` said GET although DELETE cancels.
    """
    found: set[str] = set()
    for route in table:
        if route.pattern.match(path):
            found |= route.methods | ({"HEAD"} if route.head else set())
    return sorted(found)


def install(app: FastAPI) -> None:
    """Register the handlers that turn every error into a problem+json response."""

    async def on_api_problem(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ApiProblem)
        return problem_response(
            request,
            exc.status,
            exc.slug,
            exc.detail,
            errors=exc.errors,
            headers=exc.headers,
            job_id=exc.job_id,
        )

    async def on_http(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, StarletteHTTPException)
        slug = _SLUG_OF_STATUS.get(exc.status_code, "http-error")
        detail = exc.detail if isinstance(exc.detail, str) else TITLES[slug]
        # FastAPI answers 400 for any failure to decode the body and keeps the reason as the cause.
        if exc.status_code == 400 and isinstance(exc.__cause__, RecursionError):
            return too_deep_response(request)
        if exc.status_code == 400 and isinstance(exc.__cause__, UnicodeDecodeError):
            detail = f"the body is not UTF-8 text: {exc.__cause__.reason} at byte {exc.__cause__.start}"
            issue = IssueOut(path="(body)", message=detail, position=exc.__cause__.start)
            return problem_response(request, 400, slug, detail, errors=[issue], headers=exc.headers)
        if exc.status_code == 404:
            detail = f"no resource at {request.url.path}"
            meant = path_meant(request)
            if meant is not None:
                detail += f": did you mean {meant}?"
        elif exc.status_code == 405:
            detail = f"{request.method} is not allowed on {request.url.path}"
            allowed = methods_at(request.app.state.route_methods, request.url.path)
            if allowed:
                return problem_response(request, 405, slug, detail, headers={"Allow": ", ".join(allowed)})
        return problem_response(request, exc.status_code, slug, detail, headers=exc.headers)

    async def on_request_validation(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        model = body_model(request)
        malformed, issues = request_validation_issues(exc, model)
        if malformed:
            return problem_response(request, 400, "malformed-json", issues[0].message, errors=issues)
        at = PROBLEM_AT.get(model) if model is not None else None
        problem = _member(exc.body, at) if at is not None else None
        if at is not None and isinstance(problem, dict):
            # A problem is answered as `POST /v1/validate` answers: every error at once (a missing field
            # does not hide a bad formula or an unknown node), in the planner's words; so is the problem in
            # an evaluate request (its first pydantic error alone was answered, "M": true hiding a bad start).
            inside = ("body", *at)
            others = [
                i
                for e, i in zip(exc.errors(), issues, strict=True)
                if tuple(e.get("loc", ()))[: len(inside)] != inside
            ]
            try:
                await run_in_threadpool(load_problem, problem, request.app.state.settings.limits)
            except ProblemError as error:
                issues = others + issues_out(error.issues, ".".join(at))  # `(root)` becomes `problem`
        count = len(issues)
        detail = f"{count} validation error{'s' if count != 1 else ''}: " + "; ".join(
            f"{i.path}: {i.message}" for i in issues[:3]
        )
        return problem_response(request, 422, "validation-error", detail, errors=issues)

    async def on_problem_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ProblemError)
        issues = issues_out(exc.issues)
        return problem_response(request, 422, "validation-error", _summary(issues), errors=issues)

    async def on_trajectory_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, TrajectoryError)
        issue = IssueOut(path=exc.path or "trajectories", message=exc.message)
        return problem_response(request, 422, "trajectory-error", str(exc), errors=[issue])

    async def on_not_found(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, JobNotFound)
        return problem_response(request, 404, "job-not-found", str(exc), job_id=exc.job_id)

    async def on_idempotency(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, IdempotencyConflict)
        issue = IssueOut(path="header.Idempotency-Key", message=str(exc))
        return problem_response(
            request, 422, "idempotency-conflict", str(exc), errors=[issue], job_id=exc.job_id
        )

    async def on_webhook_refused(request: Request, exc: Exception) -> JSONResponse:
        issue = IssueOut(path="header.Callback-URL", message=str(exc))
        return problem_response(request, 422, "webhook-not-allowed", str(exc), errors=[issue])

    async def on_queue_full(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, QueueFull)
        retry = str(request.app.state.settings.retry_after_s)
        return problem_response(request, 429, "queue-full", str(exc), headers={"Retry-After": retry})

    async def on_tenant_quota(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, TenantQuotaFull)
        retry = str(request.app.state.settings.retry_after_s)
        return problem_response(request, 429, "tenant-quota-full", str(exc), headers={"Retry-After": retry})

    async def on_key_not_found(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, KeyNotFound)
        return problem_response(request, 404, "key-not-found", str(exc))

    async def on_plan_missing(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, PlanNotAvailable)
        return problem_response(request, 409, "plan-not-available", str(exc), job_id=exc.job_id)

    async def on_cursor(request: Request, exc: Exception) -> JSONResponse:
        issue = IssueOut(path="query.cursor", message=str(exc))
        return problem_response(request, 422, "validation-error", str(exc), errors=[issue])

    async def on_database(request: Request, exc: Exception) -> JSONResponse:
        cause = exc.__cause__ if isinstance(exc, StoreUnavailable) and exc.__cause__ is not None else exc
        log.error("database error on %s %s: %s", request.method, request.url.path, cause.__class__.__name__)
        return problem_response(
            request,
            503,
            "database-unavailable",
            "the database did not answer; try again shortly",
            headers={"Retry-After": "1"},
        )

    async def on_recursion(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RecursionError)
        return too_deep_response(request)

    async def on_unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
        return problem_response(
            request, 500, "internal-error", "an internal error occurred; it has been logged"
        )

    app.add_exception_handler(ApiProblem, on_api_problem)
    app.add_exception_handler(StarletteHTTPException, on_http)
    app.add_exception_handler(RequestValidationError, on_request_validation)
    app.add_exception_handler(ProblemError, on_problem_error)
    app.add_exception_handler(TrajectoryError, on_trajectory_error)
    app.add_exception_handler(JobNotFound, on_not_found)
    app.add_exception_handler(IdempotencyConflict, on_idempotency)
    app.add_exception_handler(WebhookRefused, on_webhook_refused)
    app.add_exception_handler(QueueFull, on_queue_full)
    app.add_exception_handler(PlanNotAvailable, on_plan_missing)
    app.add_exception_handler(TenantQuotaFull, on_tenant_quota)
    app.add_exception_handler(KeyNotFound, on_key_not_found)
    app.add_exception_handler(InvalidCursor, on_cursor)
    app.add_exception_handler(StoreUnavailable, on_database)
    app.add_exception_handler(OperationalError, on_database)  # outside the store: readiness, the lifespan
    app.add_exception_handler(PoolTimeoutError, on_database)
    app.add_exception_handler(RecursionError, on_recursion)
    app.add_exception_handler(Exception, on_unexpected)


def _summary(issues: Sequence[IssueOut]) -> str:
    count = len(issues)
    head = f"{count} problem error{'s' if count != 1 else ''}"
    return (
        head + ": " + "; ".join(f"{i.path}: {i.message}" for i in issues[:3]) + ("; ..." if count > 3 else "")
    )
