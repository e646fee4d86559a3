"""API keys and tenants (issue 16), in-process: the app with its real lifespan on a SQLite file, no worker.

Keys are created through the store (as ``catplan keys create`` does) or ``POST /v1/keys``; every request goes
through the guard, so what is checked here is what a real server does, minus the processes (the one
multi-process property, revocation seen by a second API process, is in ``test_tenants_processes.py``).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import threading
import time
import uuid
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import text

from service.http.errors import problem_type
from service.jobs import keys as key_module
from service.jobs import migrations
from service.jobs.db import make_engine
from service.jobs.keys import Scope
from service.jobs.store import NewJob, Store, TenantQuotaFull
from service.jobs.tables import utcnow
from service.runtime import cli
from service.settings import Settings
from tests.service.conftest import Database, tiny_problem
from tests.service.test_viewer import Api, running

TOKEN = "plain-token-7c1e"


@pytest.fixture
def api(tmp_path: Path) -> Iterator[Api]:
    yield from running(Settings(data_dir=tmp_path, auth_token=TOKEN))


@pytest.fixture
def engine_api(any_database: Database, tmp_path: Path) -> Iterator[Api]:
    """The app on a migrated SQLite file and on a PostgreSQL database (``any_database`` is parametrized)."""
    yield from running(Settings(data_dir=tmp_path, database_url=any_database.url, auth_token=TOKEN))


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def make_key(api: Api, tenant: str, scope: Scope = Scope.SUBMIT, **kwargs: Any) -> str:
    _, key = api.store.create_key(f"{tenant}-{scope}", tenant, scope, **kwargs)
    return key


def submit(api: Api, key: str, tag: int = 0, idempotency_key: str | None = None) -> dict[str, Any]:
    headers = bearer(key) if idempotency_key is None else {**bearer(key), "Idempotency-Key": idempotency_key}
    response = api.request("POST", "/v1/jobs", json=tiny_problem(tag), headers=headers)
    assert response.status_code in (200, 202), response.text
    body: dict[str, Any] = response.json()
    return body


def without_request_id(response: httpx.Response, job_id: str) -> dict[str, Any]:
    body: dict[str, Any] = response.json()
    body.pop("request_id", None)
    return {k: v.replace(job_id, "ID") if isinstance(v, str) else v for k, v in body.items()}


def test_an_open_service_says_so_and_lets_anyone_in(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO):
        for api in running(Settings(data_dir=tmp_path)):
            assert api.get("/v1/jobs").status_code == 200
            assert api.get("/metrics").status_code == 200
            assert api.request("POST", "/v1/jobs", json=tiny_problem()).status_code == 202
            # The first key closes the service within NO_KEYS_RECHECK_S (0.5 s).
            key = make_key(api, "a")
            time.sleep(0.6)
            assert api.get("/v1/jobs").status_code == 401
            assert api.get("/v1/jobs", headers=bearer(key)).status_code == 200
    assert "authentication: OFF" in caplog.text


def test_the_token_setting_is_one_admin_key_and_the_log_says_how_callers_authenticate(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO):
        for api in running(Settings(data_dir=tmp_path, auth_token=TOKEN)):
            a = make_key(api, "a")
            job = submit(api, a)
            assert api.get("/v1/jobs").status_code == 401
            assert api.get("/v1/jobs", headers=bearer("wrong")).status_code == 401
            listed = api.get("/v1/jobs", headers=bearer(TOKEN)).json()["items"]
            assert [j["id"] for j in listed] == [job["id"]]  # the admin token sees tenant a's job
            assert api.get("/v1/keys", headers=bearer(TOKEN)).status_code == 200
    assert "authentication: on (CATPLAN_AUTH_TOKEN (admin))" in caplog.text


def test_another_tenants_job_is_answered_exactly_like_an_unknown_id(engine_api: Api) -> None:
    api = engine_api
    a, b = make_key(api, "a"), make_key(api, "b")
    theirs = submit(api, b)["id"]
    unknown = str(uuid.uuid4())
    for method, suffix in [
        ("GET", ""),
        ("GET", "/plan"),
        ("GET", "/plan.svg"),
        ("GET", "/events"),
        ("DELETE", ""),
    ]:
        foreign = api.request(method, f"/v1/jobs/{theirs}{suffix}", headers=bearer(a))
        missing = api.request(method, f"/v1/jobs/{unknown}{suffix}", headers=bearer(a))
        assert foreign.status_code == missing.status_code == 404, (method, suffix, foreign.text)
        assert foreign.headers["content-type"] == missing.headers["content-type"]
        assert without_request_id(foreign, theirs) == without_request_id(missing, unknown)
    assert api.get(f"/v1/jobs/{theirs}", headers=bearer(b)).json()["status"] == "queued"  # still there
    own = submit(api, a)["id"]
    assert api.get(f"/v1/jobs/{own}/plan", headers=bearer(a)).status_code == 409  # own job: no plan yet


def test_listing_shows_the_callers_tenant_and_an_admin_sees_all(api: Api) -> None:
    a, b = make_key(api, "a"), make_key(api, "b")
    admin = make_key(api, "ops", Scope.ADMIN)
    mine = {submit(api, a, tag)["id"] for tag in range(2)}
    theirs = {submit(api, b, 5)["id"]}
    assert {j["id"] for j in api.get("/v1/jobs", headers=bearer(a)).json()["items"]} == mine
    assert {j["id"] for j in api.get("/v1/jobs", headers=bearer(b)).json()["items"]} == theirs
    everything = {j["id"]: j["tenant"] for j in api.get("/v1/jobs", headers=bearer(admin)).json()["items"]}
    assert everything == {job: "a" for job in mine} | {job: "b" for job in theirs}
    # The job resource names its tenant: an admin sees whose job it is, a tenant only ever its own.
    (their_job,) = theirs
    assert api.get(f"/v1/jobs/{their_job}", headers=bearer(admin)).json()["tenant"] == "b"
    assert api.get(f"/v1/jobs/{their_job}", headers=bearer(b)).json()["tenant"] == "b"
    assert {j["tenant"] for j in api.get("/v1/jobs", headers=bearer(a)).json()["items"]} == {"a"}


def test_idempotency_keys_are_per_tenant(engine_api: Api) -> None:
    api = engine_api
    a, b = make_key(api, "a"), make_key(api, "b")
    first = submit(api, a, idempotency_key="k1")["id"]
    assert submit(api, a, idempotency_key="k1")["id"] == first
    other = submit(api, b, idempotency_key="k1")["id"]
    assert other != first
    conflict = api.request(
        "POST", "/v1/jobs", json=tiny_problem(9), headers={**bearer(b), "Idempotency-Key": "k1"}
    )
    assert conflict.status_code == 422 and conflict.json()["job_id"] == other


@pytest.mark.parametrize(
    ("scope", "submit_status", "cancel_status", "keys_status"),
    [(Scope.READ, 403, 403, 403), (Scope.SUBMIT, 202, 200, 403), (Scope.ADMIN, 202, 200, 200)],
)
def test_scopes(api: Api, scope: Scope, submit_status: int, cancel_status: int, keys_status: int) -> None:
    key = make_key(api, "a", scope)
    job = submit(api, make_key(api, "a"))["id"]
    assert api.get("/v1/jobs", headers=bearer(key)).status_code == 200
    assert api.get(f"/v1/jobs/{job}", headers=bearer(key)).status_code == 200
    posted = api.request("POST", "/v1/jobs", json=tiny_problem(), headers=bearer(key))
    assert posted.status_code == submit_status
    if submit_status == 403:
        assert posted.json()["type"] == problem_type("forbidden")
    assert api.request("DELETE", f"/v1/jobs/{job}", headers=bearer(key)).status_code == cancel_status
    assert api.get("/v1/keys", headers=bearer(key)).status_code == keys_status
    assert api.get("/v1/audit", headers=bearer(key)).status_code == keys_status


def test_revoked_and_expired_keys_are_refused_at_once(engine_api: Api) -> None:
    api = engine_api
    key = make_key(api, "a")
    expired = make_key(api, "a", expires_at=utcnow() - timedelta(seconds=1))
    later = make_key(api, "a", expires_at=utcnow() + timedelta(hours=1))
    assert api.get("/v1/jobs", headers=bearer(key)).status_code == 200
    assert api.get("/v1/jobs", headers=bearer(later)).status_code == 200
    refused = api.get("/v1/jobs", headers=bearer(expired))
    assert refused.status_code == 401 and refused.headers["www-authenticate"].startswith("Bearer")
    key_id = key_module.parse_key(key)
    assert key_id is not None
    revoked = api.request("DELETE", f"/v1/keys/{key_id}", headers=bearer(TOKEN))
    assert revoked.status_code == 200 and revoked.json()["revoked_at"] is not None
    assert api.get("/v1/jobs", headers=bearer(key)).status_code == 401  # the very next request
    assert api.request("DELETE", "/v1/keys/000000000000", headers=bearer(TOKEN)).status_code == 404
    # A key with the right id and a wrong secret is refused too.
    forged = key[:-4] + ("AAAA" if not key.endswith("AAAA") else "BBBB")
    assert api.get("/v1/jobs", headers=bearer(forged)).status_code == 401


def test_keys_are_stored_hashed_and_shown_once(api: Api) -> None:
    created = api.request(
        "POST", "/v1/keys", json={"name": "ci", "tenant": "fleet-a", "scope": "submit"}, headers=bearer(TOKEN)
    )
    assert created.status_code == 201, created.text
    key = created.json()["key"]
    assert key.startswith("cpk_") and len(key) > 50
    assert submit(api, key)["status"] == "queued"  # usable at once
    listed = api.get("/v1/keys", headers=bearer(TOKEN)).json()["items"]
    assert [k["name"] for k in listed] == ["ci"] and "key" not in listed[0] and "key_hash" not in listed[0]
    with api.store.engine.connect() as connection:
        rows = connection.execute(text("SELECT * FROM api_keys")).all()
    dump = repr(rows)
    secret = key.rsplit("_", 1)[1]
    assert key not in dump and secret not in dump
    assert hashlib.sha256(key.encode()).hexdigest() in dump
    bad = api.request(
        "POST", "/v1/keys", json={"name": "x", "tenant": "no spaces", "scope": "root"}, headers=bearer(TOKEN)
    )
    assert bad.status_code == 422 and {e["path"] for e in bad.json()["errors"]} == {"tenant", "scope"}
    past = {"name": "x", "tenant": "fleet-a", "scope": "read", "expires_at": "2020-01-01T00:00:00Z"}
    expired = api.request("POST", "/v1/keys", json=past, headers=bearer(TOKEN))
    assert expired.status_code == 422, expired.text
    ((issue,),) = [expired.json()["errors"]]
    assert issue["path"] == "expires_at" and "in the past" in issue["message"]
    # The last second of the calendar at -14:00 is past it in UTC, where the key is stored: it was a 500.
    beyond = {**past, "expires_at": "9999-12-31T23:59:59-14:00"}
    overflow = api.request("POST", "/v1/keys", json=beyond, headers=bearer(TOKEN))
    assert overflow.status_code == 422, overflow.text
    ((issue,),) = [overflow.json()["errors"]]
    assert issue == {
        "path": "expires_at",
        "message": "expires_at is after 9999-12-31T23:59:59Z, the last time the store can hold",
    }
    assert len(api.get("/v1/keys", headers=bearer(TOKEN)).json()) == 1  # only the first key was created
    last = api.request(
        "POST", "/v1/keys", json={**past, "expires_at": "9999-12-31T23:59:59+14:00"}, headers=bearer(TOKEN)
    )
    assert last.status_code == 201, last.text


def test_keys_are_compared_by_digest_in_constant_time(api: Api, monkeypatch: pytest.MonkeyPatch) -> None:
    key = make_key(api, "a")
    calls: list[tuple[bytes, bytes]] = []
    real = hmac.compare_digest

    def spy(a: bytes, b: bytes) -> bool:
        calls.append((a, b))
        return real(a, b)

    # keys.py calls hmac.compare_digest through the module, so patching the hmac module is what it sees.
    monkeypatch.setattr(hmac, "compare_digest", spy)
    assert api.get("/v1/jobs", headers=bearer(key)).status_code == 200
    digest = hashlib.sha256(key.encode()).hexdigest().encode()
    assert (digest, digest) in calls  # the digests, not the keys, are compared
    calls.clear()
    unknown = "cpk_0123456789ab_" + "x" * 43
    assert api.get("/v1/jobs", headers=bearer(unknown)).status_code == 401
    # An unknown key id costs a digest comparison too (against a dummy digest), so it answers as fast.
    assert hashlib.sha256(unknown.encode()).hexdigest().encode() in [a for a, _ in calls]
    # The token setting is compared by digest as well: a guess of another length tells nothing about its.
    calls.clear()
    assert api.get("/v1/jobs", headers=bearer("short")).status_code == 401
    assert api.get("/v1/jobs", headers=bearer(TOKEN)).status_code == 200
    token_digest = hashlib.sha256(TOKEN.encode()).hexdigest().encode()
    assert (hashlib.sha256(b"short").hexdigest().encode(), token_digest) in calls
    assert (token_digest, token_digest) in calls
    assert all(len(a) == len(b) == 64 for a, b in calls)


@pytest.mark.parametrize(
    ("access", "anonymous", "submitter", "admin", "metrics_token"),
    [("admin", 401, 403, 200, 401), ("token", 401, 403, 200, 200), ("open", 200, 200, 200, 200)],
)
def test_metrics_access(
    tmp_path: Path, access: str, anonymous: int, submitter: int, admin: int, metrics_token: int
) -> None:
    settings = Settings(data_dir=tmp_path, auth_token=TOKEN, metrics_access=access, metrics_token="m3trics")
    for api in running(settings):
        key = make_key(api, "a")
        assert api.get("/metrics").status_code == anonymous
        assert api.get("/metrics", headers=bearer(key)).status_code == submitter
        assert api.get("/metrics", headers=bearer(TOKEN)).status_code == admin
        assert api.get("/metrics", headers=bearer("m3trics")).status_code == metrics_token
        assert api.get("/v1/jobs", headers=bearer("m3trics")).status_code == 401  # metrics only


def test_the_start_up_log_says_when_the_metrics_token_is_missing(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO):
        for api in running(Settings(data_dir=tmp_path, auth_token=TOKEN, metrics_access="token")):
            assert api.get("/metrics", headers=bearer("anything")).status_code == 401
            assert api.get("/metrics", headers=bearer(TOKEN)).status_code == 200
    assert "/metrics: token, but CATPLAN_METRICS_TOKEN is not set: admin keys only" in caplog.text


def test_audit_records_who_created_and_cancelled_which_job(api: Api) -> None:
    a = make_key(api, "a")
    admin = make_key(api, "ops", Scope.ADMIN)
    job = submit(api, a)["id"]
    assert api.request("DELETE", f"/v1/jobs/{job}", headers=bearer(admin)).status_code == 200
    records = api.get("/v1/audit", headers=bearer(TOKEN)).json()["items"]
    assert [
        (r["action"], r["job_id"], r["key_name"], r["key_tenant"], r["job_tenant"], r["as_admin"])
        for r in records
    ] == [
        ("job.cancelled", job, "ops-admin", "ops", "a", True),
        ("job.created", job, "a-submit", "a", "a", False),
    ]
    assert records[1]["key_id"] == key_module.parse_key(a)


def test_a_tenant_over_its_cap_gets_429_with_retry_after(tmp_path: Path) -> None:
    for api in running(Settings(data_dir=tmp_path, auth_token=TOKEN, tenant_max_jobs=2, retry_after_s=7)):
        a, b = make_key(api, "a"), make_key(api, "b")
        submit(api, a, 1)
        submit(api, a, 2)
        refused = api.request("POST", "/v1/jobs", json=tiny_problem(3), headers=bearer(a))
        assert refused.status_code == 429 and refused.headers["retry-after"] == "7"
        assert refused.json()["type"] == problem_type("tenant-quota-full")
        assert submit(api, b, 4)["status"] == "queued"  # another tenant is not held up


def test_jobs_from_before_tenants_belong_to_the_default_tenant(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'old.db'}"
    engine = make_engine(Settings(database_url=url))
    migrations.upgrade(engine, "0002")
    with engine.begin() as connection:
        connection.execute(
            text(
                "INSERT INTO jobs (id, status, request, options, time_limit_s, encoding, warnings,"
                " created_at,"
                " updated_at, attempts, cancel_requested, request_hash, event_seq, idempotency_key) VALUES"
                " ('old-job', 'queued', '{}', '{}', 1.0, 'cpsat', '[]', '2026-01-01 00:00:00',"
                " '2026-01-01 00:00:00', 0, 0, 'h', 0, 'k')"
            )
        )
    migrations.upgrade(engine)
    with engine.connect() as connection:
        assert connection.execute(text("SELECT tenant FROM jobs")).scalars().all() == ["default"]
    engine.dispose()
    for api in running(Settings(data_dir=tmp_path, database_url=url, auth_token=TOKEN)):
        a = make_key(api, "a")
        assert api.get("/v1/jobs/old-job", headers=bearer(TOKEN)).status_code == 200
        assert api.get("/v1/jobs/old-job", headers=bearer(a)).status_code == 404
        # The old key "k" is the default tenant's; tenant a may use it for its own job.
        assert submit(api, a, idempotency_key="k")["id"] != "old-job"


def test_the_keys_command(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any) -> None:
    monkeypatch.setenv("CATPLAN_DATA_DIR", str(tmp_path))
    monkeypatch.delenv("CATPLAN_DATABASE_URL", raising=False)
    monkeypatch.delenv("DATABASE_URL", raising=False)
    assert cli.main(["keys", "create", "--name", "ci", "--tenant", "fleet-a", "--expires-in-days", "1"]) == 0
    out, err = capsys.readouterr()
    key = out.strip()
    assert key.startswith("cpk_") and "shown this once" in err and "scope submit" in err
    assert cli.main(["keys", "list", "--json"]) == 0
    (listed,) = json.loads(capsys.readouterr().out)
    assert listed["name"] == "ci" and listed["state"] == "active" and listed["expires_at"] is not None
    assert key not in json.dumps(listed)
    assert cli.main(["keys", "revoke", listed["id"]]) == 0
    assert cli.main(["keys", "list"]) == 0
    assert "revoked" in capsys.readouterr().out
    assert cli.main(["keys", "revoke", "000000000000"]) == 2
    assert cli.main(["keys", "create", "--name", "x", "--tenant", "no spaces"]) == 2
    assert "must match" in capsys.readouterr().err
    for name, length in (("", 0), ("n" * 201, 201)):  # as POST /v1/keys: it made a nameless key, or cut it
        assert cli.main(["keys", "create", "--name", name, "--tenant", "fleet-a"]) == 2
        assert capsys.readouterr().err == f"error: --name must have 1 to 200 characters, not {length}\n"
    for days in ("0", "-1", "soon", "1e9", "inf"):  # 1e9 and inf ended in an internal error, exit 1
        with pytest.raises(SystemExit) as refused:
            cli.main(["keys", "create", "--name", "x", "--tenant", "fleet-a", "--expires-in-days", days])
        assert refused.value.code == 2
        assert "--expires-in-days" in capsys.readouterr().err
    assert cli.main(["keys", "list", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 1  # none of them was created


def test_workers_take_jobs_round_robin_across_tenants(any_database: Database) -> None:
    """Tenant a floods the queue with 200 jobs; b's and c's jobs, queued after, are each the next claim."""
    engine = make_engine(Settings(database_url=any_database.url))
    store = Store(engine)
    try:

        def queue(tenant: str, tag: int) -> str:
            new = NewJob(
                request="{}",
                request_hash=f"h{tag}",
                options="{}",
                time_limit_s=1,
                encoding="cpsat",
                tenant=tenant,
            )
            return store.create(new)[0].id

        flood = [queue("a", i) for i in range(200)]
        b_job, c_job = queue("b", 1000), queue("c", 1001)
        claims = []
        for n in range(6):
            claim = store.claim_next(f"w{n}", lease_s=60)
            assert claim is not None
            claims.append(claim.job_id)
        # a's oldest first (every tenant is new: oldest job first), then b and c, then a again, in order.
        assert claims == [flood[0], b_job, c_job, flood[1], flood[2], flood[3]]
        # Mid-flood, with a's jobs being worked off: b's next job, queued behind 190-odd of a's, is the
        # very next claim, and a's queue goes on in order after it.
        late_b = queue("b", 1002)
        next_claims = [store.claim_next(f"v{n}", lease_s=60) for n in range(3)]
        assert [c.job_id if c else None for c in next_claims] == [late_b, flood[4], flood[5]]
    finally:
        engine.dispose()


def test_the_tenant_cap_holds_under_concurrent_submissions(any_database: Database) -> None:
    engine = make_engine(Settings(database_url=any_database.url))
    store = Store(engine)
    results: list[str] = []

    def submit_one(tag: int) -> None:
        new = NewJob(
            request="{}", request_hash=f"h{tag}", options="{}", time_limit_s=1, encoding="cpsat", tenant="a"
        )
        try:
            store.create(new, tenant_max=3)
            results.append("created")
        except TenantQuotaFull:
            results.append("refused")

    try:
        threads = [threading.Thread(target=submit_one, args=(n,)) for n in range(12)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert sorted(results) == ["created"] * 3 + ["refused"] * 9
    finally:
        engine.dispose()
