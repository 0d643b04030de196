#!/usr/bin/env bash
# Installs what is missing, then runs every check CI runs: formatting, clippy, the whole test
# suite, the fault campaign's quick scenarios. `.ci/run` calls exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace
# The fault campaign's quick scenarios, on the binary the tests just built (docs/safety.md).
./scripts/fault-campaign.sh --short
