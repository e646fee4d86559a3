"""Webhooks without processes: URL checks, signatures, backoff, and the store's deliveries on both engines."""

from __future__ import annotations

import base64
import hashlib
import hmac
from collections.abc import Iterator
from dataclasses import replace
from datetime import timedelta

import pytest

from service.jobs.db import make_engine
from service.jobs.store import AttemptResult, Store
from service.jobs.tables import utcnow
from service.jobs.webhooks import (
    WebhookRefused,
    backoff_s,
    check_callback_url,
    host_allowed,
    sign,
    signing_key,
    verify,
)
from service.settings import Settings
from tests.service.conftest import Database
from tests.service.test_store import Clock, new_job, plan

ALLOWED = ["127.0.0.1", "*.fleet.example"]


@pytest.mark.parametrize(
    ("host", "allowed"),
    [
        ("127.0.0.1", True),
        ("hooks.fleet.example", True),
        ("HOOKS.Fleet.Example.", True),
        ("fleet.example", False),
        ("evilfleet.example", False),
        ("10.0.0.1", False),
        ("localhost", False),
    ],
)
def test_host_allowed(host: str, allowed: bool) -> None:
    assert host_allowed(host, ALLOWED) is allowed


@pytest.mark.parametrize(
    ("url", "allowed", "secret", "message"),
    [
        ("http://127.0.0.1:9/hook", [], "s", "CATPLAN_WEBHOOK_ALLOWED_HOSTS is empty"),
        ("http://127.0.0.1:9/hook", ALLOWED, None, "CATPLAN_WEBHOOK_SECRET is not set"),
        ("http://10.0.0.1/hook", ALLOWED, "s", "'10.0.0.1' is not in CATPLAN_WEBHOOK_ALLOWED_HOSTS"),
        ("ftp://127.0.0.1/hook", ALLOWED, "s", "absolute http:// or https://"),
        ("/relative", ALLOWED, "s", "absolute http:// or https://"),
        ("http://u:p@127.0.0.1/hook", ALLOWED, "s", "credentials"),
        ("http://127.0.0.1:port/hook", ALLOWED, "s", "not a valid URL"),
    ],
)
def test_refused_callback_urls(url: str, allowed: list[str], secret: str | None, message: str) -> None:
    with pytest.raises(WebhookRefused, match=message.replace("(", r"\(")):
        check_callback_url(url, allowed, secret)


def test_accepted_callback_url() -> None:
    assert (
        check_callback_url("https://a.fleet.example/h?x=1", ALLOWED, "s") == "https://a.fleet.example/h?x=1"
    )


def test_signature_follows_standard_webhooks() -> None:
    """The signature of the Standard Webhooks specification's own example."""
    key = signing_key("whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw")
    assert key == base64.b64decode("MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw")
    body = b'{"test": 2432232314}'
    signature = sign(key, "msg_p5jXN8AQM9LWM0D4loKWxJek", 1614265330, body)
    assert signature == "v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE="
    assert verify(key, "msg_p5jXN8AQM9LWM0D4loKWxJek", 1614265330, body, f"v1,other {signature}")
    assert not verify(key, "msg_p5jXN8AQM9LWM0D4loKWxJek", 1614265331, body, signature)
    plain = signing_key("not-base64-secret")
    expected = hmac.new(b"not-base64-secret", b"id.1.{}", hashlib.sha256).digest()
    assert sign(plain, "id", 1, b"{}") == "v1," + base64.b64encode(expected).decode()


def test_backoff_doubles_up_to_an_hour() -> None:
    assert [backoff_s(n, 5) for n in (1, 2, 3)] == [5, 10, 20]
    assert backoff_s(40, 5) == 3600


# -- the store ----------------------------------------------------------------------------------------------


@pytest.fixture
def store(any_database: Database) -> Iterator[tuple[Store, Clock]]:
    clock = Clock()
    engine = make_engine(Settings(database_url=any_database.url))
    yield Store(engine, webhook_retry_for_s=60, clock=clock), clock
    engine.dispose()


