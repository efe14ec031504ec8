"""The ball-balancing task as the thesis author's code poses it ('arm-code', arm_sim.task_code)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arm_sim import task_code as tc
from idrrl_common.errors import ConfigError, IdrrlError

DT = 0.01
G = 9.8


def _sim(**values: float) -> np.ndarray:
    sim = np.zeros((1, tc.N_SIM_STATE))
    for name, value in values.items():
        sim[0, tc.SIM_STATE_NAMES.index(name)] = value
    return sim


def test_layout_names_and_actions() -> None:
    assert tc.JOINTS == ('joint_2_l', 'joint_3_u', 'joint_4_r', 'joint_5_b', 'joint_6_t')
    assert tc.STATE_NAMES == ('joint_2_l_rad', 'joint_3_u_rad', 'joint_4_r_rad', 'joint_5_b_rad',
                              'joint_6_t_rad', 'ball_x_m', 'ball_y_m', 'ball_vx_m_s',
                              'ball_vy_m_s')
    spec = tc.code_arm_spec()
    assert spec.n_states == 9 and spec.n_actions == 11 and spec.max_episode_steps == 10_000
    assert spec.action_names[:2] == ('+joint_2_l', '-joint_2_l')
    assert spec.action_names[-1] == 'noop'
    no_noop = tc.code_arm_spec(params=tc.CodeArmParams(noop=False))
    assert no_noop.n_actions == 10 and 'noop' not in no_noop.action_names
    np.testing.assert_allclose(spec.state_high, [1.0] * 5 + [0.125, 0.125] +
                               [math.sqrt(2 * G * 0.25)] * 2)
    np.testing.assert_allclose(spec.state_low, -spec.state_high)


def test_one_action_moves_one_joint_exactly() -> None:
    params = tc.CodeArmParams()
    for action in range(10):
        nxt, reward, term = tc.step_sim(np.zeros((1, tc.N_SIM_STATE)), np.array([action]),
                                        params)
        joint, sign = action // 2, (1.0 if action % 2 == 0 else -1.0)
        q, w = nxt[0, tc.Q], nxt[0, tc.W]
        expect_q = np.zeros(5)
        expect_q[joint] = sign * 0.5 * 0.5 * DT * DT
        expect_w = np.zeros(5)
        expect_w[joint] = sign * 0.5 * DT
        np.testing.assert_allclose(q, expect_q, rtol=0, atol=1e-18)
        np.testing.assert_allclose(w, expect_w, rtol=0, atol=1e-18)
        assert reward[0] == 1.0 and not term[0]
    # The no-op accelerates nothing: a ball at rest on a level plate stays put.
    nxt, reward, term = tc.step_sim(_sim(ball_x_m=0.03), np.array([10]), params)
    np.testing.assert_array_equal(nxt, _sim(ball_x_m=0.03))


def test_plate_angles_and_ball_follow_the_code() -> None:
    """pitch = u + b - l drives x, roll = r + t drives y, with g = 9.8, the exact step."""
    params = tc.CodeArmParams()
    sim = _sim(joint_2_l_rad=0.1, joint_3_u_rad=0.05, joint_5_b_rad=0.02, joint_4_r_rad=-0.03,
               joint_6_t_rad=0.01, ball_vx_m_s=0.2, ball_vy_m_s=-0.1)
    nxt, _, _ = tc.step_sim(sim, np.array([10]), params)  # no-op: the angles stay
    pitch, roll = 0.05 + 0.02 - 0.1, -0.03 + 0.01
    ax, ay = G * math.sin(pitch), G * math.sin(roll)
    x = 0.2 * DT + 0.5 * ax * DT * DT
    y = -0.1 * DT + 0.5 * ay * DT * DT
    np.testing.assert_allclose(nxt[0, tc.BALL_P], [x, y], rtol=1e-12)
    np.testing.assert_allclose(nxt[0, tc.BALL_V], [0.2 + ax * DT, -0.1 + ay * DT], rtol=1e-12)
    # The angles after the step's joint update tilt the ball in the same step.
    nxt, _, _ = tc.step_sim(np.zeros((1, tc.N_SIM_STATE)), np.array([8]), params)  # +t
    q_t = 0.5 * 0.5 * DT * DT
    assert nxt[0, tc.BALL_V][1] == pytest.approx(G * math.sin(q_t) * DT, rel=1e-12)
    assert nxt[0, tc.BALL_V][0] == 0.0


def test_no_joint_limits() -> None:
    """The code's joints are unbounded: 3,000 steps of +u reach 0.5 * 0.5 * 30^2 rad."""
    params = tc.CodeArmParams()
    sim = np.zeros((1, tc.N_SIM_STATE))
    for _ in range(3000):
        sim, _, _ = tc.step_sim(sim, np.array([2]), params)
    assert sim[0, tc.Q][1] == pytest.approx(0.25 * 30.0 ** 2, rel=1e-9)  # 225 rad
    assert sim[0, tc.W][1] == pytest.approx(15.0, rel=1e-9)


