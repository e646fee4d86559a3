"""``POST /v1/jobs/{id}/replan`` (issue 14, docs/design.md §6.11), in-process: the app with its real lifespan
on a SQLite file (and PostgreSQL where a test asks for ``engine_api``), jobs solved by an in-process
:class:`Worker` with the real solver, every plan re-scored by the reference evaluator.

A replan is a job like any other (idempotency, cap, cancel, events, audit); what is particular to it is
checked here: the link to its parent both ways, the parent's plan as the solve's warm start, the 409 of a
parent without a plan, the 422 naming the observation's field, and tenancy (another tenant's job answers
404 exactly as an unknown one). Killing a worker during a replan is in ``test_resilience.py``.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from planner.evaluator import evaluate
from planner.plan import Plan
from planner.problem import load_problem
from planner.solve import solve
from service.jobs.keys import Scope
from service.runtime.worker import Worker
from service.settings import Settings
from tests.conftest import EXPECTED
from tests.service.conftest import Database, case_study
from tests.service.test_tenants import TOKEN, bearer, make_key, without_request_id
from tests.service.test_viewer import Api, problem_of, running

ADMIN = bearer(TOKEN)


@pytest.fixture
def api(tmp_path: Path) -> Iterator[Api]:
    yield from running(Settings(data_dir=tmp_path, auth_token=TOKEN))


@pytest.fixture
def engine_api(any_database: Database, tmp_path: Path) -> Iterator[Api]:
    yield from running(Settings(data_dir=tmp_path, database_url=any_database.url, auth_token=TOKEN))


class RecordingSolve:
    """The real solver, remembering the keyword arguments of each call (the warm start among them)."""

    def __init__(self) -> None:
        self.calls: list[dict[str, Any]] = []

    def __call__(self, problem: Any, options: Any, **kwargs: Any) -> Plan:
        self.calls.append(kwargs)
        return solve(problem, options, **kwargs)


def solve_next(api: Api, solver: RecordingSolve | None = None) -> None:
    """Claim and solve one queued job in this process (the real solver unless ``solver``)."""
    worker = Worker(api.store, api.app.state.settings, solve_fn=solver)
    assert worker.run_once(), "no job was queued"


def submit(api: Api, problem: dict[str, Any], headers: dict[str, str] = ADMIN) -> dict[str, Any]:
    response = api.request("POST", "/v1/jobs", json=problem, headers=headers)
    assert response.status_code == 202, response.text
    body: dict[str, Any] = response.json()
    return body


def solved(api: Api, problem: dict[str, Any], headers: dict[str, str] = ADMIN) -> dict[str, Any]:
    """A submitted and solved job (its resource)."""
    job = submit(api, problem, headers)
    solve_next(api)
    done: dict[str, Any] = api.get(f"/v1/jobs/{job['id']}", headers=headers).json()
    assert done["status"] == "succeeded", done
    return done


def replan(
    api: Api, job_id: str, observation: dict[str, Any], headers: dict[str, str] = ADMIN, **body: Any
) -> Any:
    return api.request(
        "POST", f"/v1/jobs/{job_id}/replan", json={"observation": observation, **body}, headers=headers
    )


def plan_of(api: Api, job_id: str, headers: dict[str, str] = ADMIN) -> dict[str, Any]:
    response = api.get(f"/v1/jobs/{job_id}/plan", headers=headers)
    assert response.status_code == 200, response.text
    plan: dict[str, Any] = response.json()
    return plan


def rescored(api: Api, job_id: str, plan: dict[str, Any]) -> int:
    """The plan's objective under the reference evaluator, on the problem the job stored."""
    problem = load_problem(json.loads(api.store.get(job_id).request))
    evaluation = evaluate(problem, {a["id"]: a["trajectory"] for a in plan["agents"]})
    assert [r.satisfied for r in evaluation.agents] == [a["satisfied"] for a in plan["agents"]]
    return evaluation.objective


