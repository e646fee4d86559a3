"""service.http.draining.Draining: the sleep of a polling request ends when the server begins to stop.

Each stop below comes 0.2 s into a wait of 30 s, with no other timer in the loop: a wait that is not woken
by the stop ends only at its 30 s timeout, and fails the check of under 5 s.
"""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from collections.abc import Callable
from types import FrameType

import pytest

from service.http.draining import Draining


def wait_30_s(draining: Draining, stop_soon: Callable[[], None]) -> tuple[bool, float]:
    """What ``draining.wait(30)`` answered, and after how many seconds, with ``stop_soon`` called first."""

    async def main() -> tuple[bool, float]:
        started = time.monotonic()
        stop_soon()
        stopped = await draining.wait(30)
        return stopped, time.monotonic() - started

    return asyncio.run(main())


def test_a_wait_ends_false_at_its_timeout_when_nothing_stops() -> None:
    draining = Draining()

    async def main() -> bool:
        return await draining.wait(0.01)

    assert asyncio.run(main()) is False
    assert not draining.is_set()


def test_a_wait_after_the_stop_began_ends_true_at_once() -> None:
    draining = Draining()
    draining.set()
    stopped, seconds = wait_30_s(draining, lambda: None)
    assert stopped and seconds < 5


def test_a_stop_from_another_thread_wakes_a_wait_at_once() -> None:
    draining = Draining()
    stopped, seconds = wait_30_s(draining, threading.Timer(0.2, draining.set).start)
    assert stopped and seconds < 5


def test_a_stop_from_a_signal_handler_wakes_a_loop_asleep_in_its_selector() -> None:
    """As in ``catplan serve``: uvicorn's handler runs in the loop's thread, which sleeps in epoll with no
    timer due for 30 s; the handler's wake must reach the selector, not wait for the loop's next timer."""
    if threading.current_thread() is not threading.main_thread():
        pytest.fail("signal handlers can only be set in the main thread; this test must run there")
    draining = Draining()

    def handler(_signum: int, _frame: FrameType | None) -> None:
        draining.set()

    previous = signal.signal(signal.SIGUSR1, handler)
    # pthread_kill: to the loop's own thread, as a SIGTERM is handled by the server's main thread.
    kill = threading.Timer(0.2, signal.pthread_kill, (threading.get_ident(), signal.SIGUSR1))
    try:
        stopped, seconds = wait_30_s(draining, kill.start)
    finally:
        signal.signal(signal.SIGUSR1, previous)
    assert stopped and seconds < 5


def test_a_wait_in_a_new_loop_is_woken_too() -> None:
    """A second event loop (a new TestClient of the same app) gets an event of its own."""
    draining = Draining()

    async def short() -> bool:
        return await draining.wait(0.01)

    assert asyncio.run(short()) is False
    stopped, seconds = wait_30_s(draining, threading.Timer(0.2, draining.set).start)
    assert stopped and seconds < 5


def test_a_stop_wakes_the_waits_of_every_live_loop() -> None:
    """Two loops wait at once, each in a thread of its own: the stop wakes both, not only the last bound."""
    draining = Draining()
    waiting = threading.Barrier(3)
    answers: list[tuple[bool, float]] = []

    def in_a_loop() -> None:
        async def main() -> tuple[bool, float]:
            started = time.monotonic()
            waiter = asyncio.ensure_future(draining.wait(30))
            await asyncio.sleep(0.05)  # the wait has bound its loop
            waiting.wait(timeout=10)
            stopped = await waiter
            return stopped, time.monotonic() - started

        answers.append(asyncio.run(main()))

    threads = [threading.Thread(target=in_a_loop) for _ in range(2)]
    for thread in threads:
        thread.start()
    waiting.wait(timeout=10)
    draining.set()
    for thread in threads:
        thread.join(timeout=40)
    assert len(answers) == 2 and all(stopped and seconds < 5 for stopped, seconds in answers), answers
