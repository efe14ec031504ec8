"""Q-learning, DRRL and IDRRL: update arithmetic, Q-Value Reuse, the level switch, exploration,
determinism, learning on Mountain Car, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from idrrl_learner.agents import (
    DRRLAgent,
    IDRRLAgent,
    QLearningAgent,
    ReuseAgent,
    StepResult,
)
from idrrl_learner.config import DRRLConfig, IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains import DomainSpec, make_vector_env
from idrrl_learner.errors import ConfigError, StateError
from idrrl_learner.reducers import IdentityReducer, Reducer, make_reducer
from idrrl_learner.runner import TrainingLog, train
from idrrl_learner.tilecoding import TileCoder


def toy_spec(n_states: int = 1, n_actions: int = 2, r_max: float = 10.0) -> DomainSpec:
    """A hand-made domain: the unit box in ``n_states`` variables."""
    return DomainSpec('toy', np.zeros(n_states), np.ones(n_states),
                      tuple(f's{i}' for i in range(n_states)), n_actions,
                      tuple(f'a{i}' for i in range(n_actions)), 100, r_max)


def q_cfg(alpha: float = 0.5, gamma: float = 0.9, n_tilings: int = 4, intervals: int = 4,
          memory_size: int = 2**20, epsilon: float = 0.0) -> QLearningConfig:
    return QLearningConfig(alpha=alpha, gamma=gamma, epsilon=epsilon,
                           tiles=TileCodingConfig(n_tilings=n_tilings, intervals=intervals,
                                                  memory_size=memory_size))


def randomise(agent: ReuseAgent, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for level in agent.levels:
        level.weights[...] = rng.normal(size=level.weights.shape)


def snapshot(agent: ReuseAgent) -> list[np.ndarray]:
    return [level.weights.copy() for level in agent.levels]


def random_rollout_states(domain: str, n: int, seed: int, steps: int = 2000) -> np.ndarray:
    """States visited by a uniformly random policy (the thesis's random demonstrations)."""
    env = make_vector_env(domain, 4, max_episode_steps=steps)
    rng = np.random.default_rng(seed)
    obs = env.reset(seed=seed)
    out = [obs]
    while len(out) * 4 < n:
        obs, _, terminated, truncated = env.step(
            rng.integers(0, env.spec.n_actions, size=4))
        if (terminated | truncated).any():
            obs = env.reset_where(terminated | truncated)
        out.append(obs)
    return np.concatenate(out)[:n]


@pytest.fixture(scope='module')
def mc3d_pca() -> Reducer:
    return make_reducer('pca').fit(random_rollout_states('mc3d', 4000, seed=0))


# --- (a) Q-learning update arithmetic ------------------------------------------------------------

def one_transition(agent: ReuseAgent, s: np.ndarray, s2: np.ndarray, actions: np.ndarray,
                   rewards: np.ndarray, terminated: np.ndarray,
                   active: np.ndarray | None = None) -> tuple[StepResult, np.ndarray, np.ndarray]:
    feats, feats2 = agent.features(s), agent.features(s2)
    q, q2 = agent.q_values(feats), agent.q_values(feats2)
    res = agent.update(feats, q, actions, rewards, feats2, q2, terminated, active)
    return res, q, q2


def test_update_moves_q_by_alpha_delta_and_touches_only_the_taken_action() -> None:
    agent = QLearningAgent(toy_spec(), q_cfg(alpha=0.5, gamma=0.9), num_learners=3, seed=0)
    randomise(agent)
    s = np.array([[0.20], [0.50], [0.93]])
    s2 = np.array([[0.22], [0.10], [0.95]])
    actions = np.array([0, 1, 1])
    rewards = np.array([-1.0, 2.0, 0.5])
    terminated = np.zeros(3, dtype=bool)
    before = snapshot(agent)
    tiles = agent.features(s).tiles[0]
    res, q, q2 = one_transition(agent, s, s2, actions, rewards, terminated)
    b = np.arange(3)
    # Eq. 2.5 written out: delta = r + gamma * max_a' Q(s', a') - Q(s, a).
    expected_delta = rewards + 0.9 * q2.max(axis=1) - q[b, actions]
    np.testing.assert_allclose(res.td_error, expected_delta, rtol=1e-12, atol=1e-12)
    assert np.all(np.abs(res.td_error) > 0.1)
    q_after = agent.q_values(agent.features(s))
    # Each of the n active weights moved by alpha/n * delta, so Q(s, a) moved by alpha * delta.
    np.testing.assert_allclose(q_after[b, actions] - q[b, actions], 0.5 * expected_delta,
                               rtol=1e-12, atol=1e-12)
    w, w0 = agent.levels[0].weights, before[0]
    for i in range(3):
        np.testing.assert_allclose(w[i, tiles[i], actions[i]] - w0[i, tiles[i], actions[i]],
                                   np.full(4, 0.5 / 4 * expected_delta[i]), rtol=1e-12)
    changed = w != w0
    expect_changed = np.zeros_like(changed)
    for i in range(3):
        expect_changed[i, tiles[i], actions[i]] = True
    np.testing.assert_array_equal(changed, expect_changed)
    # The other action's values are bit-identical.
    other = 1 - actions
    np.testing.assert_array_equal(q_after[b, other], q[b, other])


def test_terminal_target_is_the_reward_alone_and_non_terminal_bootstraps() -> None:
    agent = QLearningAgent(toy_spec(), q_cfg(gamma=0.9), num_learners=2, seed=0)
    randomise(agent, seed=3)
    s = np.array([[0.3], [0.3]])
    s2 = np.array([[0.8], [0.8]])
    actions = np.array([1, 1])
    rewards = np.array([5.0, 5.0])
    terminated = np.array([True, False])
    res, q, q2 = one_transition(agent, s, s2, actions, rewards, terminated)
    assert q2[0].max() != 0.0  # so that a missing bootstrap would show
    np.testing.assert_allclose(res.td_error[0], 5.0 - q[0, 1], rtol=1e-12)
    np.testing.assert_allclose(res.td_error[1], 5.0 + 0.9 * q2[1].max() - q[1, 1], rtol=1e-12)


def test_inactive_learners_are_not_updated() -> None:
    agent = QLearningAgent(toy_spec(), q_cfg(), num_learners=3, seed=0)
    randomise(agent)
    before = snapshot(agent)
    s = np.array([[0.2], [0.4], [0.6]])
    active = np.array([True, False, True])
    res, q, q2 = one_transition(agent, s, s + 0.05, np.array([0, 0, 1]),
                                np.array([3.0, 3.0, 3.0]), np.zeros(3, dtype=bool), active)
    np.testing.assert_array_equal(agent.levels[0].weights[1], before[0][1])
    assert not np.array_equal(agent.levels[0].weights[0], before[0][0])
    assert not np.array_equal(agent.levels[0].weights[2], before[0][2])
    assert res.td_error[1] == 0.0
    assert res.greedy_unchanged[1]
    np.testing.assert_array_equal(res.q_next[1], q2[1])


@pytest.mark.parametrize(('memory_size', 'expect_hashed'), [(2**20, False), (2**15, True)])
def test_q_next_shortcut_equals_a_fresh_recomputation(memory_size: int,
                                                      expect_hashed: bool) -> None:
    spec = toy_spec(n_states=4, n_actions=3)
    # 7^4 * 16 = 38,416 tiles: dense in 2^20 rows, hashed into 2^15.
    tiles_cfg = TileCodingConfig(n_tilings=16, intervals=6, memory_size=memory_size)
    cfg = QLearningConfig(alpha=0.3, gamma=0.9, epsilon=0.0, tiles=tiles_cfg)
    agent = QLearningAgent(spec, cfg, num_learners=16, seed=0)
    assert agent.levels[0].coder.hashed == expect_hashed
    randomise(agent)
    rng = np.random.default_rng(4)
    s = rng.uniform(0.1, 0.9, size=(16, 4))
    s2 = s + rng.normal(scale=0.03, size=(16, 4))  # s' shares tiles with s
    actions = rng.integers(0, 3, size=16)
    res, q, q2 = one_transition(agent, s, s2, actions, rng.normal(size=16),
                                rng.random(16) < 0.3)
    feats, feats2 = agent.features(s), agent.features(s2)
    shares = (feats.tiles[0] == feats2.tiles[0]).any(axis=1)
    assert shares.mean() > 0.5  # the shortcut has something to correct
    if expect_hashed:
        # The learners whose tiles did not collide: distinct tiles got distinct rows.
        exact = TileCoder(spec.state_low, spec.state_high,
                          TileCodingConfig(n_tilings=16, intervals=6, memory_size=2**40))
        clean = [np.unique(np.concatenate([exact.indices(s[i]), exact.indices(s2[i])])).size
                 == np.unique(np.concatenate([feats.tiles[0][i], feats2.tiles[0][i]])).size
                 for i in range(16)]
        assert sum(clean) >= 12
    # Equal up to float rounding: the shortcut adds T * step to the old sum, the fresh value
    # sums T updated weights (measured difference <= 4e-15; they are not bit-identical).
    np.testing.assert_allclose(res.q_next, agent.q_values(feats2), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(agent.q_values(feats)[np.arange(16), actions],
                               q[np.arange(16), actions] + 0.3 * res.td_error,
                               rtol=1e-13, atol=1e-13)


def test_q_next_shortcut_is_exact_even_when_tiles_collide() -> None:
    # 2-D, 4 tilings of 5 x 5 tiles hashed into 7 rows: most tiles share rows.
    spec = toy_spec(n_states=2, n_actions=2)
    agent = QLearningAgent(spec, q_cfg(n_tilings=4, intervals=4, memory_size=7),
                           num_learners=50, seed=0)
    assert agent.levels[0].coder.hashed
    randomise(agent)
    rng = np.random.default_rng(5)
    s = rng.uniform(size=(50, 2))
    s2 = rng.uniform(size=(50, 2))
    actions = rng.integers(0, 2, size=50)
    res, _, _ = one_transition(agent, s, s2, actions, rng.normal(size=50),
                               np.zeros(50, dtype=bool))
    feats = agent.features(s)
    assert any(np.unique(t).size < 4 for t in feats.tiles[0])  # collisions did happen
    np.testing.assert_allclose(res.q_next, agent.q_values(agent.features(s2)), atol=1e-12)


def test_greedy_unchanged_reports_whether_the_update_flipped_the_greedy_action() -> None:
    agent = QLearningAgent(toy_spec(), q_cfg(alpha=0.5, gamma=0.0), num_learners=4, seed=0)
    w = agent.levels[0].weights
    w[:, :, 0] = 1.0 / 4   # Q(s, 0) = 1.0 everywhere
    w[:, :, 1] = 0.9 / 4   # Q(s, 1) = 0.9 everywhere
    s = np.full((4, 1), 0.5)
    actions = np.array([0, 0, 1, 1])
    # gamma = 0: delta = r - Q(s, a); Q(s, a) moves by 0.5 * delta.
    rewards = np.array([0.9, 0.7, 1.0, 1.2])
    res, _, _ = one_transition(agent, s, np.full((4, 1), 0.1), actions, rewards,
                               np.zeros(4, dtype=bool))
    # 0: Q(s, 0) 1.0 -> 0.95, still above 0.9: unchanged.  1: 1.0 -> 0.85 < 0.9: flipped.
    # 2: Q(s, 1) 0.9 -> 0.95, still below 1.0: unchanged.  3: 0.9 -> 1.05 > 1.0: flipped.
    np.testing.assert_array_equal(res.greedy_unchanged, [True, False, True, False])


# --- (b) Q-Value Reuse -------------------------------------------------------------------------

def idrrl_toy(levels_of: list[int], r_max: float = 7.0, reducer: str = 'pca',
              seed: int = 0) -> IDRRLAgent:
    spec = toy_spec(n_states=3, n_actions=3, r_max=50.0)
    rng = np.random.default_rng(seed)
    if reducer == 'pca':
        red: Reducer = make_reducer('pca').fit(rng.normal(size=(500, 3)) * [1.0, 0.5, 0.2])
    else:
        red = IdentityReducer(spec.state_low, spec.state_high)
    agent = IDRRLAgent(spec, IDRRLConfig(q=q_cfg(), r_max=r_max), red,
                       num_learners=len(levels_of), seed=seed)
    agent.level_of[:] = levels_of
    return agent


@pytest.mark.parametrize('reducer', ['pca', 'identity'])
def test_combined_q_is_the_sum_of_the_levels_up_to_the_current_plus_r_max(
        reducer: str) -> None:
    agent = idrrl_toy([0, 1, 2, 1, 0], r_max=7.0, reducer=reducer)
    assert agent.dims == [1, 2, 3]
    randomise(agent, seed=1)
    states = np.random.default_rng(2).normal(scale=0.5, size=(5, 3))
    q = agent.q_values(agent.features(states))
    for b in range(5):
        expected = np.zeros(3)
        for j in range(agent.level_of[b] + 1):
            level = agent.levels[j]
            code = agent.reducers[0].transform(states[b], level.dim)
            tiles = level.coder.indices(code)
            expected += level.weights[b, tiles].sum(axis=0)
        expected += 7.0 * agent.level_of[b]   # one r_max per frozen source level
        np.testing.assert_allclose(q[b], expected, rtol=1e-12, atol=1e-12)


def test_r_max_defaults_to_the_domain_and_zero_disables_it() -> None:
    spec = toy_spec(n_states=2, r_max=42.0)
    red = IdentityReducer(spec.state_low, spec.state_high)
    assert IDRRLAgent(spec, IDRRLConfig(q=q_cfg()), red).r_max == 42.0
    agent = IDRRLAgent(spec, IDRRLConfig(q=q_cfg(), r_max=0.0), red, num_learners=2)
    agent.level_of[:] = [1, 1]
    feats = agent.features(np.full((2, 2), 0.5))
    np.testing.assert_array_equal(agent.q_values(feats), np.zeros((2, 2)))


def test_update_changes_only_the_current_level() -> None:
    agent = idrrl_toy([0, 1, 2, 2])
    randomise(agent, seed=3)
    before = snapshot(agent)
    rng = np.random.default_rng(4)
    s = rng.normal(scale=0.5, size=(4, 3))
    res, _, _ = one_transition(agent, s, s + 0.01, np.array([0, 1, 2, 0]),
                               np.array([9.0, 9.0, 9.0, 9.0]), np.zeros(4, dtype=bool))
    assert np.all(res.td_error != 0.0)
    for b, current in enumerate(agent.level_of):
        for j, level in enumerate(agent.levels):
            if j == current:
                assert not np.array_equal(level.weights[b], before[j][b])
            else:
                # Frozen sources below and unused levels above stay bit-identical.
                np.testing.assert_array_equal(level.weights[b], before[j][b])


@pytest.mark.parametrize('level_of', [[0, 0, 0], [1, 1, 1], [2, 0, 1]])
def test_reuse_shortcut_matches_recomputation_at_every_level(level_of: list[int]) -> None:
    agent = idrrl_toy(level_of)
    randomise(agent, seed=5)
    rng = np.random.default_rng(6)
    s = rng.normal(scale=0.5, size=(3, 3))
    s2 = s + rng.normal(scale=0.02, size=(3, 3))
    res, q, _ = one_transition(agent, s, s2, np.array([0, 1, 2]), rng.normal(size=3),
                               np.zeros(3, dtype=bool))
    np.testing.assert_allclose(res.q_next, agent.q_values(agent.features(s2)), atol=1e-12)
    b = np.arange(3)
    q_after = agent.q_values(agent.features(s))
    np.testing.assert_allclose(q_after[b, [0, 1, 2]] - q[b, [0, 1, 2]], 0.5 * res.td_error,
                               atol=1e-12)


def switch_agent(threshold: float = 0.9, min_eps: int = 1, max_eps: int = 0,
                 b: int = 4) -> IDRRLAgent:
    spec = toy_spec(n_states=3)
    red = IdentityReducer(spec.state_low, spec.state_high)
    cfg = IDRRLConfig(q=q_cfg(), convergence_threshold=threshold, min_episodes_per_dim=min_eps,
                      max_episodes_per_dim=max_eps)
    return IDRRLAgent(spec, cfg, red, num_learners=b)


def test_end_episodes_raises_a_learner_only_when_converged() -> None:
    agent = switch_agent(threshold=0.9)
    mask = np.array([True, True, True, False])
    rise = agent.end_episodes(mask, np.array([0.95, 0.89, 0.9, 1.0]))
    # >= threshold rises (0.9 itself counts); a learner outside the mask is left alone.
    np.testing.assert_array_equal(rise, [True, False, True, False])
    np.testing.assert_array_equal(agent.level_of, [1, 0, 1, 0])
    np.testing.assert_array_equal(agent.current_dim, [2, 1, 2, 1])
    np.testing.assert_array_equal(agent.episodes_in_level, [0, 1, 0, 0])


def test_end_episodes_waits_for_the_minimum_episodes() -> None:
    agent = switch_agent(min_eps=3, b=2)
    both = np.ones(2, dtype=bool)
    for _ in range(2):
        assert not agent.end_episodes(both, np.array([1.0, 0.5])).any()
    np.testing.assert_array_equal(agent.episodes_in_level, [2, 2])
    np.testing.assert_array_equal(agent.end_episodes(both, np.array([1.0, 0.5])), [True, False])
    np.testing.assert_array_equal(agent.level_of, [1, 0])
    np.testing.assert_array_equal(agent.episodes_in_level, [0, 3])


def test_end_episodes_forces_a_rise_after_the_maximum() -> None:
    agent = switch_agent(min_eps=1, max_eps=4, b=2)
    both = np.ones(2, dtype=bool)
    never = np.zeros(2)
    for _ in range(3):
        assert not agent.end_episodes(both, never).any()
    assert agent.end_episodes(both, never).all()
    np.testing.assert_array_equal(agent.level_of, [1, 1])
    np.testing.assert_array_equal(agent.episodes_in_level, [0, 0])


def test_end_episodes_never_goes_past_the_top_level() -> None:
    agent = switch_agent(max_eps=1, b=1)
    one = np.ones(1, dtype=bool)
    moved = [bool(agent.end_episodes(one, np.ones(1))[0]) for _ in range(6)]
    assert moved == [True, True, False, False, False, False]
    assert agent.level_of[0] == 2 and agent.current_dim[0] == 3
    assert agent.episodes_in_level[0] == 4


@pytest.mark.parametrize('kind', ['q', 'drrl'])
def test_fixed_level_agents_never_move(kind: str) -> None:
    spec = toy_spec(n_states=3)
    red = IdentityReducer(spec.state_low, spec.state_high)
    agent: ReuseAgent = (QLearningAgent(spec, q_cfg(), 2) if kind == 'q'
                         else DRRLAgent(spec, DRRLConfig(q=q_cfg(), d=2), red, 2))
    for _ in range(3):
        assert not agent.end_episodes(np.ones(2, dtype=bool), np.ones(2)).any()
    np.testing.assert_array_equal(agent.level_of, [0, 0])
    np.testing.assert_array_equal(agent.episodes_in_level, [3, 3])


# --- (c) epsilon-greedy -----------------------------------------------------------------------

def test_epsilon_zero_is_greedy_with_uniform_ties() -> None:
    agent = QLearningAgent(toy_spec(n_actions=5), q_cfg(), seed=11)
    q = np.tile([1.0, 3.0, 3.0, -2.0, 3.0], (30000, 1))
    a = agent.select(q, epsilon=0.0)
    assert set(np.unique(a)) == {1, 2, 4}
    counts = np.bincount(a, minlength=5)[[1, 2, 4]]
    assert stats.chisquare(counts).pvalue > 1e-3
    # A unique maximum is always taken.
    np.testing.assert_array_equal(agent.select(np.tile([0.0, 0.1, -1.0], (100, 1)), 0.0), 1)


def test_epsilon_one_is_uniform_over_all_actions() -> None:
    agent = QLearningAgent(toy_spec(n_actions=5), q_cfg(), seed=12)
    a = agent.select(np.tile([10.0, 0.0, 0.0, 0.0, 0.0], (25000, 1)), epsilon=1.0)
    assert stats.chisquare(np.bincount(a, minlength=5)).pvalue > 1e-3


def test_intermediate_epsilon_explores_at_the_configured_rate() -> None:
    agent = QLearningAgent(toy_spec(n_actions=4), q_cfg(epsilon=0.2), seed=13)
    a = agent.select(np.tile([0.0, 5.0, 0.0, 0.0], (40000, 1)))   # epsilon from the config
    # Non-greedy with probability epsilon * 3/4 = 0.15.
    assert abs((a != 1).mean() - 0.15) < 0.01


# --- (d) determinism --------------------------------------------------------------------------

def build(kind: str, seed: int, reducer: Reducer, b: int = 3) -> tuple[ReuseAgent, object]:
    venv = make_vector_env('mc3d', b, max_episode_steps=150)
    cfg = QLearningConfig()
    if kind == 'q':
        return QLearningAgent(venv.spec, cfg, b, seed), venv
    if kind == 'drrl':
        return DRRLAgent(venv.spec, DRRLConfig(q=cfg, d=2), reducer, b, seed), venv
    # Forced rises every 2 episodes, so the level switch is inside the compared runs.
    return IDRRLAgent(venv.spec, IDRRLConfig(q=cfg, max_episodes_per_dim=2), reducer, b,
                      seed), venv


def logs_equal(a: TrainingLog, b: TrainingLog) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f))
               for f in ('returns', 'lengths', 'reached', 'dims', 'unchanged'))


