"""Every test lands in exactly one lane (conftest.py, lane_of), from what it needs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LANES = ('unit', 'ros', 'gui', 'e2e', 'study')


def _collected(lane: str, *paths: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', '--collect-only',
         '-m', lane, *paths], cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode in (0, 5), out.stdout[-2000:] + out.stderr[-2000:]  # 5: none
    return {line.split('::')[0] + '::' + line.split('::', 1)[1]
            for line in out.stdout.splitlines() if '::' in line}


FILES = {
    'src/idrrl_common/test/test_cli.py': 'unit',            # pure
    'src/idrrl_common/test/test_runtime.py': 'ros',         # imports rclpy
    'src/reel_annotator/test/test_timeline.py': 'gui',      # Qt widgets
    'tests/test_graph_e2e.py': 'e2e',                       # whole graphs of processes
    'src/idrrl_learner/test/test_reproduction_quick.py': None,  # study and unit tests mixed
}


def test_each_test_is_in_exactly_one_lane() -> None:
    paths = list(FILES)
    everything = _collected('unit or ros or gui or e2e or study', *paths)
    by_lane = {lane: _collected(lane, *paths) for lane in LANES}
    assert set().union(*by_lane.values()) == everything and everything
    assert sum(len(v) for v in by_lane.values()) == len(everything), 'a test in two lanes'
    for path, lane in FILES.items():
        mine = {t for t in everything if t.startswith(path)}
        assert mine, path
        if lane is not None:
            assert mine <= by_lane[lane], (path, lane)


@pytest.mark.parametrize('lane', LANES)
def test_the_lanes_are_registered_markers(lane: str) -> None:
    text = (REPO / 'pyproject.toml').read_text()
    assert f"'{lane}: " in text
