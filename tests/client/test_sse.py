"""The SSE reader follows the standard's event-stream interpretation, whatever the chunking."""

from __future__ import annotations

import pytest

from catplan_client.sse import (
    EndEvent,
    OtherEvent,
    ProgressEvent,
    ServerSentEvent,
    SSEDecoder,
    StatusEvent,
    job_event,
)

# What the server sends (service/http/routes/jobs.py): a retry block, numbered events, keep-alive comments.
STREAM = (
    "retry: 2000\n\n"
    'id: 1\nevent: status\ndata: {"status": "queued"}\n\n'
    ": keep-alive\n\n"
    'id: 2\nevent: status\ndata: {"status": "running", "attempt": 1}\n\n'
    'id: 3\nevent: progress\ndata: {"objective": 90, "bound": 150.0, "gap": 0.6, "elapsed_s": 0.2, '
    '"solutions": 1}\n\n'
    'id: 4\nevent: end\ndata: {"status": "succeeded", "objective": 140, "plan_status": "optimal", '
    '"error": null}\n\n'
)


def decode(text: str, decoder: SSEDecoder | None = None) -> list[ServerSentEvent]:
    return (decoder or SSEDecoder()).feed(text)


def test_the_servers_stream() -> None:
    decoder = SSEDecoder()
    events = decode(STREAM, decoder)
    assert [(e.event, e.id) for e in events] == [
        ("status", "1"),
        ("status", "2"),
        ("progress", "3"),
        ("end", "4"),
    ]
    assert decoder.retry == 2000 and decoder.last_event_id == "4"
    typed = [job_event(e) for e in events]
    assert isinstance(typed[0], StatusEvent) and typed[0].status == "queued" and typed[0].id == 1
    assert isinstance(typed[1], StatusEvent) and typed[1].attempt == 1
    assert isinstance(typed[2], ProgressEvent) and typed[2].progress.objective == 90
    assert isinstance(typed[3], EndEvent) and typed[3].objective == 140 and typed[3].plan_status == "optimal"


@pytest.mark.parametrize("size", [1, 2, 3, 7, 64])
def test_any_chunking_gives_the_same_events(size: int) -> None:
    decoder = SSEDecoder()
    events = [e for i in range(0, len(STREAM), size) for e in decoder.feed(STREAM[i : i + size])]
    assert events == decode(STREAM)


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
def test_every_line_ending(newline: str) -> None:
    text = STREAM.replace("\n", newline)
    assert decode(text) == decode(STREAM)


def test_a_crlf_split_across_chunks_is_one_line_end() -> None:
    decoder = SSEDecoder()
    assert decoder.feed("id: 1\r") == []
    assert decoder.feed("\ndata: x\r") == []
    assert decoder.feed("\n\r") == [ServerSentEvent("message", "x", "1")]
    assert decoder.feed("\ndata: y\r\r") == [ServerSentEvent("message", "y", "1")]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("data: a\ndata: b\n\n", [ServerSentEvent("message", "a\nb")]),  # data lines joined with LF
        ("data:no-space\n\n", [ServerSentEvent("message", "no-space")]),  # the space after : is optional
        ("data:  two\n\n", [ServerSentEvent("message", " two")]),  # only one space is removed
        ("data\n\n", [ServerSentEvent("message", "")]),  # a field without colon: an empty value
        ("data\ndata\n\n", [ServerSentEvent("message", "\n")]),
        ("event: x\n\n", []),  # no data: not dispatched
        (": comment\n\n", []),
        (
            "id: 7\ndata: a\n\ndata: b\n\n",
            [ServerSentEvent("message", "a", "7"), ServerSentEvent("message", "b", "7")],
        ),
        ("id: 1\0\ndata: a\n\n", [ServerSentEvent("message", "a", None)]),  # an id with NUL is ignored
        ("retry: 1x\ndata: a\n\n", [ServerSentEvent("message", "a")]),  # retry only if all digits
        ("retry: 5\ndata: a\n\n", [ServerSentEvent("message", "a", retry=5)]),
        ("\ufeffdata: a\n\n", [ServerSentEvent("message", "a")]),  # a leading BOM is dropped
        ("unknown: 1\ndata: a\n\n", [ServerSentEvent("message", "a")]),
        ("data: a\n", []),  # not yet dispatched: no blank line
    ],
)
def test_the_standards_rules(text: str, expected: list[ServerSentEvent]) -> None:
    assert decode(text) == expected


def test_an_unknown_event_type_is_kept_with_its_data() -> None:
    event = job_event(ServerSentEvent("delivery", '{"attempt": 2}', "9"))
    assert isinstance(event, OtherEvent) and event.type == "delivery" and event.data == {"attempt": 2}


def test_an_event_without_an_id_is_refused() -> None:
    with pytest.raises(ValueError, match="numeric id"):
        job_event(ServerSentEvent("status", "{}", None))
