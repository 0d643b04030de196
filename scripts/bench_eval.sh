#!/usr/bin/env bash
# Eval throughput (docs/eval.md), against the physics floor measured in the same run:
#   1. full-stack lockstep trials (`doggy-rt eval --perception truth --jobs 1`): wall seconds
#      per simulated second, over the bare MuJoCo loop of the same model (physics_bench:
#      mj_step + PD set-points, nothing else)                       goal ≤ 1.2×
#   2. `--jobs 2` episodes/s over `--jobs 1`                          goal ≥ 1.8×
# Best of 3 rounds, alternating, so a neighbour that comes and goes hits both sides.
# Writes bench-out/eval.md (and the raw outputs beside it); scripts/bench.sh calls it.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-bench-out}
mkdir -p "$out"
target="${CARGO_TARGET_DIR:-target}"
cargo build -q --release -p doggy-rt
cargo build -q --release -p doggy-mujoco --example physics_bench
rt="$target/release/doggy-rt"
policy=policies/doggybot_catch_mlp.toml
[ -f policies/doggybot_catch_mlp.onnx ] || policy=policies/doggybot_mlp.toml
trials=${EVAL_BENCH_TRIALS:-6}
py() { python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print($1)" "$2"; }
best() { python3 -c "import sys; print(min(float(x) for x in sys.argv[1:]))" "$@"; }
phys=()
stack=()
eps1=()
eps2=()
for r in 1 2 3; do
  echo "bench eval: round $r/3"
  # The physics floor: 60 s simulated, µs of wall per simulated second.
  line=$("$target/release/examples/physics_bench" 60)
  phys+=("$(python3 -c "import re,sys; m=re.search(r'in ([0-9.]+) s wall', sys.argv[1]); print(float(m.group(1))/60)" "$line")")
  "$rt" eval --policy "$policy" --heights 0.5 --trials "$trials" --jobs 1 --seed "$r" --out "$out/eval-j1" >"$out/eval-j1.txt" 2>&1
  stack+=("$(py '1.0/d["sim_speed"]' "$out/eval-j1/eval.json")")
  eps1+=("$(py 'd["episodes_per_s"]' "$out/eval-j1/eval.json")")
  "$rt" eval --policy "$policy" --heights 0.5 --trials "$trials" --jobs 2 --seed "$r" --out "$out/eval-j2" >"$out/eval-j2.txt" 2>&1
  eps2+=("$(py 'd["episodes_per_s"]' "$out/eval-j2/eval.json")")
done
p=$(best "${phys[@]}")
s=$(best "${stack[@]}")
e1=$(python3 -c "import sys; print(max(float(x) for x in sys.argv[1:]))" "${eps1[@]}")
e2=$(python3 -c "import sys; print(max(float(x) for x in sys.argv[1:]))" "${eps2[@]}")
{
  echo "| eval, full-stack lockstep (truth perception, $policy), wall per simulated second, --jobs 1 | $(python3 -c "print(round($s*1e3, 2))") ms | bare mj_step loop of the same model: $(python3 -c "print(round($p*1e3, 2))") ms | $(python3 -c "print(round($s/$p, 2))")× | ≤ 1.2× |"
  echo "| eval --jobs 2 vs --jobs 1 ($trials trials at 0.5 m, best of 3) | $(python3 -c "print(round($e2, 2))") trials/s | $(python3 -c "print(round($e1, 2))") trials/s | $(python3 -c "print(round($e2/$e1, 2))")× | ≥ 1.8× |"
} >"$out/eval.md"
cat "$out/eval.md"
