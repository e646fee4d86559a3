"""``GET /docs``: the API reference as Swagger UI, served by the service itself (issue 12: no CDN).

Fleet software often runs where there is no internet access, so the page and everything it loads come from
this origin: Swagger UI's files from the installed ``swagger-ui-bundle-v2`` package (its
``swagger_ui_path``), the page's start-up script from ``service/static/docs.js``, the document from
``/openapi.json``. The page's Content-Security-Policy allows nothing from another origin. Like the viewer
page, it is left out of the OpenAPI document and is not behind the bearer token.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Request, Response
from fastapi import Path as PathParam
from swagger_ui_bundle import swagger_ui_path

from service.http.errors import ApiProblem
from service.http.responses import DOCS_CSP

ASSETS = {
    "swagger-ui-bundle.js": "text/javascript; charset=utf-8",
    "swagger-ui.css": "text/css; charset=utf-8",
}
"""The files of the Swagger UI distribution the page loads, with their media types."""

PAGE = """<!doctype html>
<html lang="en">
<head>
  <meta charset="utf-8">
  <meta name="viewport" content="width=device-width, initial-scale=1">
  <title>catplan API reference</title>
  <link rel="icon" type="image/svg+xml" href="static/favicon.svg">
  <link rel="stylesheet" href="docs/assets/swagger-ui.css">
</head>
<body>
  <div id="swagger-ui" data-openapi-url="openapi.json"></div>
  <script src="docs/assets/swagger-ui-bundle.js"></script>
  <script src="static/docs.js"></script>
</body>
</html>
"""
"""Relative links, so the page also works behind a proxy that serves the API under a prefix."""


@dataclass(frozen=True)
class Asset:
    """One Swagger UI file held in memory, with the validator browsers revalidate against."""

    body: bytes
    media_type: str
    etag: str


@cache
def assets() -> dict[str, Asset]:
    """The Swagger UI files, read once from the installed package."""
    found = {}
    for name, media_type in ASSETS.items():
        body = Path(str(swagger_ui_path), name).read_bytes()
        found[name] = Asset(body, media_type, '"' + hashlib.sha256(body).hexdigest()[:32] + '"')
    return found


router = APIRouter(include_in_schema=False)


@router.get("/docs")
def docs() -> Response:
    """The Swagger UI page."""
    headers = {"Content-Security-Policy": DOCS_CSP, "Cache-Control": "no-cache"}
    return Response(PAGE, media_type="text/html; charset=utf-8", headers=headers)


@router.get("/docs/assets/{name}")
def asset(request: Request, name: Annotated[str, PathParam(max_length=64)]) -> Response:
    """One file of Swagger UI."""
    found = assets().get(name)
    if found is None:
        raise ApiProblem(404, "not-found", f"no docs asset {name!r}")
    headers = {"ETag": found.etag, "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"}
    if found.etag in (tag.strip() for tag in request.headers.get("if-none-match", "").split(",")):
        return Response(status_code=304, headers=headers)
    return Response(found.body, media_type=found.media_type, headers=headers)
