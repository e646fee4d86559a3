"""The webhook sender: threads of the API process that deliver finished jobs' webhooks (docs/design.md §6.7).

Every ``catplan serve`` process runs ``CATPLAN_WEBHOOK_SENDERS`` sender threads beside uvicorn; workers never
send anything, so a slow or dead receiver cannot hold up a solve. Each thread loops: claim the delivery that
has been due longest (:meth:`Store.claim_webhook`, leased and fenced like a job's claim), render the body
(the job resource as ``GET /v1/jobs/{id}`` shows it, fixed at the first attempt and resent unchanged),
sign it (:func:`service.jobs.webhooks.sign`), POST it with ``CATPLAN_WEBHOOK_TIMEOUT_S``, and record the
attempt (:meth:`Store.record_webhook_attempt`): a 2xx answer delivers it, anything else schedules the next
attempt after :func:`service.jobs.webhooks.backoff_s` until ``CATPLAN_WEBHOOK_RETRY_FOR_S`` after the job
finished.

Pending deliveries live in the database, so a sender that stops (a restart, a crash, ``kill -9``) loses
none: the next sender of any API process claims them, an interrupted attempt once its lease expires. That
attempt may have reached the receiver already; the retry carries the same ``webhook-id`` (at least once).

Redirects are not followed and the environment's proxy settings are not used: a delivery goes only to the
host the allow-list admitted, which is checked again before every attempt.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid

import httpx

from service.http.app import api_version
from service.http.schemas import JobOut
from service.jobs.store import AttemptResult, JobNotFound, Store, StoreUnavailable, WebhookClaim
from service.jobs.tables import utcnow
from service.jobs.webhooks import WebhookRefused, backoff_s, check_callback_url, sign, signing_key
from service.settings import Settings

log = logging.getLogger(__name__)

MAX_IDLE_BACKOFF_S = 5.0
"""Longest pause of a sender thread while the database is away."""


class WebhookSender:
    """Sender threads on one store; :meth:`run_once` delivers one due webhook (for tests, no thread)."""

    def __init__(self, store: Store, settings: Settings, *, sender_id: str | None = None) -> None:
        self.store = store
        self.settings = settings
        self.id = sender_id or f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self._key = signing_key(settings.webhook_secret or "")
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._client = httpx.Client(
            timeout=settings.webhook_timeout_s,
            follow_redirects=False,
            trust_env=False,
            headers={"User-Agent": f"catplan-webhooks/{api_version()}"},
        )

    @property
    def lease_s(self) -> float:
        """A claim's lease: longer than any attempt can take."""
        return 2 * self.settings.webhook_timeout_s + 5

    def start(self) -> None:
        """Start the sender threads (daemons: a process that exits leaves its leases to expire)."""
        for index in range(self.settings.webhook_senders):
            thread = threading.Thread(
                target=self._loop, args=(f"{self.id}/{index}",), name=f"catplan-webhooks-{index}", daemon=True
            )
            thread.start()
            self._threads.append(thread)
        log.info("webhook sender %s started (%d threads)", self.id, len(self._threads))

    def stop(self, timeout: float = 2.0) -> None:
        """Stop taking deliveries; an attempt under way is left to finish or to its lease."""
        self._stop.set()
        deadline = time.monotonic() + timeout
        for thread in self._threads:
            thread.join(timeout=max(0.0, deadline - time.monotonic()))
        if not any(thread.is_alive() for thread in self._threads):
            self._client.close()

    def _loop(self, sender_id: str) -> None:
        pause = self.settings.webhook_poll_s
        failing = False
        while not self._stop.is_set():
            try:
                sent = self.run_once(sender_id)
            except StoreUnavailable as error:
                if not failing:
                    log.warning("webhook sender %s: database unavailable: %s; retrying", sender_id, error)
                failing = True
                pause = min(max(pause * 2, 0.1), MAX_IDLE_BACKOFF_S)
                self._stop.wait(pause)
                continue
            except Exception:  # the thread's outermost loop: a bug here must not end the sending
                log.exception("webhook sender %s: unexpected error", sender_id)
                sent = False
            if failing:
                log.info("webhook sender %s: database reachable again", sender_id)
                failing = False
            pause = self.settings.webhook_poll_s
            if not sent:
                self._stop.wait(pause)

    def run_once(self, sender_id: str | None = None) -> bool:
        """Claim one due delivery and attempt it; False if none was due."""
        sender_id = sender_id or self.id
        claim = self.store.claim_webhook(sender_id, self.lease_s)
        if claim is None:
            return False
        self.attempt(claim, sender_id)
        return True

    def attempt(self, claim: WebhookClaim, sender_id: str) -> str | None:
        """Send ``claim`` once and record how it went; the delivery's new status (None: refused)."""
        try:
            payload = claim.payload or self._render(claim.job_id)
        except JobNotFound:  # the job was deleted under it: nothing left to tell
            payload = "{}"
            result = AttemptResult(utcnow(), 0.0, error="the job no longer exists")
            return self.store.record_webhook_attempt(claim, sender_id, result, payload, None)
        retry_in: float | None = backoff_s(claim.attempt, self.settings.webhook_backoff_s)
        try:
            check_callback_url(claim.url, self.settings.webhook_allowed_hosts, self.settings.webhook_secret)
        except WebhookRefused as refused:
            result = AttemptResult(utcnow(), 0.0, error=f"not sent: {refused}")
            retry_in = None
        else:
            result = self._post(claim, payload.encode())
        return self.store.record_webhook_attempt(claim, sender_id, result, payload, retry_in)

    def _render(self, job_id: str) -> str:
        delivery, attempts = self.store.webhook(job_id)
        return JobOut.of(self.store.get(job_id), delivery, attempts).model_dump_json()

    def _post(self, claim: WebhookClaim, body: bytes) -> AttemptResult:
        started_at = utcnow()
        started = time.monotonic()
        timestamp = int(time.time())
        headers = {
            "Content-Type": "application/json",
            "webhook-id": claim.delivery_id,
            "webhook-timestamp": str(timestamp),
            "webhook-signature": sign(self._key, claim.delivery_id, timestamp, body),
        }
        try:
            response = self._client.post(claim.url, content=body, headers=headers)
        except httpx.HTTPError as error:
            reason = str(error) or error.__class__.__name__
            return AttemptResult(
                started_at, time.monotonic() - started, error=f"{type(error).__name__}: {reason}"
            )
        duration = time.monotonic() - started
        error_text = None if 200 <= response.status_code < 300 else f"HTTP {response.status_code}"
        return AttemptResult(started_at, duration, status_code=response.status_code, error=error_text)
