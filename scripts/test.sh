#!/usr/bin/env bash
# Run the test suite in the project environment, isolated from other ROS 2
# graphs on this machine. Expects scripts/setup.sh to have run (make test
# does that). Extra arguments go to pytest, e.g. scripts/test.sh -k kinematics
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

# shellcheck disable=SC1091
source scripts/env.sh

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
python -m pytest test/ -q --timeout="${PYTEST_TIMEOUT:-600}" "$@"
rc=$?
set -e

if [ "$rc" -eq 5 ]; then
    echo "test: pytest collected no tests: failing" >&2
    exit 1
fi
exit "$rc"
