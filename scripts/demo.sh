#!/usr/bin/env bash
# Installs what is missing, builds, and runs `doggy-rt start --backend mujoco` with any extra
# arguments given (e.g. --duration 20 --report out). Ctrl-C stops it and prints the report.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
cargo build --release -p doggy-rt
exec "${CARGO_TARGET_DIR:-target}/release/doggy-rt" start --backend mujoco "$@"
