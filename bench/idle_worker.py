"""The CPU an idle worker uses: `catplan serve --workers 1` on a fresh SQLite file (or, with
``--postgres URL``, a fresh database on that PostgreSQL server), no job submitted.

Why: an idle worker polls the queue every ``worker_poll_s`` (10 ms), and on a 2-core machine what the poll
costs is taken from the workers that solve. Each tree given (this checkout by default; another one, e.g.
``git worktree add /tmp/base HEAD`` made before a change, runs on this checkout's interpreter with its own
code first on ``PYTHONPATH``) starts a server on a free port, waits until ``/readyz`` answers, lets it
settle for ``--settle`` seconds (the worker's start: it is then looked for, up to 10 s more), then reads
the worker process's user + system CPU ticks (``/proc/PID/stat``) over ``--seconds``; on PostgreSQL also the
transactions the server counted on that database meanwhile (``pg_stat_database``; its counts of other
sessions reach it within about a second, so a 10 s window is within a tenth). The trees alternate run by run,
so that the machine's load hits each alike. Results go to ``bench/results/idle_worker{tag}.{json,md}``.

Run::

    .venv/bin/python -m bench.idle_worker --runs 3
    .venv/bin/python -m bench.idle_worker --base /tmp/base --runs 3 --tag _claimable
    .venv/bin/python -m bench.idle_worker --base /tmp/base --runs 3 \
        --postgres postgresql://postgres@127.0.0.1:5432/postgres --tag _listen
    .venv/bin/python -m bench.idle_worker --base /tmp/base --runs 3 --streams 50 --tag _streams

With ``--streams N`` the API process is measured instead: ``catplan serve --workers 0``, N jobs submitted
(queued for ever) and an event stream open on each, as a fleet client follows its jobs.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy.engine import make_url

from bench.common import machine, write
from bench.service_load import children, cpu_seconds, free_port, fresh_postgres

HERE = Path(__file__).resolve().parent.parent


def _worker_pid(server: int, wait_s: float = 10.0) -> int:
    """The one worker process under the server process ``server`` (its children, by /proc), waited for up
    to ``wait_s`` (the supervisor spawns it beside readiness)."""
    deadline = time.monotonic() + wait_s
    while True:
        for pid in children(server):
            with contextlib.suppress(OSError):
                if b"service.runtime.worker_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    return pid
        if time.monotonic() > deadline:
            raise RuntimeError(f"no worker process under the server {server}")
        time.sleep(0.2)


@dataclass
class Run:
    """One run's figures: the idle worker's CPU seconds per wall second, and on PostgreSQL the database's
    transactions per second (None on SQLite)."""

    cpu: float
    transactions: float | None


@contextlib.contextmanager
def _database(data: Path, postgres: str | None) -> Iterator[tuple[str, Callable[[], int] | None]]:
    """The run's database URL, and on PostgreSQL a reader of its transaction count; a fresh SQLite file under
    ``data``, or a fresh database on the server of ``postgres`` (dropped after the run)."""
    if postgres is None:
        yield f"sqlite:///{data}/idle.db", None
        return
    import psycopg  # the postgres extra: only for this option

    admin_url = make_url(postgres).set(drivername="postgresql").render_as_string(hide_password=False)
    with fresh_postgres(postgres) as url, psycopg.connect(admin_url, autocommit=True) as admin:
        name = make_url(url).database

        def transactions() -> int:
            row = admin.execute(
                "SELECT xact_commit + xact_rollback FROM pg_stat_database WHERE datname = %s", (name,)
            ).fetchone()
            admin.execute("SELECT pg_stat_clear_snapshot()")  # the next read sees the counts of then
            return int(row[0]) if row is not None else 0

        yield url, transactions


def measure(tree: Path, seconds: float, settle: float, postgres: str | None = None, streams: int = 0) -> Run:
    """One run: what the idle worker takes over ``seconds``, or with ``streams`` the API with that many event
    streams open on queued jobs and no worker (:class:`Run`)."""
    data = Path(tempfile.mkdtemp(prefix="catplan-idle-"))
    with _database(data, postgres) as (url, transactions):
        return _measure(tree, seconds, settle, data, url, transactions, streams)


def _open_streams(port: int, count: int, stop: threading.Event) -> None:
    """``count`` queued jobs (a 1-agent problem; no worker takes them) and an event stream open on each."""
    problem = {
        "environment": {"grid": {"rows": 2, "cols": 2}, "labels": {"Goal": ["1,1"]}},
        "agents": [{"id": "a", "capabilities": [], "start": "0,0", "task": "F[0,3] <Goal>"}],
    }

    def follow(job_id: str) -> None:
        with contextlib.suppress(httpx.HTTPError):  # the server going away at the end of the run
            url = f"http://127.0.0.1:{port}/v1/jobs/{job_id}/events"
            with httpx.stream("GET", url, timeout=None) as response:
                for _ in response.iter_lines():
                    if stop.is_set():
                        return

    for _ in range(count):
        job = httpx.post(f"http://127.0.0.1:{port}/v1/jobs", json=problem, timeout=30)
        job.raise_for_status()
        threading.Thread(target=follow, args=(job.json()["id"],), daemon=True).start()


def _measure(
    tree: Path,
    seconds: float,
    settle: float,
    data: Path,
    url: str,
    transactions: Callable[[], int] | None,
    streams: int,
) -> Run:
    port = free_port()
    environment = {
        **os.environ,
        "PYTHONPATH": str(tree),
        "CATPLAN_DATA_DIR": str(data),
        "DATABASE_URL": url,
        "CATPLAN_AUTO_MIGRATE": "true",  # a fresh PostgreSQL database is empty (a SQLite file is made anyway)
    }
    if streams:
        environment["CATPLAN_READY_REQUIRES_WORKERS"] = "false"  # no worker: the jobs stay queued
    command = [sys.executable, "-m", "service.runtime.cli", "serve", "--host", "127.0.0.1"]
    command += ["--port", str(port), "--workers", "0" if streams else "1"]
    stop = threading.Event()
    with open(data / "server.log", "w") as log:
        server = subprocess.Popen(
            command, cwd=tree, env=environment, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline or server.poll() is not None:
                raise RuntimeError(f"the server of {tree} did not become ready; see {data / 'server.log'}")
            time.sleep(0.2)
        if streams:
            _open_streams(port, streams, stop)
        time.sleep(settle)
        # With streams the API itself (the server process: no worker under it); else the one worker.
        worker = server.pid if streams else _worker_pid(server.pid)
        counted = transactions() if transactions is not None else 0
        before, started = cpu_seconds(worker), time.monotonic()
        time.sleep(seconds)
        cpu = cpu_seconds(worker) - before
        elapsed = time.monotonic() - started
        rate = None if transactions is None else (transactions() - counted) / elapsed
        return Run(cpu / elapsed, rate)
    finally:
        stop.set()
        with contextlib.suppress(ProcessLookupError):  # a server that did not start has gone already
            os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--base", type=Path, default=None, help="another checkout to measure beside this one")
    parser.add_argument("--runs", type=int, default=3, help="runs per tree")
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds measured per run")
    parser.add_argument("--settle", type=float, default=5.0, help="seconds after readiness before measuring")
    parser.add_argument("--tag", default="", help="suffix of the result files")
    parser.add_argument(
        "--postgres",
        default=None,
        metavar="URL",
        help="a PostgreSQL server (any database of it: each run creates and drops its own) instead of SQLite",
    )
    parser.add_argument(
        "--streams",
        type=int,
        default=0,
        metavar="N",
        help="measure the API instead, with N event streams open on queued jobs and no worker",
    )
    args = parser.parse_args(argv)
    if args.runs < 1 or args.seconds <= 0 or args.settle < 0 or args.streams < 0:
        parser.error("--runs must be at least 1, --seconds above 0, --settle and --streams at least 0")
    trees = {"this": HERE} | ({"base": args.base.resolve()} if args.base is not None else {})
    runs: dict[str, list[Run]] = {name: [] for name in trees}
    for run in range(args.runs):
        for name, tree in trees.items():
            measured = measure(tree, args.seconds, args.settle, args.postgres, args.streams)
            runs[name].append(measured)
            rate = "" if measured.transactions is None else f", {measured.transactions:.1f} transactions/s"
            print(f"run {run + 1} {name}: {100 * measured.cpu:.1f}% of a core{rate}", flush=True)
    shares = {name: [r.cpu for r in values] for name, values in runs.items()}
    medians = {name: statistics.median(values) for name, values in shares.items()}
    database = "SQLite file" if args.postgres is None else "PostgreSQL"
    what = f"API CPU with {args.streams} open event streams" if args.streams else "idle worker CPU"
    lines = [
        f"Database: {database}.",
        "",
        f"| tree | {what}, % of a core (median) | runs | database transactions / s (median) |",
        "|---|---|---|---|",
    ]
    for name, values in shares.items():
        cpu = ", ".join(f"{100 * v:.1f}" for v in values)
        rates = [r.transactions for r in runs[name] if r.transactions is not None]
        rate = f"{statistics.median(rates):.1f}" if rates else "-"
        lines.append(f"| {name} ({trees[name]}) | {100 * medians[name]:.1f} | {cpu} | {rate} |")
    if "base" in medians and medians["base"] > 0:
        lines.append(f"\nthis / base (CPU): {medians['this'] / medians['base']:.2f}")
    result: dict[str, Any] = {
        "machine": machine(),
        "database": database,
        "streams": args.streams,
        "shares": shares,
        "medians": medians,
        "transactions_per_s": {name: [r.transactions for r in values] for name, values in runs.items()},
    }
    write(f"idle_worker{args.tag}", result, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
