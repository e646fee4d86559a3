"""The remote commands of ``catplan`` (submit, status, watch, plan, cancel, jobs) against a real server.

Each command runs the installed console script in a subprocess, as a shell or a CI job would, with the
server and token from ``CATPLAN_SERVER`` and ``CATPLAN_TOKEN`` (or the flags), and is checked for its
output and its exit code (0 ok, 1 server unreachable or failing, 2 bad input or refused, 3 the job did not
succeed).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.conftest import ROOT
from tests.service.conftest import ServerFactory, free_port, long_problem, tiny_problem, wait_for

pytestmark = pytest.mark.processes

CATPLAN = Path(sys.executable).parent / "catplan"
TOKEN = "cli-token"
CASE_STUDY = ROOT / "examples" / "case_study_3_agents.json"


def env_for(url: str | None, token: str | None = TOKEN) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("CATPLAN_SERVER", "CATPLAN_TOKEN")}
    env["COLUMNS"] = "200"
    if url is not None:
        env["CATPLAN_SERVER"] = url
    if token is not None:
        env["CATPLAN_TOKEN"] = token
    return env


def run(env: dict[str, str], *args: str | Path, timeout: float = 90) -> subprocess.CompletedProcess[bytes]:
    return subprocess.run(
        [str(CATPLAN), *map(str, args)], capture_output=True, timeout=timeout, cwd=ROOT, env=env, check=False
    )


@pytest.mark.parametrize("url", ["notaurl", "ftp://x", "http://"])
def test_a_server_url_that_is_no_http_url_is_bad_input(url: str) -> None:
    """It was exit 1, "cannot talk to the server", as for a server that is down."""
    done = run(env_for(url), "jobs")
    assert done.returncode == 2, done.stderr
    assert (
        done.stderr.decode().strip()
        == f"error: the server URL {url!r} must be http://HOST[:PORT] or https://HOST[:PORT]"
    )


def test_remote_commands_end_to_end(server_factory: ServerFactory, tmp_path: Path) -> None:
    server = server_factory(workers=1, token=TOKEN)
    env = env_for(server.url)

    submitted = run(env, "submit", CASE_STUDY, "--wait")
    assert submitted.returncode == 0, submitted.stderr
    job_id, outcome = submitted.stdout.decode().splitlines()
    assert outcome == f"job {job_id} succeeded: plan optimal, objective 140"
    assert b"status running (attempt 1)" in submitted.stderr  # the events, one line each off a terminal

    status = run(env, "status", job_id)
    assert status.returncode == 0 and f"job {job_id} succeeded".encode() in status.stdout
    as_json = json.loads(run(env, "status", job_id, "--json").stdout)
    assert as_json["id"] == job_id and as_json["objective"] == 140

    with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"}) as http:
        served = http.get(f"/v1/jobs/{job_id}/plan").content
    printed = run(env, "plan", job_id, "--json")
    assert printed.returncode == 0 and printed.stdout == served  # byte for byte

    svg = tmp_path / "plan.svg"
    drawn = run(env, "plan", job_id, "--svg", svg)
    assert drawn.returncode == 0 and b"Agents" in drawn.stdout and b"Trajectories" in drawn.stdout
    assert "<svg" in svg.read_text()

    watched = run(env, "watch", job_id)  # a finished job: its whole history, then the plan's tables
    assert watched.returncode == 0, watched.stderr
    assert b"status queued" in watched.stderr and b"status succeeded" in watched.stderr
    assert b"Trajectories" in watched.stdout and watched.stdout.decode().splitlines()[-1] == outcome

    listed = run(env, "jobs")
    assert listed.returncode == 0 and f"{job_id}  succeeded".encode() in listed.stdout
    assert job_id.encode() not in run(env, "jobs", "--status", "queued").stdout

    finished = run(env, "cancel", job_id)
    assert finished.returncode == 2 and b"409 The job has finished" in finished.stderr

    # watch a running job, cancel it from another command: watch ends with exit 3 (did not succeed).
    problem = tmp_path / "long.json"
    problem.write_text(json.dumps(long_problem(30)))
    long_id = run(env, "submit", problem).stdout.decode().strip()
    with subprocess.Popen(
        [str(CATPLAN), "watch", long_id], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    ) as watcher:
        with server.client() as http:
            wait_for(http, long_id, lambda job: job["status"] == "running")
        time.sleep(0.5)
        cancelled = run(env, "cancel", long_id)
        assert cancelled.returncode == 0 and b"cancel requested" in cancelled.stdout, cancelled.stderr
        out, err = watcher.communicate(timeout=60)
    assert watcher.returncode == 3, err
    assert b"status running (attempt 1)" in err and b"status cancelled" in err
    assert out.decode().splitlines()[-1].startswith(f"job {long_id} cancelled")

    # A job that ends without a plan says so, with no "objective None" (it was printed so).
    impossible = tiny_problem(8)
    impossible["agents"][0].update(task="F[0,1] <Goal>", required=True)  # the Goal is 2 moves away
    impossible_file = tmp_path / "impossible.json"
    impossible_file.write_text(json.dumps(impossible))
    failed = run(env, "submit", impossible_file, "--wait")
    assert failed.returncode == 3, failed.stderr
    failed_id, failed_outcome = failed.stdout.decode().splitlines()
    assert failed_outcome.startswith(f"job {failed_id} failed: plan infeasible ("), failed_outcome
    assert "None" not in failed_outcome

    # Flags instead of the environment; a wrong token and an unknown job are refused (2).
    flags = run(env_for(None, None), "jobs", "--server", server.url, "--token", TOKEN)
    assert flags.returncode == 0 and long_id.encode() in flags.stdout
    wrong = run(env_for(server.url, "wrong"), "jobs")
    assert wrong.returncode == 2 and b"401 Authentication required" in wrong.stderr
    missing = run(env, "status", "no-such-job")
    assert missing.returncode == 2 and b"404 No such job" in missing.stderr

    suspicious = tmp_path / "suspicious.json"
    legal = tiny_problem(7)
    legal["agents"][0]["task"] = "F[0,2] <Goal> | F[0,2] <Nowhere>"
    suspicious.write_text(json.dumps(legal))
    warned = run(env, "submit", suspicious)
    assert warned.returncode == 0 and b"warning: agents[0].task" in warned.stderr, warned.stderr
    assert b"Nowhere" in warned.stderr and len(warned.stdout.split()) == 1

    invalid = tmp_path / "invalid.json"
    bad = json.loads(CASE_STUDY.read_text())
    bad["agents"][0]["task"] = "F[0,6] (<Scenic> &"
    invalid.write_text(json.dumps(bad))
    refused = run(env, "submit", invalid)
    assert refused.returncode == 2 and b"422 The request is invalid" in refused.stderr
    assert b"agents[0].task:" in refused.stderr and b"Traceback" not in refused.stderr


def test_bad_files_and_an_unreachable_server(tmp_path: Path) -> None:
    env = env_for(f"http://127.0.0.1:{free_port()}")
    not_json = tmp_path / "notes.txt"
    not_json.write_text("not json")
    for args in (("submit", tmp_path / "missing.json"), ("submit", not_json)):
        done = run(env, *args)
        assert done.returncode == 2 and done.stderr.startswith(b"error: ") and not done.stdout, done
    unreachable = run(env, "submit", CASE_STUDY)
    assert unreachable.returncode == 1 and b"cannot talk to the server" in unreachable.stderr
    assert b"Traceback" not in unreachable.stderr
    helped = run(env, "submit", "--help")
    assert helped.returncode == 0 and b"CATPLAN_SERVER" in helped.stdout and b"exit codes" in helped.stdout


def test_a_server_answering_200_with_a_page_is_a_failing_server(tmp_path: Path) -> None:
    """A proxy's login page with status 200 (a real HTTP server): exit 1 with what did not parse, where the
    client's internals let pydantic's ValidationError out as a traceback."""

    class Portal(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            page = b"<html>Please sign in to the hotel WiFi</html>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, format: str, *args: Any) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Portal)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        done = run(env_for(f"http://127.0.0.1:{server.server_address[1]}"), "status", "j1")
    finally:
        server.shutdown()
        server.server_close()
    assert done.returncode == 1 and not done.stdout, done
    assert done.stderr.startswith(
        b"error: 200 Unreadable answer: GET /v1/jobs/j1 answered 200 (text/html): not a JobOut: "
        b"(root): Invalid JSON"
    ), done.stderr
    assert b"Traceback" not in done.stderr


def test_replan_of_a_problem_file_without_its_plan_names_the_local_form() -> None:
    """One argument is the remote form: a problem file alone was sent as a job id ("not a job id", or, for a
    name without a slash, "cannot talk to the server" or a 404)."""
    alone = run(env_for(f"http://127.0.0.1:{free_port()}"), "replan", CASE_STUDY, "--time", "4")
    assert alone.returncode == 2, alone.stderr
    assert f"error: {str(CASE_STUDY)!r} is a file: the local form takes a problem and its plan".encode() in (
        alone.stderr
    )
    assert b"catplan replan PROBLEM.json PLAN.json --time K" in alone.stderr
    assert b"Traceback" not in alone.stderr


def test_replan_remotely_and_locally(server_factory: ServerFactory, tmp_path: Path) -> None:
    server = server_factory(workers=1, token=TOKEN)
    env = env_for(server.url)
    job_id = run(env, "submit", CASE_STUDY, "--wait").stdout.decode().splitlines()[0]
    plan_file = tmp_path / "plan.json"
    plan_file.write_bytes(run(env, "plan", job_id, "--json").stdout)
    parent_plan = json.loads(plan_file.read_text())

    # The remote form: one argument, a job on the server; the new job's id, then its outcome.
    replanned = run(env, "replan", job_id, "--time", "3", "--depart", "ground2", "--wait")
    assert replanned.returncode == 0, replanned.stderr
    child_id, outcome = replanned.stdout.decode().splitlines()
    assert outcome.startswith(f"job {child_id} succeeded: plan ")
    with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"}) as http:
        assert http.get(f"/v1/jobs/{child_id}").json()["parent"] == job_id
        stored = http.get(f"/v1/jobs?parent={job_id}").json()["items"]
    assert [job["id"] for job in stored] == [child_id]

    observed = tmp_path / "seen.json"
    observed.write_text(json.dumps({"positions": {"ground1": parent_plan["agents"][1]["trajectory"][1]}}))
    as_json = run(env, "replan", job_id, "--time", "2", "--observed", observed, "--wait", "--json")
    assert as_json.returncode == 0, as_json.stderr
    plan = json.loads(as_json.stdout)  # only the plan on stdout
    assert plan["executed_until"] == 2
    assert [a["trajectory"][:2] for a in plan["agents"]] == [
        a["trajectory"][:2] for a in parent_plan["agents"]
    ]
    queued = run(env, "replan", job_id, "--time", "1", "--time-limit", "5")
    assert queued.returncode == 0 and len(queued.stdout.split()) == 1, queued.stderr

    # Refusals are exit 2 with the field path; a server that cannot be reached is exit 1.
    unknown = run(env, "replan", job_id, "--time", "3", "--depart", "nobody")
    assert unknown.returncode == 2 and b"observation.departed[0]: unknown agent id 'nobody'" in unknown.stderr
    missing = run(env, "replan", "no-such-job", "--time", "3")
    assert missing.returncode == 2 and b"404 No such job" in missing.stderr
    away = run(env_for(f"http://127.0.0.1:{free_port()}"), "replan", job_id, "--time", "3")
    assert away.returncode == 1 and b"cannot talk to the server" in away.stderr

    # The local form: two arguments, a problem and a plan file, solved here without a server.
    local = run(
        env_for(None, None), "replan", CASE_STUDY, plan_file, "--time", "3", "--depart", "ground2", "--json"
    )
    assert local.returncode == 0, local.stderr
    assert json.loads(local.stdout)["executed_until"] == 3
    mixed = run(env, "replan", CASE_STUDY, plan_file, "--time", "3", "--wait")
    assert mixed.returncode == 2 and b"catplan replan JOB_ID" in mixed.stderr
    helped = run(env, "replan", "--help")
    assert helped.returncode == 0
    assert b"catplan replan JOB_ID --time K" in helped.stdout
    assert b"catplan replan PROBLEM.json PLAN.json --time K" in helped.stdout
