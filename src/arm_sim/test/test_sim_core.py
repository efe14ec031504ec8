"""The node's ROS-free core: parameters, command validation, episodes and stamps."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from arm_sim import task_code
from arm_sim.env import ArmBalanceEnv
from arm_sim.physics import FALL_REWARD, JOINT_NAMES, N_ACTIONS, ArmParams
from arm_sim.sim_core import (
    REJECT_REASONS,
    TEXT_COMMANDS,
    CommandRejected,
    EpisodeEvent,
    RejectCounter,
    SimConfig,
    SimCore,
    Snapshot,
    action_to_command,
    command_layout,
    command_to_action,
    stamp_parts,
)
from idrrl_common.errors import ConfigError, IdrrlError
from idrrl_interfaces.arm import STATUS_RUNNING, STATUS_START, STATUS_TERMINATED, STATUS_TRUNCATED

DT_NS = 10_000_000


def events(outputs: list) -> list[EpisodeEvent]:
    return [o for o in outputs if isinstance(o, EpisodeEvent)]


def snapshots(outputs: list) -> list[Snapshot]:
    return [o for o in outputs if isinstance(o, Snapshot)]


# --- configuration ---------------------------------------------------------------------------


def test_defaults_are_the_thesis_and_arm_params_defaults() -> None:
    config = SimConfig()
    assert config.mode == 'lockstep'
    assert config.max_episode_steps == 6000
    assert config.max_episodes == 0
    assert config.arm_params == ArmParams()
    for f in dataclasses.fields(SimConfig):
        assert f.metadata['help'], f.name


def test_lists_become_tuples() -> None:
    config = SimConfig(velocity_limit_rad_s=[1, 2, 3, 4, 5, 6])
    assert config.velocity_limit_rad_s == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert config.arm_params.velocity_limit_rad_s == config.velocity_limit_rad_s


@pytest.mark.parametrize(
    ('name', 'value', 'match'),
    [
        ('mode', 'fast', r"parameter mode = 'fast' is invalid: expected one of"),
        ('ball_start', 'top', r'parameter ball_start'),
        ('seed', -2, r'parameter seed'),
        ('seed', 1.5, r'parameter seed'),
        ('max_episode_steps', 0, r'parameter max_episode_steps'),
        ('max_episodes', -1, r'parameter max_episodes'),
        ('shutdown_when_done', 1, r'parameter shutdown_when_done'),
        ('lockstep_republish_s', math.nan, r'parameter lockstep_republish_s'),
        ('lockstep_republish_s', -1.0, r'parameter lockstep_republish_s'),
        ('start_subscribers', -1, r'parameter start_subscribers'),
        ('start_subscribers', True, r'parameter start_subscribers'),
        ('accel_rad_s2', 0.0, r'invalid parameter: accel_rad_s2'),
        ('plate_size_y_m', -0.25, r'invalid parameter: plate_size_y_m'),
        ('position_upper_rad', (1.0,) * 5, r'invalid parameter: position_upper_rad'),
        ('position_lower_rad', (0.1,) + (-1.0,) * 5, r'joint_1_s'),
    ],
)
def test_invalid_values_name_the_parameter(name: str, value: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        SimConfig(**{name: value})


# --- commands --------------------------------------------------------------------------------


@pytest.mark.parametrize('action', range(N_ACTIONS))
def test_every_action_round_trips(action: int) -> None:
    command = action_to_command(action, 0.5)
    assert sum(v != 0.0 for v in command) == 1
    assert command_to_action(command, 0.5) == action


def test_action_layout_matches_physics() -> None:
    # Action 2k is + on used joint k, 2k + 1 is -.
    assert command_to_action([0.0, 0.5, 0.0, 0.0], 0.5) == 2
    assert command_to_action([0.0, 0.0, 0.0, -0.5], 0.5) == 7


def test_tolerance_is_1e_9() -> None:
    assert command_to_action([0.5 + 5e-10, 1e-10, 0.0, 0.0], 0.5) == 0
    with pytest.raises(CommandRejected):
        command_to_action([0.5 + 1e-6, 0.0, 0.0, 0.0], 0.5)


@pytest.mark.parametrize(
    ('values', 'reason'),
    [
        ([], 'wrong_length'),
        ([0.5, 0.0, 0.0], 'wrong_length'),
        ([0.5, 0.0, 0.0, 0.0, 0.0], 'wrong_length'),
        ([math.nan, 0.0, 0.0, 0.0], 'non_finite'),
        ([0.0, math.inf, 0.0, 0.0], 'non_finite'),
        ([0.0, 0.0, -math.inf, 0.5], 'non_finite'),
        ([0.0, 0.0, 0.0, 0.0], 'neutral'),
        ([0.5, 0.5, 0.0, 0.0], 'not_an_action'),
        ([0.5, -0.5, 0.0, 0.0], 'not_an_action'),
        ([0.25, 0.0, 0.0, 0.0], 'not_an_action'),
        ([0.0, 0.0, 1.0, 0.0], 'not_an_action'),
        ([1e300, 0.0, 0.0, 0.0], 'not_an_action'),
    ],
)
def test_malformed_commands_are_rejected_with_a_reason(values: list[float], reason: str) -> None:
    with pytest.raises(CommandRejected) as exc_info:
        command_to_action(values, 0.5)
    assert exc_info.value.reason == reason
    assert reason in REJECT_REASONS


def test_rejects_follow_accel_parameter() -> None:
    assert command_to_action([0.0, -2.0, 0.0, 0.0], 2.0) == 3
    with pytest.raises(CommandRejected, match='not an action'):
        command_to_action([0.0, -0.5, 0.0, 0.0], 2.0)


@pytest.mark.parametrize('action', [-1, N_ACTIONS, 1.0, True, None])
def test_action_to_command_refuses_non_actions(action: object) -> None:
    with pytest.raises(ConfigError, match='action must be an int'):
        action_to_command(action, 0.5)  # type: ignore[arg-type]


def test_reject_counter_throttles_per_reason() -> None:
    counter = RejectCounter(interval_s=5.0)
    assert counter.record('non_finite', 0.0)
    assert not counter.record('non_finite', 1.0)
    # Another reason is not hidden by the first one's throttle.
    assert counter.record('neutral', 1.0)
    assert counter.record('non_finite', 5.0)
    assert counter.counts == {'wrong_length': 0, 'non_finite': 3, 'neutral': 1,
                              'not_an_action': 0}
    assert counter.total == 4
    assert 'non_finite 3' in counter.summary()
    with pytest.raises(IdrrlError, match='unknown reject reason'):
        counter.record('bogus', 0.0)


# --- stamps and events -----------------------------------------------------------------------


@pytest.mark.parametrize(('ns', 'parts'), [(0, (0, 0)), (10_000_000, (0, 10_000_000)),
                                           (61_990_000_000, (61, 990_000_000))])
def test_stamp_parts(ns: int, parts: tuple[int, int]) -> None:
    assert stamp_parts(ns) == parts


@pytest.mark.parametrize('ns', [-1, 1.5])
def test_stamp_parts_refuses_bad_stamps(ns: object) -> None:
    with pytest.raises(IdrrlError, match='stamp_ns'):
        stamp_parts(ns)  # type: ignore[arg-type]


def test_event_json_has_the_contract_keys() -> None:
    event = EpisodeEvent('end', 3, 120_000_000, 11, -990.0, 'fell')
    assert json.loads(event.to_json()) == {
        'event': 'end', 'episode': 3, 'stamp_ns': 120_000_000, 'steps': 11,
        'return': -990.0, 'reason': 'fell'}


# --- episodes --------------------------------------------------------------------------------


def test_begin_starts_episode_one_at_time_zero() -> None:
    core = SimCore(SimConfig(ball_start='right'))
    out = core.begin()
    assert out == [EpisodeEvent('start', 1, 0, 0, 0.0, 'running'), core.latest]
    snap = out[1]
    assert isinstance(snap, Snapshot)
    assert (snap.stamp_ns, snap.episode, snap.steps, snap.status, snap.reward) == (
        0, 1, 0, STATUS_START, 0.0)
    assert snap.ball_position_m == (0.125, 0.0)
    assert len(snap.joint_positions_rad) == len(JOINT_NAMES) == len(snap.joint_velocities_rad_s)
    with pytest.raises(IdrrlError, match='twice'):
        core.begin()


def test_step_before_begin_is_an_error() -> None:
    with pytest.raises(IdrrlError, match='before begin'):
        SimCore(SimConfig()).step(0)


@pytest.mark.parametrize('action', [-1, 8, 2.0, 'a'])
def test_step_refuses_invalid_actions(action: object) -> None:
    core = SimCore(SimConfig())
    core.begin()
    with pytest.raises(ConfigError, match='action must be'):
        core.step(action)  # type: ignore[arg-type]


def test_each_step_advances_one_dt_and_moves_the_commanded_joint() -> None:
    core = SimCore(SimConfig(ball_start='middle'))
    core.begin()
    for i in range(1, 4):
        (snap,) = core.step(2)  # +accel on joint_3_u
        assert snap.stamp_ns == i * DT_NS
        assert (snap.steps, snap.status, snap.reward) == (i, STATUS_RUNNING, 1.0)
        assert snap.joint_velocities_rad_s[2] == pytest.approx(0.5 * 0.01 * i)
        assert snap.joint_velocities_rad_s[1] == 0.0
    assert core.episode_return == 3.0


def test_truncation_ends_the_episode_and_starts_the_next_one_dt_later() -> None:
    core = SimCore(SimConfig(ball_start='middle', max_episode_steps=3))
    core.begin()
    core.step(0)
    core.step(1)
    out = core.step(0)
    assert [type(o) for o in out] == [Snapshot, EpisodeEvent, EpisodeEvent, Snapshot]
    last, end, start, first = out
    assert (last.stamp_ns, last.status, last.reward) == (3 * DT_NS, STATUS_TRUNCATED, 1.0)
    assert end == EpisodeEvent('end', 1, 3 * DT_NS, 3, 3.0, 'time_limit')
    assert start == EpisodeEvent('start', 2, 4 * DT_NS, 0, 0.0, 'running')
    assert (first.stamp_ns, first.episode, first.steps, first.status) == (
        4 * DT_NS, 2, 0, STATUS_START)
    assert not core.done


def run_until_fall(core: SimCore, action: int = 2, limit: int = 5000) -> list:
    for _ in range(limit):
        out = core.step(action)
        if snapshots(out)[0].status == STATUS_TERMINATED:
            return out
    raise AssertionError('the ball did not fall')


def test_fall_terminates_with_the_fall_reward() -> None:
    core = SimCore(SimConfig(ball_start='right'))
    core.begin()
    out = run_until_fall(core)  # +roll sends the ball to +x, off the near edge
    last = snapshots(out)[0]
    assert last.reward == FALL_REWARD
    assert last.ball_position_m[0] > 0.25
    end = events(out)[0]
    assert (end.event, end.episode, end.reason, end.steps) == ('end', 1, 'fell', last.steps)
    assert end.return_ == pytest.approx(last.steps - 1 + FALL_REWARD)


def test_a_fall_on_the_last_allowed_step_is_a_termination() -> None:
    probe = SimCore(SimConfig(ball_start='right'))
    probe.begin()
    steps_to_fall = snapshots(run_until_fall(probe))[0].steps
    core = SimCore(SimConfig(ball_start='right', max_episode_steps=steps_to_fall))
    core.begin()
    out = run_until_fall(core)
    assert snapshots(out)[0].status == STATUS_TERMINATED
    assert events(out)[0].reason == 'fell'


def test_reset_ends_with_reason_reset_and_counts_towards_max_episodes() -> None:
    core = SimCore(SimConfig(max_episodes=2))
    core.begin()
    core.step(4)
    out = core.reset()
    assert events(out) == [EpisodeEvent('end', 1, DT_NS, 1, 1.0, 'reset'),
                           EpisodeEvent('start', 2, 2 * DT_NS, 0, 0.0, 'running')]
    assert snapshots(out)[0].status == STATUS_START
    out = core.reset()  # a reset of an episode that has not stepped yet
    assert out == [EpisodeEvent('end', 2, 2 * DT_NS, 0, 0.0, 'reset')]
    assert core.done and core.episodes_ended == 2
    with pytest.raises(IdrrlError, match='max_episodes = 2'):
        core.step(0)
    with pytest.raises(IdrrlError, match='max_episodes = 2'):
        core.reset()


def test_max_episodes_stops_after_the_end_event() -> None:
    core = SimCore(SimConfig(max_episode_steps=2, max_episodes=1))
    core.begin()
    core.step(0)
    out = core.step(0)
    assert [type(o) for o in out] == [Snapshot, EpisodeEvent]
    assert events(out)[0].reason == 'time_limit'
    assert core.done


def test_stamps_strictly_increase_over_episodes() -> None:
    core = SimCore(SimConfig(max_episode_steps=4, seed=3))
    stamps = [s.stamp_ns for s in snapshots(core.begin())]
    rng = np.random.default_rng(0)
    for i in range(40):
        out = core.reset() if i % 7 == 6 else core.step(int(rng.integers(N_ACTIONS)))
        stamps += [s.stamp_ns for s in snapshots(out)]
    assert all(b - a == DT_NS for a, b in zip(stamps, stamps[1:], strict=False))
    assert core.episode > 5


def test_none_holds_the_arm_still() -> None:
    core = SimCore(SimConfig(ball_start='left'))
    core.begin()
    for _ in range(5):
        (snap,) = core.step(None)
    assert snap.joint_positions_rad == (0.0,) * 6
    assert snap.joint_velocities_rad_s == (0.0,) * 6
    assert snap.ball_position_m == (-0.125, 0.0)
    assert snap.reward == 1.0


def test_episodes_are_those_of_arm_balance_env() -> None:
    seed, steps = 11, 25
    core = SimCore(SimConfig(seed=seed, max_episode_steps=steps))
    env = ArmBalanceEnv(max_episode_steps=steps)
    rng = np.random.default_rng(5)
    core.begin()
    for episode in range(3):
        env.reset(seed=seed if episode == 0 else None)
        np.testing.assert_array_equal(core.state, env.state)
        for _ in range(steps):
            action = int(rng.integers(N_ACTIONS))
            out = core.step(action)
            obs, reward, terminated, truncated, info = env.step(action)
            snap = snapshots(out)[0]
            assert snap.reward == reward
            assert snap.joint_positions_rad == tuple(info['joint_positions_rad'])
            assert snap.ball_position_m == tuple(obs[8:10])
            assert (snap.status == STATUS_TERMINATED) == terminated
            assert (snap.status == STATUS_TRUNCATED) == truncated
            if terminated or truncated:
                break


# --- the task as the author's code poses it (task 'code') ---------------------------------


def code_config(**values: object) -> SimConfig:
    return SimConfig(task='code', **values)  # type: ignore[arg-type]


def test_the_text_task_stays_the_default() -> None:
    config = SimConfig()
    assert config.task == 'text' and config.code_params is None
    assert config.task_params == ArmParams()
    assert config.command_layout == TEXT_COMMANDS
    assert config.command_layout.n_actions == N_ACTIONS == SimCore(config).n_actions
    # noop belongs to the code task: it changes nothing in the text's.
    assert SimConfig(noop=False).command_layout == TEXT_COMMANDS


def test_code_config_keeps_max_episode_steps_and_takes_accel() -> None:
    config = code_config(accel_rad_s2=2.0, noop=False)
    assert config.max_episode_steps == 6000  # the parameter's value, for either task
    assert config.code_params == task_code.CodeArmParams(accel_rad_s2=2.0, noop=False)
    assert config.task_params is config.code_params
    assert SimCore(config).params == config.code_params


@pytest.mark.parametrize(
    ('values', 'match'),
    [
        ({'task': 'swimmer'}, r"parameter task = 'swimmer' is invalid: expected one of"),
        ({'task': 'code', 'noop': 1}, r'parameter noop = 1 is invalid: expected true or false'),
        ({'task': 'code', 'ball_start': 'left'},
         r"parameter ball_start = 'left' is invalid: expected 'random' with task 'code'"),
        ({'task': 'code', 'plate_size_x_m': 0.25},
         r"parameter plate_size_x_m = 0.25 is invalid: expected its default 0.5 with task "
         r"'code'"),
        ({'task': 'code', 'velocity_limit_rad_s': (1.0,) * 6},
         r'parameter velocity_limit_rad_s = \(1\.0, .*expected its default \[2\.96'),
        ({'task': 'code', 'accel_rad_s2': math.inf}, r'invalid parameter: accel_rad_s2'),
    ],
)
def test_invalid_code_values_name_the_parameter(values: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        SimConfig(**values)


@pytest.mark.parametrize('noop', [True, False])
def test_code_commands_round_trip_and_the_noop(noop: bool) -> None:
    layout = command_layout('code', noop=noop)
    assert layout.joints == task_code.JOINTS
    assert layout.n_actions == task_code.CodeArmParams(noop=noop).n_actions == 10 + noop
    for action in range(layout.n_actions):
        command = action_to_command(action, 0.5, layout=layout)
        assert len(command) == 5
        assert sum(v != 0.0 for v in command) == (0 if action == 10 else 1)
        assert command_to_action(command, 0.5, layout=layout) == action
    # The joint actions follow task_code: 2k is + on JOINTS[k], 2k + 1 is -.
    np.testing.assert_array_equal(
        [action_to_command(a, 0.5, layout=layout) for a in range(10)],
        task_code.action_accelerations(np.arange(10), task_code.CodeArmParams()))
    assert command_to_action([0.0, 0.0, 0.0, 0.0, -0.5], 0.5, layout=layout) == 9
    zero = [0.0] * 5
    if noop:
        assert command_to_action(zero, 0.5, layout=layout) == 10
        assert command_to_action([1e-10] * 5, 0.5, layout=layout) == 10  # within tolerance
    else:
        with pytest.raises(CommandRejected, match='no neutral action') as exc_info:
            command_to_action(zero, 0.5, layout=layout)
        assert exc_info.value.reason == 'neutral'
        with pytest.raises(ConfigError, match=r'action must be an int in 0\.\.9, got 10'):
            action_to_command(10, 0.5, layout=layout)


@pytest.mark.parametrize(
    ('values', 'reason'),
    [
        ([0.5, 0.0, 0.0, 0.0], 'wrong_length'),  # a text command
        ([0.0] * 6, 'wrong_length'),
        ([0.0, math.nan, 0.0, 0.0, 0.0], 'non_finite'),
        ([0.5, 0.0, 0.0, 0.0, 0.5], 'not_an_action'),
        ([0.0, 0.0, 0.0, 0.0, 0.25], 'not_an_action'),
    ],
)
def test_malformed_code_commands_are_rejected_with_a_reason(values: list[float],
                                                            reason: str) -> None:
    with pytest.raises(CommandRejected) as exc_info:
        command_to_action(values, 0.5, layout=command_layout('code'))
    assert exc_info.value.reason == reason
    if reason == 'wrong_length':
        assert 'expected 5 (joint_2_l .. joint_6_t)' in str(exc_info.value)


def test_text_commands_are_unchanged() -> None:
    # Five entries are not a text command, and the text's all-zero command stays refused.
    with pytest.raises(CommandRejected, match=r'expected 4 \(joint_2_l \.\. joint_5_b\)'):
        command_to_action([0.5, 0.0, 0.0, 0.0, 0.0], 0.5)
    with pytest.raises(CommandRejected, match='no neutral action'):
        command_to_action([0.0] * 4, 0.5, layout=command_layout('text', noop=True))


def test_code_core_publishes_six_joints_and_the_plate_of_the_code() -> None:
    core = SimCore(code_config(seed=2))
    start = snapshots(core.begin())[0]
    assert start.joint_positions_rad == (0.0,) * 6 == start.joint_velocities_rad_s
    assert max(map(abs, start.ball_position_m)) <= 0.05 and start.ball_velocity_m_s == (0, 0)
    assert core.state.shape == (task_code.N_SIM_STATE,)
    (snap,) = core.step(8)  # +accel on joint_6_t, the joint the text does not use
    assert snap.joint_velocities_rad_s == (0.0, 0.0, 0.0, 0.0, 0.0, 0.5 * 0.01)
    (snap,) = core.step(10)  # the no-op: the speed is kept
    assert snap.joint_velocities_rad_s[5] == 0.5 * 0.01 and snap.reward == 1.0
    for action in (11, -1, 2.0):
        with pytest.raises(ConfigError, match=r'action must be an int in 0\.\.10 or None'):
            core.step(action)  # type: ignore[arg-type]
    no_noop = SimCore(code_config(noop=False))
    no_noop.begin()
    with pytest.raises(ConfigError, match=r'0\.\.9 or None'):
        no_noop.step(10)
    (held,) = no_noop.step(None)  # realtime before a command: zero acceleration all the same
    assert held.joint_velocities_rad_s == (0.0,) * 6


def test_code_ball_falls_off_the_0_25_m_plate() -> None:
    core = SimCore(code_config(seed=4))
    core.begin()
    out = run_until_fall(core, action=2)  # +u tilts pitch = u + b - l: the ball runs along x
    last = snapshots(out)[0]
    assert last.reward == task_code.FALL_REWARD
    assert 0.125 < abs(last.ball_position_m[0]) < 0.25  # off a plate the text's would hold
    assert events(out)[0].reason == 'fell'


@pytest.mark.parametrize('noop', [True, False])
def test_code_episodes_are_those_of_code_arm_env(noop: bool) -> None:
    seed, steps = 11, 400
    params = task_code.CodeArmParams(noop=noop)
    core = SimCore(code_config(seed=seed, max_episode_steps=steps, noop=noop))
    env = task_code.CodeArmEnv(params, max_episode_steps=steps)
    rng = np.random.default_rng(5)
    core.begin()
    ends = []
    for episode in range(4):
        obs, info = env.reset(seed=seed if episode == 0 else None)
        np.testing.assert_array_equal(core.state, env.sim_state)
        np.testing.assert_array_equal(core.state[list(task_code.OBS_INDICES)], obs)
        for _ in range(steps):
            # Mostly one joint pushed hard (falls within the 400 steps), else random actions.
            action = int(rng.integers(params.n_actions)) if rng.random() < 0.3 else 2
            out = core.step(action)
            obs, reward, terminated, truncated, info = env.step(action)
            snap = snapshots(out)[0]
            if not (terminated or truncated):  # else the core holds the next start already
                np.testing.assert_array_equal(core.state, env.sim_state)
            assert snap.reward == reward
            assert snap.joint_positions_rad == tuple(info['joint_positions_rad'])
            assert snap.joint_velocities_rad_s == tuple(info['joint_velocities_rad_s'])
            assert snap.ball_position_m == tuple(obs[5:7])
            assert snap.ball_velocity_m_s == tuple(obs[7:9])
            assert (snap.status == STATUS_TERMINATED) == terminated
            assert (snap.status == STATUS_TRUNCATED) == truncated
            if terminated or truncated:
                ends.append('fell' if terminated else 'time_limit')
                assert events(out)[0].reason == ends[-1]
                break
    assert 'fell' in ends


@pytest.mark.parametrize('task', ['text', 'code'])
def test_warm_up_changes_nothing(task: str) -> None:
    """The node's warm-up (the compiled step's first call) leaves the core's run as it was."""
    warmed, plain = SimCore(SimConfig(task=task, seed=3)), SimCore(SimConfig(task=task, seed=3))
    warmed.warm_up()
    outs = [(warmed.begin(), plain.begin())]
    actions = warmed.config.command_layout.n_actions
    for k in range(60):
        outs.append((warmed.step(k % actions), plain.step(k % actions)))
    for a, b in outs:
        assert [type(o) for o in a] == [type(o) for o in b]
        for x, y in zip(a, b, strict=True):
            if isinstance(x, Snapshot):
                assert x.stamp_ns == y.stamp_ns and x.status == y.status
                np.testing.assert_array_equal(x.joint_positions_rad, y.joint_positions_rad)
                np.testing.assert_array_equal(x.ball_position_m, y.ball_position_m)


def test_a_text_snapshot_holds_the_states_numbers_in_the_six_joint_order() -> None:
    from arm_sim.physics import full_joint_positions, full_joint_velocities

    core = SimCore(SimConfig(seed=2, ball_start='random'))
    snaps = [o for o in core.begin() if isinstance(o, Snapshot)]
    for k in range(30):
        snaps += [o for o in core.step(k % 8) if isinstance(o, Snapshot)]
        s = core._state[0]
        last = snaps[-1]
        if last.status == STATUS_START:
            continue
        assert last.joint_positions_rad == tuple(full_joint_positions(s).tolist())
        assert last.joint_velocities_rad_s == tuple(full_joint_velocities(s).tolist())
        assert last.ball_position_m == (float(s[8]), float(s[9]))
        assert last.ball_velocity_m_s == (float(s[10]), float(s[11]))
        assert all(type(v) is float for v in last.joint_positions_rad + last.ball_position_m)
