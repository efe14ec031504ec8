"""Decision latency of one learner at d = n = 12 with hashed tiles (64 tilings x 8 intervals).

Time from a state in to an action out (validate, project with PCA to all 12 levels, tile
coding, Q-Value Reuse sum over the 12 levels, epsilon-greedy), as the ROS node will use it.
Reports p50/p99/max in microseconds; target p99 < 500 us (issue 17; a twentieth of the
arm's 10 ms control period). Also reports the latency of a learning step (observe: the next
state's tiles and values and the update) at the same size, and both again on the numpy path
(the compiled loops switched off: the same numbers) as the baseline in the same run.
Prints one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np

from idrrl_learner import table_kernels
from idrrl_learner.agents import IDRRLAgent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.reducers import make_reducer

TARGET_P99_US = 500.0


def kernels_off() -> Callable[[], None]:
    """Switch the compiled loops off (the numpy path, the same numbers); returns the undo."""
    saved = [(table_kernels, '_compiled', table_kernels._compiled)]
    table_kernels._compiled = lambda: None   # type: ignore[assignment]

    def undo() -> None:
        for module, name, value in saved:
            setattr(module, name, value)
    return undo


def measure(agent: IDRRLAgent, states: np.ndarray, warmup: int) -> tuple[np.ndarray, ...]:
    """Per state: the decision (act_one) and the learning step (observe: the tiles and values
    of the next state and the update) in ns, after ``warmup`` untimed states."""
    n = states.shape[0] - warmup
    act_ns = np.empty(n)
    learn_ns = np.empty(n)
    feats = agent.features(states[:1])
    q = agent.q_values(feats)
    r, term = np.array([1.0]), np.array([False])
    for i, s in enumerate(states):
        t0 = time.perf_counter_ns()
        a = agent.act_one(s)
        t1 = time.perf_counter_ns()
        feats, q, _ = agent.observe(feats, q, np.array([a]), r, s[None], term)
        t2 = time.perf_counter_ns()
        if i >= warmup:
            act_ns[i - warmup] = t1 - t0
            learn_ns[i - warmup] = t2 - t1
    return act_ns / 1e3, learn_ns / 1e3


def summary(us: np.ndarray) -> dict:
    return {'p50_us': round(float(np.percentile(us, 50)), 1),
            'p99_us': round(float(np.percentile(us, 99)), 1),
            'max_us': round(float(us.max()), 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true')
    p.add_argument('--samples', type=int, default=20000)
    args = p.parse_args()
    n_samples = 2000 if args.quick else args.samples
    n = 12
    rng = np.random.default_rng(0)
    spec = DomainSpec('bench12', -np.ones(n), np.ones(n), tuple(f's{i}' for i in range(n)),
                      8, tuple(f'a{i}' for i in range(8)), 6000, 1.0)
    mix = rng.normal(size=(n, n))
    demos = np.tanh(rng.normal(size=(10000, n)) @ mix / 3)
    reducer = make_reducer('pca').fit(demos)
    cfg = IDRRLConfig(q=QLearningConfig(tiles=TileCodingConfig(n_tilings=64, intervals=8)))
    states = np.tanh(rng.normal(size=(n_samples + 200, n)) @ mix / 3)
    results = {}
    # The baseline in the same run: the numpy path, the same agent and states.
    for name in ('compiled', 'numpy'):
        agent = IDRRLAgent(spec, cfg, reducer, num_learners=1, seed=0)
        agent.level_of[:] = len(agent.levels) - 1  # d = n = 12: every level in the sum
        undo = kernels_off() if name == 'numpy' else (lambda: None)
        try:
            act, learn = measure(agent, states, 200)
        finally:
            undo()
        results[name] = {'act': summary(act), 'learn': summary(learn)}
    hashed = [lvl.coder.hashed for lvl in agent.levels]
    fast, base = results['compiled'], results['numpy']
    out = {'benchmark': 'decision_latency', 'd': n, 'n': n, 'levels': len(agent.levels),
           'n_tilings': 64, 'hashed_levels': int(sum(hashed)), 'samples': n_samples,
           'act_p50_us': fast['act']['p50_us'], 'act_p99_us': fast['act']['p99_us'],
           'act_max_us': fast['act']['max_us'],
           'update_p50_us': fast['learn']['p50_us'], 'update_p99_us': fast['learn']['p99_us'],
           'numpy_path': base,
           'act_p99_x_numpy_path': round(base['act']['p99_us'] / fast['act']['p99_us'], 2),
           'target_p99_us': TARGET_P99_US,
           'meets_target': bool(fast['act']['p99_us'] < TARGET_P99_US)}
    for name, r in results.items():
        print(f"{name:9s} act: p50 {r['act']['p50_us']} us, p99 {r['act']['p99_us']} us; "
              f"learning step: p50 {r['learn']['p50_us']} us, p99 {r['learn']['p99_us']} us")
    print(json.dumps(out))


if __name__ == '__main__':
    main()
