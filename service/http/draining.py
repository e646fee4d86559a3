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
    """Set once, when the server is asked to stop; read from any thread, awaited in the event loop.

    :meth:`set` is called by uvicorn's signal handler, which runs in the event loop's own thread between two
    bytecodes, so it takes no lock (the handler would deadlock on one held by the code it interrupted). It
    wakes the waiters through ``call_soon_threadsafe``, which also wakes a loop asleep in its selector.
    """

    def __init__(self) -> None:
        self._flag = threading.Event()
        # The event of the loop that waits last. An app is served by one loop; a test that serves it from
        # another loop (a new TestClient) rebinds it, and a waiter of the old loop still ends at its timeout.
        self._bound: tuple[asyncio.AbstractEventLoop, asyncio.Event] | None = None

    def is_set(self) -> bool:
        """Whether the server has begun to stop."""
        return self._flag.is_set()

    def set(self) -> None:
        """Mark the server as stopping and wake every :meth:`wait` at once."""
        self._flag.set()
        bound = self._bound
        if bound is not None:
            loop, event = bound
            with contextlib.suppress(RuntimeError):  # the loop is closed: nothing waits on it
                loop.call_soon_threadsafe(event.set)

    async def wait(self, timeout: float) -> bool:
        """Sleep ``timeout`` seconds or until the server begins to stop; whether it has."""
        loop = asyncio.get_running_loop()
        bound = self._bound
        if bound is None or bound[0] is not loop:
            bound = self._bound = (loop, asyncio.Event())
        # Bound before the flag is read, and set() sets the flag before it reads the binding: a set() in
        # between is seen here, one after it wakes the event.
        if self._flag.is_set():
            return True
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout):
                await bound[1].wait()
        return self._flag.is_set()
