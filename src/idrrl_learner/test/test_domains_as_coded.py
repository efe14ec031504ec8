"""The '-code' domains: Mountain Car and the swimmers as the author's code has them.

Each test checks a behaviour the thesis's reading does not have (or has differently), with
margins a wrong implementation fails; the text domains' own tests are test_mountain_car.py and
test_swimmer.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from idrrl_learner.domains import known_domains, make_env, make_vector_env
from idrrl_learner.domains.mountain_car import MountainCarEnv, step_dynamics
from idrrl_learner.domains.swimmer import (
    MAX_LINKS,
    SwimmerEnv,
    action_torques,
    small_action_torques,
    torques_to_action,
)
from idrrl_learner.errors import ConfigError

# --- Mountain Car ------------------------------------------------------------------------------


def hand_step(x: float, v: float, a: float, *, keep: bool) -> tuple[float, float]:
    """One axis written out with scalar math; ``keep`` keeps the velocity at the left wall."""
    v = min(max(v + 0.001 * a - 0.0025 * math.cos(3.0 * x), -0.07), 0.07)
    x = min(max(x + v, -1.2), 0.6)
    if not keep and x == -1.2 and v < 0.0:
        v = 0.0
    return x, v


def pump_action(obs: np.ndarray, n_axes: int) -> int:
    """Energy pumping: on the unfinished axis with the smallest speed, push along its velocity."""
    pos, vel = obs[:n_axes], obs[n_axes:]
    axis = int(np.argmin(np.where(pos >= 0.5, np.inf, np.abs(vel))))
    return 2 * axis + (2 if vel[axis] >= 0.0 else 1)


def test_left_wall_keeps_the_velocity_only_when_asked() -> None:
    x0, v0 = -1.15, -0.07
    ex, ev = hand_step(x0, v0, -1.0, keep=True)
    assert ex == -1.2 and ev < -0.06
    pos, vel, _ = step_dynamics(np.array([x0]), np.array([v0]), 1, 1, left_wall='keep')
    assert pos[0] == ex and vel[0] == pytest.approx(ev, abs=1e-15)
    pos, vel, _ = step_dynamics(np.array([x0]), np.array([v0]), 1, 1)
    assert pos[0] == -1.2 and vel[0] == 0.0
    # Only the axis at the wall is affected, and only when its velocity points into the wall.
    pos, vel, _ = step_dynamics(
        np.array([-1.15, -0.5]), np.array([-0.07, -0.02]), 0, 2, left_wall='keep'
    )
    assert pos[0] == -1.2 and vel[0] < -0.06 and vel[1] < 0.0


@pytest.mark.parametrize(('name', 'at_wall_negative'), [('mc2d-code', True), ('mc2d', False)])
def test_left_wall_in_the_environments(name: str, at_wall_negative: bool) -> None:
    # Pump from the same start until the goal: the text car stops dead at the left wall (and
    # leaves it on the next step), the coded car sits at -1.2 with a negative velocity (still
    # pushing left) for many steps until gravity turns it round.
    env = make_env(name, start='valley')
    obs, _ = env.reset(seed=3)
    at_wall = []
    for _ in range(1000):
        obs, _, terminated, _, _ = env.step(pump_action(obs, 1))
        if obs[0] == -1.2:
            at_wall.append(obs[1])
        if terminated:
            break
    assert terminated and at_wall, 'the car never reached the left wall'
    if at_wall_negative:
        assert min(at_wall) < -0.02 and len(at_wall) >= 10
        assert np.all(np.diff(at_wall) > 0.0)  # gravity slows it down step by step
    else:
        assert all(v == 0.0 for v in at_wall) and len(at_wall) <= 2


@pytest.mark.parametrize(
    ('name', 'n_axes', 'goal_reward'),
    [('mc2d-code', 1, 0.0), ('mc3d-code', 2, 0.0), ('mc4d-code', 3, 100.0)],
)
def test_goal_reward_and_r_max(name: str, n_axes: int, goal_reward: float) -> None:
    env = make_env(name)
    spec = env.spec
    assert spec.name == name and spec.r_max == goal_reward
    assert spec.max_episode_steps == 2000 and spec.n_actions == 2 * n_axes + 1
    obs, _ = env.reset(seed=11)
    rewards = []
    for _ in range(2000):
        obs, reward, terminated, truncated, info = env.step(pump_action(obs, n_axes))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and not truncated and info['reached_goal']
    assert rewards[-1] == goal_reward and set(rewards[:-1]) == {-1.0}
    goal = 0.6 if n_axes == 1 else 0.5
    assert np.all(obs[:n_axes] >= goal)


def test_text_names_keep_their_reward() -> None:
    for name in ('mc2d', 'mc3d', 'mc4d'):
        assert make_env(name).spec.r_max == 100.0
    assert MountainCarEnv(1, goal_reward=-5.0).spec.r_max == -1.0


def test_mc2d_code_goal_is_at_0_6() -> None:
    pos, _, reached = step_dynamics(np.array([0.5]), np.array([0.05]), 2, 1, goal_position=0.6)
    assert 0.55 < pos[0] < 0.6 and not reached
    assert step_dynamics(np.array([0.5]), np.array([0.05]), 2, 1)[2]  # the text's 0.5
    pos, _, reached = step_dynamics(np.array([0.58]), np.array([0.05]), 2, 1, goal_position=0.6)
    assert pos[0] == 0.6 and reached  # clipped to 0.6
    # Same start, same pumping: the text episode ends at x >= 0.5, the coded one drives on
    # through [0.5, 0.6) and ends only on the clip at 0.6.
    lengths = {}
    for name in ('mc2d', 'mc2d-code'):
        env = make_env(name, start='valley')
        obs, _ = env.reset(seed=5)
        passed = 0
        for _ in range(1000):
            obs, _, terminated, _, _ = env.step(pump_action(obs, 1))
            if not terminated and obs[0] >= 0.5:
                passed += 1
            if terminated:
                break
        assert terminated
        lengths[name] = env.elapsed_steps
        if name == 'mc2d':
            assert passed == 0 and 0.5 <= obs[0]
        else:
            # At most 0.07 per step: the car cannot jump from below 0.5 to 0.6.
            assert passed >= 1 and obs[0] == 0.6
    assert lengths['mc2d-code'] > lengths['mc2d']


def test_box_start_covers_the_whole_box() -> None:
    obs = make_vector_env('mc3d-code', 20_000).reset(seed=0)
    pos, vel = obs[:, :2], obs[:, 2:]
    assert pos.min() >= -1.2 and pos.max() < 0.6 and np.abs(vel).max() <= 0.07
    assert pos.min() < -1.19 and pos.max() > 0.59
    assert vel.min() < -0.069 and vel.max() > 0.069
    # Uniform: the fraction above 0.5 is 0.1 / 1.8 = 5.6 % per axis, below -1.0 is 11 %.
    assert np.mean(pos > 0.5) == pytest.approx(0.1 / 1.8, abs=0.005)
    assert np.mean(pos < -1.0) == pytest.approx(0.2 / 1.8, abs=0.006)
    # The thesis's 'random' start never reaches 0.5.
    text = make_vector_env('mc3d', 20_000).reset(seed=0)
    assert text[:, :2].max() < 0.5


def test_a_start_at_the_goal_takes_one_ordinary_step() -> None:
    vec = make_vector_env('mc3d-code', 20_000)
    obs = vec.reset(seed=1)
    at_goal = np.all(obs[:, :2] >= 0.5, axis=1)
    assert at_goal.sum() >= 20  # 0.31 % of the starts
    assert not vec.ended.any()  # reset ends nothing
    nxt, reward, terminated, truncated = vec.step(np.zeros(20_000, dtype=np.int64))
    still = np.all(nxt[:, :2] >= 0.5, axis=1)
    np.testing.assert_array_equal(terminated, still)
    stayed, left = at_goal & still, at_goal & ~still
    assert stayed.sum() >= 5 and left.sum() >= 2  # both happen
    assert np.all(reward[stayed] == 0.0) and np.all(reward[left] == -1.0)
    assert not truncated.any()
    # The same with the single env: find a seed whose start is at the goal.
    env = make_env('mc3d-code')
    for seed in range(5000):
        obs, _ = env.reset(seed=seed)
        if np.all(obs[:2] >= 0.5):
            break
    assert np.all(obs[:2] >= 0.5)
    nxt, reward, terminated, _, _ = env.step(0)
    assert terminated == bool(np.all(nxt[:2] >= 0.5))
    assert reward == (0.0 if terminated else -1.0)
    # MC2D's goal of 0.6 is never drawn.
    assert make_vector_env('mc2d-code', 20_000).reset(seed=2)[:, 0].max() < 0.6


def test_code_episodes_truncate_after_2000_steps() -> None:
    env = make_env('mc2d-code')
    obs, _ = env.reset(seed=0)
    assert obs[0] < 0.3
    for t in range(1, 2001):
        # Brake: push against the velocity, so the car settles in the valley.
        obs, reward, terminated, truncated, info = env.step(1 if obs[1] > 0.0 else 2)
        assert not terminated and reward == -1.0
        assert truncated == (t == 2000)
    assert info['elapsed_steps'] == 2000
    # The episode length is only a default; the dynamics are fixed.
    assert make_env('mc4d-code', max_episode_steps=50).spec.max_episode_steps == 50
    assert make_vector_env('mc3d-code', 2, start='valley').start == 'valley'
    with pytest.raises(ConfigError, match="fixes left_wall='keep', got left_wall='stop'"):
        make_env('mc2d-code', left_wall='stop')
    with pytest.raises(ConfigError, match='fixes goal_reward=100.0, got goal_reward=0'):
        make_vector_env('mc4d', 2, goal_reward=0)


def test_vector_copy_0_equals_the_single_env_mc() -> None:
    env = make_env('mc4d-code')
    vec = make_vector_env('mc4d-code', 4)
    obs, _ = env.reset(seed=9)
    vobs = vec.reset(seed=9)
    np.testing.assert_array_equal(vobs[0], obs)
    rng = np.random.default_rng(0)
    for _ in range(300):
        acts = rng.integers(7, size=4)
        obs, reward, terminated, truncated, _ = env.step(int(acts[0]))
        vobs, vrew, vterm, vtrunc = vec.step(acts)
        np.testing.assert_array_equal(vobs[0], obs)
        assert (vrew[0], vterm[0], vtrunc[0]) == (reward, terminated, truncated)
        if vterm.any() or vtrunc.any():
            break


def test_names_and_bad_values() -> None:
    assert {'mc2d-code', 'mc3d-code', 'mc4d-code'} <= set(known_domains())
    assert MountainCarEnv(1, left_wall='keep').spec.name == 'mc2d[left_wall=keep]'
    assert MountainCarEnv(3, left_wall='keep').spec.name == 'mc4d-code'
    custom = MountainCarEnv(2, goal_reward=0.0, goal_position=0.55).spec.name
    assert custom == 'mc3d[goal_reward=0,goal_position=0.55]'
    with pytest.raises(ConfigError, match="left_wall must be one of .*, got 'bounce'"):
        MountainCarEnv(1, left_wall='bounce')
    with pytest.raises(ConfigError, match=r'goal_position must be in \(-1.2, 0.6\], got 0.7'):
        MountainCarEnv(1, goal_position=0.7)
    with pytest.raises(ConfigError, match='goal_reward must be finite, got nan'):
        MountainCarEnv(1, goal_reward=float('nan'))
    with pytest.raises(ConfigError, match="start must be one of .*'box'.*, got 'edge'"):
        make_env('mc2d-code', start='edge')


# --- Swimmers ----------------------------------------------------------------------------------


def _code_order(n: int) -> list[int]:
    """Indices into the text observation [theta, omega, vx, vy] giving the author's order."""
    return [2 * n, 2 * n + 1] + [i for k in range(n) for i in (k, n + k)]