def test_a_replan_is_a_job_linked_to_its_parent_and_solved_from_its_plan(api: Api) -> None:
    parent = solved(api, case_study(3))
    before = plan_of(api, parent["id"])
    assert parent["parent"] is None and parent["links"]["parent"] is None
    assert parent["links"]["replans"] == f"/v1/jobs?parent={parent['id']}"

    response = replan(api, parent["id"], {"time": 3})
    assert response.status_code == 202, response.text
    child = response.json()
    assert response.headers["location"] == f"/v1/jobs/{child['id']}"
    assert child["status"] == "queued" and child["id"] != parent["id"]
    assert child["parent"] == parent["id"]
    assert child["links"]["parent"] == f"/v1/jobs/{parent['id']}"
    assert child["time_limit_s"] == parent["time_limit_s"]  # the parent's, unless the request says

    listed = api.get(parent["links"]["replans"], headers=ADMIN).json()
    assert [j["id"] for j in listed["items"]] == [child["id"]] and listed["next_cursor"] is None
    assert api.get(f"/v1/jobs?parent={child['id']}", headers=ADMIN).json()["items"] == []

    solver = RecordingSolve()
    solve_next(api, solver)
    (call,) = solver.calls
    assert call["warm_start"] == {a["id"]: a["trajectory"] for a in before["agents"]}
    done = api.get(f"/v1/jobs/{child['id']}", headers=ADMIN).json()
    assert done["status"] == "succeeded", done
    after = plan_of(api, child["id"])
    # The agents followed the plan up to 3: the executed prefix is kept, and the plan is as good as before.
    for old, new in zip(before["agents"], after["agents"], strict=True):
        assert new["trajectory"][:4] == old["trajectory"][:4]
        assert len(new["trajectory"]) == len(old["trajectory"])
    assert after["executed_until"] == 3
    assert after["objective"] == before["objective"] == EXPECTED["case_study_3_agents_cat.json"]["objective"]
    assert rescored(api, child["id"], after) == after["objective"]


def test_a_departure_and_options_go_into_the_new_problem(api: Api) -> None:
    parent = solved(api, case_study(3))
    response = replan(api, parent["id"], {"time": 2, "departed": ["ground2"]}, options={"time_limit_s": 7})
    assert response.status_code == 202, response.text
    child = response.json()
    assert child["time_limit_s"] == 7
    stored = json.loads(api.store.get(child["id"]).request)
    by_id = {agent["id"]: agent for agent in stored["agents"]}
    assert by_id["ground2"]["departs"] == 2
    assert all(len(agent["history"]) == 3 for agent in stored["agents"])
    assert stored["options"]["time_limit_s"] == 7
    solve_next(api)
    plan = plan_of(api, child["id"])
    assert rescored(api, child["id"], plan) == plan["objective"]


def test_options_that_do_not_fit_are_422_naming_their_field(api: Api) -> None:
    parent = solved(api, case_study(3))
    too_small = problem_of(replan(api, parent["id"], {"time": 2}, options={"M": 5}), 422, "validation-error")
    assert [issue["path"] for issue in too_small["errors"]] == ["options.M"]  # M must exceed T_p = 10
    unknown = problem_of(
        replan(api, parent["id"], {"time": 2}, options={"limit": 5}), 422, "validation-error"
    )
    assert [issue["path"] for issue in unknown["errors"]] == ["options.limit"]


def test_the_advice_of_an_inherited_m_too_small_can_be_followed(api: Api) -> None:
    """A task stretched to 60 with the parent's M = 50: the advice said "leave M out", which a request
    that sends no M cannot do. Both ways it now gives work."""
    parent = solved(api, case_study(3))
    stretched = {"time": 4, "tasks": {"ground2": "F[0,60] <Scenic>"}}
    body = problem_of(replan(api, parent["id"], stretched), 422, "validation-error")
    ((issue,),) = [body["errors"]]
    assert issue["path"] == "options.M"
    advice = "set M to at least 61, or to null for the default, 61, as when a problem leaves M out"
    assert issue["message"].endswith(advice)
    for options in ({"M": 61}, {"M": None}):
        response = replan(api, parent["id"], stretched, options=options)
        assert response.status_code == 202, (options, response.text)
        assert json.loads(api.store.get(response.json()["id"]).request)["options"]["M"] == options["M"]


