"""The test harness's own guarantees: a test talks to the server it started, never to another process that
took the port first (a CI run on 2026-12-24 failed that way, under pytest-xdist)."""

from __future__ import annotations

import http.server
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.service import conftest
from tests.service.conftest import free_port, start_server


class _Imposter(http.server.BaseHTTPRequestHandler):
    """Answers every GET 200 with a body like /readyz's, as another test's server would."""

    def do_GET(self) -> None:
        body = b'{"status": "ready", "workers": 1, "imposter": true}'
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: object) -> None:
        """Quiet."""


@pytest.fixture
def imposter() -> Iterator[int]:
    """The port of an HTTP server that is not catplan."""
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Imposter)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server.server_address[1]
    finally:
        server.shutdown()
        server.server_close()


@pytest.mark.processes
def test_a_port_taken_before_the_server_binds_it_is_picked_again(
    tmp_path: Path, imposter: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    picks = iter([imposter])
    monkeypatch.setattr(conftest, "free_port", lambda: next(picks, None) or free_port())
    server = start_server(tmp_path / "data", workers=0)
    try:
        assert server.port != imposter
        assert (tmp_path / "data" / f"server-{imposter}.log").exists()  # the first try, on the taken port
        health = httpx.get(server.url + "/healthz", timeout=5)
        assert health.status_code == 200 and "imposter" not in health.json()
    finally:
        server.stop()


@pytest.mark.processes
def test_a_taken_port_asked_for_is_an_error_not_the_other_server(tmp_path: Path, imposter: int) -> None:
    with pytest.raises(RuntimeError, match="Address already in use"):
        start_server(tmp_path / "data", workers=0, port=imposter)
