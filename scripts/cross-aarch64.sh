#!/usr/bin/env bash
# Cross-builds doggy-rt for aarch64 (the Go2's computer: a Jetson Orin NX) with Debian 12's
# multiarch arm64 packages, and runs unit tests of the core crates under qemu-user.
#
#   ./scripts/cross-aarch64.sh            # build the doggy-rt binary + run the unit tests
#   ./scripts/cross-aarch64.sh --no-test  # build only
#
# What it installs (here only: CI does not run this script, so CI stays fast): the arm64
# architecture in dpkg, qemu-user, the aarch64 cross gcc, and the arm64 builds of the C
# libraries the crates link (MuJoCo, OpenCV core + imgproc, CycloneDDS, EGL/GL); the Rust
# standard library for aarch64-unknown-linux-gnu (rustup). Host tools stay the host's:
# Cyclone's idlc generates C from the IDL, clang parses OpenCV's headers.
# Output: $CARGO_TARGET_DIR/aarch64-unknown-linux-gnu/release/doggy-rt (default target dir
# /var/cache/doggy-rt/target-aarch64) and cross-out/summary.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
run_tests=1
[ "${1:-}" = "--no-test" ] && run_tests=0

target=aarch64-unknown-linux-gnu
export CARGO_TARGET_DIR=${CROSS_TARGET_DIR:-/var/cache/doggy-rt/target-aarch64}
out=cross-out
mkdir -p "$out" "$CARGO_TARGET_DIR"

as_root=()
if [ "$(id -u)" -ne 0 ]; then
  command -v sudo >/dev/null || { echo "cross: need root (or sudo) to install packages" >&2; exit 1; }
  as_root=(sudo)
fi
export DEBIAN_FRONTEND=noninteractive

# 1. Packages: host cross tools + the arm64 -dev packages (all Multi-Arch: same in Debian 12,
# so they install beside the amd64 ones without replacing anything).
if ! dpkg --print-foreign-architectures | grep -qx arm64; then
  echo "cross: adding the arm64 architecture to dpkg"
  "${as_root[@]}" dpkg --add-architecture arm64
  "${as_root[@]}" apt-get update -qq