def test_the_requests_options_apply_before_the_observation_is_checked(api: Api) -> None:
    """Checked against the parent's options (explicit M = 50), a task stretched to T_p = 60 with M = 100
    sent was refused as "M = 50 must be larger than T_p = 60", and a name similar to another with
    allow_similar_names sent as "set options.allow_similar_names": advice the request had followed."""
    parent = solved(api, case_study(3))
    stretched = {"time": 4, "tasks": {"ground2": "F[0,60] <Goal>"}}
    refused = problem_of(replan(api, parent["id"], stretched), 422, "validation-error")
    assert [issue["path"] for issue in refused["errors"]] == ["options.M"]
    response = replan(api, parent["id"], stretched, options={"M": 100})
    assert response.status_code == 202, response.text
    stored = json.loads(api.store.get(response.json()["id"]).request)
    assert stored["options"]["M"] == 100
    similar = {"time": 4, "joined": [{"id": "g9", "capabilities": ["wifi"], "start": "4,4", "task": "true"}]}
    refused = problem_of(replan(api, parent["id"], similar), 422, "validation-error")
    assert "allow_similar_names" in json.dumps(refused["errors"])
    response = replan(api, parent["id"], similar, options={"allow_similar_names": True})
    assert response.status_code == 202, response.text


def test_a_replan_of_a_replan_cannot_rewrite_its_parents_executed_history(api: Api) -> None:
    """The parent replan fixed times 0..4; an observation that moves ground1 at one of them was accepted and
    the new plan's past differed from the parent's."""
    first = solved(api, case_study(3))
    response = replan(api, first["id"], {"time": 4, "departed": ["ground2"]})
    assert response.status_code == 202, response.text
    solve_next(api)
    second = response.json()["id"]
    fixed = next(a["trajectory"] for a in plan_of(api, second)["agents"] if a["id"] == "ground1")[:5]
    moved = "2,1" if fixed[1] != "2,1" else "2,3"
    history = {"ground1": [fixed[0], moved, *fixed[2:]]}
    body = problem_of(replan(api, second, {"time": 4, "history": history}), 422, "validation-error")
    assert [(e["path"], e["message"]) for e in body["errors"]] == [
        (
            "observation.history.ground1[1]",
            f"time 1 was executed already: the problem's history has 'ground1' at {fixed[1]!r} then, "
            f"not {moved!r}",
        )
    ]
    elsewhere = "2,1" if fixed[4] != "2,1" else "2,3"
    positioned = replan(api, second, {"time": 4, "positions": {"ground1": elsewhere}})
    body = problem_of(positioned, 422, "validation-error")
    assert [e["path"] for e in body["errors"]] == ["observation.positions.ground1"]
    assert replan(api, second, {"time": 6}).status_code == 202  # following the plan is fine


def test_a_parent_without_a_plan_is_409(api: Api) -> None:
    queued = submit(api, case_study(3))
    body = problem_of(replan(api, queued["id"], {"time": 1}), 409, "plan-not-available")
    assert body["job_id"] == queued["id"] and "queued" in body["detail"]
    cancelled = api.request("DELETE", f"/v1/jobs/{queued['id']}", headers=ADMIN).json()
    assert cancelled["status"] == "cancelled"
    problem_of(replan(api, queued["id"], {"time": 1}), 409, "plan-not-available")
    assert api.get(f"/v1/jobs?parent={queued['id']}", headers=ADMIN).json()["items"] == []


def test_a_parent_proven_infeasible_is_409(api: Api) -> None:
    """A parent whose required tasks cannot all hold (docs/design.md §10.3) ended without a plan: nothing
    was executed, so there is nothing to replan from (409, as for a job without one)."""
    from tests.planner.test_team_tasks import bridge_spec

    conflicting = bridge_spec(required=True)
    conflicting["team_tasks"].append(
        {"id": "keep-off", "task": "G[0,8] count(wheels @ Bridge) <= 0", "required": True}
    )
    conflicting["agents"][0]["required"] = True
    job = submit(api, conflicting)
    solve_next(api)
    done = api.get(f"/v1/jobs/{job['id']}", headers=ADMIN).json()
    assert (done["status"], done["plan_status"]) == ("failed", "infeasible")
    body = problem_of(replan(api, job["id"], {"time": 1}), 409, "plan-not-available")
    assert body["job_id"] == job["id"] and "infeasible" in body["detail"]


