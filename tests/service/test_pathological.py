"""Pathological requests against a live server (issue 7 item 4): each is refused quickly with a 4xx problem.

A 10,000 x 10,000 grid, a horizon of a million, 10,000 agents and formulas nested 10,000 deep (as text and as
a JSON tree) are refused with 422 by the planner's size limits before anything is built; a 100 MB body is
refused with 413 by :class:`service.http.middleware.GuardMiddleware` long before it has all arrived, both
with a declared ``Content-Length`` and streamed in chunks; a body of another media type gets 415, one that is
not JSON 400. Then the same attacks run from several threads at once while another thread polls ``/healthz``,
whose latency must stay low (the API answers liveness while it refuses garbage).

Python's JSON decoder recurses, so a JSON document nested 10,000 deep cannot even be decoded: the server must
still answer 422 (see :func:`service.http.errors.too_deep_response`), never 500.

The timings are printed (run with ``-s``); the bounds asserted are generous because the two cores are shared.
"""

from __future__ import annotations

import json
import statistics
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import httpx
import pytest

from service.http.errors import PROBLEM_MEDIA_TYPE, problem_type
from tests.service.conftest import Server, start_server, tiny_problem

BODY_LIMIT = 1_048_576  # the server's default max_body_bytes
HUNDRED_MB = 100 * 1024 * 1024
CHUNK = 64 * 1024
REFUSAL_BOUND_S = 2.0
JSON = {"content-type": "application/json"}
HEALTH_P99_BOUND_S = 1.0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    # No workers: nothing pathological is ever queued, and the two cores stay with the API and the attackers.
    server = start_server(tmp_path_factory.mktemp("pathological"), workers=0)
    yield server
    server.stop()


# -- the attacks ---------------------------------------------------------------------------------------------


def problem_with(**changes: Any) -> dict[str, Any]:
    problem = tiny_problem()
    for key, value in changes.items():
        if key == "grid":
            problem["environment"]["grid"] = value
        elif key == "task":
            problem["agents"][0]["task"] = value
        elif key == "agents":
            problem["agents"] = value
    return problem


def deep_json_task(depth: int) -> str:
    """A JSON tree ``not(not(...(<Goal>)))`` nested ``depth`` deep, as text (``json.dumps`` would recurse)."""
    return '{"op": "not", "arg": ' * depth + '{"op": "cat", "label": "Goal"}' + "}" * depth


def with_raw_task(task_json: str) -> bytes:
    """A problem whose first task is the given JSON text, spliced in without decoding it."""
    marker = "__TASK__"
    return json.dumps(problem_with(task=marker)).replace(f'"{marker}"', task_json).encode()


@dataclass(frozen=True)
class Attack:
    """One pathological request and the refusal it must get: status, problem type, and the issue it names."""

    name: str
    body: bytes
    status: int
    slug: str
    path: str | None = None  # part of an issue's field path
    message: str = ""  # part of that issue's message (or of the detail): which guard refused it
    content_type: str = "application/json"


def attacks() -> list[Attack]:
    agent = {"capabilities": [], "start": "0,0", "task": "F[0,2] <Goal>"}
    many = [{"id": f"a{i}", **agent} for i in range(10_000)]

    def refused(name: str, problem: dict[str, Any] | bytes, path: str, message: str) -> Attack:
        body = problem if isinstance(problem, bytes) else json.dumps(problem).encode()
        return Attack(name, body, 422, "validation-error", path, message)

    return [
        refused("grid 10000x10000", problem_with(grid={"rows": 10_000, "cols": 10_000}), "environment.grid",
                "100000000 nodes exceeds the limit"),
        refused("horizon 1e6", problem_with(task="F[0,1000000] <Goal>"), "agents[0].task",
                "horizon 1000000 exceeds the limit"),
        refused("10000 agents", problem_with(agents=many), "agents", "10000 agents exceeds the limit"),
        # 10,000 nested operators: longer than the formula text limit, so refused before parsing.
        refused("text ! x 10000", problem_with(task="!" * 10_000 + "<Goal>"), "agents[0].task",
                "characters exceeds the limit"),
        refused("text ( x 10000", problem_with(task="(" * 10_000 + "<Goal>" + ")" * 10_000), "agents[0].task",
                "characters exceeds the limit"),
        # Within the text limit, so the parser's own depth limit must refuse it.
        refused("text ! x 9000", problem_with(task="!" * 9_000 + "<a>"), "agents[0].task", "nests more than"),
        # Deeper than Python's JSON decoder recurses: refused while decoding.
        refused("json tree 10000 deep", with_raw_task(deep_json_task(10_000)), "(body)", "nests too deeply"),
        # Decodable, so the formula reader's depth limit must refuse it.
        refused("json tree 400 deep", with_raw_task(deep_json_task(400)), "agents[0].task",
                "nests more than"),
        Attack("wrong media type", json.dumps(tiny_problem()).encode(), 415, "unsupported-media-type",
               message="not 'text/plain'", content_type="text/plain"),
        Attack("form media type", b"environment=x", 415, "unsupported-media-type",
               content_type="application/x-www-form-urlencoded"),
        Attack("malformed json", b'{"environment": {"grid": ', 400, "malformed-json", "(body)",
               "JSON decode"),
        Attack("not utf-8", b'{"environment": "\xff\xfe"}', 400, "malformed-json", "(body)", "not UTF-8"),
    ]  # fmt: skip


