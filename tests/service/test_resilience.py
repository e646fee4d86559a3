"""What the queue guarantees under failure, against real processes: a worker killed with SIGKILL mid-solve,
the API stopped and restarted (gracefully and with SIGKILL) with jobs queued and running, and 200 concurrent
submissions. Every accepted job must finish exactly once, with a plan that passes the reference evaluator.

The kill -9 and restart scenarios run on SQLite here; on PostgreSQL they are exercised at scale by
``test_many_hosts.py``. The 200 concurrent submissions and the workers-only deployment run on both engines.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from planner.instances import team_problem
from tests.conftest import EXPECTED, ROOT
from tests.service.conftest import (
    ENGINES,
    FAST_ENV,
    Server,
    alive,
    case_study,
    children_of,
    finished,
    long_problem,
    start_server,
    tiny_problem,
    wait_for,
)


def lease_owner_pid(server: Server, job_id: str) -> int:
    (owner,) = server.query("SELECT lease_owner FROM jobs WHERE id = ?", job_id)[0]
    assert owner, f"job {job_id} has no lease owner"
    return int(owner.split(":")[1])  # worker ids are host:pid:random


def assert_finished_once(server: Server, job_id: str) -> None:
    ends = server.query("SELECT count(*) FROM job_events WHERE job_id = ? AND type = 'end'", job_id)
    assert ends == [(1,)], f"job {job_id} has {ends[0][0]} end events"
    (agents,) = server.query(
        "SELECT count(*), count(DISTINCT agent_id) FROM trajectories WHERE job_id = ?", job_id
    )
    assert agents[0] == agents[1], f"job {job_id} has duplicate trajectory rows"


def assert_plan_passes_the_evaluator(
    client: httpx.Client, job_id: str, problem: dict[str, Any]
) -> dict[str, Any]:
    plan: dict[str, Any] = client.get(f"/v1/jobs/{job_id}/plan").json()
    body = {"problem": problem, "trajectories": {a["id"]: a["trajectory"] for a in plan["agents"]}}
    scored = client.post("/v1/evaluate", json=body)
    assert scored.status_code == 200, scored.text
    assert scored.json()["objective"] == plan["objective"]
    assert [a["satisfied"] for a in scored.json()["agents"]] == [a["satisfied"] for a in plan["agents"]]
    return plan


def test_kill_9_of_a_worker_mid_solve(server_factory: Callable[..., Server]) -> None:
    """One worker: the supervisor restarts it, and the new one reclaims the job once the lease expires."""
    server = server_factory(workers=1)
    # Each attempt runs at most 4 s (the time limit), however fast or loaded the machine is.
    problem = case_study(5, time_limit_s=4)
    with server.client() as client:
        job = client.post("/v1/jobs", json=problem).json()
        wait_for(client, job["id"], lambda j: j["status"] == "running", timeout=30)
        time.sleep(0.3)
        victim = lease_owner_pid(server, job["id"])
        assert victim in server.worker_pids()
        os.kill(victim, signal.SIGKILL)
        killed_at = time.monotonic()

        during = client.get(f"/v1/jobs/{job['id']}").json()
        assert during["status"] == "running" and during["attempts"] == 1, (
            f"the job was no longer running when its worker was killed: {during}"
        )
        done = wait_for(client, job["id"], finished, timeout=90)
        assert done["status"] == "succeeded", done
        assert done["attempts"] == 2
        optimum = EXPECTED["case_study_5_agents_cat.json"]["objective"]
        assert done["objective"] <= optimum
        assert done["plan_status"] != "optimal" or done["objective"] == optimum
        assert time.monotonic() - killed_at > 1.5  # not before the 2 s lease expired
        plan = assert_plan_passes_the_evaluator(client, job["id"], problem)
        assert len(plan["agents"]) == 5

    assert not alive(victim)
    replacement = server.worker_pids()
    assert len(replacement) == 1 and replacement[0] != victim
    assert_finished_once(server, job["id"])
    statuses = server.query("SELECT data FROM job_events WHERE job_id = ? AND type = 'status'", job["id"])
    assert sum('"reclaimed":true' in data for (data,) in statuses) == 1

    # SIGTERM instead: the worker stops the solve and gives the job back at once (no lease to wait out),
    # then exits; the supervisor starts a new one, which solves the job as its first attempt.
    with server.client() as client:
        job = client.post("/v1/jobs", json=problem).json()
        wait_for(client, job["id"], lambda j: j["status"] == "running", timeout=30)
        worker = lease_owner_pid(server, job["id"])
        os.kill(worker, signal.SIGTERM)
        released = wait_for(client, job["id"], lambda j: j["status"] != "running", timeout=5)
        assert released["status"] == "queued" and released["attempts"] == 0, released
        done = wait_for(client, job["id"], finished, timeout=90)
        assert done["status"] == "succeeded" and done["attempts"] == 1, done
    assert not alive(worker)
    assert_finished_once(server, job["id"])


def test_sigterm_during_a_two_thread_solve_releases_the_job_at_once(
    server_factory: Callable[..., Server],
) -> None:
    """With two CP-SAT workers the worker's main thread is inside CP-SAT's C++ search for the whole solve, and
    a Python signal handler runs only there: a SIGTERM waited for the solve's end (30 s here), past the
    supervisor's grace (5 s), so the worker was killed with its attempt spent. Taken by a thread of its own,
    the signal stops the solve at once and the job goes back to the queue without spending an attempt."""
    server = server_factory(workers=1, env={"CATPLAN_MAX_SOLVER_THREADS": "2"})
    problem = team_problem(10, 20, 20, seed=0)  # not proven in 30 s (bench/README.md)
    problem["options"] = {**problem.get("options", {}), "time_limit_s": 30, "num_workers": 2}
    with server.client() as client:
        job = client.post("/v1/jobs", json=problem).json()
        searching = wait_for(
            client, job["id"], lambda j: j["status"] != "queued" and j["progress"] is not None, timeout=60
        )
        assert searching["status"] == "running", searching
        worker = lease_owner_pid(server, job["id"])
        os.kill(worker, signal.SIGTERM)
        released = wait_for(client, job["id"], lambda j: j["status"] != "running" or j["attempts"] != 1, 8)
        assert released["status"] == "queued" and released["attempts"] == 0, released
        # The next worker takes it as its first attempt; a cancel ends the test without its 30 s.
        wait_for(client, job["id"], lambda j: j["status"] == "running", timeout=60)
        assert client.delete(f"/v1/jobs/{job['id']}").status_code in (200, 202)
        done = wait_for(client, job["id"], finished, timeout=30)
        assert done["status"] == "cancelled" and done["attempts"] == 1, done
    assert not alive(worker)
    assert "did not stop within" not in server.log_tail(400)


def test_sigterm_with_an_event_stream_open_ends_the_stream_and_releases_the_job(
    server_factory: Callable[..., Server],
) -> None:
    """A client following a running job's events held the server's stop: uvicorn waited its graceful 5 s
    for the stream, then cancelled it with an ERROR and a traceback in the log, and only then were the
    workers told to stop. Now the stream ends at once with a comment saying why, the job goes back to the
    queue with no attempt spent, and the log has no error."""
    server = server_factory(workers=1)
    with server.client() as client:
        job = client.post("/v1/jobs", json=long_problem(30)).json()
        lines: list[str] = []
        with client.stream("GET", f"/v1/jobs/{job['id']}/events", timeout=60) as stream:
            read = stream.iter_lines()
            for line in read:
                lines.append(line)
                if line == "event: progress":
                    break  # running, with an incumbent
            server.process.send_signal(signal.SIGTERM)
            lines += list(read)  # to the end of the stream, which the server closes
    assert lines[-2:] == [": the server is stopping: reconnect with Last-Event-ID", ""], lines[-4:]
    assert server.process.wait(timeout=30) == 0, server.log_tail()
    log = server.log_tail(400)
    # Not asserted: uvicorn's "Waiting for connections to close", logged when a connection is still open
    # 0.1 s after its stop began. A CI run (2026-12-25) logged it with the stream ended well within the
    # grace: on a loaded machine the stream's last write can take longer than that 0.1 s.
    assert "timeout graceful shutdown exceeded" not in log and "Traceback" not in log, log
    ((status, attempts),) = server.query("SELECT status, attempts FROM jobs WHERE id = ?", job["id"])
    assert (status, attempts) == ("queued", 0)


def test_sigterm_ends_an_event_stream_asleep_between_its_polls(
    server_factory: Callable[..., Server],
) -> None:
    """An event stream sleeps between two looks at the database (``CATPLAN_SSE_POLL_S``), and noticed the stop
    only when it woke: with a poll of 30 s, uvicorn waited out its 5 s grace and cancelled the stream with an
    error. The stop now wakes the sleep: the stream ends with its comment and the grace is not waited out."""
    server = server_factory(workers=0, env={"CATPLAN_SSE_POLL_S": "30"})  # no worker: the job stays queued
    with server.client() as client:
        job = client.post("/v1/jobs", json=tiny_problem()).json()
        with client.stream("GET", f"/v1/jobs/{job['id']}/events", timeout=60) as stream:
            read = stream.iter_lines()
            lines = [next(read), next(read)]
            assert lines == ["retry: 2000", ""], lines
            time.sleep(1)  # the stream has looked at the database and is asleep for 30 s
            server.process.send_signal(signal.SIGTERM)
            lines += list(read)
    assert lines[-2:] == [": the server is stopping: reconnect with Last-Event-ID", ""], lines
    assert server.process.wait(timeout=30) == 0, server.log_tail()
    log = server.log_tail(400)
    assert "timeout graceful shutdown exceeded" not in log and "Traceback" not in log, log


def test_sigterm_during_a_waiting_submission_answers_it_with_its_job(
    server_factory: Callable[..., Server],
) -> None:
    """``POST /v1/jobs?wait=30`` held the stop as an event stream did, and was then cut: the client never
    learnt the id of the job it had created. Now the wait ends at once with the 202 of a wait that timed
    out, naming the job."""
    import threading

    server = server_factory(workers=1)
    answers: list[httpx.Response] = []

    def submit() -> None:
        with server.client(timeout=60) as client:
            answers.append(client.post("/v1/jobs", params={"wait": 30}, json=long_problem(30)))

    waiting = threading.Thread(target=submit, daemon=True)
    waiting.start()
    deadline = time.monotonic() + 60
    while server.query("SELECT count(*) FROM jobs WHERE status = 'running'") != [(1,)]:
        assert time.monotonic() < deadline, server.log_tail()
        time.sleep(0.05)
    server.process.send_signal(signal.SIGTERM)
    waiting.join(30)
    assert server.process.wait(timeout=30) == 0, server.log_tail()
    (answer,) = answers
    assert answer.status_code == 202, answer.text
    job = answer.json()
    assert answer.headers["location"] == f"/v1/jobs/{job['id']}" and job["status"] in ("running", "queued")
    log = server.log_tail(400)
    assert "timeout graceful shutdown exceeded" not in log and "Traceback" not in log, log
    assert server.query("SELECT status, attempts FROM jobs WHERE id = ?", job["id"]) == [("queued", 0)]


def test_the_client_follows_a_job_through_a_restart_of_the_server(
    server_factory: Callable[..., Server], tmp_path: Path
) -> None:
    """The stream a stopping server ends is resumed by ``Client.events`` from the restarted one: every
    event once, in order, to the job's end (a cancel on the new server, to spare the 30 s solve)."""
    import threading

    from catplan_client import Client, EndEvent, ProgressEvent

    server = server_factory(workers=1, data_dir=tmp_path / "data")
    with server.client() as client:
        job_id = client.post("/v1/jobs", json=long_problem(30)).json()["id"]
    seen: list[Any] = []
    progressed, failed = threading.Event(), []

    def follow() -> None:
        try:
            with Client(server.url, timeout=10) as followed:
                for event in followed.events(job_id, reconnect_delay=0.2, max_reconnects=30):
                    seen.append(event)
                    if isinstance(event, ProgressEvent):
                        progressed.set()
        except Exception as error:  # reported below: the thread's failure is the test's
            failed.append(error)
            progressed.set()

    follower = threading.Thread(target=follow, daemon=True)
    follower.start()
    assert progressed.wait(60) and not failed, failed
    assert server.stop() == 0
    again = start_server(tmp_path / "data", workers=1, port=server.port, database=server.database)
    try:
        with again.client() as client:
            wait_for(client, job_id, lambda j: j["status"] == "running", timeout=60)
            assert client.delete(f"/v1/jobs/{job_id}").status_code == 202
        follower.join(60)
        assert not follower.is_alive() and not failed, failed
    finally:
        again.stop()
    assert [event.id for event in seen] == list(range(1, len(seen) + 1))
    assert isinstance(seen[-1], EndEvent) and seen[-1].status == "cancelled"


