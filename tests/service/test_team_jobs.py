"""Team tasks and required tasks through the service (docs/design.md §10): real jobs solved by an in-process
worker with the real solver on SQLite and PostgreSQL, and the validate and evaluate endpoints in-process.

A job whose required tasks cannot all hold ends ``failed`` (there is no plan to carry out, as when none is
found in time), its ``plan_status`` is ``infeasible``, its error names the conflicting tasks, and its plan
resource is the solver's answer with ``conflict``; the picture has nothing to draw (409).
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from planner.evaluator import evaluate
from planner.plan import Plan
from planner.problem import ProblemSpec, load_problem
from service.http.app import create_app
from service.jobs.db import make_engine
from service.jobs.operations import plan_svg, submit
from service.jobs.store import PlanNotAvailable, Store
from service.runtime.worker import Worker
from service.settings import Settings
from tests.planner.test_team_tasks import bridge_spec
from tests.service.conftest import Database


@pytest.fixture
def settings(tmp_path: Path, any_database: Database) -> Settings:
    return Settings(
        data_dir=tmp_path,
        database_url=any_database.url,
        lease_s=2,
        heartbeat_s=0.1,
        cancel_poll_s=0.05,
        worker_poll_s=0.02,
        progress_interval_s=0.1,
        max_solver_threads=1,
    )


@pytest.fixture
def store(settings: Settings) -> Iterator[Store]:
    engine = make_engine(settings)
    yield Store(engine, max_attempts=settings.max_attempts)
    engine.dispose()


def run_job(store: Store, settings: Settings, spec: dict[str, Any]) -> Any:
    """Submit ``spec``, let a real worker solve it, and return the finished job row."""
    job, _ = submit(store, settings, ProblemSpec.model_validate(spec), None)
    worker = Worker(store, settings)
    thread = threading.Thread(target=worker.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 60
        while store.get(job.id).status not in ("succeeded", "failed", "cancelled"):
            assert time.monotonic() < deadline, "the job did not finish"
            time.sleep(0.02)
    finally:
        worker.request_stop()
        thread.join(timeout=10)
    return store.get(job.id)


def infeasible_spec() -> dict[str, Any]:
    spec = bridge_spec(required=True)
    spec["agents"][0]["required"] = True  # the rover must reach the Goal, across the bridge ...
    spec["team_tasks"].append(  # ... and must never be on it: those two conflict, the inspection does not
        {"id": "keep-off", "task": "G[0,8] count(wheels @ Bridge) <= 0", "required": True}
    )
    return spec


def test_a_team_task_job_succeeds_with_the_team_task_in_its_plan(store: Store, settings: Settings) -> None:
    job = run_job(store, settings, bridge_spec())
    assert (job.status, job.plan_status, job.objective) == ("succeeded", "optimal", 144)
    plan = Plan.model_validate_json(store.plan_json(job.id))
    (team,) = plan.team_tasks
    assert (team.id, team.satisfied, team.score) == ("inspect-first", True, 50)
    assert [(w.atom, w.node, w.agents) for w in team.witness] == [
        ("count(inspect @ Bridge) >= 1", "bridge", ["drone"])
    ]
    again = evaluate(load_problem(bridge_spec()), {a.id: a.trajectory for a in plan.agents})
    assert again.objective == plan.objective


def test_an_infeasible_job_fails_naming_the_conflict_and_serves_the_answer(
    store: Store, settings: Settings
) -> None:
    job = run_job(store, settings, infeasible_spec())
    assert (job.status, job.plan_status, job.objective) == ("failed", "infeasible", None)
    assert (
        job.error
        == "the required tasks 'rover', 'keep-off' cannot all hold together (solver status infeasible)"
    )
    plan = Plan.model_validate_json(store.plan_json(job.id))
    assert (plan.status, plan.conflict, plan.agents) == ("infeasible", ["rover", "keep-off"], [])
    with pytest.raises(PlanNotAvailable):
        plan_svg(store, settings, job.id)


def post(app: Any, path: str, body: Any) -> httpx.Response:
    async def send() -> httpx.Response:
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            return await client.post(path, json=body)

    return asyncio.run(send())


def test_validate_checks_team_tasks(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path))
    spec = bridge_spec()
    spec["team_tasks"].append({"id": "oops", "task": "F[0,2] <Goal>"})
    response = post(app, "/v1/validate", spec)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["valid"] is False
    assert [(e["path"], e["position"]) for e in body["errors"]] == [("team_tasks[1].task", 7)]
    assert post(app, "/v1/validate", bridge_spec()).json()["valid"] is True


def test_evaluate_scores_team_tasks(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path))
    # The rover crosses at t=1, before any inspection: the team task fails (-50); rover 48, drone 50.
    trajectories = {"rover": ["west", "bridge"] + ["east"] * 7, "drone": ["pad"] * 9}
    response = post(
        app, "/v1/evaluate", {"problem": bridge_spec(required=True), "trajectories": trajectories}
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["objective"] == 48
    assert [(t["id"], t["satisfied"], t["score"]) for t in body["team_tasks"]] == [
        ("inspect-first", False, -50)
    ]
    assert body["unmet_required"] == ["inspect-first"]
