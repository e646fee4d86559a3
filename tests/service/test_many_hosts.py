"""Many hosts on one PostgreSQL: the API and three worker processes that share nothing but the database.

As separate machines would run them: the API is ``serve(..., workers=0)`` and each worker host is its own
``python -m service.runtime.worker_main`` process with its own connection pool, all against one PostgreSQL
database. The test submits 500 jobs of mixed size (random small problems from
:func:`planner.instances.random_small_problem` and some of the paper's case studies) from eight client
threads, kills a busy worker with SIGKILL every couple of seconds and starts it again (as a process manager
would), and restarts the API once while clients keep submitting (they retry with the same Idempotency-Key).

Then, from the database itself: every accepted job succeeded exactly once (one ``end`` event, one set of
trajectory rows, as many claim events as attempts), each killed worker's job was claimed again, and every
stored plan passes the reference evaluator (:func:`planner.evaluator.evaluate` on the stored trajectories
gives the stored objective). It prints the throughput and the worst time from a worker's death to its job
being claimed again (and from the job's lease expiry to that claim).
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import pytest

from planner.evaluator import evaluate
from planner.instances import random_small_problem
from planner.problem import load_problem
from service.jobs.tables import utcnow
from tests.conftest import ROOT
from tests.service.conftest import Database, alive, case_study, postgres_database, service_env, start_server

JOBS = 500
CASE_STUDIES = 30
WORKER_HOSTS = 3
KILLS = 6
DEADLINE_S = 140.0
PACE_S = 0.15
"""Pause of each of the 8 client threads after a submission: about 50 jobs/s, more than the workers
solve (so they are never idle), yet slow enough that the kills and the API restart happen while jobs are
still arriving."""

HOST_ENV = {
    # A short lease so a dead worker's job is claimed again quickly; attempts generous enough that a job
    # whose worker is killed more than once still succeeds.
    "CATPLAN_LEASE_S": "2",
    "CATPLAN_HEARTBEAT_S": "0.5",
    "CATPLAN_MAX_ATTEMPTS": "10",
    "CATPLAN_DB_POOL_SIZE": "4",
    "CATPLAN_DB_MAX_OVERFLOW": "8",
}


def workload(seed: int = 7) -> list[dict[str, Any]]:
    """500 problems: mostly random small ones, and case studies (3 and 5 agents, with and without CATs)."""
    rng = random.Random(seed)
    problems: list[dict[str, Any]] = []
    for index in range(JOBS - CASE_STUDIES):
        problem = random_small_problem(seed * 100_000 + index)
        problem["options"]["time_limit_s"] = 10
        problems.append(problem)
    names = ["case_study_3_agents_cat.json", "case_study_3_agents_nocat.json"]
    for index in range(CASE_STUDIES):
        if index % 6 == 5:
            problem = case_study(5, time_limit_s=4)  # the largest: runs to its time limit, feasible
        else:
            problem = case_study(3)
            if names[index % 2].endswith("nocat.json"):
                problem = json.loads(json.dumps(problem))
                problem["options"]["collaboration"] = False
        problems.append(problem)
    rng.shuffle(problems)
    return problems


@dataclass
class WorkerHost:
    """One worker "machine": a ``python -m service.runtime.worker_main`` process, restarted after it is
    killed."""

    index: int
    env: dict[str, str]
    log_dir: Path
    process: subprocess.Popen[bytes] | None = None
    pids: list[int] = field(default_factory=list)

    def start(self) -> None:
        log = (self.log_dir / f"worker-host-{self.index}.log").open("ab")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "service.runtime.worker_main"],
            cwd=ROOT,
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
        log.close()
        self.pids.append(self.process.pid)

    def kill(self) -> None:
        assert self.process is not None
        os.kill(self.process.pid, signal.SIGKILL)
        self.process.wait()

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


@dataclass(frozen=True)
class Kill:
    """A worker killed while it held ``job_id`` at ``attempt``."""

    at: datetime
    job_id: str
    attempt: int
    lease_expires_at: datetime


class Submitter:
    """Eight client threads submitting every problem once, retrying (same key) while the API restarts."""

    def __init__(self, url: str, problems: list[dict[str, Any]]) -> None:
        self.url = url
        self.problems = problems
        self.ids: dict[int, str] = {}
        self.retries = 0
        self.errors: list[str] = []
        self.done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)

    def _run(self) -> None:
        limits = httpx.Limits(max_connections=8, max_keepalive_connections=8)
        with (
            httpx.Client(base_url=self.url, timeout=30, limits=limits) as client,
            ThreadPoolExecutor(8) as pool,
        ):
            list(pool.map(lambda i: self._submit(client, i), range(len(self.problems))))
        self.done.set()

    def _submit(self, client: httpx.Client, index: int) -> None:
        deadline = time.monotonic() + DEADLINE_S
        while time.monotonic() < deadline:
            try:
                response = client.post(
                    "/v1/jobs", json=self.problems[index], headers={"Idempotency-Key": f"many-{index}"}
                )
            except httpx.TransportError:
                response = None
            if response is not None and response.status_code in (200, 202):
                self.ids[index] = response.json()["id"]
                time.sleep(PACE_S)
                return
            if response is not None and response.status_code != 503:
                self.errors.append(f"job {index}: {response.status_code} {response.text[:300]}")
                return
            self.retries += 1
            time.sleep(0.2)
        self.errors.append(f"job {index}: not accepted within {DEADLINE_S} s")


def running_leases(db: Database) -> list[tuple[str, str, int, datetime]]:
    return db.query("SELECT id, lease_owner, attempts, lease_expires_at FROM jobs WHERE status = 'running'")


def pending(db: Database) -> int:
    (count,) = db.query("SELECT count(*) FROM jobs WHERE status IN ('queued', 'running')")[0]
    return int(count)


@pytest.mark.slow
@pytest.mark.postgres
def test_many_hosts_on_one_postgres(tmp_path: Path) -> None:
    problems = workload()
    with postgres_database() as url, contextlib.ExitStack() as stack:
        db = Database("postgresql", url)
        servers = [start_server(tmp_path / "api", workers=0, database=db, env=HOST_ENV)]
        stack.callback(lambda: [server.stop() for server in servers])
        hosts_dir = tmp_path / "hosts"
        hosts_dir.mkdir()
        env = {**service_env(hosts_dir, db), **HOST_ENV}
        hosts = [WorkerHost(i, env, hosts_dir) for i in range(WORKER_HOSTS)]
        for host in hosts:
            host.start()
            stack.callback(host.stop)

        kills: list[Kill] = []
        restarted_api_at: float | None = None
        started = time.monotonic()
        submitter = Submitter(servers[0].url, problems)
        submitter.start()
        rng = random.Random(11)
        next_kill = started + 2.0
        while True:
            now = time.monotonic()
            assert now - started < DEADLINE_S, f"not done after {DEADLINE_S} s: {pending(db)} pending"
            for host in hosts:  # a process manager, starting a dead host again after a second
                if host.process is not None and host.process.poll() is not None:
                    time.sleep(1.0)
                    host.start()
            if restarted_api_at is None and len(submitter.ids) >= JOBS * 0.4:
                assert servers[0].stop() == 0
                servers.append(
                    start_server(tmp_path / "api", workers=0, database=db, env=HOST_ENV, port=servers[0].port)
                )
                restarted_api_at = now - started
            if len(kills) < KILLS and now >= next_kill:
                next_kill = now + 1.5  # a worker restarts after ~1 s; kill again soon after
                kill = kill_a_busy_worker(db, hosts, rng)
                if kill is not None:
                    kills.append(kill)
            if submitter.done.is_set() and pending(db) == 0:
                break
            time.sleep(0.1)
        wall_s = time.monotonic() - started
        submitter.join(5)

        assert submitter.errors == []
        assert len(submitter.ids) == JOBS and len(set(submitter.ids.values())) == JOBS
        assert restarted_api_at is not None and submitter.retries > 0  # clients met the restart
        assert len(kills) >= KILLS - 1, f"only {len(kills)} busy workers could be killed"
        report = check_every_job(db, submitter.ids, problems, kills)
        print(
            f"many hosts: {JOBS} jobs ({CASE_STUDIES} case studies) on {WORKER_HOSTS} worker hosts in "
            f"{wall_s:.1f} s, {report['throughput']:.1f} jobs/s from the first submission to the last "
            f"finish; {len(kills)} busy workers killed with SIGKILL; API restarted at "
            f"{restarted_api_at:.1f} s ({submitter.retries} submission retries); worst death-to-reclaim "
            f"{report['worst_death_s']:.2f} s, "
            f"worst lease-expiry-to-reclaim {report['worst_expiry_s']:.2f} s (lease 2 s); "
            f"{report['reclaims']:.0f} reclaims in all, {report['other_reclaims']:.0f} not caused by a kill"
        )


def kill_a_busy_worker(db: Database, hosts: list[WorkerHost], rng: random.Random) -> Kill | None:
    """SIGKILL a random worker host that holds a job; the job it held at death, read after the kill."""
    by_pid = {h.process.pid: h for h in hosts if h.process is not None and h.process.poll() is None}
    busy = [(owner, int(owner.split(":")[1])) for _, owner, _, _ in running_leases(db) if owner]
    busy = [(owner, pid) for owner, pid in busy if pid in by_pid]
    if not busy:
        return None
    owner, pid = rng.choice(busy)
    by_pid[pid].kill()
    at = utcnow()
    assert not alive(pid)
    held = db.query(
        "SELECT id, attempts, lease_expires_at FROM jobs WHERE status = 'running' AND lease_owner = ?", owner
    )
    if not held:
        return None  # it finished its job in the instant before the signal
    ((job_id, attempt, expires),) = held
    return Kill(at, job_id, int(attempt), expires)


def check_every_job(
    db: Database, ids: dict[int, str], problems: list[dict[str, Any]], kills: list[Kill]
) -> dict[str, float]:
    rows = {
        job_id: (status, attempts, objective, created, finished)
        for job_id, status, attempts, objective, created, finished in db.query(
            "SELECT id, status, attempts, objective, created_at, finished_at FROM jobs"
        )
    }
    assert set(rows) == set(ids.values()), "the database holds other jobs than the accepted ones"
    assert {status for status, *_ in rows.values()} == {"succeeded"}, sorted(
        (s, j) for j, (s, *_) in rows.items() if s != "succeeded"
    )[:5]
    ends = dict(db.query("SELECT job_id, count(*) FROM job_events WHERE type = 'end' GROUP BY job_id"))
    claims = dict(
        db.query(
            "SELECT job_id, count(*) FROM job_events WHERE type = 'status' AND data LIKE '%\"running\"%'"
            " AND data LIKE '%\"attempt\"%' GROUP BY job_id"
        )
    )
    trajectories: dict[str, dict[str, list[str]]] = {}
    rows_by_agent: dict[tuple[str, str], tuple[bool, int, int]] = {}
    query = "SELECT job_id, agent_id, nodes, satisfied, motion_cost, performance FROM trajectories"
    for job_id, agent_id, nodes, satisfied, motion, performance in db.query(query):
        assert agent_id not in trajectories.setdefault(job_id, {}), f"job {job_id}: two rows for {agent_id}"
        trajectories[job_id][agent_id] = json.loads(nodes)
        rows_by_agent[(job_id, agent_id)] = (bool(satisfied), motion, performance)

    for index, job_id in ids.items():
        _, attempts, objective, _, _ = rows[job_id]
        assert ends.get(job_id) == 1, f"job {job_id} has {ends.get(job_id)} end events"
        assert claims.get(job_id) == attempts, (
            f"job {job_id}: {claims.get(job_id)} claims, {attempts} attempts"
        )
        problem = load_problem(problems[index])
        stored = trajectories[job_id]
        assert set(stored) == {a.id for a in problem.agents}, f"job {job_id}: trajectories of other agents"
        scored = evaluate(problem, stored)
        assert scored.objective == objective, (
            f"job {job_id}: the evaluator disagrees with the stored objective"
        )
        for result in scored.agents:
            assert rows_by_agent[(job_id, result.id)] == (
                result.satisfied,
                result.motion_cost,
                result.performance,
            )

    death_s, expiry_s = [], []
    for kill in kills:
        assert rows[kill.job_id][1] > kill.attempt, f"job {kill.job_id} was not claimed again after the kill"
        (reclaimed_at,) = db.query(
            "SELECT created_at FROM job_events WHERE job_id = ? AND type = 'status' AND data LIKE ?",
            kill.job_id,
            f'%"attempt":{kill.attempt + 1},%',
        )[0]
        death_s.append((reclaimed_at - kill.at).total_seconds())
        expiry_s.append((reclaimed_at - kill.lease_expires_at).total_seconds())
    reclaims = sum(attempts - 1 for _, attempts, *_ in rows.values())
    first = min(created for *_, created, _ in rows.values())
    last = max(finished for *_, finished in rows.values())
    return {
        "throughput": len(rows) / (last - first).total_seconds(),
        "worst_death_s": max(death_s, default=0.0),
        "worst_expiry_s": max(expiry_s, default=0.0),
        "reclaims": reclaims,
        "other_reclaims": reclaims - len(kills),
    }
