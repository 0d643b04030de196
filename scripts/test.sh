#!/usr/bin/env bash
# Installs what is missing, then runs every check CI runs: formatting, clippy, the whole test
# suite. `.ci/run` calls exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace
