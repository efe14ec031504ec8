#!/usr/bin/env bash
# Run one command inside the project's environment, without relying on a login shell:
#   1. the network defaults (loopback-only DDS discovery, a fixed domain) unless already set;
#   2. the venv .venv/ (if it exists): its bin/ first on PATH, and its prefix on
#      AMENT_PREFIX_PATH so the ament index also finds the ROS packages installed as wheels
#      (rclpy, std_msgs, ...), as /opt/ros/jazzy would provide them;
#   3. the colcon overlay ros2_ws/install/setup.bash (unless --venv-only), which prepends the
#      workspace packages to AMENT_PREFIX_PATH, PYTHONPATH, ...
# Then it execs the command.
#
# Usage: scripts/ws-env.sh [--venv-only] COMMAND [ARG...]
#   --venv-only  skip step 3 (the Makefile builds this way so that colcon never sees a
#                stale overlay of the workspace it is building).
# With an apt install, source /opt/ros/jazzy/setup.bash before calling this script.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

overlay=1
if [[ ${1:-} == --venv-only ]]; then
  overlay=0
  shift
fi
if (($# == 0)); then
  echo 'usage: scripts/ws-env.sh [--venv-only] COMMAND [ARG...]' >&2
  exit 2
fi

export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"

venv="$repo/.venv"
if [[ -x $venv/bin/python ]]; then
  export VIRTUAL_ENV="$venv"
  export PATH="$venv/bin:$PATH"
  unset PYTHONHOME
  # Only for running things: colcon warns about a prefix without local_setup.* files.
  if ((overlay)) && [[ -d $venv/share/ament_index/resource_index ]] &&
    [[ ":${AMENT_PREFIX_PATH:-}:" != *":$venv:"* ]]; then
    export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$venv"
  fi
fi

if ((overlay)); then
  setup="$repo/ros2_ws/install/setup.bash"
  if [[ -f $setup ]]; then
    # colcon's generated scripts read variables that may be unset.
    set +u
    # shellcheck disable=SC1090
    source "$setup"
    set -u
  else
    echo "ws-env.sh: $setup not found (run 'make build'); continuing without the overlay" >&2
  fi
fi

exec "$@"
