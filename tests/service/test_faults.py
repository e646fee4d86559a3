"""The database failing under a running service, and storage that cannot be used at start.

- PostgreSQL goes away mid-run: first its sessions are terminated over and over (``pg_terminate_backend``),
  then it refuses connections and is renamed away. While it is down the API answers 503 problem+json (never
  500, never a stack trace), ``/healthz`` stays up and ``/readyz`` says not ready; afterwards the API and the
  worker recover by themselves and every accepted job finishes exactly once.
- SQLite locked by another connection (``BEGIN EXCLUSIVE``): writes wait out the busy timeout and succeed,
  or fail cleanly with 503 when the lock outlives it; reads are not blocked (WAL); the worker carries on.
- At start: a data directory that cannot be created, is read-only or is full, a file that is not a database:
  exit code 1 and one readable line, no traceback. Real read-only and full file systems are small tmpfs
  mounts where this process may mount (root, as in CI); elsewhere a permission bit and the free-space
  threshold stand in for them.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import sqlite3
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.conftest import ROOT
from tests.service.conftest import (
    FAST_ENV,
    Server,
    admin_connection,
    case_study,
    finished,
    free_port,
    tiny_problem,
    wait_for,
)
from tests.service.test_resilience import assert_finished_once, assert_plan_passes_the_evaluator

UNAVAILABLE = "https://catplan.dev/problems/database-unavailable"


def assert_unavailable(response: httpx.Response) -> None:
    assert response.status_code == 503, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    assert response.json()["type"] == UNAVAILABLE
    assert response.headers["retry-after"] == "1"
    assert "Traceback" not in response.text and "psycopg" not in response.text


# -- PostgreSQL goes away -----------------------------------------------------------------------------------


def terminate_sessions(admin: Any, database: str) -> int:
    rows = admin.execute(
        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity"
        " WHERE datname = %s AND pid <> pg_backend_pid()",
        (database,),
    ).fetchall()
    return len(rows)


class Traffic:
    """A client thread submitting tiny jobs and listing jobs without pause, recording every answer."""

    def __init__(self, server: Server) -> None:
        self.client = server.client(timeout=30)
        self.statuses: Counter[tuple[str, int]] = Counter()
        self.accepted: dict[str, dict[str, Any]] = {}
        self.bad: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Traffic:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=60)
        self.client.close()

    def _run(self) -> None:
        tag = 1000
        while not self._stop.is_set():
            tag += 1
            problem = tiny_problem(tag)
            for response in (
                self.client.post("/v1/jobs", json=problem, headers={"Idempotency-Key": f"t{tag}"}),
                self.client.get("/v1/jobs", params={"limit": 3}),
            ):
                self.statuses[(response.request.method, response.status_code)] += 1
                if response.status_code == 202:
                    self.accepted[response.json()["id"]] = problem
                elif response.status_code == 503:
                    try:
                        assert_unavailable(response)
                    except AssertionError as exc:
                        self.bad.append(str(exc))
                elif response.status_code != 200:
                    self.bad.append(f"{response.status_code}: {response.text}")
            time.sleep(0.01)


@pytest.mark.postgres
@pytest.mark.parametrize("db_kind", ["postgresql"], indirect=True)
@pytest.mark.timing
def test_postgres_going_away_mid_run(server_factory: Callable[..., Server]) -> None:
    server = server_factory(workers=1)
    db = server.db
    with server.client() as client:
        long = case_study(3)
        accepted = {client.post("/v1/jobs", json=long).json()["id"]: long}
        wait_for(client, next(iter(accepted)), lambda j: j["status"] == "running", timeout=30)

        with Traffic(server) as traffic, admin_connection() as admin:
            # 1. Sessions killed every 50 ms for 3 s: each request either works or is a clean 503.
            end = time.monotonic() + 3
            killed = 0
            while time.monotonic() < end:
                killed += terminate_sessions(admin, db.name)
                time.sleep(0.05)
            assert killed > 10
            flapping = dict(traffic.statuses)

            # 2. The database refuses connections, and is renamed away, for 4 s.
            admin.execute(f'ALTER DATABASE "{db.name}" ALLOW_CONNECTIONS false')
            terminate_sessions(admin, db.name)
            admin.execute(f'ALTER DATABASE "{db.name}" RENAME TO "{db.name}_away"')
            try:
                time.sleep(0.5)
                job_id = next(iter(accepted))
                assert_unavailable(client.get(f"/v1/jobs/{job_id}"))
                assert_unavailable(client.post("/v1/jobs", json=tiny_problem(1)))
                assert_unavailable(client.get("/v1/jobs"))
                ready = client.get("/readyz")
                assert ready.status_code == 503 and ready.json()["type"].endswith("/not-ready")
                started = time.monotonic()
                assert client.get("/healthz").status_code == 200
                assert time.monotonic() - started < 1.0
                before = traffic.statuses[("POST", 202)]
                time.sleep(3.5)
                assert traffic.statuses[("POST", 202)] == before, "a job was accepted with no database"
            finally:
                admin.execute(f'ALTER DATABASE "{db.name}_away" RENAME TO "{db.name}"')
                admin.execute(f'ALTER DATABASE "{db.name}" ALLOW_CONNECTIONS true')
            back = time.monotonic()

            # 3. Back: the API recovers by itself (pool_pre_ping), without a restart.
            while client.get(f"/v1/jobs/{job_id}").status_code != 200:
                assert time.monotonic() - back < 10, "the API did not recover within 10 s"
                time.sleep(0.05)
            recovered_s = time.monotonic() - back
            time.sleep(1.0)  # some traffic after the outage too
        assert traffic.bad == [], traffic.bad[:5]
        statuses = dict(traffic.statuses)
        assert not any(status >= 500 and status != 503 for _, status in statuses), statuses
        assert statuses.get(("POST", 503), 0) > 0 and statuses.get(("POST", 202), 0) > 0, statuses
        accepted.update(traffic.accepted)

        # 4. The worker reconnected: every accepted job finishes, exactly once.
        deadline = time.monotonic() + 120
        for job_id in accepted:
            job = wait_for(client, job_id, finished, timeout=max(1.0, deadline - time.monotonic()))
            assert job["status"] == "succeeded", job
        assert client.get("/readyz").status_code == 200
        assert_plan_passes_the_evaluator(client, next(iter(accepted)), long)
    for job_id in accepted:
        assert_finished_once(server, job_id)
    log = server.log_path.read_text()
    assert "database unavailable" in log and "database reachable again" in log
    assert "Traceback" not in log
    print(
        f"PostgreSQL outage: {killed} sessions terminated in 3 s, then 4 s down; answers while flapping "
        f"{flapping}; all {len(accepted)} accepted jobs succeeded once; API recovered {recovered_s:.2f} s "
        "after the database came back"
    )


# -- SQLite locked ------------------------------------------------------------------------------------------


@contextlib.contextmanager
def exclusive_lock(path: Path) -> Iterator[None]:
    """Hold SQLite's write lock on ``path`` from another connection (as another process's writer would)."""
    conn = sqlite3.connect(path, isolation_level=None, timeout=10)
    try:
        conn.execute("BEGIN EXCLUSIVE")
        yield
        conn.execute("ROLLBACK")
    finally:
        conn.close()


def test_sqlite_locked_by_another_writer(server_factory: Callable[..., Server]) -> None:
    server = server_factory(workers=1, env={"CATPLAN_SQLITE_BUSY_TIMEOUT_MS": "1500"})
    with server.client() as client:
        first = client.post("/v1/jobs", params={"wait": 20}, json=tiny_problem(1)).json()
        assert first["status"] == "succeeded"

        # A lock shorter than the busy timeout: the write waits for it, then succeeds; reads go on.
        with ThreadPoolExecutor(1) as pool:
            with exclusive_lock(server.db_path):
                started = time.monotonic()
                read = client.get(f"/v1/jobs/{first['id']}")
                read_s = time.monotonic() - started
                assert read.status_code == 200 and read_s < 0.5, read_s
                pending = pool.submit(client.post, "/v1/jobs", json=tiny_problem(2))
                time.sleep(0.6)
                assert not pending.done(), "the write did not wait for the lock"
            waited = pending.result()
        waited_s = time.monotonic() - started
        assert waited.status_code == 202, waited.text
        assert waited_s >= 0.6

        # A lock that outlives the busy timeout: a clean 503, and the next write after it works.
        with exclusive_lock(server.db_path):
            started = time.monotonic()
            refused = client.post("/v1/jobs", json=tiny_problem(3))
            refused_s = time.monotonic() - started
            assert_unavailable(refused)
            assert 1.4 <= refused_s < 4.0, refused_s
            time.sleep(1.0)  # the worker meets the lock too
        accepted = client.post("/v1/jobs", json=tiny_problem(4))
        assert accepted.status_code == 202
        for job_id in (waited.json()["id"], accepted.json()["id"]):
            assert wait_for(client, job_id, finished, timeout=30)["status"] == "succeeded"
    assert server.query("SELECT count(*) FROM jobs") == [(3,)]
    log = server.log_path.read_text()
    assert "Traceback" not in log
    # The worker met the lock as well: logged, and its end. In its claim loop or heartbeat (an outage, which
    # ends "reachable again"), or in a job's final write if the lock came while it finished one (a retried
    # write, which ends "went through"); which one depends on where the worker was when the lock came.
    met = re.search(r"database unavailable \((\w+)\): OperationalError: database is locked", log)
    assert met is not None, log
    if met[1] in ("claim", "heartbeat"):
        assert "database reachable again" in log
    else:
        assert re.search(rf"{met[1]} went through after \d+ tries", log), log
    print(
        f"SQLite lock: a read took {read_s * 1000:.0f} ms, a write waited {waited_s:.2f} s, "
        f"a 503 came after {refused_s:.2f} s"
    )


# -- storage at start ---------------------------------------------------------------------------------------


def _mount(*args: str) -> bool:
    return subprocess.run(["mount", *args], capture_output=True, timeout=10).returncode == 0


@contextlib.contextmanager
def tmpfs(path: Path, size: str) -> Iterator[bool]:
    """A tmpfs of ``size`` at ``path`` if this process may mount one (yields whether it did)."""
    path.mkdir(parents=True, exist_ok=True)
    mounted = _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path))
    try:
        yield mounted
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=10)


def fill(directory: Path) -> None:
    """Write into ``directory`` until its file system is full."""
    with (directory / "filler").open("wb", buffering=0) as handle:
        try:
            while True:
                handle.write(b"\0" * 4096)
        except OSError as exc:
            assert exc.errno == errno.ENOSPC, exc


def start(command: str, env: dict[str, str], port: int | None = None) -> subprocess.CompletedProcess[str]:
    """``catplan COMMAND`` (``serve`` with one worker, on ``port`` or a free one) to its end."""
    args = [command]
    if command == "serve":
        args += ["--workers", "1", "--port", str(port or free_port())]
    return run_catplan(args, env)


def run_catplan(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """``catplan ARGS`` with FAST_ENV and ``env`` (no other CATPLAN_* setting of this process), to its end."""
    full = {k: v for k, v in os.environ.items() if not k.startswith("CATPLAN_") and k != "DATABASE_URL"}
    full.update(FAST_ENV)
    full.update(env)
    return subprocess.run(
        [sys.executable, "-m", "service.runtime.cli", *args],
        cwd=ROOT,
        env=full,
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )


def test_unusable_storage_stops_the_start_with_one_line(tmp_path: Path) -> None:
    cases: dict[str, tuple[str, dict[str, str], str]] = {}
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    cases["not creatable"] = (
        "serve",
        {"CATPLAN_DATA_DIR": str(blocker / "data")},
        f"error: cannot create the data directory {blocker / 'data'}: Not a directory",
    )
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "catplan.db").write_bytes(b"this is not a SQLite database, whatever its name" * 100)
    cases["not a database"] = (
        "serve",
        {"CATPLAN_DATA_DIR": str(garbage)},
        f"error: cannot use the database sqlite:///{garbage / 'catplan.db'}: "
        "DatabaseError: file is not a database",
    )

    with contextlib.ExitStack() as stack:
        read_only = tmp_path / "ro"
        full = tmp_path / "full"
        if stack.enter_context(tmpfs(read_only, "1m")):
            (read_only / "data").mkdir()
            assert _mount("-o", "remount,ro", str(read_only))
            reason = "Read-only file system"
        else:  # not allowed to mount: a directory without write permission (meaningless for root)
            assert os.geteuid() != 0, "root may mount: the tmpfs branch should have run"
            (read_only / "data").mkdir()
            (read_only / "data").chmod(0o500)
            stack.callback((read_only / "data").chmod, 0o700)
            reason = "Permission denied"
        for command in ("serve", "worker"):
            cases[f"read-only ({command})"] = (
                command,
                {"CATPLAN_DATA_DIR": str(read_only / "data")},
                f"error: the data directory {read_only / 'data'} cannot be written: {reason}",
            )
        if stack.enter_context(tmpfs(full, "256k")):
            fill(full)
            free_env: dict[str, str] = {}
        else:  # no tmpfs: ask for more free space than any disk has
            free_env = {"CATPLAN_MIN_FREE_BYTES": str(2**62)}
        cases["full"] = (
            "serve",
            {"CATPLAN_DATA_DIR": str(full), **free_env},
            f"error: the data directory {full} is full: ",
        )
        if not free_env:
            cases["full, no threshold"] = (
                "serve",
                {"CATPLAN_DATA_DIR": str(full), "CATPLAN_MIN_FREE_BYTES": "0"},
                f"error: the data directory {full} cannot be written: No space left on device",
            )

        with ThreadPoolExecutor(len(cases)) as pool:
            results = dict(zip(cases, pool.map(lambda c: start(c[0], c[1]), cases.values()), strict=True))

    for name, (_, _, expected) in cases.items():
        result = results[name]
        assert result.returncode == 1, (name, result.stdout, result.stderr)
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1, (name, result.stderr)
        assert "Traceback" not in result.stderr and result.stdout == ""
        assert lines[0].startswith(expected), (name, lines[0])


def test_a_busy_port_stops_the_start_with_exit_code_1_before_any_worker(tmp_path: Path) -> None:
    """uvicorn found the port taken only after the workers and webhook senders were running, and exited
    with its code 3, which the CLI's contract gives to "no plan"; a service that cannot start exits 1."""
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = start("serve", {"CATPLAN_DATA_DIR": str(tmp_path / "data")}, port)
    assert result.returncode == 1, (result.stdout, result.stderr)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines[-1] == f"error: cannot listen on 127.0.0.1:{port}: Address already in use", result.stderr
    assert "Traceback" not in result.stderr
    assert "started pid" not in result.stderr and "serving on" not in result.stderr, result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["serve", "--port", "99999"], "argument --port: a port is 0 to 65535, not 99999"),
        (["serve", "--port", "http"], "argument --port: not a whole number: 'http'"),
        (["serve", "--workers", "-1"], "argument --workers: must be at least 0, not -1"),
        # A supervisor of no workers ran until stopped, saying nothing.
        (["worker", "--concurrency", "0"], "argument --concurrency: must be at least 1, not 0"),
    ],
)
def test_a_bad_service_flag_is_bad_input_naming_it(tmp_path: Path, args: list[str], message: str) -> None:
    result = run_catplan(args, {"CATPLAN_DATA_DIR": str(tmp_path / "data")})
    assert result.returncode == 2, (result.stdout, result.stderr)
    assert result.stderr.splitlines()[-1] == f"error: {message}", result.stderr
    assert "Traceback" not in result.stderr and "internal error" not in result.stderr
    assert not (tmp_path / "data").exists()  # refused before anything was started or created


