"""``catplan serve``: the API under uvicorn plus N supervised worker processes, in one command.

Before anything starts, :func:`service.migrations.prepare_database` checks the data directory, the
database connection and the schema revision (upgrading the embedded SQLite default, see
:mod:`service.settings`); a problem there raises :class:`service.db.StartupError`, which the CLI prints as
one line with exit code 1. Then the workers are spawned (not forked) by a :class:`Supervisor` whose restart
loop runs on a thread of this process, and uvicorn serves the app on the main thread (it owns SIGINT and
SIGTERM). When uvicorn stops, the workers get SIGTERM, release their jobs to the queue and exit; queued
jobs stay in the database for the next start.

Request ids in the log (issue 7, security): :class:`RequestLog` wraps the app so that every record logged
while a request is handled, in the event loop or in a worker thread, ends with ``[request <id>]`` (the id
:class:`service.middleware.GuardMiddleware` took from ``X-Request-ID`` or generated, and echoes). With
``CATPLAN_ACCESS_LOG=true`` it also logs one line per request: method, path, status and duration, never
headers, query strings or bodies, so neither the bearer token nor a submitted problem reaches the log.
"""

from __future__ import annotations

import contextvars
import logging
import signal
import time
from collections.abc import MutableMapping
from types import FrameType
from typing import Any

import uvicorn
from starlette.types import ASGIApp, Receive, Scope, Send

from service.app import create_app
from service.logs import configure_logging
from service.middleware import StatusRecorder
from service.migrations import prepare_database
from service.settings import Settings
from service.supervisor import Supervisor

log = logging.getLogger(__name__)
access_log = logging.getLogger("service.access")

REQUEST_ID_KEY = "catplan.request_id"
"""Where GuardMiddleware leaves the request's id in the ASGI scope."""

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


class RequestIdFilter(logging.Filter):
    """Appends ``[request <id>]`` to records logged while a request is handled."""

    def filter(self, record: logging.LogRecord) -> bool:
        request_id = current_request_id()
        if request_id is not None and not getattr(record, "catplan_request_tagged", False):
            record.msg = f"{record.getMessage()} [request {request_id}]"
            record.args = None
            record.catplan_request_tagged = True
        return True


class RequestLog:
    """ASGI wrapper: makes the request's scope the logging context and (optionally) logs its line."""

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
    """Tag records of every handler of the root logger with the current request id."""
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, RequestIdFilter) for f in handler.filters):
            handler.addFilter(RequestIdFilter())


def serve(host: str, port: int, workers: int, settings: Settings | None = None) -> None:
    """Run the API on ``host:port`` with ``workers`` worker processes (0: the API alone) until stopped.

    Raises :class:`service.db.StartupError` before serving if the database cannot be used.
    """
    if workers < 0:
        raise ValueError(f"workers must be >= 0, not {workers}")
    settings = settings or Settings()
    configure_logging(settings.log_level, "api")
    install_request_ids()
    prepare_database(settings)
    config = uvicorn.Config(
        RequestLog(create_app(settings), access=settings.access_log),
        host=host,
        port=port,
        log_config=None,
        log_level=settings.log_level,
        access_log=False,  # RequestLog writes the access line, with the request id and without the query
        timeout_graceful_shutdown=5,
        server_header=False,
    )
    server = uvicorn.Server(config)
    supervisor = Supervisor(settings, workers) if workers > 0 else None
    if supervisor is not None:
        supervisor.start_background()
    log.info("serving on http://%s:%d with %d worker process(es)", host, port, workers)
    # uvicorn re-raises the signal that stopped it once it has shut down, with the handler that was installed
    # before it started; these no-op handlers turn that into a normal return, so the workers get stopped.
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _note_signal)
    try:
        server.run()
    finally:
        if supervisor is not None:
            supervisor.stop(settings.shutdown_grace_s)


def _note_signal(signum: int, _frame: FrameType | None) -> None:
    log.info("got %s after the API stopped: stopping the workers", signal.Signals(signum).name)
