#!/usr/bin/env bash
# Create .venv (Python 3.11) on first use and install the pinned requirements plus the three packages (editable).
# A second run with nothing changed costs well under a second: a stamp keyed on the hash of requirements.txt and the
# packages' setup files decides whether pip runs at all.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv
STAMP="$VENV/.avplug-stamp"

# system packages: open3d's wheel links libusb-1.0
missing=()
# no grep -q: with pipefail, grep's early exit would SIGPIPE ldconfig and read as 'missing'
if ! ldconfig -p 2>/dev/null | grep 'libusb-1.0.so.0' >/dev/null; then missing+=(libusb-1.0-0); fi
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "bootstrap: installing system packages: ${missing[*]}" >&2
    apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "bootstrap: missing system packages; run: sudo apt-get install -y ${missing[*]}" >&2
    exit 1
  fi
fi

PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null && "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      PY=$cand; break
    fi
  done
fi
if [ -z "$PY" ]; then echo "bootstrap: Python 3.11 is required (the ROS 2 Jazzy wheels are cp311); install python3.11" >&2; exit 1; fi

key=$(cat requirements.txt */setup.py */setup.cfg | sha256sum | cut -d' ' -f1)
if [ -x "$VENV/bin/python" ] && [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$key" ]; then exit 0; fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "bootstrap: creating $VENV with $PY" >&2
  "$PY" -m venv "$VENV"
fi
echo "bootstrap: installing requirements into $VENV (first run takes a few minutes)" >&2
"$VENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip "setuptools<80" wheel
"$VENV/bin/python" -m pip install -q --disable-pip-version-check -r requirements.txt
"$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation --config-settings editable_mode=compat \
  -e ./avplug_msgs_py -e ./avplug_nodes -e ./sim_bridge
echo "$key" > "$STAMP"
# compile the numba kernels once into the cache that run_graph.sh and the test suite share, instead of in every
# process that starts before the first one has written it (sim_bridge/sim_bridge/warm_jit.py)
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.numba_cache}"
if ! "$VENV/bin/python" -m sim_bridge.warm_jit 2>&1 | grep -v '^pybullet build time' >&2; then
  echo "bootstrap: warming the numba cache failed (an in-process episode crashed: a bug, see above)" >&2
  exit 1
fi
echo "bootstrap: $VENV ready" >&2
