"""The viewer page at ``/``, its static files, the example problems and the plan picture (issue 6).

People read a plan faster as a picture (the paper's Figure 4), so the API serves one page, written as plain
HTML, CSS and JavaScript in ``service/static/`` with no build step and nothing loaded from another host:
it lists recent jobs, submits a problem (pasted, or one of the shipped examples), follows a job's progress
over its Server-Sent Events and draws the finished plan with a time slider.

Two routers, both included by :func:`service.http.app.create_app`, and the function behind the picture:

- :data:`pages`: ``GET /`` and ``GET /static/{name}``, left out of the OpenAPI document (they are not API)
  and not behind the bearer token (the guard covers ``/v1`` only; the page asks for the token itself);
- :data:`examples`: ``GET /v1/examples`` and ``GET /v1/examples/{name}``, the problems of the top-level
  ``examples/`` folder (shipped as ``planner/examples/``), documented API routes like any other;
- :func:`plan_svg`, which ``GET /v1/jobs/{id}/plan.svg`` (in :mod:`service.http.routes.jobs`) calls: the job's
  stored problem and plan drawn by :func:`planner.render.render_svg`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cache
from importlib import resources
from importlib.resources.abc import Traversable
from typing import Annotated

from fastapi import APIRouter, Path, Request, Response
from pydantic import BaseModel, Field

from planner.plan import Plan
from planner.problem import ProblemSpec, load_problem
from planner.render import render_svg
from service.http.errors import ApiProblem
from service.http.routes import problems
from service.jobs.store import Store
from service.settings import Settings

SVG_MEDIA_TYPE = "image/svg+xml"

STATIC_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".json": "application/json",
    ".svg": SVG_MEDIA_TYPE,
}
"""Media type by file suffix, fixed here rather than guessed from the host's mime.types."""

PAGE_CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; "
    "connect-src 'self'; form-action 'none'; frame-ancestors 'none'; base-uri 'self'"
)
"""The page may load and talk to its own origin only: no CDN, no external fonts, no inline script."""

SVG_CSP = "default-src 'none'; style-src 'unsafe-inline'; frame-ancestors 'self'"
"""A plan picture opened on its own runs nothing (it has no script; this makes sure)."""


class SvgResponse(Response):
    """A response carrying an SVG document (``image/svg+xml``)."""

    media_type = SVG_MEDIA_TYPE


# -- the plan picture -------------------------------------------------------------------------------------


def plan_svg(store: Store, settings: Settings, job_id: str) -> str:
    """The job's plan drawn on its problem's environment, as SVG text.

    Raises :class:`service.jobs.store.JobNotFound` (404) or :class:`service.jobs.store.PlanNotAvailable`
    (409, the same problem as ``GET /v1/jobs/{id}/plan``). The problem is compiled again from the stored
    request with the server's limits, as the worker did.
    """
    plan = Plan.model_validate_json(store.plan_json(job_id))
    problem = load_problem(json.loads(store.get(job_id).request), settings.limits)
    return render_svg(problem, plan)


# -- static files and the page ----------------------------------------------------------------------------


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


pages = APIRouter(include_in_schema=False)


@pages.get("/")
def index(request: Request) -> Response:
    """The viewer page."""
    return _serve(request, "index.html", {"Content-Security-Policy": PAGE_CSP})


@pages.get("/static/{name}")
def static(request: Request, name: Annotated[str, Path(max_length=128)]) -> Response:
    """A file of the page (script, style sheet, icon) or the case-study problem."""
    return _serve(request, name)


# -- the example problems ---------------------------------------------------------------------------------


class ExampleOut(BaseModel):
    """One shipped example problem, summarised so a client can choose without downloading all of them."""

    name: str = Field(description="The example's name: its file name in `examples/` without `.json`.")
    agents: int = Field(description="Number of agents.")
    environment: str = Field(description="The environment in words, e.g. `5x5 grid` or `graph, 12 nodes`.")
    horizon: int = Field(description="The planning horizon T_p of its tasks.")
    collaboration: bool = Field(description="Whether CATs may hold through collaboration.")
    href: str = Field(description="Where to get the problem (`GET /v1/examples/{name}`).")


class ExampleList(BaseModel):
    """The shipped example problems, by name."""

    items: list[ExampleOut] = Field(description="Every example, sorted by name.")


def _examples_dir() -> Traversable:
    return resources.files("planner").joinpath("examples")


@cache
def example_texts() -> dict[str, str]:
    """Every example problem's JSON text by name (the ``.json`` files of ``planner/examples/``)."""
    found = {
        entry.name.removesuffix(".json"): entry.read_text("utf-8")
        for entry in _examples_dir().iterdir()
        if entry.is_file() and entry.name.endswith(".json")
    }
    return dict(sorted(found.items()))


@cache
def example_list() -> ExampleList:
    """The examples summarised (each is compiled once, so a broken example fails loudly here)."""
    items = []
    for name, text in example_texts().items():
        spec = ProblemSpec.model_validate_json(text)
        grid, graph = spec.environment.grid, spec.environment.graph
        if grid is not None:
            environment = f"{grid.rows}x{grid.cols} grid"
        else:
            environment = f"graph, {len(graph.nodes) if graph is not None else 0} nodes"
        items.append(
            ExampleOut(
                name=name,
                agents=len(spec.agents),
                environment=environment,
                horizon=load_problem(spec).horizon,
                collaboration=spec.options.collaboration,
                href=f"/v1/examples/{name}",
            )
        )
    return ExampleList(items=items)


examples = APIRouter(prefix="/v1", tags=["examples"])

ExampleName = Annotated[
    str,
    Path(
        description="The example's name, as listed by `GET /v1/examples`.",
        max_length=128,
        pattern=r"^[A-Za-z0-9_.-]+$",
        examples=["case_study_3_agents"],
    ),
]


@examples.get(
    "/examples",
    operation_id="list_examples",
    summary="List the example problems",
    response_model=ExampleList,
    responses=problems(401),
)
def list_examples() -> ExampleList:
    """The example problems shipped with catplan (the repository's `examples/`), each ready to submit."""
    return example_list()


@examples.get(
    "/examples/{name}",
    operation_id="get_example",
    summary="Get an example problem",
    response_model=ProblemSpec,
    responses=problems(401, 404, 422),
)
def get_example(name: ExampleName) -> Response:
    """One example problem, exactly as its file: send it to `POST /v1/jobs` as it is."""
    text = example_texts().get(name)
    if text is None:
        raise ApiProblem(404, "not-found", f"no example named {name!r}; GET /v1/examples lists them")
    return Response(content=text, media_type="application/json")