ATTACKS = attacks()


def check_refusal(response: httpx.Response, attack: Attack) -> None:
    assert response.status_code == attack.status, (attack.name, response.text[:500])
    assert response.headers["content-type"] == PROBLEM_MEDIA_TYPE, attack.name
    body = response.json()
    assert body["type"] == problem_type(attack.slug), (attack.name, body)
    assert body["status"] == attack.status
    if attack.path is not None:
        issues = body.get("errors", [])
        named = [i for i in issues if attack.path in i["path"] and attack.message in i["message"]]
        assert named, (attack.name, body)
    assert attack.message in body["detail"] or attack.path is not None, (attack.name, body)


def send(client: httpx.Client, attack: Attack) -> tuple[httpx.Response, float]:
    started = time.perf_counter()
    response = client.post("/v1/jobs", content=attack.body, headers={"content-type": attack.content_type})
    return response, time.perf_counter() - started


@pytest.mark.parametrize("attack", ATTACKS, ids=[attack.name for attack in ATTACKS])
@pytest.mark.timing
def test_pathological_requests_are_refused_quickly(server: Server, attack: Attack) -> None:
    assert len(attack.body) < BODY_LIMIT  # each reaches the parser, not the size limit
    with server.client() as client:
        response, elapsed = send(client, attack)
    print(f"{attack.name}: {response.status_code} in {elapsed * 1000:.1f} ms")
    check_refusal(response, attack)
    assert elapsed < REFUSAL_BOUND_S


@pytest.mark.parametrize("path", ["/v1/validate", "/v1/evaluate"])
def test_json_too_deep_to_decode_is_422_on_every_body(server: Server, path: str) -> None:
    """Each route that reads a body (one decodes it itself) answers 422 to JSON nested 10,000 deep."""
    attack = next(a for a in ATTACKS if a.name == "json tree 10000 deep")
    body = b'{"problem": ' + attack.body + b', "trajectories": {}}' if path == "/v1/evaluate" else attack.body
    with server.client() as client:
        response = client.post(path, content=body, headers={"content-type": "application/json"})
    check_refusal(response, attack)


# -- unpaired surrogates -------------------------------------------------------------------------------------


def unpaired(what: str, unit: str) -> str:
    """The message naming an unpaired surrogate, ``unit`` as its escape (``\\ud800``)."""
    return (
        f"{what} holds an unpaired UTF-16 surrogate ({unit}), which is not a character: send the character "
        "itself, or both halves of its surrogate pair"
    )


def labelled(label: str) -> dict[str, Any]:
    """The tiny problem with its goal label renamed to ``label``."""
    problem = tiny_problem()
    problem["environment"]["labels"] = {label: ["0,2"]}
    problem["agents"][0]["task"] = f'F[0,2] <"{label}">'
    return problem


UNKNOWN_JOB = "00000000-0000-0000-0000-000000000000"

