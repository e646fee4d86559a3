"""Typed dependencies of the routes (docs/design.md §8.7): the settings, the store and the caller.

The app builds one :class:`Settings` and, at start-up, one :class:`Store`; routes receive them through these
aliases instead of reaching for globals, so a test can swap either with ``app.dependency_overrides``.

**Who is calling** (issue 16, docs/design.md §6.10). :func:`authenticate` turns the ``Authorization`` header
into a :class:`Principal`; :class:`service.http.middleware.GuardMiddleware` calls it before any body is read
and leaves the principal in the request's state, and the ``Reader``/``Submitter``/``Admin`` aliases give it
to a route after checking its scope (403 otherwise). An API key is read from the database on every request,
with no cache, so a revoked or expired key is refused at once by every API process. Whether the service has
keys at all (else it runs open, or on ``CATPLAN_AUTH_TOKEN`` alone) is cached by :class:`KeyGate`: once
any key exists it is remembered for good; while none does it is asked again at most every
:data:`NO_KEYS_RECHECK_S` seconds, so the first key created (by the CLI in another process) closes an open
service within half a second.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from planner.problem import decode_json, unpaired_surrogates
from service.http.draining import Draining
from service.http.errors import ApiProblem, issues_out
from service.http.metrics import HttpMetrics
from service.http.schemas import IssueOut
from service.jobs.keys import (
    OPEN,
    Principal,
    Scope,
    hash_matches,
    key_hash,
    parse_key,
    secret_matches,
    token_principal,
)
from service.jobs.store import Store
from service.jobs.tables import utcnow
from service.settings import Settings

NO_KEYS_RECHECK_S = 0.5
"""How long an API process without keys trusts that there are still none (see the module docstring)."""

_DUMMY_HASH = key_hash("cpk_000000000000_not-a-key")


class KeyGate:
    """Whether the database holds any API key: remembered once true, re-read every 0.5 s while false."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._seen = False
        self._checked_at = -1e9

    def keys_exist(self, store: Store | None) -> bool:
        if store is None:
            return False
        with self._lock:
            if self._seen or time.monotonic() - self._checked_at < NO_KEYS_RECHECK_S:
                return self._seen
        seen = store.any_keys()
        with self._lock:
            self._seen = self._seen or seen
            self._checked_at = time.monotonic()
            return self._seen


def bearer_token(authorization: str | None) -> str | None:
    """The credentials of an ``Authorization: Bearer ...`` header, if it is one."""
    scheme, _, credentials = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not credentials.strip():
        return None
    return credentials.strip()


def authenticate(
    store: Store | None, settings: Settings, gate: KeyGate, authorization: str | None
) -> Principal | None:
    """The principal of a request's ``Authorization`` header; None if it must be refused (401).

    Without a token setting and without keys the service is open: every request is :data:`OPEN`. Raises
    :class:`service.jobs.store.StoreUnavailable` when the database does not answer (503).
    """
    token = bearer_token(authorization)
    if settings.auth_token and token is not None and secret_matches(token, settings.auth_token):
        return token_principal()
    key_id = parse_key(token) if token is not None else None
    if key_id is not None and store is not None:
        row = store.key(key_id)
        matches = hash_matches(token or "", row.key_hash if row is not None else _DUMMY_HASH)
        if row is not None and matches:
            now = utcnow()
            live = row.revoked_at is None and (row.expires_at is None or row.expires_at > now)
            if live:
                return Principal(name=row.name, tenant=row.tenant, scope=Scope(row.scope), key_id=row.id)
            return None
    if not settings.auth_token and not gate.keys_exist(store):
        return OPEN
    return None


PRINCIPAL_KEY = "principal"
"""Where the guard leaves the request's :class:`Principal` in ``request.state``."""


def get_principal(request: Request) -> Principal:
    """The caller, as the guard authenticated it."""
    principal = getattr(request.state, PRINCIPAL_KEY, None)
    if not isinstance(principal, Principal):
        raise ApiProblem(401, "unauthorized", "this server requires `Authorization: Bearer <key>`")
    return principal


