"""A Python SDK generated from the committed ``openapi.json`` by openapi-python-client, run on a live server.

Why: the OpenAPI document is a contract for client authors (docs/design.md §6.1), and the test of a contract
is that a mainstream generator turns it into a working client with clean names. Here the generator must parse
every operation without a warning (``--fail-on-warning``), produce one module per operation id (the SDK's
method names), and the generated client alone, with its own models and no hand-written HTTP, must run the
paper's case study end to end and get the problem-details errors back typed.
"""

from __future__ import annotations

import importlib
import inspect
import json
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.conftest import EXPECTED, ROOT
from tests.service.conftest import ServerFactory, case_study

DOCUMENT = ROOT / "openapi.json"
GENERATOR = Path(sys.executable).parent / "openapi-python-client"
TOKEN = "sdk-test-token"
PROBLEM_TYPE = "https://catplan.dev/problems/"

# The generator's markers of a part of the document it skipped or could not type: "Unable to parse this
# part of your OpenAPI document" for an operation or schema, "Cannot parse response" for a media type it does
# not know, and the banner over any of them.
SKIP_MARKERS = ("Unable to parse", "Cannot parse", "Warning(s) encountered", "Error(s) encountered")

# Generator config. The SVG picture (`GET /v1/jobs/{job_id}/plan.svg`, `image/svg+xml`) is text, but the
# generator only knows JSON, `text/*` and octet-stream bodies and would drop its 200 response with a warning;
# mapping the media type to text/plain (its documented `content_type_overrides`) gives `str`, which is what
# an SDK user of this document would configure. No post-hooks: formatting the output with ruff is cosmetic
# and would make the test depend on PATH.
CONFIG = {"content_type_overrides": {"image/svg+xml": "text/plain"}, "post_hooks": []}


def operations() -> dict[str, str]:
    """Every operation id of the committed document -> its first tag (the generator's ``api`` subpackage)."""
    document = json.loads(DOCUMENT.read_text())
    return {
        op["operationId"]: op["tags"][0] if op.get("tags") else "default"
        for ops in document["paths"].values()
        for op in ops.values()
    }


