"""Every non-2xx answer raises CatplanError with the problem+json members, whatever the body; a 2xx answer
the client cannot read raises its subclass ResponseError."""

from __future__ import annotations

import asyncio

import httpx
import pytest

from catplan_client import AsyncClient, CatplanError, Client, RequestError, ResponseError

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


@pytest.mark.parametrize(
    ("body", "content_type", "said"),
    [
        (b"<html>Welcome to the proxy</html>", "text/html", "(root): Invalid JSON"),
        (b'{"id": "j1", "status": "resting"}', "application/json", "status: Input should be"),
        (b"", None, "(root): Invalid JSON"),
    ],
)
def test_a_2xx_answer_that_is_not_the_result_raises_response_error(
    body: bytes, content_type: str | None, said: str
) -> None:
    headers = {"Content-Type": content_type} if content_type else {}
    with (
        client_answering(httpx.Response(200, content=body, headers=headers)) as client,
        pytest.raises(ResponseError) as caught,
    ):
        client.get("j1")
    error = caught.value
    assert isinstance(error, CatplanError) and error.status == 200 and error.title == "Unreadable answer"
    kind = content_type or "no Content-Type"
    assert error.detail.startswith(f"GET /v1/jobs/j1 answered 200 ({kind}): not a JobOut: {said}"), error
    assert error.response is not None and error.response.content == body
    assert error.__cause__ is None and error.__suppress_context__  # no pydantic traceback chained on


def test_every_issue_of_a_misshapen_answer_is_counted() -> None:
    answer = httpx.Response(201, json={"id": 5})
    with client_answering(answer) as client, pytest.raises(ResponseError) as caught:
        client.submit({"environment": {}, "agents": []})
    assert caught.value.status == 201
    assert caught.value.detail.startswith("POST /v1/jobs answered 201 (application/json): not a JobOut: id: ")
    assert caught.value.detail.endswith(" more)")  # status, created_at... are missing too


def test_the_async_client_raises_it_too() -> None:
    transport = httpx.MockTransport(lambda request: httpx.Response(200, content=b"[]"))

    async def scenario() -> None:
        async with AsyncClient("http://catplan.test", transport=transport) as client:
            await client.list()

    with pytest.raises(ResponseError, match=r"GET /v1/jobs answered 200 .*not a JobPage"):
        asyncio.run(scenario())


@pytest.mark.parametrize(
    ("stream", "said"),
    [
        (
            b'id: 1\nevent: status\ndata: {"status": "resting"}\n\n',
            "not a job event: status: Input should be",
        ),
        (
            b'id: one\nevent: status\ndata: {"status": "queued"}\n\n',
            "not a job event: event without a numeric id",
        ),
    ],
)
def test_an_event_the_client_cannot_read_raises_response_error(stream: bytes, said: str) -> None:
    answer = httpx.Response(200, content=stream, headers={"Content-Type": "text/event-stream"})
    with client_answering(answer) as client, pytest.raises(ResponseError) as caught:
        list(client.events("j1"))
    assert caught.value.status == 200 and caught.value.response is None
    assert caught.value.detail.startswith(f"GET /v1/jobs/j1/events: {said}"), caught.value


@pytest.mark.parametrize("url", ["notaurl", "ftp://catplan.test", "http://", "127.0.0.1:8000"])
def test_a_server_url_no_request_can_go_to_is_refused_at_once(url: str) -> None:
    """httpx refused these only at the first request, as a transport error (as if the server were down)."""
    with pytest.raises(RequestError, match="must be http://HOST"):
        Client(url)
    with pytest.raises(RequestError, match="must be http://HOST"):
        AsyncClient(url)
    assert Client("https://catplan.test:8443/").base_url == "https://catplan.test:8443"
