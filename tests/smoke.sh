#!/usr/bin/env bash
# Smoke test as a CI pipeline would write it: curl against a real `catplan serve`.
# Starts the API and one worker on a free port with a temporary SQLite database, submits the case study,
# polls until it succeeds, fetches the plan and checks all three agents are satisfied with objective 140.
# Exits non-zero with a readable message on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

fail() { echo "smoke: FAIL: $*" >&2; exit 1; }
json_get() { python3 -c "import json,sys; d=json.load(sys.stdin); print(eval(sys.argv[1], {}, {'d': d}))" "$1"; }

command -v catplan >/dev/null || fail "catplan is not on PATH (run through 'make smoke')"
command -v curl >/dev/null || fail "curl is not installed"

tmp=$(mktemp -d)
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
base="http://127.0.0.1:$port"
CATPLAN_DATA_DIR="$tmp" catplan serve --host 127.0.0.1 --port "$port" --workers 1 >"$tmp/server.log" 2>&1 &
server=$!
cleanup() {
  kill -TERM "$server" 2>/dev/null || true
  wait "$server" 2>/dev/null || true
  rm -rf "$tmp"
}
trap cleanup EXIT

for _ in $(seq 1 100); do
  curl -fsS "$base/healthz" >/dev/null 2>&1 && break
  kill -0 "$server" 2>/dev/null || { cat "$tmp/server.log" >&2; fail "server exited during start-up"; }
  sleep 0.2
done
curl -fsS "$base/healthz" >/dev/null || fail "server did not answer /healthz within 20 s"

submit=$(curl -sS -w '\n%{http_code}' -H 'Content-Type: application/json' \
  --data-binary @examples/case_study_3_agents.json "$base/v1/jobs")
code=$(tail -n1 <<<"$submit")
body=$(sed '$d' <<<"$submit")
[ "$code" = 202 ] || fail "POST /v1/jobs answered $code: $body"
job=$(json_get 'd["id"]' <<<"$body")
echo "smoke: submitted job $job"

status=queued
for _ in $(seq 1 300); do
  status=$(curl -fsS "$base/v1/jobs/$job" | json_get 'd["status"]')
  case "$status" in succeeded|failed|cancelled) break ;; esac
  sleep 0.2
done
[ "$status" = succeeded ] || fail "job $job ended as '$status' (expected succeeded)"

plan=$(curl -fsS "$base/v1/jobs/$job/plan") || fail "GET /v1/jobs/$job/plan failed"
objective=$(json_get 'd["objective"]' <<<"$plan")
satisfied=$(json_get 'sum(1 for a in d["agents"] if a["satisfied"])' <<<"$plan")
agents=$(json_get 'len(d["agents"])' <<<"$plan")
[ "$agents" = 3 ] || fail "plan has $agents agents, expected 3"
[ "$satisfied" = 3 ] || fail "$satisfied of 3 agents satisfied, expected all 3"
[ "$objective" = 140 ] || fail "objective $objective, expected 140"
echo "smoke: ok: job $job succeeded, 3 of 3 agents satisfied, objective 140"