@pytest.mark.parametrize(
    ("observation", "path"),
    [
        ({"time": 2, "departed": ["ground9"]}, "observation.departed[0]"),
        ({"time": 99}, "observation.time"),
        ({"time": 2, "history": {"ground1": ["2,2", "0,0", "0,1"]}}, "observation.history.ground1"),
        ({"time": 2, "positions": {"nobody": "0,0"}}, "observation.positions.nobody"),
        ({"time": -1}, "observation.time"),
        ({"time": 1, "departed": "ground1"}, "observation.departed"),
        ({"time": 1, "arrived": []}, "observation.arrived"),
        ({"time": 2, "tasks": {"ground1": "F[0,9] <Nowhere"}}, "observation.tasks.ground1"),
        ({"time": 2, "tasks": {"ground1": "(" * 400 + "<Goal>" + ")" * 400}}, "observation.tasks.ground1"),
    ],
)
def test_an_inconsistent_observation_is_422_naming_its_field(
    api: Api, observation: dict[str, Any], path: str
) -> None:
    parent = solved(api, case_study(3))
    body = problem_of(replan(api, parent["id"], observation), 422, "validation-error")
    paths = [issue["path"] for issue in body["errors"]]
    assert any(p == path or p.startswith(path + "[") for p in paths), paths
    assert api.get(parent["links"]["replans"], headers=ADMIN).json()["items"] == []  # nothing queued


def test_histories_short_of_the_observations_time_are_422_each_at_its_agent(api: Api) -> None:
    """Histories of times 0..2 sent with ``time: 4`` were taken as given: the new plan said
    ``executed_until: 2`` and planned times 3 and 4, which the client had said were executed, again."""
    parent = solved(api, case_study(3))
    stay = ["2,2", "2,2", "2,2"]
    history = {"aerial1": stay, "ground1": stay, "ground2": stay}
    body = problem_of(replan(api, parent["id"], {"time": 4, "history": history}), 422, "validation-error")
    assert [issue["path"] for issue in body["errors"]] == [f"observation.history.{a}" for a in history]
    said = "3 nodes cover times 0..2, but a history gives the agent's nodes at times 0..4"
    assert body["errors"][0]["message"].startswith(said)
    assert api.get(parent["links"]["replans"], headers=ADMIN).json()["items"] == []  # nothing queued


def test_a_replans_warnings_are_at_the_paths_of_its_request(api: Api) -> None:
    """A joined agent's task naming a label no node carries: the job's warning was at ``agents[3].task``."""
    parent = solved(api, case_study(3))
    joined = {"id": "g3", "start": "0,0", "task": "F[0,10] <Gaol>"}
    response = replan(api, parent["id"], {"time": 4, "joined": [joined]})
    assert response.status_code == 202, response.text
    child = response.json()
    assert [w["path"] for w in child["warnings"]] == ["observation.joined[0].task"]
    assert "Gaol" in child["warnings"][0]["message"]
    assert api.get(f"/v1/jobs/{child['id']}", headers=ADMIN).json()["warnings"] == child["warnings"]


def test_replans_are_idempotent_per_key_and_count_against_the_cap(tmp_path: Path) -> None:
    for api in running(Settings(data_dir=tmp_path, auth_token=TOKEN, tenant_max_jobs=2)):
        parent = solved(api, case_study(3))
        first = replan(api, parent["id"], {"time": 2}, headers={**ADMIN, "Idempotency-Key": "r-1"})
        again = replan(api, parent["id"], {"time": 2}, headers={**ADMIN, "Idempotency-Key": "r-1"})
        assert first.status_code == again.status_code == 202
        assert again.headers["idempotent-replayed"] == "true" and again.json()["id"] == first.json()["id"]
        other = replan(api, parent["id"], {"time": 3}, headers={**ADMIN, "Idempotency-Key": "r-1"})
        problem_of(other, 422, "idempotency-conflict")
        # The same key for a plain submission of the very problem the replan made is another request.
        child_problem = json.loads(api.store.get(first.json()["id"]).request)
        plain = api.request(
            "POST", "/v1/jobs", json=child_problem, headers={**ADMIN, "Idempotency-Key": "r-1"}
        )
        problem_of(plain, 422, "idempotency-conflict")

        assert replan(api, parent["id"], {"time": 4}).status_code == 202  # two queued: the cap
        full = replan(api, parent["id"], {"time": 5})
        problem_of(full, 429, "tenant-quota-full")
        assert full.headers["retry-after"]


