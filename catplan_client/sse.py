"""A Server-Sent Events reader (the WHATWG HTML standard, "Server-sent events", §9.2.6 "Event stream
interpretation") and the typed events of ``GET /v1/jobs/{id}/events`` (docs/design.md §6.1, §6.4).

:class:`SSEDecoder` is pure: it is fed text in chunks of any size and returns the events each chunk
completes, so the same code serves the blocking and the asyncio client and is tested without a network.
It follows the standard where it matters for resuming: lines end with CRLF, LF or CR (a CR at the end of a
chunk ends its line, and a LF starting the next chunk is then skipped), a line starting with ``:`` is a
comment (the server's keep-alives), ``data`` lines are joined with LF, the last ``id`` persists across events
(an ``id`` containing NUL is ignored), ``retry`` is honoured only if it is all ASCII digits, and a blank line
dispatches an event if a ``data`` line came. A leading byte order mark is dropped.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service.http.schemas import ProgressOut
from service.jobs.status import JobStatus


@dataclass(frozen=True)
class ServerSentEvent:
    """One dispatched event as the stream spelled it: type, data text, last event id, retry (ms)."""

    event: str = "message"
    data: str = ""
    id: str | None = None
    retry: int | None = None


@dataclass
class SSEDecoder:
    """Turns event-stream text into :class:`ServerSentEvent` values, chunk by chunk."""

    last_event_id: str | None = None
    """The stream's last event id so far: what a reconnection sends as ``Last-Event-ID``."""
    retry: int | None = None
    """The reconnection time (ms) the server asked for, if it did."""
    _buffer: str = ""
    _started: bool = False
    _event: str = ""
    _data: list[str] = field(default_factory=list)
    _retry_seen: int | None = None
    _after_cr: bool = False

    def feed(self, text: str) -> list[ServerSentEvent]:
        """The events completed by ``text`` (the next chunk of the stream)."""
        if not self._started and text:
            self._started = True
            text = text.removeprefix("\ufeff")
        self._buffer += text
        out: list[ServerSentEvent] = []
        while True:
            line, found = self._next_line()
            if not found:
                return out
            event = self._line(line)
            if event is not None:
                out.append(event)

    def _next_line(self) -> tuple[str, bool]:
        buffer = self._buffer
        if self._after_cr and buffer:
            self._after_cr = False
            if buffer[0] == "\n":
                buffer = buffer[1:]  # the LF of a CRLF split across two chunks
        for i, char in enumerate(buffer):
            if char == "\n" or char == "\r":
                rest = buffer[i + 1 :]
                if char == "\r":
                    if rest.startswith("\n"):
                        rest = rest[1:]
                    elif not rest:
                        self._after_cr = True  # a LF may start the next chunk
                self._buffer = rest
                return buffer[:i], True
        self._buffer = buffer
        return "", False

    def _line(self, line: str) -> ServerSentEvent | None:
        if line == "":
            return self._dispatch()
        if line.startswith(":"):
            return None
        name, colon, value = line.partition(":")
        if colon and value.startswith(" "):
            value = value[1:]
        if name == "event":
            self._event = value
        elif name == "data":
            self._data.append(value)
        elif name == "id":
            if "\0" not in value:
                self.last_event_id = value
        elif name == "retry" and value.isascii() and value.isdigit():
            self.retry = int(value)
            self._retry_seen = self.retry
        return None

    def _dispatch(self) -> ServerSentEvent | None:
        data, kind, retry = self._data, self._event, self._retry_seen
        self._data, self._event, self._retry_seen = [], "", None
        if not data:
            return None  # the standard: an event with no data is not dispatched (a lone `retry:` block)
        return ServerSentEvent(
            event=kind or "message", data="\n".join(data), id=self.last_event_id, retry=retry
        )


# -- the job stream's events -------------------------------------------------------------------------------


class _Event(BaseModel):
    model_config = ConfigDict(extra="allow", frozen=True)
    id: int = Field(description="The event's sequence number within its job (resume after it).")


class StatusEvent(_Event):
    """A status change (``event: status``): queued, running (with the attempt), or a final status."""

    type: Literal["status"] = "status"
    status: JobStatus = Field(description="The job's new status.")
    attempt: int | None = Field(default=None, description="The claim's attempt number, when it started.")
    reclaimed: bool = Field(default=False, description="Claimed again after its worker was lost.")
    released: bool = Field(default=False, description="Given back to the queue by a stopping worker.")
    cancel_requested: bool = Field(default=False, description="Cancellation was asked while it ran.")
    reason: str | None = Field(default=None, description="Why it ended, for a failure or cancellation.")


class ProgressEvent(_Event):
    """A new incumbent (``event: progress``), at most about one a second."""

    type: Literal["progress"] = "progress"
    progress: ProgressOut = Field(description="The solver's report: incumbent, bound, gap, elapsed.")


class EndEvent(_Event):
    """The last event of a job (``event: end``): its final status and result summary."""

    type: Literal["end"] = "end"
    status: JobStatus = Field(description="succeeded, failed or cancelled.")
    objective: int | None = Field(default=None, description="The final plan's objective, if any.")
    plan_status: str | None = Field(default=None, description="The final plan's status, if any.")
    error: str | None = Field(default=None, description="Why the job failed.")


class OtherEvent(_Event):
    """An event type this client does not know (a newer server): its name and data as sent."""

    type: str
    data: Any = None


JobEvent = StatusEvent | ProgressEvent | EndEvent | OtherEvent


def job_event(raw: ServerSentEvent) -> JobEvent:
    """The typed event of one server-sent event of ``/v1/jobs/{id}/events``."""
    if raw.id is None or not raw.id.isdigit():
        raise ValueError(f"event without a numeric id: {raw!r}")
    seq = int(raw.id)
    try:
        data: Any = json.loads(raw.data)
    except json.JSONDecodeError:
        return OtherEvent(id=seq, type=raw.event, data=raw.data)
    if raw.event == "status" and isinstance(data, dict):
        return StatusEvent.model_validate({**data, "id": seq})
    if raw.event == "progress" and isinstance(data, dict):
        return ProgressEvent(id=seq, progress=ProgressOut.model_validate(data))
    if raw.event == "end" and isinstance(data, dict):
        return EndEvent.model_validate({**data, "id": seq})
    return OtherEvent(id=seq, type=raw.event, data=data)
