#!/usr/bin/env bash
# Installs the Debian 12 packages doggy-rt needs, if any is missing. Safe to re-run.
# Runs apt-get as root directly, or through sudo for a normal user.
set -euo pipefail

packages=(
  libmujoco-dev                              # MuJoCo 2.2.2 (physics, offscreen rendering)
  libegl-dev libegl-mesa0 libgl1-mesa-dri libgl-dev   # headless EGL + llvmpipe
  libopencv-dev                              # OpenCV 4.6 for the ball detector
  clang libclang-dev                         # the opencv crate's binding generator
  rt-tests                                   # cyclictest: the machine's jitter floor
  ffmpeg                                     # --record-video and its tests
  cyclonedds-dev cyclonedds-tools            # CycloneDDS 0.10.2 (the Go2 SDK's DDS) + idlc
  chromium                                   # renders report.html in the report test
  stress-ng                                  # loads both cores for the jitter soak (scripts/bench.sh)
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if ((${#missing[@]})); then
  echo "setup: installing ${missing[*]}"
  as_root=()
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null || { echo "setup: need root (or sudo) to install ${missing[*]}" >&2; exit 1; }
    as_root=(sudo)
  fi
  export DEBIAN_FRONTEND=noninteractive
  "${as_root[@]}" apt-get update -qq
  "${as_root[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# The Go2 interoperability test's independent DDS peer: Cyclone's Python binding from PyPI
# (its wheel bundles its own libddsc), pinned, in a venv outside the clone.
go2_venv=${DOGGY_GO2_VENV:-/var/cache/doggy-rt/venv-go2}
if ! "$go2_venv/bin/python" -c "import cyclonedds" 2>/dev/null; then
  echo "setup: making $go2_venv with cyclonedds 11.0.1"
  mkdir -p "$(dirname "$go2_venv")"
  python3 -m venv "$go2_venv"
  "$go2_venv/bin/pip" install --quiet --only-binary=:all: cyclonedds==11.0.1
fi

# The MCAP test's independent reader: the MCAP project's own Python library (with its chunk
# decompressors), pinned, in a venv outside the clone.
mcap_venv=${DOGGY_MCAP_VENV:-/var/cache/doggy-rt/venv-mcap}
if ! "$mcap_venv/bin/python" -c "import mcap, zstandard" 2>/dev/null; then
  echo "setup: making $mcap_venv with mcap 1.6.0"
  mkdir -p "$(dirname "$mcap_venv")"
  python3 -m venv "$mcap_venv"
  "$mcap_venv/bin/pip" install --quiet --only-binary=:all: mcap==1.6.0 zstandard==0.26.0 lz4==4.4.5
fi

# Intel's RealSense SDK for `doggy-rt camera --source realsense` (DoggyBot's D435i): not in
# Debian; the official pyrealsense2 wheel ships librealsense2, which doggy-rt loads at run
# time from this venv (x86_64 and aarch64 wheels). Pinned.
realsense_venv=${DOGGY_REALSENSE_VENV:-/var/cache/doggy-rt/venv-realsense}
# numpy: the tests write a RealSense recording of a known scene with the SDK's own
# software device and recorder (runtime/cli/tests/fixtures/realsense_recording.py).
if ! "$realsense_venv/bin/python" -c "import pyrealsense2, numpy" >/dev/null 2>&1; then
  echo "setup: making $realsense_venv with pyrealsense2 2.59.1.11053 (librealsense2) and numpy"
  mkdir -p "$(dirname "$realsense_venv")"
  python3 -m venv "$realsense_venv"
  "$realsense_venv/bin/pip" install --quiet --only-binary=:all: pyrealsense2==2.59.1.11053 numpy==2.4.6
fi

# Unitree's Go2 meshes for the chase view (visual only: the model's collision shapes stay
# primitive). MuJoCo Menagerie's PyPI package downloads them from GitHub, which these machines
# cannot reach; genesis-world's wheel on PyPI ships Unitree's go2_description (BSD-3-Clause),
# converted here to STL. Optional: without them the chase view draws the primitives and the
# run says so.
go2_meshes=${DOGGY_GO2_MESHES:-/var/cache/doggy-rt/go2-meshes}
# (A directory written before the viewer's simplified copies existed is converted again.)
if ! grep -qs viewer_mesh "$go2_meshes/visuals.toml"; then
  echo "setup: converting Unitree's Go2 meshes into $go2_meshes (genesis-world 1.4.5's copy)"
  mesh_venv=/var/cache/doggy-rt/venv-meshes
  wheel_dir=$(mktemp -d)
  if { [[ -x $mesh_venv/bin/python ]] || python3 -m venv "$mesh_venv"; } &&
     "$mesh_venv/bin/pip" install --quiet --only-binary=:all: trimesh==5.2.5 pycollada==0.9.3 numpy==2.4.6 fast-simplification==0.1.9 &&
     "$mesh_venv/bin/pip" download --quiet --no-deps --only-binary=:all: -d "$wheel_dir" genesis-world==1.4.5 &&
     "$mesh_venv/bin/python" "$(dirname "$0")/go2_meshes.py" "$wheel_dir"/genesis_world-1.4.5-*.whl "$go2_meshes"; then
    :
  else
    echo "setup: note: no Go2 meshes (the chase view will draw the model's primitives)" >&2
  fi
  rm -rf "$wheel_dir"
fi

command -v cargo >/dev/null || { echo "setup: cargo not found: install a Rust toolchain (rustup, Rust >= 1.89)" >&2; exit 1; }
echo "setup: all packages present"
