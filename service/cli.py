"""The ``catplan`` console script: the planner's commands plus ``serve``, ``worker``, ``openapi`` and ``db``.

The planner's half (``validate``, ``evaluate``, ``solve``, ``render``) lives in :mod:`planner.cli` so the
domain package stays free of web and database code; this module adds the service's commands on top and
shares its exit codes (0 ok, 1 internal error, 2 bad input, 3 no plan within the time limit).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from planner import cli as planner_cli

SERVICE_EXAMPLES = {
    "serve": "examples:\n  catplan serve    # API on 127.0.0.1:8000 and 1 worker, SQLite under ./data\n"
    "  catplan serve --workers 4 --port 9000\n"
    "  DATABASE_URL=postgresql+psycopg://user@db/catplan catplan serve --workers 0",
    "worker": "example:\n  DATABASE_URL=postgresql+psycopg://user@db/catplan catplan worker --concurrency 2",
    "openapi": "example:\n  catplan openapi > openapi.json",
}


def cmd_serve(args: argparse.Namespace) -> int:
    from service.server import serve

    serve(host=args.host, port=args.port, workers=args.workers)
    return planner_cli.EXIT_OK


def cmd_worker(args: argparse.Namespace) -> int:
    from service.worker import run_workers

    run_workers(concurrency=args.concurrency)
    return planner_cli.EXIT_OK


def cmd_openapi(args: argparse.Namespace) -> int:
    from service.openapi import openapi_document

    print(json.dumps(openapi_document(), indent=2, sort_keys=False))
    return planner_cli.EXIT_OK


def _sub(subs: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subs.add_parser(
        name,
        help=help_text,
        description=help_text,
        epilog=SERVICE_EXAMPLES.get(name),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    return parser


def add_service_commands(subs: Any) -> None:
    p = _sub(subs, "serve", "Run the REST API and N supervised worker processes (SQLite by default).")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument(
        "--workers", type=int, default=1, metavar="N", help="worker processes; 0 runs the API alone"
    )
    p.set_defaults(func=cmd_serve)

    p = _sub(subs, "worker", "Run worker processes only, against DATABASE_URL.")
    p.add_argument("--concurrency", type=int, default=1, metavar="N", help="worker processes (default 1)")
    p.set_defaults(func=cmd_worker)

    p = _sub(subs, "openapi", "Print the OpenAPI document the API serves.")
    p.set_defaults(func=cmd_openapi)


def main(argv: Sequence[str] | None = None) -> int:
    return planner_cli.main(argv, extra=add_service_commands)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