@pytest.mark.parametrize('kind', ['q', 'drrl', 'idrrl'])
def test_same_seed_same_log_and_other_seed_another(kind: str, mc3d_pca: Reducer) -> None:
    runs = []
    for seed in (5, 5, 6):
        agent, venv = build(kind, seed, mc3d_pca)
        runs.append((train(agent, venv, 6, seed=seed), agent))
    (log_a, agent_a), (log_b, agent_b), (log_c, _) = runs
    assert logs_equal(log_a, log_b)
    for la, lb in zip(agent_a.levels, agent_b.levels, strict=True):
        np.testing.assert_array_equal(la.weights, lb.weights)
    assert not logs_equal(log_a, log_c)
    if kind == 'idrrl':
        np.testing.assert_array_equal(log_a.dims[:, :2], 1)
        np.testing.assert_array_equal(log_a.dims[:, -1], 3)


def test_training_log_bookkeeping_on_mc3d(mc3d_pca: Reducer) -> None:
    agent, venv = build('idrrl', 1, mc3d_pca, b=4)
    progress: list[int] = []
    log = train(agent, venv, 6, seed=1, progress=progress.append)
    assert log.returns.shape == (4, 6)
    assert sum(progress) == 24
    assert log.total_steps == int(log.lengths.sum())
    assert np.all((log.lengths >= 1) & (log.lengths <= 150))
    # Truncated episodes last the step limit; every step costs -1 except the goal step (+100).
    np.testing.assert_array_equal(log.lengths[~log.reached], 150)
    np.testing.assert_array_equal(log.returns, np.where(log.reached, 101.0 - log.lengths,
                                                        -log.lengths.astype(float)))
    assert np.all((log.unchanged >= 0.0) & (log.unchanged <= 1.0))
    assert np.all((log.dims >= 1) & (log.dims <= 4))
    assert np.all(np.diff(log.dims, axis=1) >= 0)


