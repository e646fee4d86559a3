"""The viewer's server side (issue 6), in-process: the page and its files, the examples, the plan picture.

The app runs with its real lifespan (database opened and its schema created) inside an anyio portal and is
called through httpx's ASGI transport. No worker runs: a test that needs a finished job claims it, solves it
with the planner and records the plan through the store, as a worker does; so the 409 before the plan exists
is deterministic. The browser side of the page is tested in ``tests/browser/``.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from functools import partial
from html.parser import HTMLParser
from typing import Any

import httpx
import pytest
from anyio.from_thread import BlockingPortal, start_blocking_portal
from fastapi import FastAPI

from planner.plan import Plan
from planner.problem import load_problem
from planner.render import render_svg
from planner.solve import solve
from service.http.app import create_app, openapi_document
from service.http.errors import problem_type
from service.http.routes.pages import static_files
from service.jobs.store import Store
from service.settings import Settings
from tests.conftest import EXAMPLES, ROOT, fixture

SVG = "{http://www.w3.org/2000/svg}"
STATIC = ROOT / "service" / "static"
PAGE_ASSETS = ("index.html", "viewer.js", "viewer.css", "favicon.svg")


@dataclass
class Api:
    """An app with its lifespan entered, called synchronously through a portal."""

    app: FastAPI
    portal: BlockingPortal
    client: httpx.AsyncClient

    def request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        return self.portal.call(partial(self.client.request, method, path, **kwargs))

    def get(self, path: str, **kwargs: Any) -> httpx.Response:
        return self.request("GET", path, **kwargs)

    @property
    def store(self) -> Store:
        store: Store = self.app.state.store
        return store


def running(settings: Settings) -> Iterator[Api]:
    app = create_app(settings)
    with (
        start_blocking_portal() as portal,
        portal.wrap_async_context_manager(app.router.lifespan_context(app)),
    ):
        client = httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://catplan.test")
        try:
            yield Api(app, portal, client)
        finally:
            portal.call(client.aclose)


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    yield from running(Settings(data_dir=tmp_path_factory.mktemp("viewer")))


@pytest.fixture(scope="module")
def locked_api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    yield from running(Settings(data_dir=tmp_path_factory.mktemp("viewer-token"), auth_token="v1ewer"))


def problem_of(response: httpx.Response, status: int, slug: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    body: dict[str, Any] = response.json()
    assert body["type"] == problem_type(slug) and body["status"] == status
    return body


# -- the page and its files ------------------------------------------------------------------------------


class _References(HTMLParser):
    """Every src and href of an HTML document."""

    def __init__(self) -> None:
        super().__init__()
        self.found: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.found += [value for name, value in attrs if name in ("src", "href") and value]


def test_the_page_is_html_that_loads_only_its_own_files(api: Api) -> None:
    response = api.get("/")
    assert response.status_code == 200
    assert response.headers["content-type"] == "text/html; charset=utf-8"
    csp = response.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "connect-src 'self'" in csp and "default-src 'none'" in csp
    parser = _References()
    parser.feed(response.text)
    assert {"static/viewer.js", "static/viewer.css", "static/favicon.svg"} <= set(parser.found)
    for ref in parser.found:
        assert not re.match(r"^[a-z][a-z0-9+.-]*:|^//", ref), f"{ref} is not a relative reference"
        if ref.startswith("#"):
            continue
        assert api.get("/" + ref).status_code == 200, ref
    # Every form control has a label (the slider and the token field included).
    for control in re.findall(r"<(?:input|select|textarea)\b[^>]*>", response.text):
        control_id = re.search(r'id="([^"]+)"', control)
        assert control_id and f'for="{control_id.group(1)}"' in response.text, control


@pytest.mark.parametrize("name", [*PAGE_ASSETS, "case_study_3_agents_cat.json"])
def test_no_file_of_the_page_names_another_host(name: str) -> None:
    text = (STATIC / name).read_text("utf-8")
    # An SVG's xmlns is a name, not an address: nothing is fetched from it.
    text = re.sub(r'xmlns="http://www\.w3\.org/2000/svg"', "", text)
    assert re.findall(r"https?://", text) == []
    assert re.findall(r"""(?:src|href)=["']//|url\(\s*["']?(?:https?:)?//|@import""", text) == []


@pytest.mark.parametrize(
    ("path", "media_type"),
    [
        ("/static/index.html", "text/html; charset=utf-8"),
        ("/static/viewer.js", "text/javascript; charset=utf-8"),
        ("/static/viewer.css", "text/css; charset=utf-8"),
        ("/static/favicon.svg", "image/svg+xml"),
        ("/static/case_study_3_agents_cat.json", "application/json"),
    ],
)
def test_static_files_have_their_media_types(api: Api, path: str, media_type: str) -> None:
    response = api.get(path)
    assert response.status_code == 200
    assert response.headers["content-type"] == media_type
    assert response.headers["x-content-type-options"] == "nosniff"
    assert response.content == (STATIC / path.removeprefix("/static/")).read_bytes()
    # Browsers revalidate ("no-cache") and get a 304 while the file is unchanged.
    assert response.headers["cache-control"] == "no-cache"
    again = api.get(path, headers={"If-None-Match": response.headers["etag"]})
    assert again.status_code == 304 and again.content == b""
    assert api.get(path, headers={"If-None-Match": '"other"'}).status_code == 200


def test_every_file_of_the_static_folder_is_served() -> None:
    on_disk = {p.name for p in STATIC.iterdir() if p.is_file()}
    assert set(static_files()) == on_disk


@pytest.mark.parametrize(
    "path", ["/static/nope.js", "/static/..%2Fapp.py", "/static/%2E%2E%2Fstore.py", "/static/py.typed"]
)
def test_other_static_paths_are_404_problems(api: Api, path: str) -> None:
    problem_of(api.get(path), 404, "not-found")


def test_the_page_is_served_without_the_token_but_the_api_is_not(locked_api: Api) -> None:
    for path in ("/", "/static/viewer.js", "/static/viewer.css"):
        assert locked_api.get(path).status_code == 200, path
    problem_of(locked_api.get("/v1/examples"), 401, "unauthorized")
    listed = locked_api.get("/v1/examples", headers={"Authorization": "Bearer v1ewer"})
    assert listed.status_code == 200


def test_the_page_and_its_files_are_not_in_the_openapi_document() -> None:
    paths = openapi_document()["paths"]
    assert "/" not in paths
    assert not [p for p in paths if p.startswith("/static")]


# -- examples --------------------------------------------------------------------------------------------


def test_the_examples_list_every_problem_of_the_examples_folder(api: Api) -> None:
    response = api.get("/v1/examples")
    assert response.status_code == 200
    items = response.json()["items"]
    names = [item["name"] for item in items]
    assert names == sorted(names)
    files = {p.name for p in EXAMPLES.iterdir()}
    assert {f"{name}.json" for name in names} == {name for name in files if name.endswith(".json")}
    assert files - {f"{name}.json" for name in names} == {"README.md"}
    for item in items:
        data = json.loads((EXAMPLES / f"{item['name']}.json").read_text())
        grid, graph = data["environment"].get("grid"), data["environment"].get("graph")
        assert item["agents"] == len(data["agents"])
        if grid is not None:
            assert item["environment"] == f"{grid['rows']}x{grid['cols']} grid"
        else:  # examples/bridge_inspection.json
            assert item["environment"] == f"graph, {len(graph['nodes'])} nodes"
        assert item["horizon"] == load_problem(data).horizon
        assert item["collaboration"] == data.get("options", {}).get("collaboration", True)
        assert item["href"] == f"/v1/examples/{item['name']}"
        one = api.get(item["href"])
        assert one.status_code == 200 and one.headers["content-type"] == "application/json"
        assert one.text == (EXAMPLES / f"{item['name']}.json").read_text()


def test_an_unknown_example_is_a_404_problem_and_a_bad_name_a_422(api: Api) -> None:
    body = problem_of(api.get("/v1/examples/no_such_example"), 404, "not-found")
    assert "no_such_example" in body["detail"]
    bad = problem_of(api.get("/v1/examples/a%20b"), 422, "validation-error")
    assert bad["errors"][0]["path"] == "path.name"


def test_the_example_routes_are_documented() -> None:
    paths = openapi_document()["paths"]
    listing = paths["/v1/examples"]["get"]
    assert listing["operationId"] == "list_examples"
    schema = listing["responses"]["200"]["content"]["application/json"]["schema"]
    assert schema == {"$ref": "#/components/schemas/ExampleList"}
    one = paths["/v1/examples/{name}"]["get"]
    assert one["operationId"] == "get_example"
    assert one["responses"]["200"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/ProblemSpec"
    }
    assert "404" in one["responses"]


# -- the plan picture ------------------------------------------------------------------------------------


def finish_like_a_worker(api: Api, job_id: str) -> Plan:
    """Claim the queued job, solve it with the planner and record the plan, as a worker does."""
    claim = api.store.claim_next("viewer-test-worker", 60.0)
    assert claim is not None and claim.job_id == job_id
    problem = load_problem(json.loads(api.store.get(job_id).request))
    plan = solve(problem, problem.options.model_copy(update={"num_workers": 1}))
    assert api.store.finish(job_id, "viewer-test-worker", claim.attempt, plan) == "succeeded"
    return plan


def test_plan_svg_is_409_before_the_plan_and_the_picture_after(api: Api) -> None:
    case = fixture("case_study_3_agents_cat.json")
    created = api.request("POST", "/v1/jobs", json=case)
    assert created.status_code == 202
    job_id = created.json()["id"]

    before = problem_of(api.get(f"/v1/jobs/{job_id}/plan.svg"), 409, "plan-not-available")
    assert before["job_id"] == job_id and "queued" in before["detail"]
    assert before["type"] == api.get(f"/v1/jobs/{job_id}/plan").json()["type"]

    finish_like_a_worker(api, job_id)
    response = api.get(f"/v1/jobs/{job_id}/plan.svg")
    assert response.status_code == 200
    assert response.headers["content-type"] == "image/svg+xml"
    assert "default-src 'none'" in response.headers["content-security-policy"]
    root = ET.fromstring(response.text)
    assert root.tag == f"{SVG}svg"
    paths = [p.get("data-agent") for p in root.iter(f"{SVG}path") if p.get("class") == "trajectory"]
    assert paths == [agent["id"] for agent in case["agents"]]
    # It is the stored plan drawn on the stored problem, as `catplan render` draws them. The store keeps the
    # request as canonical JSON (keys sorted), so the labels come back, and are drawn, in name order.
    stored = Plan.model_validate(api.get(f"/v1/jobs/{job_id}/plan").json())
    canonical = json.loads(json.dumps(case, sort_keys=True))
    assert response.text == render_svg(load_problem(canonical), stored)


def test_plan_svg_of_a_job_that_failed_is_409(api: Api) -> None:
    created = api.request("POST", "/v1/jobs", json=fixture("case_study_3_agents_nocat.json"))
    job_id = created.json()["id"]
    claim = api.store.claim_next("viewer-test-worker", 60.0)
    assert claim is not None and claim.job_id == job_id
    assert api.store.fail(job_id, "viewer-test-worker", claim.attempt, "solver error: out of memory")
    body = problem_of(api.get(f"/v1/jobs/{job_id}/plan.svg"), 409, "plan-not-available")
    assert "out of memory" in body["detail"]


def test_plan_svg_of_an_unknown_job_is_404(api: Api) -> None:
    body = problem_of(api.get("/v1/jobs/no-such-job/plan.svg"), 404, "job-not-found")
    assert body["job_id"] == "no-such-job"


def test_plan_svg_is_documented_as_an_svg_with_problems() -> None:
    operation = openapi_document()["paths"]["/v1/jobs/{job_id}/plan.svg"]["get"]
    assert operation["operationId"] == "get_plan_svg"
    responses = operation["responses"]
    assert list(responses["200"]["content"]) == ["image/svg+xml"]
    for code in ("404", "409"):
        assert list(responses[code]["content"]) == ["application/problem+json"]
    assert operation["security"] == [{"HTTPBearer": []}]
