"""Logging set-up shared by the API and worker processes: one line per record, tagged with the process.

Records name the process (``api`` or ``worker-<pid>``) so interleaved output of a server and its workers
stays readable; request bodies and problem payloads are never logged (issue 7, security).
"""

from __future__ import annotations

import logging
import sys

LOST_SQLSTATES = ("08", "57P01", "57P02", "57P03")
"""SQLSTATEs of a connection that ended or cannot be had now: class 08 (connection exception), and the
administrator, crash and startup shutdowns."""


def lost_connection(error: BaseException) -> bool:
    """Whether a driver error says the connection is gone or the database is briefly unusable.

    PEP 249's InterfaceError (a closed connection); an OperationalError of psycopg without a SQLSTATE (lost
    on the client side: "server closed the connection unexpectedly") or with one of :data:`LOST_SQLSTATES`;
    SQLite's "database is locked". Other OperationalErrors (a full disk, out of memory, a deadlock, a
    cancelled query) are not: they keep their tracebacks.
    """
    names = {cls.__name__ for cls in type(error).__mro__}
    if "InterfaceError" in names:
        return True
    if "OperationalError" not in names:
        return False
    if type(error).__module__.startswith("sqlite3"):
        return "database is locked" in str(error)
    sqlstate = getattr(error, "sqlstate", None)
    return sqlstate is None or sqlstate.startswith(LOST_SQLSTATES)


class PoolDisconnects(logging.Filter):
    """One WARNING line for SQLAlchemy's pool failing to reset a connection the database dropped.

    When PostgreSQL terminates a session (a restart, a failover, an administrator), the pool's reset of
    that connection on its return fails, and the pool logs "Exception during reset or similar" at ERROR
    with the driver's traceback, then discards the connection, as it should: the request that used it
    has had its answer (a 503 or a retry, docs/design.md §6.5). A traceback in the log would say something
    went wrong in catplan; the record keeps its message and the error's first line, at WARNING. Other
    records, and pool errors that are not a lost connection (:func:`lost_connection`), keep their
    tracebacks.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        if record.name.startswith("sqlalchemy.pool") and error is not None and lost_connection(error):
            lines = str(error).strip().splitlines()
            record.msg = f"{record.getMessage()}: {type(error).__name__}: {lines[0] if lines else ''}"
            record.args = None
            record.exc_info = record.exc_text = None
            record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


def configure_logging(level: str, role: str) -> None:
    """Send this process's log records to stderr at ``level``, each tagged with ``role``."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        logging.Formatter(f"%(asctime)s %(levelname)s [{role}] %(name)s: %(message)s", "%Y-%m-%dT%H:%M:%S")
    )
    handler.addFilter(PoolDisconnects())
    root = logging.getLogger()
    for existing in list(root.handlers):
        root.removeHandler(existing)
    root.addHandler(handler)
    root.setLevel(level.upper())