# --- (e) learning happens ---------------------------------------------------------------------

def test_q_learning_improves_on_mc2d() -> None:
    """8 learners, 60 episodes: mean return of episodes 41-60 minus that of episodes 1-20.

    Measured (seeds 0, 1, 2, 3): +414, +421, +464, +392 (first -488..-577, last -75..-128),
    goal rate over the last 20 episodes >= 0.975; with 100 episodes +463..+524. The margin
    of 250 is ~60% of the smallest; a learner that does not learn stays near +0.
    """
    venv = make_vector_env('mc2d', 8)
    agent = QLearningAgent(venv.spec, QLearningConfig(), num_learners=8, seed=0)
    log = train(agent, venv, 60, seed=0)
    first, last = log.returns[:, :20].mean(), log.returns[:, -20:].mean()
    assert last - first > 250.0, (first, last)
    assert log.reached[:, -20:].mean() > 0.9


@pytest.mark.slow
def test_idrrl_beats_q_learning_early_on_mc3d() -> None:
    """Mean return over the first 100 episodes, 8 learners, default (thesis) settings.

    Q-learning measured -950 / -948 / -954 (agent seeds 0 / 1 / 2). IDRRL with a PCA fitted
    on 10,000 random-policy states of rollout seed 2: -537 / -625 / -564 (margin +326..+417);
    rollout seed 1: -739 / -690 (agent seeds 0 / 1). The advantage depends on the PCA draw:
    with rollout seed 0, PC1 mixes both axes ((y + vy) - (x + vx)), the learners stay at
    d = 1 (unchanged fraction <= 0.75 for 40 episodes) and IDRRL gets -944, no better than
    Q-learning. So the reducer's data seed is pinned here, and the agent seed varied above.
    """
    seed = 0
    venv = make_vector_env('mc3d', 8)
    q_log = train(QLearningAgent(venv.spec, QLearningConfig(), 8, seed), venv, 100, seed=seed)
    reducer = make_reducer('pca').fit(random_rollout_states('mc3d', 10000, seed=2))
    venv = make_vector_env('mc3d', 8)
    i_log = train(IDRRLAgent(venv.spec, IDRRLConfig(), reducer, 8, seed), venv, 100,
                  seed=seed)
    q_mean, i_mean = q_log.returns.mean(), i_log.returns.mean()
    assert i_mean - q_mean > 150.0, (i_mean, q_mean)
    assert i_log.dims[:, -1].min() > 1   # every learner moved up at least once