SERVICE_COMMANDS = [["serve", "--port", "0"], ["worker"], ["db", "current"], ["keys", "list"]]


@pytest.mark.parametrize("command", SERVICE_COMMANDS)
@pytest.mark.parametrize(
    ("env", "message"),
    [
        (
            {"CATPLAN_LEASE_S": "abc"},
            "error: invalid settings: CATPLAN_LEASE_S: Input should be a valid number, unable to parse "
            "string as a number",
        ),
        (
            {"DATABASE_URL": "bogus://x"},
            "error: invalid settings: DATABASE_URL (or CATPLAN_DATABASE_URL): must be a sqlite:///PATH or "
            "postgresql://USER@HOST/DB URL, not 'bogus'",
        ),
        (
            {"CATPLAN_AUTH_TOKEN": "s3cret", "CATPLAN_MAX_BODY_BYTES": "-5"},
            "error: invalid settings: CATPLAN_MAX_BODY_BYTES: Input should be greater than or equal to",
        ),
    ],
)
def test_invalid_settings_stop_a_service_command_with_one_line(
    tmp_path: Path, command: list[str], env: dict[str, str], message: str
) -> None:
    """Settings the environment got wrong were an "internal error" with pydantic's multi-line dump (or
    SQLAlchemy's missing plugin): a service that cannot start exits 1 with one line naming the variable."""
    result = run_catplan(command, {"CATPLAN_DATA_DIR": str(tmp_path / "data"), **env})
    assert result.returncode == 1, (result.stdout, result.stderr)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(message), result.stderr
    assert "s3cret" not in result.stderr  # names, never values
