"""Schema migrations (Alembic): they build exactly the SQLModel tables, on SQLite and PostgreSQL; upgrades
are idempotent and safe when several processes start at once; the start-up check applies the documented
policy; ``catplan db upgrade`` / ``catplan db current`` and ``catplan serve`` behave as an operator expects.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import Engine, inspect, text
from sqlalchemy.exc import IntegrityError
from sqlmodel import SQLModel

from service.jobs import migrations
from service.jobs.db import StartupError, make_engine
from service.jobs.store import NewJob, Store
from service.settings import Settings
from tests.conftest import ROOT
from tests.service.conftest import ENGINES, postgres_database, start_server, tiny_problem

CATPLAN_TABLES = {
    "jobs",
    "trajectories",
    "job_events",
    "workers",
    "webhook_deliveries",
    "webhook_attempts",
    "api_keys",
    "audit_events",
}


@pytest.fixture(params=ENGINES)
def empty_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """The URL of an empty database (never migrated) of each engine."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'empty.db'}"
        return
    with postgres_database(migrate=False) as url:
        yield url


@pytest.fixture(params=[pytest.param("postgresql", marks=pytest.mark.postgres)])
def external_url(request: pytest.FixtureRequest) -> Iterator[str]:
    """The URL of an empty PostgreSQL database: the external kind, which is never upgraded implicitly."""
    with postgres_database(migrate=False) as url:
        yield url


@pytest.fixture
def engine(empty_url: str) -> Iterator[Engine]:
    engine = make_engine(Settings(database_url=empty_url))
    yield engine
    engine.dispose()


def schema_diff(engine: Engine) -> list[Any]:
    with engine.connect() as conn:
        context = MigrationContext.configure(
            conn, opts={"compare_type": True, "compare_server_default": True}
        )
        return list(compare_metadata(context, SQLModel.metadata))


def tables(engine: Engine) -> set[str]:
    return set(inspect(engine).get_table_names())


def test_migrations_build_exactly_the_models(engine: Engine) -> None:
    assert migrations.current(engine) is None
    assert schema_diff(engine)  # an empty database differs from the models...
    done = migrations.upgrade(engine)
    assert done.before is None and done.after == migrations.head() and done.changed
    assert schema_diff(engine) == []  # ...a migrated one does not: no column, index or constraint missing
    assert tables(engine) == CATPLAN_TABLES | {"alembic_version"}

    again = migrations.upgrade(engine)
    assert again.before == again.after == migrations.head() and not again.changed

    reverted = migrations.downgrade(engine, "base")
    assert reverted.after is None and tables(engine) <= {"alembic_version"}
    migrations.upgrade(engine)
    assert schema_diff(engine) == []


def test_the_migrated_schema_works_for_the_store(engine: Engine) -> None:
    migrations.upgrade(engine)
    store = Store(engine)
    job, _ = store.create(NewJob("{}", "h", "{}", 1.0, "cpsat"), idempotency_key="k")
    with pytest.raises(IntegrityError, match=r"(?i)unique|duplicate"), engine.begin() as conn:
        conn.execute(  # the unique constraint of the idempotency key is there
            text(
                "INSERT INTO jobs (id, status, request, options, time_limit_s, encoding, warnings,"
                " created_at, updated_at, attempts, cancel_requested, request_hash, event_seq,"
                " idempotency_key) SELECT 'x', status, request, options, time_limit_s, encoding,"
                " warnings, created_at, updated_at, attempts, cancel_requested, request_hash,"
                " event_seq, idempotency_key FROM jobs"
            )
        )
    with engine.begin() as conn:  # ... and so is the cascade from a job to its events
        conn.execute(text("DELETE FROM jobs WHERE id = :id"), {"id": job.id})
    assert store.events_after(job.id) == []


def test_concurrent_upgrades_apply_the_schema_once(empty_url: str) -> None:
    """Four processes' worth of engines upgrading one empty database at the same moment."""
    engines = [make_engine(Settings(database_url=empty_url)) for _ in range(4)]
    barrier = threading.Barrier(len(engines))
    results: list[migrations.Upgrade] = []
    errors: list[BaseException] = []

    def run(engine: Engine) -> None:
        barrier.wait()
        try:
            results.append(migrations.upgrade(engine))
        except BaseException as exc:  # collected and asserted on below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(e,)) for e in engines]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    try:
        assert errors == []
        assert sorted(r.changed for r in results) == [False, False, False, True]
        assert schema_diff(engines[0]) == []
    finally:
        for engine in engines:
            engine.dispose()


