"""The learner's offline regression (``idrrl-offline``) on the committed fixture run, and the
online learner's per-episode checkpoints it needs (``keep_checkpoints``, ``at_episode``,
``replace_action``). No simulator, no ROS graph."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from idrrl_bags.salvage import salvage
from idrrl_bags.writer import EpisodeBagWriter, contract_topic_info
from idrrl_bringup import offline
from idrrl_bringup.offline import (
    EpisodeCheck,
    Mismatch,
    OfflineError,
    check_episode,
    check_run,
    read_recorded_episode,
    replay_episode,
)
from idrrl_common.testing import rclpy_context
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.cdr import default_typestore
from idrrl_learner.checkpoint import load_agent
from idrrl_learner.config import QLearningConfig, TileCodingConfig
from idrrl_learner.domains import Env, make_env
from idrrl_learner.errors import CheckpointError, ConfigError, IdrrlError, StateError
from idrrl_learner.online import OnlineConfig, OnlineLearner
from idrrl_learner.run_directory import RunDirectory, keep_limit

FIXTURE = Path(__file__).resolve().parent / 'fixtures' / 'arm_run'
RUN = FIXTURE / 'runs' / 'fixture'
BAGS = FIXTURE / 'bags' / 'fixture'
STEPS = [98, 75, 92]  # of the three recorded episodes (see tests/fixtures/arm_run/README.md)


# --- the fixture run -------------------------------------------------------------------------

def test_every_recorded_command_is_reproduced_from_the_bags_alone() -> None:
    checks = check_run(RUN, [BAGS])
    assert [c.episode for c in checks] == [0, 1, 2]
    assert [c.sim_episode for c in checks] == [1, 2, 3]
    for check, steps in zip(checks, STEPS, strict=True):
        assert check.ok, offline.format_check(check)
        # One decision per non-final state: the START state and every step but the last.
        assert check.decisions == check.commands == steps
        assert any('as in episodes.csv' in n for n in check.notes)
        assert any(f'equals checkpoints/{check.episode + 1:05d}.npz' in n for n in check.notes)
    # Episode 0 ran in the demonstration phase; its end fitted the reducer and started IDRRL.
    assert checks[0].notes[0] == 'demo q' and checks[1].notes[0] == 'learn idrrl'


def test_the_recorded_episodes_hold_what_the_learner_saw() -> None:
    episode = read_recorded_episode(BAGS / '00001')
    assert len(episode.steps) == STEPS[1] + 1 and len(episode.commands) == STEPS[1]
    stamps = [s.stamp_ns for s in episode.steps]
    assert stamps == sorted(set(stamps))
    assert episode.steps[0].status == ifc.STATUS_START
    assert episode.steps[-1].status == ifc.STATUS_TERMINATED
    assert {s.status for s in episode.steps[1:-1]} == {ifc.STATUS_RUNNING}
    assert all(s.state.shape == (12,) and s.sim_episode == 2 for s in episode.steps)
    assert all(a is not None and 0 <= a < 8 for a in episode.commands)
    assert episode.incomplete == 0


def test_restoring_the_exploration_state_is_what_makes_it_exact() -> None:
    run = RunDirectory(RUN)
    recorded = read_recorded_episode(BAGS / '00001')
    learner = OnlineLearner.at_episode(run, 1)
    # Another generator state: tie-breaking and exploration draw differently.
    learner.agent.rng = np.random.default_rng(12345)
    check = EpisodeCheck(BAGS / '00001', 1, 2)
    replay_episode(learner, recorded, check)
    assert check.decisions == STEPS[1]
    assert len(check.mismatches) >= 5


def test_the_checkpoint_of_another_episode_does_not_pass() -> None:
    check = check_episode(RunDirectory(RUN), BAGS / '00002', episode=1)
    assert not check.ok
    assert check.mismatches or check.problems


def _rewrite_bag(src: Path, dst: Path,
                 edit: Callable[[str, int, bytes, int], bytes | None]) -> None:
    """Copy an episode bag message by message; ``edit(topic, log_ns, data, index_on_topic)``
    returns the bytes to write, or None to drop the message."""
    messages: list[tuple[str, str, int, bytes]] = []
    salvage(src, lambda topic, type_name, t, data: messages.append((topic, type_name, t, data)))
    seen: dict[str, int] = {}
    with EpisodeBagWriter(dst, [contract_topic_info(t, ty) for t, ty, _, _ in messages]) as w:
        for topic, type_name, t, data in sorted(messages, key=lambda m: m[2]):
            k = seen.get(topic, 0)
            seen[topic] = k + 1
            out = edit(topic, t, data, k)
            if out is not None:
                w.write(topic, type_name, t, out)


def _command_bytes(data: bytes, action: int) -> bytes:
    ts = default_typestore()
    msg = ts.deserialize_cdr(data, 'std_msgs/msg/Float64MultiArray')
    values = np.zeros(4)
    values[action // 2] = 0.5 if action % 2 == 0 else -0.5
    msg.data = values
    return bytes(ts.serialize_cdr(msg, 'std_msgs/msg/Float64MultiArray'))


def test_a_changed_command_is_reported_at_its_step(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    original = read_recorded_episode(BAGS / '00001')
    step = 10
    was = original.commands[step]
    assert was is not None
    other = (was + 3) % 8
    bag = tmp_path / 'edited'
    _rewrite_bag(BAGS / '00001', bag, lambda topic, t, data, k: _command_bytes(data, other)
                 if topic == ifc.COMMANDS and k == step else data)
    check = check_episode(RunDirectory(RUN), bag)
    assert check.episode == 1  # found from the simulator episode of the bag's /reward
    assert check.mismatches[0] == Mismatch(step, original.steps[step].stamp_ns, other, was)
    assert not check.ok
    assert offline.main([str(RUN), str(bag)]) == offline.EXIT_MISMATCH
    out = capsys.readouterr().out
    assert f'step {step} ' in out and f'recorded action {other}, replayed action {was}' in out


def test_a_missing_command_and_a_partial_recording(tmp_path: Path) -> None:
    short = tmp_path / 'short'
    _rewrite_bag(BAGS / '00001', short,
                 lambda topic, t, data, k: None if topic == ifc.COMMANDS and k == 74 else data)
    check = check_episode(RunDirectory(RUN), short)
    assert check.mismatches == [Mismatch(74, read_recorded_episode(short).steps[74].stamp_ns,
                                         None, read_recorded_episode(BAGS / '00001')
                                         .commands[74])]
    assert any('75 decisions but 74 commands' in p for p in check.problems)
    first = read_recorded_episode(BAGS / '00001').steps[0].stamp_ns
    partial = tmp_path / 'partial'
    stamped = {ifc.JOINT_STATES, ifc.BALL_ODOM, ifc.REWARD}

    def drop_start(topic: str, t: int, data: bytes, k: int) -> bytes | None:
        if topic in stamped and offline._stamp(
                default_typestore().deserialize_cdr(data, ifc.TOPICS_BY_NAME[topic].type_name)
                .header) == first:
            return None
        return data

    _rewrite_bag(BAGS / '00001', partial, drop_start)
    skipped = check_episode(RunDirectory(RUN), partial, episode=1)
    assert 'partial episode' in skipped.skipped and not skipped.ok


def test_cli_exit_status_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert offline.main([str(RUN), str(BAGS)]) == offline.EXIT_OK
    out = capsys.readouterr().out
    assert '3 episode(s) checked, 0 with mismatches, 0 skipped' in out
    assert 'OK: 75 of 75 actions equal the recorded commands' in out
    assert offline.main([str(RUN), str(BAGS / 'nothing')]) == offline.EXIT_BAD_INPUT
    assert 'does not exist' in capsys.readouterr().err
    assert offline.main([str(tmp_path), str(BAGS)]) == offline.EXIT_BAD_INPUT
    assert 'not a learner run directory' in capsys.readouterr().err
    # A run that kept only its last checkpoint cannot check its earlier episodes.
    last_only = tmp_path / 'last-only'
    shutil.copytree(RUN, last_only)
    shutil.rmtree(last_only / 'checkpoints')
    assert offline.main([str(last_only), str(BAGS / '00001')]) == offline.EXIT_BAD_INPUT
    assert "kept no checkpoint from before episode 1" in capsys.readouterr().err


# A recorded command is read by the simulator's rule (one rule for every reader of a bag):
# 0.25 on one entry is no action of a 0.5 rad/s^2 task (the offline check used to read it as
# one; the simulator drops it), and neither are two entries, NaN or a wrong length.
@pytest.mark.parametrize(('data', 'action'), [
    ([0.5, 0, 0, 0], 0), ([-0.5, 0, 0, 0], 1), ([0, 0.5, 0, 0], 2), ([0, 0, 0, -0.5], 7),
    ([0, 0, 0.25, 0], None), ([0, 0, 0, 0], None), ([0.5, 0.5, 0, 0], None),
    ([float('nan'), 0, 0, 0], None), ([0.5, 0, 0], None), ([0, 0.5 + 1e-12, 0, 0], 2),
])
def test_command_action(data: list[float], action: int | None) -> None:
    from idrrl_learner.arm_tasks import arm_task

    assert arm_task('text').action_of_command(data) == action


def test_unusable_bags_are_offline_errors(tmp_path: Path) -> None:
    with pytest.raises(OfflineError, match='not a closed bag'):
        read_recorded_episode(tmp_path)
    broken = tmp_path / 'broken'
    shutil.copytree(BAGS / '00001', broken)
    mcap = next(broken.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:4000])
    with pytest.raises(OfflineError, match='unreadable or corrupt'):
        read_recorded_episode(broken)


# --- keep_checkpoints, at_episode, replace_action (pure domain: mountain car 3D) ---------------

Q = QLearningConfig(tiles=TileCodingConfig(n_tilings=4, intervals=4, memory_size=4096))
CONFIG = OnlineConfig(algo='q', seed=3, q=Q)
ENV_SEED = 21


def _drive(learner: OnlineLearner, env: Env, episodes: range) -> list[list[int]]:
    actions = []
    for k in episodes:
        obs, _ = env.reset(seed=ENV_SEED + k)
        action = learner.start_episode(obs)
        taken = []
        while action is not None:
            taken.append(action)
            obs, reward, terminated, truncated, _ = env.step(action)
            action = learner.step(reward, obs, terminated, truncated)
        actions.append(taken)
    return actions


@pytest.fixture
def env() -> Env:
    return make_env('mc3d', max_episode_steps=80)


@pytest.mark.parametrize(('keep', 'kept'), [('all', [0, 1, 2, 3]), ('2', [2, 3]),
                                            ('last', [])])
def test_keep_checkpoints(tmp_path: Path, env: Env, keep: str, kept: list[int]) -> None:
    run = RunDirectory.of(tmp_path, 'r', keep_checkpoints=keep)
    learner = OnlineLearner(env.spec, CONFIG, run)
    _drive(learner, env, range(3))
    learner.close()
    assert sorted(run.kept_checkpoints()) == kept
    assert run.checkpoints_dir.is_dir() == bool(kept)
    if kept:
        assert run.episode_checkpoint(3).read_bytes() == run.checkpoint.read_bytes()
    assert not list(run.checkpoints_dir.glob('.*')) if kept else True


@pytest.mark.parametrize('bad', ['', 'some', '0', '-1', '1.5', 'ALL'])
def test_bad_keep_checkpoints_is_refused(tmp_path: Path, bad: str) -> None:
    with pytest.raises(ConfigError, match='keep_checkpoints'):
        RunDirectory.of(tmp_path, 'r', keep_checkpoints=bad)
    assert keep_limit('3') == 3 and keep_limit('all') is None and keep_limit('last') == 0


def test_at_episode_replays_each_episode_like_the_run(tmp_path: Path, env: Env) -> None:
    run = RunDirectory.of(tmp_path, 'r', keep_checkpoints='all')
    learner = OnlineLearner(env.spec, CONFIG, run)
    live = _drive(learner, env, range(4))
    learner.close()
    assert any(len(set(a)) > 1 for a in live)
    for k in range(4):
        restored = OnlineLearner.at_episode(run, k)
        assert restored.run_dir is None and restored.episodes_done == k
        assert restored.total_steps == sum(len(a) for a in live[:k])
        assert _drive(restored, env, range(k, k + 1)) == [live[k]]
        after = load_agent(run.episode_checkpoint(k + 1))
        for a, b in zip(restored.agent.levels, after.levels, strict=True):
            np.testing.assert_array_equal(a.weights, b.weights)
        assert restored.agent.rng.bit_generator.state == after.rng.bit_generator.state
    # Nothing was written by the restored learners.
    assert sorted(run.kept_checkpoints()) == [0, 1, 2, 3, 4]
    with pytest.raises(CheckpointError, match='kept no checkpoint from before episode 9'):
        OnlineLearner.at_episode(run, 9)


def test_a_mid_episode_checkpoint_keeps_the_episode_start(tmp_path: Path, env: Env) -> None:
    run = RunDirectory.of(tmp_path, 'r', keep_checkpoints='all')
    learner = OnlineLearner(env.spec, CONFIG, run)
    _drive(learner, env, range(1))
    before = run.episode_checkpoint(1).read_bytes()
    obs, _ = env.reset(seed=5)
    action = learner.start_episode(obs)
    for _ in range(5):
        obs, reward, terminated, truncated, _ = env.step(action)
        action = learner.step(reward, obs, terminated, truncated)
    learner.checkpoint()
    assert run.checkpoint.read_bytes() != before
    assert run.episode_checkpoint(1).read_bytes() == before
    assert sorted(run.kept_checkpoints()) == [0, 1]
    learner.close()


def test_resume_with_keep_all_keeps_the_resumed_state(tmp_path: Path, env: Env) -> None:
    learner = OnlineLearner(env.spec, CONFIG, RunDirectory.of(tmp_path, 'r'))
    _drive(learner, env, range(2))
    learner.close()
    run = RunDirectory.of(tmp_path, 'r', keep_checkpoints='all')
    assert run.kept_checkpoints() == {}
    resumed = OnlineLearner.resume(run)
    assert sorted(run.kept_checkpoints()) == [2]
    _drive(resumed, env, range(2, 3))
    resumed.close()
    assert sorted(run.kept_checkpoints()) == [2, 3]


def test_replace_action_is_what_the_next_update_learns(env: Env) -> None:
    learner = OnlineLearner(env.spec, CONFIG)
    with pytest.raises(IdrrlError, match='without a running episode'):
        learner.replace_action(0)
    obs, _ = env.reset(seed=1)
    own = learner.start_episode(obs)
    with pytest.raises(StateError, match='action = 99 is invalid'):
        learner.replace_action(99)
    other = (own + 1) % env.spec.n_actions
    learner.replace_action(other)
    obs2, reward, terminated, truncated, _ = env.step(other)
    assert reward != 0
    learner.step(reward, obs2, terminated, truncated)
    # The untrained table learned in the replaced action's column only.
    weights = learner.agent.levels[0].weights
    touched = np.flatnonzero(np.any(weights != 0, axis=tuple(range(weights.ndim - 1))))
    assert touched.tolist() == [other]


def test_the_learner_node_passes_keep_checkpoints_on(tmp_path: Path) -> None:
    from rclpy.parameter import Parameter

    from idrrl_learner.node import LearnerNode

    def params(run_id: str, keep: str) -> list[Parameter]:
        return [Parameter('runs_root', value=str(tmp_path)), Parameter('run_id', value=run_id),
                Parameter('keep_checkpoints', value=keep), Parameter('algo', value='q'),
                Parameter('q.tiles.memory_size', value=256),
                Parameter('q.tiles.n_tilings', value=4)]

    with rclpy_context() as ctx:
        node = LearnerNode(context=ctx, parameter_overrides=params('kept', 'all'))
        node.destroy_node()
        # The run is checkpointed at once: the untrained start is "before episode 0".
        assert sorted(RunDirectory.of(tmp_path, 'kept').kept_checkpoints()) == [0]
        with pytest.raises(ConfigError, match="keep_checkpoints = 'often' is invalid"):
            LearnerNode(context=ctx, parameter_overrides=params('bad', 'often'))


@pytest.mark.parametrize(('data', 'action'), [
    ([0, 0, 0, 0, 0.5], 8), ([0, 0, 0, 0, -0.5], 9), ([0, 0, 0, 0, 0], 10),
    ([0.5, 0, 0, 0], None), ([0.5, 0, 0, 0, 0.5], None),
])
def test_command_action_of_the_code_task(data: list[float], action: int | None) -> None:
    from idrrl_learner.arm_tasks import arm_task

    assert arm_task('code').action_of_command(data) == action
    assert arm_task('code', noop=False).action_of_command([0] * 5) is None


def test_a_code_task_bag_is_read_as_the_codes_state(tmp_path: Path) -> None:
    """The recorder's domain tag picks the task: 9 variables and the 11 actions' commands."""
    from arm_sim.sample_run import record_arm_run
    from arm_sim.task_code import CodeArmEnv

    run = record_arm_run(tmp_path, 'c', episodes=1, max_episode_steps=60, task='code')
    bag = sorted(p for p in run.iterdir() if p.is_dir())[0]
    assert offline.bag_task(bag).name == 'code'
    recorded = offline.read_recorded_episode(bag)
    states = np.array([s.state for s in recorded.steps])
    assert states.shape[1] == 9
    first, _ = CodeArmEnv().reset(seed=0)
    np.testing.assert_array_equal(states[0], first)
    assert all(a is not None and 0 <= a <= 10 for a in recorded.commands)
    text_run = record_arm_run(tmp_path, 't', episodes=1, max_episode_steps=30)
    text_bag = sorted(p for p in text_run.iterdir() if p.is_dir())[0]
    assert offline.bag_task(text_bag).name == 'text'
    assert np.array([s.state for s in offline.read_recorded_episode(text_bag).steps]).shape[1] \
        == 12
