"""The REST API against a real server (uvicorn + 2 worker processes + a SQLite file), driven with httpx."""

from __future__ import annotations

import base64
import json
import time
from typing import Any

import httpx
import pytest

from service.http.app import openapi_document
from tests.service.conftest import (
    Server,
    case_study,
    finished,
    long_problem,
    tiny_problem,
    wait_for,
)

PROBLEM_TYPE = "https://catplan.dev/problems/"


def assert_problem(response: httpx.Response, status: int, slug: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json"), response.headers
    body: dict[str, Any] = response.json()
    assert body["type"] == PROBLEM_TYPE + slug, body
    assert body["status"] == status
    assert body["title"] and body["detail"]
    assert "Traceback" not in response.text
    return body


# -- the whole lifecycle -------------------------------------------------------------------------------------


@pytest.mark.processes
def test_case_study_lifecycle(shared_server: Server) -> None:
    with shared_server.client() as client:
        response = client.post("/v1/jobs", json=case_study(3))
        assert response.status_code == 202, response.text
        job = response.json()
        assert response.headers["location"] == f"/v1/jobs/{job['id']}"
        assert job["status"] in ("queued", "running")
        assert job["links"]["plan"] == f"/v1/jobs/{job['id']}/plan"

        done = wait_for(client, job["id"], finished)
        assert done["status"] == "succeeded", done
        assert done["attempts"] == 1
        assert done["objective"] == 140 and done["plan_status"] == "optimal"
        assert done["started_at"] >= done["created_at"] and done["finished_at"] >= done["started_at"]
        assert done["progress"]["objective"] == 140

        plan = client.get(f"/v1/jobs/{job['id']}/plan").json()
        assert plan["objective"] == 140
        assert [a["id"] for a in plan["agents"]] == ["aerial1", "ground1", "ground2"]
        assert all(a["satisfied"] for a in plan["agents"])
        assert all(len(a["trajectory"]) == plan["horizon"] + 1 for a in plan["agents"])

        # The stored plan passes the reference evaluator, through the API's own /v1/evaluate.
        body = {"problem": case_study(3), "trajectories": {a["id"]: a["trajectory"] for a in plan["agents"]}}
        scored = client.post("/v1/evaluate", json=body)
        assert scored.status_code == 200, scored.text
        assert scored.json()["objective"] == 140

        listed = client.get("/v1/jobs", params={"status": "succeeded"}).json()
        assert job["id"] in [j["id"] for j in listed["items"]]

    rows = shared_server.query(
        "SELECT agent_id, satisfied, motion_cost, performance, nodes FROM trajectories WHERE job_id = ?"
        " ORDER BY agent_index",
        job["id"],
    )
    assert [r[0] for r in rows] == ["aerial1", "ground1", "ground2"]
    by_agent = {a["id"]: a for a in plan["agents"]}
    for agent_id, satisfied, motion, performance, nodes in rows:
        assert bool(satisfied) and motion == by_agent[agent_id]["motion_cost"]
        assert performance == by_agent[agent_id]["performance"]
        assert json.loads(nodes) == by_agent[agent_id]["trajectory"]


@pytest.mark.processes
def test_wait_returns_the_finished_job(shared_server: Server) -> None:
    with shared_server.client() as client:
        response = client.post("/v1/jobs", params={"wait": 30}, json=tiny_problem(1))
    assert response.status_code == 200, response.text
    assert response.json()["status"] == "succeeded"
    assert response.json()["objective"] == 11 - 2  # M = 11, two moves to the Goal


@pytest.mark.processes
def test_a_horizon_60_problem_without_m_is_solved_with_m_61(shared_server: Server) -> None:
    problem = tiny_problem()
    problem["agents"][0]["task"] = "F[0,60] <Goal>"
    del problem["options"]["M"]
    with shared_server.client() as client:
        job = client.post("/v1/jobs", params={"wait": 30}, json=problem).json()
        assert job["status"] == "succeeded", job
        plan = client.get(f"/v1/jobs/{job['id']}/plan").json()
    assert plan["horizon"] == 60 and plan["M"] == 61 and plan["objective"] == 61 - 2


@pytest.mark.processes
def test_wait_is_capped_by_the_server(shared_server: Server) -> None:
    """max_wait_s is 3 here: a long job with wait=1000 comes back unfinished (202) after about 3 s."""
    with shared_server.client(timeout=60) as client:
        started = time.monotonic()
        response = client.post("/v1/jobs", params={"wait": 1000}, json=long_problem(30))
        waited = time.monotonic() - started
        assert response.status_code == 202, response.text
        assert 2.9 <= waited < 6, waited
        assert response.json()["status"] in ("queued", "running")
        client.delete(f"/v1/jobs/{response.json()['id']}")
        wait_for(client, response.json()["id"], finished)


# -- idempotency ---------------------------------------------------------------------------------------------


@pytest.mark.processes
def test_idempotency_key(shared_server: Server) -> None:
    with shared_server.client() as client:
        key = {"Idempotency-Key": f"key-{time.time_ns()}"}
        first = client.post("/v1/jobs", json=tiny_problem(2), headers=key)
        assert first.status_code == 202
        # The same body, even with keys in another order and other whitespace, is the same job.
        same = json.dumps(dict(reversed(list(tiny_problem(2).items()))), indent=3)
        again = client.post("/v1/jobs", content=same, headers={**key, "Content-Type": "application/json"})
        assert again.status_code in (200, 202)
        assert again.json()["id"] == first.json()["id"]
        assert again.headers["idempotent-replayed"] == "true"

        other = client.post("/v1/jobs", json=tiny_problem(3), headers=key)
        body = assert_problem(other, 422, "idempotency-conflict")
        assert body["job_id"] == first.json()["id"]

        # Without the key the same body is a new job.
        fresh = client.post("/v1/jobs", json=tiny_problem(2))
        assert fresh.json()["id"] != first.json()["id"]
    count = shared_server.query("SELECT count(*) FROM jobs WHERE idempotency_key = ?", key["Idempotency-Key"])
    assert count == [(1,)]


# -- cancel --------------------------------------------------------------------------------------------------


@pytest.mark.processes
@pytest.mark.timing
def test_cancel_a_running_job_keeps_its_best_plan(shared_server: Server) -> None:
    with shared_server.client() as client:
        job = client.post("/v1/jobs", json=long_problem(60)).json()
        running = wait_for(
            client,
            job["id"],
            lambda j: j["status"] == "running" and (j["progress"] or {}).get("objective") is not None,
            timeout=60,
        )
        assert_problem(client.get(f"/v1/jobs/{job['id']}/plan"), 409, "plan-not-available")

        asked = time.monotonic()
        response = client.delete(f"/v1/jobs/{job['id']}")
        assert response.status_code == 202, response.text
        assert response.json()["cancel_requested"] is True
        done = wait_for(client, job["id"], finished, timeout=10)
        took = time.monotonic() - asked
        assert done["status"] == "cancelled"
        assert took < 2.0, f"the running solve took {took:.2f} s to stop"

        plan = client.get(f"/v1/jobs/{job['id']}/plan")
        assert plan.status_code == 200, plan.text
        assert plan.json()["status"] == "feasible"
        assert plan.json()["objective"] >= running["progress"]["objective"]
        assert plan.json()["objective"] == done["objective"]
        # Cancelling again changes nothing.
        again = client.delete(f"/v1/jobs/{job['id']}")
        assert again.status_code == 200 and again.json()["status"] == "cancelled"


@pytest.mark.processes
def test_cancel_a_queued_job_at_once(server_factory: Any) -> None:
    server = server_factory(workers=0)
    with server.client() as client:
        job = client.post("/v1/jobs", json=tiny_problem(4)).json()
        response = client.delete(f"/v1/jobs/{job['id']}")
        assert response.status_code == 200
        assert response.json()["status"] == "cancelled"
        assert client.get(f"/v1/jobs/{job['id']}").json()["status"] == "cancelled"
        assert_problem(client.get(f"/v1/jobs/{job['id']}/plan"), 409, "plan-not-available")


@pytest.mark.processes
def test_cancel_a_finished_job_is_a_conflict(shared_server: Server) -> None:
    with shared_server.client() as client:
        job = client.post("/v1/jobs", params={"wait": 20}, json=tiny_problem(5)).json()
        assert job["status"] == "succeeded"
        body = assert_problem(client.delete(f"/v1/jobs/{job['id']}"), 409, "job-finished")
        assert body["job_id"] == job["id"]
        assert client.get(f"/v1/jobs/{job['id']}/plan").status_code == 200


# -- server-sent events --------------------------------------------------------------------------------------


def read_events(response: httpx.Response, limit: float = 30.0) -> tuple[list[dict[str, Any]], list[str]]:
    """Parse an SSE stream into events (id, event, data) and the comment lines, until it ends."""
    events: list[dict[str, Any]] = []
    comments: list[str] = []
    current: dict[str, Any] = {}
    deadline = time.monotonic() + limit
    for line in response.iter_lines():
        if time.monotonic() > deadline:
            raise AssertionError("event stream did not end")
        if line.startswith(":"):
            comments.append(line)
        elif line == "":
            if "event" in current:
                events.append(current)
            current = {}
        else:
            name, _, value = line.partition(": ")
            current[name] = json.loads(value) if name == "data" else value
    return events, comments


@pytest.mark.processes
def test_events_stream_and_resume(shared_server: Server) -> None:
    with shared_server.client() as client:
        job = client.post("/v1/jobs", json=long_problem(5)).json()
        received = time.monotonic()
        with client.stream("GET", f"/v1/jobs/{job['id']}/events") as response:
            assert response.status_code == 200
            assert response.headers["content-type"].startswith("text/event-stream")
            events, comments = read_events(response)
            wall = time.monotonic() - received

        ids = [int(e["id"]) for e in events]
        assert ids == list(range(1, len(ids) + 1))
        kinds = [e["event"] for e in events]
        assert kinds[0] == "status" and events[0]["data"]["status"] == "queued"
        assert {"status": "running", "attempt": 1} in [e["data"] for e in events if e["event"] == "status"]
        assert kinds[-1] == "end" and events[-1]["data"]["status"] == "succeeded"
        assert kinds.count("end") == 1
        progress = [e for e in events if e["event"] == "progress"]
        assert progress, kinds
        assert all(e["data"]["objective"] is not None for e in progress)
        # Incumbents at most about once a second (progress_interval_s = 1).
        assert len(progress) <= wall + 2
        assert comments, "expected keep-alive comments (sse_keepalive_s = 0.5) during a 5 s solve"

        # Resume after event 2: the stream goes on from event 3 and ends the same way.
        headers = {"Last-Event-ID": "2"}
        with client.stream("GET", f"/v1/jobs/{job['id']}/events", headers=headers) as response:
            resumed, _ = read_events(response)
        assert [int(e["id"]) for e in resumed] == ids[2:]
        assert resumed == events[2:]

        # Resuming after the end returns at once with nothing more.
        headers = {"Last-Event-ID": str(ids[-1])}
        with client.stream("GET", f"/v1/jobs/{job['id']}/events", headers=headers) as response:
            after_end, _ = read_events(response, limit=5)
        assert after_end == []


@pytest.mark.processes
def test_events_of_an_unknown_job_is_404(shared_server: Server) -> None:
    with shared_server.client() as client:
        assert_problem(client.get("/v1/jobs/nope/events"), 404, "job-not-found")


# -- bad requests --------------------------------------------------------------------------------------------

BAD_AGENT = {"id": "a", "capabilities": [], "start": "9,9", "task": "F[0,2] <Goal"}
BAD_STEP = {"a": ["0,0", "0,2", "0,2"]}
VALIDATION = (422, "validation-error")


def raw(body: bytes | Any, media_type: str = "application/json") -> dict[str, Any]:
    return {"content": body, "headers": {"content-type": media_type}}


def chunked(total: int) -> Any:
    """A JSON body of about ``total`` bytes sent in chunks, without a Content-Length.

    A list, not an iterator: the table runs once per engine, and an iterator is empty the second time.
    """
    half = b"1," * (total // 4)
    return [b"[" + half, half + b"1]"]


def cursor_of(created: str, job_id: Any) -> str:
    """``GET /v1/jobs`` with a cursor made by hand the way the server makes its own (a lone surrogate in the
    id goes in as its JSON escape, as a client may write it)."""
    text = json.dumps([created, job_id])
    return "/v1/jobs?cursor=" + base64.urlsafe_b64encode(text.encode()).decode().rstrip("=")


BAD_REQUESTS: list[tuple[str, str, str, dict[str, Any], tuple[int, str]]] = [
    # (id, method, path, httpx request arguments, (expected status, problem type))
    ("malformed-json", "POST", "/v1/jobs", raw(b'{"agents": ['), (400, "malformed-json")),
    ("not-an-object", "POST", "/v1/jobs", {"json": [1, 2, 3]}, VALIDATION),
    ("missing-fields", "POST", "/v1/jobs", {"json": {"agents": []}}, VALIDATION),
    ("unknown-field", "POST", "/v1/jobs", {"json": {**tiny_problem(), "colour": "red"}}, VALIDATION),
    ("semantic", "POST", "/v1/jobs", {"json": {**tiny_problem(), "agents": [BAD_AGENT]}}, VALIDATION),
    ("M-too-small", "POST", "/v1/jobs", {"json": case_study(3, M=5)}, VALIDATION),
    ("wrong-media-type", "POST", "/v1/jobs", raw(b"x", "text/plain"), (415, "unsupported-media-type")),
    ("form-media-type", "POST", "/v1/validate", {"data": {"a": "b"}}, (415, "unsupported-media-type")),
    ("too-large", "POST", "/v1/jobs", {"json": {"pad": "x" * 70_000}}, (413, "payload-too-large")),
    ("too-large-chunked", "POST", "/v1/validate", raw(chunked(80_000)), (413, "payload-too-large")),
    ("unknown-job", "GET", "/v1/jobs/00000000-0000-0000-0000-000000000000", {}, (404, "job-not-found")),
    ("unknown-job-plan", "GET", "/v1/jobs/nope/plan", {}, (404, "job-not-found")),
    ("unknown-job-cancel", "DELETE", "/v1/jobs/nope", {}, (404, "job-not-found")),
    ("unknown-route", "GET", "/v1/nothing", {}, (404, "not-found")),
    ("method", "PUT", "/v1/jobs", {"json": {}}, (405, "method-not-allowed")),
    ("bad-status-filter", "GET", "/v1/jobs?status=done", {}, VALIDATION),
    ("bad-limit", "GET", "/v1/jobs?limit=0", {}, VALIDATION),
    ("bad-cursor", "GET", "/v1/jobs?cursor=not-a-cursor", {}, VALIDATION),
    # Cursors are the client's text: crafted ones answered 500 (a time leaving the calendar in UTC, an id the
    # database driver cannot encode) and the connection was dropped after it.
    ("cursor-past-the-calendar", "GET", cursor_of("9999-12-31T23:59:59-14:00", "x"), {}, VALIDATION),
    ("cursor-lone-surrogate", "GET", cursor_of("2026-12-24T14:22:52+00:00", "\ud800"), {}, VALIDATION),
    ("cursor-no-zone", "GET", cursor_of("2026-12-24T14:22:52", "x"), {}, VALIDATION),
    ("cursor-number-id", "GET", cursor_of("2026-12-24T14:22:52+00:00", 7), {}, VALIDATION),
    ("audit-before-past-64-bits", "GET", f"/v1/audit?before={2**64}", {}, VALIDATION),
    (
        "empty-idempotency-key",
        "POST",
        "/v1/jobs",
        {"json": tiny_problem(), "headers": {"Idempotency-Key": ""}},
        VALIDATION,
    ),
    ("negative-wait", "POST", "/v1/jobs?wait=-1", {"json": tiny_problem()}, VALIDATION),
    ("bad-last-event-id", "GET", "/v1/jobs/x/events", {"headers": {"Last-Event-ID": "abc"}}, VALIDATION),
    (
        "evaluate-bad-problem",
        "POST",
        "/v1/evaluate",
        {"json": {"problem": {**tiny_problem(), "agents": [BAD_AGENT]}, "trajectories": {}}},
        VALIDATION,
    ),
    (
        "evaluate-bad-step",
        "POST",
        "/v1/evaluate",
        {"json": {"problem": tiny_problem(), "trajectories": BAD_STEP}},
        (422, "trajectory-error"),
    ),
    ("validate-malformed", "POST", "/v1/validate", raw(b"{"), (400, "malformed-json")),
]


@pytest.mark.processes
@pytest.mark.parametrize(
    ("method", "path", "kwargs", "expected"),
    [case[1:] for case in BAD_REQUESTS],
    ids=[case[0] for case in BAD_REQUESTS],
)
def test_bad_requests(
    shared_server: Server, method: str, path: str, kwargs: dict[str, Any], expected: tuple[int, str]
) -> None:
    status, slug = expected
    with shared_server.client() as client:
        response = client.request(method, path, **kwargs)
    body = assert_problem(response, status, slug)
    assert body["instance"] == path.split("?")[0]
    if status == 422 and slug in ("validation-error", "trajectory-error"):
        assert body["errors"], body
        assert all(e["path"] and e["message"] for e in body["errors"])
    if status == 405:
        assert "POST" in response.headers["allow"]


@pytest.mark.processes
def test_validation_errors_name_fields_and_formula_positions(shared_server: Server) -> None:
    with shared_server.client() as client:
        response = client.post("/v1/jobs", json={**tiny_problem(), "agents": [BAD_AGENT]})
    errors = {e["path"]: e for e in assert_problem(response, 422, "validation-error")["errors"]}
    assert "unknown node '9,9'" in errors["agents[0].start"]["message"]
    assert errors["agents[0].task"]["position"] == len("F[0,2] <Goal")
    assert "^" in errors["agents[0].task"]["snippet"]


@pytest.mark.processes
def test_a_submission_gets_every_error_at_once_in_plain_words(shared_server: Server) -> None:
    problem = tiny_problem()
    problem["agents"] = [{"id": "a", "task": "F[0,2] (<Goal>"}, {"id": "b", "start": "9,9", "task": "true"}]
    problem["options"] = {"time_limit": 5}
    with shared_server.client() as client:
        response = client.post("/v1/jobs", params={"wait": -1}, json=problem)
        errors = {
            e["path"]: e["message"] for e in assert_problem(response, 422, "validation-error")["errors"]
        }
        assert errors == {
            "query.wait": "Input should be greater than or equal to 0",
            "agents[0].start": "required field is missing",
            "agents[0].task": "unexpected end of input: expected an operator or ')'",
            "agents[1].start": "unknown node '9,9'",
            "options.time_limit": "unknown field 'time_limit': did you mean 'time_limit_s'?",
        }
        both = tiny_problem()
        both["environment"]["graph"] = {"nodes": ["x"]}
        errors = assert_problem(client.post("/v1/jobs", json=both), 422, "validation-error")["errors"]
        assert [(e["path"], e["message"]) for e in errors] == [
            ("environment", "give exactly one of 'grid' or 'graph'")
        ]
        body = {"problem": {**tiny_problem(), "options": {"time_limit": 5}}, "trajectories": {}}
        errors = assert_problem(client.post("/v1/evaluate", json=body), 422, "validation-error")["errors"]
        assert [(e["path"], e["message"]) for e in errors] == [
            ("problem.options.time_limit", "unknown field 'time_limit': did you mean 'time_limit_s'?")
        ]


@pytest.mark.processes
def test_a_quoted_number_or_a_number_for_a_boolean_is_refused_on_every_route(shared_server: Server) -> None:
    """The problem format's numbers and booleans take JSON numbers and booleans only: ``"M": "50"`` was
    solved as 50, ``"M": true`` as M = 1 and ``"collaboration": "no"`` as false. Refused now on every route
    that reads a problem or an observation, each value named, and nothing is stored."""
    problem = tiny_problem()
    problem["options"] = {"M": "50", "collaboration": "no", "time_limit_s": True}
    expected = [
        ("options.collaboration", "Input should be true or false, not a string"),
        ("options.time_limit_s", "Input should be a number, not a boolean"),
        ("options.M", "Input should be an integer, not a string"),
    ]
    with shared_server.client() as client:
        parent = client.post("/v1/jobs?wait=20", json=tiny_problem(8)).json()
        assert parent["status"] == "succeeded", parent
        before = [job["id"] for job in client.get("/v1/jobs", params={"limit": 200}).json()["items"]]
        errors = assert_problem(client.post("/v1/jobs", json=problem), 422, "validation-error")["errors"]
        assert [(e["path"], e["message"]) for e in errors] == expected
        result = client.post("/v1/validate", json=problem).json()
        assert result["valid"] is False
        assert [(e["path"], e["message"]) for e in result["errors"]] == expected
        body = {"problem": problem, "trajectories": {}}
        errors = assert_problem(client.post("/v1/evaluate", json=body), 422, "validation-error")["errors"]
        assert [(e["path"], e["message"]) for e in errors] == [("problem." + p, m) for p, m in expected]
        replan = {"observation": {"time": "1"}, "options": {"random_seed": False}}
        response = client.post(f"/v1/jobs/{parent['id']}/replan", json=replan)
        errors = assert_problem(response, 422, "validation-error")["errors"]
        assert [(e["path"], e["message"]) for e in errors] == [
            ("observation.time", "Input should be an integer, not a string"),
            ("options.random_seed", "Input should be an integer, not a boolean"),
        ]
        assert [job["id"] for job in client.get("/v1/jobs", params={"limit": 200}).json()["items"]] == before


@pytest.mark.processes
def test_evaluate_error_paths_point_into_the_request(shared_server: Server) -> None:
    with shared_server.client() as client:
        body = {"problem": tiny_problem(), "trajectories": BAD_STEP}
        errors = assert_problem(client.post("/v1/evaluate", json=body), 422, "trajectory-error")["errors"]
        assert errors[0]["path"] == "trajectories.a[1]"
        body = {"problem": {**tiny_problem(), "agents": [BAD_AGENT]}, "trajectories": {}}
        errors = assert_problem(client.post("/v1/evaluate", json=body), 422, "validation-error")["errors"]
        assert "problem.agents[0].start" in [e["path"] for e in errors]
        # Every error of the problem at once, as /v1/validate gives them: "M": true alone was answered, the
        # unknown start hidden behind it; the trajectories' own error is kept beside them.
        problem = {**tiny_problem(), "agents": [{**BAD_AGENT, "task": "true"}], "options": {"M": True}}
        validated = client.post("/v1/validate", json=problem).json()["errors"]
        assert [e["path"] for e in validated] == ["agents[0].start", "options.M"]
        mixed: dict[str, Any] = {"problem": problem, "trajectories": 5}
        errors = assert_problem(client.post("/v1/evaluate", json=mixed), 422, "validation-error")["errors"]
        assert [e["path"] for e in errors] == ["trajectories", "problem.agents[0].start", "problem.options.M"]
        assert [e["message"] for e in errors[1:]] == [e["message"] for e in validated]
        # An error of the whole problem is at `problem`, as when pydantic has nothing to say (not at
        # `problem.(root)`): 64 agents on a 100 x 100 grid pass the cells' limit.
        crowd = {**tiny_problem(), "environment": {"grid": {"rows": 100, "cols": 100}, "labels": {}}}
        crowd["agents"] = [{"id": f"a{i}", "start": "0,0", "task": "F[0,40] <Goal>"} for i in range(64)]
        alone = {"problem": crowd, "trajectories": {}}
        errors = assert_problem(client.post("/v1/evaluate", json=alone), 422, "validation-error")["errors"]
        cells = [e for e in errors if "exceeds the limit" in e["message"]]
        assert [e["path"] for e in cells] == ["problem"], errors
        crowd["options"] = {"M": True}
        errors = assert_problem(client.post("/v1/evaluate", json=alone), 422, "validation-error")["errors"]
        assert [e["path"] for e in errors if "exceeds the limit" in e["message"]] == ["problem"], errors


@pytest.mark.processes
def test_a_body_without_content_type_is_refused_on_every_route(shared_server: Server) -> None:
    """A body must be declared JSON: with no Content-Type (what a browser's cross-site fetch() of an untyped
    body sends, with no CORS preflight) or another media type, every route that reads a body answers 415
    and stores nothing. Before, the routes with a body model answered 422 "(root): Input should be a valid
    dictionary" and /v1/validate read the body as JSON."""
    with shared_server.client() as client:
        parent = client.post("/v1/jobs?wait=20", json=tiny_problem(7)).json()
        assert parent["status"] == "succeeded", parent
        before = [job["id"] for job in client.get("/v1/jobs", params={"limit": 200}).json()["items"]]
        routes = ["/v1/jobs", f"/v1/jobs/{parent['id']}/replan", "/v1/evaluate", "/v1/validate", "/v1/keys"]
        for path in routes:
            untyped = client.post(path, content=json.dumps(tiny_problem()).encode())
            assert "content-type" not in untyped.request.headers  # httpx names no type for raw content
            detail = assert_problem(untyped, 415, "unsupported-media-type")["detail"]
            assert "this request has none" in detail, (path, detail)
            response = client.post(path, **raw(json.dumps(tiny_problem()).encode(), "text/plain"))
            assert "not 'text/plain'" in assert_problem(response, 415, "unsupported-media-type")["detail"]
        assert [job["id"] for job in client.get("/v1/jobs", params={"limit": 200}).json()["items"]] == before


@pytest.mark.processes
def test_head_is_get_without_a_body_and_a_405_names_every_method_of_the_path(shared_server: Server) -> None:
    """``HEAD /healthz`` (a load balancer's probe) answered 405, and a 405 named the methods of the first
    route its path matched: ``Allow: POST`` on /v1/jobs, whose GET lists the jobs; GET on /v1/jobs/{id},
    whose DELETE cancels. A stream (the events) takes no HEAD: it would hold the connection for nothing."""
    with shared_server.client() as client:
        job = client.post("/v1/jobs?wait=20", json=tiny_problem(9)).json()
        for path in ("/healthz", f"/v1/jobs/{job['id']}/plan", "/v1/examples", "/"):
            got, head = client.get(path), client.head(path)
            assert (head.status_code, head.content) == (got.status_code, b""), path
            assert head.headers["content-type"] == got.headers["content-type"], path
            assert head.headers["content-length"] == str(len(got.content)), path
        assert client.head("/v1/jobs").status_code == 200
        assert client.head("/v1/jobs/nope").status_code == 404
        for method, path, allowed in [
            ("PATCH", "/v1/jobs", "GET, HEAD, POST"),
            ("PUT", f"/v1/jobs/{job['id']}", "DELETE, GET, HEAD"),
            ("HEAD", f"/v1/jobs/{job['id']}/events", "GET"),
            ("PUT", "/healthz", "GET, HEAD"),
        ]:
            response = client.request(method, path)
            assert response.status_code == 405, (method, path, response.text)
            assert response.headers["allow"] == allowed, (method, path)
    with shared_server.client(auth=False) as anonymous:  # HEAD is guarded as GET is
        assert anonymous.head("/v1/jobs").status_code == 401
        assert anonymous.head("/healthz").status_code == 200


@pytest.mark.processes
def test_unauthenticated_requests_are_refused(shared_server: Server) -> None:
    with shared_server.client(auth=False) as client:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic czNjcmV0LXRva2Vu"}):
            response = client.post("/v1/jobs", json=tiny_problem(), headers=headers)
            assert_problem(response, 401, "unauthorized")
            assert response.headers["www-authenticate"].startswith("Bearer")
        # A too-large body without credentials is refused as unauthenticated, without being read.
        assert_problem(client.post("/v1/jobs", content=b"x" * 100_000), 401, "unauthorized")
        # Probes stay open; /metrics needs the admin token by default (CATPLAN_METRICS_ACCESS, issue 16).
        assert client.get("/healthz").status_code == 200
        assert client.get("/readyz").status_code == 200
        assert_problem(client.get("/metrics"), 401, "unauthorized")
    count = shared_server.query("SELECT count(*) FROM jobs")[0][0]
    with shared_server.client(auth=False) as client:
        client.post("/v1/jobs", json=tiny_problem(), headers={"Authorization": "Bearer s3cret-tokeX"})
    assert shared_server.query("SELECT count(*) FROM jobs")[0][0] == count


# -- validate, operations, documents -------------------------------------------------------------------------


@pytest.mark.processes
def test_validate(shared_server: Server) -> None:
    with shared_server.client() as client:
        good = client.post("/v1/validate", json=case_study(3)).json()
        assert good == {"valid": True, "errors": [], "warnings": [], "horizon": 10}
        bad = client.post("/v1/validate", json={**tiny_problem(), "agents": [BAD_AGENT]})
        assert bad.status_code == 200
        assert bad.json()["valid"] is False
        assert {e["path"] for e in bad.json()["errors"]} == {"agents[0].start", "agents[0].task"}
        warned = tiny_problem()
        warned["agents"][0]["task"] = "F[0,2] <Nowhere>"
        result = client.post("/v1/validate", json=warned).json()
        assert result["valid"] is True
        assert result["warnings"] and "Nowhere" in result["warnings"][0]["message"]
        assert client.post("/v1/validate", json=[1]).json()["valid"] is False
        # In JSON's words ("not NoneType", "not str" before).
        for body, kind in (("null", "null"), ('"x"', "a string"), ("[1]", "a list"), ("3", "a number")):
            headers = {"Content-Type": "application/json"}
            result = client.post("/v1/validate", content=body.encode(), headers=headers).json()
            assert result["errors"] == [
                {
                    "path": "(root)",
                    "message": f"a problem is a JSON object, not {kind}",
                    "position": None,
                    "snippet": None,
                }
            ], result
        # Errors of every kind and the warnings, in one answer; no library prefix on any message.
        mixed = tiny_problem()
        mixed["agents"] = [BAD_AGENT, {"id": "b", "task": "F[0,2] <Nowhere>"}]
        mixed["options"] = {"time_limit": 5}
        result = client.post("/v1/validate", json=mixed).json()
        assert result["valid"] is False
        errors = {e["path"]: e["message"] for e in result["errors"]}
        assert set(errors) == {"agents[0].start", "agents[0].task", "agents[1].start", "options.time_limit"}
        assert errors["agents[1].start"] == "required field is missing"
        assert errors["options.time_limit"] == "unknown field 'time_limit': did you mean 'time_limit_s'?"
        assert [w["path"] for w in result["warnings"]] == ["agents[1].task"]
    assert shared_server.query("SELECT count(*) FROM jobs WHERE request LIKE '%Nowhere%'") == [(0,)]


@pytest.mark.processes
def test_health_readiness_metrics(shared_server: Server) -> None:
    with shared_server.client() as client:
        assert client.get("/healthz").json() == {"status": "ok"}
        ready = client.get("/readyz").json()
        assert ready["status"] == "ready" and ready["database"] is True and ready["workers"] == 2
        client.post("/v1/jobs", params={"wait": 20}, json=tiny_problem(6))
        text = client.get("/metrics").text
    lines = text.splitlines()
    succeeded = next(line for line in lines if line.startswith('catplan_jobs{status="succeeded"}'))
    assert int(succeeded.split()[-1]) >= 1
    assert any(line.startswith("catplan_queue_depth ") for line in lines)
    assert "catplan_workers_alive 2" in lines
    count = next(line for line in lines if line.startswith("catplan_solve_seconds_count"))
    inf = next(line for line in lines if line.startswith('catplan_solve_seconds_bucket{le="+Inf"}'))
    assert int(count.split()[-1]) == int(inf.split()[-1]) >= 1
    assert any(
        line.startswith('catplan_http_requests_total{method="POST",route="/v1/jobs",status="200"}')
        for line in lines
    )


@pytest.mark.processes
def test_served_openapi_equals_the_printed_document(shared_server: Server) -> None:
    with shared_server.client() as client:
        served = client.get("/openapi.json").json()
    assert served == openapi_document()


@pytest.mark.processes
def test_request_ids(shared_server: Server) -> None:
    with shared_server.client() as client:
        given = client.get("/v1/jobs/nope", headers={"X-Request-ID": "abc-123"})
        assert given.headers["x-request-id"] == "abc-123"
        assert given.json()["request_id"] == "abc-123"
        made = client.get("/healthz", headers={"X-Request-ID": "bad id with spaces"})
        assert (
            made.headers["x-request-id"] != "bad id with spaces" and len(made.headers["x-request-id"]) == 32
        )


@pytest.mark.processes
def test_list_jobs_pages_newest_first(shared_server: Server) -> None:
    with shared_server.client() as client:
        for tag in range(100, 105):
            client.post("/v1/jobs", json=tiny_problem(tag))
        seen: list[str] = []
        created: list[str] = []
        cursor = None
        while True:
            params: dict[str, Any] = {"limit": 3}
            if cursor:
                params["cursor"] = cursor
            page = client.get("/v1/jobs", params=params).json()
            assert len(page["items"]) <= 3
            seen += [j["id"] for j in page["items"]]
            created += [j["created_at"] for j in page["items"]]
            cursor = page["next_cursor"]
            if cursor is None:
                break
    total = shared_server.query("SELECT count(*) FROM jobs")[0][0]
    assert len(seen) == len(set(seen)) == total
    assert created == sorted(created, reverse=True)
