"""``Client`` and ``AsyncClient``: the catplan API (docs/design.md §6.1) from Python, on httpx.

Each public method builds one :class:`_Call` (method, path, parameters and how to read the answer), which
the blocking and the asyncio client run the same way, so the two cannot drift apart; only the event
stream's reconnection loop is written twice (a generator and an async generator), around one shared
:class:`_Follow` that keeps its state.
"""

from __future__ import annotations

import asyncio
import builtins
import dataclasses
import time
import urllib.parse
from collections.abc import AsyncIterator, Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Generic, TypeVar

import httpx
from pydantic import BaseModel, ValidationError

from catplan_client.errors import CatplanError, JobIdError, RequestError, ResponseError, check
from catplan_client.sse import EndEvent, JobEvent, SSEDecoder, job_event
from planner.plan import Plan
from planner.problem import OptionsSpec, ProblemSpec
from planner.replan import Observation
from service.http.schemas import EvaluationOut, JobOut, JobPage, ValidationResult
from service.jobs.status import JobStatus

DEFAULT_SERVER = "http://127.0.0.1:8000"
DEFAULT_TIMEOUT_S = 30.0
RETRYABLE_STATUSES = frozenset({502, 503, 504})
"""Answers after which the event stream reconnects (a proxy or the database briefly away)."""
MAX_RECONNECT_DELAY_S = 30.0

Problem = ProblemSpec | Mapping[str, Any]
"""A problem as a :class:`ProblemSpec` or as the JSON object of docs/design.md §2 (sent as it is, so the
server reports every error with its field path)."""
Trajectories = Mapping[str, Sequence[str]] | Plan
Observed = Observation | Mapping[str, Any]
"""What was observed for a replan (docs/design.md §6.11), as an :class:`Observation` or its JSON object."""

T = TypeVar("T")

try:
    _VERSION = version("catplan")
except PackageNotFoundError:  # pragma: no cover - running from a source tree that was never installed
    _VERSION = "0"
USER_AGENT = f"catplan-client/{_VERSION}"


def _body(problem: Problem | Observed | OptionsSpec) -> Any:
    if isinstance(problem, BaseModel):
        return problem.model_dump(mode="json", exclude_unset=True)
    return dict(problem)


def _submission(idempotency_key: str | None, wait: float | None) -> dict[str, Any]:
    """The headers, parameters and longer read of a call that creates a job.

    An idempotency key is a header: printable ASCII, 1 to 255 characters, as the server takes it. Anything
    else raises :class:`RequestError` here (httpx raised ``UnicodeEncodeError`` for ``"clé"``, and the
    server refuses an empty key).
    """
    if idempotency_key is not None and not (
        0 < len(idempotency_key) <= 255 and idempotency_key.isascii() and idempotency_key.isprintable()
    ):
        shown = repr(idempotency_key)
        raise RequestError(f"an idempotency key is 1 to 255 printable ASCII characters, not {shown}")
    headers = {"Idempotency-Key": idempotency_key} if idempotency_key is not None else {}
    return {"params": {"wait": wait} if wait else None, "headers": headers, "extra_read_s": wait or 0.0}


def _job_path(job_id: str, rest: str = "") -> str:
    """``/v1/jobs/{job_id}`` plus ``rest``, the id escaped as one path segment.

    Put into the path as it was, an id holding ``/`` or ``..`` reached other routes: ``cancel("../keys/K")``
    sent ``DELETE /v1/keys/K`` and revoked that key. Escaping alone is not enough for ``/``: the server
    decodes ``%2F`` before routing (``get("J/plan")`` would read J's plan as a job), so an id with a ``/`` is
    refused here, as are the empty id (the job list) and ``.`` and ``..`` (dot segments, which URLs drop).
    No job id holds any of them; every other text is one segment, and an id no job has answers 404.
    """
    if not isinstance(job_id, str) or job_id in ("", ".", "..") or "/" in job_id:
        raise JobIdError(f"not a job id: {job_id!r}")
    return f"/v1/jobs/{urllib.parse.quote(job_id, safe='')}{rest}"


def _parse_json(model: type[BaseModel]) -> Callable[[httpx.Response], Any]:
    """Read a 2xx answer as ``model``; :class:`ResponseError` if it is not one."""

    def parse(response: httpx.Response) -> Any:
        try:
            return model.model_validate_json(response.content)
        except ValidationError as error:
            raise ResponseError.unreadable(model.__name__, error, response) from None

    return parse


