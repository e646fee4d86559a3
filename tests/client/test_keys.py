"""The client library and the remote CLI with API keys, against a real keyed server (issue 16).

One ``serve()`` subprocess (no worker: nothing here needs a solve) with ``CATPLAN_AUTH_TOKEN`` set; the keys
are made through ``POST /v1/keys`` with that admin token, as an operator would. The right key works (its
jobs carry its tenant); no key, a wrong one, a revoked one and one past its expiry each get 401
``unauthorized`` (``CatplanError`` with the problem+json members; exit code 2 in the CLI, docs/design.md
§7), and a ``read`` key cannot submit (403 ``forbidden``).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest

from catplan_client import AsyncClient, CatplanError, Client, JobIdError
from service.http.errors import PROBLEM_BASE, TITLES
from tests.service.conftest import Server, start_server, tiny_problem
from tests.service.test_remote_cli import env_for, run

pytestmark = pytest.mark.processes

TOKEN = "client-keys-admin-token"
EXPIRES_IN_S = 5.0


@dataclass(frozen=True)
class Keys:
    """The keys of the run: tenant a's submit and read keys, a revoked one, one that expires soon."""

    submit: str
    read: str
    revoked: str
    expiring: str
    expires_at: datetime


def create_key(admin: httpx.Client, name: str, scope: str, expires_at: datetime | None = None) -> str:
    body: dict[str, str] = {"name": name, "tenant": "a", "scope": scope}
    if expires_at is not None:
        body["expires_at"] = expires_at.isoformat()
    created = admin.post("/v1/keys", json=body)
    assert created.status_code == 201, created.text
    key: str = created.json()["key"]
    return key


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    server = start_server(tmp_path_factory.mktemp("client-keys"), workers=0, token=TOKEN)
    yield server
    server.stop()


@pytest.fixture(scope="module")
def keys(server: Server) -> Keys:
    expires_at = datetime.now(UTC) + timedelta(seconds=EXPIRES_IN_S)
    with server.client() as admin:
        revoked = admin.post("/v1/keys", json={"name": "gone", "tenant": "a", "scope": "submit"}).json()
        assert admin.delete(f"/v1/keys/{revoked['id']}").status_code == 200
        return Keys(
            submit=create_key(admin, "ci", "submit"),
            read=create_key(admin, "dashboard", "read"),
            revoked=revoked["key"],
            expiring=create_key(admin, "temp", "submit", expires_at),
            expires_at=expires_at,
        )


def refusal(server: Server, key: str | None) -> CatplanError:
    """The error ``Client.list`` raises with ``key`` (None: no Authorization header at all)."""
    with Client(server.url, token=key, timeout=30) as client, pytest.raises(CatplanError) as raised:
        client.list()
    return raised.value


def assert_problem(error: CatplanError, status: int, slug: str) -> None:
    assert (error.status, error.slug, error.type) == (status, slug, PROBLEM_BASE + slug)
    assert error.title == TITLES[slug] and error.detail
    assert error.response is not None and error.response.status_code == status
    assert error.response.headers["content-type"] == "application/problem+json"


def wait_until_expired(keys: Keys) -> None:
    left = (keys.expires_at - datetime.now(UTC)).total_seconds()
    time.sleep(max(left + 0.2, 0))


def test_the_client_with_a_key(server: Server, keys: Keys) -> None:
    with Client(server.url, token=keys.submit, timeout=30) as client:
        job = client.submit(tiny_problem(1))
        assert job.tenant == "a" and job.status == "queued"
        assert client.get(job.id).tenant == "a"
        assert job.id in {j.id for j in client.list().items}
    with Client(server.url, token=keys.read, timeout=30) as reader:
        assert reader.get(job.id).id == job.id  # a read key reads its tenant's jobs
        with pytest.raises(CatplanError) as forbidden:
            reader.submit(tiny_problem(2))
        assert_problem(forbidden.value, 403, "forbidden")
        assert "`read`" in forbidden.value.detail
        with pytest.raises(CatplanError) as not_cancelled:
            reader.cancel(job.id)
        assert_problem(not_cancelled.value, 403, "forbidden")
    with Client(server.url, token=keys.expiring, timeout=30) as temp:
        assert temp.get(job.id).id == job.id  # before its expiry


def test_the_client_is_refused_without_a_valid_key(server: Server, keys: Keys) -> None:
    wrong = keys.submit[:-4] + ("AAAA" if not keys.submit.endswith("AAAA") else "BBBB")
    for key in (None, "not-a-key", wrong, keys.revoked):
        error = refusal(server, key)
        assert_problem(error, 401, "unauthorized")
        assert error.response is not None and error.response.headers["www-authenticate"].startswith("Bearer")
    wait_until_expired(keys)
    assert_problem(refusal(server, keys.expiring), 401, "unauthorized")


