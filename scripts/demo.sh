#!/usr/bin/env bash
# Installs what is missing, builds, and runs `doggy-rt start --backend mujoco` with the shipped
# trained policy in Catch mode against the ball hanging at the paper's lowest height (0.5 m,
# scenario `paper`; policies/README.md says how well it does), plus any extra arguments given
# (e.g. --duration 20 --report out). Ctrl-C stops it and prints the report. Pass your own
# --policy, --command or --scenario to replace the defaults.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
cargo build --release -p doggy-rt
defaults=()
case " $* " in *" --policy "*) ;; *) defaults+=(--policy policies/doggybot_catch_mlp.toml) ;; esac
case " $* " in *" --command "*) ;; *) defaults+=(--command catch) ;; esac
case " $* " in *" --scenario "*) ;; *) defaults+=(--scenario paper) ;; esac
exec "${CARGO_TARGET_DIR:-target}/release/doggy-rt" start --backend mujoco "${defaults[@]}" "$@"
