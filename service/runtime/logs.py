"""Logging set-up shared by the API and worker processes: one line per record, tagged with the process.

Records name the process (``api`` or ``worker-<pid>``) so interleaved output of a server and its workers
stays readable; request bodies and problem payloads are never logged (issue 7, security).
"""

from __future__ import annotations

import logging
import sys


def configure_logging(level: str, role: str) -> None:
    """Send this process's log records to stderr at ``level``, each tagged with ``role``."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        logging.Formatter(f"%(asctime)s %(levelname)s [{role}] %(name)s: %(message)s", "%Y-%m-%dT%H:%M:%S")
    )
    root = logging.getLogger()
    for existing in list(root.handlers):
        root.removeHandler(existing)
    root.addHandler(handler)
    root.setLevel(level.upper())
