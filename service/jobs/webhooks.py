"""Webhooks: which callback URLs a job may carry, how a delivery is signed and when it is retried.

Plain functions, no I/O (docs/design.md §6.7). A job may name a callback URL when it is submitted (the
``Callback-URL`` header of ``POST /v1/jobs``); :func:`check_callback_url` refuses it unless its host is on
the allow-list ``CATPLAN_WEBHOOK_ALLOWED_HOSTS`` (empty by default: a public service makes no requests to
addresses its clients choose) and a signing secret is configured. When the job reaches a terminal status,
the store queues one delivery in the same transaction; a sender (:mod:`service.runtime.webhooks`) POSTs the
job resource there, signed per the Standard Webhooks convention (https://www.standardwebhooks.com):

- ``webhook-id``: the delivery's id, the same on every attempt, so a receiver drops duplicates;
- ``webhook-timestamp``: unix seconds of this attempt;
- ``webhook-signature``: ``v1,`` + base64(HMAC-SHA256(key, f"{id}.{timestamp}.{body}")).

The key is :func:`signing_key` of ``CATPLAN_WEBHOOK_SECRET``: the bytes after ``whsec_`` base64-decoded
(the Standard Webhooks form), or else the secret's UTF-8 bytes.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
from collections.abc import Sequence
from urllib.parse import urlsplit

ALLOWED_HOSTS_SETTING = "CATPLAN_WEBHOOK_ALLOWED_HOSTS"
SECRET_SETTING = "CATPLAN_WEBHOOK_SECRET"
MAX_URL_LENGTH = 2048
MAX_BACKOFF_S = 3600.0
"""Longest pause between two attempts of one delivery."""


class WebhookRefused(Exception):
    """A callback URL the service will not call (the API answers 422 ``webhook-not-allowed``)."""


def host_allowed(host: str, allowed: Sequence[str]) -> bool:
    """Whether ``host`` matches an entry of ``allowed``: the same name, or under ``*.domain``."""
    host = host.lower().rstrip(".")
    for entry in allowed:
        pattern = entry.strip().lower().rstrip(".")
        if not pattern:
            continue
        if pattern.startswith("*."):
            if host.endswith(pattern[1:]) and len(host) > len(pattern) - 1:
                return True
        elif host == pattern:
            return True
    return False


def check_callback_url(url: str, allowed: Sequence[str], secret: str | None) -> str:
    """``url`` if the service may deliver webhooks to it, else :class:`WebhookRefused` saying why."""
    if not any(entry.strip() for entry in allowed):
        raise WebhookRefused(
            f"webhooks are disabled on this server: {ALLOWED_HOSTS_SETTING} is empty "
            "(the operator lists the hosts callbacks may go to)"
        )
    if not secret:
        raise WebhookRefused(f"webhooks are disabled on this server: {SECRET_SETTING} is not set")
    if len(url) > MAX_URL_LENGTH:
        raise WebhookRefused(f"the callback URL is longer than {MAX_URL_LENGTH} characters")
    try:
        parts = urlsplit(url)
        host = parts.hostname
        _ = parts.port  # raises ValueError for a port that is not a number
    except ValueError as exc:
        raise WebhookRefused(f"the callback URL is not a valid URL: {exc}") from exc
    if parts.scheme not in ("http", "https") or not host:
        raise WebhookRefused("the callback URL must be an absolute http:// or https:// URL")
    if parts.username or parts.password:
        raise WebhookRefused("the callback URL must not carry credentials")
    if not host_allowed(host, allowed):
        raise WebhookRefused(f"the callback host {host!r} is not in {ALLOWED_HOSTS_SETTING}")
    return url


def signing_key(secret: str) -> bytes:
    """The HMAC key of a secret: base64-decoded after ``whsec_``, else the text's UTF-8 bytes."""
    if secret.startswith("whsec_"):
        try:
            return base64.b64decode(secret[len("whsec_") :], validate=True)
        except (binascii.Error, ValueError):
            pass  # not base64 after all: use the text as it is
    return secret.encode()


def sign(key: bytes, delivery_id: str, timestamp: int, body: bytes) -> str:
    """The ``webhook-signature`` header value of one attempt."""
    message = f"{delivery_id}.{timestamp}.".encode() + body
    digest = hmac.new(key, message, hashlib.sha256).digest()
    return "v1," + base64.b64encode(digest).decode()


def verify(key: bytes, delivery_id: str, timestamp: int, body: bytes, header: str) -> bool:
    """Whether one of the space-separated signatures in ``header`` signs this message (receiver side)."""
    expected = sign(key, delivery_id, timestamp, body)
    return any(hmac.compare_digest(expected, candidate) for candidate in header.split())


def backoff_s(attempt: int, first_s: float) -> float:
    """The pause after failed attempt number ``attempt`` (1-based): ``first_s`` doubling, at most an hour."""
    return float(min(first_s * 2 ** max(0, attempt - 1), MAX_BACKOFF_S))
