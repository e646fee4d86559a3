"""The client's waits end when they say: a server never reached, and one that does not answer in time.

No catplan server here: a port nothing listens on, and a socket that accepts and then says nothing. The
client's own refusals (an idempotency key no header carries) come before any request, in the CLI too.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Iterator

import httpx
import pytest

from catplan_client import AsyncClient, Client, RequestError


def closed_port() -> int:
    """A port on 127.0.0.1 that nothing listens on (bound, then released)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
    return port


@pytest.fixture
def silent_server() -> Iterator[str]:
    """The URL of a server that accepts connections and never answers."""
    listener = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        listener.settimeout(0.1)
        while not stop.is_set():
            try:
                held.append(listener.accept()[0])
            except OSError:
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{listener.getsockname()[1]}"
    stop.set()
    thread.join(timeout=5)
    for connection in held:
        connection.close()
    listener.close()


def test_events_from_a_server_never_reached_raise_at_once() -> None:
    """Retried as a dropped stream (10 times, doubling up to 30 s), a wrong URL took 181 s to raise."""
    started = time.monotonic()
    with Client(f"http://127.0.0.1:{closed_port()}", timeout=5) as client, pytest.raises(httpx.ConnectError):
        list(client.events("some-job"))
    assert time.monotonic() - started < 5

    async def follow() -> None:
        async with AsyncClient(f"http://127.0.0.1:{closed_port()}", timeout=5) as client:
            async for _ in client.events("some-job"):
                pass

    started = time.monotonic()
    with pytest.raises(httpx.ConnectError):
        asyncio.run(follow())
    assert time.monotonic() - started < 5


def test_wait_for_ends_at_its_timeout_even_while_a_request_is_unanswered(silent_server: str) -> None:
    """A server slow to answer held ``wait_for(timeout=1)`` for the client's own 5 s read timeout."""
    started = time.monotonic()
    with Client(silent_server, timeout=30) as client, pytest.raises(TimeoutError, match="within 1 s"):
        client.wait_for("some-job", timeout=1)
    assert 0.9 < time.monotonic() - started < 4

    async def wait() -> None:
        async with AsyncClient(silent_server, timeout=30) as client:
            await client.wait_for("some-job", timeout=1)

    started = time.monotonic()
    with pytest.raises(TimeoutError, match="within 1 s"):
        asyncio.run(wait())
    assert 0.9 < time.monotonic() - started < 4


@pytest.mark.parametrize("key", ["", "clé", "tab\there", "x" * 256])
def test_an_idempotency_key_that_no_header_can_carry_is_refused_before_any_request(key: str) -> None:
    """``"clé"`` raised httpx's ``UnicodeEncodeError``; an empty key was sent (and stored as a key)."""
    with Client(f"http://127.0.0.1:{closed_port()}", timeout=5) as client:  # nothing is sent
        with pytest.raises(ValueError, match="an idempotency key is 1 to 255 printable ASCII characters"):
            client.submit({"agents": []}, idempotency_key=key)
        with pytest.raises(RequestError, match="printable ASCII"):
            client.replan("job", {"time": 1}, idempotency_key=key)


@pytest.mark.processes
def test_the_remote_cli_refuses_such_a_key_with_exit_code_2() -> None:
    import subprocess
    import sys
    from pathlib import Path

    catplan = Path(sys.executable).parent / "catplan"
    problem = Path(__file__).resolve().parents[2] / "examples" / "case_study_3_agents.json"
    env = {"CATPLAN_SERVER": f"http://127.0.0.1:{closed_port()}", "PATH": "/usr/bin:/bin"}
    result = subprocess.run(
        [str(catplan), "submit", str(problem), "--idempotency-key", "clé"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
        check=False,
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip() == (
        "error: an idempotency key is 1 to 255 printable ASCII characters, not 'clé'"
    )