def test_a_replan_warns_of_the_caps_on_its_own_options_only(tmp_path: Path) -> None:
    """A parent that asked for more threads than the cap is warned; its replan inherits the option but did
    not ask for it, so it is not warned at a path its request does not have, unless it asks again."""
    for api in running(Settings(data_dir=tmp_path, auth_token=TOKEN, max_solver_threads=1)):
        problem = case_study(3)
        problem["options"]["num_workers"] = 4
        parent = solved(api, problem)
        assert [w["path"] for w in parent["warnings"]] == ["options.num_workers"]
        child = replan(api, parent["id"], {"time": 2})
        assert child.status_code == 202 and child.json()["warnings"] == []
        again = replan(api, parent["id"], {"time": 2}, options={"num_workers": 3}).json()
        assert [(w["path"], w["message"]) for w in again["warnings"]] == [
            (
                "options.num_workers",
                "3 threads is above this server's cap of 1 (CATPLAN_MAX_SOLVER_THREADS): the job is solved "
                "with at most 1",
            )
        ]


def test_an_idempotency_conflict_of_a_replan_names_what_differs(tmp_path: Path) -> None:
    """The key of a replan stands for its parent, its body and the callback URL. Judged by the stored
    problem instead, a replan sent again with only a Callback-URL added was said to differ in that alone
    (right), but so was a plain submission of the replan's problem with one (its body differs too)."""
    settings = Settings(
        data_dir=tmp_path, auth_token=TOKEN, webhook_allowed_hosts=["127.0.0.1"], webhook_secret="s"
    )
    for api in running(settings):
        parent = solved(api, case_study(3))
        key = {**ADMIN, "Idempotency-Key": "r-2"}
        first = replan(api, parent["id"], {"time": 2}, headers=key).json()
        said = f"Idempotency-Key 'r-2' was already used for job {first['id']} with"
        hooked = {**key, "Callback-URL": "http://127.0.0.1:9/hook"}
        again = problem_of(
            replan(api, parent["id"], {"time": 2}, headers=hooked), 422, "idempotency-conflict"
        )
        assert again["detail"] == f"{said} a Callback-URL (the first request had none)"
        child_problem = json.loads(api.store.get(first["id"]).request)
        plain = api.request("POST", "/v1/jobs", json=child_problem, headers=hooked)
        assert problem_of(plain, 422, "idempotency-conflict")["detail"] == (
            f"{said} a different body and a Callback-URL (the first request had none)"
        )


def test_a_replan_is_cancelled_and_streamed_like_any_job(api: Api) -> None:
    parent = solved(api, case_study(3))
    child = replan(api, parent["id"], {"time": 2}).json()
    cancelled = api.request("DELETE", f"/v1/jobs/{child['id']}", headers=ADMIN)
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    stream = api.get(f"/v1/jobs/{child['id']}/events", headers=ADMIN)
    assert stream.status_code == 200
    lines = stream.text.splitlines()
    kinds = [line.split(": ", 1)[1] for line in lines if line.startswith("event: ")]
    statuses = [json.loads(line.split(": ", 1)[1])["status"] for line in lines if line.startswith("data: ")]
    assert list(zip(kinds, statuses, strict=True)) == [
        ("status", "queued"),
        ("status", "cancelled"),
        ("end", "cancelled"),
    ]


def test_audit_records_who_replanned_which_job(api: Api) -> None:
    a = make_key(api, "a")
    parent = solved(api, case_study(3), bearer(a))
    child = replan(api, parent["id"], {"time": 2}, headers=bearer(a)).json()
    records = api.get("/v1/audit", headers=ADMIN).json()["items"]
    assert [
        (r["action"], r["job_id"], r["key_name"], r["key_tenant"], r["job_tenant"]) for r in records[:2]
    ] == [
        ("job.replanned", parent["id"], "a-submit", "a", "a"),
        ("job.created", child["id"], "a-submit", "a", "a"),
    ]


