"""``catplan serve``: the API under uvicorn plus N supervised worker processes, in one command.

The database schema is created before anything starts, the workers are spawned (not forked) by a
:class:`Supervisor` whose restart loop runs on a thread of this process, and uvicorn serves the app on the
main thread (it owns SIGINT and SIGTERM). When uvicorn stops, the workers get SIGTERM, release their jobs
to the queue and exit; queued jobs stay in the database for the next start.
"""

from __future__ import annotations

import logging
import signal
from types import FrameType

import uvicorn

from service.app import create_app
from service.db import create_schema, make_engine
from service.logs import configure_logging
from service.settings import Settings
from service.supervisor import Supervisor

log = logging.getLogger(__name__)


def serve(host: str, port: int, workers: int, settings: Settings | None = None) -> None:
    """Run the API on ``host:port`` with ``workers`` worker processes (0: the API alone) until stopped."""
    if workers < 0:
        raise ValueError(f"workers must be >= 0, not {workers}")
    settings = settings or Settings()
    configure_logging(settings.log_level, "api")
    engine = make_engine(settings)
    create_schema(engine)
    engine.dispose()
    config = uvicorn.Config(
        create_app(settings),
        host=host,
        port=port,
        log_config=None,
        log_level=settings.log_level,
        access_log=settings.access_log,
        timeout_graceful_shutdown=5,
        server_header=False,
    )
    server = uvicorn.Server(config)
    supervisor = Supervisor(settings, workers) if workers > 0 else None
    if supervisor is not None:
        supervisor.start_background()
    log.info("serving on http://%s:%d with %d worker process(es)", host, port, workers)
    # uvicorn re-raises the signal that stopped it once it has shut down, with the handler that was installed
    # before it started; these no-op handlers turn that into a normal return, so the workers get stopped.
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _note_signal)
    try:
        server.run()
    finally:
        if supervisor is not None:
            supervisor.stop(settings.shutdown_grace_s)


def _note_signal(signum: int, _frame: FrameType | None) -> None:
    log.info("got %s after the API stopped: stopping the workers", signal.Signals(signum).name)
