"""Ball balancing (Fig 4.11): the task is solvable, and why the thesis's learners miss it.

Fast, fixed-seed checks of the findings in docs/reproduction.md ("Ball balancing"):

* the simulated arm *can* balance the ball for the full 60 s over the 8 actions: an open-loop
  cycle that keeps the plate level on average does it from every start, and so does a
  bang-bang LQR feedback controller;
* the states such a controller visits occupy a tiny corner of one tile of Q-learning's tiling
  (8 intervals over the joint-limit box), so Q-learning cannot tell them apart;
* the thesis's 90% switching test passes after every episode here (rewards are +1 per step,
  so an update raises the value of the action just taken), which sends IDRRL to d = 12 after
  11 episodes, while the min-episodes guard of fig4.11-tuned holds it in d = 1.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

pytest.importorskip('arm_sim.env')

from arm_sim.env import ArmBalanceVectorEnv
from arm_sim.physics import ArmParams, state_bounds
from idrrl_learner.agents import IDRRLAgent
from idrrl_learner.config import IDRRLConfig, TileCodingConfig
from idrrl_learner.domains import make_vector_env
from idrrl_learner.experiments.demos import make_demonstration_sets
from idrrl_learner.experiments.registry import EXPERIMENTS
from idrrl_learner.reducers import make_reducer
from idrrl_learner.runner import train

STEPS_60_S = 6000
STARTS = ('left', 'middle', 'right', 'random')
# Roll = joint_3_u + joint_5_b moves the ball along x; pitch = joint_2_l + joint_4_r along y.
# Per plate axis: (ball position index, ball velocity index, the axis's two joints).
AXES = ((8, 10, (1, 3)), (9, 11, (0, 2)))


def run_policy(policy, ball_start: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Steps on the plate of the first episode of n copies (at most 60 s), and every state."""
    env = ArmBalanceVectorEnv(n, ball_start=ball_start, max_episode_steps=STEPS_60_S)
    s = env.reset(seed=seed)
    alive = np.ones(n, dtype=bool)
    length = np.zeros(n, dtype=np.int64)
    visited = []
    for t in range(STEPS_60_S):
        s, _, term, trunc = env.step(policy(s, t))
        length += alive
        alive &= ~term
        visited.append(s[alive])
        if term.any():
            s = env.reset_where(term)  # a fallen copy no longer counts; keep the rest going
    return length, np.concatenate(visited)


def level_cycle(s: np.ndarray, t: int) -> np.ndarray:
    # +a, -a, -a, +a returns a joint to the same angle and speed; the mirrored pattern after it
    # cancels the mean tilt; roll (joint_3_u: actions 2/3) and pitch (joint_2_l: 0/1) alternate.
    cycle = np.array([2, 3, 3, 2, 0, 1, 1, 0, 3, 2, 2, 3, 1, 0, 0, 1])
    return np.full(s.shape[0], cycle[t % len(cycle)])


def lqr_controller() -> object:
    """Bang-bang LQR on the linearised chain p' = v, v' = g theta, theta' = omega, omega' = u."""
    g = ArmParams().gravity_m_s2
    a = np.array([[0, 1, 0, 0], [0, 0, g, 0], [0, 0, 0, 1], [0, 0, 0, 0]], dtype=float)
    b = np.array([[0.0], [0.0], [0.0], [1.0]])
    p = scipy.linalg.solve_continuous_are(a, b, np.diag([100.0, 1.0, 1.0, 0.1]), np.eye(1))
    k = (b.T @ p)[0]

    def act(s: np.ndarray, t: int) -> np.ndarray:
        rows = np.arange(s.shape[0])
        u = np.stack([-(k[0] * s[:, pos] + k[1] * s[:, vel] + k[2] * (s[:, j1] + s[:, j2])
                        + k[3] * (s[:, 4 + j1] + s[:, 4 + j2]))
                      for pos, vel, (j1, j2) in AXES], axis=1)
        axis = np.argmax(np.abs(u), axis=1)
        sign = np.where(u[rows, axis] >= 0.0, 1.0, -1.0)
        joints = np.array([AXES[0][2], AXES[1][2]])[axis]
        # The ball sees only the sum of an axis's joints; a PD on their difference picks the
        # joint, or the difference drifts until a joint hits its limit (seen at ~22 s).
        diff = s[rows, joints[:, 0]] - s[rows, joints[:, 1]]
        rate = s[rows, 4 + joints[:, 0]] - s[rows, 4 + joints[:, 1]]
        second = sign * -(diff + 2.0 * rate) < 0.0
        joint = np.where(second, joints[:, 1], joints[:, 0])
        return 2 * joint + (sign < 0.0).astype(np.int64)
    return act


@pytest.mark.parametrize('ball_start', STARTS)
def test_an_open_loop_level_cycle_balances_the_full_60_s(ball_start: str) -> None:
    length, _ = run_policy(level_cycle, ball_start, 4, seed=1)
    assert np.all(length == STEPS_60_S), length


def test_a_bang_bang_lqr_controller_balances_60_s_from_every_start() -> None:
    policy = lqr_controller()
    for ball_start in STARTS:
        length, _ = run_policy(policy, ball_start, 8 if ball_start == 'random' else 1, seed=2)
        assert np.all(length == STEPS_60_S), (ball_start, length)


