"""Learner throughput, Mountain Car 3D and the arm's 12 variables: agent-steps per second.

Compares, in one run on this machine, per domain:
- ``reference``: a straightforward per-step pure-Python tile-coded Q-learner (tiles3-style:
  per-action tile lists hashed through a dict, weights in a Python list), one learner;
- ``peer_numpy`` / ``peer_list``: the same loop on the published Rust tile coder PyFixedReps
  (pyfixedreps-andnp 4.1.2, a bench-only dependency: requirements-bench.txt), weights in a
  numpy table or in Python lists; ``peer`` is the faster of the two;
- ``q_single`` / ``idrrl_single``: this project's learners with one learner (B = 1), IDRRL
  as it starts (d = 1); ``idrrl_top_single``: IDRRL with every level in the sum (d = n);
- ``mc3d.q_batch`` / ``mc3d.idrrl_batch``: B seeded learners stepped in one batch.
All use 16 tilings x 10 intervals, alpha 0.1, gamma 0.99, epsilon 0.1 and the same
environment dynamics (the reference and the peer the one-copy env, ours the vector env of
one copy). Targets (issue 17, item 2): each single learner >= the peer and >= 3x the
reference; the batches >= 10x the peer. ``--scaling`` adds steps/s against the batch size and
the state dimension.

The variants are measured in interleaved rounds and the medians reported, so that load from
other processes on the machine affects each alike; rates are per second of the process's CPU
time (``--clock wall`` for wall time), which other processes' load inflates far less. Agent
construction (allocating and writing the weight tables) is outside the timed region. Prints
one JSON line at the end; ``--quick`` shortens the measurement.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import time
from collections.abc import Callable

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

    def learn(self, tiles, a, delta):
        for i in tiles[a]:
            self.w[i] += self.step * delta

    def choose(self, qs):
        if self.rnd.random() < self.epsilon:
            return self.rnd.randrange(self.n_actions)
        best = max(qs)
        return self.rnd.choice([a for a, v in enumerate(qs) if v == best])


# The clock every rate is measured with (--clock): the process's CPU time by default, since
# on this shared 2-core machine other processes' load inflates wall time several-fold (a
# 3-round run at load 4 gave the reference 2,101-4,162 steps/s by wall time) and CPU time
# much less; --clock wall for the wall-clock rate.
CLOCK: list[Callable[[], float]] = [time.process_time]


class PeerTileQ:
    """The same per-step Q-learning on the published Rust tile coder ``PyFixedReps``
    (pyfixedreps-andnp, requirements-bench.txt): 16 cascade-offset tilings of 10 tiles per
    variable over the state box, indices from the Rust extension, weights in a numpy table
    (``weights='numpy'``: one fancy-indexed sum and one fancy-indexed add per step) or in one
    Python list per action (``'list'``). The coder numbers tiles densely (16 x 10^12 at the
    arm's 12 variables): beyond ``size`` rows its indices are taken modulo ``size``, as a
    hashed table would."""

    def __init__(self, low, high, n_actions, weights: str, n_tilings=16, intervals=10,
                 size=2**20, alpha=0.1, gamma=0.99, epsilon=0.1, seed=0):
        from PyFixedReps import TileCoder, TileCoderConfig

        self.tc = TileCoder(TileCoderConfig(
            tiles=intervals, tilings=n_tilings, dims=len(low), offset='cascade',
            scale_output=False, input_ranges=list(zip(low, high, strict=True)), bound='clip'))
        self.rows = min(self.tc.features(), size)
        self.wrap = self.tc.features() > size
        self.n_actions = n_actions
        self.numpy = weights == 'numpy'
        self.w = (np.zeros((self.rows, n_actions)) if self.numpy
                  else [[0.0] * self.rows for _ in range(n_actions)])
        self.step = alpha / n_tilings
        self.gamma, self.epsilon = gamma, epsilon
        self.rnd = random.Random(seed)

    def tiles(self, state):
        idx = self.tc.get_indices(state)
        if self.wrap:
            idx = idx % self.rows
        return idx if self.numpy else idx.tolist()

    def values(self, state):
        idx = self.tiles(state)
        if self.numpy:
            return idx, self.w[idx].sum(axis=0).tolist()
        return idx, [sum(wa[i] for i in idx) for wa in self.w]

    def learn(self, idx, a, delta):
        if self.numpy:
            self.w[idx, a] += self.step * delta
        else:
            wa, inc = self.w[a], self.step * delta
            for i in idx:
                wa[i] += inc

    choose = ReferenceTileQ.choose


def _per_step_loop(agent, domain: str, seconds: float, seed: int, as_list: bool) -> float:
    """The per-step loop of the reference and the peer on the plain (one-copy) env."""
    env = make_env(domain)
    obs, _ = env.reset(seed=seed)
    to_state = (lambda o: o.tolist()) if as_list else (lambda o: o)
    tiles, qs = agent.values(to_state(obs))
    steps = 0
    t0 = CLOCK[0]()
    while CLOCK[0]() - t0 < seconds:
        a = agent.choose(qs)
        obs2, r, term, trunc, _ = env.step(a)
        tiles2, qs2 = agent.values(to_state(obs2))
        target = r if term else r + agent.gamma * max(qs2)
        agent.learn(tiles, a, target - qs[a])
        steps += 1
        if term or trunc:
            obs2, _ = env.reset()
            tiles2, qs2 = agent.values(to_state(obs2))
        # Values of s' from before the update are reused for the next action, as simple
        # implementations do: it makes both faster, the comparison conservative.
        tiles, qs = tiles2, qs2
    return steps / (CLOCK[0]() - t0)


def run_reference(domain: str, seconds: float, seed: int) -> float:
    spec = make_env(domain).spec
    ag = ReferenceTileQ(spec.state_low, spec.state_high, spec.n_actions, seed=seed)
    return _per_step_loop(ag, domain, seconds, seed, as_list=True)


def run_peer(domain: str, weights: str, seconds: float, seed: int) -> float:
    spec = make_env(domain).spec
    ag = PeerTileQ(spec.state_low, spec.state_high, spec.n_actions, weights, seed=seed)
    return _per_step_loop(ag, domain, seconds, seed, as_list=False)


def make_agent(kind: str, domain: str, batch: int, seed: int, reducers: dict):
    spec = make_env(domain).spec
    if kind == 'q':
        return QLearningAgent(spec, QLearningConfig(), batch, seed)
    agent = IDRRLAgent(spec, IDRRLConfig(), reducers[domain], batch, seed)
    if kind == 'idrrl_top':
        agent.level_of[:] = len(agent.levels) - 1   # d = n: every level in the sum
    return agent


def run_project(kind: str, domain: str, batch: int, seconds: float, seed: int,
                reducers: dict) -> float:
    """Agent-steps/s of this project's learner: whole episodes of ``train`` until ``seconds``
    have passed, after one untimed episode (numba's compiled loops load or compile then)."""
    agent = make_agent(kind, domain, batch, seed, reducers)
    venv = make_vector_env(domain, batch)
    train(agent, venv, 1, seed=seed + 1)
    steps, spent = 0, 0.0
    while spent < seconds:
        t0 = CLOCK[0]()
        log = train(agent, venv, 1, seed=seed + 2 + steps)
        spent += CLOCK[0]() - t0
        steps += log.total_steps
    return steps / spent


def peer_available() -> bool:
    try:
        import PyFixedReps  # noqa: F401
    except ImportError:
        return False
    return True


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true')
    p.add_argument('--batch', type=int, default=128)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--rounds', type=int, default=3,
                   help='interleaved measurement rounds; medians are reported, so that load '
                        'from other processes affects every variant alike')
    p.add_argument('--domains', default='mc3d,arm',
                   help="domains of the single-learner comparison (default: 'mc3d,arm')")
    p.add_argument('--clock', choices=('cpu', 'wall'), default='cpu',
                   help="measure rates in the process's CPU time (default) or wall time")
    p.add_argument('--scaling', action='store_true',
                   help='also Q-learning steps/s against the batch size (1..256, MC3D) and '
                        'the state dimension (MC2D/3D/4D, the arm; B = 1)')
    args = p.parse_args()
    CLOCK[0] = time.process_time if args.clock == 'cpu' else time.perf_counter
    if not peer_available():
        raise SystemExit('bench/throughput.py needs the published peer: '
                         'pip install -r requirements-bench.txt (make bench installs it)')
    seconds = 1.5 if args.quick else 4.0
    # MC3D always: the batches are compared with its peer.
    domains = list(dict.fromkeys(['mc3d', *(d.strip() for d in args.domains.split(','))]))
    domains = [d for d in domains if d]
    reducers = {}
    for dom in domains:
        env = make_env(dom, max_episode_steps=2000)
        demos = collect(env, random_policy(env.spec.n_actions), 10000, seed=args.seed)
        reducers[dom] = make_reducer('pca').fit(demos.states)
    variants: dict[str, Callable[[], float]] = {}
    for dom in domains:
        variants |= {
            f'{dom}.reference': lambda d=dom: run_reference(d, seconds, args.seed),
            f'{dom}.peer_numpy': lambda d=dom: run_peer(d, 'numpy', seconds, args.seed),
            f'{dom}.peer_list': lambda d=dom: run_peer(d, 'list', seconds, args.seed),
            f'{dom}.q_single': lambda d=dom: run_project('q', d, 1, seconds, args.seed,
                                                         reducers),
            f'{dom}.idrrl_single': lambda d=dom: run_project('idrrl', d, 1, seconds,
                                                             args.seed, reducers),
            f'{dom}.idrrl_top_single': lambda d=dom: run_project('idrrl_top', d, 1, seconds,
                                                                 args.seed, reducers),
        }
    variants |= {
        'mc3d.q_batch': lambda: run_project('q', 'mc3d', args.batch, seconds, args.seed,
                                            reducers),
        'mc3d.idrrl_batch': lambda: run_project('idrrl', 'mc3d', args.batch, seconds,
                                                args.seed, reducers),
    }
    samples: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.rounds):
        for name, measure in variants.items():
            samples[name].append(measure())
            print(f'  {name:26s} {samples[name][-1]:12,.0f} agent-steps/s', flush=True)
    res = {k: float(np.median(v)) for k, v in samples.items()}
    out: dict = {'benchmark': 'throughput', 'batch': args.batch, 'rounds': args.rounds,
                 'seconds': seconds, 'clock': args.clock,
                 'unit': f'agent-steps per {args.clock} second',
                 'load_avg_1min': round(os.getloadavg()[0], 2),
                 **{k: round(v, 1) for k, v in res.items()}}
    checks = []
    print(f"\n{'variant':26s} {'steps/s':>12s} {'x reference':>12s} {'x peer':>8s}   rounds")
    for dom in domains:
        ref = res[f'{dom}.reference']
        peer = max(res[f'{dom}.peer_numpy'], res[f'{dom}.peer_list'])
        out[f'{dom}.peer'] = round(peer, 1)
        for k, v in res.items():
            if not k.startswith(f'{dom}.'):
                continue
            out[f'{k}_x_reference'] = round(v / ref, 2)
            out[f'{k}_x_peer'] = round(v / peer, 2)
            spread = ', '.join(f'{x:,.0f}' for x in samples[k])
            print(f'{k:26s} {v:12,.0f} {v / ref:12.2f} {v / peer:8.2f}   {spread}')
        for kind in ('q_single', 'idrrl_single'):
            v = res[f'{dom}.{kind}']
            checks.append((f'{dom}.{kind} >= peer and >= 3x reference',
                           v >= peer and v >= 3 * ref))
        if dom == 'mc3d':
            for kind in ('q_batch', 'idrrl_batch'):
                checks.append((f'mc3d.{kind} (B = {args.batch}) >= 10x peer',
                               res[f'mc3d.{kind}'] >= 10 * peer))
    if args.scaling:
        out['scaling'] = scaling(seconds, args.seed, reducers)
    out['targets'] = {name: ok for name, ok in checks}
    out['meets_target'] = all(ok for _, ok in checks)
    for name, ok in checks:
        print(f"  {'met    ' if ok else 'NOT met'}  {name}")
    print(json.dumps(out))


def scaling(seconds: float, seed: int, reducers: dict) -> dict:
    """Q-learning's agent-steps/s against the batch size (MC3D) and, at B = 1, against the
    state dimension (MC2D 2, MC3D 4, MC4D 6, the arm 12), each beside the reference."""
    out: dict = {'batch': {}, 'dims': {}}
    print('\nQ-learning, MC3D, steps/s against the batch size')
    for b in (1, 4, 16, 64, 256):
        v = run_project('q', 'mc3d', b, seconds, seed, reducers)
        out['batch'][b] = round(v, 1)
        print(f'  B = {b:4d} {v:12,.0f}')
    print('Q-learning, B = 1, steps/s against the state dimension (ours, reference)')
    for dom in ('mc2d', 'mc3d', 'mc4d', 'arm'):
        n = make_env(dom).spec.n_states
        v = run_project('q', dom, 1, seconds, seed, reducers)
        ref = run_reference(dom, seconds, seed)
        out['dims'][dom] = {'n': n, 'q_single': round(v, 1), 'reference': round(ref, 1)}
        print(f'  {dom:5s} n = {n:2d} {v:12,.0f} {ref:12,.0f}')
    return out


if __name__ == '__main__':
    main()
