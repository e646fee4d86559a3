"""Engines and transactions for the job store: SQLite (the default) and PostgreSQL through one interface.

SQLite (DESIGN 6: "SQLite (WAL) by default"): every connection runs in WAL mode with a busy timeout and
foreign keys on. Python's sqlite3 driver is told to leave transactions alone, and the ``begin`` event below
issues ``BEGIN`` itself: ``BEGIN IMMEDIATE`` for write transactions, which take the database's write lock
up front. A deferred transaction that reads and then writes can fail at once with SQLITE_BUSY when another
writer got in between, without waiting out the busy timeout; an immediate one waits its turn. That is what
makes claim_next's "select a queued job, then mark it running" atomic across processes.

PostgreSQL (``postgresql+psycopg://``): write transactions are ordinary READ COMMITTED ones; the claim locks
its row with ``SELECT ... FOR UPDATE SKIP LOCKED`` (see :mod:`service.store`), so concurrent workers on many
hosts never claim the same job and never wait on each other.

Schema creation lives in :func:`create_schema` alone (Alembic migrations take its place in issue 7).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import Connection, make_url
from sqlmodel import Session, SQLModel

from service import tables
from service.settings import Settings

log = logging.getLogger(__name__)

_WRITE = "catplan_write"
"""Execution option marking a connection whose transactions write (BEGIN IMMEDIATE on SQLite)."""


def make_engine(settings: Settings) -> Engine:
    """An engine for ``settings.effective_database_url``, set up for its dialect (see module docstring)."""
    url = make_url(settings.effective_database_url)
    if url.get_backend_name() == "sqlite":
        return _sqlite_engine(url.render_as_string(hide_password=False), settings)
    return create_engine(
        url,
        pool_size=settings.db_pool_size,
        max_overflow=settings.db_max_overflow,
        pool_pre_ping=True,
    )


def _sqlite_engine(url: str, settings: Settings) -> Engine:
    database = make_url(url).database
    if database and database != ":memory:":
        Path(database).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url,
        connect_args={"check_same_thread": False, "timeout": settings.sqlite_busy_timeout_ms / 1000},
        pool_size=settings.db_pool_size,
        max_overflow=settings.db_max_overflow,
    )
    busy_ms = settings.sqlite_busy_timeout_ms

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Take transaction control away from the sqlite3 module; _on_begin issues BEGIN itself.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute(f"PRAGMA busy_timeout={int(busy_ms)}")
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


def create_schema(engine: Engine) -> None:
    """Create every table that does not exist yet, safely when several processes start at once."""
    _ = tables  # the table classes register themselves on SQLModel.metadata when imported
    with engine.connect() as conn:
        conn.execution_options(**{_WRITE: True})
        with conn.begin():
            if engine.dialect.name == "postgresql":
                # Serialise concurrent starts: CREATE TABLE IF NOT EXISTS still races on PostgreSQL.
                conn.execute(text("SELECT pg_advisory_xact_lock(7256001)"))
            SQLModel.metadata.create_all(conn)
    log.debug("schema ready on %s", engine.url.render_as_string(hide_password=True))


def ping(engine: Engine) -> bool:
    """Whether the database answers a trivial query."""
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception:  # any driver or network failure means "not reachable"
        log.warning("database ping failed", exc_info=True)
        return False
    return True