def _full_action(row: np.ndarray) -> int:
    return torques_to_action(np.sign(row).astype(int).tolist())


@pytest.mark.parametrize(('n', 'actions'), [(3, 'small'), (4, 'small'), (3, 'full')])
def test_code_observation_is_the_text_observation_reordered(n: int, actions: str) -> None:
    name = f'swimmer{n}-code' + ('-full' if actions == 'full' else '')
    code = make_env(name)
    text = SwimmerEnv(n, start_angle=1.0)
    table = small_action_torques(n) if actions == 'small' else action_torques(n)
    order = _code_order(n)
    oc, _ = code.reset(seed=4)
    ot, _ = text.reset(seed=4)
    np.testing.assert_array_equal(oc, ot[order])
    rng = np.random.default_rng(n)
    for t in range(60):
        if t % 10 == 0:
            a = int(rng.integers(1, len(table)))
        oc, _, _, _, _ = code.step(a)
        ot, _, _, _, _ = text.step(_full_action(table[a]))
        np.testing.assert_array_equal(oc, ot[order])
    assert np.all(np.abs(oc[2::2]) <= math.pi)
    assert code.spec.state_names[:4] == ('vx_m_s', 'vy_m_s', 'theta1_rad', 'omega1_rad_s')


def test_reward_is_the_centre_x_velocity_after_the_step() -> None:
    env = make_env('swimmer3-code')
    obs, _ = env.reset(seed=4)
    assert obs[0] == 0.0 and obs[1] == 0.0  # at rest
    rng = np.random.default_rng(4)
    xs, vs = [env.center_of_mass[0]], [0.0]
    for t in range(100):
        if t % 25 == 0:
            a = int(rng.integers(1, env.spec.n_actions))
        obs, reward, terminated, _, _ = env.step(a)
        assert reward == obs[0] and not terminated
        xs.append(env.center_of_mass[0])
        vs.append(reward)
    assert abs(vs[1]) > 1e-3  # the first step from rest already moves: not the velocity before
    x, v = np.array(xs), np.array(vs)
    # The centre's displacement over a step is the mean of its velocity over the step: the
    # trapezoid of the end-of-step velocities. The residual (~0.004 m/s RMS, whatever the
    # step length) is explicit Euler's: positions and velocities are stepped separately.
    # Rewarding the velocity one step late would leave 0.014 m/s, the displacement 0.17 m/s.
    error = np.diff(x) / env.params.dt_s - (v[1:] + v[:-1]) / 2.0
    assert np.sqrt(np.mean(error**2)) < 0.006 and np.abs(error).max() < 0.02
    assert np.sqrt(np.mean(v**2)) > 0.1  # the stroke did swim
    assert env.spec.r_max == 1.0
    # The text swimmer of the same run is rewarded with the displacement.
    text = SwimmerEnv(3, start_angle=1.0)
    text.reset(seed=4)
    _, r_text, _, _, _ = text.step(_full_action(small_action_torques(3)[1]))
    code = make_env('swimmer3-code')
    code.reset(seed=4)
    _, r_code, _, _, _ = code.step(1)
    assert r_text == pytest.approx(text.center_of_mass[0] - 0.0, abs=1e-12)
    assert abs(r_code) > 10 * abs(r_text)


