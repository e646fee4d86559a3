"""Wake-up calls on PostgreSQL (docs/design.md §6.4): a commit that queues a job sends a
notification on :data:`QUEUE`, one that writes a job's event on :data:`EVENTS`, and a reader that polls
reads the database only once one has come since its last read found nothing (:class:`Listener`; an idle
worker's look, :meth:`service.jobs.store.Store._claimable`; an event stream or a waiting submission,
:meth:`service.jobs.store.Store.event_signal`).

Why: an idle worker looks for work every ``worker_poll_s`` (10 ms), an event stream polls every
``sse_poll_s`` (0.25 s, two queries), a waiting submission every 10 ms for its first second. On SQLite a poll
that nothing could have changed is answered from the files' ``stat``; PostgreSQL has no file to watch, so
every poll was a query: a hundred a second per idle worker. ``NOTIFY`` is delivered when its transaction
commits and never when it rolls back, so a notification means something was written; a poller still reads
at least once a second, and whenever the listening connection is not known to be alive, so a writer that does
not notify (an older release, a hand-made row) is seen within that second.
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import threading
import time
import weakref
from typing import Any

from sqlalchemy import Engine, event, text
from sqlmodel import Session

from service.jobs.db import describe_error

log = logging.getLogger(__name__)

QUEUE = "catplan_queue"
"""The channel of the queue: a job was queued (created, given back, put back after its worker was lost).
(Channels are per database: notifications do not cross them.)"""
EVENTS = "catplan_events"
"""The channel of the jobs' events: some job has a new event (its status, its progress, its end)."""

_NOTIFY = {channel: text(f"NOTIFY {channel}") for channel in (QUEUE, EVENTS)}

UNUSED_CLOSE_S = 30.0
"""A listener nobody has asked for this long closes its connection (the next poll opens another)."""
REOPEN_EVERY_S = 10.0
"""Least time between two connections replaced because one missed a notification."""
_DRAIN_READS = 64
"""Socket reads one drain takes at most (a look stays short; the next one reads on)."""


def notify(session: Session, channel: str) -> None:
    """Tell the listeners of ``channel`` (:data:`QUEUE`, :data:`EVENTS`), when ``session``'s transaction
    commits (PostgreSQL only: another database's session sends nothing). Sent once per transaction and
    channel: PostgreSQL folds repeats into one notification anyway, and each would be a round trip."""
    if session.get_bind().dialect.name != "postgresql":
        return
    # A store's session is one transaction (service.jobs.db.write_session): what it sent is in its info.
    sent: set[str] = session.info.setdefault("catplan_notified", set())
    if channel not in sent:
        session.execute(_NOTIFY[channel])
        sent.add(channel)


