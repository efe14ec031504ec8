"""Plausible ranges: what the learner node accepts of a message, and what the reducers, the
demonstrations and the checkpoints refuse (issue 14, hostile input)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from arm_sim.physics import JOINT_NAMES
from arm_sim.sim_core import STATUS_START, SimConfig, SimCore, Snapshot
from idrrl_learner import arm_messages
from idrrl_learner.arm_tasks import arm_task
from idrrl_learner.checkpoint import load_agent, save_agent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.demonstrations import Demonstrations
from idrrl_learner.domains import make_env
from idrrl_learner.errors import CheckpointError, DemonstrationError, ReducerError, StateError
from idrrl_learner.online import OnlineConfig, OnlineLearner
from idrrl_learner.reducers import PCAReducer, make_reducer
from idrrl_learner.run_directory import RunDirectory
from idrrl_learner.validation import MAX_ABS_STATE

KINDS = ('identity', 'pca', 'random')
TEXT = arm_messages.TEXT_LAYOUT
RANGES = arm_messages.state_ranges('text', TEXT)


def joint_msg(position: list[float], velocity: list[float] | None = None) -> Any:
    velocity = velocity if velocity is not None else [0.0] * len(JOINT_NAMES)
    return SimpleNamespace(name=list(JOINT_NAMES), position=position, velocity=velocity)


def ball_msg(x: float = 0.0, y: float = 0.0, vx: float = 0.0, vy: float = 0.0) -> Any:
    return SimpleNamespace(pose=SimpleNamespace(pose=SimpleNamespace(
        position=SimpleNamespace(x=x, y=y))), twist=SimpleNamespace(twist=SimpleNamespace(
            linear=SimpleNamespace(x=vx, y=vy))))


def reward_msg(r: float, status: float = 0.0, episode: float = 1.0) -> Any:
    return SimpleNamespace(vector=SimpleNamespace(x=r, y=status, z=episode))


def rejected(call: Any) -> arm_messages.Rejected:
    with pytest.raises(arm_messages.Rejected) as info:
        call()
    return info.value


# --- the node's parsing ---------------------------------------------------------------------

@pytest.mark.parametrize('value', [1e308, -1e308, 3.5])
def test_a_joint_angle_outside_its_range_is_dropped_as_out_of_range(value: float) -> None:
    pos = [0.0] * 6
    pos[2] = value  # joint_3_u: limits -1.0122 .. 3.2218 rad (+5%: 3.4335)
    rej = rejected(lambda: arm_messages.parse_joint_state(joint_msg(pos), TEXT,
                                                                  RANGES))
    assert rej.reason == 'out_of_range'
    assert 'joint_3_u_rad' in rej.detail and f'{value!r}' in rej.detail
    assert '[-1.2239, 3.4335]' in rej.detail


def test_a_joint_speed_outside_its_range_is_dropped() -> None:
    vel = [0.0] * 6
    vel[4] = -4.0  # joint_5_b: 3.48 rad/s (+5%: 3.654)
    rej = rejected(lambda: arm_messages.parse_joint_state(joint_msg([0.0] * 6, vel), TEXT,
                                                                  RANGES))
    assert rej.reason == 'out_of_range' and 'joint_5_b_vel_rad_s' in rej.detail


def test_nan_is_still_counted_as_non_finite() -> None:
    pos = [0.0, float('nan'), 0.0, 0.0, 0.0, 0.0]
    joints = rejected(lambda: arm_messages.parse_joint_state(joint_msg(pos), TEXT, RANGES))
    ball = rejected(lambda: arm_messages.parse_ball(ball_msg(vy=float('inf')), TEXT, RANGES))
    assert joints.reason == ball.reason == 'non_finite'


@pytest.mark.parametrize(('field', 'kw'), [('ball_x_m', {'x': 1e300}), ('ball_y_m', {'y': -0.3}),
                                           ('ball_vx_m_s', {'vx': 7.0}),
                                           ('ball_vy_m_s', {'vy': -1e300})])
def test_ball_odometry_outside_the_plate_range_is_dropped(field: str, kw: dict[str, float]
                                                          ) -> None:
    rej = rejected(lambda: arm_messages.parse_ball(ball_msg(**kw), TEXT, RANGES))
    assert rej.reason == 'out_of_range' and field in rej.detail


def test_the_code_task_bounds_its_unlimited_joints_by_the_parameter() -> None:
    task = arm_task('code')
    ranges = arm_messages.state_ranges('code', task.layout, code_joint_rad=10.0)
    msg = joint_msg([0.0, 9.0, -9.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(arm_messages.parse_joint_state(msg, task.layout, ranges),
                                  [9.0, -9.0, 0.0, 0.0, 0.0])
    far = joint_msg([0.0, 0.0, 0.0, 0.0, 0.0, 11.0])
    rej = rejected(lambda: arm_messages.parse_joint_state(far, task.layout, ranges))
    assert rej.reason == 'out_of_range' and 'joint_6_t_rad' in rej.detail
    # The default: 2,500 rad, the farthest a joint gets from rest in the code's 100 s episode.
    default = arm_messages.state_ranges('code', task.layout)
    assert default.joint_high == (2500.0,) * 5
    # The code's plate is 0.25 m square.
    assert default.ball_high[:2] == (0.25, 0.25)


def test_rewards_and_episode_numbers_outside_their_ranges_are_dropped() -> None:
    assert rejected(lambda: arm_messages.parse_reward(reward_msg(1e308))).reason == \
        'out_of_range'
    assert rejected(lambda: arm_messages.parse_reward(reward_msg(-1001.0))).reason == \
        'out_of_range'
    assert arm_messages.parse_reward(reward_msg(-1000.0, 1.0)).reward == -1000.0
    assert rejected(lambda: arm_messages.parse_reward(reward_msg(1.0, 0.0, 1e300))).reason == \
        'bad_episode'


@pytest.mark.parametrize('task', ['text', 'code'])
def test_every_state_the_simulator_publishes_is_within_the_ranges(task: str) -> None:
    """No false drops: random actions for many episodes, terminal (fallen) states included."""
    arm = arm_task(task)
    ranges = arm_messages.state_ranges(task, arm.layout)
    core = SimCore(SimConfig(task=task, seed=4, max_episode_steps=3000))
    rng = np.random.default_rng(1)
    snaps: list[Snapshot] = [o for o in core.begin() if isinstance(o, Snapshot)]
    # A policy that keeps pushing one joint for long stretches: joints reach their limits.
    action = 0
    while core.episode < 40:
        if rng.random() < 0.02:
            action = int(rng.integers(core.n_actions))
        snaps += [o for o in core.step(action) if isinstance(o, Snapshot)]
    terminal = 0
    for snap in snaps:
        msg = joint_msg(list(snap.joint_positions_rad), list(snap.joint_velocities_rad_s))
        arm_messages.parse_joint_state(msg, arm.layout, ranges)
        arm_messages.parse_ball(ball_msg(*snap.ball_position_m, *snap.ball_velocity_m_s),
                                arm.layout, ranges)
        arm_messages.parse_reward(reward_msg(snap.reward, snap.status, snap.episode))
        terminal += snap.status == 1
    assert terminal >= 20  # the fallen states, off the plate, were among them
    assert any(s.status == STATUS_START for s in snaps)


# --- the core refuses what the node would have dropped ---------------------------------------

def correlated(n: int = 200, width: int = 4) -> np.ndarray:
    rng = np.random.default_rng(0)
    base = rng.normal(size=(n, 1))
    return base + 0.1 * rng.normal(size=(n, width))


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('value', [1e308, 1e200, -2e9])
def test_reducers_refuse_to_fit_on_implausible_values(kind: str, value: float) -> None:
    states = correlated()
    states[17, 2] = value
    with pytest.raises(StateError, match=r'implausible value at index \(17, 2\)'):
        make_reducer(kind).fit(states)
    # The bound is MAX_ABS_STATE: just inside it still fits.
    states[17, 2] = MAX_ABS_STATE
    assert make_reducer(kind).fit(states).is_fitted


def test_a_fit_that_comes_out_non_finite_is_refused_and_leaves_the_reducer_unfitted(
        monkeypatch: pytest.MonkeyPatch) -> None:
    original = PCAReducer._fit

    def overflowing(self: PCAReducer, states: np.ndarray) -> None:
        original(self, states)
        self._set_projection(self._mean, np.full_like(self._scale, np.inf), self._rows)

    monkeypatch.setattr(PCAReducer, '_fit', overflowing)
    reducer = PCAReducer()
    with pytest.raises(ReducerError, match=r"non-finite 'scale'.*refusing the fit"):
        reducer.fit(correlated())
    assert not reducer.is_fitted


def test_demonstrations_refuse_implausible_states() -> None:
    states = correlated(10)
    states[3, 1] = 1e300
    with pytest.raises(DemonstrationError, match=r'row 3, column 1: 1e\+300 is outside'):
        Demonstrations(states=states, episode_index=np.zeros(10, dtype=np.int64),
                       episode_return=np.zeros(1), episode_length=np.array([9]),
                       reached_goal=np.zeros(1, dtype=bool), quality='x', domain='d')


def test_the_online_learner_refuses_implausible_states_and_rewards() -> None:
    spec = make_env('mc3d').spec
    learner = OnlineLearner(spec, OnlineConfig(algo='q', seed=0))
    with pytest.raises(StateError, match='implausible'):
        learner.start_episode([1e308, 0.0, 0.0, 0.0])
    learner.start_episode([-0.5, -0.5, 0.0, 0.0])
    with pytest.raises(StateError, match='implausible'):
        learner.step(-1.0, [0.0, 1e300, 0.0, 0.0], False, False)
    with pytest.raises(StateError, match='reward = 1e\\+300 is implausible'):
        learner.step(1e300, [-0.5, -0.5, 0.0, 0.0], False, False)
    assert learner.total_steps == 0


# --- checkpoints: never commit one that cannot be loaded --------------------------------------

def small_idrrl(seed: int = 0) -> Any:
    from idrrl_learner.agents import IDRRLAgent

    spec = make_env('mc3d').spec
    tiles = TileCodingConfig(n_tilings=2, intervals=3, memory_size=256)
    cfg = IDRRLConfig(q=QLearningConfig(tiles=tiles))
    return IDRRLAgent(spec, cfg, PCAReducer().fit(correlated()), 1, seed)


def test_a_checkpoint_whose_reducer_could_not_be_loaded_is_not_written(tmp_path: Path) -> None:
    path = tmp_path / 'ckpt.npz'
    agent = small_idrrl()
    save_agent(agent, path)
    before = path.read_bytes()
    agent.reducers[0]._mean[1] = np.inf   # what an overflowing fit used to leave
    with pytest.raises(CheckpointError, match=r"reducer 0 \('pca'\) could not be loaded back"):
        save_agent(agent, path)
    assert path.read_bytes() == before            # the last good checkpoint stays
    assert load_agent(path).kind == 'idrrl'
    assert [p.name for p in tmp_path.iterdir()] == ['ckpt.npz']  # no temporary file left


def test_a_checkpoint_with_non_finite_weights_is_not_written(tmp_path: Path) -> None:
    path = tmp_path / 'ckpt.npz'
    agent = small_idrrl()
    agent.levels[-1].weights.flat[7] = np.nan
    with pytest.raises(CheckpointError, match=r'level \d weights hold nan'):
        save_agent(agent, path)
    assert not path.exists()


def test_an_online_run_keeps_its_last_loadable_commit(tmp_path: Path) -> None:
    spec = make_env('mc3d').spec
    run = RunDirectory.of(tmp_path, 'r')
    learner = OnlineLearner(spec, OnlineConfig(algo='q', seed=0), run)
    committed = run.sidecar.read_text()
    learner.agent.levels[0].weights[0, 0] = np.inf
    with pytest.raises(CheckpointError):
        learner.checkpoint()
    learner.close()
    assert run.sidecar.read_text() == committed
    resumed = OnlineLearner.resume(run)   # the run can still be resumed
    assert resumed.episodes_done == 0
    resumed.close()