def test_a_database_from_before_migrations_is_adopted(tmp_path: Path) -> None:
    """A SQLite file made by issue 4's create_all (tables, rows, no version table) keeps its rows.

    Issue 4's schema is revision 0001's; its version table is dropped to make the file look that old.
    """
    engine = make_engine(Settings(data_dir=tmp_path))
    try:
        migrations.upgrade(engine, migrations.INITIAL_REVISION)
        with engine.begin() as connection:
            connection.execute(text("DROP TABLE alembic_version"))
            connection.execute(
                text(
                    "INSERT INTO jobs (id, status, request, options, time_limit_s, encoding, warnings, "
                    "created_at, updated_at, attempts, cancel_requested, request_hash, event_seq) VALUES "
                    "('old-job', 'queued', '{}', '{}', 1.0, 'cpsat', '[]', '2025-01-01 00:00:00', "
                    "'2025-01-01 00:00:00', 0, 0, 'h', 0)"
                )
            )
        assert migrations.current(engine) is None
        done = migrations.upgrade(engine)
        assert done.after == migrations.head()
        assert Store(engine).get("old-job").status == "queued"
    finally:
        engine.dispose()


# -- the start-up policy ------------------------------------------------------------------------------------


def test_an_external_database_behind_is_refused(external_url: str) -> None:
    external = Settings(database_url=external_url)
    assert not external.embedded_database
    engine = make_engine(external)
    try:
        with pytest.raises(StartupError) as info:
            migrations.ensure_schema(engine, external)
        message = str(info.value)
        assert "run `catplan db upgrade`" in message and "CATPLAN_AUTO_MIGRATE" in message
        assert "\n" not in message
        assert migrations.current(engine) is None  # refused means untouched

        migrations.ensure_schema(engine, Settings(database_url=external_url, auto_migrate=True))
        assert migrations.current(engine) == migrations.head()
        migrations.ensure_schema(engine, external)  # at head: accepted
    finally:
        engine.dispose()


def test_an_explicit_sqlite_url_is_the_embedded_engine_upgraded_at_start(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'moved' / 'jobs.db'}"
    explicit = Settings(database_url=url, data_dir=tmp_path / "unused")
    assert explicit.embedded_database
    migrations.prepare_database(explicit)  # creates the directory, upgrades the empty file
    engine = make_engine(explicit)
    try:
        assert migrations.current(engine) == migrations.head()
    finally:
        engine.dispose()
    assert not (tmp_path / "unused" / "catplan.db").exists()
    with pytest.raises(StartupError, match="catplan db upgrade"):  # CATPLAN_AUTO_MIGRATE=false still refuses
        migrations.prepare_database(
            Settings(database_url=f"sqlite:///{tmp_path / 'other.db'}", auto_migrate=False)
        )


@pytest.mark.processes
def test_a_server_on_an_explicit_sqlite_url_answers(tmp_path: Path) -> None:
    database = tmp_path / "elsewhere" / "catplan.db"
    server = start_server(tmp_path / "data", workers=1, env={"DATABASE_URL": f"sqlite:///{database}"})
    try:
        with server.client() as client:
            job = client.post("/v1/jobs", params={"wait": 30}, json=tiny_problem()).json()
        assert job["status"] == "succeeded", server.log_tail()
    finally:
        server.stop()
    assert database.exists() and not (tmp_path / "data" / "catplan.db").exists()


def test_the_embedded_default_is_upgraded_unless_told_not_to(tmp_path: Path) -> None:
    embedded = Settings(data_dir=tmp_path)
    assert embedded.embedded_database
    engine = make_engine(embedded)
    try:
        with pytest.raises(StartupError, match="catplan db upgrade"):
            migrations.ensure_schema(engine, Settings(data_dir=tmp_path, auto_migrate=False))
        migrations.ensure_schema(engine, embedded)
        assert migrations.current(engine) == migrations.head()
    finally:
        engine.dispose()