def test_another_tenants_job_cannot_be_replanned_nor_its_replans_listed(engine_api: Api) -> None:
    api = engine_api
    a, b = make_key(api, "a"), make_key(api, "b")
    theirs = solved(api, case_study(3), bearer(b))["id"]
    unknown = str(uuid.uuid4())
    for path in ("/v1/jobs/{}/replan", "/v1/jobs?parent={}"):
        method = "POST" if path.endswith("replan") else "GET"
        kwargs: dict[str, Any] = {"json": {"observation": {"time": 2}}} if method == "POST" else {}
        foreign = api.request(method, path.format(theirs), headers=bearer(a), **kwargs)
        missing = api.request(method, path.format(unknown), headers=bearer(a), **kwargs)
        assert foreign.status_code == missing.status_code == 404, (path, foreign.text)
        assert without_request_id(foreign, theirs) == without_request_id(missing, unknown)
    # A read key may look but not replan; the owner may; an admin replans into the job's own tenant.
    reader = make_key(api, "b", Scope.READ)
    problem_of(replan(api, theirs, {"time": 2}, headers=bearer(reader)), 403, "forbidden")
    own = replan(api, theirs, {"time": 2}, headers=bearer(b))
    assert own.status_code == 202, own.text
    by_admin = replan(api, theirs, {"time": 3}, headers=ADMIN).json()
    assert api.store.get(by_admin["id"]).tenant == "b"
    listed = api.get(f"/v1/jobs?parent={theirs}", headers=bearer(b)).json()["items"]
    assert {j["id"] for j in listed} == {own.json()["id"], by_admin["id"]}


def test_replans_are_listed_newest_first_with_the_cursor(api: Api) -> None:
    parent = solved(api, case_study(3))
    children = [replan(api, parent["id"], {"time": k}).json()["id"] for k in (1, 2, 3)]
    submit(api, case_study(3, M=51))  # not a replan: never listed under the parent
    first = api.get(f"/v1/jobs?parent={parent['id']}&limit=2", headers=ADMIN).json()
    assert [j["id"] for j in first["items"]] == children[:0:-1]
    rest = api.get(
        f"/v1/jobs?parent={parent['id']}&limit=2&cursor={first['next_cursor']}", headers=ADMIN
    ).json()
    assert [j["id"] for j in rest["items"]] == children[:1] and rest["next_cursor"] is None


def test_the_evaluate_endpoint_scores_a_problem_with_history(api: Api) -> None:
    parent = solved(api, case_study(3))
    child = replan(api, parent["id"], {"time": 3, "departed": ["ground2"]}).json()
    problem = json.loads(api.store.get(child["id"]).request)
    planned = {a["id"]: a["trajectory"] for a in plan_of(api, parent["id"])["agents"]}
    # The departed agent's trajectory is padded after 3 with its node at 3 (docs/design.md §9).
    trajectories = {**planned, "ground2": planned["ground2"][:4] + [planned["ground2"][3]] * 7}
    scored = api.request(
        "POST", "/v1/evaluate", json={"problem": problem, "trajectories": trajectories}, headers=ADMIN
    )
    assert scored.status_code == 200, scored.text
    expected = evaluate(load_problem(problem), trajectories)
    assert scored.json()["objective"] == expected.objective
    assert [a["satisfied"] for a in scored.json()["agents"]] == [r.satisfied for r in expected.agents]
    if planned["ground2"][4:] != trajectories["ground2"][4:]:  # it moved on in the parent's plan
        unpadded = api.request(
            "POST", "/v1/evaluate", json={"problem": problem, "trajectories": planned}, headers=ADMIN
        )
        body = problem_of(unpadded, 422, "trajectory-error")
        assert body["errors"][0]["path"].startswith("trajectories.ground2[")
    bad = json.loads(json.dumps(problem))
    bad["agents"][1]["history"] = ["2,2", "0,0"]  # a jump: breaks the motion rule
    refused = api.request(
        "POST", "/v1/evaluate", json={"problem": bad, "trajectories": trajectories}, headers=ADMIN
    )
    body = problem_of(refused, 422, "validation-error")
    assert any(issue["path"].startswith("problem.agents[1].history") for issue in body["errors"]), body
