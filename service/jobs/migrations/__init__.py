"""Versioned schema migrations (Alembic): apply them, read the current revision, check it at start-up.

The revisions in ``versions/`` are the only code that creates or changes tables; ``catplan db upgrade``
runs :func:`upgrade`, and every API and worker process calls :func:`prepare_database` before it serves or
claims anything, which applies the policy documented in :mod:`service.settings` (upgrade the embedded
SQLite default automatically; refuse an external database that is behind unless ``CATPLAN_AUTO_MIGRATE``).

Alembic is driven from code, without an ``alembic.ini``: :func:`alembic_config` points it at this package's
directory, which ships inside the wheel as package data. An upgrade runs in one write transaction: on SQLite
it is ``BEGIN IMMEDIATE`` (the database's write lock), on PostgreSQL it first takes a transaction-scoped
advisory lock, so hosts starting at the same moment upgrade one after the other and the later ones find
the schema at head already. PostgreSQL and SQLite both run DDL inside a transaction, so a failed upgrade
leaves the schema as it was.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from alembic.util import CommandError
from sqlalchemy import Engine, inspect, text
from sqlalchemy.engine import Connection
from sqlalchemy.exc import SQLAlchemyError

from service.jobs.db import WRITE_OPTION, StartupError, check_storage, describe_error, make_engine, safe_url
from service.settings import Settings

log = logging.getLogger(__name__)
# Alembic narrates every context it opens at INFO ("Context impl ...", "Will assume ..."), on each start of
# each process; this module logs the one line that matters (an upgrade that changed the schema) itself.
logging.getLogger("alembic").setLevel(logging.WARNING)

SCRIPT_LOCATION = Path(__file__).resolve().parent
"""This package's directory: ``env.py``, ``script.py.mako`` and the revisions under ``versions/``."""

INITIAL_REVISION = "0001"
"""The revision that creates the schema as it was before migrations existed (``create_all`` of issue 4)."""

_LOCK_KEY = 7256001
"""PostgreSQL advisory lock id that serialises upgrades (any constant unique to catplan)."""


@dataclass(frozen=True)
class Upgrade:
    """What :func:`upgrade` did: the revision before and after (None: an empty database)."""

    before: str | None
    after: str | None

    @property
    def changed(self) -> bool:
        return self.before != self.after


def alembic_config(connection: Connection | None = None) -> Config:
    """An Alembic configuration for catplan's revisions, optionally bound to an open ``connection``."""
    config = Config()
    config.set_main_option("script_location", str(SCRIPT_LOCATION))
    if connection is not None:
        config.attributes["connection"] = connection
    return config


def head() -> str:
    """The newest revision this catplan version knows."""
    revision = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert revision is not None, "service/migrations/versions has no revision"
    return revision


def known(revision: str) -> bool:
    """Whether ``revision`` is one of this version's revisions (a newer catplan may have written others)."""
    try:
        return ScriptDirectory.from_config(alembic_config()).get_revision(revision) is not None
    except CommandError:
        return False


def current(engine: Engine) -> str | None:
    """The database's revision (None: never migrated)."""
    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


@contextmanager
def locked_connection(engine: Engine) -> Iterator[Connection]:
    """A connection inside a write transaction that holds catplan's migration lock (see module docstring)."""
    with engine.connect() as connection:
        connection.execution_options(**{WRITE_OPTION: True})
        with connection.begin():
            if engine.dialect.name == "postgresql":
                connection.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _LOCK_KEY})
            yield connection


def upgrade(engine: Engine, revision: str = "head") -> Upgrade:
    """Apply the revisions up to ``revision`` (default: the newest) in one locked transaction.

    A database created before migrations existed (catplan's tables but no version table) is first marked
    as being at :data:`INITIAL_REVISION`, whose schema it has.
    """
    with locked_connection(engine) as connection:
        context = MigrationContext.configure(connection)
        before = context.get_current_revision()
        config = alembic_config(connection)
        if before is None and inspect(connection).has_table("jobs"):
            log.warning(
                "database %s has catplan's tables but no revision: marking it %s",
                safe_url(engine),
                INITIAL_REVISION,
            )
            command.stamp(config, INITIAL_REVISION)
        command.upgrade(config, revision)
        after = MigrationContext.configure(connection).get_current_revision()
    if before != after:
        log.info("database schema upgraded from %s to %s", before or "(empty)", after)
    return Upgrade(before, after)


def downgrade(engine: Engine, revision: str) -> Upgrade:
    """Revert to ``revision`` (``base``: drop every table); for tests and for rolling back a release."""
    with locked_connection(engine) as connection:
        before = MigrationContext.configure(connection).get_current_revision()
        command.downgrade(alembic_config(connection), revision)
        after = MigrationContext.configure(connection).get_current_revision()
    return Upgrade(before, after)


def ensure_schema(engine: Engine, settings: Settings) -> None:
    """At start-up: return if the schema is at head; upgrade it if the policy says so; else StartupError.

    The policy (:mod:`service.settings`): ``settings.auto_migrate`` if set, else upgrade only the embedded
    SQLite default. A database at a revision this version does not know (written by a newer catplan) is
    never touched.
    """
    found = current(engine)
    target = head()
    if found == target:
        return
    if found is not None and not known(found):
        raise StartupError(
            f"the database {safe_url(engine)} is at schema revision {found}, which this catplan version "
            f"does not know (its newest is {target}): run a catplan version that has it"
        )
    auto = settings.auto_migrate if settings.auto_migrate is not None else settings.embedded_database
    if not auto:
        where = "an empty database" if found is None else f"revision {found}"
        raise StartupError(
            f"the database {safe_url(engine)} has {where}, this catplan needs schema revision {target}: "
            "run `catplan db upgrade` with the same DATABASE_URL (or set CATPLAN_AUTO_MIGRATE=true)"
        )
    upgrade(engine)


def prepare_database(settings: Settings) -> None:
    """Everything a process checks before it starts: storage, connectivity, schema (see module docstring).

    Raises :class:`StartupError` with one line for the operator; the engine used is closed again.
    """
    check_storage(settings)
    engine = make_engine(settings)
    try:
        ensure_schema(engine, settings)
    except SQLAlchemyError as error:
        raise StartupError(f"cannot use the database {safe_url(engine)}: {describe_error(error)}") from error
    finally:
        engine.dispose()