def test_a_revision_from_a_newer_catplan_is_refused(engine: Engine, empty_url: str) -> None:
    migrations.upgrade(engine)
    with engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = 'f00dfeed'"))
    with pytest.raises(StartupError, match="f00dfeed, which this catplan version does not know"):
        migrations.ensure_schema(engine, Settings(database_url=empty_url, auto_migrate=True))


# -- the commands -------------------------------------------------------------------------------------------


def catplan(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    full = {k: v for k, v in os.environ.items() if not k.startswith("CATPLAN_") and k != "DATABASE_URL"}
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


def with_password(url: str, password: str) -> str:
    """``url`` with a password (the test server trusts local connections, so any password works)."""
    scheme, rest = url.split("://", 1)
    user, host = rest.split("@", 1)
    return f"{scheme}://{user}:{password}@{host}"


@pytest.mark.processes
def test_db_commands_and_serve_refusing_an_old_schema(external_url: str, tmp_path: Path) -> None:
    secret = "pw-that-must-not-show"
    url = with_password(external_url, secret)
    env = {"DATABASE_URL": url, "CATPLAN_DATA_DIR": str(tmp_path / "data")}

    # Read-only commands first, side by side (each is a fresh interpreter).
    with ThreadPoolExecutor(3) as pool:
        behind, refused, worker = pool.map(
            lambda args: catplan(*args, env=env),
            [("db", "current", "--check"), ("serve", "--workers", "0", "--port", "9"), ("worker",)],
        )
    assert behind.returncode == 1, behind.stderr
    assert "(behind" in behind.stdout or "(no database file)" in behind.stdout

    # The API against an external database that is behind: one line, exit 1, the password masked.
    assert refused.returncode == 1, refused.stderr
    lines = refused.stderr.strip().splitlines()
    assert len(lines) == 1, refused.stderr
    assert lines[0].startswith("error: the database ") and "run `catplan db upgrade`" in lines[0]
    assert secret not in refused.stderr and "Traceback" not in refused.stderr
    assert worker.returncode == 1 and "run `catplan db upgrade`" in worker.stderr
    assert len(worker.stderr.strip().splitlines()) == 1, worker.stderr

    upgraded = catplan("db", "upgrade", env=env)
    assert upgraded.returncode == 0, upgraded.stderr
    assert f"upgraded from (empty) to {migrations.head()}" in upgraded.stdout
    assert secret not in upgraded.stdout + upgraded.stderr
    with ThreadPoolExecutor(2) as pool:
        again, current = pool.map(
            lambda args: catplan(*args, env=env), [("db", "upgrade"), ("db", "current", "--check")]
        )
    assert again.returncode == 0 and f"already at {migrations.head()}" in again.stdout
    assert current.returncode == 0 and f"{migrations.head()} (head)" in current.stdout


@pytest.mark.processes
def test_db_commands_report_an_unreachable_database(tmp_path: Path) -> None:
    with contextlib.closing(socket.socket()) as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # nothing listens here once it is closed
    env = {"DATABASE_URL": f"postgresql://catplan:hunter2@127.0.0.1:{port}/catplan"}
    commands = [("db", "upgrade"), ("db", "current"), ("serve", "--workers", "0", "--port", "9")]
    with ThreadPoolExecutor(3) as pool:
        results = list(pool.map(lambda args: catplan(*args, env=env), commands))
    for args, result in zip(commands, results, strict=True):
        assert result.returncode == 1, (args, result.stdout, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1, (args, result.stderr)
        assert lines[0].startswith("error: cannot use the database postgresql+psycopg://catplan:***@")
        assert "Connection refused" in lines[0] and "hunter2" not in result.stderr


def test_revisions_are_package_files() -> None:
    """The revisions live inside the ``service.jobs`` package (shipped as package data, not beside it)."""
    from importlib import resources

    root = resources.files("service.jobs") / "migrations"
    assert (root / "env.py").is_file() and (root / "script.py.mako").is_file()
    revisions = [p.name for p in (root / "versions").iterdir() if p.name.endswith(".py")]
    assert {"0001_initial.py", "0002_webhooks_and_metrics.py"} <= set(revisions)
    assert Path(str(root)).resolve() == migrations.SCRIPT_LOCATION
