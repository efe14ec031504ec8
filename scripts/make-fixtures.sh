#!/usr/bin/env bash
# Regenerate the committed fixture run tests/fixtures/arm_run/ (see its README.md): a real
# 3-episode run of the ROS graph (idrrl-bringup: simulator, learner, recorder) on
# tests/fixtures/arm_run/bringup.yaml, its bags and its learner run directory (with the
# checkpoint from before every episode), then checked with the offline regression.
#
# Usage: scripts/make-fixtures.sh        (after `make build`; takes ~15-30 s)
# Needs the built workspace (ros2_ws/install) whose learner knows keep_checkpoints.
# Environment: ROS_DOMAIN_ID (default 71) and ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
fixture="$repo/tests/fixtures/arm_run"
run_id=fixture
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-71}"

work="$(mktemp -d "${TMPDIR:-/tmp}/make-fixtures.XXXXXX")"
trap 'rm -rf "$work"' EXIT

cd "$repo"
scripts/ws-env.sh scripts/ros2-run.sh idrrl_bringup idrrl-bringup \
  --params "$fixture/bringup.yaml" --run-id "$run_id" \
  --runs-root "$work/runs" --bags-root "$work/bags" --episodes 3

# The offline regression must pass on what was just recorded before it replaces the fixture.
PYTHONPATH="$repo/src/idrrl_common:$repo/src/idrrl_interfaces:$repo/src/idrrl_bags:$repo/src/arm_sim:$repo/src/idrrl_learner:$repo/src/idrrl_bringup" \
  "$repo/.venv/bin/python" -m idrrl_bringup.offline "$work/runs/$run_id" "$work/bags/$run_id"

rm -rf "$fixture/runs" "$fixture/bags"
mkdir -p "$fixture/runs" "$fixture/bags"
# cp -r, not -a: checkpoints/<k>.npz are hard links to checkpoint.npz in the run; the fixture
# holds plain files (git stores equal content once anyway).
cp -r "$work/runs/$run_id" "$fixture/runs/"
cp -r "$work/bags/$run_id" "$fixture/bags/"
echo "fixture written to $fixture:"
du -sh "$fixture/runs" "$fixture/bags"
total_kb="$(du -sk "$fixture" | cut -f1)"
echo "total ${total_kb} KiB"
if ((total_kb > 2048)); then
  echo 'make-fixtures.sh: the fixture exceeds 2 MiB; shrink the run in bringup.yaml' >&2
  exit 1
fi