def test_the_ball_falls_beyond_the_half_size_only() -> None:
    params = tc.CodeArmParams()
    # Exactly on the edge counts as on; beyond it is off (-1000, terminated).
    on = _sim(ball_y_m=0.125)
    nxt, reward, term = tc.step_sim(on, np.array([10]), params)
    assert not term[0] and reward[0] == 1.0
    off = _sim(ball_x_m=-0.1249, ball_vx_m_s=-0.1)
    nxt, reward, term = tc.step_sim(off, np.array([10]), params)
    assert nxt[0, tc.BALL_P][0] < -0.125 and term[0] and reward[0] == -1000.0


def test_start_states_and_seeding() -> None:
    env = tc.CodeArmVectorEnv(500)
    obs = env.reset(seed=3)
    assert obs.shape == (500, 9)
    np.testing.assert_array_equal(obs[:, :5], 0.0)
    np.testing.assert_array_equal(obs[:, 7:], 0.0)
    assert np.all(np.abs(obs[:, 5:7]) <= 0.05) and np.abs(obs[:, 5:7]).max() > 0.045
    np.testing.assert_array_equal(env.sim_state[:, tc.W], 0.0)
    single = tc.CodeArmEnv()
    s0, info = single.reset(seed=3)
    np.testing.assert_array_equal(s0, obs[0])
    assert info['joint_positions_rad'].shape == (6,)


def test_single_env_equals_copy_zero_and_truncates() -> None:
    rng = np.random.default_rng(1)
    actions = rng.integers(0, 11, size=40)
    single = tc.CodeArmEnv(max_episode_steps=40)
    vec = tc.CodeArmVectorEnv(3, max_episode_steps=40)
    s, _ = single.reset(seed=9)
    v = vec.reset(seed=9)
    np.testing.assert_array_equal(s, v[0])
    steps = 0
    for a in actions:
        s, r, term, trunc, info = single.step(int(a))
        v, rv, tv, uv = vec.step(np.array([a, 10, 10]))
        steps += 1
        np.testing.assert_array_equal(s, v[0])
        assert r == rv[0] and term == tv[0] and trunc == uv[0]
        if term or trunc:
            break
    assert term or (trunc and steps == 40)
    with pytest.raises(IdrrlError, match='reset'):
        single.step(0)


def test_bad_input_is_named() -> None:
    env = tc.CodeArmVectorEnv(2, tc.CodeArmParams(noop=False))
    env.reset(seed=0)
    with pytest.raises(ConfigError, match=r'0\.\.9, got 10 for copy 1'):
        env.step(np.array([0, 10]))
    with pytest.raises(ConfigError, match='shape'):
        env.step(np.array([0]))
    with pytest.raises(ConfigError, match='ball_start_half_width_m'):
        tc.CodeArmParams(ball_start_half_width_m=0.2)
    with pytest.raises(ConfigError, match='gravity_m_s2'):
        tc.CodeArmParams(gravity_m_s2=float('nan'))
    with pytest.raises(ConfigError, match='not a valid CodeArmParams'):
        tc.CodeArmVectorEnv(1, {'plate': 1.0})
    with pytest.raises(ConfigError, match='action must be an int'):
        tc.CodeArmEnv().step(True)  # type: ignore[arg-type]


def test_registered_by_name_for_experiments() -> None:
    from idrrl_learner.domains import make_vector_env

    env = make_vector_env('arm-code', 2, params={'noop': False}, max_episode_steps=5)
    assert env.spec.n_actions == 10 and env.spec.max_episode_steps == 5


@pytest.mark.parametrize('noop', [True, False])
def test_compiled_step_is_the_numpy_step_bit_for_bit(monkeypatch: pytest.MonkeyPatch,
                                                     noop: bool) -> None:
    params = tc.CodeArmParams(noop=noop)
    rng = np.random.default_rng(7)
    sim = rng.normal(0.0, 0.3, size=(4000, tc.N_SIM_STATE))
    sim[:, tc.BALL_P] = rng.uniform(-0.14, 0.14, size=(4000, 2))  # some end off the plate
    sim[:5] = 0.0  # exact zeros: signed-zero accelerations of the no-op and the others
    acts = rng.integers(0, params.n_actions, size=4000)
    assert tc._step_kernel() is not None  # numba is in requirements.txt
    fast = tc._step(sim, acts, params)
    monkeypatch.setattr(tc, '_step_kernel', lambda: None)
    slow = tc._step(sim, acts, params)
    assert 0 < fast[2].sum() < 4000  # both outcomes are exercised
    for a, b in zip(fast, slow, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert np.array_equal(a, b)
        assert np.array_equal(np.signbit(a), np.signbit(b))
    np.testing.assert_array_equal(fast[3], tc.observe(fast[0]))


def test_vector_env_runs_the_same_with_and_without_the_compiled_step(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def run() -> tuple[list[np.ndarray], int]:
        env = tc.CodeArmVectorEnv(6, max_episode_steps=300)
        out, falls = [env.reset(seed=3)], 0
        rng = np.random.default_rng(0)
        for _ in range(3000):
            o, r, term, trunc = env.step(rng.integers(0, 11, size=6))
            out += [o, r, term, trunc, env.sim_state]
            falls += int(term.sum())
            if (term | trunc).any():
                out.append(env.reset_where(term | trunc))
        return out, falls

    fast, falls = run()
    monkeypatch.setattr(tc, '_step_kernel', lambda: None)
    slow, _ = run()
    assert falls > 0 and len(fast) == len(slow)
    for a, b in zip(fast, slow, strict=True):
        assert np.array_equal(a, b)
