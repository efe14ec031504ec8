"""Per-step encode cost at n = 12: identity, PCA, sparse random projection, CAE, Kernel PCA.

Every reducer is fitted on the same 10,000 synthetic 12-dimensional states (a seeded smooth
non-linear image of 3 latent variables plus noise, the width of the ball-balancing arm's
state) and then encodes one state at a time to all 12 code components, as a learner does once
per step. Measured in one run, so the PCA baseline shares the machine's load:

- ``transform``: the reducer's hot path ``transform_unchecked(state, 12)`` for one state;
- ``cae_torch``: the same CAE through its torch encoder (``transform_torch``, one state per
  call: numpy -> tensor -> module -> numpy, one torch thread), the per-call overhead the
  numpy export avoids;
- ``agent_b1`` / ``agent_b20``: the learner's real per-step projection
  (``ReuseAgent.codes``) for one learner, and for 20 learners with one fitted reducer per
  demonstration set (5 sets, learner b using set b % 5: the experiments' layout), where PCA
  and random projection use the batched affine path and the CAE its stacked encoder.

Kernel PCA is fitted on all 10,000 states (``--quick``: 2,000) and pays O(N) kernel
evaluations per state: the cost the thesis rejected it for (Sec 2.2.3). The CAE's training
budget is cut to 3 epochs per autoencoder here: the encode cost does not depend on how well
the weights were trained (``bench/cae_training.py`` measures training).

Variants are timed in many short blocks (~0.5 ms each), interleaved across variants; the
fastest block is reported (preemption by other processes only ever adds time), the median in
the JSON line. Target: CAE (numpy) within 3x of PCA per step of one learner
(``meets_target``); the batched path of 20 learners is held to the same 3x separately
(``meets_target_agent_b20``). Prints a table and one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np

from idrrl_learner.agents import IDRRLAgent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.reducers import Reducer, make_reducer

N = 12
BATCH = 20
SETS = 5


def synthetic_states(n_states: int, seed: int) -> np.ndarray:
    """Seeded non-linear 12-dim data: 3 latent variables through a tanh layer, plus noise."""
    rng = np.random.default_rng(seed)
    latent = rng.uniform(-2.0, 2.0, size=(n_states, 3))
    hidden = np.tanh(latent @ rng.normal(size=(3, 8)))
    states: np.ndarray = hidden @ rng.normal(size=(8, N)) + 0.05 * rng.normal(size=(n_states, N))
    return states


def calibrate(fn: Callable[[], object], block_s: float) -> int:
    """Calls that take about ``block_s`` seconds (at least 1)."""
    fn()  # warm caches and lazy builds outside any timed block
    calls = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        dt = time.perf_counter() - t0
        if dt >= block_s / 4 or calls >= 1 << 20:
            return max(1, int(calls * block_s / max(dt, 1e-9)))
        calls *= 4


def block_us(fn: Callable[[], object], calls: int) -> float:
    """Mean microseconds per call over one block of ``calls`` calls."""
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def make_fitted(kind: str, states: np.ndarray, seed: int, kpca_states: int) -> Reducer:
    if kind == 'cae':
        return make_reducer('cae', seed=seed, max_epochs=3, min_epochs=0, patience=1,
                            batch_size=256).fit(states)
    if kind == 'kpca':
        return make_reducer('kpca', seed=seed, max_fit_states=kpca_states).fit(
            states[:kpca_states])
    kw = {'seed': seed} if kind == 'random' else {}
    return make_reducer(kind, **kw).fit(states)


def agent_for(reducer: Reducer | list[Reducer], batch: int) -> IDRRLAgent:
    low, high = -5.0 * np.ones(N), 5.0 * np.ones(N)
    spec = DomainSpec('bench12', low, high, tuple(f's{i}' for i in range(N)), 8,
                      tuple(f'a{i}' for i in range(8)), 1000, 1.0)
    cfg = IDRRLConfig(q=QLearningConfig(tiles=TileCodingConfig(n_tilings=4, intervals=4,
                                                               memory_size=2**10)))
    return IDRRLAgent(spec, cfg, reducer, num_learners=batch, seed=0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true', help='fewer calls and rounds; Kernel PCA '
                   'fitted on 2,000 states')
    p.add_argument('--rounds', type=int, default=None)
    p.add_argument('--seed', type=int, default=0)
    args = p.parse_args()
    rounds = args.rounds or (60 if args.quick else 300)
    block_s = 0.0005
    kpca_states = 2000 if args.quick else 10000
    states = synthetic_states(10000, args.seed)
    probe = synthetic_states(BATCH, args.seed + 1)
    one = probe[0]

    t0 = time.perf_counter()
    fitted: dict[str, list[Reducer]] = {}
    fit_s: dict[str, float] = {}
    for kind in ('identity', 'pca', 'random', 'cae', 'kpca'):
        t = time.perf_counter()
        n_sets = SETS if kind in ('pca', 'random', 'cae') else 1
        fitted[kind] = [make_fitted(kind, states, args.seed + k, kpca_states)
                        for k in range(n_sets)]
        fit_s[kind] = (time.perf_counter() - t) / n_sets
    print(f'fitted in {time.perf_counter() - t0:.1f} s (Kernel PCA on {kpca_states} states: '
          f'{fit_s["kpca"]:.1f} s)')
    cae = fitted['cae'][0]
    import torch
    # One torch thread, like the one-state numpy products: the torch path is then measured
    # at its best on a shared machine (its thread pool would otherwise wait on busy cores).
    torch.set_num_threads(1)
    agents_b1 = {k: agent_for(v[0], 1) for k, v in fitted.items()}
    agents_b20 = {k: agent_for([v[b % len(v)] for b in range(BATCH)], BATCH)
                  for k, v in fitted.items() if k != 'kpca'}

    table: dict[str, Callable[[], object]] = {}
    for k, v in fitted.items():
        table[k] = lambda r=v[0]: r.transform_unchecked(one, N)
    # scikit-learn's PCA, the library the thesis author used, fitted on the same states: its
    # transform() validates and converts every call, which is why the learner keeps its own
    # precomputed (x - mean) @ W product (the components agree: test_reducers_sklearn.py).
    from sklearn.decomposition import PCA as SkPCA
    sk_pca = SkPCA(n_components=N).fit(states)
    table['sklearn_pca'] = lambda: sk_pca.transform(one[None])
    for k, ag in agents_b1.items():
        table[f'{k}_agent_b1'] = lambda ag=ag: ag.codes(one[None], N)
    for k, ag in agents_b20.items():
        table[f'{k}_agent_b{BATCH}'] = lambda ag=ag: ag.codes(probe, N)
    calls = {k: calibrate(fn, block_s) for k, fn in table.items()}
    # Many short blocks, interleaved across variants, and the fastest block: on a shared machine
    # most blocks are preempted by other processes (which adds their time, never removes any),
    # so the minimum estimates the uncontended cost; the median is reported beside it.
    samples: dict[str, list[float]] = {k: [] for k in table}
    for _ in range(rounds):
        for name, fn in table.items():
            samples[name].append(block_us(fn, calls[name]))
    # The torch path last and on its own: after a torch call its thread pool can keep a core
    # busy for a while, which would slow down whichever numpy variant ran next.
    torch_fn = lambda: cae.transform_torch(one, N)  # noqa: E731
    torch_calls = calibrate(torch_fn, block_s)
    samples['cae_torch'] = [block_us(torch_fn, torch_calls) for _ in range(rounds)]
    res = {k: float(np.min(v)) for k, v in samples.items()}
    med = {k: float(np.median(v)) for k, v in samples.items()}

    def ratio(key: str, base: str) -> float:
        return res[key] / res[base]

    rows = [('identity', 'identity', 'pca'), ('PCA', 'pca', 'pca'),
            ('scikit-learn PCA.transform', 'sklearn_pca', 'pca'),
            ('sparse random projection', 'random', 'pca'), ('CAE, numpy', 'cae', 'pca'),
            ('CAE, torch', 'cae_torch', 'pca'), (f'Kernel PCA (N = {kpca_states})', 'kpca',
                                                 'pca')]
    print(f'\nper-step encode of one 12-dim state to 12 codes (fastest of {rounds} interleaved '
          f'blocks of ~{1e3 * block_s:.1f} ms)')
    print(f'{"reducer":32s} {"us/step":>10s} {"x PCA":>8s} {"agent B=1":>10s} {"x PCA":>7s} '
          f'{"agent B=20":>11s} {"x PCA":>7s}')
    for label, key, base in rows:
        a1 = f'{key}_agent_b1'
        a20 = f'{key}_agent_b{BATCH}'
        c1 = (f'{res[a1]:10.2f} {ratio(a1, "pca_agent_b1"):7.2f}' if a1 in res
              else f'{"":10s} {"":7s}')
        c20 = (f'{res[a20]:11.2f} {ratio(a20, f"pca_agent_b{BATCH}"):7.2f}' if a20 in res
               else f'{"":11s} {"":7s}')
        print(f'{label:32s} {res[key]:10.2f} {ratio(key, base):8.2f} {c1} {c20}')
    print(f'(agent B=20: the whole batch of 20 learners per step, 5 fitted reducers; '
          f'CAE torch / numpy = {ratio("cae_torch", "cae"):.1f}x)')
    # The target is per step of one learner (one state); the batch of 20 is reported against
    # the same 3x, separately: PCA's batch is one stacked (1, 12) @ (12, 12) product per learner,
    # the cascade's is 16x more arithmetic (12 encoders of 16 hidden units).
    meets = ratio('cae', 'pca') <= 3.0 and ratio('cae_agent_b1', 'pca_agent_b1') <= 3.0
    meets_b20 = ratio(f'cae_agent_b{BATCH}', f'pca_agent_b{BATCH}') <= 3.0
    out = {'benchmark': 'encode_cost', 'n': N, 'fit_states': 10000, 'kpca_fit_states':
           kpca_states, 'rounds': rounds, 'unit': 'us per step',
           **{k: round(v, 3) for k, v in res.items()},
           'median_us': {k: round(v, 3) for k, v in med.items()},
           'cae_x_pca': round(ratio('cae', 'pca'), 2),
           'cae_agent_b1_x_pca': round(ratio('cae_agent_b1', 'pca_agent_b1'), 2),
           f'cae_agent_b{BATCH}_x_pca': round(ratio(f'cae_agent_b{BATCH}',
                                                    f'pca_agent_b{BATCH}'), 2),
           'cae_torch_x_cae': round(ratio('cae_torch', 'cae'), 2),
           'kpca_x_pca': round(ratio('kpca', 'pca'), 1),
           'sklearn_pca_x_pca': round(ratio('sklearn_pca', 'pca'), 1),
           'fit_seconds': {k: round(v, 2) for k, v in fit_s.items()},
           'target_cae_x_pca': 3.0, 'meets_target': bool(meets),
           f'meets_target_agent_b{BATCH}': bool(meets_b20)}
    print(json.dumps(out))


if __name__ == '__main__':
    main()
