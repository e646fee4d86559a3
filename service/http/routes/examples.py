"""``/v1/examples``: the example problems shipped with catplan, ready to submit.

They are the ``.json`` files of the top-level ``examples/`` folder, shipped inside the package as
``planner/examples/`` (a symbolic link in the repository, copied into the wheel), documented API routes like
any other.
"""

from __future__ import annotations

from functools import cache
from importlib import resources
from importlib.resources.abc import Traversable
from typing import Annotated

from fastapi import APIRouter, Path, Response

from planner.problem import ProblemSpec, load_problem
from service.http.errors import ApiProblem
from service.http.routes import error_responses
from service.http.schemas import ExampleList, ExampleOut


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


router = APIRouter(prefix="/v1", tags=["examples"])

ExampleName = Annotated[
    str,
    Path(
        description="The example's name, as listed by `GET /v1/examples`.",
        max_length=128,
        pattern=r"^[A-Za-z0-9_.-]+$",
        examples=["case_study_3_agents"],
    ),
]


@router.get(
    "/examples",
    operation_id="list_examples",
    summary="List the example problems",
    response_model=ExampleList,
    responses=error_responses(401),
)
def list_examples() -> ExampleList:
    """The example problems shipped with catplan (the repository's `examples/`), each ready to submit."""
    return example_list()


@router.get(
    "/examples/{name}",
    operation_id="get_example",
    summary="Get an example problem",
    response_model=ProblemSpec,
    responses=error_responses(401, 404, 422),
)
def get_example(name: ExampleName) -> Response:
    """One example problem, exactly as its file: send it to `POST /v1/jobs` as it is."""
    text = example_texts().get(name)
    if text is None:
        raise ApiProblem(404, "not-found", f"no example named {name!r}; GET /v1/examples lists them")
    return Response(content=text, media_type="application/json")