@dataclass(frozen=True)
class _Call(Generic[T]):
    """One request and how to read its 2xx answer."""

    method: str
    path: str
    parse: Callable[[httpx.Response], T]
    params: Any = None
    json: Any = None
    headers: Mapping[str, str] = field(default_factory=dict)
    extra_read_s: float = 0.0
    within_s: float | None = None
    """At most this many seconds for the whole request (``wait_for``'s time left)."""


class _Calls:
    """The API's operations as :class:`_Call` values (both clients run these)."""

    @staticmethod
    def submit(problem: Problem, idempotency_key: str | None, wait: float | None) -> _Call[JobOut]:
        kwargs = _submission(idempotency_key, wait)
        return _Call("POST", "/v1/jobs", _parse_json(JobOut), json=_body(problem), **kwargs)

    @staticmethod
    def replan(
        job_id: str,
        observation: Observed,
        options: OptionsSpec | Mapping[str, Any] | None,
        idempotency_key: str | None,
        wait: float | None,
    ) -> _Call[JobOut]:
        body: dict[str, Any] = {"observation": _body(observation)}
        if options is not None:
            body["options"] = _body(options)
        kwargs = _submission(idempotency_key, wait)
        return _Call("POST", _job_path(job_id, "/replan"), _parse_json(JobOut), json=body, **kwargs)

    @staticmethod
    def get(job_id: str) -> _Call[JobOut]:
        return _Call("GET", _job_path(job_id), _parse_json(JobOut))

    @staticmethod
    def list(
        status: Sequence[str] | str | None, limit: int | None, cursor: str | None, parent: str | None = None
    ) -> _Call[JobPage]:
        params: dict[str, Any] = {}
        if status:
            params["status"] = [status] if isinstance(status, str) else builtins.list(status)
        if parent is not None:
            params["parent"] = parent
        if limit is not None:
            params["limit"] = limit
        if cursor is not None:
            params["cursor"] = cursor
        return _Call("GET", "/v1/jobs", _parse_json(JobPage), params=params)

    @staticmethod
    def plan(job_id: str) -> _Call[Plan]:
        return _Call("GET", _job_path(job_id, "/plan"), _parse_json(Plan))

    @staticmethod
    def plan_raw(job_id: str) -> _Call[bytes]:
        return _Call("GET", _job_path(job_id, "/plan"), lambda response: response.content)

    @staticmethod
    def plan_svg(job_id: str) -> _Call[str]:
        return _Call("GET", _job_path(job_id, "/plan.svg"), lambda response: response.text)

    @staticmethod
    def cancel(job_id: str) -> _Call[JobOut]:
        return _Call("DELETE", _job_path(job_id), _parse_json(JobOut))

    @staticmethod
    def validate(problem: Problem) -> _Call[ValidationResult]:
        return _Call("POST", "/v1/validate", _parse_json(ValidationResult), json=_body(problem))

    @staticmethod
    def evaluate(problem: Problem, trajectories: Trajectories) -> _Call[EvaluationOut]:
        if isinstance(trajectories, Plan):
            paths = {agent.id: builtins.list(agent.trajectory) for agent in trajectories.agents}
        else:
            paths = {agent: builtins.list(nodes) for agent, nodes in trajectories.items()}
        body = {"problem": _body(problem), "trajectories": paths}
        return _Call("POST", "/v1/evaluate", _parse_json(EvaluationOut), json=body)


def _timeout(timeout: float | httpx.Timeout | None) -> httpx.Timeout:
    return timeout if isinstance(timeout, httpx.Timeout) else httpx.Timeout(timeout)


def _longer(timeout: httpx.Timeout, extra_read_s: float) -> httpx.Timeout:
    read = None if timeout.read is None else timeout.read + extra_read_s
    return httpx.Timeout(connect=timeout.connect, read=read, write=timeout.write, pool=timeout.pool)


def _within(timeout: httpx.Timeout, seconds: float) -> httpx.Timeout:
    """``timeout`` with no phase longer than ``seconds``."""

    def cap(value: float | None) -> float:
        return seconds if value is None else min(value, seconds)

    return httpx.Timeout(
        connect=cap(timeout.connect), read=cap(timeout.read), write=cap(timeout.write), pool=cap(timeout.pool)
    )


