"""Keys and tenants on real server processes (issue 16), on SQLite and on PostgreSQL: a key revoked through
one API process is refused by another one on the same database within a second (keys are read from the
database on every request), and another tenant's job is a 404 with the body an unknown id gets, over real
HTTP, for every job route (the event stream and a replan included) and for a job that finished with a plan."""

from __future__ import annotations

import time
import uuid

import httpx
import pytest

from tests.service.conftest import ENGINES, ServerFactory, finished, tiny_problem, wait_for

pytestmark = [pytest.mark.processes, pytest.mark.parametrize("db_kind", ENGINES, indirect=True)]

TOKEN = "proc-token-51aa"
NO_WORKERS = {"CATPLAN_READY_REQUIRES_WORKERS": "false"}


def new_key(admin: httpx.Client, tenant: str, scope: str = "submit") -> dict[str, str]:
    created = admin.post("/v1/keys", json={"name": f"{tenant}-key", "tenant": tenant, "scope": scope})
    assert created.status_code == 201, created.text
    body: dict[str, str] = created.json()
    return body


@pytest.mark.timing
def test_a_revoked_key_is_refused_by_a_second_api_process_within_a_second(
    server_factory: ServerFactory,
) -> None:
    first = server_factory(workers=0, token=TOKEN, env=NO_WORKERS)
    second = server_factory(workers=0, token=TOKEN, env=NO_WORKERS)
    with first.client() as admin_one, second.client(auth=False) as other:
        created = new_key(admin_one, "a")
        auth = {"Authorization": f"Bearer {created['key']}"}
        job = other.post("/v1/jobs", json=tiny_problem(), headers=auth)
        assert job.status_code == 202, job.text  # the second process knows the key at once
        assert other.get("/v1/jobs", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        assert admin_one.delete(f"/v1/keys/{created['id']}").status_code == 200
        revoked_at = time.monotonic()
        while other.get("/v1/jobs", headers=auth).status_code != 401:
            assert time.monotonic() - revoked_at < 1.0, "the second process still accepts the key"
            time.sleep(0.02)
        assert time.monotonic() - revoked_at < 1.0


def test_another_tenants_finished_job_is_a_404_like_an_unknown_id(server_factory: ServerFactory) -> None:
    server = server_factory(workers=1, token=TOKEN)
    with server.client() as admin:
        a = {"Authorization": f"Bearer {new_key(admin, 'a')['key']}"}
        b = {"Authorization": f"Bearer {new_key(admin, 'b')['key']}"}
    with server.client(auth=False) as client:
        posted = client.post("/v1/jobs", json=tiny_problem(3), headers=b)
        assert posted.status_code == 202, posted.text
        theirs = posted.json()["id"]
        client.headers.update(b)
        assert wait_for(client, theirs, finished)["status"] == "succeeded"
        client.headers.clear()
        unknown = str(uuid.uuid4())
        replan = {"observation": {"time": 1}}
        for method, suffix in [
            ("GET", ""),
            ("GET", "/plan"),
            ("GET", "/plan.svg"),
            ("GET", "/events"),
            ("DELETE", ""),
            ("POST", "/replan"),
        ]:
            body = replan if method == "POST" else None
            foreign = client.request(method, f"/v1/jobs/{theirs}{suffix}", headers=a, json=body)
            missing = client.request(method, f"/v1/jobs/{unknown}{suffix}", headers=a, json=body)
            assert foreign.status_code == missing.status_code == 404, (method, suffix, foreign.text)
            assert foreign.headers["content-type"] == missing.headers["content-type"]
            same = [
                {k: str(v).replace(job, "ID") for k, v in response.json().items() if k != "request_id"}
                for response, job in ((foreign, theirs), (missing, unknown))
            ]
            assert same[0] == same[1], (method, suffix)
        assert theirs not in {job["id"] for job in client.get("/v1/jobs", headers=a).json()["items"]}
        listed = client.get(f"/v1/jobs?parent={theirs}", headers=a)
        assert listed.status_code == 404 and listed.json()["type"].endswith("job-not-found")
        assert client.get(f"/v1/jobs?parent={theirs}", headers=b).json()["items"] == []  # no replan was made
        # Still there and untouched for its own tenant (the DELETE above cancelled nothing).
        own = client.get(f"/v1/jobs/{theirs}", headers=b).json()
        assert (own["status"], own["tenant"]) == ("succeeded", "b")
