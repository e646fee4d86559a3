"""Whether the API has begun to stop, for the requests that must end before the stop waits on them.

An open event stream and a waiting submission (``POST /v1/jobs?wait=``) each poll the database and sleep
between polls. Once the server is asked to stop (``service.runtime.server``), uvicorn gives its open
connections 0.1 s, then waits up to its graceful timeout for them and cancels what is left with an error.
A request that noticed the stop only at the end of its sleep (0.25 s for a stream, 0.5 s for a wait) held
the stop for that long, so :meth:`Draining.wait` is the sleep: it returns as soon as the stop begins.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading


class Draining:
    """Set once, when the server is asked to stop; read from any thread, awaited in any event loop.

    :meth:`set` is called by uvicorn's signal handler, which runs in the event loop's own thread between two
    bytecodes, and a second signal's handler can run inside the first: so it takes no lock (a handler would
    deadlock on one held by the code it interrupted, which a ``threading.Event`` takes), and the flag is a
    plain attribute. It wakes each loop's waiters through ``call_soon_threadsafe``, which also wakes a loop
    asleep in its selector.
    """

    def __init__(self) -> None:
        self._stopping = False
        # One event per loop that waits (an app is served by one loop; tests serve it from several). Replaced
        # whole, never changed in place, so set() iterates a tuple that no waiter changes under it. Loops of
        # two threads binding at once take turns on the lock, which set() never takes.
        self._events: tuple[tuple[asyncio.AbstractEventLoop, asyncio.Event], ...] = ()
        self._binding = threading.Lock()

    def is_set(self) -> bool:
        """Whether the server has begun to stop."""
        return self._stopping

    def set(self) -> None:
        """Mark the server as stopping and wake every :meth:`wait` at once."""
        self._stopping = True
        for loop, event in self._events:
            with contextlib.suppress(RuntimeError):  # the loop is closed: nothing waits on it
                loop.call_soon_threadsafe(event.set)

    async def wait(self, timeout: float) -> bool:
        """Sleep ``timeout`` seconds or until the server begins to stop; whether it has."""
        event = self._event_of(asyncio.get_running_loop())
        # Bound before the flag is read, and set() sets the flag before it reads the bindings: a set() in
        # between is seen here, one after it wakes the event.
        if self._stopping:
            return True
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout):
                await event.wait()
        return self._stopping

    def _event_of(self, loop: asyncio.AbstractEventLoop) -> asyncio.Event:
        """The event ``loop``'s waiters wait on, made at its first wait (dropping closed loops' events)."""
        for bound, event in self._events:
            if bound is loop:
                return event
        with self._binding:
            event = asyncio.Event()
            self._events = (*((b, e) for b, e in self._events if not b.is_closed()), (loop, event))
        return event
