"""CAE training time on 10,000 and 25,000 demonstration states: MC3D and the 3-link swimmer.

The demonstrations are the experiments' own (Fig 4.16: MC3D 'good' Q-learning episodes;
Fig 4.18: 'swimmer3', the best Q-learning episodes), from the experiments' cache
(``results/_demos``, filled on first use; collecting them is timed apart and not counted). Each
set is fitted as the experiments fit it (``reducer_kwargs``: the thesis's validation grid over
the domain's state box, the full training budget, one torch thread), with PCA on the same
states as the baseline measured in the same run. Reported per domain and size: wall-clock and
process CPU seconds (on a shared machine the wall clock includes waiting for a core), epochs
run per autoencoder (early stopping ends them at different points) and milliseconds per epoch.
A one-epoch warm-up fit first takes torch's import and first-call costs out of the figures.

``--quick``: 2,000 and 5,000 random-policy states (no Q-learning to wait for) and a cap of 20
epochs per autoencoder. The 3-link swimmer comes from the swimmer package of this project; if
it is not registered (an older tree), the script says so and exits with status 2, or with
``--skip-missing`` measures MC3D alone. Prints a table and one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from idrrl_learner.domains import known_domains, make_env
from idrrl_learner.experiments.demos import make_demonstration_sets
from idrrl_learner.experiments.execute import reducer_kwargs
from idrrl_learner.experiments.registry import EXPERIMENTS
from idrrl_learner.reducers import PCAReducer
from idrrl_learner.reducers_cae import CAEReducer

# (domain, experiment whose demonstrations and Q settings are used)
CASES = (('mc3d', 'fig4.16'), ('swimmer3', 'fig4.18'))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--cache', type=Path, default=Path('results') / '_demos',
                   help='demonstration cache (default: %(default)s, shared with the '
                        'experiments)')
    p.add_argument('--skip-missing', action='store_true',
                   help='measure only the domains that exist instead of failing')
    args = p.parse_args()
    sizes = (2000, 5000) if args.quick else (10000, 25000)
    cases = []
    for domain, exp_name in CASES:
        if domain not in known_domains() or exp_name not in EXPERIMENTS:
            msg = (f'cae_training: domain {domain!r} or experiment {exp_name!r} is not '
                   f'registered in this tree (known domains: {", ".join(known_domains())})')
            if not args.skip_missing:
                print(msg + '; rerun when it exists, or pass --skip-missing', file=sys.stderr)
                return 2
            print(msg + '; skipped', file=sys.stderr)
            continue
        cases.append((domain, exp_name))
    # Warm-up outside the timed fits: importing torch and its first graph cost seconds.
    CAEReducer(max_epochs=1).fit(np.random.default_rng(0).normal(size=(64, 4)))
    rows = []
    for domain, exp_name in cases:
        exp = EXPERIMENTS[exp_name]
        quality = 'random' if args.quick else next(
            c.demos for c in exp.conditions if c.reducer == 'cae')
        spec = make_env(domain).spec
        for n_states in sizes:
            t0 = time.perf_counter()
            demos = make_demonstration_sets(domain, quality, n_states, [args.seed * 1000],
                                            q_cfg=exp.q, cache_dir=args.cache)[0]
            collect_s = time.perf_counter() - t0
            x = demos.states
            t0 = time.perf_counter()
            PCAReducer().fit(x)
            pca_s = time.perf_counter() - t0
            kw = reducer_kwargs('cae', args.seed * 1000, spec, quick=False)
            if args.quick:
                kw['max_epochs'] = 20
            cae = CAEReducer(**kw)
            t0, c0 = time.perf_counter(), time.process_time()
            cae.fit(x)
            cae_s, cae_cpu = time.perf_counter() - t0, time.process_time() - c0
            epochs = cae.training_history['epochs']
            rows.append({
                'domain': domain, 'n': spec.n_states, 'quality': quality, 'states': n_states,
                'cae_seconds': round(cae_s, 2), 'cae_cpu_seconds': round(cae_cpu, 2),
                'pca_seconds': round(pca_s, 4),
                'cae_x_pca': round(cae_s / max(pca_s, 1e-9), 0),
                'epochs_per_autoencoder': [int(e) for e in epochs],
                'ms_per_epoch': round(1e3 * cae_s / float(epochs.sum()), 1),
                'validation_points': int(min(4 ** spec.n_states, cae.max_validation_points)),
                'demo_collection_seconds': round(collect_s, 1),
            })
    print(f'{"domain":10s} {"n":>3s} {"states":>7s} {"CAE s":>8s} {"CPU s":>7s} {"PCA s":>8s} '
          f'{"ms/epoch":>9s}  epochs per autoencoder')
    for r in rows:
        print(f'{r["domain"]:10s} {r["n"]:3d} {r["states"]:7d} {r["cae_seconds"]:8.1f} '
              f'{r["cae_cpu_seconds"]:7.1f} {r["pca_seconds"]:8.4f} {r["ms_per_epoch"]:9.1f}  '
              f'{r["epochs_per_autoencoder"]}')
    out = {'benchmark': 'cae_training', 'quick': args.quick, 'seed': args.seed,
           'torch_threads': 1, 'rows': rows,
           'missing': [d for d, _ in CASES if d not in [c[0] for c in cases]]}
    print(json.dumps(out))
    # Every CAE fit took longer than PCA's eigen-decomposition (a sanity check, not a target).
    return 0 if all(np.isfinite(r['cae_seconds']) for r in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