def _polled(job_id: str, deadline: float | None, first: bool) -> _Call[JobOut] | None:
    """``wait_for``'s next ``GET /v1/jobs/{id}``, bounded by the time left; None once none is left. The
    ``first`` is always made: with no time left (a timeout of 0) bounded by the client's own timeout, so
    that ``wait_for(job, timeout=0)`` looks once (it said a job finished long before "is not finished")."""
    call = _Calls.get(job_id)
    if deadline is None:
        return call
    left = deadline - time.monotonic()
    if left > 0:
        return dataclasses.replace(call, within_s=left)
    return call if first else None


def _headers(token: str | None, headers: Mapping[str, str] | None) -> dict[str, str]:
    out = {"User-Agent": USER_AGENT, "Accept": "application/json, application/problem+json"}
    if token:
        out["Authorization"] = f"Bearer {token}"
    out.update(headers or {})
    return out


def _terminal(job: JobOut) -> bool:
    return JobStatus(job.status).terminal


@dataclass
class _Follow:
    """The state of one ``events()`` call across reconnections: where to resume, how long to wait."""

    job_id: str
    last_event_id: int | None
    reconnect_delay: float | None
    max_reconnects: int
    failures: int = 0
    retry_ms: int | None = None
    done: bool = False
    connected: bool = False
    """A connection was answered once: later failures are a dropped stream, worth reconnecting."""
    decoder: SSEDecoder = field(default_factory=SSEDecoder)

    @property
    def path(self) -> str:
        return _job_path(self.job_id, "/events")

    def connect(self) -> dict[str, str]:
        """The headers of the next connection; a fresh decoder (a partial event is not carried over)."""
        self.decoder = SSEDecoder(retry=self.retry_ms)
        headers = {"Accept": "text/event-stream", "Cache-Control": "no-cache"}
        if self.last_event_id is not None:
            headers["Last-Event-ID"] = str(self.last_event_id)
        return headers

    def feed(self, text: str) -> builtins.list[JobEvent]:
        try:
            events = [job_event(raw) for raw in self.decoder.feed(text)]
        except ValueError as error:  # pydantic's ValidationError among them; an event with no numeric id
            raise ResponseError.unreadable("job event", error, where=f"GET {self.path}") from None
        self.retry_ms = self.decoder.retry
        if events:
            self.failures = 0
            self.last_event_id = events[-1].id
        for i, event in enumerate(events):
            if isinstance(event, EndEvent):
                self.done = True
                return events[: i + 1]
        return events

    def failed(self, error: Exception) -> float:
        """Count a failed or dropped connection; the delay before the next one, or raise ``error``.

        A server never reached (the first connection refused, a wrong URL) raises at once, as every other
        call does: retried like a dropped stream it took 181 s of silence to raise.
        """
        self.failures += 1
        if self.failures > self.max_reconnects or (
            not self.connected and isinstance(error, httpx.ConnectError)
        ):
            raise error
        if self.reconnect_delay is not None:
            base = self.reconnect_delay
        else:
            base = self.retry_ms / 1000 if self.retry_ms is not None else 1.0
        return float(min(base * 2 ** (self.failures - 1), MAX_RECONNECT_DELAY_S))


class _Dropped(Exception):
    """The stream ended before its ``end`` event while the job is still going."""


class _Base:
    def __init__(self, base_url: str, token: str | None, timeout: float | httpx.Timeout | None) -> None:
        self.base_url = _base_url(base_url)
        self.timeout = _timeout(timeout)
        self._token = token

    def _request_kwargs(self, call: _Call[Any]) -> dict[str, Any]:
        kwargs: dict[str, Any] = {"params": call.params, "headers": dict(call.headers)}
        if call.json is not None:
            kwargs["json"] = call.json
        if call.extra_read_s:
            kwargs["timeout"] = _longer(self.timeout, call.extra_read_s)
        if call.within_s is not None:
            kwargs["timeout"] = _within(kwargs.get("timeout", self.timeout), call.within_s)
        return kwargs


def _base_url(text: str) -> str:
    """The server's URL without its trailing slash, or :class:`RequestError` for one no request can go to:
    httpx refused ``notaurl`` or ``ftp://x`` only at the first request, as a transport error (a server
    unreachable), and ``http://`` looked the server's name up."""
    try:
        url = httpx.URL(text)
    except (httpx.InvalidURL, TypeError) as error:
        raise RequestError(f"the server URL {text!r} is not a URL: {error}") from None
    if url.scheme not in ("http", "https") or not url.host:
        raise RequestError(f"the server URL {text!r} must be http://HOST[:PORT] or https://HOST[:PORT]")
    return text.rstrip("/")


