"""Real-process fixtures for the service tests: a ``serve()`` subprocess on a free port, its workers, its DB.

:func:`start_server` runs ``python -c "from service.server import serve; serve(...)"`` (the same function
``catplan serve`` calls) with a temporary data directory, so the API runs under uvicorn and the workers are
real processes spawned by the supervisor. Tests drive it with httpx, read its SQLite file directly to check
what was stored, and kill its workers with SIGKILL. Every process a test starts is stopped at teardown.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.conftest import ROOT, fixture

TERMINAL = {"succeeded", "failed", "cancelled"}

FAST_ENV = {
    # Short leases and polls so reclaim, cancel and shutdown are quick to observe; one solver thread each
    # so two workers fit the two cores.
    "CATPLAN_LEASE_S": "2",
    "CATPLAN_HEARTBEAT_S": "0.5",
    "CATPLAN_CANCEL_POLL_S": "0.25",
    "CATPLAN_WORKER_POLL_S": "0.05",
    "CATPLAN_PROGRESS_INTERVAL_S": "1.0",
    "CATPLAN_SSE_POLL_S": "0.1",
    "CATPLAN_SHUTDOWN_GRACE_S": "5",
    "CATPLAN_MAX_SOLVER_THREADS": "1",
    "CATPLAN_LOG_LEVEL": "info",
}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def children_of(pid: int) -> list[int]:
    """Pids of the live processes whose parent is ``pid`` (read from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # Field 4 of /proc/PID/stat is the parent pid; the command name (field 2) may contain spaces.
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(entry.name))
    return found


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@dataclass
class Server:
    """A running ``serve()`` subprocess."""

    port: int
    data_dir: Path
    process: subprocess.Popen[bytes]
    log_path: Path
    token: str | None = None
    workers: int = 0
    known_children: set[int] = field(default_factory=set)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def db_path(self) -> Path:
        return self.data_dir / "catplan.db"

    def client(self, *, auth: bool = True, timeout: float = 30.0) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.token}"} if auth and self.token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=timeout)

    def worker_pids(self) -> list[int]:
        pids = children_of(self.process.pid)
        self.known_children.update(pids)
        return pids

    def query(self, sql: str, *params: Any) -> list[tuple[Any, ...]]:
        """Read the server's SQLite database directly (read-only)."""
        conn = sqlite3.connect(f"file:{self.db_path}?mode=ro", uri=True, timeout=10)
        try:
            return list(conn.execute(sql, params).fetchall())
        finally:
            conn.close()

    def log_tail(self, lines: int = 60) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int | None:
        """Stop the server (and so its workers); SIGKILL everything left after ``timeout``."""
        self.worker_pids()
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        deadline = time.monotonic() + timeout
        for pid in self.known_children:
            while alive(pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            if alive(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        return self.process.returncode


def start_server(
    data_dir: Path, *, workers: int, env: dict[str, str] | None = None, token: str | None = None
) -> Server:
    """Start ``serve('127.0.0.1', port, workers)`` with ``data_dir`` and wait until it is ready."""
    data_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("CATPLAN_") and k != "DATABASE_URL"}
    full_env.update(FAST_ENV)
    full_env["CATPLAN_DATA_DIR"] = str(data_dir)
    if token:
        full_env["CATPLAN_AUTH_TOKEN"] = token
    full_env.update(env or {})
    log_path = data_dir / f"server-{port}.log"
    code = f"from service.server import serve; serve('127.0.0.1', {port}, {workers})"
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            [sys.executable, "-c", code],
            cwd=ROOT,
            env=full_env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    server = Server(port, data_dir, process, log_path, token=token, workers=workers)
    deadline = time.monotonic() + 60
    path = "/readyz" if workers else "/healthz"
    while True:
        if process.poll() is not None:
            raise RuntimeError(f"server exited during start-up:\n{server.log_tail()}")
        try:
            if httpx.get(server.url + path, timeout=2).status_code == 200:
                break
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            server.stop()
            raise RuntimeError(f"server not ready within 60 s:\n{server.log_tail()}")
        time.sleep(0.1)
    server.worker_pids()
    return server


ServerFactory = Callable[..., Server]


@pytest.fixture
def server_factory(tmp_path: Path) -> Iterator[ServerFactory]:
    """Start servers for one test (``factory(workers=N, env=..., data_dir=...)``); all stopped at teardown."""
    started: list[Server] = []

    def factory(
        *,
        workers: int,
        env: dict[str, str] | None = None,
        data_dir: Path | None = None,
        token: str | None = None,
    ) -> Server:
        server = start_server(data_dir or tmp_path / "data", workers=workers, env=env, token=token)
        started.append(server)
        return server

    yield factory
    for server in started:
        server.stop()
        print(f"--- log of server on port {server.port} ---\n{server.log_tail(40)}")


@pytest.fixture(scope="module")
def shared_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One server with 2 workers, a bearer token and a 64 KiB body limit, shared by a module's tests."""
    env = {"CATPLAN_MAX_BODY_BYTES": "65536", "CATPLAN_SSE_KEEPALIVE_S": "0.5", "CATPLAN_MAX_WAIT_S": "3"}
    server = start_server(tmp_path_factory.mktemp("shared"), workers=2, env=env, token="s3cret-token")
    yield server
    server.stop()


# -- problems ----------------------------------------------------------------------------------------------


def case_study(agents: int = 3, **options: Any) -> dict[str, Any]:
    """The paper's case study (with CATs), with some options changed."""
    data = fixture(f"case_study_{agents}_agents_cat.json")
    data.setdefault("options", {}).update(options)
    return data


def tiny_problem(tag: int = 0) -> dict[str, Any]:
    """A one-agent problem that solves in milliseconds; ``tag`` makes each body distinct (via M)."""
    return {
        "environment": {"grid": {"rows": 1, "cols": 3}, "labels": {"Goal": ["0,2"]}},
        "agents": [{"id": "a", "capabilities": [], "start": "0,0", "task": "F[0,2] <Goal>"}],
        "options": {"M": 10 + tag, "time_limit_s": 10},
    }


def long_problem(time_limit_s: float = 30.0) -> dict[str, Any]:
    """The 5-agent case study with every agent doubled (10 agents), on CP-SAT with one thread.

    Measured on this machine: the first incumbent after about 1.7 s, improving ones after it, and no proof of
    optimality within 15 s, so the solve runs to its time limit while reporting progress.
    """
    data = case_study(5, time_limit_s=time_limit_s)
    data["agents"] += [{**agent, "id": agent["id"] + "_b"} for agent in data["agents"]]
    return data


def wait_for(
    client: httpx.Client, job_id: str, predicate: Callable[[dict[str, Any]], bool], timeout: float = 60.0
) -> dict[str, Any]:
    """Poll ``GET /v1/jobs/{id}`` until ``predicate(job)``; fail the test after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    job: dict[str, Any] = {}
    while time.monotonic() < deadline:
        job = client.get(f"/v1/jobs/{job_id}").json()
        if predicate(job):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not reach the expected state in {timeout} s: {json.dumps(job)}")


def finished(job: dict[str, Any]) -> bool:
    return job.get("status") in TERMINAL
