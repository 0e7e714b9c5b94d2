#!/usr/bin/env bash
# Run the test suite in the project environment, isolated from other ROS 2
# graphs on this machine. Expects scripts/setup.sh to have run (make test
# does that). Extra arguments go to pytest, e.g. scripts/test.sh -k kinematics
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

# shellcheck disable=SC1091
source scripts/env.sh

# The real ros2 CLI and ros2 launch for test/nodes/test_cli.py, from ../shared/tools
# where it exists (without it those tests skip, saying so).  Installed once per
# venv: a stamp of the installer and its sources skips it afterwards.
ros2_tools() {
    local tools="$ROOT/../shared/tools" stamp="$VIRTUAL_ENV/.hexapod_ros2_tools.sha256" sum
    [ -x "$tools/install-ros2-tools.sh" ] || return 0
    sum="$(cat "$tools/install-ros2-tools.sh" "$tools"/*.tar.gz | sha256sum | cut -d' ' -f1)"
    installed() {
        [ -x "$VIRTUAL_ENV/bin/ros2" ] && [ -f "$VIRTUAL_ENV/opt/composition_interfaces/setup.bash" ] \
            && [ "$(cat "$stamp" 2>/dev/null)" = "$sum" ]
    }
    installed && return 0
    (   # one installer at a time per venv (parallel test runs share it)
        flock 9
        installed && exit 0
        echo "test: installing the ros2 CLI and ros2 launch into $VIRTUAL_ENV (once)"
        if [ -f "$VIRTUAL_ENV/opt/composition_interfaces/local_setup.bash" ]; then
            set +u   # its launch_ros check imports composition_interfaces
            # shellcheck disable=SC1091
            . "$VIRTUAL_ENV/opt/composition_interfaces/local_setup.bash"
            set -u
        fi
        # built with no workspace sourced: the venv's files must not name this checkout
        env -u COLCON_PREFIX_PATH AMENT_PREFIX_PATH="$VIRTUAL_ENV" \
            bash "$tools/install-ros2-tools.sh" --launch
        echo "$sum" >"$stamp"
    ) 9>"$VIRTUAL_ENV/.hexapod_ros2_tools.lock"
}
ros2_tools || echo "test: WARNING: the ros2 CLI install failed (see above): its tests skip" >&2
# shellcheck disable=SC1091
source scripts/env.sh        # again: composition_interfaces on the paths

# A fresh DDS domain per run (1..101; 0 is everyone's default), or the one
# HEXAPOD_TEST_DOMAIN_ID names (parallel runs on one machine pick distinct ones).
ROS_DOMAIN_ID=${HEXAPOD_TEST_DOMAIN_ID:-$(( (RANDOM ^ $$) % 101 + 1 ))}
export ROS_DOMAIN_ID
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_PYTHON_CHECK_FIELDS=1
TEST_TMP="$(mktemp -d "${TMPDIR:-/tmp}/hexapod_control-test.XXXXXX")"
export ROS_LOG_DIR="$TEST_TMP/ros_log"
export HEXAPOD_TEST_TMP="$TEST_TMP"
mkdir -p "$ROS_LOG_DIR"
cleanup() {
    # Remove the Fast DDS shared-memory segments that no live process uses
    # (left behind by processes killed hard), then the temp dir.
    fastdds shm clean >/dev/null 2>&1 || true
    rm -rf "$TEST_TMP"
}
trap cleanup EXIT

echo "test: ROS_DOMAIN_ID=$ROS_DOMAIN_ID ROS_LOG_DIR=$ROS_LOG_DIR"

set +e
# no path here: pytest.ini's testpaths (test/) unless the arguments name files
python -m pytest -q --timeout="${PYTEST_TIMEOUT:-600}" "$@"
rc=$?
set -e

if [ "$rc" -eq 5 ]; then
    echo "test: pytest collected no tests: failing" >&2
    exit 1
fi
exit "$rc"
