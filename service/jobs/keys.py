"""API keys and the principal a request acts as (issue 16, docs/design.md §6.10).

A key is ``cpk_<id>_<secret>``: ``id`` is 12 hex characters, stored in the clear and used to look the key
up; ``secret`` is 32 random bytes (urlsafe base64). The database keeps only the SHA-256 of the whole key,
and a presented key is checked by comparing that digest with :func:`hmac.compare_digest`, so neither the
key nor a comparison that stops at the first differing byte is ever exposed. A key this high in entropy
needs no slow password hash: SHA-256 cannot be inverted and there is nothing to guess.

Scopes nest: ``read`` reads the jobs of its tenant, ``submit`` also submits and cancels them, ``admin``
does everything in every tenant and manages keys.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass
from enum import StrEnum

KEY_PREFIX = "cpk_"
DEFAULT_TENANT = "default"
TENANT_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
MAX_KEY_NAME = 200
"""The longest name of a key (its column's width), through the API and the CLI alike."""
_KEY = re.compile(r"^cpk_([0-9a-f]{12})_([A-Za-z0-9_-]{20,100})$")


class Scope(StrEnum):
    """What a key may do; each scope includes the ones before it."""

    READ = "read"
    SUBMIT = "submit"
    ADMIN = "admin"

    @property
    def rank(self) -> int:
        return list(Scope).index(self)

    def allows(self, needed: Scope) -> bool:
        return self.rank >= needed.rank


@dataclass(frozen=True)
class Principal:
    """Who a request acts as: the key's name and id, its tenant and scope."""

    name: str
    tenant: str
    scope: Scope
    key_id: str | None = None

    @property
    def is_admin(self) -> bool:
        return self.scope is Scope.ADMIN

    @property
    def visible_tenant(self) -> str | None:
        """The tenant whose jobs this principal sees; None for an admin, who sees every tenant's."""
        return None if self.is_admin else self.tenant


OPEN = Principal(name="(open)", tenant=DEFAULT_TENANT, scope=Scope.ADMIN)
"""The principal of every request to a service without keys or token (it runs open)."""


def token_principal() -> Principal:
    """The principal of ``CATPLAN_AUTH_TOKEN``: one admin key in the default tenant."""
    return Principal(name="CATPLAN_AUTH_TOKEN", tenant=DEFAULT_TENANT, scope=Scope.ADMIN)


def new_key() -> tuple[str, str]:
    """A fresh key: ``(key_id, key)``; the key is shown to its owner once and never stored."""
    key_id = secrets.token_hex(6)
    return key_id, f"{KEY_PREFIX}{key_id}_{secrets.token_urlsafe(32)}"


def key_hash(key: str) -> str:
    """The SHA-256 (hex) of a key, the only form the database holds."""
    return hashlib.sha256(key.encode()).hexdigest()


def parse_key(text: str) -> str | None:
    """The key id of text shaped like a key, else None."""
    match = _KEY.match(text)
    return match.group(1) if match else None


def hash_matches(key: str, stored_hash: str) -> bool:
    """Whether ``key`` hashes to ``stored_hash``, compared in constant time."""
    return hmac.compare_digest(key_hash(key).encode(), stored_hash.encode())


def secret_matches(given: str, secret: str) -> bool:
    """Whether a presented token equals a configured secret (``CATPLAN_AUTH_TOKEN``, the metrics token).

    Their SHA-256 digests are compared, in constant time: :func:`hmac.compare_digest` on the texts
    themselves returns at once when their lengths differ, which would tell a caller the secret's length.
    """
    return hash_matches(given, key_hash(secret))