def test_the_async_client_with_a_key(server: Server, keys: Keys) -> None:
    async def scenario() -> tuple[str, CatplanError]:
        async with AsyncClient(server.url, token=keys.submit, timeout=30) as client:
            job = await client.submit(tiny_problem(3))
        async with AsyncClient(server.url, token=keys.revoked, timeout=30) as revoked:
            try:
                await revoked.get(job.id)
            except CatplanError as error:
                return job.tenant, error
        raise AssertionError("the revoked key was accepted")

    tenant, error = asyncio.run(scenario())
    assert tenant == "a"
    assert_problem(error, 401, "unauthorized")


def test_the_remote_cli_with_a_key(server: Server, keys: Keys, tmp_path: Path) -> None:
    problem = tmp_path / "tiny.json"
    problem.write_text(json.dumps(tiny_problem(4)))
    submitted = run(env_for(server.url, keys.submit), "submit", problem)
    assert submitted.returncode == 0, submitted.stderr
    job_id = submitted.stdout.decode().strip()
    status = run(env_for(server.url, keys.submit), "status", job_id, "--json")
    assert status.returncode == 0 and json.loads(status.stdout)["tenant"] == "a"
    listed = run(env_for(None, None), "jobs", "--server", server.url, "--token", keys.read)
    assert listed.returncode == 0 and job_id.encode() in listed.stdout, listed.stderr

    def tenant_jobs() -> int:
        with httpx.Client(base_url=server.url, timeout=30) as reader:
            page = reader.get("/v1/jobs", headers={"Authorization": f"Bearer {keys.read}"}).json()
        return len(page["items"])

    before = tenant_jobs()
    read_only = run(env_for(server.url, keys.read), "submit", problem)
    assert read_only.returncode == 2 and b"error: 403 The key's scope does not allow this" in read_only.stderr
    assert tenant_jobs() == before  # refused before the body was read: nothing was queued
    refused_cancel = run(env_for(server.url, keys.read), "cancel", job_id)
    assert refused_cancel.returncode == 2 and b"403" in refused_cancel.stderr

    wrong = keys.submit[:-4] + ("AAAA" if not keys.submit.endswith("AAAA") else "BBBB")
    wait_until_expired(keys)
    for key in (None, wrong, keys.revoked, keys.expiring):
        refused = run(env_for(server.url, key), "jobs")
        assert refused.returncode == 2, (key, refused.stderr)
        assert b"error: 401 Authentication required" in refused.stderr and b"Traceback" not in refused.stderr


def test_a_job_id_is_one_path_segment_and_reaches_no_other_route(server: Server) -> None:
    """Put into the URL as it was, ``cancel("../keys/K")`` sent ``DELETE /v1/keys/K``: an admin client
    revoked tenant a's key, then failed parsing the key as a job. An id with a ``/`` (which the server would
    decode before routing even if escaped), or ``.``, ``..`` or nothing, is refused before any request; any
    other text is escaped as one segment, which no job has: 404 ``job-not-found``, in the sync and the async
    client alike. The key still works."""
    with server.client() as admin:
        created = admin.post("/v1/keys", json={"name": "victim", "tenant": "a", "scope": "read"}).json()
    refused = [f"../keys/{created['id']}", "x/plan", "../../healthz", "", ".", ".."]
    with Client(server.url, token=TOKEN, timeout=30) as client:
        job = client.submit(tiny_problem(4))
        for job_id in ["x?status=queued", "x#plan", "%2e%2e", "%2Fplan", "a b", job.id + "?"]:
            for call in (client.cancel, client.get, client.plan, client.plan_svg):
                with pytest.raises(CatplanError) as missing:
                    call(job_id)
                assert_problem(missing.value, 404, "job-not-found")
        for job_id in refused:
            for reader in (client.cancel, client.get, client.plan):
                with pytest.raises(JobIdError, match="not a job id"):
                    reader(job_id)
            with pytest.raises(JobIdError, match="not a job id"):
                list(client.events(job_id))  # a generator: the check runs at its first step
            with pytest.raises(JobIdError, match="not a job id"):
                client.replan(job_id, {"time": 1})
        assert client.get(job.id).id == job.id  # a real id still works

    async def cancel_async() -> None:
        async with AsyncClient(server.url, token=TOKEN, timeout=30) as client:
            await client.cancel(refused[0])

    with pytest.raises(JobIdError, match="not a job id"):
        asyncio.run(cancel_async())
    cancelled = run(env_for(server.url, TOKEN), "cancel", refused[0])  # the CLI: exit 2, one line
    assert cancelled.returncode == 2, cancelled.stderr
    assert cancelled.stderr.decode().strip() == f"error: not a job id: {refused[0]!r}"
    with Client(server.url, token=created["key"], timeout=30) as victim:
        assert isinstance(victim.list().items, list)  # not revoked: tenant a's read key still reads
    with server.client() as admin:
        listed = {key["id"]: key for key in admin.get("/v1/keys").json()["items"]}
    assert listed[created["id"]]["revoked_at"] is None, listed[created["id"]]
