#!/usr/bin/env bash
# Idempotent project set-up: (re)creates .venv when requirements change, then
# (re)builds the colcon install tree when package sources change.
# Fast no-op when nothing changed. Usage: scripts/setup.sh [--force]
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

PYTHON="${PYTHON:-python3}"
VENV="$ROOT/.venv"
FORCE=0
[ "${1:-}" = "--force" ] && FORCE=1

say() { printf 'setup: %s\n' "$*"; }

hash_files() {  # sha256 over names + contents of the given files (sorted)
    LC_ALL=C sort -z | xargs -0 -r sha256sum | sha256sum | cut -d' ' -f1
}

# ---------------------------------------------------------------- venv ----
REQ_FILES=(requirements.txt)
[ -f requirements.lock ] && REQ_FILES+=(requirements.lock)
req_hash="$( { printf '%s\n' "$("$PYTHON" -c 'import sys; print(sys.version)')"; \
               cat "${REQ_FILES[@]}"; } | sha256sum | cut -d' ' -f1)"
venv_stamp="$VENV/.hexapod_requirements.sha256"

if [ "$FORCE" = 1 ] || [ ! -x "$VENV/bin/python" ] || [ ! -f "$venv_stamp" ] \
        || [ "$(cat "$venv_stamp")" != "$req_hash" ]; then
    t0=$SECONDS
    say "creating $VENV"
    rm -rf "$VENV"
    "$PYTHON" -m venv "$VENV"
    say "installing pinned requirements (log: .venv/pip-install.log)"
    pip_args=(install --no-input --disable-pip-version-check -r requirements.txt)
    [ -f requirements.lock ] && pip_args+=(-c requirements.lock)
    if ! "$VENV/bin/python" -m pip "${pip_args[@]}" >"$VENV/pip-install.log" 2>&1; then
        grep -v 'is ignored: it is neither a file nor a directory' "$VENV/pip-install.log" | tail -n 30 >&2
        say "pip install FAILED" >&2
        exit 1
    fi
    "$VENV/bin/python" -c "import rclpy, numpy, yaml, mcap, rosbags, matplotlib, catkin_pkg; \
from geometry_msgs.msg import PoseStamped; from sensor_msgs.msg import JointState; \
from diagnostic_msgs.msg import DiagnosticArray; from trajectory_msgs.msg import JointTrajectory; \
from visualization_msgs.msg import MarkerArray; from std_srvs.srv import Trigger"
    echo "$req_hash" >"$venv_stamp"
    say "venv ready ($((SECONDS - t0)) s)"
else
    say "venv up to date"
fi

# --------------------------------------------------------------- build ----
# Hash of every input of the colcon build (paths + contents); any change,
# addition or removal triggers a clean rebuild of the package.
build_inputs=()
for p in package.xml setup.py setup.cfg LICENSE hexapod_control config msg_configs launch resource; do
    if [ -e "$p" ]; then build_inputs+=("$p"); fi
done
src_hash="$( { printf '%s\n' "$req_hash" "${build_inputs[@]}"; \
    find "${build_inputs[@]}" \( -name __pycache__ -o -name '*.egg-info' \) -prune \
        -o -type f ! -name '*.py[co]' -print0 | hash_files; } | sha256sum | cut -d' ' -f1)"
build_stamp="$ROOT/build/.hexapod_build.sha256"

if [ "$FORCE" = 1 ] || [ ! -f "$build_stamp" ] || [ "$(cat "$build_stamp")" != "$src_hash" ] \
        || [ ! -f "$ROOT/install/setup.bash" ]; then
    t0=$SECONDS
    say "colcon build (log: log/latest_build)"
    # A plain (non-symlink) colcon build never removes files deleted from the
    # sources (setuptools' build/lib and install/ keep them): start clean.
    rm -rf build/hexapod_control install/hexapod_control
    # shellcheck disable=SC1091
    if ! ( set +u; . "$VENV/bin/activate"; \
           colcon --log-base log build --base-paths . --build-base build \
               --install-base install >"$VENV/colcon-build.log" 2>&1 ); then
        tail -n 40 "$VENV/colcon-build.log" >&2
        say "colcon build FAILED" >&2
        exit 1
    fi
    mkdir -p build
    echo "$src_hash" >"$build_stamp"
    say "build ready ($((SECONDS - t0)) s)"
else
    say "build up to date"
fi
