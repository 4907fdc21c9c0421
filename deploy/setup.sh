#!/usr/bin/env bash
# Set-up step: make MuJoCo 3.17.0 available to the build without a hand-made install.
#
# Takes `libmujoco.so.3.17.0` out of the pinned `mujoco==3.17.0` wheel (checksums verified) and
# keeps it in the ignored project-local folder `.mujoco/lib/`, which `.cargo/config.toml` points
# mujoco-rs at and which `actors/build.rs` puts on the `actor` binary's rpath (only `actors`
# links MuJoCo). Idempotent: when the library is already there with the right checksum it
# returns at once.
#
# An existing MuJoCo 3.17.0 instead of the wheel: ACR_MUJOCO_LIB=/path/to/mujoco-3.17.0/lib
# (its folder, or the libmujoco.so.3.17.0 file itself). The library is copied into .mujoco/lib
# after its version is checked (mj_versionString, through Python's ctypes where python3 is
# there); nothing is fetched.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
lib_dir="$root/.mujoco/lib"
so_name="libmujoco.so.3.17.0"
# The one wheel we take the library from: CPython 3.11, manylinux 2.28, x86_64.
wheel_name="mujoco-3.17.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl"
wheel_sha256="d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874"
so_sha256="23496b023ee80fb61ab71167e94bc649f9941710fde96b18bb8204fb332523ad"

fail() { echo "deploy/setup.sh: mujoco set-up failed: $*" >&2; exit 1; }

if [ "$(uname -s)-$(uname -m)" != "Linux-x86_64" ]; then
  fail "only Linux x86_64 is supported (found $(uname -s)-$(uname -m))"
fi

if [ -n "${ACR_MUJOCO_LIB:-}" ]; then
  src="$ACR_MUJOCO_LIB"
  [ -d "$src" ] && src="$src/$so_name"
  [ -f "$src" ] || fail "ACR_MUJOCO_LIB=$ACR_MUJOCO_LIB: there is no $so_name there (give MuJoCo 3.17.0's lib/ folder or the library file)"
  if command -v python3 >/dev/null; then
    version=$(python3 -c 'import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
lib.mj_versionString.restype = ctypes.c_char_p
print(lib.mj_versionString().decode())' "$src" 2>/dev/null) || fail "ACR_MUJOCO_LIB: $src is not a loadable MuJoCo library"
    [ "$version" = "3.17.0" ] || fail "ACR_MUJOCO_LIB: $src is MuJoCo $version; this build needs 3.17.0"
  fi
  if [ -f "$lib_dir/$so_name" ] && [ -L "$lib_dir/libmujoco.so" ] && cmp -s "$src" "$lib_dir/$so_name"; then exit 0; fi
  mkdir -p "$lib_dir"
  install -m 0755 "$src" "$lib_dir/.$so_name.tmp"
  mv -f "$lib_dir/.$so_name.tmp" "$lib_dir/$so_name"
  ln -sfn "$so_name" "$lib_dir/libmujoco.so"
  echo "deploy/setup.sh: MuJoCo 3.17.0 from $src is in $lib_dir" >&2
  exit 0
fi

have_lib() {
  [ -f "$lib_dir/$so_name" ] && [ -L "$lib_dir/libmujoco.so" ] &&
    echo "$so_sha256  $lib_dir/$so_name" | sha256sum --check --status -
}
if have_lib; then exit 0; fi

command -v python3 >/dev/null || fail "python3 is needed to fetch the mujoco wheel with pip, and it is not on PATH"
python3 -m pip --version >/dev/null 2>&1 || fail "pip is needed to fetch the mujoco wheel (python3 -m pip does not run)"

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
echo "deploy/setup.sh: fetching mujoco==3.17.0 with pip (one time)" >&2
if ! python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --platform manylinux_2_28_x86_64 --python-version 3.11 --implementation cp --abi cp311 \
    mujoco==3.17.0 -d "$tmp" >"$tmp/pip.log" 2>&1; then
  cat "$tmp/pip.log" >&2
  fail "step 'pip download mujoco==3.17.0' failed: is the Python package registry reachable?"
fi
[ -f "$tmp/$wheel_name" ] || fail "pip did not produce the expected wheel $wheel_name (got: $(ls "$tmp"))"
echo "$wheel_sha256  $tmp/$wheel_name" | sha256sum --check --status - ||
  fail "checksum of $wheel_name does not match the pinned sha256 $wheel_sha256"

python3 - "$tmp/$wheel_name" "$tmp" <<'PY' || fail "could not unpack mujoco/$so_name from the wheel"
import sys, zipfile
with zipfile.ZipFile(sys.argv[1]) as z:
    z.extract("mujoco/libmujoco.so.3.17.0", sys.argv[2])
PY
echo "$so_sha256  $tmp/mujoco/$so_name" | sha256sum --check --status - ||
  fail "checksum of $so_name does not match the pinned sha256 $so_sha256"

mkdir -p "$lib_dir"
# Move into place atomically so an interrupted set-up never leaves a half-written library.
install -m 0755 "$tmp/mujoco/$so_name" "$lib_dir/.$so_name.tmp"
mv -f "$lib_dir/.$so_name.tmp" "$lib_dir/$so_name"
ln -sfn "$so_name" "$lib_dir/libmujoco.so"
echo "deploy/setup.sh: MuJoCo 3.17.0 is in $lib_dir" >&2