def test_kill_9_of_a_worker_mid_replan(server_factory: Callable[..., Server]) -> None:
    """A replan is a job like any other: its worker killed mid-solve, it is reclaimed and finished once,
    still linked to its parent, its executed prefix kept, its plan passing the evaluator."""
    server = server_factory(workers=1)
    # 10 agents: no proof within the 4 s limit (tests/service/conftest.py), so each attempt runs its 4 s.
    problem = long_problem(4)
    with server.client() as client:
        parent = client.post("/v1/jobs", json=problem).json()
        parent = wait_for(client, parent["id"], finished, timeout=60)
        assert parent["status"] == "succeeded", parent
        before = client.get(f"/v1/jobs/{parent['id']}/plan").json()

        response = client.post(f"/v1/jobs/{parent['id']}/replan", json={"observation": {"time": 2}})
        assert response.status_code == 202, response.text
        child_id = response.json()["id"]
        wait_for(client, child_id, lambda j: j["status"] == "running", timeout=30)
        time.sleep(0.3)
        victim = lease_owner_pid(server, child_id)
        os.kill(victim, signal.SIGKILL)
        during = client.get(f"/v1/jobs/{child_id}").json()
        assert during["status"] == "running" and during["attempts"] == 1, during

        done = wait_for(client, child_id, finished, timeout=90)
        assert done["status"] == "succeeded" and done["attempts"] == 2, done
        assert done["parent"] == parent["id"]
        listed = client.get(f"/v1/jobs?parent={parent['id']}").json()["items"]
        assert [j["id"] for j in listed] == [child_id]
        (request,) = server.query("SELECT request FROM jobs WHERE id = ?", child_id)[0]
        plan = assert_plan_passes_the_evaluator(client, child_id, json.loads(request))
        for old, new in zip(before["agents"], plan["agents"], strict=True):
            assert new["trajectory"][:3] == old["trajectory"][:3], new["id"]
    assert not alive(victim)
    assert_finished_once(server, child_id)
    assert_finished_once(server, parent["id"])


