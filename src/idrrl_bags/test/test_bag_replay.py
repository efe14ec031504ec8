"""``idrrl-replay`` on damaged runs: which episodes it skips and why; one-line errors for
unknown parameters, bad parameter values and malformed ROS arguments."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import rclpy

from idrrl_bags import replay_node
from idrrl_bags.errors import ReplayError
from idrrl_bags.reader import SkippedEpisode, expand_inputs, open_bags

FIXTURE = Path(__file__).resolve().parents[3] / 'tests' / 'fixtures' / 'arm_run' / 'bags' / \
    'fixture'


@pytest.fixture
def damaged_run(tmp_path: Path) -> Path:
    """The 3-episode fixture run, with episode 1's bag cut in half, episode 2's bag gone and
    an unindexed episode 9 a killed recorder left (no metadata.yaml)."""
    run = Path(shutil.copytree(FIXTURE, tmp_path / 'run'))
    shutil.copytree(run / '00000', run / '00009')
    (run / '00009' / 'metadata.yaml').unlink()
    cut = next((run / '00001').glob('*.mcap'))
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])
    shutil.rmtree(run / '00002')
    return run


def test_the_episodes_of_a_run_that_cannot_play_are_skipped_with_reasons(damaged_run: Path
                                                                         ) -> None:
    skipped: list[SkippedEpisode] = []
    sources = open_bags([damaged_run], skipped)
    assert [s.path for s in sources] == [damaged_run / '00000']
    reasons = {s.number: s.reason for s in skipped}
    assert set(reasons) == {1, 2, 9}
    assert 'unreadable or corrupt' in reasons[1]
    assert 'missing' in reasons[2]
    assert 'not in the run index' in reasons[9] and 'idrrl-bag recover' in reasons[9]
    assert all(str(damaged_run) in s.describe() for s in skipped)
    # expand_inputs reports the unindexed and missing ones (it does not open bags).
    listed: list[SkippedEpisode] = []
    assert expand_inputs([damaged_run], listed) == [damaged_run / '00000',
                                                    damaged_run / '00001']
    assert sorted(s.number for s in listed) == [2, 9]


def test_a_bag_named_on_its_own_still_fails_and_a_run_with_nothing_playable_too(
        damaged_run: Path) -> None:
    with pytest.raises(ReplayError, match='unreadable or corrupt'):
        open_bags([damaged_run / '00001'])
    shutil.rmtree(damaged_run / '00000')
    with pytest.raises(ReplayError,
                       match='nothing to play.*episode 0.*episode 1.*episode 2.*episode 9'):
        open_bags([damaged_run])


def test_the_command_line_names_each_skipped_episode(damaged_run: Path,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    code = replay_node.main([str(damaged_run), '--rate', '40', '--disable-keyboard-controls'])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    warnings = [line for line in captured.err.splitlines() if 'warning: skipped' in line]
    assert len(warnings) == 3
    assert any('episode 9' in w and 'idrrl-bag recover' in w for w in warnings)
    assert '3 episode(s) skipped' in captured.out
    assert not rclpy.ok()


@pytest.mark.parametrize(('ros_args', 'match'), [
    (['-p', 'rate:=2.0'], "unknown parameter 'rate'"),
    (['-p', 'use_sim_time:=maybe'], 'bad parameter value'),
    (['-p'], 'bad ROS arguments'),
])
def test_bad_ros_parameters_are_one_line_errors(ros_args: list[str], match: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    code = replay_node.main([str(FIXTURE / '00000'), '--disable-keyboard-controls',
                             '--ros-args', *ros_args])
    err = capsys.readouterr().err
    assert code == 2
    lines = [line for line in err.splitlines() if line.startswith('idrrl-replay: error:')]
    assert len(lines) == 1 and match in lines[0], err
    assert 'Traceback' not in err
    assert not rclpy.ok()
