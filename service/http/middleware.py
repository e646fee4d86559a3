"""ASGI middleware that guards every request before any route or body parser sees it.

:class:`GuardMiddleware`, in order:

1. gives the request an id (a sane ``X-Request-ID`` from the client, else a new one) and echoes it back;
2. authenticates ``/v1`` requests (:func:`service.http.deps.authenticate`: the bearer token, an API key read
   from the database, or an open service) and refuses them with 401 before any body is read; the
   principal goes into the request's state. ``/metrics`` is guarded as ``CATPLAN_METRICS_ACCESS`` says;
3. refuses a body over ``max_body_bytes`` with 413 *before parsing*: first by its ``Content-Length``, then by
   counting the bytes actually streamed (a chunked body has no length), buffering at most the limit.

:class:`MetricsMiddleware` counts requests and their latency by route template for ``/metrics``.

Request ids in the log (issue 7, security): :class:`RequestContextMiddleware` wraps the whole app so that
every record logged while a request is handled, in the event loop or in a worker thread, ends with
``[request <id>]``: :func:`install_request_ids`, which :func:`service.http.app.create_app` calls, makes
the process's log records do so, whatever handlers are configured before or after. With
``CATPLAN_ACCESS_LOG=true`` it also logs one line per request: method, path, status and duration, never
headers, query strings or bodies, so neither the bearer token nor a submitted problem reaches the log.

Both are plain ASGI classes rather than ``BaseHTTPMiddleware``: cheaper per request, and they can answer
without touching the application.
"""

from __future__ import annotations

import contextvars
import json
import logging
import re
import time
import uuid
from collections.abc import Callable, MutableMapping
from typing import Any

from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.http.deps import PRINCIPAL_KEY, KeyGate, authenticate, bearer_token
from service.http.errors import (
    PROBLEM_MEDIA_TYPE,
    REQUEST_ID_KEY,
    RouteMethods,
    problem_body,
)
from service.http.metrics import HttpMetrics
from service.jobs.keys import DEFAULT_TENANT, Principal, secret_matches
from service.jobs.keys import Scope as KeyScope
from service.jobs.store import StoreUnavailable
from service.settings import Settings

log = logging.getLogger(__name__)
access_log = logging.getLogger("service.access")

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")


async def _send_problem(
    scope: Scope, send: Send, status: int, slug: str, detail: str, headers: dict[str, str] | None = None
) -> None:
    body = json.dumps(
        problem_body(status, slug, detail, instance=scope.get("path"), request_id=scope.get(REQUEST_ID_KEY))
    ).encode()
    raw_headers = [
        (b"content-type", PROBLEM_MEDIA_TYPE.encode()),
        (b"content-length", str(len(body)).encode()),
    ]
    if scope.get(REQUEST_ID_KEY):
        raw_headers.append((b"x-request-id", str(scope[REQUEST_ID_KEY]).encode()))
    for name, value in (headers or {}).items():
        raw_headers.append((name.lower().encode(), value.encode()))
    # A refused body is left unread: tell the client the connection will not be reused for it.
    if status in (401, 413):
        raw_headers.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": status, "headers": raw_headers})
    await send({"type": "http.response.body", "body": body})


class GuardMiddleware:
    """Request ids, authentication and the body size limit (see module docstring)."""

    def __init__(self, app: ASGIApp, *, settings: Settings) -> None:
        self.app = app
        self.settings = settings
        self.max_body_bytes = settings.max_body_bytes
        self.gate = KeyGate()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        given = headers.get("x-request-id", "")
        request_id = given if _REQUEST_ID.match(given) else uuid.uuid4().hex
        scope[REQUEST_ID_KEY] = request_id

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), (b"x-request-id", request_id.encode())]
            await send(message)

        path = scope["path"]
        if path.startswith("/v1") or path == "/metrics":
            try:
                principal = await self._principal(scope, headers)
            except StoreUnavailable:
                await _send_problem(
                    scope,
                    send,
                    503,
                    "database-unavailable",
                    "the database did not answer; try again shortly",
                    {"Retry-After": "1"},
                )
                return
            if principal is None:
                await _send_problem(
                    scope,
                    send,
                    401,
                    "unauthorized",
                    "this server requires `Authorization: Bearer <key>` with a valid API key or token",
                    {"WWW-Authenticate": 'Bearer realm="catplan"'},
                )
                return
            if path == "/metrics" and not principal.is_admin:
                await _send_problem(
                    scope, send, 403, "forbidden", "/metrics needs an admin key or the metrics token"
                )
                return
            scope.setdefault("state", {})[PRINCIPAL_KEY] = principal

        length_text = headers.get("content-length")
        if length_text is not None:
            try:
                length = int(length_text)
            except ValueError:
                await _send_problem(scope, send, 400, "malformed-json", "Content-Length is not a number")
                return
            if length > self.max_body_bytes:
                await self._too_large(scope, send, f"a body of {length} bytes")
                return
        if scope["method"] in ("GET", "HEAD", "OPTIONS") and length_text is None:
            await self.app(scope, receive, send_with_id)
            return

        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                await self._too_large(scope, send, "the streamed body")
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send_with_id)

    async def _principal(self, scope: Scope, headers: dict[str, str]) -> Principal | None:
        """The caller; for ``/metrics`` an admin stands for whoever CATPLAN_METRICS_ACCESS lets in."""
        authorization = headers.get("authorization")
        if scope["path"] == "/metrics":
            access = self.settings.metrics_access
            token = bearer_token(authorization)
            metrics_token = self.settings.metrics_token
            if access == "open" or (
                access == "token"
                and metrics_token
                and token is not None
                and secret_matches(token, metrics_token)
            ):
                return _METRICS_READER
        app = scope.get("app")
        store = getattr(getattr(app, "state", None), "store", None)
        return await run_in_threadpool(authenticate, store, self.settings, self.gate, authorization)

    async def _too_large(self, scope: Scope, send: Send, what: str) -> None:
        await _send_problem(
            scope, send, 413, "payload-too-large", f"{what} exceeds the limit of {self.max_body_bytes} bytes"
        )


