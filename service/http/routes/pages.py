"""The viewer page at ``/`` and its static files (issue 6): ``GET /`` and ``GET /static/{name}``.

People read a plan faster as a picture (the paper's Figure 4), so the API serves one page, written as plain
HTML, CSS and JavaScript in ``service/static/`` with no build step and nothing loaded from another host:
it lists recent jobs, submits a problem (pasted, or one of the shipped examples), follows a job's progress
over its Server-Sent Events and draws the finished plan with a time slider.

The router is left out of the OpenAPI document (the page is not API) and is not behind the bearer token
(the guard covers ``/v1`` only; the page asks for the token itself).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cache
from importlib import resources
from importlib.resources.abc import Traversable
from typing import Annotated

from fastapi import APIRouter, Path, Request, Response

from service.http.errors import ApiProblem
from service.http.responses import PAGE_CSP, STATIC_TYPES


@dataclass(frozen=True)
class StaticFile:
    """One file of ``service/static/`` held in memory, with the validator browsers revalidate against."""

    body: bytes
    media_type: str
    etag: str


def _static_dir() -> Traversable:
    return resources.files("service").joinpath("static")


@cache
def static_files() -> dict[str, StaticFile]:
    """Every servable file of ``service/static/`` by name (read once: the package does not change)."""
    found = {}
    for entry in _static_dir().iterdir():
        suffix = "." + entry.name.rsplit(".", 1)[-1] if "." in entry.name else ""
        if entry.is_file() and suffix in STATIC_TYPES:
            body = entry.read_bytes()
            etag = '"' + hashlib.sha256(body).hexdigest()[:32] + '"'
            found[entry.name] = StaticFile(body, STATIC_TYPES[suffix], etag)
    return found


def _serve(request: Request, name: str, headers: dict[str, str] | None = None) -> Response:
    file = static_files().get(name)
    if file is None:
        raise ApiProblem(404, "not-found", f"no static file {name!r}")
    # "no-cache" means "revalidate": a new release is picked up at once, an unchanged file costs a 304.
    common = {"ETag": file.etag, "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"}
    common.update(headers or {})
    if file.etag in (tag.strip() for tag in request.headers.get("if-none-match", "").split(",")):
        return Response(status_code=304, headers=common)
    return Response(content=file.body, media_type=file.media_type, headers=common)


router = APIRouter(include_in_schema=False)


@router.get("/")
def index(request: Request) -> Response:
    """The viewer page."""
    return _serve(request, "index.html", {"Content-Security-Policy": PAGE_CSP})


@router.get("/static/{name}")
def static(request: Request, name: Annotated[str, Path(max_length=128)]) -> Response:
    """A file of the page (script, style sheet, icon) or the case-study problem."""
    return _serve(request, name)
