"""Real-process fixtures for the service tests: a ``serve()`` subprocess on a free port, its workers, its DB.

:func:`start_server` runs ``python -c "from service.runtime.server import serve; serve(...)"`` (the same
function ``catplan serve`` calls) with a temporary data directory, so the API runs under uvicorn and the
workers are real processes spawned by the supervisor. Tests drive it with httpx, read its database directly
to check what was stored, and kill its workers with SIGKILL. Every process a test starts is stopped at
teardown.

**Both engines.** The store, worker and API suites run on SQLite and on PostgreSQL: ``shared_server`` and
the ``any_database`` fixture are parametrized over :data:`ENGINES`, and a test picks engines for
``server_factory`` with ``@pytest.mark.parametrize("db_kind", ENGINES, indirect=True)`` (SQLite alone by
default, for the heavy real-process tests). The PostgreSQL server is named by ``CATPLAN_TEST_POSTGRES_URL``
(``.ci/run`` sets it); each test, or each module for ``shared_server``, gets its own database
``catplan_test_<random>`` created from the ``postgres`` maintenance database, migrated with
``service.jobs.migrations.upgrade`` (what an operator's ``catplan db upgrade`` does) and dropped afterwards,
so tests run in any order. Without the variable the PostgreSQL cases are skipped with a reason; with CI=true,
or with a URL that does not answer, they fail.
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
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import psycopg
import pytest
from sqlalchemy.engine import make_url

from service.jobs import migrations
from service.jobs.db import make_engine
from service.settings import Settings
from tests.conftest import ROOT, fixture

TERMINAL = {"succeeded", "failed", "cancelled"}
CATPLAN = Path(sys.executable).parent / "catplan"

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


# -- databases ---------------------------------------------------------------------------------------------

POSTGRES_ENV = "CATPLAN_TEST_POSTGRES_URL"
ENGINES = ("sqlite", pytest.param("postgresql", marks=pytest.mark.postgres))
"""Parameters of the fixtures that run on both engines (PostgreSQL cases carry the ``postgres`` mark)."""

_reachable: dict[str, str | None] = {}


def postgres_server_url() -> str:
    """``CATPLAN_TEST_POSTGRES_URL``, checked to answer; skips (or fails with CI=true) where it is unset."""
    url = os.environ.get(POSTGRES_ENV, "").strip()
    if not url:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"{POSTGRES_ENV} is not set but CI=true: the PostgreSQL tests must run in CI")
        pytest.skip(f"{POSTGRES_ENV} is not set: PostgreSQL tests skipped (README: Running the tests)")
    if url not in _reachable:
        try:
            with psycopg.connect(_libpq(url, "postgres"), connect_timeout=5, autocommit=True) as conn:
                conn.execute("SELECT 1")
            _reachable[url] = None
        except psycopg.Error as exc:
            _reachable[url] = str(exc).strip().splitlines()[0]
    problem = _reachable[url]
    if problem is not None:
        pytest.fail(
            f"{POSTGRES_ENV}={make_url(url).render_as_string(hide_password=True)} does not answer: {problem}"
        )
    return url


def _libpq(url: str, database: str) -> str:
    """A libpq URI (what psycopg takes) for ``database`` on the server of ``url``."""
    parsed = make_url(url).set(drivername="postgresql", database=database)
    return parsed.render_as_string(hide_password=False)


def admin_connection(url: str | None = None) -> psycopg.Connection[Any]:
    """An autocommit connection to the ``postgres`` maintenance database of the test server."""
    return psycopg.connect(_libpq(url or postgres_server_url(), "postgres"), autocommit=True)


@contextlib.contextmanager
def postgres_database(*, migrate: bool = True) -> Iterator[str]:
    """A fresh database ``catplan_test_<random>`` on the test server (its URL), dropped on exit."""
    server = postgres_server_url()
    name = f"catplan_test_{uuid.uuid4().hex[:12]}"
    with admin_connection(server) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    url = _libpq(server, name)
    try:
        if migrate:
            engine = make_engine(Settings(database_url=url))
            try:
                migrations.upgrade(engine)
            finally:
                engine.dispose()
        yield url
    finally:
        with admin_connection(server) as conn:
            conn.execute(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS true')
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@dataclass(frozen=True)
class Database:
    """A test database: its kind, the URL the service is given (None: the embedded SQLite default under
    ``data_dir``) and direct read access for assertions."""

    kind: str
    url: str | None
    sqlite_path: Path | None = None

    @property
    def service_url(self) -> str:
        """The URL a separate worker host would be given."""
        if self.url is not None:
            return self.url
        assert self.sqlite_path is not None
        return f"sqlite:///{self.sqlite_path}"

    @property
    def name(self) -> str:
        """The PostgreSQL database name."""
        assert self.url is not None and self.kind == "postgresql"
        name = make_url(self.url).database
        assert name
        return name

    def query(self, sql: str, *params: Any) -> list[tuple[Any, ...]]:
        """Run one read-only query written with ``?`` placeholders, on either engine."""
        if self.kind == "sqlite":
            assert self.sqlite_path is not None
            conn = sqlite3.connect(f"file:{self.sqlite_path}?mode=ro", uri=True, timeout=10)
            try:
                return list(conn.execute(sql, params).fetchall())
            finally:
                conn.close()
        assert self.url is not None
        with psycopg.connect(self.url, autocommit=True) as pg:
            if params:
                return list(pg.execute(sql.replace("%", "%%").replace("?", "%s"), params).fetchall())
            return list(pg.execute(sql).fetchall())


def sqlite_database(data_dir: Path) -> Database:
    """The embedded SQLite default of a server whose data directory is ``data_dir``."""
    return Database("sqlite", None, data_dir / "catplan.db")


@pytest.fixture
def db_kind(request: pytest.FixtureRequest) -> str:
    """The engine ``server_factory`` uses: SQLite unless the test parametrizes ``db_kind`` indirectly."""
    kind: str = getattr(request, "param", "sqlite")
    return kind


@pytest.fixture
def any_database(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Database]:
    """A migrated database of each kind in :data:`ENGINES` (parametrized): SQLite file or PostgreSQL db."""
    kind: str = request.param
    if kind == "sqlite":
        path = tmp_path / "store" / "catplan.db"
        path.parent.mkdir(parents=True, exist_ok=True)
        url = f"sqlite:///{path}"
        engine = make_engine(Settings(database_url=url))
        migrations.upgrade(engine)
        engine.dispose()
        yield Database("sqlite", url, path)
        return
    with postgres_database() as url:
        yield Database("postgresql", url)


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """Run every test that asks for ``any_database`` once per engine."""
    if "any_database" in metafunc.fixturenames:
        metafunc.parametrize("any_database", ENGINES, indirect=True)


# -- processes ---------------------------------------------------------------------------------------------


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
    database: Database | None = None

    @property
    def db(self) -> Database:
        return self.database or sqlite_database(self.data_dir)

    @property
    def kind(self) -> str:
        return self.db.kind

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
        """Read the server's database directly (``?`` placeholders, on either engine)."""
        return self.db.query(sql, *params)

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return "(no log)"

    def log_tail(self, lines: int = 60) -> str:
        return "\n".join(self.log_text().splitlines()[-lines:])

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