@pytest.fixture(scope="module")
def sdk(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """The generated package, imported under a name of its own (typed ``Any``: mypy cannot see it)."""
    root = tmp_path_factory.mktemp("sdk")
    config = root / "config.json"
    config.write_text(json.dumps(CONFIG))
    name = f"catplan_sdk_{uuid.uuid4().hex[:8]}"
    result = subprocess.run(
        [
            str(GENERATOR),
            "generate",
            "--path",
            str(DOCUMENT),
            "--output-path",
            str(root / name),
            "--meta",
            "none",
            "--config",
            str(config),
            "--fail-on-warning",
        ],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=120,
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, f"openapi-python-client failed:\n{output}"
    skipped = [marker for marker in SKIP_MARKERS if marker in output]
    assert not skipped, f"the generator skipped parts of openapi.json:\n{output}"
    sys.path.insert(0, str(root))
    try:
        yield importlib.import_module(name)
    finally:
        sys.path.remove(str(root))
        for module in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
            del sys.modules[module]


def endpoint(sdk: Any, operation_id: str) -> Any:
    """The generated module of one operation: ``<package>.api.<tag>.<operation_id>``."""
    return importlib.import_module(f"{sdk.__name__}.api.{operations()[operation_id]}.{operation_id}")


def test_every_operation_becomes_a_module_named_after_its_id(sdk: Any) -> None:
    api_dir = Path(sdk.__file__).parent / "api"
    generated = {
        (path.parent.name, path.stem) for path in api_dir.glob("*/*.py") if path.name != "__init__.py"
    }
    # One module per operation, named exactly after the operation id, under its tag: nothing dropped,
    # nothing renamed (e.g. no `create_job_v1_jobs_post` as FastAPI's default ids would give).
    assert generated == {(tag, op) for op, tag in operations().items()}
    for op in operations():
        module = endpoint(sdk, op)
        assert callable(module.sync_detailed) and callable(module.asyncio_detailed), op
    for op in ("create_job", "get_job", "get_plan", "list_jobs", "cancel_job"):
        assert operations()[op] == "jobs"
    for op in ("validate_problem", "evaluate_plan"):
        assert operations()[op] == "tools"
    # The document's named schemas become importable models.
    for model in ("ProblemSpec", "JobOut", "JobPage", "Plan", "ProblemDetails", "ValidationResult"):
        assert isinstance(getattr(sdk.models, model), type), model


def assert_problem(sdk: Any, response: Any, status: int, slug: str) -> Any:
    """The response is ``status`` with its problem-details body parsed into the generated model."""
    assert response.status_code == status, response.content
    problem = response.parsed
    assert isinstance(problem, sdk.models.ProblemDetails), response.content
    assert problem.status == status and problem.type_ == PROBLEM_TYPE + slug
    assert problem.title and problem.detail
    return problem


def test_generated_client_runs_the_case_study(sdk: Any, server_factory: ServerFactory) -> None:
    server = server_factory(workers=1, token=TOKEN)
    models = sdk.models
    create_job = endpoint(sdk, "create_job")
    get_job = endpoint(sdk, "get_job")
    get_plan = endpoint(sdk, "get_plan")
    list_jobs = endpoint(sdk, "list_jobs")
    cancel_job = endpoint(sdk, "cancel_job")
    validate_problem = endpoint(sdk, "validate_problem")
    evaluate_plan = endpoint(sdk, "evaluate_plan")
    problem = models.ProblemSpec.from_dict(case_study(3))

    # Without the token: 401, as typed problem details (the plain `Client` has no credentials).
    with sdk.Client(base_url=server.url, timeout=httpx.Timeout(30.0)) as anonymous:
        assert_problem(sdk, create_job.sync_detailed(client=anonymous, body=problem), 401, "unauthorized")

    with sdk.AuthenticatedClient(base_url=server.url, token=TOKEN, timeout=httpx.Timeout(30.0)) as client:
        submitted = create_job.sync_detailed(client=client, body=problem)
        assert submitted.status_code == 202, submitted.content
        job = submitted.parsed
        assert isinstance(job, models.JobOut)
        assert submitted.headers["location"] == f"/v1/jobs/{job.id}"
        # One named enum per status (components JobStatus and PlanStatus), shared by every operation.
        assert job.status in (models.JobStatus.QUEUED, models.JobStatus.RUNNING)

        deadline = time.monotonic() + 45
        while job.status not in (
            models.JobStatus.SUCCEEDED,
            models.JobStatus.FAILED,
            models.JobStatus.CANCELLED,
        ):
            assert time.monotonic() < deadline, f"job still {job.status} after 45 s:\n{server.log_tail()}"
            time.sleep(0.1)
            polled = get_job.sync_detailed(job.id, client=client)
            assert polled.status_code == 200, polled.content
            job = polled.parsed
            assert isinstance(job, models.JobOut)
        assert job.status == models.JobStatus.SUCCEEDED, job.error
        assert job.plan_status == models.PlanStatus.OPTIMAL

        expected = EXPECTED["case_study_3_agents_cat.json"]
        fetched = get_plan.sync_detailed(job.id, client=client)
        assert fetched.status_code == 200, fetched.content
        plan = fetched.parsed
        assert isinstance(plan, models.Plan)
        assert plan.status == models.PlanStatus.OPTIMAL
        assert plan.objective == job.objective == expected["objective"] == 140
        assert [a.id for a in plan.agents] == ["aerial1", "ground1", "ground2"]
        assert sum(a.satisfied for a in plan.agents) == expected["satisfied"] == 3
        assert sum(a.motion_cost for a in plan.agents) == expected["total_motion"]
        assert all(len(a.trajectory) == plan.horizon + 1 for a in plan.agents)

        # The plan scores the same under the reference evaluator, sent as the generated request model.
        request = models.EvaluateRequest.from_dict(
            {"problem": case_study(3), "trajectories": {a.id: a.trajectory for a in plan.agents}}
        )
        scored = evaluate_plan.sync_detailed(client=client, body=request)
        assert scored.status_code == 200, scored.content
        assert isinstance(scored.parsed, models.EvaluationOut)
        assert scored.parsed.objective == 140 and all(a.satisfied for a in scored.parsed.agents)

        # The repeated `status` query parameter, built from the same generated enum.
        page = list_jobs.sync_detailed(client=client, status=[models.JobStatus.SUCCEEDED])
        assert page.status_code == 200, page.content
        assert isinstance(page.parsed, models.JobPage)
        assert [j.id for j in page.parsed.items] == [job.id]
        empty = list_jobs.sync_detailed(client=client, status=[models.JobStatus.QUEUED])
        assert isinstance(empty.parsed, models.JobPage) and empty.parsed.items == []

        # Last-Event-ID is an optional integer, not nullable: left out unless given (never `None`), so the
        # request the SDK builds streams from the first event, or resumes after the one given. (Reading
        # the stream itself needs an SSE client: the generated parser cannot.)
        job_events = endpoint(sdk, "job_events")
        assert "None" not in str(inspect.signature(job_events.sync_detailed).parameters["last_event_id"])
        for after, first in ((None, "id: 1\n"), (2, "id: 3\n")):
            kwargs = (
                job_events._get_kwargs(job.id)
                if after is None
                else job_events._get_kwargs(job.id, last_event_id=after)
            )
            assert ("Last-Event-ID" in kwargs.get("headers", {})) == (after is not None), kwargs
            stream = client.get_httpx_client().request(**kwargs)
            assert stream.status_code == 200, stream.text
            assert stream.headers["content-type"].startswith("text/event-stream")
            assert first in stream.text and "event: end" in stream.text
            assert ("id: 1\n" in stream.text) == (after is None)

        # Error answers come back as the generated ProblemDetails, with their extension members.
        finished = assert_problem(sdk, cancel_job.sync_detailed(job.id, client=client), 409, "job-finished")
        assert finished.job_id == job.id
        assert_problem(sdk, get_job.sync_detailed("no-such-job", client=client), 404, "job-not-found")

        # An invalid problem: /v1/validate answers 200 with the typed issues, /v1/jobs refuses it with 422
        # problem details listing the same issues (field path, formula position and caret snippet).
        bad = case_study(3)
        bad["agents"][1]["start"] = "9,9"
        bad["agents"][0]["task"] = "F[0,6] (<Scenic> &"
        bad_problem = models.ProblemSpec.from_dict(bad)
        checked = validate_problem.sync_detailed(client=client, body=bad_problem)
        assert checked.status_code == 200, checked.content
        result = checked.parsed
        assert isinstance(result, models.ValidationResult)
        assert result.valid is False and result.horizon is None
        issues = {issue.path: issue for issue in result.errors}
        assert set(issues) == {"agents[0].task", "agents[1].start"}
        assert all(isinstance(issue, models.IssueOut) for issue in result.errors)
        assert "9,9" in issues["agents[1].start"].message
        assert isinstance(issues["agents[0].task"].position, int)
        assert "^" in issues["agents[0].task"].snippet

        refused = create_job.sync_detailed(client=client, body=bad_problem)
        details = assert_problem(sdk, refused, 422, "validation-error")
        assert isinstance(details.errors, list)
        assert all(isinstance(issue, models.IssueOut) for issue in details.errors)

        # Problem details leave out null members (`position` of a non-formula issue) where /v1/validate sends
        # them as null: the SDK gives `Unset` for one and None for the other, so compare them as absent.
        def found(issue: Any) -> tuple[str, int | None]:
            return issue.message, None if isinstance(issue.position, sdk.types.Unset) else issue.position

        assert {issue.path: found(issue) for issue in details.errors} == {
            path: found(issue) for path, issue in issues.items()
        }
        assert details.instance == "/v1/jobs"

        # A replan (issue 14): the generated request model, a job linked to its parent, listed under it.
        replan_job = endpoint(sdk, "replan_job")
        body = models.ReplanRequest.from_dict({"observation": {"time": 3, "departed": ["ground2"]}})
        made = replan_job.sync_detailed(job.id, client=client, body=body)
        assert made.status_code == 202, made.content
        child = made.parsed
        assert isinstance(child, models.JobOut) and child.parent == job.id
        assert child.links.parent == f"/v1/jobs/{job.id}"
        assert child.links.replans == f"/v1/jobs?parent={child.id}"
        children = list_jobs.sync_detailed(client=client, parent=job.id)
        assert isinstance(children.parsed, models.JobPage)
        assert [j.id for j in children.parsed.items] == [child.id]
        assert_problem(
            sdk, replan_job.sync_detailed("no-such-job", client=client, body=body), 404, "job-not-found"
        )
        wrong = models.ReplanRequest.from_dict({"observation": {"time": 3, "departed": ["nobody"]}})
        details = assert_problem(
            sdk, replan_job.sync_detailed(job.id, client=client, body=wrong), 422, "validation-error"
        )
        assert [issue.path for issue in details.errors] == ["observation.departed[0]"]
        deadline = time.monotonic() + 45
        while True:
            polled = get_job.sync_detailed(child.id, client=client).parsed
            assert isinstance(polled, models.JobOut)
            if polled.status == models.JobStatus.SUCCEEDED:
                break
            assert polled.status in (models.JobStatus.QUEUED, models.JobStatus.RUNNING), polled.error
            assert time.monotonic() < deadline, f"replan still {polled.status}:\n{server.log_tail()}"
            time.sleep(0.1)
        replanned = get_plan.sync_detailed(child.id, client=client).parsed
        assert isinstance(replanned, models.Plan) and replanned.executed_until == 3


def test_generated_client_reads_team_tasks_and_an_infeasible_answer(
    sdk: Any, server_factory: ServerFactory
) -> None:
    """Team tasks (docs/design.md §10) through the generated models: the plan's team task results with their
    witness, the infeasible answer with its conflict, and the evaluator's team task scores."""
    from tests.planner.test_team_tasks import bridge_spec

    server = server_factory(workers=1, token=TOKEN)
    create_job, get_job, get_plan = (endpoint(sdk, op) for op in ("create_job", "get_job", "get_plan"))
    evaluate_plan = endpoint(sdk, "evaluate_plan")
    models = sdk.models  # imported with the endpoints
    conflicting = bridge_spec(required=True)
    conflicting["agents"][0]["required"] = True
    conflicting["team_tasks"].append(
        {"id": "keep-off", "task": "G[0,8] count(wheels @ Bridge) <= 0", "required": True}
    )
    with sdk.AuthenticatedClient(base_url=server.url, token=TOKEN, timeout=httpx.Timeout(30.0)) as client:
        jobs = []
        for spec in (bridge_spec(), conflicting):
            submitted = create_job.sync_detailed(client=client, body=models.ProblemSpec.from_dict(spec))
            assert submitted.status_code == 202, submitted.content
            jobs.append(submitted.parsed.id)
        done = []
        deadline = time.monotonic() + 45
        for job_id in jobs:
            job = get_job.sync_detailed(job_id, client=client).parsed
            while job.status in (models.JobStatus.QUEUED, models.JobStatus.RUNNING):
                assert time.monotonic() < deadline, server.log_tail()
                time.sleep(0.1)
                job = get_job.sync_detailed(job_id, client=client).parsed
            done.append(job)
        solved, refused = done
        assert (solved.status, solved.objective) == (models.JobStatus.SUCCEEDED, 144)
        plan = get_plan.sync_detailed(solved.id, client=client).parsed
        assert isinstance(plan, models.Plan)
        (team,) = plan.team_tasks
        assert isinstance(team, models.TeamTaskResult)
        assert (team.id, team.satisfied, team.score) == ("inspect-first", True, 50)
        assert [(w.atom, w.node, w.agents) for w in team.witness] == [
            ("count(inspect @ Bridge) >= 1", "bridge", ["drone"])
        ]
        assert (refused.status, refused.plan_status) == (
            models.JobStatus.FAILED,
            models.PlanStatus.INFEASIBLE,
        )
        assert "'rover', 'keep-off' cannot all hold together" in refused.error
        answer = get_plan.sync_detailed(refused.id, client=client).parsed
        assert isinstance(answer, models.Plan)
        assert (answer.status, answer.conflict, answer.agents) == (
            models.PlanStatus.INFEASIBLE,
            ["rover", "keep-off"],
            [],
        )
        request = models.EvaluateRequest.from_dict(
            {"problem": bridge_spec(), "trajectories": {a.id: a.trajectory for a in plan.agents}}
        )
        scored = evaluate_plan.sync_detailed(client=client, body=request).parsed
        assert isinstance(scored, models.EvaluationOut)
        assert scored.objective == 144 and [t.score for t in scored.team_tasks] == [50]
