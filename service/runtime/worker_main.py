"""``python -m service.runtime.worker_main``: the program of one worker process.

The supervisor spawns this module as a fresh interpreter. It is separate from :mod:`service.runtime.worker`
so that the worker's own module is imported once, under its own name (its logger is
``service.runtime.worker``), and so that neither the worker nor the supervisor imports the other: this
entry point is the only place that knows both.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

from service.jobs.db import StartupError
from service.runtime.supervisor import PARENT_PID_ENV, run_workers
from service.runtime.worker import run_worker_process

log = logging.getLogger("service.runtime.worker_main")


def parent_pid_from_env() -> int | None:
    """The supervisor's pid, if this process was spawned by one."""
    parent = os.environ.get(PARENT_PID_ENV)
    return int(parent) if parent and parent.isdigit() else None


def main(argv: Sequence[str] | None = None) -> int:
    """One worker here, or with ``--concurrency N`` N supervised worker processes."""
    parser = argparse.ArgumentParser(prog="python -m service.runtime.worker_main", description=main.__doc__)
    parser.add_argument("--concurrency", type=int, default=0, help="supervise N processes (default: be one)")
    args = parser.parse_args(argv)
    try:
        if args.concurrency > 0:
            run_workers(args.concurrency)
        else:
            run_worker_process(parent_pid=parent_pid_from_env())
    except StartupError as error:
        log.error("cannot start: %s", error)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
