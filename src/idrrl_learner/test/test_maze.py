"""The deceptive maze: walls, reward terms, the goal, the trap, the true path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from idrrl_learner.domains import make_env, make_vector_env
from idrrl_learner.domains.maze import (
    DEFAULT_LAYOUT,
    GOAL_REWARD,
    WALL_PENALTY,
    MazeEnv,
    MazeLayout,
    MazeVectorEnv,
    action_velocities,
    segments_touch,
    wrap_angle,
)
from idrrl_learner.errors import ConfigError, IdrrlError

FORWARD, STOP, REVERSE = 0, 1, 2
RIGHT, STRAIGHT, LEFT = 0, 1, 2


def act(turn: int, move: int) -> int:
    return 3 * turn + move


def place(env: MazeVectorEnv, states: np.ndarray) -> None:
    """Put the copies at given states (white-box: for geometric checks only)."""
    env._state = np.array(states, dtype=np.float64)
    env._dist = env.layout.distance_to_goal(env._state[:, :2])


def steer(obs: np.ndarray, target: tuple[float, float]) -> int:
    """Turn towards ``target``, drive forward when roughly facing it."""
    want = math.atan2(target[1] - obs[1], target[0] - obs[0])
    err = float(wrap_angle(want - obs[2]))
    turn = RIGHT if err < -0.3 else LEFT if err > 0.3 else STRAIGHT
    return act(turn, FORWARD if abs(err) < 1.2 else STOP)


def waypoint_policy(waypoints):
    """Steer to each waypoint in turn (the next one once within 0.5 m)."""
    k = [0]

    def policy(o: np.ndarray) -> int:
        while k[0] < len(waypoints) - 1 and math.dist(o[:2], waypoints[k[0]]) < 0.5:
            k[0] += 1
        return steer(o, waypoints[k[0]])

    return policy


TRUE_PATH = [(2.5, 9.0), (5.0, 9.0), DEFAULT_LAYOUT.goal]


def run_policy(policy, seed: int, max_steps: int = 1000) -> tuple[float, bool, np.ndarray, int]:
    env = MazeEnv(max_episode_steps=max_steps)
    obs, _ = env.reset(seed=seed)
    ret, path, hits = 0.0, [obs[:2]], 0
    while True:
        obs, r, term, trunc, info = env.step(policy(obs))
        ret += r
        hits += info['wall_hit']
        path.append(obs[:2])
        if term or trunc:
            return ret, term, np.array(path), hits


def test_spec_actions_and_registry() -> None:
    env = make_env('maze')
    assert env.spec.name == 'maze' and env.spec.n_actions == 9
    assert env.spec.state_names == ('x_m', 'y_m', 'theta_rad')
    np.testing.assert_allclose(env.spec.state_low, [0, 0, -math.pi])
    np.testing.assert_allclose(env.spec.state_high, [10, 10, math.pi])
    assert env.spec.max_episode_steps == 1000 and env.spec.r_max == GOAL_REWARD
    v, w = action_velocities(np.arange(9))
    # angular (-1, 0, +1) x linear (forward, none, reverse): the thesis's 9 actions
    np.testing.assert_array_equal(w, np.repeat([-1.0, 0.0, 1.0], 3))
    np.testing.assert_array_equal(v, np.tile([1.0, 0.0, -1.0], 3))
    venv = make_vector_env('maze', 3)
    obs = venv.reset(seed=1)
    np.testing.assert_array_equal(obs[:, :2], np.tile(DEFAULT_LAYOUT.start, (3, 1)))
    assert len(set(obs[:, 2].tolist())) == 3  # random headings


def test_kinematics_turn_then_move() -> None:
    env = MazeVectorEnv(1)
    env.reset(seed=0)
    place(env, [[2.0, 5.0, 0.0]])
    obs, r, term, trunc = env.step(np.array([act(LEFT, FORWARD)]))
    # theta' = 0 + 1 rad/s * 0.25 s; p' = p + 0.25 m along theta'
    np.testing.assert_allclose(obs[0], [2.0 + 0.25 * math.cos(0.25), 5.0 + 0.25 * math.sin(0.25),
                                        0.25])
    d0 = math.dist((2.0, 5.0), DEFAULT_LAYOUT.goal)
    assert r[0] == pytest.approx(d0 - math.dist(obs[0, :2], DEFAULT_LAYOUT.goal))
    obs, r, *_ = env.step(np.array([act(STRAIGHT, REVERSE)]))
    np.testing.assert_allclose(obs[0, :2], [2.0, 5.0], atol=1e-12)


def test_wall_hit_blocks_and_costs_ten() -> None:
    env = MazeVectorEnv(3)
    env.reset(seed=0)
    # Copy 0 faces the inner wall from 0.1 m; copy 1 faces the arena's left edge; copy 2 is
    # above the wall's top end (the gap) and passes over it freely.
    place(env, [[4.9, 3.0, 0.0], [0.1, 3.0, math.pi - 1e-9], [4.9, 8.5, 0.0]])
    before = env._state.copy()
    obs, r, term, trunc = env.step(np.array([act(STRAIGHT, FORWARD)] * 3))
    np.testing.assert_array_equal(obs[:2, :2], before[:2, :2])
    np.testing.assert_array_equal(env.last_hit, [True, True, False])
    np.testing.assert_allclose(r[:2], -WALL_PENALTY)
    assert obs[2, 0] == pytest.approx(5.15)
    assert env.wall_hits.tolist() == [1, 1, 0]
    # Standing still is never a hit.
    obs, r, *_ = env.step(np.array([act(STRAIGHT, STOP)] * 3))
    assert not env.last_hit.any() and np.all(r[:2] == 0.0)


@pytest.mark.parametrize(('p', 'q', 'touch'), [
    ((4.0, 3.0), (6.0, 3.0), True),      # through the wall
    ((4.0, 3.0), (5.0, 3.0), True),      # ends on it
    ((4.0, 9.0), (6.0, 9.0), False),     # over the top, through the gap
    ((5.0, 8.5), (5.0, 9.5), False),     # along the wall's line, beyond its end
    ((5.0, 9.0), (5.0, 7.0), True),      # along the line, into the wall
    ((4.0, 8.0), (6.0, 8.0), True),      # touching its end point
])
def test_segments_touch(p, q, touch) -> None:
    got = segments_touch(np.array([p]), np.array([q]), (5.0, 0.0), (5.0, 8.0))
    assert bool(got[0]) is touch


def test_reward_telescopes_and_goal_terminates() -> None:
    ret, reached, path, hits = run_policy(waypoint_policy(TRUE_PATH), seed=3)
    assert reached and hits == 0
    d_start = math.dist(DEFAULT_LAYOUT.start, DEFAULT_LAYOUT.goal)
    d_end = math.dist(path[-1], DEFAULT_LAYOUT.goal)
    assert d_end <= DEFAULT_LAYOUT.goal_radius_m
    # return = d(S) - d(end) - 10 hits + 1000 reached, exactly (up to rounding)
    assert ret == pytest.approx(d_start - d_end + GOAL_REWARD, abs=1e-9)


def test_greedy_distance_policy_is_trapped_behind_the_wall() -> None:
    # Always head straight for the goal: the lure. It never gets there.
    for seed in range(3):
        ret, reached, path, hits = run_policy(lambda o: steer(o, DEFAULT_LAYOUT.goal), seed)
        assert not reached
        assert np.all(path[:, 0] < 5.0)          # never leaves the start side
        assert path[:, 1].max() < 4.0            # never climbs towards the gap
        assert hits > 100                        # keeps pushing into the wall
        assert ret < 0.0


def test_hand_written_true_path_reaches_the_goal() -> None:
    for seed in range(3):
        ret, reached, path, hits = run_policy(waypoint_policy(TRUE_PATH), seed)
        assert reached and hits == 0 and len(path) < 120
        # The true path first leads away from the goal: the straight-line distance grows.
        d = np.hypot(*(path - np.array(DEFAULT_LAYOUT.goal)).T)
        assert d.max() > d[0] + 2.0
        assert ret > 1000.0


def test_truncation_and_single_equals_vector() -> None:
    env = MazeEnv(max_episode_steps=5)
    venv = MazeVectorEnv(1, max_episode_steps=5)
    o1, _ = env.reset(seed=7)
    o2 = venv.reset(seed=7)
    np.testing.assert_array_equal(o1, o2[0])
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = int(rng.integers(9))
        s1, r1, t1, tr1, _ = env.step(a)
        s2, r2, t2, tr2 = venv.step(np.array([a]))
        np.testing.assert_array_equal(s1, s2[0])
        assert r1 == r2[0] and t1 == t2[0] and tr1 == tr2[0]
    assert tr1 and not t1
    with pytest.raises(IdrrlError, match='after the episode ended'):
        env.step(0)
    with pytest.raises(IdrrlError, match='have ended'):
        venv.step(np.array([0]))
    obs = venv.reset_where(np.array([True]))
    assert obs[0, 0] == DEFAULT_LAYOUT.start[0]


def test_geodesic_distance_goes_round_the_wall() -> None:
    lay = DEFAULT_LAYOUT
    g = lay.geodesic_distance(np.array([lay.start, lay.goal, (5.0, 9.0), (7.0, 5.0)]))
    corner = (5.0, 8.0)
    expected_s = math.dist(lay.start, corner) + math.dist(corner, lay.goal)
    np.testing.assert_allclose(g, [expected_s, 0.0, math.dist((5, 9), lay.goal),
                                   math.dist((7, 5), lay.goal)])
    assert not lay.sees_goal(np.array([lay.start]))[0]
    # A position a hair from the wall does not see through it (a regression: the segment to
    # the goal used to be shortened at both ends, which crossed the wall from 1 um away).
    near = lay.geodesic_distance(np.array([[5.0 - 1e-7, 2.0]]))[0]
    assert near == pytest.approx(math.dist((5.0, 2.0), corner) + math.dist(corner, lay.goal))
    np.testing.assert_allclose(lay.shortest_path(), [lay.start, corner, lay.goal])


@pytest.mark.parametrize(('kw', 'match'), [
    ({'start': (5.0, 3.0)}, 'lies on the wall'),
    ({'goal': (11.0, 2.0)}, 'outside the arena'),
    ({'goal_radius_m': 0.0}, 'goal_radius_m'),
])
def test_layout_validation(kw, match) -> None:
    with pytest.raises(ConfigError, match=match):
        MazeLayout(**kw)


def test_bad_actions_and_steps_before_reset() -> None:
    venv = MazeVectorEnv(2)
    with pytest.raises(IdrrlError, match='before reset'):
        venv.step(np.array([0, 0]))
    venv.reset(seed=0)
    with pytest.raises(ConfigError, match='actions must be in 0..8, got 9 for copy 1'):
        venv.step(np.array([0, 9]))
    with pytest.raises(ConfigError, match='shape'):
        venv.step(np.array([0]))
    with pytest.raises(ConfigError, match='action must be an int'):
        env = MazeEnv()
        env.reset(seed=0)
        env.step(1.5)  # type: ignore[arg-type]
