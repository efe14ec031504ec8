"""The arm's physics (Eq. 3.3-3.6) and its Env / VectorEnv wrappers; plain numpy, no ROS."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from arm_sim import env as env_module
from arm_sim import physics
from arm_sim.env import ArmBalanceEnv, ArmBalanceVectorEnv, arm_spec
from arm_sim.physics import (
    ArmGeometry,
    ArmParams,
    ball_on_plate,
    full_joint_positions,
    plate_angles,
    plate_pose,
    sample_start,
    step_dynamics,
    step_with_accelerations,
)
from idrrl_common.errors import ConfigError, IdrrlError
from idrrl_interfaces.arm_description import side_view_points

P = ArmParams()
DT = 0.01
G = 9.81


def make_state(
    q: tuple[float, ...] = (0.0,) * 4,
    w: tuple[float, ...] = (0.0,) * 4,
    ball: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
) -> np.ndarray:
    return np.array([[*q, *w, *ball]], dtype=np.float64)


# --- Hand-computed single steps ----------------------------------------------------------------


@pytest.mark.parametrize('action', range(8))
def test_each_action_accelerates_one_joint_per_eq_3_3(action: int) -> None:
    q0 = (0.1, -0.2, 0.3, -0.4)
    w0 = (0.2, -0.1, 0.05, 0.0)
    out = step_dynamics(make_state(q0, w0), np.array([action]), P).state[0]
    joint, sign = action // 2, (1.0 if action % 2 == 0 else -1.0)
    for k in range(4):
        a = 0.5 * sign if k == joint else 0.0
        # w_t = w_{t-1} + a dt; q_t = q_{t-1} + w_{t-1} dt + a dt^2 / 2
        assert out[4 + k] == pytest.approx(w0[k] + a * DT, abs=1e-15)
        assert out[k] == pytest.approx(q0[k] + w0[k] * DT + 0.5 * a * DT**2, abs=1e-15)


def test_worked_example_action_0() -> None:
    out = step_dynamics(make_state((0.1, 0, 0, 0), (0.2, 0, 0, 0)), np.array([0]), P).state[0]
    assert out[4] == pytest.approx(0.205, abs=1e-15)
    assert out[0] == pytest.approx(0.1 + 0.002 + 0.000025, abs=1e-15)


def test_plate_angles_are_eq_3_4() -> None:
    pitch, roll = plate_angles(np.array([0.1, 0.2, 0.3, 0.4]))
    assert pitch == pytest.approx(0.1 + 0.3)  # joint_2_l + joint_4_r
    assert roll == pytest.approx(0.2 + 0.4)  # joint_3_u + joint_5_b


def test_ball_acceleration_magnitude_and_sign_per_eq_3_5_3_6() -> None:
    state = make_state((0.1, 0.2, 0.3, 0.4), ball=(0.01, -0.02, 0.03, -0.04))
    out = step_with_accelerations(state, np.zeros((1, 4)), P).state[0]
    ax, ay = G * math.sin(0.6), G * math.sin(0.4)
    assert out[10] == pytest.approx(0.03 + ax * DT, abs=1e-14)
    assert out[11] == pytest.approx(-0.04 + ay * DT, abs=1e-14)
    assert out[8] == pytest.approx(0.01 + 0.03 * DT + 0.5 * ax * DT**2, abs=1e-14)
    assert out[9] == pytest.approx(-0.02 - 0.04 * DT + 0.5 * ay * DT**2, abs=1e-14)


@pytest.mark.parametrize(
    ('q', 'axis', 'sign'),
    [
        ((0.0, 0.05, 0.0, 0.0), 0, 1.0),  # +roll (joint_3_u) -> +x
        ((0.0, 0.0, 0.0, 0.05), 0, 1.0),  # +roll (joint_5_b) -> +x
        ((0.0, -0.05, 0.0, 0.0), 0, -1.0),
        ((0.05, 0.0, 0.0, 0.0), 1, 1.0),  # +pitch (joint_2_l) -> +y
        ((0.0, 0.0, -0.05, 0.0), 1, -1.0),  # -pitch (joint_4_r) -> -y
    ],
)
def test_sign_convention_positive_roll_sends_ball_to_plus_x(
    q: tuple[float, ...], axis: int, sign: float
) -> None:
    out = step_with_accelerations(make_state(q), np.zeros((1, 4)), P).state[0]
    assert np.sign(out[10 + axis]) == sign
    assert np.sign(out[8 + axis]) == sign
    assert out[10 + (1 - axis)] == 0.0


def test_plate_angle_is_taken_after_this_steps_joint_update() -> None:
    # From level, +joint_3_u moves q3 to a dt^2 / 2 and the ball feels that roll at once.
    out = step_dynamics(make_state(), np.array([2]), P).state[0]
    roll = 0.5 * 0.5 * DT**2
    ax = G * math.sin(roll)
    assert out[1] == pytest.approx(roll, abs=1e-18)
    assert out[10] == pytest.approx(ax * DT, rel=1e-12)
    assert out[8] == pytest.approx(0.5 * ax * DT**2, rel=1e-12)
    assert out[8] > 0.0


# --- Long runs ---------------------------------------------------------------------------------


def test_level_plate_keeps_a_resting_ball_at_rest_for_60_s() -> None:
    state = make_state(ball=(0.1, -0.05, 0.0, 0.0))
    total = 0.0
    for _ in range(6000):
        state, reward, terminated = step_with_accelerations(state, np.zeros((1, 4)), P)
        total += float(reward[0])
        assert not terminated[0]
    np.testing.assert_array_equal(state, make_state(ball=(0.1, -0.05, 0.0, 0.0)))
    assert total == 6000.0


def test_env_truncates_at_6000_steps_with_reward_6000() -> None:
    # There is no neutral action; this +,-,-,+,-,+,+,- pattern on joint_3_u keeps the plate
    # within 5e-5 rad of level with zero mean tilt, so the ball barely moves.
    pattern = [2, 3, 3, 2, 3, 2, 2, 3]
    env = ArmBalanceEnv(ball_start='middle')
    env.reset(seed=0)
    total = 0.0
    terminated = truncated = False
    for i in range(6000):
        assert not (terminated or truncated)
        obs, reward, terminated, truncated, info = env.step(pattern[i % 8])
        total += reward
    assert total == 6000.0
    assert truncated and not terminated
    assert info['elapsed_steps'] == 6000 and info['sim_time_ns'] == 60 * 10**9
    assert abs(obs[8]) < 1e-3 and abs(obs[9]) == 0.0
    with pytest.raises(IdrrlError, match='after the episode ended'):
        env.step(0)


@pytest.mark.parametrize(
    ('x0', 'q', 'axis', 'edge'),
    [
        (0.0, (0.0, 0.1, 0.0, 0.0), 0, 0.25),
        (-0.125, (0.0, 0.05, 0.0, 0.05), 0, 0.25),
        (0.125, (0.0, -0.2, 0.0, 0.0), 0, -0.25),
        (0.0, (0.03, 0.0, 0.0, 0.0), 1, 0.125),
    ],
)
def test_constant_tilt_drops_the_ball_when_kinematics_predict(
    x0: float, q: tuple[float, ...], axis: int, edge: float
) -> None:
    pitch, roll = plate_angles(np.array(q))
    a = G * math.sin(float(roll if axis == 0 else pitch))
    t_fall = math.sqrt(2.0 * (edge - x0) / a)  # edge = x0 + a t^2 / 2
    ball = (x0, 0.0, 0.0, 0.0) if axis == 0 else (0.0, x0, 0.0, 0.0)
    state = make_state(q, ball=ball)
    rewards = []
    for _ in range(2000):
        state, reward, terminated = step_with_accelerations(state, np.zeros((1, 4)), P)
        rewards.append(float(reward[0]))
        if terminated[0]:
            break
    assert terminated[0]
    assert abs(len(rewards) * DT - t_fall) <= DT
    assert rewards[-1] == -1000.0 and all(r == 1.0 for r in rewards[:-1])
    np.testing.assert_array_equal(state[0, :4], q)  # the tilt really was constant


def test_env_ball_falls_under_constant_acceleration() -> None:
    env = ArmBalanceEnv(ball_start='middle')
    env.reset(seed=0)
    rewards = []
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(2)  # +joint_3_u: roll grows
        rewards.append(reward)
    assert terminated and not truncated and not info['ball_on_plate']
    assert obs[8] > 0.25 and rewards[-1] == -1000.0 and set(rewards[:-1]) == {1.0}
    # roll = a t^2 / 2 makes x ~ g a t^4 / 24 (small angles): the fall is near 1.05 s.
    t_fall = (24.0 * 0.25 / (G * 0.5)) ** 0.25
    assert abs(len(rewards) * DT - t_fall) < 0.02


# --- Joint limits -----------------------------------------------------------------------------


def test_position_limit_stops_the_joint() -> None:
    upper = P.position_upper_rad[1]  # joint_2_l
    state = make_state((upper - 1e-4, 0, 0, 0), (1.0, 0, 0, 0))
    state = step_dynamics(state, np.array([0]), P).state
    assert state[0, 0] == upper and state[0, 4] == 0.0
    for _ in range(5):  # pushing into the limit keeps it there
        state = step_dynamics(state, np.array([0]), P).state
        assert state[0, 0] == upper and state[0, 4] == 0.0
    state = step_dynamics(state, np.array([1]), P).state  # backing away works
    assert state[0, 0] < upper and state[0, 4] == pytest.approx(-0.005)


def test_lower_position_limit_stops_the_joint() -> None:
    lower = P.position_lower_rad[4]  # joint_5_b
    state = make_state((0, 0, 0, lower + 1e-5), (0, 0, 0, -2.0))
    state = step_dynamics(state, np.array([7]), P).state
    assert state[0, 3] == lower and state[0, 7] == 0.0


def test_velocity_limit_caps_speed_and_travel() -> None:
    vmax = P.velocity_limit_rad_s[3]  # joint_4_r
    w0 = vmax - 0.001
    state = step_dynamics(make_state(w=(0, 0, w0, 0)), np.array([4]), P).state
    assert state[0, 6] == vmax
    # Only the achieved acceleration counts: q' = q + (w + w') dt / 2.
    assert state[0, 2] == pytest.approx(0.5 * (w0 + vmax) * DT, rel=1e-12)
    state = step_dynamics(state, np.array([4]), P).state
    assert state[0, 6] == vmax


def test_custom_limits_are_respected() -> None:
    params = ArmParams(
        position_lower_rad=(-1.0, -0.01, -1.0, -1.0, -1.0, -1.0),
        position_upper_rad=(1.0, 0.01, 1.0, 1.0, 1.0, 1.0),
    )
    state = make_state()
    for _ in range(100):
        state = step_dynamics(state, np.array([0]), params).state
    assert state[0, 0] == 0.01 and state[0, 4] == 0.0


# --- Vector env, seeding, spec ----------------------------------------------------------------


def test_single_env_matches_copy_0_of_the_vector_env_bit_for_bit() -> None:
    params = ArmParams(init_joint_noise_rad=0.02)
    single = ArmBalanceEnv(params, max_episode_steps=150)
    vector = ArmBalanceVectorEnv(5, params, max_episode_steps=150)
    obs1, _ = single.reset(seed=11)
    obsv = vector.reset(seed=11)
    np.testing.assert_array_equal(obs1, obsv[0])
    pick = np.random.default_rng(5)
    done = False
    steps = 0
    while not done:
        actions = pick.integers(0, 8, size=5)
        obs1, r1, term1, trunc1, _ = single.step(int(actions[0]))
        obsv, rv, termv, truncv = vector.step(actions)
        steps += 1
        assert np.array_equal(obs1, obsv[0]), f'differs at step {steps}'
        assert (r1, term1, trunc1) == (rv[0], termv[0], truncv[0])
        done = term1 or trunc1
        obsv = vector.reset_where(termv | truncv)
    assert steps > 1


def test_vector_env_with_one_copy_matches_over_episodes() -> None:
    single = ArmBalanceEnv(max_episode_steps=40)
    vector = ArmBalanceVectorEnv(1, max_episode_steps=40)
    single.reset(seed=2)
    vector.reset(seed=2)
    for i in range(200):
        obs1, r1, term1, trunc1, _ = single.step(i % 8)
        obsv, rv, termv, truncv = vector.step(np.array([i % 8]))
        assert np.array_equal(obs1, obsv[0]) and r1 == rv[0]
        if term1 or trunc1:
            new1, _ = single.reset()
            newv = vector.reset_where(termv | truncv)
            np.testing.assert_array_equal(new1, newv[0])


def test_vector_env_counters_and_refusal_to_step_ended_copies() -> None:
    vector = ArmBalanceVectorEnv(3, ball_start='middle', max_episode_steps=5)
    vector.reset(seed=0)
    for _ in range(4):
        vector.step(np.zeros(3, dtype=np.int64))
    vector.reset_where(np.array([False, True, False]))
    np.testing.assert_array_equal(vector.elapsed_steps, [4, 0, 4])
    _, reward, terminated, truncated = vector.step(np.zeros(3, dtype=np.int64))
    np.testing.assert_array_equal(truncated, [True, False, True])
    assert not terminated.any() and (reward == 1.0).all()
    np.testing.assert_array_equal(vector.ended, [True, False, True])
    with pytest.raises(IdrrlError, match=r'copies \[0, 2\] have ended'):
        vector.step(np.zeros(3, dtype=np.int64))
    vector.reset_where(truncated)
    vector.step(np.zeros(3, dtype=np.int64))
    assert vector.joint_positions_rad.shape == (3, 6)


def test_seeding_is_reproducible() -> None:
    params = ArmParams(init_joint_noise_rad=0.01)
    a, b = ArmBalanceEnv(params), ArmBalanceEnv(params)
    first, _ = a.reset(seed=42)
    np.testing.assert_array_equal(first, b.reset(seed=42)[0])
    assert not np.array_equal(first, a.reset(seed=43)[0])
    np.testing.assert_array_equal(a.reset(seed=42)[0], first)
    # Without a seed the generator continues: the next episode differs from the first.
    assert not np.array_equal(a.reset()[0], first)
    injected = ArmBalanceEnv(params, rng=np.random.default_rng(42))
    np.testing.assert_array_equal(injected.reset()[0], first)
    v1, v2 = ArmBalanceVectorEnv(4, params), ArmBalanceVectorEnv(4, params)
    np.testing.assert_array_equal(v1.reset(seed=7), v2.reset(seed=7))


@pytest.mark.parametrize(
    ('ball_start', 'x'), [('left', -0.125), ('middle', 0.0), ('right', 0.125)]
)
def test_fixed_ball_starts(ball_start: str, x: float) -> None:
    obs, info = ArmBalanceEnv(ball_start=ball_start).reset(seed=0)
    np.testing.assert_array_equal(obs, make_state(ball=(x, 0.0, 0.0, 0.0))[0])
    np.testing.assert_array_equal(info['joint_positions_rad'], np.zeros(6))
    assert info['joint_names'][1] == 'joint_2_l' and len(info['joint_names']) == 6


def test_random_start_is_uniform_over_the_middle_half() -> None:
    params = ArmParams(init_joint_noise_rad=0.05)
    starts = sample_start(np.random.default_rng(0), 2000, params, 'random')
    assert (np.abs(starts[:, 8]) <= 0.125).all() and (np.abs(starts[:, 9]) <= 0.0625).all()
    assert np.abs(starts[:, 8]).max() > 0.12 and np.abs(starts[:, 9]).max() > 0.06
    assert (np.abs(starts[:, :4]) <= 0.05).all() and np.abs(starts[:, :4]).max() > 0.049
    assert (starts[:, 4:8] == 0.0).all() and (starts[:, 10:] == 0.0).all()
    assert ball_on_plate(starts, params).all()


def test_spec_matches_the_docstring_table() -> None:
    spec = arm_spec()
    assert spec.name == 'arm' and spec.n_states == 12 and spec.n_actions == 8
    assert spec.r_max == 1.0 and spec.max_episode_steps == 6000
    assert spec.action_names[2] == '+joint_3_u' and spec.state_names[8] == 'ball_x_m'
    rows = re.findall(
        r'^\s+(\d+)\s+\S.*?\s(-?[\d.]+)\s+(-?[\d.]+)\s*$', env_module.__doc__ or '', re.MULTILINE
    )
    assert len(rows) == 12
    for index, low, high in rows:
        i = int(index)
        assert spec.state_low[i] == pytest.approx(float(low), abs=0.01)
        assert spec.state_high[i] == pytest.approx(float(high), abs=0.01)
    assert not spec.state_low.flags.writeable


# --- Forward kinematics ----------------------------------------------------------------------


def test_side_view_at_zero_pose() -> None:
    pts = side_view_points(np.zeros(6), ArmGeometry())
    expected = [
        (0.0, 0.0),
        (0.088, 0.330),
        (0.088, 0.640),
        (0.1595, 0.680),
        (0.393, 0.680),
        (0.473, 0.680),
        (0.523, 0.680),
    ]
    np.testing.assert_allclose(pts, expected, atol=1e-12)


def test_positive_joint_2_l_leans_the_upper_arm_forward() -> None:
    q = np.zeros((2, 6))
    q[0, 1] = math.pi / 2
    pts = side_view_points(q, ArmGeometry())
    assert pts.shape == (2, 7, 2)
    np.testing.assert_allclose(pts[0, 2], (0.088 + 0.310, 0.330), atol=1e-12)
    np.testing.assert_allclose(pts[1], side_view_points(np.zeros(6), ArmGeometry()))
    # Stretched out (upper arm forward, forearm raised back to horizontal), the horizontal reach
    # to the B axis is the MH5F's published ~0.706 m.
    q[0, 2] = math.pi / 2
    pts = side_view_points(q, ArmGeometry())
    assert pts[0, 4, 0] == pytest.approx(0.706, abs=0.005)
    assert pts[0, 4, 1] == pytest.approx(0.330 + 0.040, abs=1e-12)


def test_full_joint_positions_hold_the_yaw_joints_at_zero() -> None:
    state = make_state((0.1, 0.2, 0.3, 0.4))
    np.testing.assert_array_equal(full_joint_positions(state), [[0, 0.1, 0.2, 0.3, 0.4, 0]])


def test_plate_pose_tilt_follows_the_ball_sign_convention() -> None:
    pose = plate_pose(np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]), P)  # roll = +0.1
    assert pose.roll_rad == pytest.approx(0.1) and pose.pitch_rad == 0.0
    np.testing.assert_allclose(pose.rotation @ pose.rotation.T, np.eye(3), atol=1e-12)
    plus_x = pose.corners_m[[0, 3], 2].mean()
    minus_x = pose.corners_m[[1, 2], 2].mean()
    assert plus_x < minus_x  # the +x edge is lower
    pose = plate_pose(np.array([0.0, 0.1, 0.0, 0.0, 0.0, 0.0]), P)  # pitch = +0.1
    assert pose.corners_m[[0, 1], 2].mean() < pose.corners_m[[2, 3], 2].mean()


# --- Bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize('action', [8, -1, True, 1.5, '2', None])
def test_bad_action_raises(action: object) -> None:
    env = ArmBalanceEnv()
    env.reset(seed=0)
    with pytest.raises(ConfigError, match=r'action must be an int in 0\.\.7'):
        env.step(action)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ('actions', 'match'),
    [
        (np.array([0, 8]), r'actions must be in 0\.\.7, got 8 for copy 1'),
        (np.array([0, -1]), r'got -1 for copy 1'),
        (np.array([0]), r'shape \(2,\)'),
        (np.array([0.0, 1.0]), r'int array'),
    ],
)
def test_bad_vector_actions_raise(actions: np.ndarray, match: str) -> None:
    vector = ArmBalanceVectorEnv(2)
    vector.reset(seed=0)
    with pytest.raises(ConfigError, match=match):
        vector.step(actions)


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'accel_rad_s2': 0.0}, 'accel_rad_s2 = 0.0 is invalid'),
        ({'gravity_m_s2': float('nan')}, 'gravity_m_s2'),
        ({'plate_size_x_m': -0.5}, 'plate_size_x_m = -0.5'),
        ({'step_ns': 0.01}, 'step_ns = 0.01 is invalid: expected a positive integer'),
        ({'position_lower_rad': (-1.0,) * 5}, 'position_lower_rad.*6 finite numbers'),
        ({'position_lower_rad': (0.1, -1, -1, -1, -1, -1)}, 'limits of joint_1_s.*lower < 0'),
        ({'position_upper_rad': (1, 1, 1, 1, 1, float('inf'))}, 'position_upper_rad'),
        ({'velocity_limit_rad_s': (1, 1, 0, 1, 1, 1)}, 'velocity_limit_rad_s of joint_3_u'),
        ({'init_joint_noise_rad': 2.0}, r'init_joint_noise_rad = 2.0 .*\[0, 1.0122\]'),
        ({'init_joint_noise_rad': -0.1}, 'init_joint_noise_rad'),
        ({'geometry': 'mh5f'}, 'geometry'),
    ],
)
def test_bad_params_raise(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ArmParams(**kwargs)  # type: ignore[arg-type]


def test_bad_geometry_raises() -> None:
    with pytest.raises(ConfigError, match='upper_arm_m = -0.31'):
        ArmGeometry(upper_arm_m=-0.31)


@pytest.mark.parametrize(
    ('build', 'match'),
    [
        (lambda: ArmBalanceEnv(ball_start='top'), "ball_start must be one of .*got 'top'"),
        (lambda: ArmBalanceEnv(max_episode_steps=0), 'max_episode_steps must be >= 1, got 0'),
        (lambda: ArmBalanceEnv(params='fast'), "params must be an ArmParams, got 'fast'"),
        (lambda: ArmBalanceVectorEnv(0), 'num_envs must be >= 1, got 0'),
        (lambda: ArmBalanceVectorEnv(2.0), 'num_envs must be an int'),
        (lambda: sample_start(np.random.default_rng(), 1, P, 'up'), 'ball_start'),
    ],
)
def test_bad_env_config_raises(build: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        build()  # type: ignore[operator]


def test_misuse_raises() -> None:
    with pytest.raises(IdrrlError, match='before reset'):
        ArmBalanceEnv().step(0)
    vector = ArmBalanceVectorEnv(2)
    with pytest.raises(IdrrlError, match='before reset'):
        vector.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(IdrrlError, match='before reset'):
        vector.reset_where(np.zeros(2, dtype=bool))
    vector.reset(seed=0)
    with pytest.raises(ConfigError, match=r'mask must be a bool array of shape \(2,\)'):
        vector.reset_where(np.zeros(2, dtype=np.int64))


def test_params_are_hashable_and_physics_is_pure() -> None:
    assert hash(ArmParams()) == hash(ArmParams())
    params = ArmParams(position_lower_rad=list(physics.MH5F_POSITION_LOWER_RAD))  # type: ignore[arg-type]
    assert params == ArmParams()
    state = make_state((0.1, 0.2, 0.3, 0.4), (0.1, 0.1, 0.1, 0.1), (0.0, 0.0, 0.1, 0.1))
    before = state.copy()
    step_dynamics(state, np.array([3]), P)
    np.testing.assert_array_equal(state, before)


def _numpy_step(monkeypatch: pytest.MonkeyPatch, state: np.ndarray, actions: np.ndarray,
                params: physics.ArmParams) -> physics.StepResult:
    """The numpy expressions alone: no compiled loop, accelerations from action_accelerations."""
    with monkeypatch.context() as m:
        m.setattr(physics, '_step_kernel', lambda: None)
        return physics.step_with_accelerations(
            state, physics.action_accelerations(actions, params), params)


def test_the_compiled_step_is_the_numpy_step_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """With numba a batch (B, 12) steps through one compiled loop: on random states in and
    beyond the box (saturated speeds, joints at their limits, balls off the plate), with every
    action, the next states, rewards and falls must be the numpy expressions' exactly."""
    if physics._step_kernel() is None:
        pytest.skip('numba is not installed: the numpy expressions are the only path')
    params = physics.ArmParams()
    low, high = physics.state_bounds(params)
    rng = np.random.default_rng(2)
    states = rng.uniform(1.5 * low, 1.5 * high, size=(4000, 12))
    actions = rng.integers(0, 8, size=4000)
    got = physics.step_dynamics(states, actions, params)
    want = _numpy_step(monkeypatch, states, actions, params)
    for a, b in zip(got, want, strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(np.signbit(a), np.signbit(b))
    assert 0 < want.terminated.sum() < 4000       # some fell, some did not
    # any accelerations (tests hold the arm still with zeros; saturation from large ones)
    acc = rng.uniform(-300.0, 300.0, size=(4000, 4))
    got = physics.step_with_accelerations(states, acc, params)
    with monkeypatch.context() as m:
        m.setattr(physics, '_step_kernel', lambda: None)
        want = physics.step_with_accelerations(states, acc, params)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)


def test_vector_env_runs_are_the_numpy_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Whole episodes through the vector env (falls, restarts, the step limit) compiled and
    not: every observation, reward and end flag the same."""
    if physics._step_kernel() is None:
        pytest.skip('numba is not installed: the numpy expressions are the only path')

    def run() -> list[np.ndarray]:
        rng = np.random.default_rng(0)
        vec = ArmBalanceVectorEnv(3, max_episode_steps=400)
        out = [vec.reset(seed=1)]
        for _ in range(2000):
            obs, rew, term, trunc = vec.step(rng.integers(0, 8, size=3))
            out += [obs, rew, term, trunc]
            if (term | trunc).any():
                out.append(vec.reset_where(term | trunc))
        return out

    fast = run()
    monkeypatch.setattr(physics, '_step_kernel', lambda: None)
    monkeypatch.setattr(physics, '_acceleration_table',
                        lambda params: physics.action_accelerations(np.arange(8), params))
    slow = run()
    assert len(fast) == len(slow)
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(a, b)
    assert any(x.any() for x in slow if x.dtype == bool)
