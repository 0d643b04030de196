#!/usr/bin/env bash
# Runs the CI jitter tests N times in a row (default 20) while stress-ng loads both cores, and
# writes the pass count and every run's ratios to bench-out/jitter-stress.md.
#   ./scripts/jitter-stress.sh [N]
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-20}"
out=bench-out
mkdir -p "$out"
command -v stress-ng >/dev/null || { echo "stress-ng missing: run scripts/setup.sh" >&2; exit 1; }
# Build once; run the test binary itself, so no run waits on (or is disturbed by) a rebuild.
bin=$(cargo test -q -p doggy-latency-tests --test jitter --no-run --message-format=json \
  | python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "jitter":
        print(m["executable"])')
stress-ng --cpu 2 --cpu-load 100 --timeout 0 --quiet &
stress=$!
trap 'kill "$stress" 2>/dev/null || true' EXIT
pass=0
log="$out/jitter-stress.log"
: >"$log"
for i in $(seq 1 "$n"); do
  if "$bin" --test-threads 1 --nocapture >"$out/run.txt" 2>&1; then
    pass=$((pass + 1)); verdict=pass
  else
    verdict=FAIL
  fi
  {
    echo "run $i: $verdict"
    grep -aoE '(rt|disturbed) \(SCHED.*' "$out/run.txt" || true
  } | tee -a "$log"
done
rm -f "$out/run.txt"
{
  echo "# Jitter tests under load"
  echo
  echo "$(date -u +%FT%TZ), $(nproc) cores, stress-ng --cpu 2 (SCHED_OTHER, 100%) running throughout."
  echo
  echo "**$pass of $n runs passed** (each run: undisturbed check must pass, disturbed check must fail, lockstep exact)."
  echo
  echo '```'
  cat "$log"
  echo '```'
} >"$out/jitter-stress.md"
echo "jitter-stress: $pass/$n passed; see $out/jitter-stress.md"
