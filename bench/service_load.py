"""Load on the real service (issue 4 item 7, issue 7 item 6): submission throughput, a trivial job's overhead.

For each database asked for (SQLite by default; a PostgreSQL URL gets a fresh database created for the run
and dropped after it), a real ``catplan serve`` runs in a subprocess with N worker processes, and:

(a) C client threads submit a trivial 1-agent problem (``POST /v1/jobs``) as fast as they can for S seconds
    while the workers solve what they submitted: throughput and latency percentiles of the submissions, and
    how fast the workers finished the backlog;
(b) ~50 jobs are submitted one after the other with ``?wait`` on an idle server: the end-to-end overhead of a
    trivial job is the time from sending the request to having the finished job, minus the plan's
    ``solve_seconds``; the job's timestamps split it into queue pick-up, worker bookkeeping and notification.

``--http asyncio-h11`` and ``--http auto`` choose uvicorn's event loop and HTTP parser (``auto`` takes uvloop
and httptools when installed, as ``uvicorn[standard]`` does); several values are run one after the other in
the same invocation, so they see the same machine load. Goals (issue 4, on a 2-core machine): >= 300
submissions/s with p99 < 100 ms, median overhead < 50 ms. Usage::

    python -m bench.service_load [--database-url URL ...] [--workers N] [--clients C] [--seconds S]
        [--overhead-jobs 50] [--http auto|asyncio-h11 ...]

``--database-url sqlite`` names the default SQLite file; repeat the flag to run several databases side by
side. Results go to ``bench/results/service_load.{json,md}``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx

from bench.common import machine, spread, write

ROOT = Path(__file__).resolve().parents[1]

TRIVIAL: dict[str, Any] = {
    # One agent, three cells, F[0,2] <Goal>: CP-SAT proves it optimal in milliseconds.
    "environment": {"grid": {"rows": 1, "cols": 3}, "labels": {"Goal": ["0,2"]}},
    "agents": [{"id": "a", "capabilities": [], "start": "0,0", "task": "F[0,2] <Goal>"}],
    "options": {"time_limit_s": 5, "num_workers": 1},
}
BODY = json.dumps(TRIVIAL).encode()
JSON = {"content-type": "application/json"}
WARMUP_S = 1.0

# uvicorn's defaults pick uvloop and httptools when they are installed; this launcher pins the pure-Python
# asyncio loop and h11 parser instead, to compare both in one run without uninstalling anything.
PIN_ASYNCIO_H11 = (
    "import uvicorn.config as c; "
    "c.LOOP_FACTORIES['auto'] = c.LOOP_FACTORIES['asyncio']; "
    "c.HTTP_PROTOCOLS['auto'] = c.HTTP_PROTOCOLS['h11']; "
)


# -- the server ----------------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@contextlib.contextmanager
def fresh_postgres(url: str) -> Iterator[str]:
    """A new, empty database on the server of ``url`` (dropped afterwards); yields its URL."""
    import psycopg  # only needed for PostgreSQL runs

    name = f"catplan_bench_{uuid.uuid4().hex[:10]}"
    admin = url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    base, _, _ = admin.rpartition("/")
    try:
        yield f"{base}/{name}"
    finally:
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@dataclass
class Served:
    """A running ``catplan serve``: its base URL and its process id (the API; the workers are children)."""

    base: str
    pid: int


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (from /proc, in clock ticks)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
    return found


@contextlib.contextmanager
def catplan_serve(
    database_url: str | None,
    workers: int,
    http: str,
    log_path: Path,
    nice: int = 0,
    settings: dict[str, str] | None = None,
) -> Iterator[Served]:
    """``catplan serve`` on a free port (SQLite in a temporary data dir if no URL) until the block ends."""
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="catplan-load-") as data_dir:
        env = {k: v for k, v in os.environ.items() if not k.startswith("CATPLAN_") and k != "DATABASE_URL"}
        env["CATPLAN_DATA_DIR"] = data_dir
        env["CATPLAN_MAX_SOLVER_THREADS"] = "1"
        env.update({f"CATPLAN_{k.upper()}": v for k, v in (settings or {}).items()})
        if database_url:
            env["DATABASE_URL"] = database_url
        # A fresh database gets its schema as an operator would give it one (PostgreSQL is not migrated
        # implicitly at start).
        upgrade = "import sys; from service.runtime.cli import main; sys.exit(main(['db', 'upgrade']))"
        with log_path.open("ab") as log:
            subprocess.run(
                [sys.executable, "-c", upgrade], cwd=ROOT, env=env, stdout=log, stderr=log, check=True
            )
        argv = ["serve", "--host", "127.0.0.1", "--port", str(port), "--workers", str(workers)]
        prefix = PIN_ASYNCIO_H11 if http == "asyncio-h11" else ""
        code = f"{prefix}import sys; from service.runtime.cli import main; sys.exit(main({argv!r}))"
        with log_path.open("ab") as log:
            process = subprocess.Popen(
                [sys.executable, "-c", code], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT
            )
        base = f"http://127.0.0.1:{port}"
        try:
            wait_ready(base, process, workers)
            for pid in children(process.pid):  # the worker processes
                os.setpriority(os.PRIO_PROCESS, pid, nice)
            yield Served(base, process.pid)
        finally:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def wait_ready(base: str, process: subprocess.Popen[bytes], workers: int) -> None:
    deadline = time.monotonic() + 60
    path = "/readyz" if workers else "/healthz"
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"catplan serve exited with {process.returncode} during start-up")
        with contextlib.suppress(httpx.TransportError):
            if httpx.get(base + path, timeout=2).status_code == 200:
                return
        time.sleep(0.1)
    raise RuntimeError("catplan serve was not ready within 60 s")


# -- (a) submissions under load ------------------------------------------------------------------------------


@dataclass
class Submissions:
    latencies: list[float] = field(default_factory=list)
    statuses: Counter[int] = field(default_factory=Counter)
    errors: int = 0
    total: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)


def submit_loop(base: str, window: tuple[float, float], stop: threading.Event, out: Submissions) -> None:
    """Submit until ``stop``; latencies are kept for requests inside the measuring ``window``."""
    begin, end = window
    mine: list[float] = []
    statuses: Counter[int] = Counter()
    errors = total = 0
    with httpx.Client(base_url=base, timeout=30) as client:
        while not stop.is_set():
            started = time.perf_counter()
            try:
                status = client.post("/v1/jobs", content=BODY, headers=JSON).status_code
            except httpx.HTTPError:
                status = 0
            finished = time.perf_counter()
            total += 1
            if begin <= started and finished <= end:
                mine.append(finished - started)
                statuses[status] += 1
                errors += status != 202
    with out.lock:
        out.latencies += mine
        out.statuses.update(statuses)
        out.errors += errors
        out.total += total


def open_jobs(client: httpx.Client) -> int:
    page = client.get("/v1/jobs", params={"status": ["queued", "running"], "limit": 200}).json()
    return len(page["items"])


def measure_submissions(served: Served, clients: int, seconds: float) -> dict[str, Any]:
    base = served.base
    out = Submissions()
    workers = children(served.pid)
    api_cpu, workers_cpu = cpu_seconds(served.pid), sum(cpu_seconds(pid) for pid in workers)
    client_cpu = time.process_time()
    stop = threading.Event()
    start = time.perf_counter()
    window = (start + WARMUP_S, start + WARMUP_S + seconds)
    threads = [
        threading.Thread(target=submit_loop, args=(base, window, stop, out), daemon=True)
        for _ in range(clients)
    ]
    for thread in threads:
        thread.start()
    time.sleep(WARMUP_S + seconds)
    stop.set()
    for thread in threads:
        thread.join()
    submitted_until = time.perf_counter()
    api_cpu = cpu_seconds(served.pid) - api_cpu
    client_cpu = time.process_time() - client_cpu
    # The workers' side: how long until every submitted job has finished (none will without workers).
    with httpx.Client(base_url=base, timeout=30) as client:
        while workers and open_jobs(client):
            time.sleep(0.2)
    drained = time.perf_counter()
    workers_cpu = sum(cpu_seconds(pid) for pid in workers) - workers_cpu
    lat = sorted(out.latencies)
    return {
        "clients": clients,
        "seconds": seconds,
        "requests_in_window": len(lat),
        "throughput_per_s": len(lat) / seconds,
        "latency_ms": {
            "p50": 1000 * percentile(lat, 0.50),
            "p95": 1000 * percentile(lat, 0.95),
            "p99": 1000 * percentile(lat, 0.99),
            "max": 1000 * lat[-1],
        },
        "statuses": {str(k): v for k, v in sorted(out.statuses.items())},
        "errors": out.errors,
        "submitted_total": out.total,
        "backlog_drained_s": drained - submitted_until,
        "jobs_finished_per_s": out.total / (drained - start) if workers else 0.0,
        # CPU time per request is what the shared, loaded cores cannot distort much: 1000 / it is the rate
        # one core could sustain for the API alone.
        "api_cpu_ms_per_submission": 1000 * api_cpu / out.total,
        "workers_cpu_ms_per_job": 1000 * workers_cpu / out.total if workers else 0.0,
        "client_cpu_ms_per_submission": 1000 * client_cpu / out.total,
    }


def percentile(ordered: list[float], q: float) -> float:
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


# -- (b) overhead of a trivial job ---------------------------------------------------------------------------


def parse_time(text: str) -> float:
    return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()


def measure_overhead(base: str, jobs: int) -> dict[str, Any]:
    """``jobs`` trivial jobs one after the other with ``?wait``: what the service adds to the solve."""
    totals, overheads, pickup, bookkeeping, notify, solve = [], [], [], [], [], []
    with httpx.Client(base_url=base, timeout=60) as client:
        for _ in range(jobs):
            started = time.perf_counter()
            response = client.post("/v1/jobs", params={"wait": 30}, content=BODY, headers=JSON)
            elapsed = time.perf_counter() - started
            answered_wall = time.time()
            job = response.json()
            if response.status_code != 200 or job["status"] != "succeeded":
                raise RuntimeError(f"trivial job did not succeed: {response.status_code} {job}")
            plan = client.get(f"/v1/jobs/{job['id']}/plan").json()
            created, begun, done = (parse_time(job[k]) for k in ("created_at", "started_at", "finished_at"))
            totals.append(elapsed)
            solve.append(plan["solve_seconds"])
            overheads.append(elapsed - plan["solve_seconds"])
            pickup.append(begun - created)
            bookkeeping.append(done - begun - plan["solve_seconds"])
            notify.append(answered_wall - done)
    ms = 1000.0
    return {
        "jobs": jobs,
        "overhead_ms": {k: v * ms for k, v in spread(overheads).items() if k != "n"},
        "end_to_end_ms": {k: v * ms for k, v in spread(totals).items() if k != "n"},
        "solve_seconds_median_ms": statistics.median(solve) * ms,
        "parts_median_ms": {
            "queued_to_claimed": statistics.median(pickup) * ms,
            "worker_bookkeeping": statistics.median(bookkeeping) * ms,
            "finished_to_answered": statistics.median(notify) * ms,
        },
    }


# -- driver --------------------------------------------------------------------------------------------------


def run(
    label: str, url: str | None, http: str, nice: int, args: argparse.Namespace, log_path: Path
) -> dict[str, Any]:
    """One server configuration: a fresh database, ``catplan serve``, then (a) and (b)."""
    name = f"[{label}, {http}, workers nice {nice}]"
    with contextlib.ExitStack() as stack:
        database_url = stack.enter_context(fresh_postgres(url)) if url else None
        settings = dict(item.split("=", 1) for item in args.set or [])
        served = stack.enter_context(
            catplan_serve(database_url, args.workers, http, log_path, nice, settings)
        )
        print(f"{name} submitting with {args.clients} clients for {args.seconds:.0f} s ...", flush=True)
        load = measure_submissions(served, args.clients, args.seconds)
        if args.workers < 1:
            raise SystemExit("--workers 0 measures submissions only; the overhead needs a worker")
        print(f"{name} {args.overhead_jobs} sequential trivial jobs ...", flush=True)
        overhead = measure_overhead(served.base, args.overhead_jobs)
    return {"database": label, "http": http, "workers_nice": nice, "submissions": load, "overhead": overhead}


def table(results: list[dict[str, Any]]) -> str:
    columns: list[tuple[str, Callable[[dict[str, Any]], str]]] = [
        ("database", lambda r: r["database"]),
        ("uvicorn", lambda r: r["http"]),
        ("workers nice", lambda r: str(r["workers_nice"])),
        ("submissions/s", lambda r: f"{r['submissions']['throughput_per_s']:.0f}"),
        ("p50 ms", lambda r: f"{r['submissions']['latency_ms']['p50']:.1f}"),
        ("p95 ms", lambda r: f"{r['submissions']['latency_ms']['p95']:.1f}"),
        ("p99 ms", lambda r: f"{r['submissions']['latency_ms']['p99']:.1f}"),
        ("errors", lambda r: str(r["submissions"]["errors"])),
        ("API CPU ms/submission", lambda r: f"{r['submissions']['api_cpu_ms_per_submission']:.2f}"),
        ("jobs finished/s", lambda r: f"{r['submissions']['jobs_finished_per_s']:.0f}"),
        ("worker CPU ms/job", lambda r: f"{r['submissions']['workers_cpu_ms_per_job']:.1f}"),
        ("client CPU ms/submission", lambda r: f"{r['submissions']['client_cpu_ms_per_submission']:.2f}"),
        ("overhead median ms", lambda r: f"{r['overhead']['overhead_ms']['median']:.1f}"),
        (
            "pick-up / worker / notify ms",
            lambda r: " / ".join(f"{v:.1f}" for v in r["overhead"]["parts_median_ms"].values()),
        ),
    ]
    lines = [
        "| " + " | ".join(name for name, _ in columns) + " |",
        "| " + " | ".join("---" if i < 3 else "---:" for i in range(len(columns))) + " |",
    ]
    lines += ["| " + " | ".join(cell(r) for _, cell in columns) + " |" for r in results]
    return "\n".join(lines)


def ratios(results: list[dict[str, Any]]) -> list[str]:
    """Every run against the first one (same invocation, so the same machine load)."""

    def label(r: dict[str, Any]) -> str:
        return f"{r['database']}/{r['http']}/nice {r['workers_nice']}"

    lines = []
    base = results[0]
    b = base["submissions"]
    for r in results[1:]:
        a = r["submissions"]
        lines.append(
            f"{label(r)} vs {label(base)}: "
            f"submissions/s x{a['throughput_per_s'] / b['throughput_per_s']:.2f}, "
            f"p99 x{a['latency_ms']['p99'] / b['latency_ms']['p99']:.2f}, API CPU/submission x"
            f"{a['api_cpu_ms_per_submission'] / b['api_cpu_ms_per_submission']:.2f}, overhead x"
            f"{r['overhead']['overhead_ms']['median'] / base['overhead']['overhead_ms']['median']:.2f}"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--database-url",
        action="append",
        metavar="URL",
        help="'sqlite' (default) or a PostgreSQL URL (a fresh database is created on it); repeatable",
    )
    parser.add_argument("--workers", type=int, default=2, metavar="N", help="worker processes (default 2)")
    parser.add_argument(
        "--clients", type=int, default=16, metavar="C", help="concurrent clients (default 16)"
    )
    parser.add_argument("--seconds", type=float, default=10.0, metavar="S", help="submission phase length")
    parser.add_argument("--overhead-jobs", type=int, default=50, metavar="K", help="sequential trivial jobs")
    parser.add_argument(
        "--http",
        action="append",
        choices=["auto", "asyncio-h11"],
        help="uvicorn loop/parser: 'auto' (uvloop+httptools if installed; default) or 'asyncio-h11'",
    )
    parser.add_argument(
        "--workers-nice",
        action="append",
        type=int,
        metavar="NICE",
        help="renice the worker processes after start (default 0: as the API); repeatable",
    )
    parser.add_argument(
        "--set",
        action="append",
        metavar="SETTING=VALUE",
        help="a server setting for every run, e.g. worker_poll_s=0.01 (CATPLAN_WORKER_POLL_S); repeatable",
    )
    parser.add_argument("--name", default="service_load", help="results file name under bench/results")
    args = parser.parse_args()
    urls = args.database_url or ["sqlite"]
    https = args.http or ["auto"]
    nices = args.workers_nice or [0]
    log_path = Path(tempfile.gettempdir()) / f"{args.name}-server.log"
    log_path.write_bytes(b"")
    results = []
    for url in urls:
        label = "sqlite" if url == "sqlite" else "postgresql"
        for http in https:
            for nice in nices:
                results.append(run(label, None if url == "sqlite" else url, http, nice, args, log_path))
    markdown = "\n\n".join(
        [
            f"Service load: {args.workers} workers, {args.clients} clients, {args.seconds:.0f} s of "
            f"submissions, {args.overhead_jobs} sequential trivial jobs (server log: {log_path})",
            table(results),
            "\n".join(f"- {line}" for line in ratios(results)),
        ]
    )
    print(markdown)
    payload = {"machine": machine(), "workers": args.workers, "settings": args.set or [], "results": results}
    payload["machine"]["uvloop_httptools_installed"] = _fast_stack_installed()
    write(args.name, payload, markdown)


def _fast_stack_installed() -> bool:
    try:
        import httptools  # noqa: F401
        import uvloop  # noqa: F401
    except ImportError:
        return False
    return True


if __name__ == "__main__":
    main()
