#!/usr/bin/env bash
# What a restarting child costs the PD loop: `start --isolate` runs of 12 s, alternating
#   none        no kill (the same run's baseline)
#   policy      kill -9 of the policy child 6 s into the run (it is restarted)
#   perception  kill -9 of the perception child 6 s into the run
# for ROUNDS rounds, and prints the PD loop's deadline misses and skipped releases per run,
# and the totals per kind. A benchmark, not a test: the machine's own noise is in every
# figure, which is why the no-kill runs are interleaved with the others.
#
#   ./scripts/restart-bench.sh [ROUNDS] [DOGGY_RT_BINARY]      → restart-out/summary.txt
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
target="${CARGO_TARGET_DIR:-target}"
rt=${2:-}
if [ -z "$rt" ]; then
  cargo build -q --release -p doggy-rt
  rt="$target/release/doggy-rt"
fi
out=restart-out
mkdir -p "$out"
: >"$out/runs.txt"
py() { python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print($1)" "$2"; }

run() {
  local kind=$1 round=$2 inst="restart-$$-$1-$2" dir="$out/$1-$2"
  rm -rf "$dir"
  "$rt" start --backend mujoco --isolate --duration 12 --instance "$inst" --report "$dir" \
    >"$dir.log" 2>&1 &
  local pid=$!
  if [ "$kind" != none ]; then
    # The run starts once both children have ticked; the kill lands ~6 s into it.
    sleep 9
    local child
    child=$(ps --ppid "$pid" -o pid=,args= | awk -v k="task $kind" 'index($0, k) {print $1; exit}')
    [ -n "$child" ] && kill -9 "$child"
  fi
  wait "$pid" || true
  local misses skipped ticks restarts
  misses=$(py 'd["tasks"]["pd"]["deadline_misses"]' "$dir/report.json")
  skipped=$(py 'd["tasks"]["pd"]["skipped_releases"]' "$dir/report.json")
  ticks=$(py 'd["tasks"]["pd"]["ticks"]' "$dir/report.json")
  restarts=$(py 'sum(d["restarts"].values())' "$dir/report.json")
  echo "$kind $round misses $misses skipped $skipped ticks $ticks restarts $restarts" | tee -a "$out/runs.txt"
}

for r in $(seq 1 "$rounds"); do
  for kind in none policy perception; do
    run "$kind" "$r"
  done
done
{
  echo "doggy-rt restart cost, $(date -u +%FT%TZ), $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg), binary $rt"
  awk '{m[$1]+=$4; s[$1]+=$6; n[$1]++} END {for (k in m) printf "%-10s runs %d  PD deadline misses %d (%.1f per run)  skipped releases %d\n", k, n[k], m[k], m[k]/n[k], s[k]}' "$out/runs.txt" | sort
  echo
  cat "$out/runs.txt"
} >"$out/summary.txt"
cat "$out/summary.txt"