class Listener:
    """``LISTEN`` on ``channel`` over a connection of its own, opened on the first :meth:`state` and
    again, at most every ``retry_s``, after it was lost.

    :meth:`state` drains what has arrived without waiting (a ``select`` of the socket with a zero timeout,
    then libpq's input buffer) and answers a value that changes whenever a notification came or the
    connection was opened again, or None when there is nothing to trust: no connection (not yet, or lost,
    or just opened: what was sent before its ``LISTEN`` was not heard). Two equal answers mean nothing was
    sent on the channel between them, as far as notifications tell.
    """

    def __init__(self, engine: Engine, channel: str, retry_s: float) -> None:
        self._engine = engine
        self.channel = channel
        self._retry_s = retry_s
        self._lock = threading.Lock()
        """Held for the drain and the bookkeeping, never while a connection is being opened."""
        # Its connection is the engine's too, though out of its pool: disposing of the engine closes it. (A
        # weak reference: the engine does not keep a dropped store's listener alive.)
        listener = weakref.ref(self)

        def disposed(_engine: Engine) -> None:
            alive = listener()
            if alive is not None:
                alive.close()

        event.listen(engine, "engine_disposed", disposed)
        self._connection: Any = None
        """The psycopg connection that listens (detached from the engine's pool), or None."""
        self._opening = False
        """Whether a thread is opening a connection now (the others answer None meanwhile)."""
        self._opened = 0
        """How many times a connection was opened: part of the state, so a new one never matches the old."""
        self._heard = 0
        """Notifications heard on the present connection."""
        self._next_try = 0.0
        """``time.monotonic`` before which no new connection is tried."""
        self._reopened_at = -math.inf
        """When :meth:`reopen` last replaced a connection (at most once every :data:`REOPEN_EVERY_S`)."""
        self._used_at = 0.0
        """When :meth:`state` was last asked (the reaper closes a connection nobody asks of)."""
        self._reaper: threading.Thread | None = None
        self._failing = False
        """Whether the last try to connect failed (the next failures are logged at debug level only)."""

    def state(self) -> tuple[int, int] | None:
        """``(connections opened, notifications heard)``, or None where nothing can be trusted (see class)."""
        with self._lock:
            self._used_at = time.monotonic()
            if self._connection is None:
                if self._opening or self._used_at < self._next_try:
                    return None
                self._opening = True
            else:
                try:
                    self._drain()
                except Exception as lost:  # the connection is gone (a restart, a terminated session): read
                    log.warning("the %s listener lost its connection: %s", self.channel, describe_error(lost))
                    self._close()
                    return None
                return self._opened, self._heard
        # Opened outside the lock: a connect can wait its whole timeout, and every other caller (the event
        # streams of an API share one listener) answers None meanwhile instead of queueing for its turn.
        connection = None
        try:
            connection = self._connect()
        finally:
            with self._lock:
                self._opening = False
                self._next_try = time.monotonic() + self._retry_s  # from the end of this try, not its start
                if connection is not None:
                    self._connection = connection
                    self._opened += 1
                    self._heard = 0
                    self._reap_when_unused()
        return None  # just opened: what was sent before its LISTEN was not heard

    def __del__(self) -> None:
        # A store dropped without close() (its engine kept): its listener's connection goes with it.
        connection = getattr(self, "_connection", None)  # None too where __init__ did not get that far
        if connection is not None:
            with contextlib.suppress(Exception):
                connection.close()

    def close(self) -> None:
        """Close the listening connection, if any (a later :meth:`state` opens another)."""
        with self._lock:
            self._close()

    def reopen(self) -> None:
        """Listen on a new connection from the next :meth:`state` on: this one missed a notification (a
        recheck found what none announced). A connection that a firewall or a NAT dropped without a word to
        either side looks alive and hears nothing; so does a listener of a server that was failed over to
        another one. At most once every :data:`REOPEN_EVERY_S`: a writer that never notifies (an older
        release) makes every recheck a miss, and the streams of an API share one listener."""
        with self._lock:
            now = time.monotonic()
            if self._connection is None or now - self._reopened_at < REOPEN_EVERY_S:
                return
            log.info("the %s listener missed a notification: listening on a new connection", self.channel)
            self._reopened_at = now
            self._close()
            self._next_try = 0.0

    def _connect(self) -> Any:
        """A new listening connection, or None (logged) where it cannot be had."""
        try:
            # Through the engine, so the connection has its arguments (timeouts, TLS); detached from the pool,
            # which neither lends it out nor closes it behind this listener's back.
            pooled = self._engine.raw_connection()
            connection = pooled.driver_connection
            pooled.detach()
            if connection is None:  # pragma: no cover - a pool hands out live connections
                raise ConnectionError("the pool gave no connection")
        except Exception as failed:
            self._failed(failed)
            return None
        try:
            connection.rollback()  # out of any transaction the pool's ping began, so autocommit can be set
            connection.autocommit = True
            connection.execute(f"LISTEN {self.channel}")
        except Exception as failed:  # e.g. a server still in recovery: this connection is of no use
            with contextlib.suppress(Exception):
                connection.close()
            self._failed(failed)
            return None
        if self._failing:
            log.info("the %s listener is connected again", self.channel)
        self._failing = False
        return connection

    def _reap_when_unused(self) -> None:
        """Start the thread that closes the connection once nobody has asked :meth:`state` for
        :data:`UNUSED_CLOSE_S` (called with the lock held). A listener nobody drains holds back the
        server's notification queue, which every listener of the database shares: an API whose last stream
        ended, a worker busy with a long job."""
        if self._reaper is not None and self._reaper.is_alive():
            return
        listener = weakref.ref(self)

        def reap() -> None:
            while True:
                time.sleep(UNUSED_CLOSE_S / 2)
                alive = listener()
                if alive is None or not alive._close_if_unused():
                    return

        self._reaper = threading.Thread(target=reap, name=f"catplan-{self.channel}-reaper", daemon=True)
        self._reaper.start()

    def _close_if_unused(self) -> bool:
        """Close the connection if nobody asked for :data:`UNUSED_CLOSE_S`; whether one is still open."""
        with self._lock:
            if self._connection is not None and time.monotonic() - self._used_at >= UNUSED_CLOSE_S:
                log.debug("the %s listener was not asked for %g s: closed", self.channel, UNUSED_CLOSE_S)
                self._close()
            return self._connection is not None

    def _failed(self, failed: Exception) -> None:
        level = logging.DEBUG if self._failing else logging.WARNING
        log.log(level, "the %s listener could not connect: %s", self.channel, describe_error(failed))
        self._failing = True

    def _drain(self) -> None:
        pgconn = self._connection.pgconn
        for _ in range(_DRAIN_READS):  # each read takes what the socket holds: a backlog takes several
            readable, _, _ = select.select([pgconn.socket], [], [], 0)
            if not readable:
                return
            pgconn.consume_input()  # raises once the server has closed the connection
            while pgconn.notifies() is not None:
                self._heard += 1
            if pgconn.status != 0:  # libpq's CONNECTION_OK is 0: anything else is a connection gone bad
                raise ConnectionError(f"connection status {pgconn.status}")

    def _close(self) -> None:
        connection, self._connection = self._connection, None
        if connection is not None:
            try:
                connection.close()
            except Exception as failed:  # closing a broken connection: nothing left to release
                log.debug("closing the %s listener: %s", self.channel, describe_error(failed))
