#!/usr/bin/env bash
# Type-check every package of the workspace with mypy, configured in pyproject.toml
# ([tool.mypy]: the strict cores, the untyped third-party modules). `make lint` runs this and
# tests/test_typecheck.py runs it under `make test`, so both check exactly the same thing.
#
# The packages are found, not listed: each src/<pkg>/<pkg>/__init__.py is the import package
# <pkg> (a colcon base path, as setup.py installs it), checked as `-p <pkg>` with src/<pkg> on
# MYPYPATH. A package added under src/ is checked from its first commit on.
#
# Usage: scripts/typecheck.sh [MYPY_ARG...]   (e.g. --no-incremental, --strict)
# The interpreter is $PYTHON, else the venv's .venv/bin/python, else python3.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

python="${PYTHON:-}"
if [[ -z $python ]]; then
  if [[ -x .venv/bin/python ]]; then
    python=.venv/bin/python
  else
    python=python3
  fi
fi

packages=()
paths=()
for init in src/*/*/__init__.py; do
  [[ -e $init ]] || continue
  pkg_dir="${init%/__init__.py}"
  name="${pkg_dir##*/}"
  base="${pkg_dir%/*}"
  if [[ $name == "${base##*/}" ]]; then
    packages+=(-p "$name")
    paths+=("$repo/$base")
  fi
done
if ((${#packages[@]} == 0)); then
  echo 'typecheck.sh: no package found under src/*/*/__init__.py' >&2
  exit 2
fi

# pyproject.toml's mypy_path names the same directories; this covers a package not yet there.
MYPYPATH="$(IFS=:; echo "${paths[*]}")${MYPYPATH:+:$MYPYPATH}"
export MYPYPATH
exec "$python" -m mypy "${packages[@]}" "$@"
