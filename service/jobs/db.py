"""Engines and transactions for the job store: SQLite (the default) and PostgreSQL through one interface.

SQLite (the default, docs/design.md §6.5): every connection runs in WAL mode with a busy timeout and
foreign keys on. Python's sqlite3 driver is told to leave transactions alone, and the ``begin`` event below
issues ``BEGIN`` itself: ``BEGIN IMMEDIATE`` for write transactions, which take the database's write lock
up front. A deferred transaction that reads and then writes can fail at once with SQLITE_BUSY when another
writer got in between, without waiting out the busy timeout; an immediate one waits its turn. That is what
makes claim_next's "select a queued job, then mark it running" atomic across processes.

PostgreSQL (``postgresql+psycopg://``): write transactions are ordinary READ COMMITTED ones; the claim locks
its row with ``SELECT ... FOR UPDATE SKIP LOCKED`` (see :mod:`service.jobs.store`), so concurrent workers on
many hosts never claim the same job and never wait on each other.

Both engines hide statement parameters in error messages (``hide_parameters``): a failed INSERT must not copy
a submitted problem into the log. PostgreSQL connections are checked before use (``pool_pre_ping``), so
after the server restarted or killed our sessions the pool reconnects by itself; while it cannot, each
request fails fast (``connect_timeout``) with an error that :func:`is_transient` recognises, and the API
answers 503.

The schema is created and upgraded by the Alembic revisions of :mod:`service.jobs.migrations`;
:func:`check_storage` is the part of the start-up check that looks at the SQLite data directory itself.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sqlite3
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from sqlalchemy import Engine, create_engine, event, exc, text
from sqlalchemy.engine import URL, Connection, make_url
from sqlmodel import Session

from service.settings import Settings

log = logging.getLogger(__name__)

WRITE_OPTION = "catplan_write"
"""Execution option marking a connection whose transactions write (BEGIN IMMEDIATE on SQLite)."""
_WRITE = WRITE_OPTION


class StartupError(Exception):
    """The process cannot start with this configuration; the message is one line for the operator."""


def load_settings() -> Settings:
    """The settings from the environment, or :class:`StartupError` naming every variable that is wrong (a
    command's one ``error:`` line instead of pydantic's multi-line dump)."""
    try:
        return Settings()
    except ValidationError as error:
        raise StartupError(Settings.describe_error(error)) from None


def make_engine(settings: Settings) -> Engine:
    """An engine for ``settings.effective_database_url``, set up for its dialect (see module docstring)."""
    url = make_url(settings.effective_database_url)
    if url.get_backend_name() == "sqlite":
        return _sqlite_engine(url.render_as_string(hide_password=False), settings)
    connect_args: dict[str, Any] = {}
    if url.get_backend_name() == "postgresql":
        connect_args["connect_timeout"] = settings.db_connect_timeout_s
    return create_engine(
        url,
        pool_size=settings.db_pool_size,
        max_overflow=settings.db_max_overflow,
        pool_pre_ping=True,
        hide_parameters=True,
        connect_args=connect_args,
    )


def safe_url(engine_or_url: Engine | str) -> str:
    """The database URL with its password masked, for messages and logs."""
    url = engine_or_url.url if isinstance(engine_or_url, Engine) else make_url(engine_or_url)
    return url.render_as_string(hide_password=True)


def is_transient(error: BaseException) -> bool:
    """Whether ``error`` means "the database is unreachable or busy right now" (worth a retry or a 503).

    Covers a refused or dropped connection, a terminated session, SQLite's "database is locked" after the
    busy timeout, and an exhausted connection pool; not integrity or programming errors.
    """
    if isinstance(error, exc.DBAPIError):
        return error.connection_invalidated or isinstance(error, exc.OperationalError | exc.InterfaceError)
    return isinstance(error, exc.TimeoutError | exc.DisconnectionError)


def describe_error(error: BaseException) -> str:
    """One line about a database error, without SQL, parameters or the driver's hints."""
    cause = error.orig if isinstance(error, exc.DBAPIError) and error.orig is not None else error
    lines = str(cause).strip().splitlines()
    first = lines[0].strip() if lines else ""
    return f"{type(cause).__name__}: {first}" if first else type(cause).__name__


