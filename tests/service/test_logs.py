"""The processes' log lines (service/runtime/logs.py): one line per record, and a connection the database
dropped never logged with a traceback (docs/design.md §6.5)."""

from __future__ import annotations

import io
import logging
import sqlite3
import sys
from collections.abc import Iterator

import psycopg
import pytest

from service.runtime.logs import configure_logging


@pytest.fixture
def stderr(monkeypatch: pytest.MonkeyPatch) -> Iterator[io.StringIO]:
    """configure_logging for this test, writing to a fresh stderr; the root logger as it was afterwards."""
    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    root = logging.getLogger()
    saved = (list(root.handlers), root.level)
    configure_logging("INFO", "api")
    try:
        yield stream
    finally:
        for handler in list(root.handlers):
            root.removeHandler(handler)
        for handler in saved[0]:
            root.addHandler(handler)
        root.setLevel(saved[1])


def taken(stream: io.StringIO) -> list[str]:
    """The lines written so far, and the stream emptied."""
    lines = stream.getvalue().splitlines()
    stream.seek(0)
    stream.truncate()
    return lines


def log_with_traceback(logger: str, message: str, error: BaseException) -> None:
    try:
        raise error
    except BaseException:
        logging.getLogger(logger).error(message, exc_info=True)


@pytest.mark.parametrize(
    ("message", "error", "summary"),
    [
        # What SQLAlchemy's pool logs when PostgreSQL terminated the session under a connection it returns.
        (
            "Exception during reset or similar",
            psycopg.errors.AdminShutdown("terminating connection due to administrator command\nmore text"),
            "AdminShutdown: terminating connection due to administrator command",
        ),
        # A connection lost by PEP 249's other class too.
        (
            "Exception closing connection",
            psycopg.InterfaceError("the connection is lost"),
            "InterfaceError: the connection is lost",
        ),
        # Lost on the client side: psycopg has no SQLSTATE for it.
        (
            "Exception during reset or similar",
            psycopg.OperationalError("server closed the connection unexpectedly"),
            "OperationalError: server closed the connection unexpectedly",
        ),
        # SQLite's file locked by another writer past the busy timeout: an outage too (docs/design.md §6.5).
        (
            "Exception during reset or similar",
            sqlite3.OperationalError("database is locked"),
            "OperationalError: database is locked",
        ),
    ],
)
def test_a_pool_error_on_a_dropped_connection_is_one_warning_line(
    stderr: io.StringIO, message: str, error: BaseException, summary: str
) -> None:
    log_with_traceback("sqlalchemy.pool.impl.QueuePool", message, error)
    (line,) = taken(stderr)
    assert line.endswith(f" WARNING [api] sqlalchemy.pool.impl.QueuePool: {message}: {summary}"), line


@pytest.mark.parametrize(
    ("logger", "error"),
    [
        ("sqlalchemy.pool.impl.QueuePool", ValueError("a bug in a reset hook")),  # not a lost connection
        # Errors of the database's own, not of the connection: the same class, other SQLSTATEs or text.
        ("sqlalchemy.pool.impl.QueuePool", psycopg.errors.DiskFull("could not extend file")),
        ("sqlalchemy.pool.impl.QueuePool", psycopg.errors.DeadlockDetected("deadlock detected")),
        ("sqlalchemy.pool.impl.QueuePool", sqlite3.OperationalError("database or disk is full")),
        ("service.runtime.worker", psycopg.OperationalError("server closed the connection")),  # not the pool
    ],
)
def test_other_errors_keep_their_traceback(stderr: io.StringIO, logger: str, error: BaseException) -> None:
    log_with_traceback(logger, "something failed", error)
    lines = taken(stderr)
    assert lines[0].endswith(f" ERROR [api] {logger}: something failed"), lines
    assert lines[1] == "Traceback (most recent call last):" and type(error).__name__ in lines[-1]
