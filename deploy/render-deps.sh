#!/usr/bin/env bash
# The Debian package that `learner eval --video` (python -m acr_actor render) needs to draw
# headless: OSMesa, MuJoCo's software OpenGL (libosmesa6). Installed once when missing and this
# runs as root with apt-get; otherwise it says what to install and exits 1. deploy/test.sh runs
# it before the tests (one install per CI run).
#
#   deploy/render-deps.sh
set -euo pipefail
have() { ldconfig -p 2>/dev/null | grep -q 'libOSMesa\.so'; }
if have; then
  exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  exec 9>/tmp/acr-render-deps.lock
  flock 9
  have || { apt-get install -y -q --no-install-recommends libosmesa6 >&2 || { apt-get update -q >&2 && apt-get install -y -q --no-install-recommends libosmesa6 >&2; }; }
  have && exit 0
fi
echo "render-deps: libOSMesa is missing: install Debian's libosmesa6 (apt-get install libosmesa6), or use MUJOCO_GL=egl with libegl1 and libegl-mesa0" >&2
exit 1
