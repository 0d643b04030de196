#!/usr/bin/env bash
# Does the Foxglove live view change the PD loop's timing? A benchmark, not a test: four
# real-time runs of the full stack (camera, GRU policy), alternating without and with
# --foxglove, a viewer (bench/foxglove_viewer.py, the `websockets` package) subscribed to every
# channel while it runs, and the PD wakeup p99 of each. The noise is the difference between the
# two runs without the live view.
#   ./scripts/bench-live.sh [SECONDS]      → bench-out/live.md
# (bench-out/ is not committed; docs/timing.md quotes the measured figures.)
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-20}
out=bench-out/live
mkdir -p "$out"
target="${CARGO_TARGET_DIR:-target}"
if [[ -n ${DOGGY_RT:-} ]]; then
  rt=$DOGGY_RT
else
  cargo build -q --release -p doggy-rt
  rt="$target/release/doggy-rt"
fi
python3 -c "import websockets" 2>/dev/null ||
  python3 -m pip install --quiet --disable-pip-version-check -r bench/requirements.txt 2>&1 | grep -v "WARNING: Running pip as" || true
py() { python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print($1)" "$2"; }
rows=()
for run in off1 on1 off2 on2; do
  args=(start --backend mujoco --duration "$secs" --policy policies/doggybot_gru.toml
        --instance "benchlive-$$-$run" --report "$out/$run")
  echo "bench-live: $run ($secs s)"
  if [[ $run == on* ]]; then
    "$rt" "${args[@]}" --foxglove 127.0.0.1:0 >"$out/$run.txt" 2>"$out/$run.err" &
    pid=$!
    addr=""
    for _ in $(seq 100); do
      addr=$(sed -n 's/^live view on ws:\/\/\([^ ]*\).*/\1/p' "$out/$run.err")
      [[ -n $addr ]] && break
      sleep 0.1
    done
    [[ -n $addr ]] || { echo "bench-live: the run never said where it serves" >&2; exit 1; }
    python3 bench/foxglove_viewer.py "$addr" >"$out/$run.viewer.json"
    wait "$pid"
  else
    "$rt" "${args[@]}" >"$out/$run.txt" 2>&1
  fi
  p50=$(py 'd["tasks"]["pd"]["wakeup_latency_us"]["p50"]' "$out/$run/report.json")
  p99=$(py 'd["tasks"]["pd"]["wakeup_latency_us"]["p99"]' "$out/$run/report.json")
  miss=$(py 'd["tasks"]["pd"]["deadline_misses"]' "$out/$run/report.json")
  live="-"
  if [[ $run == on* ]]; then
    got=$(python3 -c "import json,sys; print(sum(json.load(open(sys.argv[1])).values()))" "$out/$run.viewer.json")
    live=$(py '"%d messages sent (%d images), lost %d; " % (sum(d["live_view"]["messages"].values()), d["live_view"]["images"], d["live_view"]["dropped_queue"] + sum(d["live_view"]["lost_upstream"].values()))' "$out/$run/report.json")
    live+="viewer received $got"
  fi
  rows+=("| $run | $p50 | $p99 | $miss | $live |")
done
{
  echo "# PD wakeup with and without the Foxglove live view"
  echo
  echo "$(date -u +%FT%TZ) · $(nproc) cores · $(uname -r) · $secs s per run, full stack (camera, GRU policy), one viewer subscribed to every channel"
  echo
  echo "| run | PD wakeup p50 µs | PD wakeup p99 µs | PD misses | live view |"
  echo "|---|---|---|---|---|"
  printf '%s\n' "${rows[@]}"
} >bench-out/live.md
cat bench-out/live.md