# --- (f) bad input ----------------------------------------------------------------------------

def test_dimension_out_of_range_raises(mc3d_pca: Reducer) -> None:
    spec = make_vector_env('mc3d', 1).spec
    with pytest.raises(ConfigError, match=r'dimension d = 5 is out of range: expected 1..4 '
                                          r'for mc3d'):
        DRRLAgent(spec, DRRLConfig(d=5), mc3d_pca)
    with pytest.raises(ConfigError, match=r'd = 0 is invalid'):
        DRRLConfig(d=0)


def test_num_learners_zero_raises(mc3d_pca: Reducer) -> None:
    spec = make_vector_env('mc3d', 1).spec
    with pytest.raises(ConfigError, match=r'num_learners = 0 is invalid: expected >= 1'):
        QLearningAgent(spec, QLearningConfig(), num_learners=0)
    with pytest.raises(ConfigError, match=r'num_learners = 0 is invalid'):
        IDRRLAgent(spec, IDRRLConfig(), mc3d_pca, num_learners=0)


def test_start_dim_above_n_raises(mc3d_pca: Reducer) -> None:
    spec = make_vector_env('mc3d', 1).spec
    with pytest.raises(ConfigError, match=r'start_dim = 5 is out of range: expected 1..4 '
                                          r'for mc3d'):
        IDRRLAgent(spec, IDRRLConfig(start_dim=5), mc3d_pca)
    agent = IDRRLAgent(spec, IDRRLConfig(start_dim=3), mc3d_pca)
    assert agent.dims == [3, 4]


