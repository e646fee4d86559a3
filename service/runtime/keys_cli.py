"""``catplan keys create|list|revoke``: the service's API keys, straight in the database (issue 16).

Like ``catplan db``, it works on DATABASE_URL or the default SQLite file, so an operator can create the
first admin key before any API process runs (and without one). The key is printed once, on stdout, with
what it is on stderr; the database keeps only its SHA-256 (:mod:`service.jobs.keys`).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from datetime import UTC, datetime, timedelta
from typing import TYPE_CHECKING, Any

from planner import cli as planner_cli
from service.jobs.keys import MAX_KEY_NAME, TENANT_PATTERN, Scope

if TYPE_CHECKING:
    from service.jobs.tables import ApiKey

EXAMPLES = (
    "examples:\n"
    "  catplan keys create --name admin --tenant ops --scope admin\n"
    "  catplan keys create --name fleet-a-ci --tenant fleet-a --scope submit --expires-in-days 90\n"
    "  catplan keys list\n"
    "  catplan keys revoke 3f9c1d2e4b5a"
)


def _positive_days(text: str) -> float:
    """``--expires-in-days``: a positive number (a key expired at birth would work nowhere)."""
    try:
        days = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of days: {text!r}") from None
    if not days > 0:
        raise argparse.ArgumentTypeError(f"must be more than 0, not {text}")
    try:
        datetime.now(UTC) + timedelta(days=days)  # 1e9 days (or inf) ended in an internal error
    except (OverflowError, ValueError):
        raise argparse.ArgumentTypeError(
            f"{text} days from now is after the year 9999, the last the store can hold"
        ) from None
    return days


def add_keys_command(subs: Any) -> None:
    """Add ``keys`` and its actions to the ``catplan`` sub-commands."""
    p = planner_cli.add_command(
        subs, "keys", "API keys of the service (DATABASE_URL, or the SQLite file in ./data).", EXAMPLES
    )
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION", parser_class=type(p))
    create = planner_cli.add_command(
        actions,
        "create",
        "Create a key and print it (shown this once).",
        "example:\n  catplan keys create --name ci --tenant acme --scope submit --expires-in-days 90",
    )
    create.add_argument("--name", required=True, help="who or what holds the key")
    create.add_argument("--tenant", required=True, help="the tenant whose jobs the key creates and sees")
    create.add_argument("--scope", choices=[s.value for s in Scope], default="submit", help="default submit")
    create.add_argument(
        "--expires-in-days", type=_positive_days, default=None, metavar="D", help="more than 0; default: none"
    )
    listing = planner_cli.add_command(
        actions, "list", "List the keys (never the keys themselves).", "example:\n  catplan keys list --json"
    )
    listing.add_argument("--json", action="store_true", help="print JSON")
    revoke = planner_cli.add_command(
        actions,
        "revoke",
        "Revoke a key (refused by every API process at once).",
        "example:\n  catplan keys revoke KEY_ID    # the id `catplan keys list` shows",
    )
    revoke.add_argument("key_id", help="the key's id, as `catplan keys list` shows it")
    p.set_defaults(func=cmd_keys)


def cmd_keys(args: argparse.Namespace) -> int:
    # The database layer (SQLAlchemy, Alembic) is imported here, not at the top: every `catplan` command
    # builds this parser, and those imports took most of a second of `catplan validate`'s start.
    from sqlalchemy.exc import SQLAlchemyError

    from service.jobs.db import StartupError, describe_error, load_settings, make_engine
    from service.jobs.migrations import prepare_database
    from service.jobs.store import KeyNotFound, Store, StoreError
    from service.jobs.tables import utcnow

    if args.action == "create" and not re.match(TENANT_PATTERN, args.tenant):
        print(f"error: tenant {args.tenant!r} must match {TENANT_PATTERN}", file=sys.stderr)
        return planner_cli.EXIT_BAD_INPUT
    if args.action == "create" and not 1 <= len(args.name) <= MAX_KEY_NAME:
        # As POST /v1/keys refuses it: a nameless key left its audit records without a holder, and a
        # longer name was cut to its first 200 characters without a word.
        print(
            f"error: --name must have 1 to {MAX_KEY_NAME} characters, not {len(args.name)}", file=sys.stderr
        )
        return planner_cli.EXIT_BAD_INPUT
    try:
        settings = load_settings()
        prepare_database(settings)
        engine = make_engine(settings)
    except StartupError as error:
        print(f"error: {error}", file=sys.stderr)
        return planner_cli.EXIT_INTERNAL
    store = Store(engine)
    try:
        if args.action == "create":
            days = args.expires_in_days
            expires = utcnow() + timedelta(days=days) if days is not None else None
            row, key = store.create_key(args.name, args.tenant, Scope(args.scope), expires)
            until = f"expires {row.expires_at.isoformat()}" if row.expires_at else "no expiry"
            print(
                f"created key {row.id} ({row.name}, tenant {row.tenant}, scope {row.scope}, {until}); "
                "the key follows, shown this once (the server keeps only its SHA-256):",
                file=sys.stderr,
            )
            print(key)
        elif args.action == "list":
            rows = store.api_keys()
            if args.json:
                print(json.dumps([key_json(row) for row in rows], indent=2))
            else:
                for row in rows:
                    expiry = row.expires_at.isoformat() if row.expires_at else "-"
                    print(f"{row.id}  {state(row):8} {row.scope:7} {row.tenant:20} {expiry:33} {row.name}")
        else:
            row = store.revoke_key(args.key_id)
            print(f"revoked key {row.id} ({row.name}, tenant {row.tenant})")
        return planner_cli.EXIT_OK
    except KeyNotFound as error:
        print(f"error: {error}", file=sys.stderr)
        return planner_cli.EXIT_BAD_INPUT
    except (StoreError, SQLAlchemyError) as error:
        print(f"error: cannot use the database: {describe_error(error)}", file=sys.stderr)
        return planner_cli.EXIT_INTERNAL
    finally:
        engine.dispose()


def state(row: ApiKey) -> str:
    """active, expired or revoked."""
    from service.jobs.tables import utcnow  # loaded by cmd_keys already

    if row.revoked_at is not None:
        return "revoked"
    if row.expires_at is not None and row.expires_at <= utcnow():
        return "expired"
    return "active"


def key_json(row: ApiKey) -> dict[str, Any]:
    return {
        "id": row.id,
        "name": row.name,
        "tenant": row.tenant,
        "scope": row.scope,
        "state": state(row),
        "created_at": row.created_at.isoformat(),
        "expires_at": row.expires_at.isoformat() if row.expires_at else None,
        "revoked_at": row.revoked_at.isoformat() if row.revoked_at else None,
    }