# (id, path, body, Content-Type, the issues expected as (path, message)). ``json.dumps`` writes a lone
# surrogate as its escape (``\ud800``), which Python's decoder reads back as that lone surrogate.
SURROGATES: list[tuple[str, str, bytes, str | None, list[tuple[str, str]]]] = [
    ("validate-task", "/v1/validate", json.dumps(problem_with(task="F[0,2] <\ud800>")).encode(),
     "application/json", [("agents[0].task", unpaired("the string", "\\ud800"))]),
    ("jobs-label-key", "/v1/jobs", json.dumps(labelled("\ud800")).encode(), "application/json",
     [("environment.labels", unpaired("the key '\\ud800'", "\\ud800")),
      ("agents[0].task", unpaired("the string", "\\ud800"))]),
    # Not an escape but the three bytes UTF-8 would give U+D800, which Python's decoder also lets through.
    ("jobs-raw-bytes", "/v1/jobs",
     json.dumps(labelled("G\ud800"), ensure_ascii=False).encode(errors="surrogatepass"), "application/json",
     [("environment.labels", unpaired("the key 'G\\ud800'", "\\ud800")),
      ("agents[0].task", unpaired("the string", "\\ud800"))]),
    # UTF-16 JSON, which the decoder reads too (a lone half is written as itself there, no escape needed).
    ("validate-utf-16", "/v1/validate",
     json.dumps(problem_with(task="F[0,2] <\ud800>"), ensure_ascii=False).encode("utf-16", "surrogatepass"),
     "application/json", [("agents[0].task", unpaired("the string", "\\ud800"))]),
    ("jobs-json-suffix", "/v1/jobs", json.dumps(problem_with(task="F[0,2] <\udfff>")).encode(),
     "application/problem+json", [("agents[0].task", unpaired("the string", "\\udfff"))]),
    ("evaluate-trajectory-key", "/v1/evaluate",
     json.dumps({"problem": tiny_problem(), "trajectories": {"\udc00": ["0,0", "0,1", "0,2"]}}).encode(),
     "application/json", [("trajectories", unpaired("the key '\\udc00'", "\\udc00"))]),
    # Refused before the job is looked up, as any body that does not validate is.
    ("replan-history", f"/v1/jobs/{UNKNOWN_JOB}/replan",
     json.dumps({"observation": {"time": 1, "history": {"a": ["0,0", "0,1\udbff"]}}}).encode(),
     "application/json", [("observation.history.a[1]", unpaired("the string", "\\udbff"))]),
    ("keys-name", "/v1/keys", json.dumps({"name": "k\ud800", "tenant": "t", "scope": "read"}).encode(),
     "application/json", [("name", unpaired("the string", "\\ud800"))]),
]  # fmt: skip


def assert_refused(response: httpx.Response, expected: list[tuple[str, str]]) -> None:
    """A 422 validation-error problem with exactly the issues ``expected`` (path, message), its detail naming
    them."""
    assert response.status_code == 422, response.text
    assert response.headers["content-type"] == PROBLEM_MEDIA_TYPE
    problem = response.json()
    assert problem["type"] == problem_type("validation-error")
    assert [(e["path"], e["message"]) for e in problem["errors"]] == expected
    count = len(expected)
    assert problem["detail"] == f"{count} validation error{'s' * (count > 1)}: " + "; ".join(
        f"{where}: {message}" for where, message in expected
    )


@pytest.mark.processes
@pytest.mark.parametrize(
    ("path", "body", "content_type", "expected"),
    [case[1:] for case in SURROGATES],
    ids=[case[0] for case in SURROGATES],
)
def test_an_unpaired_surrogate_is_422_naming_its_field_on_every_body(
    server: Server, path: str, body: bytes, content_type: str | None, expected: list[tuple[str, str]]
) -> None:
    """Each route that reads a body answers 422 with the field path, not a 500 from whatever first tries to
    encode the text (the answer, the Idempotency hash, the store); and nothing is stored."""
    jobs_before = server.query("SELECT count(*) FROM jobs")
    headers = {"content-type": content_type} if content_type else {}
    with server.client() as client:
        assert_refused(client.post(path, content=body, headers=headers), expected)
    assert server.query("SELECT count(*) FROM jobs") == jobs_before


@pytest.mark.processes
def test_an_escaped_surrogate_pair_is_one_character_and_accepted(server: Server) -> None:
    """Only an unpaired half is refused: both halves of a pair (``\\ud83d\\ude00``) are the character."""
    body = json.dumps(labelled("Goal\U0001f600")).encode()
    assert b"\\ud83d\\ude00" in body
    with server.client() as client:
        response = client.post("/v1/validate", content=body, headers=JSON)
    assert response.status_code == 200, response.text
    assert response.json() == {"valid": True, "errors": [], "warnings": [], "horizon": 2}


def twice(body: dict[str, Any] | bytes, key: str, first: Any) -> bytes:
    """``body`` as JSON with the first ``"key":`` member preceded by another of the same key, ``first``."""
    text = body.decode() if isinstance(body, bytes) else json.dumps(body)
    assert f'"{key}":' in text
    return text.replace(f'"{key}":', f'"{key}": {json.dumps(first)}, "{key}":', 1).encode()


