"""The maze as the author's code poses it ('maze-code'): layout, laser rule, rewards, the trap,
the true path, the protocol."""

from __future__ import annotations

import math

import numpy as np
import pytest

from idrrl_learner.domains import make_env, make_vector_env
from idrrl_learner.domains.maze_code import (
    ACTION_NAMES,
    CODE_LAYOUT,
    DT_S,
    GOAL_REWARD,
    START,
    TARGET,
    TRUE_PATH,
    WALL_PENALTY,
    WALLS,
    CodeMazeLayout,
    MazeCodeEnv,
    MazeCodeVectorEnv,
    action_velocities,
    move,
    wrap_angle,
)
from idrrl_learner.errors import ConfigError, IdrrlError

FORWARD, LEFT, RIGHT = 0, 1, 2
LAY = CODE_LAYOUT
D_START = math.dist(START, TARGET)


def place(env: MazeCodeVectorEnv, states) -> None:
    """Put the copies at given poses (white-box: for geometric checks only)."""
    env._state = np.array(states, dtype=np.float64)
    env._dist = env.layout.distance_to_target(env._state[:, :2])
    env._unsafe = env.layout.unsafe(env._state)


def greedy(obs: np.ndarray, unsafe: bool, rng: np.random.Generator | None = None) -> int:
    """The action whose next position is nearest the target in a straight line (the lure).

    Ties (a blocked robot only turns on the spot: every action keeps the distance) go to the
    lowest index, or to a random one with ``rng``.
    """
    v = np.zeros(3) if unsafe else np.full(3, 0.5)
    nxt = move(np.repeat(obs[None], 3, axis=0), v, np.array([0.0, 1.0, -1.0]))
    d = LAY.distance_to_target(nxt[:, :2])
    best = np.flatnonzero(d <= d.min() + 1e-12)
    return int(best[0] if rng is None else rng.choice(best))


def pursuit(obs: np.ndarray, lookahead_m: float = 1.0, deadband_rad: float = 0.05) -> int:
    """Pure pursuit of the true path with the 3 actions: aim at the path point 1 m ahead of the
    robot's projection; turn (at 1 rad/s) while the heading is off by more than 0.05 rad."""
    along, _ = LAY.path_position(obs[None, :2])
    tx, ty = LAY.path_point(along[0] + lookahead_m)[0]
    err = float(wrap_angle(math.atan2(ty - obs[1], tx - obs[0]) - obs[2]))
    return LEFT if err > deadband_rad else RIGHT if err < -deadband_rad else FORWARD


def run(policy, seed: int, max_steps: int = 1000):
    """One episode of MazeCodeEnv; returns the poses, rewards, infos and the end flags."""
    env = MazeCodeEnv(max_steps)
    obs, _ = env.reset(seed=seed)
    poses, rewards, infos = [obs], [], []
    while True:
        obs, r, term, trunc, info = env.step(policy(obs, env))
        poses.append(obs)
        rewards.append(r)
        infos.append(info)
        if term or trunc:
            return np.array(poses), np.array(rewards), infos, term, trunc


def brute_laser(state) -> float:
    """The laser's shortest reading by sampling every wall's outline every ~1 mm.

    A side is sampled only while it may hold a sample nearer than the best so far: sides in
    order of their distance to the laser point, stopping at the first one farther than that
    best (none of its samples can be nearer), so the minimum is the one over all samples.
    """
    lp = LAY.laser_point(np.array([state]))[0]
    h = np.array([math.cos(state[2]), math.sin(state[2])])
    polys = LAY.wall_polygons()
    starts = polys.reshape(-1, 2)
    ends = np.roll(polys, -1, axis=1).reshape(-1, 2)
    side = ends - starts
    u = np.clip(np.einsum('ij,ij->i', lp - starts, side) / np.einsum('ij,ij->i', side, side),
                0.0, 1.0)
    nearest = np.hypot(*(lp - (starts + u[:, None] * side)).T)   # of each whole side
    best = math.inf
    t = np.linspace(0.0, 1.0, 8000)[:, None]
    for k in np.argsort(nearest, kind='stable'):
        if nearest[k] > best + 1e-9:
            break
        pts = starts[k] + t * (ends[k] - starts[k])
        ahead = (pts - lp) @ h >= 0.0
        if ahead.any():
            best = min(best, float(np.hypot(*(pts[ahead] - lp).T).min()))
    return best


