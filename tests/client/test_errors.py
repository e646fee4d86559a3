"""Every non-2xx answer raises CatplanError with the problem+json members, whatever the body."""

from __future__ import annotations

import httpx
import pytest

from catplan_client import CatplanError, Client

PROBLEM = {
    "type": "https://catplan.dev/problems/queue-full",
    "title": "The job queue is full",
    "status": 429,
    "detail": "10000 jobs are queued",
    "instance": "/v1/jobs",
    "request_id": "r1",
}


def client_answering(response: httpx.Response) -> Client:
    return Client("http://catplan.test", transport=httpx.MockTransport(lambda request: response))


def test_problem_details_become_attributes() -> None:
    answer = httpx.Response(
        429, json=PROBLEM, headers={"Retry-After": "5", "Content-Type": "application/problem+json"}
    )
    with client_answering(answer) as client, pytest.raises(CatplanError) as caught:
        client.submit({"environment": {}, "agents": []})
    error = caught.value
    assert (error.status, error.slug, error.title, error.detail) == (
        429,
        "queue-full",
        "The job queue is full",
        "10000 jobs are queued",
    )
    assert error.instance == "/v1/jobs" and error.request_id == "r1" and error.errors == []
    assert error.retry_after == 5.0 and error.body == PROBLEM
    assert str(error) == "429 The job queue is full: 10000 jobs are queued"


@pytest.mark.parametrize(
    ("status", "body"),
    [(502, b"<html>Bad Gateway</html>"), (500, b""), (404, b'["not", "a", "problem"]')],
)
def test_a_body_that_is_not_problem_json_still_raises_it(status: int, body: bytes) -> None:
    with (
        client_answering(httpx.Response(status, content=body)) as client,
        pytest.raises(CatplanError) as caught,
    ):
        client.get("j1")
    assert caught.value.status == status and caught.value.type == "about:blank"
    assert caught.value.detail  # the start of the body, or the status


def test_the_token_is_sent_as_a_bearer() -> None:
    seen: list[httpx.Request] = []

    def answer(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(200, json={"items": [], "next_cursor": None})

    with Client("http://catplan.test/", token="t0k", transport=httpx.MockTransport(answer)) as client:
        assert client.list(["queued", "running"], limit=5).items == []
    assert seen[0].headers["authorization"] == "Bearer t0k"
    assert str(seen[0].url) == "http://catplan.test/v1/jobs?status=queued&status=running&limit=5"