fi
packages=(
  qemu-user                                   # runs the aarch64 test binaries here
  libc6:arm64                                 # the target libc and loader qemu runs them with
  gcc-aarch64-linux-gnu g++-aarch64-linux-gnu  # linker and C/C++ compiler for the target
  libmujoco-dev:arm64
  libopencv-core-dev:arm64 libopencv-imgproc-dev:arm64
  cyclonedds-dev:arm64
  libegl-dev:arm64 libgl-dev:arm64
  libstdc++-12-dev:arm64                      # OpenCV's C++ headers for the target
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "cross: installing ${missing[*]}"
  # Refuse anything that would remove a host package (a multiarch conflict).
  if "${as_root[@]}" apt-get install -s --no-install-recommends "${missing[@]}" | grep -q '^Remv'; then
    echo "cross: installing ${missing[*]} would remove host packages:" >&2
    "${as_root[@]}" apt-get install -s --no-install-recommends "${missing[@]}" | grep '^Remv' >&2
    exit 1
  fi
  "${as_root[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
rustup target list --installed | grep -qx "$target" || rustup target add "$target"

# 2. The toolchain for the target.
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export CXX_aarch64_unknown_linux_gnu=aarch64-linux-gnu-g++
export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
# The arm64 dynamic loader and libc under qemu: the multiarch libc6:arm64 (`-L /`, loader
# /lib/ld-linux-aarch64.so.1), not the cross toolchain's copy in /usr/aarch64-linux-gnu:
# under qemu-user that one hangs the first time a program starts a thread (seen with
# qemu 7.2 and 10.0 on this machine kind; a plain C pthread_create is enough).
qemu=(qemu-aarch64 -L /)
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L /"
export PKG_CONFIG_ALLOW_CROSS=1
export PKG_CONFIG_LIBDIR=/usr/lib/aarch64-linux-gnu/pkgconfig:/usr/share/pkgconfig
# OpenCV: the two modules doggy-perception uses, no pkg-config probing of all of them.
export OPENCV_LINK_LIBS=opencv_core,opencv_imgproc
export OPENCV_LINK_PATHS=/usr/lib/aarch64-linux-gnu
export OPENCV_INCLUDE_PATHS=/usr/include/opencv4,/usr/include/aarch64-linux-gnu/opencv4
export OPENCV_DISABLE_PROBES=pkg_config,cmake,vcpkg_cmake,vcpkg
export BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu="--target=aarch64-linux-gnu -I/usr/include/aarch64-linux-gnu"

# 3. Build the binary.
echo "cross: building doggy-rt for $target (release; first build ~15 min on 2 cores)"
start=$(date +%s)
cargo build --release --target "$target" -p doggy-rt 2>&1 | tail -n 3
bin="$CARGO_TARGET_DIR/$target/release/doggy-rt"
build_s=$(($(date +%s) - start))
file_info=$(file -b "$bin")
echo "cross: $bin: $file_info"
version=$("${qemu[@]}" "$bin" --version)
echo "cross: under qemu-aarch64: $version"
config_ok=$("${qemu[@]}" "$bin" default-config | grep -c '^\[schedule.pd\]' || true)

# 3b. The whole runtime on aarch64: a 3 s lockstep run with the shipped policy, its trace hash
# (compare with the host's: `doggy-rt start --backend mujoco --lockstep --duration 3
# --no-camera --policy policies/doggybot_catch_mlp.toml`).
policy=policies/doggybot_catch_mlp.toml
[ -f policies/doggybot_catch_mlp.onnx ] || policy=policies/doggybot_mlp.toml
"${qemu[@]}" "$bin" start --backend mujoco --lockstep --duration 3 --no-camera --policy "$policy" \
  --instance "cross$$" --report "$out/lockstep" >"$out/lockstep.txt" 2>&1
trace=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['trace_hash'])" "$out/lockstep/report.json")
echo "cross: 3 s lockstep under qemu-aarch64 ($policy): trace hash $trace"

# 4. Unit tests under qemu-user: the crates a robot run rests on.
summary="$out/summary.txt"
{
  echo "doggy-rt cross build for $target, $(date -u +%FT%TZ), host $(uname -m), $(nproc) cores"
  echo "binary: $bin ($(du -h "$bin" | cut -f1)), built in ${build_s} s: $file_info"
  echo "qemu-aarch64 $bin --version: $version; default-config prints [schedule.pd]: $config_ok"
  echo "3 s lockstep run under qemu-aarch64 ($policy): trace hash $trace"
} >"$summary"
if ((run_tests)); then
  crates=(doggy-contract doggy-sched doggy-safety doggy-policy doggy-go2 doggy-hal doggy-hal-conformance doggy-pd)
  echo "cross: unit tests under qemu-aarch64: ${crates[*]}"
  args=()
  for c in "${crates[@]}"; do args+=(-p "$c"); done
  # --lib: each crate's unit tests (its own module tests, the go2 wire format and CRC among
  # them); DDS tests talk over lo inside the emulated process like on the robot.
  log="$out/tests.txt"
  if cargo test --release --target "$target" "${args[@]}" --lib 2>&1 | tee "$log" | grep -E '^(test result|running|error)'; then
    status=ok
  else
    status=FAILED
  fi
  passed=$(grep -Eo '[0-9]+ passed' "$log" | awk '{s+=$1} END {print s+0}')
  failed=$(grep -Eo '[0-9]+ failed' "$log" | awk '{s+=$1} END {print s+0}')
  echo "unit tests under qemu-aarch64 (${crates[*]}, --lib): $passed passed, $failed failed: $status" >>"$summary"
  cat "$summary"
  [ "$status" = ok ]
else
  cat "$summary"
fi