def occurs(key: str, times: int = 2) -> str:
    said = f"the key {key!r} occurs {times} times in one object"
    return said + ", and JSON does not say which one counts: keep one"


# (id, path, body, the issues expected as (path, message), the status of the body without the repeat): a key
# twice in one object, on every body route. The key's body has an empty name, so that no key is ever created
# (the first one would close this open server to the other tests).
REPEATS: list[tuple[str, str, bytes, list[tuple[str, str]], int]] = [
    ("validate-task", "/v1/validate", twice(tiny_problem(), "task", "F[0,1] <Goal>"),
     [("agents[0].task", occurs("task"))], 200),
    ("jobs-label", "/v1/jobs", twice(tiny_problem(), "Goal", ["0,1"]),
     [("environment.labels.Goal", occurs("Goal"))], 202),
    ("jobs-two-places", "/v1/jobs",
     twice(twice(tiny_problem(), "M", 99), "grid", {"rows": 3, "cols": 3}),
     [("environment.grid", occurs("grid")), ("options.M", occurs("M"))], 202),
    ("evaluate-trajectory", "/v1/evaluate",
     twice({"problem": tiny_problem(), "trajectories": {"a": ["0,0", "0,1", "0,2"]}}, "a", ["0,0"] * 3),
     [("trajectories.a", occurs("a"))], 200),
    ("replan-history", f"/v1/jobs/{UNKNOWN_JOB}/replan",
     twice({"observation": {"time": 1, "history": {"a": ["0,0", "0,1"]}}}, "time", 2),
     [("observation.time", occurs("time"))], 404),
    ("keys-scope", "/v1/keys", twice({"name": "", "tenant": "t", "scope": "read"}, "scope", "admin"),
     [("scope", occurs("scope"))], 422),
]  # fmt: skip


@pytest.mark.processes
@pytest.mark.parametrize(
    ("path", "body", "expected", "single_status"),
    [case[1:] for case in REPEATS],
    ids=[case[0] for case in REPEATS],
)
def test_a_key_twice_in_one_object_is_422_naming_it_on_every_body(
    server: Server, path: str, body: bytes, expected: list[tuple[str, str]], single_status: int
) -> None:
    """FastAPI's decoder keeps the last of a repeated key with no word; the server names it and stores
    nothing (a key given ``read`` and ``admin`` in one body is refused, not granted either)."""
    jobs_before = server.query("SELECT count(*) FROM jobs")
    with server.client() as client:
        assert_refused(client.post(path, content=body, headers=JSON), expected)
        assert server.query("SELECT count(*) FROM jobs") == jobs_before
        # The same body with the repeat taken out (json.loads keeps the last) gets what any body would.
        single = client.post(path, content=json.dumps(json.loads(body)), headers=JSON)
    assert single.status_code == single_status, single.text
    assert "occurs" not in single.text


# -- 100 MB --------------------------------------------------------------------------------------------------


@dataclass
class Hose:
    """A 100 MB request body produced on demand, counting what the client managed to hand to the socket."""

    total: int = HUNDRED_MB
    sent: int = 0

    def __iter__(self) -> Iterator[bytes]:
        chunk = b" " * CHUNK
        while self.sent < self.total:
            self.sent += CHUNK
            yield chunk


@pytest.mark.parametrize("declared", [True, False], ids=["content-length", "chunked"])
@pytest.mark.timing
def test_a_100_mb_body_is_refused_before_it_is_read(server: Server, declared: bool) -> None:
    """413 well before 100 MB could have crossed (at most a few MB are written before the server answers).

    With ``Content-Length`` the guard refuses on the header alone; a chunked body is counted as it streams
    and refused once it passes the limit. httpx keeps writing until the server closes the connection, then
    reads the answer; what it wrote by then is bounded by the limit plus the socket buffers.
    """
    hose = Hose()
    headers = {"content-type": "application/json"}
    if declared:
        headers["content-length"] = str(HUNDRED_MB)
    with server.client(timeout=30) as client:
        started = time.perf_counter()
        response = client.post("/v1/jobs", content=iter(hose), headers=headers)
        elapsed = time.perf_counter() - started
    print(f"100 MB body ({'declared' if declared else 'chunked'}): {response.status_code} after "
          f"{elapsed * 1000:.0f} ms, {hose.sent / 1e6:.1f} MB written")  # fmt: skip
    assert response.status_code == 413
    assert response.headers["content-type"] == PROBLEM_MEDIA_TYPE
    assert response.json()["type"] == problem_type("payload-too-large")
    assert hose.sent < 16 * 1024 * 1024, hose.sent
    assert elapsed < REFUSAL_BOUND_S
    with server.client() as client:
        assert client.get("/healthz").status_code == 200