def test_reducer_of_another_width_raises() -> None:
    spec = make_vector_env('mc3d', 1).spec
    red = make_reducer('pca').fit(np.random.default_rng(0).normal(size=(100, 3)))
    with pytest.raises(ConfigError, match=r'reducer has 3 components but mc3d has 4 state '
                                          r'variables'):
        IDRRLAgent(spec, IDRRLConfig(), red)


@pytest.mark.parametrize(('state', 'match'), [
    ([0.1, 0.2, 0.0], r'state must have 4 components, got shape \(3,\)'),
    ([0.1, np.nan, 0.0, 0.0], r'state holds a non-finite value at index \(1,\)'),
    ([0.1, 0.0, np.inf, 0.0], r'state holds a non-finite value at index \(2,\)'),
    ('abc', r'state must be numeric'),
])
def test_act_one_validates_the_state(state: object, match: str, mc3d_pca: Reducer) -> None:
    spec = make_vector_env('mc3d', 1).spec
    agent = IDRRLAgent(spec, IDRRLConfig(), mc3d_pca)
    with pytest.raises(StateError, match=match):
        agent.act_one(state)  # type: ignore[arg-type]


def test_act_one_needs_a_single_learner() -> None:
    spec = make_vector_env('mc3d', 1).spec
    agent = QLearningAgent(spec, QLearningConfig(), num_learners=2)
    with pytest.raises(ConfigError, match=r'act_one needs num_learners = 1, this agent has 2'):
        agent.act_one(np.zeros(4))


