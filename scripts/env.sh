# shellcheck shell=bash
# Source this file (bash) to enter the project environment:
#     source scripts/env.sh
# It activates .venv, sources the colcon install tree and sets the ROS 2
# variables the PyPI-wheel Jazzy needs. Run scripts/setup.sh (or `make setup`)
# first. Safe to source under `set -euo pipefail` and more than once.

_hc_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

if [ ! -x "$_hc_root/.venv/bin/python" ]; then
    echo "env.sh: $_hc_root/.venv missing; run scripts/setup.sh (make setup) first" >&2
    unset _hc_root
    return 1
fi

# colcon's setup scripts and venv's activate read unset variables
# (COLCON_TRACE, COLCON_CURRENT_PREFIX, PS1 ...): relax `set -u` around them.
case $- in *u*) _hc_had_u=1; set +u ;; *) _hc_had_u=0 ;; esac

# shellcheck disable=SC1091
VIRTUAL_ENV_DISABLE_PROMPT=1 . "$_hc_root/.venv/bin/activate"

if [ -f "$_hc_root/install/setup.bash" ]; then
    # shellcheck disable=SC1091
    . "$_hc_root/install/setup.bash"
else
    echo "env.sh: $_hc_root/install/setup.bash missing; run scripts/setup.sh" >&2
fi

# ros2 launch (when ../shared/tools/install-ros2-tools.sh --launch installed it:
# scripts/test.sh does) imports composition_interfaces, built into the venv.
# Its local_setup.bash: that prefix alone (setup.bash would also source the
# workspaces that were sourced when it was built).
if [ -f "$VIRTUAL_ENV/opt/composition_interfaces/local_setup.bash" ]; then
    # shellcheck disable=SC1091
    . "$VIRTUAL_ENV/opt/composition_interfaces/local_setup.bash"
fi

# The package's console scripts (bringup, target, monitor, ...; what `ros2 run
# hexapod_control <exe>` runs) by name.
_hc_lib="$_hc_root/install/hexapod_control/lib/hexapod_control"
case ":$PATH:" in
    *":$_hc_lib:"*) ;;
    *) export PATH="$_hc_lib:$PATH" ;;
esac
unset _hc_lib

# The venv is itself an ament prefix (message packages, rmw, ...), but nothing
# puts it on AMENT_PREFIX_PATH, so ament_index lookups of wheel packages fail.
case ":${AMENT_PREFIX_PATH:-}:" in
    *":$VIRTUAL_ENV:"*) ;;
    *) export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$VIRTUAL_ENV" ;;
esac

export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"

# matplotlib needs a writable config/cache dir; keep it out of $HOME.
if [ -z "${MPLCONFIGDIR:-}" ]; then
    export MPLCONFIGDIR="${TMPDIR:-/tmp}/hexapod_control-mpl-$(id -u)"
fi
mkdir -p "$MPLCONFIGDIR"
export MPLBACKEND="${MPLBACKEND:-Agg}"

export HEXAPOD_CONTROL_ROOT="$_hc_root"

[ "$_hc_had_u" = 1 ] && set -u
unset _hc_root _hc_had_u
return 0 2>/dev/null || true
