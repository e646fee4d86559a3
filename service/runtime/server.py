"""``catplan serve``: the API under uvicorn plus N supervised worker processes, in one command.

Before anything starts, :func:`service.jobs.migrations.prepare_database` checks the data directory, the
database connection and the schema revision (upgrading the embedded SQLite default, see
:mod:`service.settings`); a problem there raises :class:`service.jobs.db.StartupError`, which the CLI prints
as one line with exit code 1. Then the workers are spawned (not forked) by a :class:`Supervisor` whose restart
loop runs on a thread of this process, and uvicorn serves the app on the main thread (it owns SIGINT and
SIGTERM). With webhooks configured, :class:`WebhookSender` threads deliver finished jobs' webhooks from this
process (never from a worker). When uvicorn stops, the workers get SIGTERM, release their jobs to the queue
and exit; queued jobs and pending webhook deliveries stay in the database for the next start.

Request ids in the log and the access line are the app's own (:mod:`service.http.middleware`); uvicorn's
access log is off. This module only configures the process's logging before the app is built.
"""

from __future__ import annotations

import logging
import signal
import socket
from types import FrameType

import uvicorn

from service.http.app import create_app
from service.http.draining import Draining
from service.jobs.db import StartupError, make_engine
from service.jobs.migrations import prepare_database
from service.jobs.store import Store
from service.runtime.logs import configure_logging
from service.runtime.supervisor import Supervisor
from service.runtime.webhooks import WebhookSender
from service.settings import Settings

log = logging.getLogger(__name__)


def serve(host: str, port: int, workers: int, settings: Settings | None = None) -> None:
    """Run the API on ``host:port`` with ``workers`` worker processes (0: the API alone) until stopped.

    Raises :class:`service.jobs.db.StartupError` before serving if the database cannot be used.
    """
    if workers < 0:
        raise ValueError(f"workers must be >= 0, not {workers}")
    settings = settings or Settings()
    configure_logging(settings.log_level, "api")
    prepare_database(settings)
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        log_config=None,
        log_level=settings.log_level,
        access_log=False,  # the app writes the access line, with the request id and without the query
        timeout_graceful_shutdown=5,
        server_header=False,
    )
    server = _Server(config, app.state.draining)
    listening = _listen(host, port)  # before any worker starts: a busy port ends the command here
    supervisor = Supervisor(settings, workers) if workers > 0 else None
    if supervisor is not None:
        supervisor.start_background()
    sender = _webhook_sender(settings)
    log.info("serving on http://%s:%d with %d worker process(es)", host, port, workers)
    # uvicorn re-raises the signal that stopped it once it has shut down, with the handler that was installed
    # before it started; these no-op handlers turn that into a normal return, so the workers get stopped.
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _note_signal)
    try:
        server.run(sockets=[listening])
    except SystemExit as stopped:  # uvicorn's own startup failure (exit code 3, which means "no plan" here)
        if stopped.code not in (None, 0):
            raise StartupError("the API could not start; the log above says why") from None
        raise
    finally:
        listening.close()
        if sender is not None:
            sender.stop()
            sender.store.engine.dispose()
        if supervisor is not None:
            supervisor.stop(settings.shutdown_grace_s)


class _Server(uvicorn.Server):
    """uvicorn's server, which also sets the app's ``draining`` event when it is asked to stop, so that the
    event streams end at once (``service.http.routes.jobs._events``) instead of holding the stop for
    ``timeout_graceful_shutdown`` and being cancelled with an error."""

    def __init__(self, config: uvicorn.Config, draining: Draining) -> None:
        super().__init__(config)
        self._draining = draining

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        self._draining.set()
        super().handle_exit(sig, frame)


def _listen(host: str, port: int) -> socket.socket:
    """A socket bound to ``host:port`` for uvicorn to serve on, or :class:`StartupError` saying why not.

    Bound here rather than by uvicorn, which logs a busy port only once the workers and the webhook senders
    are running, and then exits with code 3 (the CLI's "no plan") instead of the 1 of a service that cannot
    start (docs/design.md §7).
    """
    # As uvicorn picks it: IPv6 for an address with a colon, else IPv4 (``localhost`` is then 127.0.0.1).
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
    except OSError as error:
        sock.close()
        raise StartupError(f"cannot listen on {host}:{port}: {error.strerror or error}") from None
    return sock


def _webhook_sender(settings: Settings) -> WebhookSender | None:
    """The webhook sender threads of this process (docs/design.md §6.7), if webhooks are configured."""
    if not settings.webhook_allowed_hosts or not settings.webhook_secret:
        return None
    store = Store(
        make_engine(settings),
        max_attempts=settings.max_attempts,
        webhook_retry_for_s=settings.webhook_retry_for_s,
    )
    sender = WebhookSender(store, settings)
    sender.start()
    return sender


def _note_signal(signum: int, _frame: FrameType | None) -> None:
    log.info("got %s after the API stopped: stopping the workers", signal.Signals(signum).name)