def require(scope: Scope) -> Callable[[Principal], Awaitable[Principal]]:
    """A dependency giving the caller if its key has ``scope`` (or a wider one), else 403."""

    async def check(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
        if not principal.scope.allows(scope):
            raise ApiProblem(
                403,
                "forbidden",
                f"this needs a key with scope `{scope}`; the key `{principal.name}` has `{principal.scope}`",
            )
        return principal

    return check


async def get_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


async def get_store(request: Request) -> Store:
    """The job store opened at start-up."""
    store: Store = request.app.state.store
    return store


async def get_http_metrics(request: Request) -> HttpMetrics:
    """This process's HTTP metrics."""
    metrics: HttpMetrics = request.app.state.http_metrics
    return metrics


async def get_draining(request: Request) -> Draining:
    """Set once the server is asked to stop (``service.runtime.server``): long requests end early."""
    draining: Draining = request.app.state.draining
    return draining


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
DrainingDep = Annotated[Draining, Depends(get_draining)]
HttpMetricsDep = Annotated[HttpMetrics, Depends(get_http_metrics)]
Reader = Annotated[Principal, Depends(require(Scope.READ))]
Submitter = Annotated[Principal, Depends(require(Scope.SUBMIT))]
Admin = Annotated[Principal, Depends(require(Scope.ADMIN))]

bearer = HTTPBearer(
    auto_error=False,
    description=(
        "An API key (`cpk_...`, created with `catplan keys create`) or the server's CATPLAN_AUTH_TOKEN; "
        "not needed by a server that has neither (it runs open). Checked before the body is read."
    ),
)


async def bearer_documented(
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> None:
    """Declares the bearer scheme in the OpenAPI document; :class:`GuardMiddleware` enforces it."""
    _ = credentials


async def require_json(request: Request) -> None:
    """Refuse a body that is not declared JSON with 415, and with 422 naming where JSON holding an unpaired
    UTF-16 surrogate (:func:`unpaired_surrogates`) or a key twice in one object (:func:`decode_json`).

    A body without a Content-Type is refused too: a browser sends one from a script of any other site without
    asking the server first (no CORS preflight), and a server that runs open (``make run``'s) would take it
    as its own admin's. Every client this project ships names its body JSON; ``curl -d`` names it
    form-encoded, which was refused already.

    Every route that reads a body depends on this, and it runs after FastAPI has decoded the JSON but before
    the body is validated, so no lone surrogate reaches a model, the planner, the store or a response: none
    of them can encode one as UTF-8, so each would answer 500. A repeated key FastAPI's decoding settles
    silently (the last one counts), so a problem would be planned without the value a client also sent.
    """
    content_type = request.headers.get("content-type")
    if content_type is None:
        raise ApiProblem(
            415,
            "unsupported-media-type",
            "send the body as `Content-Type: application/json`; this request has none",
        )
    media = content_type.split(";", 1)[0].strip().lower()
    if media != "application/json" and not (media.startswith("application/") and media.endswith("+json")):
        raise ApiProblem(
            415,
            "unsupported-media-type",
            f"send the body as `Content-Type: application/json`, not {media or 'an empty media type'!r}",
        )
    body = await request.body()
    if _may_hold_surrogates(body):
        try:
            data = await request.json()  # FastAPI's decoding, cached on the request
        except (ValueError, RecursionError):
            return  # not JSON: the route answers it as it answers any other malformed body
        _refuse(issues_out(unpaired_surrogates(data)))
    try:
        _, repeated = decode_json(body)  # a second decoding (0.4 ms for a 50-agent problem), to see repeats
    except (ValueError, RecursionError):
        return
    _refuse(issues_out(repeated))


def _refuse(issues: list[IssueOut]) -> None:
    """422 with ``issues``, if there are any."""
    if issues:
        detail = f"{len(issues)} validation error{'s' if len(issues) != 1 else ''}: " + "; ".join(
            f"{i.path}: {i.message}" for i in issues[:3]
        )
        raise ApiProblem(
            422, "validation-error", detail + ("; ..." if len(issues) > 3 else ""), errors=issues
        )


_SURROGATE_BYTES = re.compile(rb"\\u[dD][89a-fA-F]|\xed[\xa0-\xbf]")
"""What UTF-8 JSON holding a surrogate must contain: an escape of one (``\\ud800`` to ``\\udfff``, paired or
not) or the three bytes UTF-8 would give one, which is not UTF-8 but which Python's JSON decoder reads."""


def _may_hold_surrogates(body: bytes) -> bool:
    """Whether ``body`` needs :func:`unpaired_surrogates`: two substring searches over the bytes, and a
    regular expression only if one hits, so that the usual body is not walked. JSON sent as UTF-16 or UTF-32,
    which the decoder also reads, is always walked."""
    if not body:
        return False
    if json.detect_encoding(body) not in ("utf-8", "utf-8-sig"):
        return True
    return (b"\\u" in body or b"\xed" in body) and _SURROGATE_BYTES.search(body) is not None