def check_storage(settings: Settings) -> None:
    """For a SQLite file: its directory exists or can be created, can be written and has free space.

    Raises :class:`StartupError` with one line saying which and where. Other engines: nothing to check.
    """
    database = sqlite_file(make_url(settings.effective_database_url))
    if database is None:
        return
    path = Path(database)
    directory = path.parent
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise StartupError(
            f"cannot create the data directory {directory}: {error.strerror or error}"
        ) from error
    if settings.min_free_bytes:
        stats = os.statvfs(directory)
        free = stats.f_bavail * stats.f_frsize
        if free < settings.min_free_bytes:
            raise StartupError(
                f"the data directory {directory} is full: {free} bytes free, at least "
                f"{settings.min_free_bytes} needed (CATPLAN_MIN_FREE_BYTES)"
            )
    probe = directory / f".catplan-write-probe-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        with probe.open("wb") as handle:
            handle.write(b"\0" * 4096)
            handle.flush()
            os.fsync(handle.fileno())
    except OSError as error:
        raise StartupError(
            f"the data directory {directory} cannot be written: {error.strerror or error}"
        ) from error
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()
    if path.exists() and not os.access(path, os.R_OK | os.W_OK):
        raise StartupError(f"the database file {path} cannot be read and written")


def _enable_wal(cursor: Any, busy_ms: int) -> None:
    """Switch the file to WAL (persistent: usually it already is), retrying while another connection locks it.

    Switching needs an exclusive lock, and SQLite answers "database is locked" at once, without its busy
    handler, when connections race to switch a brand-new file (seen with four engines upgrading one empty
    database together). Reading the mode takes no lock, so only the first switch ever waits here.
    """
    if str(cursor.execute("PRAGMA journal_mode").fetchone()[0]).lower() == "wal":
        return
    deadline = time.monotonic() + busy_ms / 1000
    while True:
        try:
            cursor.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as error:
            if "locked" not in str(error) or time.monotonic() >= deadline:
                raise
            time.sleep(0.02)


def _sqlite_engine(url: str, settings: Settings) -> Engine:
    database = sqlite_file(make_url(url))
    if database is not None:
        Path(database).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url,
        connect_args={"check_same_thread": False, "timeout": settings.sqlite_busy_timeout_ms / 1000},
        pool_size=settings.db_pool_size,
        max_overflow=settings.db_max_overflow,
        hide_parameters=True,
    )
    busy_ms = settings.sqlite_busy_timeout_ms

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Take transaction control away from the sqlite3 module; _on_begin issues BEGIN itself.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout={int(busy_ms)}")
            _enable_wal(cursor, busy_ms)
            cursor.execute("PRAGMA foreign_keys=ON")
            # WAL + NORMAL: a commit is durable against a process crash (what kill -9 tests); only a power
            # loss can drop the last transactions.
            cursor.execute("PRAGMA synchronous=NORMAL")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        writes = conn.get_execution_options().get(_WRITE, False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if writes else "BEGIN")

    return engine


def is_sqlite(engine: Engine) -> bool:
    """Whether the engine talks to SQLite."""
    return engine.dialect.name == "sqlite"


def sqlite_file(url: URL) -> str | None:
    """The database file a SQLite URL names, as written; None for another database or SQLite in memory."""
    database = url.database
    if url.get_backend_name() != "sqlite" or not database or database == ":memory:":
        return None
    return database


@contextmanager
def read_session(engine: Engine) -> Iterator[Session]:
    """A session for reads only; its transaction ends (rolled back) when the block ends."""
    with engine.connect() as conn, Session(bind=conn, expire_on_commit=False) as session:
        yield session


@contextmanager
def write_session(engine: Engine) -> Iterator[Session]:
    """A session whose transaction writes: committed if the block succeeds, rolled back if it raises.

    On SQLite the transaction starts with ``BEGIN IMMEDIATE`` (the write lock is taken at once, waiting up
    to the busy timeout); on PostgreSQL it is a plain transaction and row locks are taken by the queries.
    """
    with engine.connect() as conn:
        conn.execution_options(**{_WRITE: True})
        with Session(bind=conn, expire_on_commit=False) as session:
            try:
                yield session
                session.commit()
            except BaseException:
                session.rollback()
                raise


def ping(engine: Engine) -> bool:
    """Whether the database answers a trivial query."""
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as error:  # any driver or network failure means "not reachable"
        log.warning("database ping failed: %s", describe_error(error))
        return False
    return True