class Client(_Base):
    """The catplan API, blocking. Use as a context manager (or call :meth:`close`).

    ``base_url`` is the server (``http://127.0.0.1:8000``); ``token`` the bearer token the server requires
    (``CATPLAN_AUTH_TOKEN`` there); ``timeout`` seconds for connecting and for each read (an
    :class:`httpx.Timeout` for finer control); ``transport`` replaces httpx's (tests, proxies). Every
    non-2xx answer raises :class:`CatplanError`, a 2xx answer that is not the result :class:`ResponseError`
    (a subclass); a failed connection raises :class:`httpx.TransportError`.
    """

    def __init__(
        self,
        base_url: str = DEFAULT_SERVER,
        *,
        token: str | None = None,
        timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT_S,
        headers: Mapping[str, str] | None = None,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        super().__init__(base_url, token, timeout)
        self._http = httpx.Client(
            base_url=self.base_url,
            headers=_headers(token, headers),
            timeout=self.timeout,
            transport=transport,
        )

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _run(self, call: _Call[T]) -> T:
        response = self._http.request(call.method, call.path, **self._request_kwargs(call))
        return call.parse(check(response))

    def submit(
        self, problem: Problem, *, idempotency_key: str | None = None, wait: float | None = None
    ) -> JobOut:
        """Submit a problem; the queued job (``POST /v1/jobs``).

        ``idempotency_key``: the same key and body give the same job again, so a submission may be retried
        safely. ``wait``: block up to this many seconds (the server caps it, 60 s by default) and return the
        job finished if it finished by then; :meth:`wait_for` waits longer.
        """
        return self._run(_Calls.submit(problem, idempotency_key, wait))

    def replan(
        self,
        job_id: str,
        observation: Observed,
        *,
        options: OptionsSpec | Mapping[str, Any] | None = None,
        idempotency_key: str | None = None,
        wait: float | None = None,
    ) -> JobOut:
        """Replan a job from what was observed; the new job, whose ``parent`` is ``job_id``
        (``POST /v1/jobs/{id}/replan``, docs/design.md §6.11).

        ``observation``: ``time`` and what happened up to it (``history`` or ``positions``, ``departed``,
        ``joined``, ``tasks``). ``options`` change the parent's solve options: each one given replaces
        the parent's, the others stay (the time limit too, unless given). ``idempotency_key`` and ``wait``
        as for :meth:`submit`. :class:`CatplanError` 409 while the job has no plan, 422 (with field paths)
        for an observation that does not fit it.
        """
        return self._run(_Calls.replan(job_id, observation, options, idempotency_key, wait))

    def replans(self, job_id: str, *, limit: int | None = None, cursor: str | None = None) -> JobPage:
        """One page of the jobs replanned from ``job_id``, newest first (``GET /v1/jobs?parent=ID``)."""
        return self._run(_Calls.list(None, limit, cursor, parent=job_id))

    def get(self, job_id: str) -> JobOut:
        """The job: status, progress, timestamps, attempts, error."""
        return self._run(_Calls.get(job_id))

    def list(
        self,
        status: Sequence[str] | str | None = None,
        *,
        limit: int | None = None,
        cursor: str | None = None,
    ) -> JobPage:
        """One page of jobs, newest first (pass ``page.next_cursor`` as ``cursor`` for the next)."""
        return self._run(_Calls.list(status, limit, cursor))

    def iter_jobs(
        self, status: Sequence[str] | str | None = None, *, page_size: int = 50
    ) -> Iterator[JobOut]:
        """Every job, newest first, following the cursors page by page."""
        cursor: str | None = None
        while True:
            page = self.list(status, limit=page_size, cursor=cursor)
            yield from page.items
            if page.next_cursor is None:
                return
            cursor = page.next_cursor

    def plan(self, job_id: str) -> Plan:
        """The job's plan (docs/design.md §5); :class:`CatplanError` 409 while it has none."""
        return self._run(_Calls.plan(job_id))

    def plan_raw(self, job_id: str) -> bytes:
        """The job's plan JSON exactly as the server sends it."""
        return self._run(_Calls.plan_raw(job_id))

    def plan_svg(self, job_id: str) -> str:
        """The job's plan drawn as an SVG document."""
        return self._run(_Calls.plan_svg(job_id))

    def cancel(self, job_id: str) -> JobOut:
        """Cancel: a queued job at once, a running one within 2 s (keeping its best plan)."""
        return self._run(_Calls.cancel(job_id))

    def validate(self, problem: Problem) -> ValidationResult:
        """Check a problem without solving it: every error and warning."""
        return self._run(_Calls.validate(problem))

    def evaluate(self, problem: Problem, trajectories: Trajectories) -> EvaluationOut:
        """Score trajectories (agent id -> nodes, or a :class:`Plan`) with the reference semantics."""
        return self._run(_Calls.evaluate(problem, trajectories))

    def wait_for(self, job_id: str, timeout: float | None = None, *, poll_s: float = 1.0) -> JobOut:
        """Poll the job until it is finished; :class:`TimeoutError` after ``timeout`` seconds, a request
        in progress included (a server slow to answer held it past its timeout). The job is looked at
        once whatever the timeout: ``timeout=0`` returns a finished job, and raises for any other."""
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.05
        first = True
        while True:
            call, first = _polled(job_id, deadline, first), False
            if call is None:
                raise TimeoutError(f"job {job_id} is not finished after {timeout} s")
            try:
                job = self._run(call)
            except httpx.TimeoutException as slow:
                if deadline is None or time.monotonic() < deadline:
                    raise
                raise TimeoutError(f"job {job_id}: no answer from the server within {timeout} s") from slow
            if _terminal(job):
                return job
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"job {job_id} is still {job.status} after {timeout} s")
                delay = min(delay, left)
            time.sleep(delay)
            delay = min(delay * 2, poll_s)

    def events(
        self,
        job_id: str,
        last_event_id: int | None = None,
        *,
        reconnect_delay: float | None = None,
        max_reconnects: int = 10,
    ) -> Iterator[JobEvent]:
        """The job's events (``GET /v1/jobs/{id}/events``), typed, until its final ``end`` event.

        ``last_event_id`` resumes after that event. A dropped connection (or a 502/503/504) is reopened
        with ``Last-Event-ID`` after the server's ``retry`` delay (or ``reconnect_delay`` seconds), doubling
        on each failure in a row up to 30 s; after ``max_reconnects`` failures in a row the last error is
        raised. Other error answers (404) raise :class:`CatplanError` at once, and a server never reached
        (the first connection refused) :class:`httpx.ConnectError`.
        """
        follow = _Follow(job_id, last_event_id, reconnect_delay, max_reconnects)
        while True:
            try:
                with self._http.stream("GET", follow.path, headers=follow.connect()) as response:
                    if response.status_code in RETRYABLE_STATUSES:
                        response.read()
                        raise CatplanError.of(response)
                    if not response.is_success:
                        response.read()
                        check(response)
                    follow.connected = True
                    for chunk in response.iter_text():
                        yield from follow.feed(chunk)
                        if follow.done:
                            return
                if _terminal(self.get(job_id)):
                    return  # resumed after the end: nothing more will come
                raise _Dropped(f"the event stream of job {job_id} ended early")
            except (httpx.TransportError, _Dropped) as error:
                delay = follow.failed(error)
            except CatplanError as error:
                if error.status not in RETRYABLE_STATUSES:
                    raise
                delay = follow.failed(error)
            time.sleep(delay)


