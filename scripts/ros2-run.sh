#!/usr/bin/env bash
# Stand-in for `ros2 run PACKAGE EXECUTABLE [ARG...]` where the ros2 CLI is not installed (the
# PyPI wheels do not ship it). It resolves the executable exactly as ros2run does: the ament
# index prefix of PACKAGE + lib/PACKAGE/EXECUTABLE. Call it inside scripts/ws-env.sh.
set -euo pipefail

if (($# < 2)); then
  echo 'usage: scripts/ros2-run.sh PACKAGE EXECUTABLE [ARG...]' >&2
  exit 2
fi
package="$1"
executable="$2"
shift 2

prefix="$(python3 -c 'import sys
from ament_index_python.packages import PackageNotFoundError, get_package_prefix
try:
    print(get_package_prefix(sys.argv[1]))
except PackageNotFoundError:
    sys.exit(f"ros2-run.sh: package {sys.argv[1]!r} not found in the ament index"
             " (is the workspace built and sourced?)")' "$package")"
path="$prefix/lib/$package/$executable"
if [[ ! -x $path ]]; then
  echo "ros2-run.sh: no executable $executable in $prefix/lib/$package" >&2
  exit 1
fi
exec "$path" "$@"
