"""Fair queueing measured (issue 16, docs/design.md §6.10): does a flood from one tenant delay another's job?

A real ``catplan serve`` runs with N worker processes (SQLite by default; a PostgreSQL URL gets a fresh
database for the run) and ``CATPLAN_AUTH_TOKEN``, with which two tenants get submit keys. For each round,
tenant A's queue is topped up to ``--flood`` (200) queued jobs (the paper's case study, real work), then
tenant B submits one trivial job; B's **wait** is its job's ``started_at`` minus its ``created_at`` (the
server's own timestamps). It is compared with:

- **one job's pick-up**: the median wait of a job submitted alone to an idle server (the time a worker takes
  to notice and claim a job), and one **turn**: the median interval between consecutive job starts during
  the flood (how long the fleet takes per job, solve included: the most a job that is next in line waits);
- **FIFO**: the wait of a job A itself submits behind its own ``--flood`` queued jobs. Within a tenant the
  queue is first in, first out, so this is the wait any job would have if claims ignored tenants (the
  service has no setting for a global FIFO; this is that order, measured on the same server).

Also counted per round: how many of A's jobs started between B's submission and B's start (round-robin
claims promise at most one, the claim already under way). Usage::

    python -m bench.fair_queue [--database-url URL ...] [--workers N] [--flood 200] [--rounds 10]

``--database-url sqlite`` names the default SQLite file; repeat the flag to run several databases one after
the other. Results go to ``bench/results/fair_queue.{json,md}``.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from bench.common import machine, spread, write
from bench.service_load import ROOT, TRIVIAL, catplan_serve, fresh_postgres, parse_time

TOKEN = "fair-queue-bench-token"
# A's jobs are real work, the paper's 3-agent case study on one solver thread (about 2.8 s per job and worker
# in the recorded run, on a loaded machine), so that the workers cannot keep A's queue short; B's job is the
# trivial problem, so that its own solve does not matter: only when it starts does.
FLOOD_JOB: dict[str, Any] = json.loads((ROOT / "examples" / "case_study_3_agents.json").read_text())
FLOOD_JOB["options"] = {**FLOOD_JOB.get("options", {}), "num_workers": 1}
FLOOD_JOB["options"] = {**FLOOD_JOB.get("options", {}), "num_workers": 1}
IDLE_JOBS = 20


@dataclass
class Tenant:
    """A client of one tenant: its name and an HTTP client holding its submit key."""

    name: str
    http: httpx.Client

    def submit(self, tag: int, problem: dict[str, Any] = TRIVIAL) -> str:
        response = self.http.post("/v1/jobs", json=problem)
        response.raise_for_status()
        job_id: str = response.json()["id"]
        return job_id

    def job(self, job_id: str) -> dict[str, Any]:
        body: dict[str, Any] = self.http.get(f"/v1/jobs/{job_id}").raise_for_status().json()
        return body

    def queued(self) -> int:
        """How many of this tenant's jobs are queued (counted up to 500)."""
        count, cursor = 0, None
        while True:
            params: dict[str, Any] = {"status": "queued", "limit": 200}
            if cursor:
                params["cursor"] = cursor
            page = self.http.get("/v1/jobs", params=params).raise_for_status().json()
            count += len(page["items"])
            cursor = page.get("next_cursor")
            if not cursor or count >= 500:
                return count

    def wait_started(self, job_id: str, timeout: float = 600.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            job = self.job(job_id)
            if job["started_at"] is not None:
                return job
            time.sleep(0.01)
        raise RuntimeError(f"job {job_id} did not start within {timeout} s")


def wait_of(job: dict[str, Any]) -> float:
    """Seconds from a job's acceptance to its first claim, by the server's clock."""
    return parse_time(job["started_at"]) - parse_time(job["created_at"])


def tenant_client(base: str, admin: httpx.Client, name: str) -> Tenant:
    created = admin.post("/v1/keys", json={"name": f"bench-{name}", "tenant": name, "scope": "submit"})
    created.raise_for_status()
    return Tenant(name, httpx.Client(base_url=base, timeout=60, headers=bearer(created.json()["key"])))


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def idle_pickup(tenant: Tenant, jobs: int) -> list[float]:
    """Waits of jobs submitted one at a time to an idle server (each one started before the next)."""
    waits = []
    for n in range(jobs):
        job_id = tenant.submit(100_000 + n)
        waits.append(wait_of(tenant.wait_started(job_id)))
        time.sleep(0.05)
    return waits


def top_up(tenant: Tenant, flood: int, tag: int) -> int:
    """Submit until the tenant has ``flood`` queued jobs; the next free tag."""
    missing = flood - tenant.queued()
    for _ in range(max(missing, 0)):
        tenant.submit(tag, FLOOD_JOB)
        tag += 1
    return tag


def started(tenant: Tenant) -> list[float]:
    """When each of the tenant's jobs was first claimed (server timestamps; jobs never claimed left out)."""
    starts, cursor = [], None
    while True:
        params: dict[str, Any] = {"limit": 200}
        if cursor:
            params["cursor"] = cursor
        page = tenant.http.get("/v1/jobs", params=params).raise_for_status().json()
        starts += [parse_time(job["started_at"]) for job in page["items"] if job["started_at"] is not None]
        cursor = page.get("next_cursor")
        if not cursor:
            return starts


def starts_between(tenant: Tenant, begin: float, end: float) -> int:
    """How many of the tenant's jobs were first claimed strictly between two server timestamps."""
    return sum(begin < start < end for start in started(tenant))


def turn_seconds(tenant: Tenant, since: float) -> list[float]:
    """Intervals between consecutive starts of the tenant's jobs claimed after ``since``."""
    ordered = sorted(start for start in started(tenant) if start > since)
    return [b - a for a, b in itertools.pairwise(ordered)]


def measure(base: str, flood: int, rounds: int) -> dict[str, Any]:
    with httpx.Client(base_url=base, timeout=60, headers=bearer(TOKEN)) as admin:
        a, b = tenant_client(base, admin, "a"), tenant_client(base, admin, "b")
    try:
        pickup = idle_pickup(b, IDLE_JOBS)
        flood_began = time.time()
        tag = 0
        fair: list[float] = []
        ahead: list[int] = []
        queued_then: list[int] = []
        for _ in range(rounds):
            tag = top_up(a, flood, tag)
            queued_then.append(a.queued())
            job = b.wait_started(b.submit(200_000 + len(fair)))
            fair.append(wait_of(job))
            ahead.append(starts_between(a, parse_time(job["created_at"]), parse_time(job["started_at"])))
        turns = turn_seconds(a, flood_began)
        tag = top_up(a, flood, tag)
        queued_then.append(a.queued())
        fifo = wait_of(a.wait_started(a.submit(tag, FLOOD_JOB)))
    finally:
        a.http.close()
        b.http.close()
    pickup_median, turn_median = statistics.median(pickup), statistics.median(turns)
    fair_median = statistics.median(fair)
    return {
        "idle_pickup_s": spread(pickup),
        "turn_s": spread(turns),
        "b_wait_s": spread(fair),
        "a_jobs_started_ahead_of_b": ahead,
        "a_queued_before_each_round_and_fifo": queued_then,
        "fifo_wait_s": fifo,
        "ratio_b_wait_to_pickup": fair_median / pickup_median,
        "ratio_b_wait_to_turn": fair_median / turn_median,
        "ratio_fifo_to_b_wait": fifo / fair_median,
    }


def run_one(database_url: str | None, workers: int, flood: int, rounds: int, log: Path) -> dict[str, Any]:
    settings = {"auth_token": TOKEN, "queue_max": str(10 * flood + 1000), "tenant_max_jobs": "0"}
    with contextlib.ExitStack() as stack:
        url = database_url
        if database_url and database_url.startswith("postgresql"):
            url = stack.enter_context(fresh_postgres(database_url))
        served = stack.enter_context(catplan_serve(url, workers, "auto", log, settings=settings))
        return measure(served.base, flood, rounds)


def markdown(runs: dict[str, dict[str, Any]], workers: int, flood: int, rounds: int) -> str:
    lines = [
        "# Fair queueing: tenant B's one job while tenant A has a flood queued",
        "",
        f"{workers} worker(s); tenant A topped up to {flood} queued case-study jobs before each of {rounds}",
        "rounds, then B submits one trivial job; B's wait = its started_at - created_at. A turn = the",
        "interval between consecutive starts of A's jobs. Medians; ratios of medians.",
        "",
        "| database | idle pick-up (ms) | turn (ms) | B's wait (ms) | B / pick-up | B / turn "
        "| A's jobs started ahead of B | FIFO wait (s) | FIFO / B |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in runs.items():
        lines.append(
            f"| {name} | {1000 * r['idle_pickup_s']['median']:.1f} | {1000 * r['turn_s']['median']:.1f} "
            f"| {1000 * r['b_wait_s']['median']:.1f} (max {1000 * r['b_wait_s']['max']:.1f}) "
            f"| {r['ratio_b_wait_to_pickup']:.2f} | {r['ratio_b_wait_to_turn']:.2f} "
            f"| {r['a_jobs_started_ahead_of_b']} | {r['fifo_wait_s']:.2f} | {r['ratio_fifo_to_b_wait']:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--database-url", action="append", help="`sqlite` or a PostgreSQL URL (repeatable)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--flood", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument(
        "--tag",
        default="",
        help="suffix of the results file name (without one, results/fair_queue.* is replaced)",
    )
    args = parser.parse_args()
    runs: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="catplan-fair-") as scratch:
        for database in args.database_url or ["sqlite"]:
            url = None if database == "sqlite" else database
            name = "sqlite" if url is None else "postgresql"
            runs[name] = run_one(url, args.workers, args.flood, args.rounds, Path(scratch) / f"{name}.log")
    payload = {
        "machine": machine(),
        "workers": args.workers,
        "flood": args.flood,
        "rounds": args.rounds,
        "runs": runs,
    }
    write("fair_queue" + args.tag, payload, markdown(runs, args.workers, args.flood, args.rounds))


if __name__ == "__main__":
    main()
