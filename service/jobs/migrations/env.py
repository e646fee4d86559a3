"""Alembic's entry script: runs the revisions of ``versions/`` on the connection the caller opened.

:func:`service.jobs.migrations.upgrade` opens the connection itself (a write transaction holding the migration
lock, see its docstring) and hands it over in ``config.attributes["connection"]``, so the revisions run in
that one transaction. Run from the plain ``alembic`` command instead, this script opens the database of the
environment's ``DATABASE_URL`` the same way the service does.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy.engine import Connection
from sqlmodel import SQLModel

from service.jobs import tables

_ = tables  # the table classes register themselves on SQLModel.metadata when imported


def run(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=SQLModel.metadata,
        # SQLite changes most columns by copying the table ("batch" mode); PostgreSQL alters in place.
        render_as_batch=connection.dialect.name == "sqlite",
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def main() -> None:
    if context.is_offline_mode():
        raise RuntimeError("catplan's migrations run against a database, not as offline SQL")
    given = context.config.attributes.get("connection")
    if given is not None:
        run(given)
        return
    from service.jobs.db import make_engine
    from service.jobs.migrations import locked_connection
    from service.settings import Settings

    engine = make_engine(Settings())
    try:
        with locked_connection(engine) as connection:
            run(connection)
    finally:
        engine.dispose()


main()
