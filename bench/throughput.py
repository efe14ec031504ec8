"""Learner throughput on Mountain Car 3D: agent-steps per second.

Compares, in one run on this machine:
- ``reference``: a straightforward per-step pure-Python tile-coded Q-learner (tiles3-style:
  per-action tile lists hashed through a dict, weights in a Python list), one learner;
- ``q_single`` / ``idrrl_single``: this project's learners with one learner (B = 1);
- ``q_batch`` / ``idrrl_batch``: the same, with B seeded learners stepped in one batch.
All use 16 tilings x 10 intervals, alpha 0.1, gamma 0.99, epsilon 0.1 and the same
environment dynamics. Target: batched learners >= 10x the reference.

The variants are measured in interleaved rounds and the medians reported, so that load from
other processes on the machine affects each alike. Agent construction (allocating and
writing the weight tables) is outside the timed region. Prints one JSON line at the end;
``--quick`` shortens the measurement.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import time

import numpy as np

from idrrl_learner.agents import IDRRLAgent, QLearningAgent
from idrrl_learner.config import IDRRLConfig, QLearningConfig
from idrrl_learner.demonstrations import collect, random_policy
from idrrl_learner.domains import make_env, make_vector_env
from idrrl_learner.reducers import make_reducer
from idrrl_learner.runner import train


class ReferenceTileQ:
    """Per-step pure-Python Q-learning with tiles3-style hashed tile coding."""

    def __init__(self, low, high, n_actions, n_tilings=16, intervals=10, size=2**22,
                 alpha=0.1, gamma=0.99, epsilon=0.1, seed=0):
        self.low, self.high = list(low), list(high)
        self.n_actions, self.n_tilings, self.intervals = n_actions, n_tilings, intervals
        self.size = size
        self.index: dict[tuple, int] = {}
        self.w = [0.0] * size
        self.step = alpha / n_tilings
        self.gamma, self.epsilon = gamma, epsilon
        self.rnd = random.Random(seed)

    def tiles(self, state, action):
        scaled = [(s - lo) / (hi - lo) * self.intervals
                  for s, lo, hi in zip(state, self.low, self.high, strict=True)]
        q = [math.floor(min(max(x, 0.0), self.intervals) * self.n_tilings) for x in scaled]
        out = []
        for t in range(self.n_tilings):
            coords = [t, action]
            b = t
            for qi in q:
                coords.append((qi + b) // self.n_tilings)
                b += 2 * t
            key = tuple(coords)
            idx = self.index.get(key)
            if idx is None:
                idx = len(self.index) % self.size
                self.index[key] = idx
            out.append(idx)
        return out

    def values(self, state):
        tiles = [self.tiles(state, a) for a in range(self.n_actions)]
        return tiles, [sum(self.w[i] for i in ts) for ts in tiles]

    def choose(self, qs):
        if self.rnd.random() < self.epsilon:
            return self.rnd.randrange(self.n_actions)
        best = max(qs)
        return self.rnd.choice([a for a, v in enumerate(qs) if v == best])


def run_reference(seconds: float, seed: int) -> float:
    env = make_env('mc3d')
    spec = env.spec
    ag = ReferenceTileQ(spec.state_low, spec.state_high, spec.n_actions, seed=seed)
    obs, _ = env.reset(seed=seed)
    tiles, qs = ag.values(obs.tolist())
    steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a = ag.choose(qs)
        obs2, r, term, trunc, _ = env.step(a)
        tiles2, qs2 = ag.values(obs2.tolist())
        target = r if term else r + ag.gamma * max(qs2)
        delta = target - qs[a]
        for i in tiles[a]:
            ag.w[i] += ag.step * delta
        steps += 1
        if term or trunc:
            obs2, _ = env.reset()
            tiles2, qs2 = ag.values(obs2.tolist())
        # Values of s' from before the update are reused for the next action, as simple
        # implementations do: it makes the reference faster, the comparison conservative.
        tiles, qs = tiles2, qs2
    return steps / (time.perf_counter() - t0)


def run_project(kind: str, batch: int, episodes: int, seed: int, reducer) -> float:
    venv = make_vector_env('mc3d', batch)
    if kind == 'q':
        agent = QLearningAgent(venv.spec, QLearningConfig(), batch, seed)
    else:
        agent = IDRRLAgent(venv.spec, IDRRLConfig(), reducer, batch, seed)
    t0 = time.perf_counter()
    log = train(agent, venv, episodes, seed=seed)
    return log.total_steps / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true')
    p.add_argument('--batch', type=int, default=32)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--rounds', type=int, default=3,
                   help='interleaved measurement rounds; medians are reported, so that load '
                        'from other processes affects every variant alike')
    args = p.parse_args()
    seconds = 2.0 if args.quick else 5.0
    episodes = 10 if args.quick else 30
    demos = collect(make_env('mc3d', max_episode_steps=2000), random_policy(5), 10000,
                    seed=args.seed)
    reducer = make_reducer('pca').fit(demos.states)
    variants = {
        'reference': lambda: run_reference(seconds, args.seed),
        'q_single': lambda: run_project('q', 1, episodes // 3, args.seed, reducer),
        'idrrl_single': lambda: run_project('idrrl', 1, episodes // 3, args.seed, reducer),
        'q_batch': lambda: run_project('q', args.batch, episodes, args.seed, reducer),
        'idrrl_batch': lambda: run_project('idrrl', args.batch, episodes, args.seed, reducer),
    }
    samples: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.rounds):
        for name, measure in variants.items():
            samples[name].append(measure())
    res = {k: float(np.median(v)) for k, v in samples.items()}
    out = {'benchmark': 'throughput', 'domain': 'mc3d', 'batch': args.batch,
           'rounds': args.rounds, 'unit': 'agent-steps/s',
           **{k: round(v, 1) for k, v in res.items()},
           **{f'{k}_x_reference': round(v / res['reference'], 2)
              for k, v in res.items() if k != 'reference'},
           'target_x_reference': 10.0,
           'meets_target': bool(min(res['q_batch'], res['idrrl_batch'])
                                >= 10 * res['reference'])}
    for k, v in res.items():
        spread = ', '.join(f'{x:,.0f}' for x in samples[k])
        print(f'{k:14s} {v:12,.0f} agent-steps/s  ({v / res["reference"]:.1f}x reference; '
              f'rounds: {spread})')
    print(json.dumps(out))


if __name__ == '__main__':
    main()
