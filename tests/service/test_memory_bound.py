"""The worker memory bound (``CATPLAN_WORKER_MEMORY_MB``): a job that needs more fails with the reason after
its attempts, while the same server's worker goes on to solve the next job."""

from __future__ import annotations

from typing import Any

import pytest

from planner.encodings.cpsat import DEFAULT_CONFIG, position_cells, team_model_too_large
from planner.instances import team_problem
from planner.problem import load_problem
from service.jobs.db import make_engine
from service.jobs.store import Store
from service.settings import Settings
from tests.service.conftest import Database, ServerFactory, tiny_problem, wait_for
from tests.service.test_store import new_job


def hungry_problem() -> dict[str, Any]:
    """20 agents on a 50 x 50 grid over 98 steps: just inside the size limits, and its model build grows
    past a gigabyte (about 50 MiB/s, measured), far past the 250 MiB bound below. The day-long limit keeps
    it the team model (its 3.4M position cells need 11.4k s: ``cpsat.team_model_too_large``); in less the
    neighbourhood search, with its far smaller models, would replace it."""
    data = team_problem(20, 50, 98, seed=1)
    data["options"] = {"M": 200, "time_limit_s": 86_400}
    return data


@pytest.mark.processes
def test_a_job_over_the_memory_bound_fails_and_the_next_one_succeeds(server_factory: ServerFactory) -> None:
    env = {
        "CATPLAN_WORKER_MEMORY_MB": "250",
        "CATPLAN_MAX_ATTEMPTS": "2",
        "CATPLAN_MAX_BODY_BYTES": "4194304",
        "CATPLAN_MAX_TIME_LIMIT_S": "86400",
    }
    # The team model's build, not the search's small step models (see hungry_problem).
    assert not team_model_too_large(DEFAULT_CONFIG, position_cells(load_problem(hungry_problem())), 86_400)
    server = server_factory(workers=1, env=env)
    with server.client() as client:
        hungry = client.post("/v1/jobs", json=hungry_problem())
        assert hungry.status_code == 202, hungry.text
        small = client.post("/v1/jobs", json=tiny_problem())
        assert small.status_code == 202
        failed = wait_for(client, hungry.json()["id"], lambda j: j["status"] == "failed", timeout=120)
        done = wait_for(client, small.json()["id"], lambda j: j["status"] == "succeeded", timeout=60)
        events = client.get(f"/v1/jobs/{failed['id']}/events").text
    assert failed["attempts"] == 2
    assert "exceeded the memory bound of 250 MiB (CATPLAN_WORKER_MEMORY_MB)" in failed["error"]
    assert "in each of 2 attempts" in failed["error"]
    assert "exceeded the memory bound" in events  # the first kill's requeue event says why
    assert done["objective"] is not None and done["attempts"] == 1
    assert server.process.poll() is None  # the server carries on


def test_the_store_settles_a_killed_workers_job(any_database: Database) -> None:
    """What the supervisor does after the kill: queue the job again, then fail it at max_attempts."""
    engine = make_engine(Settings(database_url=any_database.url))
    try:
        store = Store(engine, max_attempts=2)
        job, _ = store.create(new_job("m"))
        other, _ = store.create(new_job("n"))
        bystander = None
        for attempt in (1, 2):
            claim = store.claim_next(f"host:{100 + attempt}:abc", 10)
            assert claim is not None and claim.job_id == job.id and claim.attempt == attempt
            bystander = bystander or store.claim_next("host:1000:xyz", 10)
            assert store.abandon_worker_jobs(f"host:{100 + attempt}:", "too big") == [job.id]
            assert store.abandon_worker_jobs("host:10:", "prefix of another pid") == []
        settled = store.get(job.id)
        assert (
            settled.status == "failed"
            and settled.error == "too big, in each of 2 attempts (max_attempts = 2)"
        )
        assert bystander is not None and store.get(other.id).status == "running"  # another worker's job
    finally:
        engine.dispose()
