"""The OpenAPI document: what the app serves at ``/openapi.json`` and what ``catplan openapi`` prints.

FastAPI generates it from the routes and schemas; this module fixes what generation cannot express: error
responses are ``application/problem+json`` (RFC 9457), not ``application/json``. The document depends on
no setting, so the committed ``openapi.json`` matches every server.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from service.http.errors import PROBLEM_MEDIA_TYPE


def _problem_media_types(document: dict[str, Any]) -> None:
    for operations in document.get("paths", {}).values():
        for operation in operations.values():
            for code, response in operation.get("responses", {}).items():
                content = response.get("content")
                if code[:1] not in ("4", "5") or not content:
                    continue
                if "application/json" in content:
                    content[PROBLEM_MEDIA_TYPE] = content.pop("application/json")
                elif "text/plain" in content:  # a plain-text route's errors (/metrics) are problems too
                    content[PROBLEM_MEDIA_TYPE] = content.pop("text/plain")


def install_openapi(app: FastAPI) -> None:
    """Make ``app.openapi()`` return the post-processed document (built once, then cached)."""

    def build() -> dict[str, Any]:
        if app.openapi_schema is None:
            document = get_openapi(
                title=app.title,
                version=app.version,
                openapi_version=app.openapi_version,
                description=app.description,
                routes=app.routes,
                tags=app.openapi_tags,
            )
            _problem_media_types(document)
            app.openapi_schema = document
        return app.openapi_schema

    app.openapi = build  # type: ignore[method-assign]  # FastAPI's documented way to customise the document
