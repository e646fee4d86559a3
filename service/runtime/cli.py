"""The ``catplan`` console script: the planner's commands plus ``serve``, ``worker``, ``openapi`` and ``db``,
and the remote commands of :mod:`service.runtime.remote_cli` (``submit``, ``status``, ``watch``, ``plan``,
``cancel``, ``jobs``).

The planner's half (``validate``, ``evaluate``, ``solve``, ``render``) lives in :mod:`planner.cli` so the
domain package stays free of web and database code; this module adds the service's commands on top and
shares its exit codes (0 ok, 1 internal error, 2 bad input, 3 no plan within the time limit). A service
that cannot start (settings, data directory, database, schema revision) exits 1 with one ``error:`` line.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from planner import cli as planner_cli
from service.runtime.remote_cli import add_remote_commands

SERVICE_EXAMPLES = {
    "serve": "examples:\n  catplan serve    # API on 127.0.0.1:8000 and 1 worker, SQLite under ./data\n"
    "  catplan serve --workers 4 --port 9000\n"
    "  DATABASE_URL=postgresql+psycopg://user@db/catplan catplan serve --workers 0",
    "worker": "example:\n  DATABASE_URL=postgresql+psycopg://user@db/catplan catplan worker --concurrency 2",
    "openapi": "example:\n  catplan openapi > openapi.json",
    "db": "examples:\n  DATABASE_URL=postgresql://user@db/catplan catplan db upgrade\n"
    "  catplan db current --check    # exit 1 unless the schema is at the newest revision",
}


def _startup_error(error: Exception | str) -> int:
    print(f"error: {error}", file=sys.stderr)
    return planner_cli.EXIT_INTERNAL


def cmd_serve(args: argparse.Namespace) -> int:
    from service.jobs.db import StartupError, load_settings
    from service.runtime.server import serve

    try:
        serve(host=args.host, port=args.port, workers=args.workers, settings=load_settings())
    except StartupError as error:
        return _startup_error(error)
    return planner_cli.EXIT_OK


def cmd_worker(args: argparse.Namespace) -> int:
    from service.jobs.db import StartupError, load_settings
    from service.runtime.supervisor import run_workers

    try:
        run_workers(concurrency=args.concurrency, settings=load_settings())
    except StartupError as error:
        return _startup_error(error)
    return planner_cli.EXIT_OK


def cmd_db(args: argparse.Namespace) -> int:
    """``catplan db upgrade`` / ``catplan db current``, against DATABASE_URL or the default SQLite file."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import SQLAlchemyError

    from service.jobs import migrations
    from service.jobs.db import (
        StartupError,
        check_storage,
        describe_error,
        load_settings,
        make_engine,
        safe_url,
        sqlite_file,
    )

    try:
        settings = load_settings()
    except StartupError as error:
        return _startup_error(error)
    url = make_url(settings.effective_database_url)
    database = sqlite_file(url)
    if args.action == "current" and database is not None and not Path(database).exists():
        print(f"{safe_url(str(url))}: (no database file) (the newest is {migrations.head()})")
        return planner_cli.EXIT_INTERNAL if args.check else planner_cli.EXIT_OK
    try:
        check_storage(settings)
        engine = make_engine(settings)
    except StartupError as error:
        return _startup_error(error)
    where = safe_url(engine)
    try:
        if args.action == "upgrade":
            done = migrations.upgrade(engine, args.revision)
            if done.changed:
                print(f"{where}: upgraded from {done.before or '(empty)'} to {done.after}")
            else:
                print(f"{where}: already at {done.after}")
            return planner_cli.EXIT_OK
        found, head = migrations.current(engine), migrations.head()
        state = "(head)" if found == head else f"(behind: the newest is {head}; run `catplan db upgrade`)"
        print(f"{where}: {found or '(empty)'} {state}")
        return planner_cli.EXIT_INTERNAL if args.check and found != head else planner_cli.EXIT_OK
    except SQLAlchemyError as error:
        return _startup_error(f"cannot use the database {where}: {describe_error(error)}")
    finally:
        engine.dispose()


def cmd_openapi(args: argparse.Namespace) -> int:
    from service.http.app import openapi_document

    print(json.dumps(openapi_document(), indent=2, sort_keys=False))
    return planner_cli.EXIT_OK


def _whole(least: int, most: int | None = None, what: str = "a value") -> Callable[[str], int]:
    """An argparse type: a whole number from ``least`` (to ``most``; ``what`` names it in that message). A
    bad one is exit 2 naming the flag: ``--port 99999`` and ``--workers -1`` were internal errors,
    ``--concurrency 0`` a supervisor of no workers that ran until stopped."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if most is not None and not least <= value <= most:
            raise argparse.ArgumentTypeError(f"{what} is {least} to {most}, not {value}")
        if value < least:
            raise argparse.ArgumentTypeError(f"must be at least {least}, not {value}")
        return value

    return parse


def _sub(subs: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    return planner_cli.add_command(subs, name, help_text, SERVICE_EXAMPLES.get(name))


def add_service_commands(subs: Any) -> None:
    p = _sub(subs, "serve", "Run the REST API and N supervised worker processes (SQLite by default).")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument(
        "--port",
        type=_whole(0, 65535, "a port"),
        default=8000,
        help="port, 0-65535 (default 8000; 0: any free one)",
    )
    p.add_argument(
        "--workers", type=_whole(0), default=1, metavar="N", help="worker processes; 0 runs the API alone"
    )
    p.set_defaults(func=cmd_serve)

    p = _sub(subs, "worker", "Run worker processes only, against DATABASE_URL.")
    p.add_argument(
        "--concurrency",
        type=_whole(1),
        default=1,
        metavar="N",
        help="worker processes, at least 1 (default 1)",
    )
    p.set_defaults(func=cmd_worker)

    p = _sub(subs, "openapi", "Print the OpenAPI document the API serves.")
    p.set_defaults(func=cmd_openapi)

    p = _sub(subs, "db", "Schema migrations of the job store (DATABASE_URL, or the SQLite file in ./data).")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION", parser_class=type(p))
    upgrade = planner_cli.add_command(
        actions,
        "upgrade",
        "Apply the schema migrations (to the newest revision unless told).",
        "example:\n  DATABASE_URL=postgresql://user@db/catplan catplan db upgrade",
    )
    upgrade.add_argument("--revision", default="head", help="target revision (default: head)")
    current = planner_cli.add_command(
        actions,
        "current",
        "Print the database's schema revision.",
        "example:\n  catplan db current --check    # exit 1 unless the schema is at the newest revision",
    )
    current.add_argument("--check", action="store_true", help="exit 1 unless it is the newest revision")
    p.set_defaults(func=cmd_db)

    add_remote_commands(subs)

    from service.runtime.keys_cli import add_keys_command  # API keys (issue 16)

    add_keys_command(subs)


def main(argv: Sequence[str] | None = None) -> int:
    return planner_cli.main(argv, extra=add_service_commands)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
