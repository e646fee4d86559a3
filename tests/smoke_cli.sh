#!/usr/bin/env bash
# Smoke test of the remote CLI as a CI job would use it: `catplan submit/status/plan/jobs` against a real
# `catplan serve` (with a bearer token), configured through CATPLAN_SERVER and CATPLAN_TOKEN.
# Submits the case study with --wait, checks the outcome and exit code, that `plan --json` has 3 satisfied
# agents and objective 140, that `jobs` lists the job, and that a bad file exits 2.
set -euo pipefail
cd "$(dirname "$0")/.."

fail() { echo "smoke-cli: FAIL: $*" >&2; exit 1; }
json_get() { python3 -c "import json,sys; d=json.load(sys.stdin); print(eval(sys.argv[1], {}, {'d': d}))" "$1"; }

command -v catplan >/dev/null || fail "catplan is not on PATH (run through 'make smoke')"

tmp=$(mktemp -d)
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
export CATPLAN_SERVER="http://127.0.0.1:$port" CATPLAN_TOKEN="smoke-$RANDOM$RANDOM"
CATPLAN_DATA_DIR="$tmp" CATPLAN_AUTH_TOKEN="$CATPLAN_TOKEN" \
  catplan serve --host 127.0.0.1 --port "$port" --workers 1 >"$tmp/server.log" 2>&1 &
server=$!
cleanup() {
  kill -TERM "$server" 2>/dev/null || true
  wait "$server" 2>/dev/null || true
  rm -rf "$tmp"
}
trap cleanup EXIT

for _ in $(seq 1 100); do
  catplan jobs >/dev/null 2>&1 && break
  kill -0 "$server" 2>/dev/null || { cat "$tmp/server.log" >&2; fail "server exited during start-up"; }
  sleep 0.2
done
catplan jobs >/dev/null || fail "the server did not answer 'catplan jobs' within 20 s"

out=$(catplan submit examples/case_study_3_agents.json --wait 2>"$tmp/events") \
  || fail "catplan submit --wait exited $?: $(cat "$tmp/events")"
job=$(head -n1 <<<"$out")
[ "$(sed -n 2p <<<"$out")" = "job $job succeeded: plan optimal, objective 140" ] || fail "unexpected outcome: $out"
echo "smoke-cli: job $job succeeded"

catplan status "$job" | grep -q "succeeded" || fail "catplan status does not say succeeded"
plan=$(catplan plan "$job" --json) || fail "catplan plan --json failed"
[ "$(json_get 'd["objective"]' <<<"$plan")" = 140 ] || fail "objective is not 140"
[ "$(json_get 'sum(1 for a in d["agents"] if a["satisfied"])' <<<"$plan")" = 3 ] || fail "not all 3 satisfied"
catplan jobs | grep -q "^$job  succeeded" || fail "catplan jobs does not list $job"

echo '{"agents": [' >"$tmp/bad.json"
set +e
catplan submit "$tmp/bad.json" 2>/dev/null
code=$?
set -e
[ "$code" = 2 ] || fail "a bad file exited $code (expected 2)"
echo "smoke-cli: ok: submit --wait, status, plan --json (objective 140, 3 of 3 satisfied), jobs, bad file exit 2"
