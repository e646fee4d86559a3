"""The CPU an idle worker uses: `catplan serve --workers 1` on a fresh SQLite file, no job submitted.

Why: an idle worker polls the queue every ``worker_poll_s`` (10 ms), and on a 2-core machine what the poll
costs is taken from the workers that solve. Each tree given (this checkout by default; another one, e.g.
``git worktree add /tmp/base HEAD`` made before a change, runs on this checkout's interpreter with its own
code first on ``PYTHONPATH``) starts a server on a free port, waits until ``/readyz`` answers, lets it
settle for ``--settle`` seconds (the worker's start: it is then looked for, up to 10 s more), then reads
the worker process's user + system CPU ticks (``/proc/PID/stat``) over ``--seconds``. The trees alternate
run by run, so that the machine's load hits each alike. Results go to
``bench/results/idle_worker{tag}.{json,md}``.

Run::

    .venv/bin/python -m bench.idle_worker --runs 3
    .venv/bin/python -m bench.idle_worker --base /tmp/base --runs 3 --tag _claimable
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
import time
from pathlib import Path
from typing import Any

import httpx

from bench.common import machine, write
from bench.service_load import children, cpu_seconds, free_port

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


def measure(tree: Path, seconds: float, settle: float) -> float:
    """One run: the idle worker's CPU seconds per wall second over ``seconds``."""
    port = free_port()
    data = Path(tempfile.mkdtemp(prefix="catplan-idle-"))
    environment = {
        **os.environ,
        "PYTHONPATH": str(tree),
        "CATPLAN_DATA_DIR": str(data),
        "DATABASE_URL": f"sqlite:///{data}/idle.db",
    }
    command = [sys.executable, "-m", "service.runtime.cli", "serve", "--host", "127.0.0.1"]
    command += ["--port", str(port), "--workers", "1"]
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
        time.sleep(settle)
        worker = _worker_pid(server.pid)
        before, started = cpu_seconds(worker), time.monotonic()
        time.sleep(seconds)
        return (cpu_seconds(worker) - before) / (time.monotonic() - started)
    finally:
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
    args = parser.parse_args(argv)
    if args.runs < 1 or args.seconds <= 0 or args.settle < 0:
        parser.error("--runs must be at least 1, --seconds above 0 and --settle at least 0")
    trees = {"this": HERE} | ({"base": args.base.resolve()} if args.base is not None else {})
    shares: dict[str, list[float]] = {name: [] for name in trees}
    for run in range(args.runs):
        for name, tree in trees.items():
            share = measure(tree, args.seconds, args.settle)
            shares[name].append(share)
            print(f"run {run + 1} {name}: {100 * share:.1f}% of a core", flush=True)
    medians = {name: statistics.median(values) for name, values in shares.items()}
    lines = ["| tree | idle worker CPU, % of a core (median) | runs |", "|---|---|---|"]
    for name, values in shares.items():
        runs = ", ".join(f"{100 * v:.1f}" for v in values)
        lines.append(f"| {name} ({trees[name]}) | {100 * medians[name]:.1f} | {runs} |")
    if "base" in medians and medians["base"] > 0:
        lines.append(f"\nthis / base: {medians['this'] / medians['base']:.2f}")
    result: dict[str, Any] = {"machine": machine(), "shares": shares, "medians": medians}
    write(f"idle_worker{args.tag}", result, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