# -- under attack --------------------------------------------------------------------------------------------


@dataclass
class Tally:
    lock: threading.Lock = field(default_factory=threading.Lock)
    refusals: dict[str, list[float]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)

    def record(self, name: str, elapsed: float) -> None:
        with self.lock:
            self.refusals.setdefault(name, []).append(elapsed)

    def error(self, text: str) -> None:
        with self.lock:
            self.errors.append(text)


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def attacker(server: Server, stop: threading.Event, tally: Tally, offset: int) -> None:
    with server.client(timeout=30) as client:
        i = offset
        while not stop.is_set():
            attack = ATTACKS[i % len(ATTACKS)]
            i += 1
            try:
                response, elapsed = send(client, attack)
                check_refusal(response, attack)
                tally.record(attack.name, elapsed)
            except (AssertionError, httpx.HTTPError) as exc:
                tally.error(f"{attack.name}: {exc!r}")
        hose = Hose()  # and one 100 MB body each at the end
        try:
            started = time.perf_counter()
            response = client.post(
                "/v1/jobs", content=iter(hose), headers={"content-type": "application/json"}
            )
            tally.record("100 MB chunked", time.perf_counter() - started)
            if response.status_code != 413:
                tally.error(f"100 MB chunked: {response.status_code}")
        except httpx.HTTPError as exc:
            tally.error(f"100 MB chunked: {exc!r}")


def poll_health(server: Server, stop: threading.Event, latencies: list[float], failures: list[str]) -> None:
    with server.client(timeout=10) as client:
        while not stop.is_set():
            started = time.perf_counter()
            try:
                response = client.get("/healthz")
                if response.status_code != 200:
                    failures.append(str(response.status_code))
            except httpx.HTTPError as exc:
                failures.append(repr(exc))
            latencies.append(time.perf_counter() - started)
            time.sleep(0.01)


def run_threads(targets: list[Callable[[], None]]) -> list[threading.Thread]:
    threads = [threading.Thread(target=target, daemon=True) for target in targets]
    for thread in threads:
        thread.start()
    return threads


@pytest.mark.timing
def test_healthz_stays_fast_under_attack(server: Server) -> None:
    attack_s = 6.0
    stop_attacks, stop_health = threading.Event(), threading.Event()
    tally = Tally()
    latencies: list[float] = []
    health_failures: list[str] = []
    (poller,) = run_threads([partial(poll_health, server, stop_health, latencies, health_failures)])
    time.sleep(0.5)
    baseline = len(latencies)
    attackers = run_threads([partial(attacker, server, stop_attacks, tally, 4 * k) for k in range(3)])
    time.sleep(attack_s)
    stop_attacks.set()
    for thread in attackers:
        thread.join(timeout=60)
    stop_health.set()
    poller.join(timeout=30)

    under_attack = latencies[baseline:]
    count = sum(len(times) for times in tally.refusals.values())
    worst = {name: max(times) for name, times in tally.refusals.items()}
    p50, p99 = statistics.median(under_attack), percentile(under_attack, 0.99)
    print(
        f"under attack: {count} refusals by 3 threads in {attack_s:.0f} s; /healthz over "
        f"{len(under_attack)} polls: p50 {p50 * 1000:.1f} ms, p99 {p99 * 1000:.1f} ms, "
        f"max {max(under_attack) * 1000:.1f} ms"
    )
    for name, times in sorted(tally.refusals.items()):
        print(f"  {name}: {len(times)} x, median {statistics.median(times) * 1000:.1f} ms, "
              f"max {max(times) * 1000:.1f} ms")  # fmt: skip
    assert not tally.errors, tally.errors[:5]
    assert not health_failures, health_failures[:5]
    assert not any(thread.is_alive() for thread in attackers), "an attacker hung"
    assert set(tally.refusals) == {a.name for a in ATTACKS} | {"100 MB chunked"}
    assert max(worst.values()) < REFUSAL_BOUND_S, worst
    assert len(under_attack) >= 50
    assert p99 < HEALTH_P99_BOUND_S, p99
