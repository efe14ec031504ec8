"""Watkins's Q(lambda) (QLearningConfig.traces): a hand-computed example, the cut after an
exploratory action, accumulating against replacing, the drop below trace_min, lambda = 0 as
one-step Q-learning, IDRRL levels, the numba and Python loops, and bad settings."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from idrrl_learner import table_kernels
from idrrl_learner.agents import IDRRLAgent, QLearningAgent, ReuseAgent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains import DomainSpec, make_vector_env
from idrrl_learner.errors import ConfigError
from idrrl_learner.reducers import make_reducer
from idrrl_learner.runner import train


def toy_spec() -> DomainSpec:
    """One variable in [0, 1], two actions."""
    return DomainSpec('toy', np.zeros(1), np.ones(1), ('s0',), 2, ('a0', 'a1'), 100, 10.0)


def toy_agent(traces: str = 'accumulating', lam: float = 0.5) -> QLearningAgent:
    # One tiling of 4 intervals over [0, 1]: 0.1 -> row 0, 0.3 -> row 1, 0.6 -> row 2 (dense).
    cfg = QLearningConfig(alpha=0.5, gamma=0.9, epsilon=0.0, traces=traces, trace_lambda=lam,
                          tiles=TileCodingConfig(n_tilings=1, intervals=4))
    return QLearningAgent(toy_spec(), cfg)


def step(agent: ReuseAgent, s: float, a: int, r: float, s2: float) -> None:
    feats, feats2 = agent.features(np.array([[s]])), agent.features(np.array([[s2]]))
    q, q2 = agent.q_values(feats), agent.q_values(feats2)
    agent.update(feats, q, np.array([a]), np.array([r]), feats2, q2, np.array([False]))


def w(agent: ReuseAgent) -> np.ndarray:
    return agent.levels[0].weights[0].astype(np.float64)


def test_hand_computed_example() -> None:
    agent = toy_agent()
    assert agent.levels[0].coder.indices(np.array([[0.1], [0.3], [0.6]]))[:, 0].tolist() == \
        [0, 1, 2]
    # 1: s = 0.1, a0, r = 1 -> delta = 1; trace (row 0, a0) = 1; w[0, 0] += 0.5.
    step(agent, 0.1, 0, 1.0, 0.3)
    assert w(agent)[0, 0] == 0.5
    # 2: s = 0.3, a1 (a tie: greedy), r = 2, Q(0.6) = 0 -> delta = 2. The old trace decays to
    # gamma lambda = 0.45, the new one is 1: w[0, 0] += 0.5 * 2 * 0.45, w[1, 1] += 0.5 * 2.
    step(agent, 0.3, 1, 2.0, 0.6)
    assert w(agent)[0, 0] == pytest.approx(0.5 + 0.45)
    assert w(agent)[1, 1] == pytest.approx(1.0)
    # 3: s = 0.3 again, a0 while Q(0.3) = [0, 1]: exploratory, so the trace is cut first.
    # r = 1, target 1 + 0.9 * max Q(0.6) = 1, delta = 1 - 0 = 1: only w[1, 0] moves.
    before = w(agent).copy()
    step(agent, 0.3, 0, 1.0, 0.6)
    after = w(agent)
    assert after[1, 0] == pytest.approx(0.5)
    after[1, 0] = before[1, 0]
    np.testing.assert_array_equal(after, before)
    assert agent.traces is not None and agent.traces.count[0] == 1


def test_accumulating_and_replacing_differ_on_a_revisit() -> None:
    for traces, expected in (('accumulating', 1.0 + 0.45), ('replacing', 1.0)):
        agent = toy_agent(traces)
        step(agent, 0.1, 0, 0.0, 0.1)   # delta 0: only the trace moves
        step(agent, 0.1, 0, 0.0, 0.1)
        assert agent.traces is not None
        assert agent.traces.count[0] == 1
        assert agent.traces.values[0, 0] == pytest.approx(expected)
        # now a unit TD error: the weight moves by alpha * trace
        step(agent, 0.6, 1, 1.0, 0.6)
        assert w(agent)[0, 0] == pytest.approx(0.5 * 0.45 * expected)


def test_a_trace_is_dropped_below_trace_min_and_at_the_episode_end() -> None:
    agent = toy_agent()
    step(agent, 0.1, 0, 0.0, 0.3)
    assert agent.traces is not None
    # 0.45^5 = 0.018 survives, 0.45^6 = 0.0083 < 0.01 is dropped (state 0.6, action 1 each
    # time, a tie at Q = 0, so no cut)
    for k in range(1, 7):
        step(agent, 0.6, 1, 0.0, 0.6)
        alive = set(zip(agent.traces.rows[0, :agent.traces.count[0]].tolist(),
                        agent.traces.acts[0, :agent.traces.count[0]].tolist(), strict=True))
        assert ((0, 0) in alive) == (k <= 5), k
    agent.end_episodes(np.array([True]), np.array([1.0]))
    assert agent.traces.count[0] == 0


def _mc_run(q: QLearningConfig, runs: int = 3, episodes: int = 4) -> tuple:
    # 4 episodes of 300 steps (all truncated): 3,600 updates per learner. Measured: lambda = 0
    # matches one-step Q-learning to 3e-17 (as after 8 episodes), and replacing traces at
    # lambda = 0.9 move the weights by up to 0.54 from one-step's (0.70 after 8), against the
    # 0.1 asserted below; traces that did nothing would move them by 0.
    env = make_vector_env('mc3d', runs, max_episode_steps=300)
    agent = QLearningAgent(env.spec, q, num_learners=runs, seed=1)
    log = train(agent, env, episodes, seed=2)
    return log, agent.levels[0].weights.copy()


MC = QLearningConfig(tiles=TileCodingConfig(n_tilings=8, intervals=6))  # dense, float64


def test_lambda_zero_is_one_step_q_learning() -> None:
    one_step, w1 = _mc_run(MC)
    traced, w2 = _mc_run(dataclasses.replace(MC, traces='accumulating', trace_lambda=0.0))
    np.testing.assert_array_equal(one_step.lengths, traced.lengths)
    np.testing.assert_allclose(w1, w2, rtol=0, atol=1e-12)


def test_traces_change_what_is_learned_and_runs_are_reproducible() -> None:
    cfg = dataclasses.replace(MC, traces='replacing', trace_lambda=0.9)
    a, wa = _mc_run(cfg)
    b, wb = _mc_run(cfg)
    np.testing.assert_array_equal(a.returns, b.returns)
    np.testing.assert_array_equal(wa, wb)
    one_step, w1 = _mc_run(MC)
    # the same rows are visited, but each TD error now also moves the ones behind it
    assert np.abs(wa - w1).max() > 0.1
    assert not np.array_equal(a.unchanged, one_step.unchanged)


def test_python_loops_give_the_compiled_numbers(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = dataclasses.replace(MC, traces='accumulating', trace_lambda=0.7)
    fast, wf = _mc_run(cfg, runs=2, episodes=2)
    monkeypatch.setattr(table_kernels, '_compiled', lambda: None)
    slow, ws = _mc_run(cfg, runs=2, episodes=2)
    np.testing.assert_array_equal(fast.returns, slow.returns)
    np.testing.assert_array_equal(wf, ws)


def test_idrrl_levels_learn_with_traces_and_clear_them_when_moving_up() -> None:
    env = make_vector_env('mc3d', 3, max_episode_steps=200)
    rng = np.random.default_rng(0)
    states = rng.uniform(env.spec.state_low, env.spec.state_high, size=(500, 4))
    reducer = make_reducer('pca').fit(states)
    q = QLearningConfig(traces='accumulating', trace_lambda=0.5,
                        tiles=TileCodingConfig(n_tilings=8, intervals=6))
    cfg = IDRRLConfig(q=q, min_episodes_per_dim=1, max_episodes_per_dim=2)
    agent = IDRRLAgent(env.spec, cfg, reducer, num_learners=3, seed=4)
    log = train(agent, env, 7, seed=5)
    assert log.dims.max() == 4   # every level was learnt in, with traces
    for level in agent.levels:
        assert np.count_nonzero(level.weights) > 0
    assert agent.traces is not None and (agent.traces.count == 0).all()  # all ended


@pytest.mark.parametrize(('field', 'value'), [('traces', 'dutch'), ('trace_lambda', 1.0),
                                              ('trace_lambda', -0.1), ('trace_min', 0.0)])
def test_bad_trace_settings_are_refused(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        QLearningConfig(**{field: value})
