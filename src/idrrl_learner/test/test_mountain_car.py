"""Mountain Car 2D/3D/4D: dynamics, episode ends, seeding, single vs vector env, factories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from idrrl_learner.domains import known_domains, make_env, make_vector_env
from idrrl_learner.domains.mountain_car import (
    MountainCarEnv,
    MountainCarVectorEnv,
    mountain_car_spec,
    sample_start,
    step_dynamics,
)
from idrrl_learner.errors import ConfigError, IdrrlError


def hand_step(x: float, v: float, a: float) -> tuple[float, float]:
    """One axis of Mountain Car written out with scalar math, independent of the module."""
    v = v + 0.001 * a - 0.0025 * math.cos(3.0 * x)
    v = min(max(v, -0.07), 0.07)
    x = min(max(x + v, -1.2), 0.6)
    if x == -1.2 and v < 0.0:
        v = 0.0
    return x, v


def pump_action(obs: np.ndarray, n_axes: int) -> int:
    """Energy pumping: on the unfinished axis with the smallest speed, push along its velocity."""
    pos, vel = obs[:n_axes], obs[n_axes:]
    axis = int(np.argmin(np.where(pos >= 0.5, np.inf, np.abs(vel))))
    return 2 * axis + (2 if vel[axis] >= 0.0 else 1)


@pytest.mark.parametrize(
    ('x', 'v', 'action', 'accel'),
    [
        (-0.5, 0.0, 0, 0.0),
        (-0.5, 0.0, 1, -1.0),
        (-0.5, 0.0, 2, 1.0),
        (0.3, 0.02, 2, 1.0),
        (-1.0, -0.03, 1, -1.0),
    ],
)
def test_mc2d_step_matches_hand_computation(x: float, v: float, action: int, accel: float) -> None:
    pos, vel, reached = step_dynamics(np.array([x]), np.array([v]), action, 1)
    ex, ev = hand_step(x, v, accel)
    assert pos[0] == pytest.approx(ex, abs=1e-15)
    assert vel[0] == pytest.approx(ev, abs=1e-15)
    assert not reached


def test_first_step_from_rest_written_out() -> None:
    # v = 0.001 - 0.0025 cos(-1.5) = 0.000823157..., x = -0.5 + v
    pos, vel, _ = step_dynamics(np.array([-0.5]), np.array([0.0]), 2, 1)
    assert vel[0] == pytest.approx(0.001 - 0.0025 * 0.0707372016677029, rel=1e-12)
    assert pos[0] == pytest.approx(-0.5 + 0.000823156995830743, rel=1e-12)


@pytest.mark.parametrize(
    ('action', 'accel'), [(0, (0, 0)), (1, (-1, 0)), (2, (1, 0)), (3, (0, -1)), (4, (0, 1))]
)
def test_mc3d_action_moves_only_its_axis(action: int, accel: tuple[int, int]) -> None:
    start_pos, start_vel = np.array([-0.4, 0.1]), np.array([0.01, -0.02])
    pos, vel, _ = step_dynamics(start_pos, start_vel, action, 2)
    for k in range(2):
        ex, ev = hand_step(start_pos[k], start_vel[k], accel[k])
        assert pos[k] == pytest.approx(ex, abs=1e-15)
        assert vel[k] == pytest.approx(ev, abs=1e-15)


def test_mc4d_actions_cover_three_axes() -> None:
    pos0, vel0 = np.full(3, -0.5), np.zeros(3)
    neutral_vel = step_dynamics(pos0, vel0, 0, 3)[1]
    for action in range(1, 7):
        vel = step_dynamics(pos0, vel0, action, 3)[1]
        diff = vel - neutral_vel
        axis, sign = (action - 1) // 2, (-1.0 if action % 2 == 1 else 1.0)
        expected = np.zeros(3)
        expected[axis] = sign * 0.001
        np.testing.assert_allclose(diff, expected, atol=1e-15)


def test_velocity_is_clipped() -> None:
    # At x = 0 gravity pulls left by 0.0025; with -0.0699 and a left push, v would be -0.0734.
    pos, vel, _ = step_dynamics(np.array([0.0]), np.array([-0.0699]), 1, 1)
    assert vel[0] == -0.07
    assert pos[0] == pytest.approx(-0.07)
    pos, vel, _ = step_dynamics(np.array([-1.0]), np.array([0.0699]), 2, 1)
    assert vel[0] == 0.07


def test_left_wall_stops_the_car_only_on_that_axis() -> None:
    pos, vel, _ = step_dynamics(np.array([-1.19, -0.3]), np.array([-0.05, -0.01]), 0, 2)
    assert pos[0] == -1.2
    assert vel[0] == 0.0
    ex, ev = hand_step(-0.3, -0.01, 0.0)
    assert pos[1] == pytest.approx(ex)
    assert vel[1] == pytest.approx(ev) and vel[1] < 0.0
    # Leaving the wall with positive velocity keeps it.
    pos, vel, _ = step_dynamics(np.array([-1.2]), np.array([0.0]), 2, 1)
    assert vel[0] > 0.0 and pos[0] > -1.2


def test_right_edge_clips_position_and_keeps_velocity() -> None:
    pos, vel, reached = step_dynamics(np.array([0.59]), np.array([0.05]), 2, 1)
    assert pos[0] == 0.6
    assert vel[0] > 0.0
    assert reached


def test_goal_needs_every_axis() -> None:
    _, _, reached = step_dynamics(np.array([0.55, 0.0]), np.array([0.01, 0.0]), 0, 2)
    assert not reached
    _, _, reached = step_dynamics(np.array([0.55, 0.49]), np.array([0.01, 0.03]), 0, 2)
    assert reached


def test_dynamics_vectorise_over_batch_axes() -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(-1.2, 0.6, size=(4, 5, 2))
    vel = rng.uniform(-0.07, 0.07, size=(4, 5, 2))
    act = rng.integers(0, 5, size=(4, 5))
    bp, bv, br = step_dynamics(pos, vel, act, 2)
    assert bp.shape == (4, 5, 2) and br.shape == (4, 5)
    for i in range(4):
        for j in range(5):
            p, v, r = step_dynamics(pos[i, j], vel[i, j], int(act[i, j]), 2)
            np.testing.assert_array_equal(p, bp[i, j])
            np.testing.assert_array_equal(v, bv[i, j])
            assert r == br[i, j]


@pytest.mark.parametrize('n_axes', [1, 2, 3])
def test_pumping_reaches_goal_from_valley_with_goal_reward(n_axes: int) -> None:
    env = MountainCarEnv(n_axes=n_axes, start='valley', max_episode_steps=1000)
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        rewards = []
        terminated = truncated = False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(pump_action(obs, n_axes))
            rewards.append(reward)
        assert terminated and not truncated, f'seed {seed}: no goal in 1000 steps'
        assert info['reached_goal']
        assert np.all(obs[:n_axes] >= 0.5)
        assert rewards[-1] == 100.0
        assert all(r == -1.0 for r in rewards[:-1])
        assert info['elapsed_steps'] == len(rewards)
        if n_axes == 2:
            assert len(rewards) < 1000


def test_neutral_car_cannot_leave_the_valley() -> None:
    # A car that never pushes has no energy to climb: a sanity check on gravity's sign.
    env = MountainCarEnv(n_axes=2, start='valley', max_episode_steps=1000)
    obs, _ = env.reset(seed=0)
    for _ in range(1000):
        obs, _, terminated, truncated, _ = env.step(0)
        assert np.all(obs[:2] < 0.0)
    assert truncated and not terminated


def test_truncation_at_the_step_limit() -> None:
    env = MountainCarEnv(n_axes=2, start='valley', max_episode_steps=5)
    env.reset(seed=1)
    for step in range(1, 6):
        _, reward, terminated, truncated, info = env.step(0)
        assert reward == -1.0
        assert not terminated
        assert truncated == (step == 5)
        assert info['elapsed_steps'] == step
    with pytest.raises(IdrrlError, match='after the episode ended'):
        env.step(0)
    env.reset()
    env.step(0)


def test_step_before_reset_is_refused() -> None:
    with pytest.raises(IdrrlError, match='before reset'):
        MountainCarEnv().step(0)
    with pytest.raises(IdrrlError, match='before reset'):
        MountainCarVectorEnv(2).step(np.zeros(2, dtype=np.int64))
    with pytest.raises(IdrrlError, match='before reset'):
        MountainCarVectorEnv(2).reset_where(np.ones(2, dtype=bool))


@pytest.mark.parametrize('start', ['random', 'valley'])
def test_start_states_are_in_range(start: str) -> None:
    pos, vel = sample_start(np.random.default_rng(0), 5000, 3, start)
    if start == 'random':
        assert pos.min() >= -1.2 and pos.max() < 0.5
        assert vel.min() >= -0.07 and vel.max() <= 0.07
        assert vel.std() > 0.03
    else:
        assert pos.min() >= -0.6 and pos.max() <= -0.4
        assert np.all(vel == 0.0)


def test_seeding_is_reproducible() -> None:
    def run(seed: int) -> np.ndarray:
        env = MountainCarEnv(n_axes=2, max_episode_steps=50)
        rng = np.random.default_rng(99)
        out = [env.reset(seed=seed)[0]]
        for _ in range(3):
            done = False
            while not done:
                obs, _, term, trunc, _ = env.step(int(rng.integers(5)))
                out.append(obs)
                done = term or trunc
            out.append(env.reset()[0])
        return np.array(out)

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


def test_single_env_matches_vector_copy_zero() -> None:
    actions_rng = np.random.default_rng(5)
    single = MountainCarEnv(n_axes=2, max_episode_steps=200)
    vec = MountainCarVectorEnv(4, n_axes=2, max_episode_steps=200)
    obs, _ = single.reset(seed=11)
    vobs = vec.reset(seed=11)
    np.testing.assert_array_equal(obs, vobs[0])
    done = False
    while not done:
        acts = actions_rng.integers(0, 5, size=4)
        obs, reward, term, trunc, _ = single.step(int(acts[0]))
        vobs, vrew, vterm, vtrunc = vec.step(acts)
        np.testing.assert_array_equal(obs, vobs[0])
        assert (reward, term, trunc) == (vrew[0], vterm[0], vtrunc[0])
        done = term or trunc
        others = (vterm | vtrunc) & (np.arange(4) > 0)
        if others.any():
            vec.reset_where(others)


def test_single_env_matches_one_copy_vector_env_over_episodes() -> None:
    actions_rng = np.random.default_rng(6)
    single = MountainCarEnv(n_axes=3, max_episode_steps=30)
    vec = MountainCarVectorEnv(1, n_axes=3, max_episode_steps=30)
    obs, _ = single.reset(seed=2)
    vobs = vec.reset(seed=2)
    for _ in range(100):
        a = int(actions_rng.integers(7))
        obs, reward, term, trunc, _ = single.step(a)
        vobs, vrew, vterm, vtrunc = vec.step(np.array([a]))
        np.testing.assert_array_equal(obs, vobs[0])
        assert reward == vrew[0] and term == vterm[0] and trunc == vtrunc[0]
        if term or trunc:
            obs, _ = single.reset()
            vobs = vec.reset_where(vterm | vtrunc)
            np.testing.assert_array_equal(obs, vobs[0])


def test_vector_env_counters_and_reset_where() -> None:
    vec = MountainCarVectorEnv(3, n_axes=1, start='valley', max_episode_steps=4)
    vec.reset(seed=0)
    for _ in range(2):
        vec.step(np.zeros(3, dtype=np.int64))
    before = vec.reset_where(np.array([False, True, False]))
    np.testing.assert_array_equal(vec.elapsed_steps, [2, 0, 2])
    assert before.shape == (3, 2)
    for _ in range(2):
        _, reward, term, trunc = vec.step(np.zeros(3, dtype=np.int64))
    np.testing.assert_array_equal(trunc, [True, False, True])
    np.testing.assert_array_equal(term, [False, False, False])
    np.testing.assert_array_equal(reward, [-1.0, -1.0, -1.0])
    np.testing.assert_array_equal(vec.ended, [True, False, True])
    with pytest.raises(IdrrlError, match=r'copies \[0, 2\] have ended'):
        vec.step(np.zeros(3, dtype=np.int64))
    vec.reset_where(vec.ended)
    np.testing.assert_array_equal(vec.elapsed_steps, [0, 2, 0])
    vec.step(np.zeros(3, dtype=np.int64))


def test_vector_env_goal_gives_reward_and_termination() -> None:
    vec = MountainCarVectorEnv(2, n_axes=1, start='valley', max_episode_steps=1000)
    obs = vec.reset(seed=4)
    for _ in range(1000):
        acts = np.array([pump_action(o, 1) for o in obs])
        obs, reward, term, trunc = vec.step(acts)
        assert not trunc.any()
        if term.any():
            np.testing.assert_array_equal(reward, np.where(term, 100.0, -1.0))
            break
    else:
        pytest.fail('no copy reached the goal')


@pytest.mark.parametrize(('n_axes', 'bad'), [(1, 3), (2, 5), (2, -1), (3, 7)])
def test_invalid_action_is_named(n_axes: int, bad: int) -> None:
    env = MountainCarEnv(n_axes=n_axes)
    env.reset(seed=0)
    match = rf'action must be an int in 0\.\.{2 * n_axes}, got {bad}'
    with pytest.raises(ConfigError, match=match):
        env.step(bad)


@pytest.mark.parametrize('bad', [1.0, '1', True, None])
def test_non_int_action_is_refused(bad: object) -> None:
    env = MountainCarEnv()
    env.reset(seed=0)
    with pytest.raises(ConfigError, match='action must be an int'):
        env.step(bad)  # type: ignore[arg-type]


def test_vector_env_refuses_bad_actions() -> None:
    vec = MountainCarVectorEnv(3, n_axes=2)
    vec.reset(seed=0)
    with pytest.raises(ConfigError, match=r'got 9 for copy 1'):
        vec.step(np.array([0, 9, 1]))
    with pytest.raises(ConfigError, match=r'shape \(3,\)'):
        vec.step(np.array([0, 1]))
    with pytest.raises(ConfigError, match='int array'):
        vec.step(np.array([0.0, 1.0, 2.0]))
    with pytest.raises(ConfigError, match='mask must be a bool array'):
        vec.reset_where(np.array([1, 0, 1]))


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'n_axes': 0}, r'n_axes must be in 1\.\.3, got 0'),
        ({'n_axes': 4}, r'n_axes must be in 1\.\.3, got 4'),
        ({'n_axes': 2.0}, 'n_axes must be an int'),
        ({'start': 'hill'}, "start must be one of .*got 'hill'"),
        ({'max_episode_steps': 0}, 'max_episode_steps must be >= 1, got 0'),
        ({'max_episode_steps': True}, 'max_episode_steps must be an int'),
    ],
)
def test_bad_constructor_args(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        MountainCarEnv(**kwargs)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=match):
        MountainCarVectorEnv(2, **kwargs)  # type: ignore[arg-type]


def test_bad_num_envs() -> None:
    with pytest.raises(ConfigError, match='num_envs must be >= 1, got 0'):
        MountainCarVectorEnv(0)


@pytest.mark.parametrize(
    ('n_axes', 'name', 'names', 'n_actions'),
    [
        (1, 'mc2d', ('x', 'vx'), 3),
        (2, 'mc3d', ('x', 'y', 'vx', 'vy'), 5),
        (3, 'mc4d', ('x', 'y', 'z', 'vx', 'vy', 'vz'), 7),
    ],
)
def test_spec(n_axes: int, name: str, names: tuple[str, ...], n_actions: int) -> None:
    spec = mountain_car_spec(n_axes, 500)
    assert spec.name == name
    assert spec.state_names == names
    assert spec.n_states == 2 * n_axes
    assert spec.n_actions == n_actions == len(spec.action_names)
    assert spec.action_names[:3] == ('neutral', '-x', '+x')
    assert spec.max_episode_steps == 500
    assert spec.r_max == 100.0
    np.testing.assert_array_equal(spec.state_low, [-1.2] * n_axes + [-0.07] * n_axes)
    np.testing.assert_array_equal(spec.state_high, [0.6] * n_axes + [0.07] * n_axes)


def test_factories() -> None:
    assert {'mc2d', 'mc3d', 'mc4d'} <= set(known_domains())
    env = make_env('mc4d', start='valley', max_episode_steps=10)
    assert env.spec.name == 'mc4d' and env.spec.max_episode_steps == 10
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6,)
    vec = make_vector_env('mc2d', 3)
    assert vec.num_envs == 3 and vec.reset(seed=0).shape == (3, 2)
    with pytest.raises(ConfigError, match=r"unknown domain 'mc5d'; known domains: .*mc2d, mc3d"):
        make_env('mc5d')
    with pytest.raises(ConfigError, match='unknown domain'):
        make_vector_env('submarine', 2)
    with pytest.raises(ConfigError, match='fixes n_axes=2, got n_axes=1'):
        make_env('mc3d', n_axes=1)


def _rollout(domain: str, vector: bool, steps: int = 3000) -> list[np.ndarray]:
    """Every observation, reward and end flag of random actions, restarting ended copies."""
    rng = np.random.default_rng(0)
    out: list[np.ndarray] = []
    if vector:
        vec = make_vector_env(domain, 3, max_episode_steps=150)
        out.append(vec.reset(seed=3))
        for _ in range(steps):
            obs, rew, term, trunc = vec.step(rng.integers(0, vec.spec.n_actions, size=3))
            out += [obs, rew, term, trunc]
            if (term | trunc).any():
                out.append(vec.reset_where(term | trunc))
        return out
    env = make_env(domain, max_episode_steps=150)
    out.append(env.reset(seed=3)[0])
    for _ in range(steps):
        obs, rew, term, trunc, _ = env.step(int(rng.integers(0, env.spec.n_actions)))
        out += [obs, np.array(rew), np.array(term), np.array(trunc)]
        if term or trunc:
            out.append(env.reset()[0])
    return out


@pytest.mark.parametrize('domain', ['mc2d', 'mc3d', 'mc4d', 'mc2d-code', 'mc3d-code'])
@pytest.mark.parametrize('vector', [True, False])
def test_the_compiled_step_is_step_dynamics_bit_for_bit(
        domain: str, vector: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """With numba the envs step through one compiled loop (the cosine still numpy's): every
    observation, reward and end flag must be those of step_dynamics, over episodes that end
    both ways, with either left wall."""
    from idrrl_learner.domains import mountain_car

    if mountain_car._vector_step_kernel() is None:
        pytest.skip('numba is not installed: step_dynamics is the only path')
    fast = _rollout(domain, vector)
    monkeypatch.setattr(mountain_car, '_vector_step_kernel', lambda: None)
    slow = _rollout(domain, vector)
    assert len(fast) == len(slow)
    for a, b in zip(fast, slow, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    ends = [x for x in slow[1:] if x.dtype == bool]
    assert any(x.any() for x in ends)   # episodes ended, so resets were compared too


def test_a_refused_action_leaves_the_copies_as_they_were() -> None:
    """The compiled step checks every action before it moves any copy."""
    vec, ref = MountainCarVectorEnv(3, n_axes=2), MountainCarVectorEnv(3, n_axes=2)
    vec.reset(seed=5)
    ref.reset(seed=5)
    with pytest.raises(ConfigError, match=r'got 9 for copy 1'):
        vec.step(np.array([2, 9, 1]))
    with pytest.raises(ConfigError, match=r'got -1 for copy 2'):
        vec.step(np.array([2, 1, -1]))
    got, want = vec.step(np.array([2, 1, 4])), ref.step(np.array([2, 1, 4]))
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(vec.elapsed_steps, [1, 1, 1])
