"""The one exception every non-2xx answer of the API raises, carrying its RFC 9457 problem details, and its
subclass for a 2xx answer this client cannot read."""

from __future__ import annotations

import contextlib
import json
from typing import Any

import httpx
from pydantic import ValidationError

from service.http.schemas import IssueOut

PROBLEM_BASE = "https://catplan.dev/problems/"


class CatplanError(Exception):
    """The API answered with an error status: the problem+json members, and the response itself.

    ``slug`` is the last part of ``type`` (``validation-error``, ``job-not-found``, ...), the stable name to
    branch on; ``errors`` lists the field issues of a validation error. An answer that is not problem+json
    (a proxy's HTML page) still raises this, with ``type`` ``about:blank`` and the start of the body as
    ``detail``. Network failures are not answers: they raise :class:`httpx.TransportError` as they are.
    """

    def __init__(
        self,
        status: int,
        title: str,
        detail: str,
        *,
        type: str = "about:blank",
        instance: str | None = None,
        errors: list[IssueOut] | None = None,
        job_id: str | None = None,
        request_id: str | None = None,
        body: dict[str, Any] | None = None,
        response: httpx.Response | None = None,
    ) -> None:
        self.status = status
        self.title = title
        self.detail = detail
        self.type = type
        self.instance = instance
        self.errors = errors or []
        self.job_id = job_id
        self.request_id = request_id
        self.body = body or {}
        self.response = response
        super().__init__(f"{status} {title}: {detail}")

    @property
    def slug(self) -> str:
        """The problem type without its base URI, e.g. ``validation-error``."""
        return self.type.removeprefix(PROBLEM_BASE)

    @property
    def retry_after(self) -> float | None:
        """Seconds the server asked to wait (``Retry-After`` of 429 and 503), if it did."""
        value = self.response.headers.get("retry-after") if self.response is not None else None
        try:
            return float(value) if value is not None else None
        except ValueError:
            return None

    @classmethod
    def of(cls, response: httpx.Response) -> CatplanError:
        """The error of a non-2xx response (its body must have been read)."""
        body: Any = None
        with contextlib.suppress(json.JSONDecodeError, UnicodeDecodeError):
            body = json.loads(response.content)
        if not isinstance(body, dict) or not isinstance(body.get("title"), str):
            text = response.content[:300].decode("utf-8", "replace").strip()
            return cls(
                response.status_code,
                response.reason_phrase or "HTTP error",
                text or f"HTTP {response.status_code}",
                response=response,
            )
        try:
            errors = [IssueOut.model_validate(e) for e in body.get("errors") or []]
        except ValidationError:
            errors = []
        return cls(
            status if isinstance(status := body.get("status"), int) else response.status_code,
            body["title"],
            str(body.get("detail", "")),
            type=str(body.get("type", "about:blank")),
            instance=body.get("instance"),
            errors=errors,
            job_id=body.get("job_id"),
            request_id=body.get("request_id"),
            body=body,
            response=response,
        )


class ResponseError(CatplanError):
    """A 2xx answer this client cannot read: not JSON, or JSON not of the shape it asked for (a proxy's page
    answered 200, a server of another version). A :class:`CatplanError`, so one ``except`` covers every answer
    that is not the result; ``status`` is the answer's, ``detail`` says what did not parse and where, and
    ``response`` is the answer (None for an event of the stream, which is read piece by piece).

    Before, pydantic's ``ValidationError`` escaped from the client's internals with no word of the request.
    """

    @classmethod
    def unreadable(
        cls, what: str, error: ValueError, response: httpx.Response | None = None, *, where: str = ""
    ) -> ResponseError:
        """The error of an answer that is not a ``what`` (``where``: the request, when there is no
        response); ``error`` the parser's (a pydantic ``ValidationError``'s first issue is named)."""
        if response is not None:
            with contextlib.suppress(RuntimeError):  # a response built by hand has no request
                where = f"{response.request.method} {response.request.url.path}"
            kind = response.headers.get("content-type", "no Content-Type")
            where = f"{where} answered {response.status_code} ({kind})".strip()
        reason = str(error)
        if isinstance(error, ValidationError) and (issues := error.errors()):
            place = ".".join(str(part) for part in issues[0]["loc"]) or "(root)"
            more = f" (and {len(issues) - 1} more)" if len(issues) > 1 else ""
            reason = f"{place}: {issues[0]['msg']}{more}"
        return cls(
            response.status_code if response is not None else 200,
            "Unreadable answer",
            f"{where}: not a {what}: {reason}",
            response=response,
        )


def check(response: httpx.Response) -> httpx.Response:
    """``response`` if it is a 2xx, else :class:`CatplanError` (the body must have been read)."""
    if response.is_success:
        return response
    raise CatplanError.of(response)


class RequestError(ValueError):
    """An argument no request can carry, refused by the client before it sends anything (an idempotency key
    that is no header value, a job id that is no path segment)."""


class JobIdError(RequestError):
    """A text that cannot be a job id (empty, ``.``, ``..`` or holding a ``/``), refused before any request:
    put into the URL it would name another resource (see ``catplan_client.client._job_path``)."""
