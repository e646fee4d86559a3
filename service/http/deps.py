"""Typed dependencies of the routes (docs/design.md §8.7): the settings and the store, overridable in tests.

The app builds one :class:`Settings` and, at start-up, one :class:`Store`; routes receive them through these
aliases instead of reaching for globals, so a test can swap either with ``app.dependency_overrides``.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.http.errors import ApiProblem
from service.http.metrics import HttpMetrics
from service.jobs.store import Store
from service.settings import Settings


async def get_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


async def get_store(request: Request) -> Store:
    """The job store opened at start-up."""
    store: Store = request.app.state.store
    return store


async def get_http_metrics(request: Request) -> HttpMetrics:
    """This process's HTTP metrics."""
    metrics: HttpMetrics = request.app.state.http_metrics
    return metrics


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
HttpMetricsDep = Annotated[HttpMetrics, Depends(get_http_metrics)]

bearer = HTTPBearer(
    auto_error=False,
    description="Required only when the server sets CATPLAN_AUTH_TOKEN (checked before the body is read).",
)


async def bearer_documented(
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> None:
    """Declares the bearer scheme in the OpenAPI document; :class:`GuardMiddleware` enforces it."""
    _ = credentials


async def require_json(request: Request) -> None:
    """Refuse a body that is not JSON with 415 (a missing Content-Type is read as JSON)."""
    content_type = request.headers.get("content-type")
    if content_type is None:
        return
    media = content_type.split(";", 1)[0].strip().lower()
    if media == "application/json" or (media.startswith("application/") and media.endswith("+json")):
        return
    raise ApiProblem(
        415,
        "unsupported-media-type",
        f"send the body as `Content-Type: application/json`, not {media or 'an empty media type'!r}",
    )