def service_env(data_dir: Path, database: Database | None = None) -> dict[str, str]:
    """The environment of a service process: this one's without CATPLAN_*, plus FAST_ENV and the database."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CATPLAN_") and k != "DATABASE_URL"}
    env.update(FAST_ENV)
    env["CATPLAN_DATA_DIR"] = str(data_dir)
    if database is not None and database.url is not None:
        env["CATPLAN_DATABASE_URL"] = database.url
    return env


def start_server(
    data_dir: Path,
    *,
    workers: int,
    env: dict[str, str] | None = None,
    token: str | None = None,
    database: Database | None = None,
    port: int | None = None,
) -> Server:
    """Start ``serve('127.0.0.1', port, workers)`` with ``data_dir`` and wait until it is ready.

    ``database`` (a PostgreSQL one) replaces the embedded SQLite file under ``data_dir``. Without ``port``, a
    free port is picked, and picked again if another process takes it before the server binds it.
    """
    if port is not None:
        server = _start_on(data_dir, port, workers, env, token, database)
        if server is None:
            raise RuntimeError(f"cannot start on port {port}: Address already in use (by another process)")
        return server
    for _ in range(3):
        server = _start_on(data_dir, free_port(), workers, env, token, database)
        if server is not None:
            return server
    raise RuntimeError("three free ports were taken by other processes before the server could bind them")


def _start_on(
    data_dir: Path,
    port: int,
    workers: int,
    env: dict[str, str] | None,
    token: str | None,
    database: Database | None,
) -> Server | None:
    """The server of :func:`start_server` on ``port``, or None if ``port`` was taken before it bound it."""
    data_dir.mkdir(parents=True, exist_ok=True)
    full_env = service_env(data_dir, database)
    if token:
        full_env["CATPLAN_AUTH_TOKEN"] = token
    full_env.update(env or {})
    log_path = data_dir / f"server-{port}.log"
    code = f"from service.runtime.server import serve; serve('127.0.0.1', {port}, {workers})"
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            [sys.executable, "-c", code],
            cwd=ROOT,
            env=full_env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    server = Server(port, data_dir, process, log_path, token=token, workers=workers, database=database)
    # The port is free when picked but not held until the server binds it: in a CI run (2026-12-24) another
    # test's server took it first, this one exited with "Address already in use", and the test talked to the
    # other server. An answer counts only once this server's log says it is serving on the port.
    bound = f"serving on {server.url} "
    started = time.monotonic()
    deadline = started + 60
    path = "/readyz" if workers else "/healthz"
    while True:
        if process.poll() is not None:
            log_text = server.log_tail()
            if f"cannot listen on 127.0.0.1:{port}: Address already in use" in log_text:
                return None
            raise RuntimeError(f"server exited during start-up:\n{log_text}")
        try:
            answer = httpx.get(server.url + path, timeout=2) if bound in server.log_text() else None
            if answer is not None and answer.status_code == 200:
                # /readyz is 200 from the first worker's heartbeat on; under load the others' first
                # heartbeats came later (a test reading "workers" right after start-up saw 1 of 2 in a CI
                # run, 2026-12-24). So wait for all of them, up to 30 s; past that, as before, one will do.
                alive = int(answer.json()["workers"]) if workers else 0
                if alive >= workers or time.monotonic() > started + 30:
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


def cli_key(data_dir: Path, name: str, tenant: str, scope: str) -> str:
    """A key made with ``catplan keys create`` in the database of ``data_dir`` (created if new), as an
    operator makes one before or while the server runs; the key, as printed once on stdout."""
    made = subprocess.run(
        [CATPLAN, "keys", "create", "--name", name, "--tenant", tenant, "--scope", scope],
        capture_output=True,
        env=service_env(data_dir),
        timeout=60,
        check=False,
    )
    assert made.returncode == 0, made.stderr
    key = made.stdout.decode().strip()
    assert key.startswith("cpk_"), key
    return key


@pytest.fixture
def test_database(db_kind: str, tmp_path: Path) -> Iterator[Database | None]:
    """The PostgreSQL database of this test's servers (None for SQLite: each server's data directory)."""
    if db_kind == "sqlite":
        yield None
        return
    with postgres_database() as url:
        yield Database("postgresql", url)


@pytest.fixture
def server_factory(tmp_path: Path, test_database: Database | None) -> Iterator[ServerFactory]:
    """Start servers for one test (``factory(workers=N, env=..., data_dir=...)``); all stopped at teardown.

    On PostgreSQL (``db_kind``) every server of the test shares one database, as a restarted API would.
    """
    started: list[Server] = []

    def factory(
        *,
        workers: int,
        env: dict[str, str] | None = None,
        data_dir: Path | None = None,
        token: str | None = None,
    ) -> Server:
        server = start_server(
            data_dir or tmp_path / "data", workers=workers, env=env, token=token, database=test_database
        )
        started.append(server)
        return server

    yield factory
    for server in started:
        server.stop()
        print(f"--- log of server on port {server.port} ---\n{server.log_tail(40)}")


@pytest.fixture(scope="module", params=ENGINES)
def shared_server(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Server]:
    """One server with 2 workers, a bearer token and a 64 KiB body limit, shared by a module's tests;
    once on SQLite and once on PostgreSQL."""
    env = {"CATPLAN_MAX_BODY_BYTES": "65536", "CATPLAN_SSE_KEEPALIVE_S": "0.5", "CATPLAN_MAX_WAIT_S": "3"}
    with contextlib.ExitStack() as stack:
        database = None
        if request.param == "postgresql":
            database = Database("postgresql", stack.enter_context(postgres_database()))
        data_dir = tmp_path_factory.mktemp(f"shared-{request.param}")
        server = start_server(data_dir, workers=2, env=env, token="s3cret-token", database=database)
        try:
            yield server
        finally:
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