def test_restarts_keep_every_job(server_factory: Callable[..., Server]) -> None:
    """Queued jobs survive a graceful restart; a running one survives the API being killed with SIGKILL."""
    # 1. The API alone, a queue of five: the sixth submission is refused with 429.
    first = server_factory(workers=0, env={"CATPLAN_QUEUE_MAX": "5", "CATPLAN_RETRY_AFTER_S": "7"})
    problems = [tiny_problem(tag) for tag in range(5)]
    with first.client() as client:
        ids = [client.post("/v1/jobs", json=p).json()["id"] for p in problems]
        refused = client.post("/v1/jobs", json=tiny_problem(99))
        assert refused.status_code == 429 and refused.headers["retry-after"] == "7"
        assert refused.json()["type"] == "https://catplan.dev/problems/queue-full"
        not_ready = client.get("/readyz")
        assert not_ready.status_code == 503 and not_ready.json()["type"].endswith("/not-ready")
    assert first.stop() == 0

    # 2. Restarted with one worker: a long job first, so it is running when the API is killed.
    long = case_study(5, time_limit_s=4)
    second = server_factory(workers=1, data_dir=first.data_dir)
    with second.client() as client:
        for job_id in ids:
            assert wait_for(client, job_id, finished, timeout=60)["status"] == "succeeded"
        long_id = client.post("/v1/jobs", json=long).json()["id"]
        wait_for(client, long_id, lambda j: j["status"] == "running", timeout=30)
    orphans = second.worker_pids()
    second.process.send_signal(signal.SIGKILL)
    second.process.wait()
    deadline = time.monotonic() + 10
    while any(alive(pid) for pid in orphans) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(pid) for pid in orphans), "workers outlived their killed server"
    (status,) = second.query("SELECT status FROM jobs WHERE id = ?", long_id)[0]
    assert status == "queued"  # the orphaned worker gave the job back before exiting

    # 3. Started again: the long job is solved, once.
    third = server_factory(workers=1, data_dir=first.data_dir)
    with third.client() as client:
        done = wait_for(client, long_id, finished, timeout=60)
        assert done["status"] == "succeeded", done
        assert_plan_passes_the_evaluator(client, long_id, long)
        for job_id, problem in zip(ids, problems, strict=True):
            assert_plan_passes_the_evaluator(client, job_id, problem)
    for job_id in [*ids, long_id]:
        assert_finished_once(third, job_id)