_METRICS_READER = Principal(name="(metrics)", tenant=DEFAULT_TENANT, scope=KeyScope.ADMIN)
"""Who reads an open /metrics, or one read with the metrics token (it reaches nothing but /metrics)."""


class HeadMiddleware:
    """HEAD answered as GET would be, without the body (RFC 9110 §9.3.2): FastAPI routes take only the
    methods they declare, so ``HEAD /healthz`` (a load balancer's probe) answered 405.

    The route sees GET in a copy of the scope; the server still sees HEAD in its own and sends no body, as
    it does for Starlette's own routes. Not for the streaming routes (:data:`STREAMING_PATHS`): their 405
    then names the methods they take. The routes are the app's ``route_methods`` table.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] == "HEAD":
            table: tuple[RouteMethods, ...] = scope["app"].state.route_methods
            if any(route.head and route.pattern.match(scope["path"]) for route in table):
                scope = {**scope, "method": "GET"}
        await self.app(scope, receive, send)


class MetricsMiddleware:
    """Records each HTTP request's method, route template, status and latency in :class:`HttpMetrics`."""

    def __init__(self, app: ASGIApp, *, metrics: HttpMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        recorder = StatusRecorder(send, default=500)
        try:
            await self.app(scope, receive, recorder)
        finally:
            route: Any = scope.get("route")
            template = getattr(route, "path", None) or "(unmatched)"
            self.metrics.observe(scope["method"], template, recorder.status, time.perf_counter() - started)


class StatusRecorder:
    """Wraps an ASGI ``send`` and remembers the response status it passes on (``default`` until one is)."""

    def __init__(self, send: Send, *, default: int) -> None:
        self._send = send
        self.status = default

    async def __call__(self, message: Message) -> None:
        if message["type"] == "http.response.start":
            self.status = int(message["status"])
        await self._send(message)


def _headers(scope: Scope) -> dict[str, str]:
    return {
        name.decode("latin-1").lower(): value.decode("latin-1") for name, value in scope.get("headers", [])
    }


_current_scope: contextvars.ContextVar[MutableMapping[str, Any] | None] = contextvars.ContextVar(
    "catplan_request_scope", default=None
)


def current_request_id() -> str | None:
    """The id of the request being handled in this context, if any."""
    scope = _current_scope.get()
    if scope is None:
        return None
    value = scope.get(REQUEST_ID_KEY)
    return str(value) if value else None


class RequestIdRecordFactory:
    """A log record factory that appends ``[request <id>]`` to records made while a request is handled.

    Installed once for the process by :func:`install_request_ids`, it wraps the factory that was there
    before, so it tags what every handler sees (the server's stderr handler, a test's capture) whichever
    was configured first.
    """

    def __init__(self, wrapped: Callable[..., logging.LogRecord]) -> None:
        self.wrapped = wrapped

    def __call__(self, *args: Any, **kwargs: Any) -> logging.LogRecord:
        record = self.wrapped(*args, **kwargs)
        request_id = current_request_id()
        if request_id is not None:
            record.msg = f"{record.getMessage()} [request {request_id}]"
            record.args = None
        return record


class RequestContextMiddleware:
    """Makes the request's scope the logging context and (with ``access``) logs one line per request.

    :func:`service.http.app.create_app` wraps its whole middleware stack in it, FastAPI's error handler
    included, so records logged by any handler carry the request id and the access line has the final status.
    """

    def __init__(self, app: ASGIApp, *, access: bool) -> None:
        self.app = app
        self.access = access

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        token = _current_scope.set(scope)
        started = time.perf_counter()
        recorder = StatusRecorder(send, default=0)
        try:
            await self.app(scope, receive, recorder)
        finally:
            if self.access:
                access_log.info(
                    "%s %s %s %.1f ms",
                    scope.get("method", "?"),
                    scope.get("path", "?"),
                    recorder.status or "-",
                    (time.perf_counter() - started) * 1000,
                )
            _current_scope.reset(token)


def install_request_ids() -> None:
    """Make every log record of this process carry the id of the request it was logged for (idempotent)."""
    current = logging.getLogRecordFactory()
    if not isinstance(current, RequestIdRecordFactory):
        logging.setLogRecordFactory(RequestIdRecordFactory(current))