def finished_job(store: Store, tag: str, callback: str | None = "http://127.0.0.1:9/hook") -> str:
    job, _ = store.create(replace(new_job(tag), callback_url=callback))
    claim = store.claim_next("w", 10)
    assert claim is not None and claim.job_id == job.id
    assert store.finish(job.id, "w", claim.attempt, plan(), model_cells=42) == "succeeded"
    return job.id


def result(code: int | None, error: str | None = None) -> AttemptResult:
    return AttemptResult(utcnow(), 0.01, status_code=code, error=error)


def test_a_finished_job_queues_one_delivery(store: tuple[Store, Clock]) -> None:
    s, _ = store
    plain = finished_job(s, "plain", callback=None)
    assert s.webhook(plain) == (None, [])
    job_id = finished_job(s, "hooked")
    delivery, attempts = s.webhook(job_id)
    assert delivery is not None and attempts == []
    assert delivery.status == "pending" and delivery.event == "job.succeeded"
    assert delivery.id.startswith("msg_")
    job = s.get(job_id)
    assert job.model_cells == 42 and job.final_gap == 0.0


def test_claims_are_exclusive_and_fenced(store: tuple[Store, Clock]) -> None:
    s, clock = store
    job_id = finished_job(s, "a")
    first = s.claim_webhook("s1", 30)
    assert first is not None and first.job_id == job_id and first.attempt == 1
    assert s.claim_webhook("s2", 30) is None  # leased to s1
    clock.advance(31)  # s1 died mid-attempt
    second = s.claim_webhook("s2", 30)
    assert second is not None and second.delivery_id == first.delivery_id and second.attempt == 2
    assert s.record_webhook_attempt(first, "s1", result(200), "{}", 1) is None  # s1's late record: refused
    assert s.record_webhook_attempt(second, "s2", result(200), '{"x":1}', 1) == "delivered"
    delivery, attempts = s.webhook(job_id)
    assert delivery is not None and delivery.status == "delivered" and delivery.payload == '{"x":1}'
    assert [(a.number, a.status_code) for a in attempts] == [(2, 200)]
    assert s.claim_webhook("s1", 30) is None


def test_retries_back_off_then_give_up_at_the_deadline(store: tuple[Store, Clock]) -> None:
    s, clock = store
    job_id = finished_job(s, "a")
    claim = s.claim_webhook("s", 30)
    assert claim is not None
    assert s.record_webhook_attempt(claim, "s", result(None, "ConnectError: refused"), "{}", 10) == "pending"
    assert s.claim_webhook("s", 30) is None  # not due for 10 s
    clock.advance(11)
    claim = s.claim_webhook("s", 30)
    assert claim is not None and claim.payload == "{}" and claim.attempt == 2
    assert s.record_webhook_attempt(claim, "s", result(503, "HTTP 503"), "{}", 20) == "pending"
    clock.advance(21)
    claim = s.claim_webhook("s", 30)
    assert claim is not None
    # The next pause would end past the 60 s deadline: given up.
    assert s.record_webhook_attempt(claim, "s", result(500, "HTTP 500"), "{}", 40) == "failed"
    delivery, attempts = s.webhook(job_id)
    assert delivery is not None and delivery.last_error == "HTTP 500"
    assert [(a.number, a.status_code, a.error) for a in attempts] == [
        (1, None, "ConnectError: refused"),
        (2, 503, "HTTP 503"),
        (3, 500, "HTTP 500"),
    ]
    assert s.webhook_counts() == {"pending": 0, "delivered": 0, "failed": 1}
    assert s.webhook_attempt_counts() == {"ok": 0, "http_error": 2, "error": 1}
    clock.advance(timedelta(hours=1).total_seconds())
    assert s.claim_webhook("s", 30) is None


def test_metrics_histograms_read_the_finished_jobs(store: tuple[Store, Clock]) -> None:
    s, _ = store
    finished_job(s, "a", callback=None)
    sizes = s.model_size_histogram([10, 100])
    assert sizes.cumulative == (0, 1) and sizes.count == 1 and sizes.total == 42
    gaps = s.gap_histogram([0.0, 0.1])
    assert gaps.cumulative == (1, 1) and gaps.count == 1