def test_uniformly_random_actions_drop_the_ball_within_seconds() -> None:
    rng = np.random.default_rng(3)
    length, _ = run_policy(lambda s, t: rng.integers(0, 8, size=s.shape[0]), 'random', 32, 3)
    mean_s = length.mean() * ArmParams().dt_s
    assert 1.0 < mean_s < 3.0, mean_s  # measured 1.85 s (40 episodes, seed 0)
    assert length.max() < 1000


def test_balancing_states_fit_in_a_sliver_of_one_q_learning_tile() -> None:
    _, visited = run_policy(lqr_controller(), 'random', 4, seed=4)
    low, high = state_bounds(ArmParams())
    tile = (high - low) / EXPERIMENTS['fig4.11'].q.tiles.intervals
    lo, hi = np.percentile(visited, [1, 99], axis=0)
    spread = (hi - lo) / tile
    # All 8 arm variables (angles, speeds) stay within 2% of one tile width (measured <= 1.4%)
    # and even the 1/64-tile offsets of the 64 tilings barely resolve the angles.
    assert np.all(spread[:8] < 0.02), np.round(spread, 4)
    # The ball does move across tiles: Q-learning sees the ball, not the arm.
    assert spread[8] > 0.1


def _idrrl_on_the_arm(tmp_path: Path, cfg: IDRRLConfig, episodes: int) -> tuple:
    # fig4.11's settings with a small hash table (the switching does not depend on its size).
    q = dataclasses.replace(EXPERIMENTS['fig4.11'].q, tiles=TileCodingConfig(
        n_tilings=64, intervals=8, memory_size=2**12, weight_dtype='float32'))
    (demos,) = make_demonstration_sets('arm', 'learned', 2000, [7], q_cfg=q,
                                       cache_dir=tmp_path)
    reducer = make_reducer('pca').fit(demos.states)
    venv = make_vector_env('arm', 2, max_episode_steps=STEPS_60_S)
    agent = IDRRLAgent(venv.spec, dataclasses.replace(cfg, q=q), reducer, 2, seed=7)
    return train(agent, venv, episodes, seed=7), agent


def test_the_thesis_switching_test_passes_after_every_episode(tmp_path: Path) -> None:
    log, agent = _idrrl_on_the_arm(tmp_path, IDRRLConfig(), 12)
    # >= 90% of each episode's steps kept their greedy action, so d rose after every episode.
    assert np.all(log.unchanged >= 0.9), log.unchanged.min()
    assert np.array_equal(log.dims[0], np.minimum(np.arange(1, 13), 12))
    assert np.all(agent.current_dim == 12)


def test_the_min_episodes_guard_holds_idrrl_in_its_first_dimension(tmp_path: Path) -> None:
    tuned = dict(EXPERIMENTS['fig4.11-tuned'].conditions[1].idrrl_overrides)
    assert tuned == {'min_episodes_per_dim': 200, 'r_max': 0.0}
    log, agent = _idrrl_on_the_arm(tmp_path, IDRRLConfig(**tuned), 12)
    assert np.all(log.dims == 1) and np.all(agent.current_dim == 1)


DEG_ACCEL = (('params', (('accel_rad_s2', 0.008727),)),)  # the 0.5 deg/s^2 reading


def test_env_kwargs_reach_the_learners_and_the_demonstrations(tmp_path: Path) -> None:
    from idrrl_learner.errors import ConfigError
    from idrrl_learner.experiments.demos import domain_kwargs
    from idrrl_learner.experiments.execute import RunSettings, build_agent
    from idrrl_learner.experiments.registry import Condition

    kw = domain_kwargs('arm', DEG_ACCEL)
    assert kw['params'] == ArmParams(accel_rad_s2=0.008727)
    with pytest.raises(ConfigError, match='accel_rad_s'):
        domain_kwargs('arm', (('params', (('accel_rad_s', 1.0),)),))
    q = dataclasses.replace(EXPERIMENTS['fig4.11'].q, tiles=TileCodingConfig(
        n_tilings=4, intervals=8, memory_size=2**10, weight_dtype='float32'))
    exp = dataclasses.replace(EXPERIMENTS['fig4.11'], q=q, env_kwargs=DEG_ACCEL)
    settings = RunSettings(runs=1, episodes=1, seed=0, out=tmp_path / 'out', quick=True)
    _, venv = build_agent(exp, Condition('Q-learning', 'q'), settings, tmp_path)
    assert venv.params.accel_rad_s2 == 0.008727
    # Demonstrations collected with other physics are cached apart from the default ones.
    sets = {}
    for pairs in ((), DEG_ACCEL):
        (demos,) = make_demonstration_sets('arm', 'learned', 300, [5], q_cfg=q,
                                           cache_dir=tmp_path, env_kwargs=domain_kwargs(
                                               'arm', pairs))
        sets[pairs] = demos
    assert len(list(tmp_path.glob('arm-learned*-300-seed5.npz'))) == 2
    # 57x weaker pushes: the slow arm stays nearer level (measured max |angle| 0.023 rad
    # against 0.245 rad; the same physics for both would give a ratio near 1).
    spread = {k: np.abs(d.states[:, :4]).max() for k, d in sets.items()}
    assert spread[DEG_ACCEL] < 0.2 * spread[()], spread
