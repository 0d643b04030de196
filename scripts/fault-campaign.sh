#!/usr/bin/env bash
# Fault campaign (issue 23): each scenario end to end on the real binary — the Go2 emulator
# (`doggy-rt go2-sim`) standing in for the robot, or MuJoCo — and one line per scenario with
# the end state. Every scenario is also a test (named on its line) that fails on a runtime
# without the fix; this script is the readable summary a lab runs before a robot day.
#
#   scripts/fault-campaign.sh           # every scenario (~2 min)
#   scripts/fault-campaign.sh --short   # the quick ones (CI)
#
# DOGGY_RT=path/to/doggy-rt uses that binary instead of a fresh debug build.
set -euo pipefail
cd "$(dirname "$0")/.."
short=0
[[ "${1:-}" == "--short" ]] && short=1
if [[ -n "${DOGGY_RT:-}" ]]; then
  rt=$DOGGY_RT
else
  # The test build's binary (the one the scenario tests run): building it alone with
  # `-p doggy-rt` would resolve other features and rebuild half the workspace.
  cargo test -q --workspace --no-run 2>/dev/null
  target=$(cargo metadata -q --format-version 1 --no-deps |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
  rt=$target/debug/doggy-rt
fi
work=$(mktemp -d)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT
fails=0
line() { printf '%-52s %s\n' "$1" "$2"; }
bad() {
  line "$1" "FAILED: $2"
  fails=$((fails + 1))
}
json() { python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print($2)" "$1"; }

wait_up() { # instance
  for _ in $(seq 150); do
    "$rt" command --instance "$1" stand >/dev/null 2>&1 && return 0
    sleep 0.2
  done
  return 1
}

# --- command stop with the stand policy: damping, latched through later commands ----------
s="command stop, stand policy"
inst="fc-stop-$$"
"$rt" start --backend mujoco --no-camera --duration 12 --instance "$inst" \
  --report "$work/stop" >/dev/null 2>&1 &
pids+=($!)
if wait_up "$inst"; then
  out=$("$rt" command --instance "$inst" stop 2>&1 || true)
  "$rt" command --instance "$inst" walk 0.5 >/dev/null 2>&1 || true
  sleep 0.3
  top=$("$rt" top --instance "$inst" --once 2>&1 || true)
  kill -TERM "${pids[-1]}" 2>/dev/null || true
  wait "${pids[-1]}" 2>/dev/null || true
  if [[ "$out" == *"operator_stop latched"* && "$top" == *"operator_stop"* ]]; then
    line "$s" "damping, latched after a walk command (tests/stop.rs)"
  else
    bad "$s" "$out"
  fi
else
  bad "$s" "instance never came up"
fi

# --- a second start of the same instance from another TMPDIR and directory ----------------
s="second start, other TMPDIR and directory"
inst="fc-twice-$$"
mkdir -p "$work/a" "$work/b/config"
printf '[global]\nroot-path = "%s/elsewhere/"\n' "$work" >"$work/b/config/iceoryx2.toml"
(cd "$work/a" && TMPDIR="$work/a" "$rt" start --backend mujoco --no-camera --duration 12 \
  --instance "$inst" >/dev/null 2>&1) &
pids+=($!)
if wait_up "$inst"; then
  second=$(cd "$work/b" && TMPDIR="$work/b" "$rt" start --backend mujoco --no-camera \
    --duration 2 --instance "$inst" 2>&1 && echo RAN || true)
  kill -TERM "${pids[-1]}" 2>/dev/null || true
  wait "${pids[-1]}" 2>/dev/null || true
  if [[ "$second" == *"already in use"*"pid"* && "$second" != *RAN* ]]; then
    line "$s" "refused, names the running pid (tests/one_instance.rs)"
  else
    bad "$s" "$second"
  fi
else
  bad "$s" "instance never came up"
fi

# --- config values that would bypass the limits ---------------------------------------------
for case in '[go2.deploy]|stand_kp = 5000' '[go2.deploy]|damping_kd = 1e6' \
  '[go2.deploy]|stand_pose = [nan, 0.8, -1.5, 0, 0.8, -1.5, 0, 0.8, -1.5, 0, 0.8, -1.5]' \
  '[safety]|overrun_misses = 1000000000' '[safety]|max_tilt_deg = 500'; do
  section=${case%%|*}
  kv=${case#*|}
  printf '%s\n%s\n' "$section" "$kv" >"$work/bad.toml"
  out=$("$rt" start --backend mujoco --lockstep --no-camera --duration 0.1 \
    --config "$work/bad.toml" 2>&1 && echo RAN || true)
  key=${kv%% =*}
  s="config $section $key"
  if [[ "$out" != *RAN* && $(grep -c '^error' <<<"$out") == 1 && "$out" == *"$key"* ]]; then
    line "$s" "refused: $(grep '^error' <<<"$out" | sed 's/^error: config file [^:]*: //' | cut -c1-70)"
  else
    bad "$s" "$out"
  fi
done

if [[ $short == 1 ]]; then
  [[ $fails == 0 ]] || { echo "fault campaign: $fails scenario(s) failed"; exit 1; }
  echo "fault campaign (short): every scenario ended in its safe state"
  exit 0
fi

# --- the runtime killed or frozen while the policy drives the emulated Go2 ------------------
go2_case() { # name domain signal go2-toml sim-args...
  local name=$1 domain=$2 sig=$3 toml=$4
  shift 4
  local d="$work/$name"
  mkdir -p "$d"
  printf '[go2]\nconnect_timeout_s = 30.0\n%s[safety]\nmax_state_age_ms = 1000\n' "$toml" >"$d/go2.toml"
  "$rt" go2-sim --network-interface lo --domain "$domain" --report "$d" "$@" >/dev/null 2>&1 &
  local sim=$!
  pids+=($sim)
  "$rt" start --backend go2 --network-interface lo --domain "$domain" --no-camera --live --auto \
    --instance "fc-$name-$$" --config "$d/go2.toml" >/dev/null 2>&1 &
  local run=$!
  pids+=($run)
  sleep 6
  kill "-$sig" "$run"
  sleep 1
  kill -TERM "$sim"
  wait "$sim" 2>/dev/null || true
  kill -9 "$run" 2>/dev/null || true
  wait "$run" 2>/dev/null || true
  json "$d/go2_sim.json" "f\"{d['end_command']} (standing {d['base_height_final_m']:.2f} m, host silent {d['host_silent_s']:.1f} s)\""
}
s="kill -9 of the runtime, Go2 pd_setpoints"
end=$(go2_case k9 31 KILL "")
[[ "$end" == hold* ]] && line "$s" "$end (tests/go2.rs)" || bad "$s" "$end"
s="SIGSTOP of the runtime, Go2 pd_setpoints"
end=$(go2_case stop 32 STOP "")
[[ "$end" == hold* ]] && line "$s" "$end" || bad "$s" "$end"
s="kill -9 of the runtime, Go2 torque mode"
end=$(go2_case k9t 33 KILL $'actuation = "torque"\n')
[[ "$end" == torque* ]] && line "$s" "$end: the stale torque stays, why torque is not the default" || bad "$s" "$end"
s="kill -9, torque mode, firmware damps a silent host"
end=$(go2_case k9f 34 KILL $'actuation = "torque"\n' --silent-host-damp-ms 100)
[[ "$end" == damping* ]] && line "$s" "$end (tests/go2.rs)" || bad "$s" "$end"

# --- a recording whose run is killed -------------------------------------------------------
s="kill -9 of a recording run"
inst="fc-rec-$$"
"$rt" start --backend mujoco --no-camera --duration 30 --instance "$inst" \
  --policy policies/doggybot_catch_mlp.toml --record "$work/killed.mcap" >/dev/null 2>&1 &
pids+=($!)
if wait_up "$inst"; then
  sleep 4
  kill -9 "${pids[-1]}"
  wait "${pids[-1]}" 2>/dev/null || true
  out=$("$rt" replay "$work/killed.mcap" --policy policies/doggybot_catch_mlp.toml 2>&1 || true)
  rec=$(grep '^recording:' <<<"$out" || true)
  rep=$(grep '^replayed' <<<"$out" | cut -d: -f1 || true)
  if [[ "$rec" == *"up to the last complete record"* && -n "$rep" ]]; then
    line "$s" "$(cut -d' ' -f2-3 <<<"$rec") read back, not closed; $rep (tests/recording_survives.rs)"
  else
    bad "$s" "$out"
  fi
else
  bad "$s" "instance never came up"
fi

# --- a frozen policy child ------------------------------------------------------------------
s="SIGSTOP of the policy child (--isolate)"
inst="fc-frozen-$$"
"$rt" start --backend mujoco --no-camera --isolate --duration 8 --instance "$inst" \
  --report "$work/frozen" >/dev/null 2>"$work/frozen.err" &
pids+=($!)
if wait_up "$inst"; then
  sleep 2
  child=$(pgrep -f "doggy-rt task policy --instance $inst" | head -1 || true)
  [[ -n "$child" ]] && kill -STOP "$child"
  wait "${pids[-1]}" 2>/dev/null || true
  end=$(json "$work/frozen/report.json" "f\"restarted {d['restarts']['policy']}x, {d['tasks']['policy']['deadline_misses']} policy misses counted\"")
  [[ "$end" == "restarted 1x"* ]] && line "$s" "$end (tests/isolate.rs)" || bad "$s" "$end"
else
  bad "$s" "instance never came up"
fi

[[ $fails == 0 ]] || { echo "fault campaign: $fails scenario(s) failed"; exit 1; }
echo "fault campaign: every scenario ended in its safe state"
