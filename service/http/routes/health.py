"""``/healthz``, ``/readyz`` and ``/metrics``: for orchestrators and Prometheus.

``/healthz`` and ``/readyz`` need no authentication; ``/metrics`` is guarded as ``CATPLAN_METRICS_ACCESS``
says (open, the metrics token, or an admin key; :class:`service.http.middleware.GuardMiddleware`).
"""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import PlainTextResponse

from service.http import metrics
from service.http.deps import HttpMetricsDep, SettingsDep, StoreDep, bearer_documented
from service.http.errors import ApiProblem
from service.http.routes import error_responses
from service.http.schemas import Health, Readiness
from service.jobs.db import ping

router = APIRouter(tags=["operations"])


def worker_window_s(heartbeat_s: float) -> float:
    """How recent a worker's heartbeat must be for it to count as alive."""
    return 3 * heartbeat_s + 1


@router.get("/healthz", operation_id="health", summary="Liveness", response_model=Health)
async def health() -> Health:
    """The API process is up (it checks nothing else, so it stays fast under load)."""
    return Health(status="ok")


@router.get(
    "/readyz",
    operation_id="readiness",
    summary="Readiness",
    response_model=Readiness,
    responses=error_responses(503),
)
def readiness(store: StoreDep, settings: SettingsDep) -> Readiness:
    """Ready when the database answers and (unless configured otherwise) a worker is alive."""
    if not ping(store.engine):
        raise ApiProblem(503, "not-ready", "the database does not answer")
    workers = store.live_workers(worker_window_s(settings.heartbeat_s))
    if workers == 0 and settings.ready_requires_workers:
        raise ApiProblem(503, "not-ready", "no worker has sent a heartbeat recently")
    return Readiness(status="ready", database=True, workers=workers, queue_depth=store.queue_depth())


@router.get(
    "/metrics",
    operation_id="metrics",
    summary="Prometheus metrics",
    response_class=PlainTextResponse,
    dependencies=[Depends(bearer_documented)],
    responses={
        200: {"content": {metrics.CONTENT_TYPE: {"schema": {"type": "string"}}}},
        **error_responses(401, 403),
    },
)
def prometheus_metrics(store: StoreDep, settings: SettingsDep, http: HttpMetricsDep) -> PlainTextResponse:
    """Jobs by status, queue depth, live workers, solve time, gap at finish and model size of finished jobs,
    webhook deliveries and attempts, HTTP request counts and latency.

    Who may read it is the server's `CATPLAN_METRICS_ACCESS`: `admin` (default: an admin key or
    CATPLAN_AUTH_TOKEN), `token` (CATPLAN_METRICS_TOKEN or an admin key) or `open`; a server without keys
    and token is open."""
    text = metrics.render(store, http, worker_window_s(settings.heartbeat_s))
    return PlainTextResponse(text, media_type=metrics.CONTENT_TYPE)
