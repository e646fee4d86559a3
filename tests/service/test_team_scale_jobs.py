"""A job at the size caps through the real service: its time limit covers the model build, and a cancel that
arrives while the model is still being built is honoured (docs/design.md §4.4).

The problem is 20 agents on a 50x50 grid with horizon 98 (4.95M of the 5M cells, agents x nodes x (T + 1),
the API accepts), whose CP-SAT model takes far longer than the limits here to build; the first model of the
neighbourhood search that replaces it at these limits took 3.6 s to build on the development machine
(2026-12-24). The same from the command line is in tests/planner/test_team_scale.py.
"""

from __future__ import annotations

import time
from datetime import datetime
from typing import Any

import pytest

from planner.encodings.cpsat import DEFAULT_CONFIG, position_cells, team_model_too_large
from planner.instances import team_problem
from planner.problem import load_problem
from tests.service.conftest import Server, finished, wait_for

MARGIN_S = 1.0
"""Allowed beyond the limit: the worker's claim, the stop poll and the store's writes (a 10% margin of a
short limit would be under the worker's own bookkeeping)."""


def caps_problem(time_limit_s: float) -> dict[str, Any]:
    data = team_problem(20, 50, 98, seed=1)
    data["options"].update({"M": 200, "time_limit_s": time_limit_s})
    return data


def seconds(job: dict[str, Any], start: str, end: str) -> float:
    return (datetime.fromisoformat(job[end]) - datetime.fromisoformat(job[start])).total_seconds()


@pytest.mark.processes
@pytest.mark.timing
def test_a_job_at_the_caps_finishes_within_its_time_limit(server_factory: Any) -> None:
    server: Server = server_factory(workers=1, env={"CATPLAN_MAX_BODY_BYTES": str(1 << 20)})
    with server.client() as client:
        response = client.post("/v1/jobs", json=caps_problem(4.0))
        assert response.status_code == 202, response.text
        done = wait_for(client, response.json()["id"], finished, timeout=60)
        assert seconds(done, "started_at", "finished_at") < 4.0 + MARGIN_S, done
        # The neighbourhood search's first step's model takes about the limit to build: either it was built
        # in time and the job has the search's plan (its start, everyone staying put: on this machine no
        # time is left to search the step, whose margin is 5.2 s), or the limit came first and the job ends
        # without a plan, and says why.
        if done["status"] == "succeeded":
            assert done["plan_status"] == "feasible", done
            plan = client.get(f"/v1/jobs/{done['id']}/plan").json()
            assert len(plan["agents"]) == 20, plan
        else:
            assert (done["status"], done["plan_status"]) == ("failed", "unknown"), done
            assert "no plan within the time limit of 4 s" in done["error"], done


@pytest.mark.processes
@pytest.mark.parametrize(
    "time_limit_s",
    [
        # 3.4M position cells in 300 s are too many for the team model (cpsat.team_model_too_large: it
        # needs 11.4k s at this size): the cancel reaches the build of the neighbourhood search's first step.
        300.0,
        # In a day, not: the cancel reaches the team model's build.
        86_400.0,
    ],
)
@pytest.mark.timing
def test_a_cancel_during_the_model_build_is_honoured(server_factory: Any, time_limit_s: float) -> None:
    # Which build the cancel reaches: the search's first step in 300 s, the team model's in a day.
    cells = position_cells(load_problem(caps_problem(time_limit_s)))
    assert team_model_too_large(DEFAULT_CONFIG, cells, time_limit_s) == (time_limit_s < 86_400)
    env = {"CATPLAN_MAX_BODY_BYTES": str(1 << 20), "CATPLAN_MAX_TIME_LIMIT_S": "86400"}
    server: Server = server_factory(workers=1, env=env)
    with server.client() as client:
        job = client.post("/v1/jobs", json=caps_problem(time_limit_s)).json()
        wait_for(client, job["id"], lambda j: j["status"] == "running", timeout=30)
        time.sleep(1.0)  # well inside the build, which takes minutes at this size
        asked = time.monotonic()
        response = client.delete(f"/v1/jobs/{job['id']}")
        assert response.status_code == 202, response.text
        done = wait_for(client, job["id"], finished, timeout=30)
        took = time.monotonic() - asked
    assert done["status"] == "cancelled", done
    assert took < 2.0, f"the build took {took:.2f} s to stop"
