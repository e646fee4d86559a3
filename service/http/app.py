"""The FastAPI application: routes, error handlers, middleware and the store's lifetime.

:func:`create_app` builds the app from one :class:`Settings` without touching the database (so
``catplan openapi`` can call it anywhere); the database is opened, and its schema created, when the app
starts (its lifespan), and closed when it stops. Workers are not started here: :mod:`service.runtime.server`
runs them as separate processes beside uvicorn.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from fastapi import Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp

from service.http import errors as problems
from service.http.deps import bearer_documented
from service.http.draining import Draining
from service.http.metrics import HttpMetrics
from service.http.middleware import (
    GuardMiddleware,
    HeadMiddleware,
    MetricsMiddleware,
    RequestContextMiddleware,
    install_request_ids,
)
from service.http.openapi import install_openapi
from service.http.routes import docs, examples, health, jobs, keys, pages, tools
from service.jobs.db import make_engine
from service.jobs.migrations import ensure_schema
from service.jobs.store import Store
from service.settings import Settings

log = logging.getLogger(__name__)

DESCRIPTION = """\
Plans for heterogeneous robot teams whose tasks are Metric Temporal Logic formulas over
Capability-Augmenting Tasks (CATs), solved as one centralized optimisation.

Submit a problem with `POST /v1/jobs`; a worker solves it and the job's plan gives every agent's node at
every time step, which tasks are satisfied, how, and at what motion cost. Every error is
`application/problem+json` (RFC 9457) with a stable `type` URI.
"""

TAGS: list[dict[str, Any]] = [
    {"name": "jobs", "description": "Submit problems, follow jobs, read plans, cancel."},
    {"name": "tools", "description": "Validate a problem or score trajectories without queueing a job."},
    {"name": "examples", "description": "The example problems shipped with catplan, ready to submit."},
    {"name": "keys", "description": "API keys and the audit trail (admin keys only)."},
    {"name": "operations", "description": "Health, readiness and metrics."},
]


class _CatplanApp(FastAPI):
    """FastAPI whose whole stack, its error handler included, runs inside the request's logging context."""

    def build_middleware_stack(self) -> ASGIApp:
        settings: Settings = self.state.settings
        return RequestContextMiddleware(super().build_middleware_stack(), access=settings.access_log)


def api_version() -> str:
    """The installed catplan version (the API document's version)."""
    try:
        return version("catplan")
    except PackageNotFoundError:  # pragma: no cover - running from a tree that is not installed
        return "0.0.0"


def create_app(settings: Settings | None = None) -> FastAPI:
    """The catplan API for ``settings`` (read from the environment if not given)."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine = make_engine(settings)
        await run_in_threadpool(ensure_schema, engine, settings)
        app.state.store = Store(
            engine, max_attempts=settings.max_attempts, webhook_retry_for_s=settings.webhook_retry_for_s
        )
        log.info("catplan API ready on %s", engine.url.render_as_string(hide_password=True))
        log.info("%s", await run_in_threadpool(access_summary, app.state.store, settings))
        try:
            yield
        finally:
            engine.dispose()

    app = _CatplanApp(
        title="catplan",
        version=api_version(),
        description=DESCRIPTION,
        openapi_tags=TAGS,
        lifespan=lifespan,
        docs_url=None,  # /docs is service.http.routes.docs: Swagger UI from this host, not a CDN
        redoc_url=None,
        # No 307 to the path without the slash: `/v1/jobs/` gets a 404 problem that names `/v1/jobs`.
        redirect_slashes=False,
    )
    app.state.settings = settings
    app.state.http_metrics = HttpMetrics()
    # Set when the server is asked to stop (service.runtime.server): the event streams end at once, so the
    # stop does not wait out uvicorn's graceful timeout on them and then cancel them with an error.
    app.state.draining = Draining()
    install_request_ids()

    problems.install(app)
    guarded = [Depends(bearer_documented)]
    app.include_router(jobs.router, dependencies=guarded)
    app.include_router(tools.router, dependencies=guarded)
    app.include_router(examples.router, dependencies=guarded)
    app.include_router(keys.router, dependencies=guarded)
    app.include_router(health.router)
    app.include_router(docs.router)
    app.include_router(pages.router)  # the viewer page at / and its files: not API, not in the document
    # Every route's methods, for HEAD and for the Allow header of a 405 (service.http.errors.methods_at).
    routers = [jobs, tools, examples, keys, health, docs, pages]
    routes = [route for module in routers for route in module.router.routes]
    app.state.route_methods = problems.route_table([*routes, *app.router.routes])

    # Outermost last: metrics see every answer, CORS headers reach refusals, the guard runs before routing,
    # and HEAD is read as GET just before it.
    app.add_middleware(HeadMiddleware)
    app.add_middleware(GuardMiddleware, settings=settings)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Authorization", "Content-Type", "Idempotency-Key", "Last-Event-ID"],
            expose_headers=["Location", "Retry-After", "X-Request-ID"],
        )
    app.add_middleware(MetricsMiddleware, metrics=app.state.http_metrics)
    install_openapi(app)
    return app


def access_summary(store: Store, settings: Settings) -> str:
    """The start-up log line saying who may call the API (issue 16): keys, the token, or anyone."""
    keys = store.any_keys()
    if not keys and not settings.auth_token:
        return (
            "authentication: OFF, the API is open to anyone who can reach it (no API keys in the database "
            "and no CATPLAN_AUTH_TOKEN; create a key with `catplan keys create`)"
        )
    parts = (["API keys"] if keys else []) + (["CATPLAN_AUTH_TOKEN (admin)"] if settings.auth_token else [])
    metrics: str = settings.metrics_access
    if metrics == "token" and not settings.metrics_token:
        metrics = "token, but CATPLAN_METRICS_TOKEN is not set: admin keys only"
    return f"authentication: on ({' and '.join(parts)}); /metrics: {metrics}"


def openapi_document() -> dict[str, Any]:
    """The OpenAPI document of the catplan API (identical to what a running server serves)."""
    return create_app().openapi()
