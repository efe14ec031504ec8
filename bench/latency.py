"""Decision latency of one learner at d = n = 12 with hashed tiles (64 tilings x 8 intervals).

Time from a state in to an action out (validate, project with PCA to all 12 levels, tile
coding, Q-Value Reuse sum over the 12 levels, epsilon-greedy), as the ROS node will use it.
Reports p50/p99/max in microseconds; target p99 < 1000 us (a tenth of the arm's 10 ms
control period). Also reports the latency of a learning step (update) at the same size.
Prints one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from idrrl_learner.agents import IDRRLAgent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.reducers import make_reducer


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
    agent = IDRRLAgent(spec, cfg, reducer, num_learners=1, seed=0)
    agent.level_of[:] = len(agent.levels) - 1  # d = n = 12: every level in the sum
    hashed = [lvl.coder.hashed for lvl in agent.levels]
    states = np.tanh(rng.normal(size=(n_samples + 200, n)) @ mix / 3)
    act_ns = np.empty(n_samples)
    learn_ns = np.empty(n_samples)
    prev = None
    for i, s in enumerate(states):
        t0 = time.perf_counter_ns()
        a = agent.act_one(s)
        t1 = time.perf_counter_ns()
        feats = agent.features(s[None])
        q = agent.q_values(feats)
        if prev is not None:
            t2 = time.perf_counter_ns()
            pf, pq, pa = prev
            agent.update(pf, pq, np.array([pa]), np.array([1.0]), feats, q, np.array([False]))
            t3 = time.perf_counter_ns()
            if i >= 200:
                learn_ns[i - 200] = t3 - t2
        if i >= 200:
            act_ns[i - 200] = t1 - t0
        prev = (feats, q, a)
    us = act_ns / 1e3
    lus = learn_ns / 1e3
    out = {'benchmark': 'decision_latency', 'd': n, 'n': n, 'levels': len(agent.levels),
           'n_tilings': 64, 'hashed_levels': int(sum(hashed)), 'samples': n_samples,
           'act_p50_us': round(float(np.percentile(us, 50)), 1),
           'act_p99_us': round(float(np.percentile(us, 99)), 1),
           'act_max_us': round(float(us.max()), 1),
           'update_p50_us': round(float(np.percentile(lus, 50)), 1),
           'update_p99_us': round(float(np.percentile(lus, 99)), 1),
           'target_p99_us': 1000.0,
           'meets_target': bool(np.percentile(us, 99) < 1000.0)}
    print(f'act: p50 {out["act_p50_us"]} us, p99 {out["act_p99_us"]} us; '
          f'update: p50 {out["update_p50_us"]} us, p99 {out["update_p99_us"]} us')
    print(json.dumps(out))


if __name__ == '__main__':
    main()
