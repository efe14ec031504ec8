"""The swimmer experiments (Fig 4.8-4.10): state-visit counting, 'best' demonstrations, a claim.

The visit counter is checked against a brute-force count of the same states; the quick claim
uses fixed seeds and a margin measured over three seeds (see its docstring).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from idrrl_learner.agents import IDRRLAgent, QLearningAgent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains import make_vector_env
from idrrl_learner.experiments import demos as demos_mod
from idrrl_learner.experiments.execute import (
    RunSettings,
    evaluate_claim,
    load_logs,
    run_experiment,
)
from idrrl_learner.experiments.registry import EXPERIMENTS, Claim, Condition, Experiment
from idrrl_learner.experiments.stats import welch_t
from idrrl_learner.experiments.visits import VisitCounter
from idrrl_learner.reducers import make_reducer
from idrrl_learner.runner import train
from idrrl_learner.tilecoding import TileCoder

_Q = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                     tiles=TileCodingConfig(n_tilings=8, intervals=10, memory_size=2**14))


def _brute_force(agent, spec, tiles: TileCodingConfig, episodes: int, steps: int, seed: int,
                 capacity: int) -> tuple[VisitCounter, np.ndarray, np.ndarray]:
    """Train with the counter, recording every counted state to count it again by hand."""
    env = make_vector_env(spec.name, agent.num_learners, max_episode_steps=steps)
    counter = VisitCounter(agent, spec, tiles, episodes, capacity=capacity)
    seen: list[list[tuple[int, np.ndarray, int]]] = [[] for _ in range(agent.num_learners)]
    done = np.zeros(agent.num_learners, dtype=np.int64)
    level = agent.level_of.copy()

    def observe(next_obs, rewards, terminated, truncated, obs) -> bool:
        active = done < episodes
        if rewards is None:
            for b in np.flatnonzero(active):
                seen[b].append((int(done[b]), obs[b].copy(), int(level[b])))
        else:
            for b in np.flatnonzero(active):
                seen[b].append((int(done[b]), next_obs[b].copy(), int(level[b])))
            ended = (terminated | truncated) & active
            done[ended] += 1
            level[:] = agent.level_of
            for b in np.flatnonzero(ended & (done < episodes)):
                seen[b].append((int(done[b]), obs[b].copy(), int(level[b])))
        return counter.observe(next_obs, rewards, terminated, truncated, obs)

    train(agent, env, episodes, seed=seed, observer=observe)
    full_coder = TileCoder(spec.state_low, spec.state_high,
                           TileCodingConfig(n_tilings=tiles.n_tilings, intervals=tiles.intervals,
                                            memory_size=2**62))
    full = np.zeros((agent.num_learners, episodes), dtype=np.int64)
    own = np.zeros_like(full)
    for b, visits in enumerate(seen):
        keys_full: set[int] = set()
        keys_own: set[tuple[int, int]] = set()
        for e in range(episodes):
            for ep, state, lvl in visits:
                if ep != e:
                    continue
                keys_full.update(full_coder.indices(state[None])[0].tolist())
                d = agent.dims[lvl]
                code = agent.codes(np.repeat(state[None], agent.num_learners, 0), d)
                tiles_b = agent.levels[lvl].coder.indices(code)[b]
                keys_own.update((lvl, int(t)) for t in tiles_b)
            full[b, e] = len(keys_full)
            own[b, e] = len(keys_own)
    return counter, full, own


@pytest.mark.parametrize('capacity', [7, 4096])
def test_visit_counter_matches_a_brute_force_count_for_q_learning(capacity: int) -> None:
    env = make_vector_env('swimmer3-body', 3)
    agent = QLearningAgent(env.spec, _Q, num_learners=3, seed=1)
    counter, full, own = _brute_force(agent, env.spec, _Q.tiles, episodes=4, steps=25, seed=2,
                                      capacity=capacity)
    got_full, got_own = counter.result()
    np.testing.assert_array_equal(got_full, full)
    np.testing.assert_array_equal(got_own, own)
    assert np.all(np.diff(got_full, axis=1) >= 0) and got_full[:, -1].min() > 50


def test_visit_counter_follows_idrrl_through_its_levels() -> None:
    env = make_vector_env('swimmer3-body', 2)
    rng = np.random.default_rng(0)
    fit_states = np.column_stack([rng.uniform(-0.5, 0.5, (500, 3)), rng.normal(0, 1, (500, 3))])
    reducer = make_reducer('pca').fit(fit_states)
    # Move up after every episode, so that the four episodes visit levels d = 1..4.
    cfg = IDRRLConfig(q=_Q, min_episodes_per_dim=1, max_episodes_per_dim=1)
    agent = IDRRLAgent(env.spec, cfg, reducer, num_learners=2, seed=0)
    counter, full, own = _brute_force(agent, env.spec, _Q.tiles, episodes=4, steps=20, seed=3,
                                      capacity=16)
    assert agent.current_dim.tolist() == [5, 5]
    got_full, got_own = counter.result()
    np.testing.assert_array_equal(got_full, full)
    np.testing.assert_array_equal(got_own, own)


def test_fewer_states_claim() -> None:
    low = {'auc': np.zeros(4), 'states': np.array([100.0, 110.0, 105.0, 98.0])}
    high = {'auc': np.zeros(4), 'states': np.array([200.0, 210.0, 190.0, 205.0])}
    res = evaluate_claim(Claim('fewer', 'fewer_states', 'A', 'B'), {'A': low, 'B': high})
    assert res['metric'] == 'states' and res['holds'] is True
    res = evaluate_claim(Claim('fewer', 'fewer_states', 'B', 'A'), {'A': low, 'B': high})
    assert res['holds'] is False
    with pytest.raises(ValueError, match='count_states'):
        evaluate_claim(Claim('fewer', 'fewer_states', 'A', 'B'),
                       {'A': {'auc': np.zeros(2)}, 'B': {'auc': np.zeros(2)}})


def test_best_demonstrations_are_the_best_episodes_of_learning(tmp_path: Path) -> None:
    q = _Q
    pool = demos_mod._from_learning('swimmer3-body', demos_mod.LEARNED, 4 * 501, [5], q)[0]
    best = demos_mod._best_of_learning('swimmer3-body', 2 * 501, [5], q, pool=4)[0]
    top2 = np.sort(pool.episode_return)[::-1][:2]
    np.testing.assert_allclose(best.episode_return, top2)
    assert len(best) == 1002 and best.quality == 'best' and best.n_episodes == 2
    first = int(np.argmax(pool.episode_return))
    np.testing.assert_array_equal(best.episode_states(0), pool.episode_states(first))
    with pytest.raises(demos_mod.DemonstrationError, match='hold only 2004 states'):
        demos_mod._best_of_learning('swimmer3-body', 3000, [5], q, pool=4)


def test_registry_swimmer_entries() -> None:
    for name, domain, n_states, n_actions in (('fig4.8', 'swimmer3-body', 6, 9),
                                              ('fig4.9', 'swimmer3-body', 6, 9),
                                              ('fig4.10', 'swimmer6-body', 12, 243)):
        exp = EXPERIMENTS[name]
        spec = make_vector_env(exp.domain, 1).spec
        assert (exp.domain, spec.n_states, spec.n_actions) == (domain, n_states, n_actions)
        assert exp.q.tiles.n_tilings == 32 and exp.q.tiles.intervals == 10
        assert exp.count_states
        assert any(c.kind == 'fewer_states' for c in exp.claims)
    a, b = EXPERIMENTS['fig4.8'], EXPERIMENTS['fig4.9']
    assert (a.conditions, a.q, a.runs, a.episodes) == (b.conditions, b.q, b.runs, b.episodes)


# Fig 4.8's tiling in a smaller table (runs cost little extra: the batch is stepped together).
_QUICK_Q = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                           tiles=TileCodingConfig(n_tilings=32, intervals=10, memory_size=2**15,
                                                  weight_dtype='float32'))


def _quick(tmp_path: Path, seed: int) -> tuple[dict, np.ndarray]:
    """Q-learning and IDRRL at quick scale, and a uniformly random policy in the same copies."""
    runs, episodes, steps = 64, 4, 500
    exp = Experiment(
        name='swim-quick', figure='quick', title='quick swimmer check', domain='swimmer3-body',
        conditions=(Condition('Q-learning', 'q'),
                    Condition('IDRRL', 'idrrl', demos='random', n_demo_states=2000)),
        claims=(), episodes=episodes, runs=runs, quick_episodes=episodes, quick_runs=runs,
        max_episode_steps=steps, q=_QUICK_Q, count_states=True)
    settings = RunSettings(runs=runs, episodes=episodes, seed=seed, out=tmp_path / f's{seed}',
                           quick=True, jobs=1, demo_sets=2)
    summary = run_experiment(exp, settings)
    env = make_vector_env('swimmer3-body', runs, max_episode_steps=steps)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    total = np.zeros(runs)
    for _ in range(episodes):
        for _ in range(steps):
            _, reward, _, truncated = env.step(rng.integers(0, 9, size=runs))
            total += reward
        env.reset_where(truncated)
    return summary, total / episodes


@pytest.mark.slow
def test_learners_swim_right_far_more_than_a_random_policy(tmp_path: Path) -> None:
    """Quick scale: 64 runs x 4 episodes of 500 steps (10 s) on the 3-link swimmer (6 states).

    A uniformly random policy drifts nowhere on average; a learner finds strokes that swim right
    within its first episodes, which a learner that ignores its reward, or a reward of the
    wrong sign, does not. Measured with seeds 0-3 (mean distance per episode in m, learner minus
    random policy, Welch p): Q-learning +0.27 (p 4e-6), +0.22 (2e-4), +0.21 (3e-4), +0.31
    (3e-6); IDRRL +0.22 (0.002), +0.13 (0.07), +0.09 (0.16), +0.38 (1e-5). The runs are many
    and short because one episode's distance is noisy (about +-0.3 m for the random policy).
    """
    summary, random_policy = _quick(tmp_path, seed=0)
    logs = load_logs(tmp_path / 's0' / 'runs.npz')
    q_runs = logs['Q-learning'].returns.mean(axis=1)
    t = welch_t(q_runs, random_policy)
    assert q_runs.mean() - random_policy.mean() > 0.15 and t[1] < 0.01, t
    idrrl = summary['conditions']['IDRRL']
    assert idrrl['auc_mean'] - random_policy.mean() > 0.05, idrrl['auc_mean']
    assert idrrl['final_dim_mean'] > 1.5         # IDRRL climbed within four episodes
    # The visit counts were collected and plotted.
    assert idrrl['states_mean'] > 1000.0
    assert (tmp_path / 's0' / 'states.png').stat().st_size > 10_000
