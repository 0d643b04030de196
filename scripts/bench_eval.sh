#!/usr/bin/env bash
# Eval throughput (docs/eval.md), against the physics floor measured in the same run:
#   1. full-stack lockstep trials (`doggy-rt eval --perception truth --jobs 1`): the trials'
#      wall time over the time MuJoCo's step functions took on the same trajectories
#      (eval.json `physics_share`, measured inside the trials)      goal ≤ 1.2×
#      and, for reference, wall per simulated second over the bare loop of a standing robot
#      (physics_bench: mj_step + PD set-points; a trial's jumps and contacts cost more
#      physics per step than standing, so this ratio overstates the stack's share)
#   2. `--jobs 2` episodes/s over `--jobs 1`                          goal ≥ 1.8×
#      beside what two bare physics loops in parallel get over one on this machine (two
#      shared vCPUs: the ceiling for any two-job speed-up here)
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
# The issue's acceptance run: 20 trials at each of 0.5 and 0.7 m. Fewer trials make the
# two-job figure a measure of the last trial running alone (trials end when decided, so
# their lengths differ), not of the parallelism.
trials=${EVAL_BENCH_TRIALS:-20}
heights=0.5,0.7
py() { python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print($1)" "$2"; }
best() { python3 -c "import sys; print(min(float(x) for x in sys.argv[1:]))" "$@"; }
phys=()
phys2=()
stack=()
share=()
eps1=()
eps2=()
cpu1=()
cpu2=()
for r in 1 2 3; do
  echo "bench eval: round $r/3"
  # The physics floor: 60 s simulated, µs of wall per simulated second.
  line=$("$target/release/examples/physics_bench" 60)
  phys+=("$(python3 -c "import re,sys; m=re.search(r'in ([0-9.]+) s wall', sys.argv[1]); print(float(m.group(1))/60)" "$line")")
  # Two bare loops at once: their combined rate over one loop's.
  "$target/release/examples/physics_bench" 60 >"$out/phys-a.txt" &
  "$target/release/examples/physics_bench" 60 >"$out/phys-b.txt"
  wait
  phys2+=("$(python3 -c "
import re,sys
w=[float(re.search(r'in ([0-9.]+) s wall', open(f).read()).group(1)) for f in sys.argv[2:]]
print(sum(60/x for x in w)/(1/float(sys.argv[1])))" "${phys[-1]}" "$out/phys-a.txt" "$out/phys-b.txt")")
  "$rt" eval --policy "$policy" --heights "$heights" --trials "$trials" --jobs 1 --seed "$r" --out "$out/eval-j1" >"$out/eval-j1.txt" 2>&1
  stack+=("$(py '1.0/d["sim_speed"]' "$out/eval-j1/eval.json")")
  share+=("$(py 'd["physics_share"]' "$out/eval-j1/eval.json")")
  eps1+=("$(py 'd["episodes_per_s"]' "$out/eval-j1/eval.json")")
  cpu1+=("$(py 'd["cpu_s"]' "$out/eval-j1/eval.json")")
  "$rt" eval --policy "$policy" --heights "$heights" --trials "$trials" --jobs 2 --seed "$r" --out "$out/eval-j2" >"$out/eval-j2.txt" 2>&1
  eps2+=("$(py 'd["episodes_per_s"]' "$out/eval-j2/eval.json")")
  cpu2+=("$(py 'd["cpu_s"]' "$out/eval-j2/eval.json")")
done
p=$(best "${phys[@]}")
s=$(best "${stack[@]}")
e1=$(python3 -c "import sys; print(max(float(x) for x in sys.argv[1:]))" "${eps1[@]}")
e2=$(python3 -c "import sys; print(max(float(x) for x in sys.argv[1:]))" "${eps2[@]}")
sh=$(python3 -c "import sys; print(max(float(x) for x in sys.argv[1:]))" "${share[@]}")
p2=$(python3 -c "import sys; print(max(float(x) for x in sys.argv[1:]))" "${phys2[@]}")
r2() { python3 -c "print(round($1, 2))"; }
# Per round (the two runs back to back): the speed-up, and the CPU the same trials cost.
rounds=$(python3 -c "
import sys
n = len(sys.argv) // 4
a, b, c, d = (sys.argv[1 + i * n:1 + (i + 1) * n] for i in range(4))
print(', '.join(f'{float(y) / float(x):.2f}×' for x, y in zip(a, b)))
print(', '.join(f'{float(y) / float(x):.2f}×' for x, y in zip(c, d)))
" "${eps1[@]}" "${eps2[@]}" "${cpu1[@]}" "${cpu2[@]}")
{
  echo "| eval, full-stack lockstep (truth perception, $policy, --jobs 1): the trials' wall time over their own physics (mj_step1/2 on the same trajectories), best of 3 | $(r2 "100*$sh") % of the time in physics | 100 % | $(r2 "1/$sh")× | ≤ 1.2× |"
  echo "| (reference) the same trials, wall per simulated second, over a standing robot's bare mj_step loop | $(r2 "$s*1e3") ms | $(r2 "$p*1e3") ms | $(r2 "$s/$p")× | — |"
  echo "| eval --jobs 2 vs --jobs 1 ($trials trials at each of $heights m, best of 3) | $(r2 "$e2") trials/s | $(r2 "$e1") trials/s | $(r2 "$e2/$e1")× | ≥ 1.8× |"
  echo "| the same, per round: trials/s, then CPU seconds for the same trials (1.0: a second job adds no work) | $(echo "$rounds" | sed -n 1p) | | $(echo "$rounds" | sed -n 2p) | — |"
  echo "| (ceiling on this machine) two bare physics loops at once vs one, same run, best of 3 | — | — | $(r2 "$p2")× | — |"
} >"$out/eval.md"
cat "$out/eval.md"