class AsyncClient(_Base):
    """The catplan API for asyncio: the same methods as :class:`Client`, to be awaited (``events`` is an
    async iterator). Use as an async context manager (or await :meth:`aclose`)."""

    def __init__(
        self,
        base_url: str = DEFAULT_SERVER,
        *,
        token: str | None = None,
        timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT_S,
        headers: Mapping[str, str] | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        super().__init__(base_url, token, timeout)
        self._http = httpx.AsyncClient(
            base_url=self.base_url,
            headers=_headers(token, headers),
            timeout=self.timeout,
            transport=transport,
        )

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _run(self, call: _Call[T]) -> T:
        response = await self._http.request(call.method, call.path, **self._request_kwargs(call))
        return call.parse(check(response))

    async def submit(
        self, problem: Problem, *, idempotency_key: str | None = None, wait: float | None = None
    ) -> JobOut:
        """See :meth:`Client.submit`."""
        return await self._run(_Calls.submit(problem, idempotency_key, wait))

    async def replan(
        self,
        job_id: str,
        observation: Observed,
        *,
        options: OptionsSpec | Mapping[str, Any] | None = None,
        idempotency_key: str | None = None,
        wait: float | None = None,
    ) -> JobOut:
        """See :meth:`Client.replan`."""
        return await self._run(_Calls.replan(job_id, observation, options, idempotency_key, wait))

    async def replans(self, job_id: str, *, limit: int | None = None, cursor: str | None = None) -> JobPage:
        """See :meth:`Client.replans`."""
        return await self._run(_Calls.list(None, limit, cursor, parent=job_id))

    async def get(self, job_id: str) -> JobOut:
        """See :meth:`Client.get`."""
        return await self._run(_Calls.get(job_id))

    async def list(
        self,
        status: Sequence[str] | str | None = None,
        *,
        limit: int | None = None,
        cursor: str | None = None,
    ) -> JobPage:
        """See :meth:`Client.list`."""
        return await self._run(_Calls.list(status, limit, cursor))

    async def iter_jobs(
        self, status: Sequence[str] | str | None = None, *, page_size: int = 50
    ) -> AsyncIterator[JobOut]:
        """See :meth:`Client.iter_jobs`."""
        cursor: str | None = None
        while True:
            page = await self.list(status, limit=page_size, cursor=cursor)
            for job in page.items:
                yield job
            if page.next_cursor is None:
                return
            cursor = page.next_cursor

    async def plan(self, job_id: str) -> Plan:
        """See :meth:`Client.plan`."""
        return await self._run(_Calls.plan(job_id))

    async def plan_raw(self, job_id: str) -> bytes:
        """See :meth:`Client.plan_raw`."""
        return await self._run(_Calls.plan_raw(job_id))

    async def plan_svg(self, job_id: str) -> str:
        """See :meth:`Client.plan_svg`."""
        return await self._run(_Calls.plan_svg(job_id))

    async def cancel(self, job_id: str) -> JobOut:
        """See :meth:`Client.cancel`."""
        return await self._run(_Calls.cancel(job_id))

    async def validate(self, problem: Problem) -> ValidationResult:
        """See :meth:`Client.validate`."""
        return await self._run(_Calls.validate(problem))

    async def evaluate(self, problem: Problem, trajectories: Trajectories) -> EvaluationOut:
        """See :meth:`Client.evaluate`."""
        return await self._run(_Calls.evaluate(problem, trajectories))

    async def wait_for(self, job_id: str, timeout: float | None = None, *, poll_s: float = 1.0) -> JobOut:
        """See :meth:`Client.wait_for`."""
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.05
        first = True
        while True:
            call, first = _polled(job_id, deadline, first), False
            if call is None:
                raise TimeoutError(f"job {job_id} is not finished after {timeout} s")
            try:
                job = await self._run(call)
            except httpx.TimeoutException as slow:
                if deadline is None or time.monotonic() < deadline:
                    raise
                raise TimeoutError(f"job {job_id}: no answer from the server within {timeout} s") from slow
            if _terminal(job):
                return job
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"job {job_id} is still {job.status} after {timeout} s")
                delay = min(delay, left)
            await asyncio.sleep(delay)
            delay = min(delay * 2, poll_s)

    async def events(
        self,
        job_id: str,
        last_event_id: int | None = None,
        *,
        reconnect_delay: float | None = None,
        max_reconnects: int = 10,
    ) -> AsyncIterator[JobEvent]:
        """See :meth:`Client.events`."""
        follow = _Follow(job_id, last_event_id, reconnect_delay, max_reconnects)
        while True:
            try:
                async with self._http.stream("GET", follow.path, headers=follow.connect()) as response:
                    if response.status_code in RETRYABLE_STATUSES:
                        await response.aread()
                        raise CatplanError.of(response)
                    if not response.is_success:
                        await response.aread()
                        check(response)
                    follow.connected = True
                    async for chunk in response.aiter_text():
                        for event in follow.feed(chunk):
                            yield event
                        if follow.done:
                            return
                if _terminal(await self.get(job_id)):
                    return
                raise _Dropped(f"the event stream of job {job_id} ended early")
            except (httpx.TransportError, _Dropped) as error:
                delay = follow.failed(error)
            except CatplanError as error:
                if error.status not in RETRYABLE_STATUSES:
                    raise
                delay = follow.failed(error)
            await asyncio.sleep(delay)