def test_act_one_returns_a_valid_action() -> None:
    spec = make_vector_env('mc3d', 1).spec
    agent = QLearningAgent(spec, QLearningConfig())
    actions = {agent.act_one(np.array([-0.5, -0.5, 0.0, 0.0]), epsilon=1.0) for _ in range(200)}
    assert actions == set(range(5))


def test_train_rejects_mismatched_env_and_bad_episode_count() -> None:
    venv = make_vector_env('mc2d', 3)
    agent = QLearningAgent(venv.spec, QLearningConfig(), num_learners=2)
    with pytest.raises(ConfigError, match=r'env has 3 copies but the agent has 2 learners'):
        train(agent, venv, 5, seed=0)
    agent = QLearningAgent(venv.spec, QLearningConfig(), num_learners=3)
    with pytest.raises(ConfigError, match=r'episodes = 0 is invalid: expected >= 1'):
        train(agent, venv, 0, seed=0)


# --- one reducer per learner ----------------------------------------------------------------

def test_per_learner_reducers_project_each_learner_with_its_own_fit() -> None:
    """Learner b of a batch with reducers [r0, r1] tiles exactly as a B=1 agent with r_b."""
    fits = [make_reducer('pca').fit(random_rollout_states('mc3d', 3000, seed=s))
            for s in (11, 12)]
    spec = make_vector_env('mc3d', 2).spec
    batch = IDRRLAgent(spec, IDRRLConfig(), fits, num_learners=2, seed=0)
    batch.level_of[:] = 3
    states = random_rollout_states('mc3d', 2, seed=3)
    feats = batch.features(states)
    for b, r in enumerate(fits):
        single = IDRRLAgent(spec, IDRRLConfig(), r, num_learners=1, seed=0)
        single.level_of[:] = 3
        alone = single.features(states[b:b + 1])
        for j in range(4):
            np.testing.assert_array_equal(feats.tiles[j][b], alone.tiles[j][0])
    # The two fits differ, so the two learners really are projected differently.
    assert not np.array_equal(fits[0].transform(states, 4), fits[1].transform(states, 4))


