#!/usr/bin/env bash
# Long fuzz runs of the parsers and decoders (docs/safety.md, "Fuzzing"). Not part of CI: CI
# replays the seeds and seeded mutants as ordinary tests (runtime/app/tests/fuzz_corpus.rs).
#
#   scripts/fuzz.sh [RUNS_PER_TARGET] [TARGET ...]
#   scripts/fuzz.sh 10000000                     # every target, 10^7 executions each
#   scripts/fuzz.sh 100000 config low_state      # a quick look at two
#
# Targets: config, policy_spec, low_state, camera_header, go2_wire. Stable toolchain (RUSTC_BOOTSTRAP);
# installs cargo-fuzz if missing. The corpus grows in fuzz/corpus/<target>/ (not committed),
# final libFuzzer stats (executions) go to fuzz/logs/<target>.log, crashes to fuzz/artifacts/.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
runs=${1:-10000000}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(config policy_spec low_state camera_header go2_wire)
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
extra=()
[ -n "${CARGO_TARGET_DIR:-}" ] && extra=(--target-dir "$CARGO_TARGET_DIR/fuzz")
export RUSTC_BOOTSTRAP=1
mkdir -p logs
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t"
    echo "fuzzing $t for $runs executions"
    cargo fuzz run --sanitizer none "${extra[@]}" "$t" "corpus/$t" "seeds/$t" -- \
        -runs="$runs" -print_final_stats=1 >"logs/$t.log" 2>&1 ||
        { tail -30 "logs/$t.log"; exit 1; }
    grep -E "stat::number_of_executed_units|Done" "logs/$t.log" | tail -2
done