@pytest.mark.parametrize('n', range(2, MAX_LINKS + 1))
def test_small_action_set_torques_one_joint_at_a_time(n: int) -> None:
    spec = make_env(f'swimmer{n}-code').spec
    assert spec.n_actions == 2 * (n - 1) + 1 == len(spec.action_names)
    table = small_action_torques(n, 3.0)
    assert table.shape == (2 * (n - 1) + 1, n - 1)
    assert np.all(table[0] == 0.0)
    for j in range(1, n):
        for a, sign in ((2 * j - 1, -1.0), (2 * j, 1.0)):
            expected = np.zeros(n - 1)
            expected[j - 1] = 3.0 * sign
            np.testing.assert_array_equal(table[a], expected)
    assert spec.action_names[0] == 'u=(' + ','.join(['0'] * (n - 1)) + ')'
    if n <= 6:  # 3^(n-1) actions, the same table as the text
        full = make_env(f'swimmer{n}-code-full').spec
        assert full.n_actions == 3 ** (n - 1)
        assert full.action_names == make_env(f'swimmer{n}').spec.action_names


def test_small_action_moves_the_swimmer_as_its_torques_do() -> None:
    # Action 4 of a 4-link swimmer torques joint 2 alone (+3 N m): the text swimmer driven by
    # the full action with those torques follows the same trajectory.
    code = make_env('swimmer4-code')
    text = SwimmerEnv(4, start_angle=1.0)
    code.reset(seed=2)
    text.reset(seed=2)
    full = torques_to_action([0, 1, 0])
    for _ in range(20):
        oc, _, _, _, _ = code.step(4)
        ot, _, _, _, _ = text.step(full)
    np.testing.assert_array_equal(oc, ot[_code_order(4)])
    other = SwimmerEnv(4, start_angle=1.0)
    other.reset(seed=2)
    for _ in range(20):
        oo, _, _, _, _ = other.step(torques_to_action([1, 0, 0]))
    assert np.abs(oo - ot).max() > 0.1