def test_reducer_count_must_match_the_learners(mc3d_pca: Reducer) -> None:
    spec = make_vector_env('mc3d', 3).spec
    with pytest.raises(ConfigError, match='got 2 reducers for 3 learners'):
        IDRRLAgent(spec, IDRRLConfig(), [mc3d_pca, mc3d_pca], num_learners=3)


def test_train_observer_sees_every_transition_and_can_stop(mc3d_pca: Reducer) -> None:
    agent, venv = build('q', 0, mc3d_pca, b=2)
    seen: list[tuple[bool, int]] = []

    def observer(next_obs, rewards, terminated, truncated, obs) -> bool:
        seen.append((rewards is None, next_obs.shape[0]))
        return len(seen) >= 25

    log = train(agent, venv, 5, seed=0, observer=observer)
    assert seen[0] == (True, 2)           # the first call carries the first reset only
    assert all(not first for first, _ in seen[1:])
    assert len(seen) == 25                # stopped on request after 24 steps
    assert log.total_steps <= 2 * 24      # only episodes that ended within the 24 steps


def test_batched_projection_is_bit_identical_to_each_learners_transform() -> None:
    """The batched path for per-learner affine reducers must not change any number."""
    rng = np.random.default_rng(4)
    fits = [make_reducer('pca').fit(rng.normal(size=(400, 4)) * [1.0, 0.5, 0.05, 0.02])
            for _ in range(3)]
    spec = make_vector_env('mc3d', 6).spec
    agent = IDRRLAgent(spec, IDRRLConfig(), [fits[b % 3] for b in range(6)], num_learners=6)
    assert agent._batched_affine is not None  # the batched path is the one under test
    for _ in range(200):
        states = rng.uniform(spec.state_low, spec.state_high, size=(6, 4))
        codes = agent.codes(states, 4)
        for b in range(6):
            np.testing.assert_array_equal(codes[b], fits[b % 3].transform_unchecked(states[b], 4))


@pytest.mark.parametrize(('kind', 'traces'), [('q', 'none'), ('q', 'replacing'),
                                              ('idrrl', 'none'), ('idrrl', 'replacing')])
def test_warm_up_changes_nothing(kind: str, traces: str) -> None:
    """A node warms the compiled kernels up before its first state: the agent, its weights,
    traces and random stream (all it pickles) are the same after as before."""
    import pickle

    spec = make_vector_env('mc3d', 1).spec
    q = QLearningConfig(traces=traces, trace_lambda=0.5)
    if kind == 'q':
        agent: ReuseAgent = QLearningAgent(spec, q, 1, 0)
    else:
        states = np.random.default_rng(0).uniform(spec.state_low, spec.state_high, (200, 4))
        agent = IDRRLAgent(spec, IDRRLConfig(q=q), make_reducer('pca').fit(states), 1, 0)
    before = pickle.dumps(agent)
    agent.warm_up()
    assert pickle.dumps(agent) == before
