#!/usr/bin/env bash
# Does MCAP recording change the PD loop's timing? A benchmark, not a test: four real-time runs
# of the full stack (camera, GRU policy), alternating without and with --record, and the PD
# wakeup p99 of each. The noise is the difference between the two runs without recording.
#   ./scripts/bench-record.sh [SECONDS]      → bench-out/record.md
# (bench-out/ is not committed; docs/timing.md quotes the measured figures.)
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-20}
out=bench-out/record
mkdir -p "$out"
target="${CARGO_TARGET_DIR:-target}"
# DOGGY_RT=path/to/doggy-rt measures that binary instead of a fresh release build.
if [[ -n ${DOGGY_RT:-} ]]; then
  rt=$DOGGY_RT
else
  cargo build -q --release -p doggy-rt
  rt="$target/release/doggy-rt"
fi
py() { python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print($1)" "$2"; }
rows=()
for run in off1 on1 off2 on2; do
  args=(start --backend mujoco --duration "$secs" --policy policies/doggybot_gru.toml
        --instance "benchrec-$$-$run" --report "$out/$run")
  [[ $run == on* ]] && args+=(--record "$out/$run.mcap" --force)
  echo "bench-record: $run ($secs s)"
  "$rt" "${args[@]}" >"$out/$run.txt" 2>&1
  p50=$(py 'd["tasks"]["pd"]["wakeup_latency_us"]["p50"]' "$out/$run/report.json")
  p99=$(py 'd["tasks"]["pd"]["wakeup_latency_us"]["p99"]' "$out/$run/report.json")
  miss=$(py 'd["tasks"]["pd"]["deadline_misses"]' "$out/$run/report.json")
  rec="-"
  if [[ $run == on* ]]; then
    rec=$(py '"%.1f MB, %d messages, %d images, lost %d" % (d["record"]["bytes"]/1e6, sum(d["record"]["messages"].values()), d["record"]["images"], sum(d["record"]["lost_upstream"].values()) + d["record"]["dropped_queue"])' "$out/$run/report.json")
  fi
  rows+=("| $run | $p50 | $p99 | $miss | $rec |")
done
{
  echo "# PD wakeup with and without MCAP recording"
  echo
  echo "$(date -u +%FT%TZ) · $(nproc) cores · $(uname -r) · $secs s per run, full stack (camera, GRU policy)"
  echo
  echo "| run | PD wakeup p50 µs | PD wakeup p99 µs | PD misses | recording |"
  echo "|---|---|---|---|---|"
  printf '%s\n' "${rows[@]}"
} >bench-out/record.md
cat bench-out/record.md