def test_start_at_rest_with_angles_in_plus_minus_one() -> None:
    env = make_env('swimmer3-code')
    angles = []
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs[[0, 1, 3, 5, 7]], 0.0)
        angles.append(obs[[2, 4, 6]])
    angles = np.array(angles)
    assert np.abs(angles).max() <= 1.0
    assert angles.min() < -0.95 and angles.max() > 0.95
    assert np.std(angles) == pytest.approx(1.0 / math.sqrt(3.0), abs=0.05)  # uniform


def test_state_box_and_tile_widths() -> None:
    spec = make_vector_env('swimmer6-code', 2).spec
    high = np.array([1.0, 1.0] + [3.2, 8.0] * 6)
    np.testing.assert_array_equal(spec.state_high, high)
    np.testing.assert_array_equal(spec.state_low, -high)
    np.testing.assert_allclose((spec.state_high - spec.state_low) / 4.0,
                               [0.5, 0.5] + [1.6, 4.0] * 6)
    assert spec.n_states == 14 and spec.r_max == 1.0 and spec.max_episode_steps == 1500
    assert spec.name == 'swimmer6-code'
    # The box and the start are defaults a caller may change; the layout and reward are not.
    wide = make_env('swimmer3-code', omega_bound=10.0, start_angle=0.5).spec
    assert wide.state_high[3] == 10.0
    with pytest.raises(ConfigError, match="fixes layout='code', got layout='text'"):
        make_env('swimmer3-code', layout='text')
    with pytest.raises(ConfigError, match="fixes reward='displacement'"):
        make_env('swimmer3', reward='velocity')
    with pytest.raises(ConfigError, match="actions must be one of .*, got 'tiny'"):
        SwimmerEnv(3, actions='tiny')
    assert SwimmerEnv(3, reward='velocity').spec.name == 'swimmer3[reward=velocity]'


def test_code_episodes_truncate_after_1500_steps() -> None:
    env = make_env('swimmer2-code')
    env.reset(seed=0)
    for t in range(1, 1501):
        _, _, terminated, truncated, info = env.step((t // 20) % 3)
        assert not terminated
        assert truncated == (t == 1500)
    assert info['elapsed_steps'] == 1500


def test_vector_copy_0_equals_the_single_env_swimmer() -> None:
    env = make_env('swimmer3-code')
    vec = make_vector_env('swimmer3-code', 3)
    obs, _ = env.reset(seed=7)
    vobs = vec.reset(seed=7)
    np.testing.assert_array_equal(vobs[0], obs)
    rng = np.random.default_rng(1)
    for _ in range(30):
        acts = rng.integers(5, size=3)
        obs, reward, _, _, _ = env.step(int(acts[0]))
        vobs, vrew, vterm, _ = vec.step(acts)
        np.testing.assert_array_equal(vobs[0], obs)
        assert vrew[0] == reward and not vterm.any()
    assert not np.array_equal(vobs[0], vobs[1])
