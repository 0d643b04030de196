#!/usr/bin/env bash
# Trace hashes of a fixed set of lockstep runs: every topic's sample count and hash. A refactor
# that claims "no behaviour change" must print the same lines before and after
# (`scripts/trace-hashes.sh > before.txt`, change, `scripts/trace-hashes.sh | diff before.txt -`).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/var/cache/doggy-rt/target}
# DOGGY_RT=path/to/doggy-rt hashes that binary (e.g. one built before a change) instead.
if [[ -n "${DOGGY_RT:-}" ]]; then
  BIN=$DOGGY_RT
else
  cargo build --release -q -p doggy-rt
  BIN=$CARGO_TARGET_DIR/release/doggy-rt
fi
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
run() {
  local name=$1
  shift
  "$BIN" start --backend mujoco --lockstep --instance "th-$name" --report "$OUT/$name" "$@" \
    >/dev/null 2>&1 || { echo "$name: run failed" >&2; exit 1; }
  python3 - "$name" "$OUT/$name/report.json" <<'PY'
import json, sys
name, path = sys.argv[1], sys.argv[2]
r = json.load(open(path))
print(f"{name} trace_hash {r['trace_hash']}")
for topic, t in sorted(r['services'].items()):
    print(f"{name}   {topic} {t['sent']} {t['hash']}")
PY
}
run stand-camera --duration 3 --seed 1
run catch-truth --duration 4 --seed 2 --no-camera --perception truth \
  --policy policies/doggybot_catch_mlp.toml --command catch
run gru-walk --duration 3 --seed 3 --no-camera --policy policies/doggybot_gru.toml \
  --command walk:0.5,0,0
run swing-camera --duration 2 --seed 4 --scenario swing --policy policies/doggybot_mlp.toml
