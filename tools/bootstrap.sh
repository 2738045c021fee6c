#!/usr/bin/env bash
# Idempotent set-up of the bin_picking development environment in <repo>/.venv:
#   1. Debian packages (cmake, g++, libusb for open3d) when missing;
#   2. a virtual environment with the pinned ROS 2 Jazzy wheels and Python libraries;
#   3. bin_picking_interfaces built with cmake (rosidl) and installed into the venv prefix;
#   4. bin_picking installed into the venv, executables under .venv/lib/bin_picking/.
# Each step is skipped when its inputs have not changed since the last run (hash stamps in
# .venv/.stamps), so a second run with nothing changed takes a few seconds.
# Usage: tools/bootstrap.sh [--quiet]
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${BIN_PICKING_VENV:-$repo/.venv}"
stamps="$venv/.stamps"
quiet=0
[ "${1:-}" = "--quiet" ] && quiet=1

say() { [ "$quiet" = 1 ] || echo "[bootstrap] $*" >&2; }
hash_of() { (cd "$repo" && { find "$@" -type f ! -name '*.pyc' ! -path '*/__pycache__/*' \
  -print0 2>/dev/null || true; } | sort -z | xargs -0 -r sha256sum | sha256sum | cut -c1-16); }
stamp_ok() { [ -f "$stamps/$1" ] && [ "$(cat "$stamps/$1")" = "$2" ]; }
stamp_set() { mkdir -p "$stamps"; echo "$2" > "$stamps/$1"; }

# One bootstrap at a time per venv (parallel test runs would race in pip).
mkdir -p "$(dirname "$venv")"
exec 9>"$venv.bootstrap.lock"
flock 9

# 1. Debian packages -------------------------------------------------------------------------
apt_needed=()
for pkg in cmake g++ make libusb-1.0-0; do
  dpkg -s "$pkg" >/dev/null 2>&1 || apt_needed+=("$pkg")
done
if [ "${#apt_needed[@]}" -gt 0 ]; then
  say "installing Debian packages: ${apt_needed[*]}"
  if [ "$(id -u)" != 0 ]; then sudo=sudo; else sudo=; fi
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${apt_needed[@]}" >/dev/null
fi

# 2. virtual environment and pinned wheels -----------------------------------------------------
if [ ! -x "$venv/bin/python" ]; then
  say "creating $venv"
  python3 -m venv "$venv"
  rm -rf "$stamps"
fi
py="$venv/bin/python"
req_hash="$(hash_of requirements)"
if ! stamp_ok pip "$req_hash"; then
  say "installing pinned Python packages (about a minute on a new machine)"
  "$py" -m pip install -q --disable-pip-version-check --upgrade pip 2>&1 | grep -v '^WARNING: Location' || true
  "$py" -m pip install -q --disable-pip-version-check \
    -r "$repo/requirements/base.txt" -c "$repo/requirements/lock.txt" 2>&1 \
    | grep -v '^WARNING: Location' || true
  "$py" -c "import rclpy, numpy, scipy, sklearn, pybullet, trimesh, fcl, open3d, mplib" \
    || { echo "[bootstrap] the Python packages did not install" >&2; exit 1; }
  # The wheels' CMake files name their build machine's Python include directories.
  py_inc="$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
  np_inc="$("$py" -c 'import numpy; print(numpy.get_include())')"
  { grep -rl '/opt/python/cp311-cp311' "$venv/share" --include='*.cmake' 2>/dev/null || true; } \
    | xargs -r sed -i \
      -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$np_inc#g" \
      -e "s#/opt/python/cp311-cp311/include/python3.11#$py_inc#g"
  # numpy's include directory moves between numpy 1 (core) and 2 (_core): point every
  # generator's export at the numpy installed now (a venv made before a numpy change too)
  { grep -rlE 'site-packages/numpy/_?core/include' "$venv/share" --include='*.cmake' \
      2>/dev/null || true; } \
    | xargs -r sed -i -E "s#[^\";]*/site-packages/numpy/_?core/include#$np_inc#g"
  rm -f "$stamps/interfaces" "$stamps/package"
  stamp_set pip "$req_hash"
fi

# 3. bin_picking_interfaces --------------------------------------------------------------------
if_hash="$(hash_of bin_picking_interfaces)"
if ! stamp_ok interfaces "$if_hash" \
    || ! "$py" -c "import bin_picking_interfaces.srv" 2>/dev/null; then
  say "building bin_picking_interfaces (cmake + rosidl, about 20 s)"
  build="$venv/build/bin_picking_interfaces"
  rm -rf "$build"
  log="$venv/build/interfaces.log"
  mkdir -p "$build"
  if ! (export AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv" PATH="$venv/bin:$PATH"
        cmake -S "$repo/bin_picking_interfaces" -B "$build" \
          -DCMAKE_INSTALL_PREFIX="$venv" -DCMAKE_PREFIX_PATH="$venv" \
          -DPython3_EXECUTABLE="$py" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release \
        && cmake --build "$build" -j "$(nproc)" && cmake --install "$build") >"$log" 2>&1; then
    tail -40 "$log" >&2
    echo "[bootstrap] building bin_picking_interfaces failed; full log: $log" >&2
    exit 1
  fi
  "$py" -c "from bin_picking_interfaces.srv import PlanGrasps; \
from bin_picking_interfaces.action import EmptyBasket" \
    || { echo "[bootstrap] bin_picking_interfaces does not import" >&2; exit 1; }
  stamp_set interfaces "$if_hash"
fi

# 4. bin_picking -------------------------------------------------------------------------------
pkg_hash="$(hash_of setup.py setup.cfg package.xml resource config scripts launch bin_picking \
  haf_grasping locomo_grasping basket_detector executive robot_driver)"
if ! stamp_ok package "$pkg_hash"; then
  say "installing bin_picking into the venv"
  rm -rf "$repo/build/lib" "$repo/bin_picking.egg-info"
  "$py" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation \
    --force-reinstall "$repo" 2>&1 | grep -v '^WARNING: Location' || true
  rm -rf "$repo/build" "$repo/bin_picking.egg-info"
  # launchers run with the venv's interpreter even when the venv is not activated
  sed -i "1s|^#!.*python.*$|#!$py|" "$venv"/lib/bin_picking/*
  # the Fast DDS profile tools/env.sh points interactive shells at (UDP only, short lease)
  "$py" -m bin_picking.executive.dds_profile "$venv/share/bin_picking/fastdds_profile.xml" \
    >/dev/null
  [ -x "$venv/lib/bin_picking/robot_driver" ] \
    || { echo "[bootstrap] bin_picking executables are missing from lib/bin_picking" >&2; exit 1; }
  stamp_set package "$pkg_hash"
fi
say "ready: source $repo/tools/env.sh"