# --- spec, registry, layout ---------------------------------------------------------------------

def test_spec_actions_and_registry() -> None:
    env = make_env('maze-code')
    spec = env.spec
    assert spec.name == 'maze-code' and spec.n_actions == 3
    assert spec.action_names == ACTION_NAMES == ('forward', 'forward+left', 'forward+right')
    assert spec.state_names == ('x_m', 'y_m', 'theta_rad')
    # The code's get_min_ranges / get_max_ranges.
    np.testing.assert_allclose(spec.state_low, [-7.0, -8.0, -math.pi])
    np.testing.assert_allclose(spec.state_high, [8.2, 7.0, math.pi])
    assert spec.max_episode_steps == 1000 and spec.r_max == GOAL_REWARD == 1000.0
    v, w = action_velocities(np.arange(3))
    np.testing.assert_array_equal(v, [0.5, 0.5, 0.5])     # always forward at 0.5 m/s
    np.testing.assert_array_equal(w, [0.0, 1.0, -1.0])
    venv = make_vector_env('maze-code', 4)
    obs = venv.reset(seed=2)
    np.testing.assert_array_equal(obs[:, :2], np.zeros((4, 2)))
    assert len(set(obs[:, 2].tolist())) == 4 and np.all(np.abs(obs[:, 2]) <= math.pi)
    # The text's maze is untouched.
    assert make_env('maze').spec.n_actions == 9 and make_env('maze').spec.name == 'maze'
    with pytest.raises(ConfigError, match="as in the author's code: .*maze-code"):
        make_env('maze-cod')


