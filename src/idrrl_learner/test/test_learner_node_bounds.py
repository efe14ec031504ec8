"""The learner node under hostile input and bad settings: implausible joint states and odometry
are dropped (the run stays resumable), unknown parameter names and bad values are one-line
errors, and stale temporary files of interrupted saves are removed at start."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rclpy.context import Context

from idrrl_learner import node as learner_node
from idrrl_learner.checkpoint import load_agent
from idrrl_learner.demonstrations import Demonstrations
from idrrl_learner.episode_log import read_episodes
from idrrl_learner.online import OnlineLearner
from idrrl_learner.run_directory import RunDirectory

_HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location('_learner_node_tests',
                                               _HERE / 'test_learner_node.py')
assert _spec is not None and _spec.loader is not None
_base = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_base)
REPO = _base.REPO


class HostileSim(_base.FakeArmSim):  # type: ignore[misc, name-defined]
    """The fake lockstep simulator, whose first publication of two states is corrupted: a joint
    angle of 1e308 and a ball x of 1e300 (their re-publication, after republish_s, is clean)."""

    def __init__(self, context: Context, **kw: Any) -> None:
        super().__init__(context, **kw)
        self.publications = 0
        self.corrupt = {3: 'joint', 9: 'ball'}

    def _publish(self, state: np.ndarray, reward: float, status: int) -> None:
        self.publications += 1
        what = self.corrupt.pop(self.publications, None)
        if what is not None:
            state = np.array(state)
            state[0 if what == 'joint' else 8] = 1e308 if what == 'joint' else 1e300
        super()._publish(state, reward, status)


def test_implausible_states_are_dropped_and_every_checkpoint_stays_loadable(
        context: Context, tmp_path: Path) -> None:
    from rclpy.executors import SingleThreadedExecutor

    params = _base.learner_parameters(tmp_path, 'hostile', max_episodes=3)
    executor = SingleThreadedExecutor(context=context)
    sim = HostileSim(context, republish_s=0.2)
    node = learner_node.LearnerNode(context=context, parameter_overrides=params)
    executor.add_node(sim)
    executor.add_node(node)
    try:
        executor.spin_until_future_complete(node.done, timeout_sec=60.0)
        assert node.done.done(), dict(node.drops)
    finally:
        node.destroy_node()
        sim.destroy_node()
        executor.shutdown()
    assert not sim.corrupt  # both corrupted publications went out
    assert node.drops['out_of_range'] == 2, dict(node.drops)
    run = RunDirectory.of(tmp_path, 'hostile')
    assert [int(r['episode']) for r in read_episodes(run.episodes_csv)] == [0, 1, 2]
    # The demonstrations hold only real states, the reducer is finite, the run resumes.
    demos = Demonstrations.load(run.demonstrations)
    assert np.abs(demos.states).max() < 10.0
    agent = load_agent(run.checkpoint)
    assert all(np.all(np.isfinite(v)) for v in agent.reducers[0].state_dict().values()
               if isinstance(v, np.ndarray) and v.dtype.kind == 'f')
    resumed = OnlineLearner.resume(run)
    assert resumed.episodes_done == 3
    resumed.close()


def _node_parameters(tmp_path: Path, **extra: Any) -> list[Any]:
    return _base.learner_parameters(tmp_path, 'p', **extra)


def test_an_unknown_parameter_name_is_refused_with_a_hint(context: Context,
                                                          tmp_path: Path) -> None:
    from rclpy.parameter import Parameter

    params = [*_node_parameters(tmp_path), Parameter('max_episode', value=3)]
    with pytest.raises(learner_node.ConfigError,
                       match=r"learner: unknown parameter 'max_episode' \(did you mean "
                             r"'max_episodes'"):
        learner_node.LearnerNode(context=context, parameter_overrides=params)
    assert not (tmp_path / 'p').exists()  # refused before anything was written


def test_a_bad_code_joint_bound_is_refused(context: Context, tmp_path: Path) -> None:
    params = _node_parameters(tmp_path, **{'bounds.code_joint_rad': -1.0})
    with pytest.raises(learner_node.ConfigError, match=r'bounds.code_joint_rad = -1.0'):
        learner_node.LearnerNode(context=context, parameter_overrides=params)


def test_a_demo_file_with_implausible_states_is_refused(context: Context, tmp_path: Path
                                                         ) -> None:
    states = np.zeros((20, 12))
    states[:, 8] = np.linspace(-0.1, 0.1, 20)
    states[5, 10] = 50.0   # ball vx 50 m/s: beyond the 6.26 m/s of the range
    Demonstrations(states=states, episode_index=np.zeros(20, dtype=np.int64),
                   episode_return=np.zeros(1), episode_length=np.array([19]),
                   reached_goal=np.zeros(1, dtype=bool), quality='x',
                   domain='arm').save(tmp_path / 'd.npz')
    params = _node_parameters(tmp_path, demo_file=str(tmp_path / 'd.npz'))
    with pytest.raises(learner_node.ConfigError,
                       match=r'state 5 has ball_vx_m_s = 50.0 outside its plausible range'):
        learner_node.LearnerNode(context=context, parameter_overrides=params)


def test_resume_removes_stale_temporary_files_only(context: Context, tmp_path: Path) -> None:
    _base.run_learner_against_sim(context, _base.learner_parameters(tmp_path, 's',
                                                                    max_episodes=1))
    run = RunDirectory.of(tmp_path, 's')
    stale = run.path / '.checkpoint.npz.abcd1234.tmp'      # an interrupted atomic save
    fresh = run.path / '.learner.json.efgh5678.tmp'        # another writer's, in progress
    other = run.path / 'notes.tmp'                         # not ours
    for p in (stale, fresh, other):
        p.write_bytes(b'partial')
    old = time.time() - 3600
    os.utime(stale, (old, old))
    os.utime(other, (old, old))
    node = learner_node.LearnerNode(context=context, parameter_overrides=_base.learner_parameters(
        tmp_path, 's', max_episodes=1, resume=True))
    node.destroy_node()
    assert not stale.exists()
    assert fresh.exists() and other.exists()
    assert load_agent(run.checkpoint).kind == 'idrrl'


def _run_main(tmp_path: Path, *ros_args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(p) for p in sorted((REPO / 'src').iterdir()) if (p / 'package.xml').is_file()]
        + [os.environ.get('PYTHONPATH', '')]))
    return subprocess.run([sys.executable, '-m', 'idrrl_learner.node', '--ros-args', *ros_args],
                          env=env, capture_output=True, text=True, timeout=120)


def test_bad_settings_give_one_line_and_exit_2_in_a_real_process(tmp_path: Path) -> None:
    unwritable = tmp_path / 'ro'
    unwritable.mkdir()
    unwritable.chmod(0o500)
    cases = [
        (['-p', 'algoo:=q'], "unknown parameter 'algoo' (did you mean 'algo'"),
        (['-p', 'max_episodes:=abc'], 'invalid parameter max_episodes'),
        (['-p', f'runs_root:={unwritable}/sub', '-p', 'algo:=q'], str(unwritable)),
    ]
    if os.geteuid() == 0:
        # root writes anywhere: a runs_root under a regular file cannot be made by anyone
        (tmp_path / 'file').write_text('x')
        cases[2] = (['-p', f'runs_root:={tmp_path}/file/sub', '-p', 'algo:=q'],
                    str(tmp_path / 'file'))
    for args, expected in cases:
        proc = _run_main(tmp_path, *args)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith('learner: error: '), proc.stderr
        assert expected in lines[0], lines[0]
        assert 'Traceback' not in proc.stderr
