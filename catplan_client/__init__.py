"""catplan's Python client: the REST API (docs/design.md §6.1) for fleet software, on httpx.

::

    from catplan_client import Client

    with Client("http://127.0.0.1:8000", token="...") as client:
        job = client.submit(problem, idempotency_key="mission-42")
        for event in client.events(job.id):        # typed Server-Sent Events, resumed after a drop
            print(event)
        plan = client.plan(job.id)                  # planner.plan.Plan
        later = client.replan(job.id, {"time": 3, "departed": ["ground2"]})  # a new job, parent job.id

Why a top-level package of its own, beside ``planner`` and ``service`` in the same distribution: fleet
software imports it without the server's runtime. It needs httpx, pydantic and the public models, and it
uses the very classes the server validates and serves (:mod:`service.http.schemas` for jobs, pages and
results, :class:`planner.plan.Plan`, :class:`planner.problem.ProblemSpec`, :class:`JobStatus`) rather
than copies that could drift. Those modules import no web framework, database or solver code (the one
table they mention is imported for type checking only); ``tests/client/test_imports.py`` checks that
importing this package loads none of FastAPI, Starlette, uvicorn, SQLAlchemy, SQLModel or OR-Tools.

Every non-2xx answer raises :class:`CatplanError` with the problem+json members (``status``, ``title``,
``detail``, ``type``, ``errors``...), and a 2xx answer the client cannot read (a proxy's page, a server of
another version) its subclass :class:`ResponseError`; a network failure raises :class:`httpx.TransportError`;
a job id that cannot be one (empty, ``.``, ``..``, or holding a ``/``) raises :class:`JobIdError`, and any
other argument no request can carry :class:`RequestError` (both ValueErrors), before any request.
"""

from __future__ import annotations

from catplan_client.client import DEFAULT_SERVER, AsyncClient, Client
from catplan_client.errors import CatplanError, JobIdError, RequestError, ResponseError
from catplan_client.sse import (
    EndEvent,
    JobEvent,
    OtherEvent,
    ProgressEvent,
    ServerSentEvent,
    SSEDecoder,
    StatusEvent,
)
from planner.plan import Plan
from planner.problem import ProblemSpec
from planner.replan import Observation
from service.http.schemas import EvaluationOut, IssueOut, JobOut, JobPage, ProgressOut, ValidationResult
from service.jobs.status import JobStatus

__all__ = [
    "DEFAULT_SERVER",
    "AsyncClient",
    "CatplanError",
    "Client",
    "EndEvent",
    "EvaluationOut",
    "IssueOut",
    "JobEvent",
    "JobIdError",
    "JobOut",
    "JobPage",
    "JobStatus",
    "Observation",
    "OtherEvent",
    "Plan",
    "ProblemSpec",
    "ProgressEvent",
    "ProgressOut",
    "RequestError",
    "ResponseError",
    "SSEDecoder",
    "ServerSentEvent",
    "StatusEvent",
    "ValidationResult",
]