def test_layout_is_the_world_files_walls() -> None:
    assert len(WALLS) == 13 and all(w.length_m == 7.5 and w.thickness_m == 0.2 for w in WALLS)
    corners = LAY.wall_polygons()
    assert corners.shape == (13, 4, 2)
    # Each rectangle: sides 7.5 m and 0.2 m, whatever its yaw.
    sides = np.hypot(*np.diff(np.concatenate([corners, corners[:, :1]], axis=1), axis=1)
                     .transpose(2, 0, 1))
    np.testing.assert_allclose(np.sort(sides, axis=1), np.tile([0.2, 0.2, 7.5, 7.5], (13, 1)))
    # Inner U: left wall at x = -2.65 (faces -2.75 / -2.55), top wall y = 4, right x = 4.67.
    d = LAY.distance_to_walls(np.array([[-2.0, -5.0], [1.0, 3.0], [4.0, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(d, [0.548, 0.9, 0.569, 2.539], atol=0.005)
    assert LAY.inside_walls(np.array([[-2.65, -6.0], [1.0, 4.0], [4.67, 1.0]])).all()
    # The only way out of the U: below the inner right wall's end (y = -3.48).
    clear = LAY.segment_clear(np.array([[3.0, -5.0], [3.0, 0.0], [3.0, -3.3], [-2.0, -6.0]]),
                              np.array([[6.0, -5.0], [6.0, 0.0], [6.0, -3.3], [-4.0, -6.0]]))
    assert clear.tolist() == [True, False, False, False]
    # The outer box is closed: every ray of 25 m from the start hits a wall.
    ang = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    far = 25.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    assert not LAY.segment_clear(np.zeros_like(far), far).any()
    # ... and so is the corridor ring: from the right corridor, rays end inside the box.
    assert not LAY.segment_clear(np.tile([6.4, 0.0], (720, 1)), far + [6.4, 0.0]).any()
    # The goal is 7.63 m away, behind the inner left wall.
    assert LAY.distance_to_target(np.array(START)) == pytest.approx(7.6322, abs=1e-4)
    assert not LAY.segment_clear(np.array([START]), np.array([TARGET]))[0]


@pytest.mark.parametrize(('p', 'inside'), [
    ((-4.5, -6.0), True), ((-6.5, -7.0), True), ((-2.5, -5.0), True),   # closed box
    ((-2.49, -6.0), False), ((-4.5, -4.99), False), ((-6.51, -6.0), False), ((0.0, 0.0), False),
])
def test_goal_box_is_closed(p, inside) -> None:
    assert bool(LAY.in_goal(np.array([p]))[0]) is inside
    assert LAY.goal_box == (-6.5, -7.0, -2.5, -5.0)


# --- kinematics, the laser rule, rewards ---------------------------------------------------------

def test_one_step_of_each_action_is_the_unicycle_arc() -> None:
    env = MazeCodeVectorEnv(3)
    env.reset(seed=0)
    th = 0.3
    place(env, [[0.0, 0.0, th]] * 3)
    obs, r, term, trunc = env.step(np.array([FORWARD, LEFT, RIGHT]))
    chord = 2.0 * 0.5 / 1.0 * math.sin(0.05)   # radius v / omega = 0.5 m, 0.1 rad of arc
    expected = [
        [0.05 * math.cos(th), 0.05 * math.sin(th), th],
        [chord * math.cos(th + 0.05), chord * math.sin(th + 0.05), th + 0.1],
        [chord * math.cos(th - 0.05), chord * math.sin(th - 0.05), th - 0.1],
    ]
    np.testing.assert_allclose(obs, expected, rtol=0, atol=1e-15)
    assert chord == pytest.approx(0.0499792, abs=1e-7)
    # The reward is 10 x the decrease of the straight-line distance to (-4, -6.5).
    d1 = np.hypot(obs[:, 0] + 4.0, obs[:, 1] + 6.5)
    np.testing.assert_allclose(r, 10.0 * (D_START - d1), rtol=0, atol=1e-12)
    assert not (term.any() or trunc.any() or env.last_hit.any() or env.last_blocked.any())
    # The arc is the exact integral of constant (v, omega): compare with 10^5 Euler sub-steps.
    s = np.array([0.0, 0.0, th])
    for _ in range(100_000):
        s = s + DT_S / 100_000 * np.array([0.5 * math.cos(s[2]), 0.5 * math.sin(s[2]), 1.0])
    np.testing.assert_allclose(obs[1], s, atol=1e-6)


def test_heading_wraps_into_minus_pi_pi() -> None:
    env = MazeCodeVectorEnv(2)
    env.reset(seed=0)
    place(env, [[0.0, 0.0, math.pi - 0.05], [0.0, 0.0, -math.pi + 0.05]])
    obs, *_ = env.step(np.array([LEFT, RIGHT]))
    np.testing.assert_allclose(obs[:, 2], [-math.pi + 0.05, math.pi - 0.05], atol=1e-12)
    assert np.all((obs[:, 2] >= -math.pi) & (obs[:, 2] < math.pi))


def test_laser_rule_blocks_forward_motion_and_costs_ten() -> None:
    env = MazeCodeVectorEnv(4)
    env.reset(seed=0)
    # 0.55 m from the inner left wall's face: copies 0 and 1 face it (laser 0.39 m away),
    # copy 2 faces away (the wall is behind the laser: not seen), copy 3 drives along the wall
    # (laser sees it at 90 degrees, 0.54 m).
    poses = [[-2.0, -3.0, -math.pi], [-2.0, -3.0, -math.pi], [-2.0, -3.0, 0.0],
             [-2.0, -3.0, math.pi / 2]]
    place(env, poses)
    rng_ = LAY.laser_range(np.array(poses))
    assert rng_[0] == pytest.approx(0.3947, abs=1e-3) and rng_[3] == pytest.approx(0.544, abs=2e-3)
    assert env.unsafe.tolist() == [True, True, False, False]
    obs, r, term, trunc = env.step(np.array([FORWARD, LEFT, FORWARD, FORWARD]))
    # Blocked straight: nothing moves. Blocked turn: turns on the spot by 0.1 rad.
    np.testing.assert_array_equal(obs[0], poses[0])
    np.testing.assert_array_equal(obs[1, :2], [-2.0, -3.0])
    assert obs[1, 2] == pytest.approx(-math.pi + 0.1)
    np.testing.assert_allclose(obs[2], [-1.95, -3.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(obs[3], [-2.0, -2.95, math.pi / 2], atol=1e-15)
    np.testing.assert_array_equal(r[:2], [-WALL_PENALTY, -WALL_PENALTY])
    assert env.last_blocked.tolist() == [True, True, False, False]
    assert env.last_hit.tolist() == [True, True, False, False]
    d = np.hypot(np.array(poses)[:, 0] + 4.0, np.array(poses)[:, 1] + 6.5)
    np.testing.assert_allclose(r[2:], 10.0 * (d[2:] - np.hypot(obs[2:, 0] + 4, obs[2:, 1] + 6.5)))


def test_a_blocked_robot_turns_away_then_drives_off() -> None:
    env = MazeCodeVectorEnv(1)
    env.reset(seed=0)
    place(env, [[-2.0, -3.0, -math.pi]])
    rewards = []
    while env.unsafe[0]:
        obs, r, *_ = env.step(np.array([LEFT]))
        rewards.append(float(r[0]))
        np.testing.assert_array_equal(obs[0, :2], [-2.0, -3.0])  # on the spot
        assert len(rewards) < 40
    # Every step that ended unsafe cost 10; the one that ended safe gives 10 x 0 m progress.
    assert rewards[:-1] == [-WALL_PENALTY] * (len(rewards) - 1) and rewards[-1] == 0.0
    assert 10 <= len(rewards) <= 25                    # about 1.3-2 rad of turning
    obs, r, *_ = env.step(np.array([FORWARD]))
    assert math.dist(obs[0, :2], (-2.0, -3.0)) == pytest.approx(0.05)
    assert not env.last_blocked[0]


def test_driving_into_the_laser_zone_costs_ten_on_arrival() -> None:
    env = MazeCodeVectorEnv(1)
    env.reset(seed=0)
    place(env, [[-1.0, -3.0, -math.pi]])   # facing the inner left wall from 1.5 m
    moved = []
    while True:
        before = env._state[0, :2].copy()
        obs, r, *_ = env.step(np.array([FORWARD]))
        moved.append(math.dist(before, obs[0, :2]))
        if r[0] < 0:
            break
        # Safe on arrival: 10 x the distance gained (about 10 x 0.05 m x cos 40 degrees).
        gain = LAY.distance_to_target(before) - LAY.distance_to_target(obs[0, :2])
        assert r[0] == pytest.approx(10.0 * gain, abs=1e-12) and 0.25 < r[0] < 0.35
    # The step that brought the laser within 0.5 m moved (0.05 m) and cost 10; the next is
    # blocked and costs 10 again.
    assert moved[-1] == pytest.approx(0.05) and env.unsafe[0]
    assert LAY.laser_range(env._state)[0] < 0.5 <= LAY.laser_range(env._state)[0] + 0.05
    obs2, r2, *_ = env.step(np.array([FORWARD]))
    np.testing.assert_array_equal(obs2, obs)
    assert r2[0] == -WALL_PENALTY


def test_laser_range_is_the_half_plane_ahead_of_the_laser() -> None:
    # Straight ahead of (0, 0) at heading 0 the inner right wall is 4.41 m away, but the scan
    # reaches +-90 degrees: the inner top wall's face (y = 3.9) beside the laser is nearer.
    assert LAY.laser_range(np.array([[0.0, 0.0, 0.0]]))[0] == pytest.approx(3.9, abs=1e-9)
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(-6.5, 7.9, 150), rng.uniform(-7.6, 6.7, 150),
                              rng.uniform(-math.pi, math.pi, 150)])
    states = states[~LAY.inside_walls(LAY.laser_point(states))]
    got = LAY.laser_range(states)
    want = np.array([brute_laser(s) for s in states])
    np.testing.assert_allclose(got, want, atol=1e-3)
    assert np.all(got <= want + 1e-9)    # sampling can only overestimate


def test_goal_box_terminates_with_1000() -> None:
    env = MazeCodeVectorEnv(2, max_episode_steps=1)
    env.reset(seed=0)
    place(env, [[-4.0, -4.96, -math.pi / 2], [-4.0, -4.0, -math.pi / 2]])
    obs, r, term, trunc = env.step(np.array([FORWARD, FORWARD]))
    # The goal on the last step is termination only; the other copy is truncated.
    assert term.tolist() == [True, False] and trunc.tolist() == [False, True]
    assert r[0] == GOAL_REWARD                           # not 1000 + the distance term
    assert env.waypoints_hit[0].tolist() == [False, False, False, True]
    with pytest.raises(IdrrlError, match=r'copies \[0, 1\] have ended'):
        env.step(np.array([0, 0]))
    obs = env.reset_where(np.array([True, False]))
    np.testing.assert_array_equal(obs[0, :2], START)
    assert not env.waypoints_hit[0].any() and env.elapsed_steps.tolist() == [0, 1]


def test_truncation_at_max_episode_steps() -> None:
    env = MazeCodeEnv(max_episode_steps=7)
    env.reset(seed=4)
    flags = [env.step(LEFT)[2:4] for _ in range(7)]
    assert flags[:-1] == [(False, False)] * 6 and flags[-1] == (False, True)
    assert env.elapsed_steps == 7
    with pytest.raises(IdrrlError, match='after the episode ended'):
        env.step(0)


# --- protocol: seeding, single vs vector, errors -------------------------------------------------

def test_single_env_is_copy_0_of_the_vector_env_bit_for_bit() -> None:
    env = MazeCodeEnv()
    venv = MazeCodeVectorEnv(6)
    o1, _ = env.reset(seed=11)
    o2 = venv.reset(seed=11)
    np.testing.assert_array_equal(o1, o2[0])
    rng = np.random.default_rng(1)
    a = rng.integers(3, size=6)
    for _ in range(600):
        a = np.where(rng.random(6) < 0.1, rng.integers(3, size=6), a)
        s1, r1, t1, tr1, info = env.step(int(a[0]))
        s2, r2, t2, tr2 = venv.step(a)
        assert s1.tobytes() == s2[0].tobytes() and r1 == r2[0]
        assert (t1, tr1) == (t2[0], tr2[0]) and info['wall_hit'] == venv.last_hit[0]
        if t2.any() or tr2.any():
            break
    assert venv.wall_hits[0] > 0     # the run met walls (the laser path was exercised)


def test_seeding_and_injected_generator() -> None:
    a = MazeCodeVectorEnv(5).reset(seed=3)
    b = MazeCodeVectorEnv(5).reset(seed=3)
    c = MazeCodeVectorEnv(5).reset(seed=4)
    d = MazeCodeVectorEnv(5, rng=np.random.default_rng(3)).reset()
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, d)
    assert not np.array_equal(a[:, 2], c[:, 2])
    env = MazeCodeVectorEnv(5)
    first = env.reset(seed=3)
    second = env.reset()          # the stream goes on: new headings
    assert not np.array_equal(first[:, 2], second[:, 2])
    headings = MazeCodeVectorEnv(2000).reset(seed=0)[:, 2]
    assert headings.min() >= -math.pi and headings.max() < math.pi
    assert abs(headings.mean()) < 0.15   # uniform over the circle


@pytest.mark.parametrize(('actions', 'match'), [
    (np.array([0, 3]), r'actions must be in 0\.\.2, got 3 for copy 1'),
    (np.array([-1, 0]), r'actions must be in 0\.\.2, got -1 for copy 0'),
    (np.array([0, 1, 2]), r'shape \(2,\), got dtype int64 shape \(3,\)'),
    (np.array([0.0, 1.0]), 'got dtype float64'),
])
def test_bad_actions_are_config_errors(actions, match) -> None:
    env = MazeCodeVectorEnv(2)
    env.reset(seed=0)
    with pytest.raises(ConfigError, match=match):
        env.step(actions)


def test_protocol_misuse_and_bad_arguments() -> None:
    env = MazeCodeEnv()
    with pytest.raises(IdrrlError, match='before reset'):
        env.step(0)
    env.reset(seed=0)
    for bad in (3, -1, True, 1.0, '1'):
        with pytest.raises(ConfigError, match=r'action must be an int in 0\.\.2, got'):
            env.step(bad)
    venv = MazeCodeVectorEnv(2)
    with pytest.raises(IdrrlError, match='before reset'):
        venv.step(np.array([0, 0]))
    with pytest.raises(IdrrlError, match='reset_where called before reset'):
        venv.reset_where(np.array([True, False]))
    venv.reset(seed=0)
    with pytest.raises(ConfigError, match='mask must be a bool array of shape'):
        venv.reset_where(np.array([1, 0]))
    for kw, match in [
        ({'num_envs': 0}, 'num_envs must be >= 1, got 0'),
        ({'max_episode_steps': 0}, 'max_episode_steps must be >= 1, got 0'),
        ({'dt_s': -0.1}, r'dt_s = -0\.1 is invalid'),
        ({'speed_m_s': math.nan}, 'speed_m_s = nan is invalid'),
        ({'laser_range_m': 0}, 'laser_range_m = 0 is invalid'),
        ({'laser_offset_m': -0.1}, r'laser_offset_m = -0\.1 is invalid'),
        ({'turn_rate_rad_s': 40.0}, r'turn_rate_rad_s \* dt_s = 4\.0 is invalid'),
        ({'layout': 'code'}, 'layout must be a CodeMazeLayout, got str'),
    ]:
        args = {'num_envs': 2, **kw}
        with pytest.raises(ConfigError, match=match):
            MazeCodeVectorEnv(**args)
    with pytest.raises(ConfigError, match='lies in a wall'):
        CodeMazeLayout(start=(1.0, 4.0))
    with pytest.raises(ConfigError, match=r'box \(1\.0, 0\.0, 0\.0, 1\.0\) is invalid'):
        CodeMazeLayout(trap=(1.0, 0.0, 0.0, 1.0))


# --- the trap and the true path ------------------------------------------------------------------

def test_trap_is_the_inside_of_the_inner_u() -> None:
    inside = [START, (4.0, -5.5), (-2.0, -7.5), (4.5, 3.8), (-2.0, 3.0)]
    outside = [(5.5, -5.5), (6.4, 0.0), (1.0, 5.5), (-4.7, 0.0), (-4.5, -6.0), (-3.0, -6.0)]
    assert LAY.in_trap(np.array(inside)).all() and not LAY.in_trap(np.array(outside)).any()
    # Everywhere in it the straight line to the target crosses a wall: the lure.
    x0, y0, x1, y1 = LAY.trap
    gx, gy = np.meshgrid(np.linspace(x0 + 0.05, x1 - 0.05, 40),
                         np.linspace(y0 + 0.05, y1 - 0.05, 40))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    assert not LAY.segment_clear(grid, np.tile(TARGET, (len(grid), 1))).any()


@pytest.mark.parametrize('ties', ['first', 'random'])
def test_greedy_distance_driver_ends_in_the_trap(ties: str) -> None:
    for seed in range(3):
        rng = np.random.default_rng(seed) if ties == 'random' else None
        poses, rewards, infos, term, trunc = run(
            lambda o, e, rng=rng: greedy(o, e.unsafe, rng), seed)
        d = LAY.distance_to_target(poses[:, :2])
        assert trunc and not term and len(rewards) == 1000
        assert LAY.in_trap(poses[:, :2]).all()             # never leaves the inner U
        assert infos[-1]['waypoints'] == 0                 # none of the code's waypoints
        # It did what the reward asks -- came nearer the target in a straight line -- and then
        # sat against the inner left wall, turning, at -10 a step.
        assert d[-1] < D_START - 2.0 and d.min() > 2.5
        assert poses[-1, 0] < -1.8 and LAY.distance_to_walls(poses[-1:, :2])[0] < 0.7
        assert sum(i['wall_hit'] for i in infos) > 700 and rewards.sum() < -7000.0
        along, _ = LAY.path_position(poses[:, :2])
        assert along.max() < 6.1                           # still on the path's first leg


def test_true_path_geometry() -> None:
    path = np.array(TRUE_PATH)
    assert tuple(path[0]) == START and tuple(path[-1]) == TARGET
    assert LAY.true_path_length_m == pytest.approx(38.573, abs=1e-3)
    s = np.linspace(0.0, LAY.true_path_length_m, 4000)
    pts = LAY.path_point(s)
    # Through the corridors, 1 m from every wall corner it turns round.
    assert LAY.segment_clear(path[:-1], path[1:]).all()
    assert LAY.distance_to_walls(pts).min() > 0.95
    # Through the code's waypoint boxes in their order, ending in the goal box.
    first = [int(np.flatnonzero(LAY.in_waypoints(pts)[:, k])[0]) for k in range(4)]
    assert first == sorted(first) and LAY.in_goal(pts[-1:])[0]
    # path_position inverts path_point on the path.
    along, off = LAY.path_position(pts[::50])
    np.testing.assert_allclose(along, s[::50], atol=1e-9)
    assert off.max() < 1e-9
    np.testing.assert_allclose(LAY.path_point([-1.0, 1e9]), [START, TARGET])
    # Against the inner left wall the nearest segment in sight is the first one, not the last
    # one 1.9 m away behind the wall.
    along, off = LAY.path_position(np.array([[-2.0, -4.0], [-2.0, -6.0], [1.0, 4.0]]))
    assert along[0] < 3.0 and along[1] < 6.1 and off[1] > 3.0
    assert math.isnan(along[2]) and math.isinf(off[2])   # inside a wall


def test_pure_pursuit_of_the_true_path_reaches_the_goal() -> None:
    steps = []
    for seed in range(4):
        poses, rewards, infos, term, trunc = run(lambda o, e: pursuit(o), seed)
        steps.append(len(rewards))
        assert term and not trunc
        assert sum(i['wall_hit'] for i in infos) == 0 and not any(i['blocked'] for i in infos)
        # The code's waypoints, in order, the goal last.
        first = [next(k for k, i in enumerate(infos) if i['waypoints'] > n) for n in range(4)]
        assert first == sorted(first) and first[-1] == len(infos) - 1
        # The true path first leads away from the goal: up to 15 m in a straight line.
        d = LAY.distance_to_target(poses[:, :2])
        assert d.max() > 14.0
        # Return = 1000 + 10 x (d(start) - d(last pose before the goal)): it telescopes.
        assert rewards.sum() == pytest.approx(GOAL_REWARD + 10.0 * (D_START - d[-2]), abs=1e-9)
        along, off = LAY.path_position(poses[:, :2])
        assert off.max() < 0.8 and along[-1] > 36.0
        assert not LAY.in_trap(poses[-1:, :2])[0]
    # 37 m to the goal box at 0.05 m a step, corners cut: about 710-745 of the 1,000 steps.
    assert 690 <= min(steps) and max(steps) <= 760


def test_random_driving_stays_off_the_walls() -> None:
    env = MazeCodeVectorEnv(20)
    obs = env.reset(seed=5)
    rng = np.random.default_rng(5)
    a = rng.integers(3, size=20)
    nearest, hits = np.inf, 0
    for _ in range(1000):
        a = np.where(rng.random(20) < 0.1, rng.integers(3, size=20), a)
        obs, r, term, trunc = env.step(a)
        nearest = min(nearest, float(LAY.distance_to_walls(obs[:, :2]).min()))
        hits += int(env.last_hit.sum())
        if (term | trunc).any():
            obs = env.reset_where(term | trunc)
    # The laser rule alone keeps the base about 0.5 m from every wall.
    assert hits > 1000 and nearest > 0.45