@pytest.mark.parametrize("db_kind", ENGINES, indirect=True)
def test_200_concurrent_submissions(server_factory: Callable[..., Server]) -> None:
    server = server_factory(workers=2)
    count = 200

    pool_limits = httpx.Limits(max_connections=32, max_keepalive_connections=32)
    shared = httpx.Client(base_url=server.url, timeout=60, limits=pool_limits)

    def submit(tag: int) -> tuple[int, str]:
        response = shared.post("/v1/jobs", json=tiny_problem(tag), headers={"Idempotency-Key": f"k{tag}"})
        assert response.status_code == 202, response.text
        return tag, response.json()["id"]

    started = time.monotonic()
    with shared, ThreadPoolExecutor(max_workers=32) as pool:
        submitted = dict(pool.map(submit, range(count)))
    submit_s = time.monotonic() - started
    assert len(set(submitted.values())) == count

    with server.client() as client:
        deadline = time.monotonic() + 120
        while True:
            pending = client.get("/v1/jobs", params={"status": ["queued", "running"], "limit": 1}).json()
            if not pending["items"]:
                break
            assert time.monotonic() < deadline, "jobs still pending after 120 s"
            time.sleep(0.2)
        total_s = time.monotonic() - started
        for tag in (0, count // 2, count - 1):
            job = client.get(f"/v1/jobs/{submitted[tag]}").json()
            assert job["objective"] == 10 + tag - 2  # M = 10 + tag, two moves: each job solved its own body

    rows = server.query("SELECT id, status, attempts FROM jobs")
    assert sorted(r[0] for r in rows) == sorted(submitted.values())
    assert {(r[1], r[2]) for r in rows} == {("succeeded", 1)}
    ends = server.query("SELECT job_id, count(*) FROM job_events WHERE type = 'end' GROUP BY job_id")
    assert len(ends) == count and {n for _, n in ends} == {1}
    assert server.query("SELECT count(*) FROM trajectories") == [(count,)]
    print(f"200 submissions in {submit_s:.2f} s; all solved after {total_s:.2f} s")


@pytest.mark.parametrize("db_kind", ENGINES, indirect=True)
def test_workers_only_process(server_factory: Callable[..., Server]) -> None:
    """``catplan worker``: run_workers(2) beside an API that has none, sharing only the database."""
    api = server_factory(workers=0)
    with api.client() as client:
        ids = [client.post("/v1/jobs", json=tiny_problem(tag)).json()["id"] for tag in range(6)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("CATPLAN_") and k != "DATABASE_URL"}
    env.update(FAST_ENV)
    env["DATABASE_URL"] = api.db.service_url
    code = "from service.runtime.supervisor import run_workers; run_workers(2)"
    log_path = api.data_dir / "workers.log"
    with log_path.open("wb") as log:
        workers = subprocess.Popen(
            [sys.executable, "-c", code], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT
        )
    try:
        with api.client() as client:
            for job_id in ids:
                assert wait_for(client, job_id, finished, timeout=60)["status"] == "succeeded"
            # The first worker can finish the six tiny jobs before the second has sent its first heartbeat
            # (seen once in CI: 1 == 2), so wait for both, with a deadline.
            deadline = time.monotonic() + 30
            while client.get("/readyz").json()["workers"] < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert client.get("/readyz").json()["workers"] == 2
        children = children_of(workers.pid)
        assert len(children) == 2
        workers.send_signal(signal.SIGTERM)
        assert workers.wait(timeout=15) == 0, log_path.read_text()
        assert not any(alive(pid) for pid in children)
    finally:
        if workers.poll() is None:
            workers.kill()
            workers.wait()
    assert api.query("SELECT count(*) FROM workers") == [(0,)]  # both deregistered on the way out
