"""Fig 4.17: reconstruction RMS per dimension of PCA and the cascade of autoencoders on MC3D.

The thesis fits both reducers on the Mountain Car 3D demonstrations and plots the
reconstruction root-mean-square error at each dimension d (Sec 4.4.3): "The RMS of CAE is
lower for the first dimension case". It gives no units; MC3D's positions and velocities differ
~25x in scale and both reducers standardise each variable by the demonstrations' mean and std
before reducing, so the RMS is reported in those standardised units (``z``: the error of each
variable divided by its std in the demonstration set) and, beside it, in the state's own units
(``raw``, dominated by the positions).

For each demonstration set (the sets of :func:`~idrrl_learner.experiments.demos.
make_demonstration_sets`, with the same seeds and cache as a fig4.16 run with the same
``--seed`` and ``--demo-sets``, so the RMS describes the reducers fig4.16's IDRRL runs used):

- ``pca``: :class:`~idrrl_learner.reducers.PCAReducer` (standardised);
- ``cae``: :class:`~idrrl_learner.reducers_cae.CAEReducer` as fig4.16 builds it (the thesis's
  validation grid over the MC3D state box, seeded with the set's seed);
- ``cae_holdout``: the same cascade early-stopped on held-out demonstration states instead of
  the grid (not the thesis's rule; it shows what the grid's early stopping costs).

Each is evaluated on its own demonstration set (``fit``) and on the 4^4 grid over the state box
(``grid``: how the reconstruction carries to states the demonstrations did not visit).

``reading='code'`` (``--reading code``) fits the reducers as the code reading of fig4.16 does:
its demonstrations (``mc3d-code``, the code's Q settings), PCA without standardisation and the
author's cascade (``architecture='code'``: sigmoid code units, RMSprop, the last 20% of the
states held out, no early stopping), so ``cae_holdout`` does not apply.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_learner.atomic import atomic_open
from idrrl_learner.config import QLearningConfig, to_flat_dict
from idrrl_learner.domains import make_env
from idrrl_learner.errors import IdrrlError
from idrrl_learner.experiments.demos import make_demonstration_sets
from idrrl_learner.experiments.execute import RunSettings, demo_seeds, reducer_kwargs
from idrrl_learner.reducers import PCAReducer, Reducer, make_reducer
from idrrl_learner.reducers_cae import validation_grid

THESIS = {
    'source': 'Curran 2017, Sec 4.4.3, Fig 4.17',
    'claim': 'the reconstruction RMS of CAE is lower than that of PCA at d = 1',
    'note': 'the thesis shows a plot without numbers or units',
}
VARIANTS = ('pca', 'cae', 'cae_holdout')


def _rms_per_d(r: Reducer, x: np.ndarray, scale: np.ndarray) -> tuple[list[float], list[float]]:
    """RMS of the reconstruction from d codes, d = 1..n: standardised and raw units."""
    z_out, raw_out = [], []
    for d in range(1, r.n_components + 1):
        err = x - r.inverse_transform(r.transform(x, d))
        z_out.append(float(np.sqrt(np.mean((err / scale) ** 2))))
        raw_out.append(float(np.sqrt(np.mean(err**2))))
    return z_out, raw_out


def _paired_p(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided p of a paired t-test of a - b (None with fewer than 2 sets or no spread)."""
    diff = a - b
    if diff.shape[0] < 2 or np.std(diff) == 0.0:
        return None
    from scipy import stats

    return float(stats.ttest_rel(a, b).pvalue)


def _stats(rows: list[list[float]]) -> dict[str, Any]:
    a = np.asarray(rows)
    return {'mean': a.mean(axis=0).tolist(),
            'sd': (a.std(axis=0, ddof=1) if len(a) > 1 else np.zeros(a.shape[1])).tolist(),
            'per_set': a.tolist()}


def reconstruction_rms(*, out: Path, q_cfg: QLearningConfig, domain: str = 'mc3d',
                       quality: str = 'good', n_states: int = 10000, seed: int = 0,
                       demo_sets: int = 5, quick: bool = False,
                       cache_dir: Path | None = None,
                       variants: tuple[str, ...] = VARIANTS,
                       reading: str = 'text') -> dict[str, Any]:
    """Fit PCA and CAE on each demonstration set; write summary.json, table.md and plot.png.

    ``variants`` must include 'pca' and 'cae'; 'cae_holdout' may be left out. ``quick`` only
    labels the outputs: the cascades always train on their full budget, because the claim is
    about the trained reducer (the quick CAE budget of the learning experiments would leave it
    nearly linear).
    """
    if not {'pca', 'cae'} <= set(variants) or not set(variants) <= set(VARIANTS):
        msg = f'variants must include pca and cae, out of {VARIANTS}; got {variants}'
        raise ValueError(msg)
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    settings = RunSettings(runs=demo_sets, episodes=1, seed=seed, out=out, quick=quick,
                           demo_sets=demo_sets)
    seeds = demo_seeds(settings, demo_sets)
    cache = cache_dir if cache_dir is not None else out.parent / '_demos'
    sets = make_demonstration_sets(domain, quality, n_states, seeds, q_cfg=q_cfg,
                                   cache_dir=cache)
    spec = make_env(domain).spec
    grid = validation_grid(spec.state_low, spec.state_high)
    rows: dict[str, dict[str, list[list[float]]]] = {
        v: {'fit_z': [], 'fit_raw': [], 'grid_z': [], 'grid_raw': []} for v in variants}
    fit_seconds: dict[str, list[float]] = {v: [] for v in variants}
    epochs: dict[str, list[list[float]]] = {v: [] for v in variants if v != 'pca'}
    for s, demos in zip(seeds, sets, strict=True):
        x = demos.states
        scale = x.std(axis=0)
        scale = np.where(scale > 0.0, scale, 1.0)
        cae_kw = reducer_kwargs('cae', s, spec, quick=False, reading=reading)
        for v in variants:
            t = time.perf_counter()
            if v == 'pca':
                r: Reducer = PCAReducer(standardize=reading != 'code').fit(x)
            else:
                kw = {**cae_kw, 'validation': 'holdout'} if v == 'cae_holdout' else cae_kw
                r = make_reducer('cae', **kw).fit(x)
                epochs[v].append(r.training_history['epochs'].tolist())  # type: ignore[attr-defined]
            fit_seconds[v].append(time.perf_counter() - t)
            for where, data in (('fit', x), ('grid', grid)):
                z, raw = _rms_per_d(r, data, scale)
                rows[v][f'{where}_z'].append(z)
                rows[v][f'{where}_raw'].append(raw)
    results: dict[str, dict[str, Any]] = {v: {k: _stats(r) for k, r in rows[v].items()}
                                          for v in variants}
    for v in variants:
        results[v]['fit_seconds_mean'] = float(np.mean(fit_seconds[v]))
        if v in epochs:
            results[v]['epochs_per_autoencoder'] = epochs[v]
    cae1 = np.asarray(results['cae']['fit_z']['per_set'])[:, 0]
    pca1 = np.asarray(results['pca']['fit_z']['per_set'])[:, 0]
    # The thesis plots one curve per reducer: the claim is read on the mean over sets, with
    # the per-set count and a paired t-test beside it.
    claim = {
        'text': THESIS['claim'],
        'cae_d1_mean': float(cae1.mean()), 'pca_d1_mean': float(pca1.mean()),
        'sets_where_cae_lower': int(np.sum(cae1 < pca1)), 'sets': len(cae1),
        'relative_reduction': float(1.0 - cae1.mean() / pca1.mean()),
        'paired_t_p': _paired_p(cae1, pca1),
        'holds': bool(cae1.mean() < pca1.mean()),
    }
    summary = {
        'experiment': 'fig4.17', 'figure': 'Fig 4.17', 'reading': reading,
        'title': 'MC3D: reconstruction RMS per dimension, PCA vs CAE (good demonstrations)'
                 + (' [code reading]' if reading == 'code' else ''),
        'domain': domain, 'quality': quality, 'n_states': n_states, 'demo_sets': demo_sets,
        'demo_seeds': seeds, 'seed': seed, 'quick': quick,
        'cae_settings': {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                         for k, v in reducer_kwargs('cae', seeds[0], spec, False,
                                                    reading=reading).items()
                         if k not in ('seed',)},
        'q_config': to_flat_dict(q_cfg),
        'units': {'z': 'RMS of (x - reconstruction) / std of x in the demonstration set',
                  'raw': "RMS of x - reconstruction in the state's own units"},
        'results': results, 'claim': claim, 'thesis': THESIS,
        'seconds': time.perf_counter() - t0,
    }
    text = json.dumps(summary, indent=2, allow_nan=False)
    with atomic_open(out / 'summary.json', 'wb', overwrite=True) as fh:
        fh.write(text.encode())
    with atomic_open(out / 'table.md', 'wb', overwrite=True) as fh:
        fh.write(reconstruction_markdown(summary).encode())
    plot_reconstruction(summary, out / 'plot.png')
    return summary


_LABELS = {'pca': 'PCA', 'cae': 'CAE (grid validation, thesis)',
           'cae_holdout': 'CAE (held-out validation)'}
_CODE_LABELS = {'pca': 'PCA (not standardised)', 'cae': "CAE (the author's network)"}


def _label(variant: str, summary: dict[str, Any]) -> str:
    if summary.get('reading') == 'code':
        return _CODE_LABELS[variant]
    return _LABELS[variant]


def reconstruction_markdown(summary: dict[str, Any]) -> str:
    res = summary['results']
    variants = [v for v in VARIANTS if v in res]
    n = len(res['pca']['fit_z']['mean'])
    head = (f'### {summary["figure"]}: {summary["title"]}\n\n'
            f'{summary["demo_sets"]} demonstration sets of {summary["n_states"]} states '
            f'("{summary["quality"]}"), seed {summary["seed"]}'
            f'{" (quick mode)" if summary["quick"] else ""}. Reconstruction RMS from d codes, '
            'mean ± sd over sets, in standardised units (error / std of each variable in '
            'the demonstrations).\n\n')
    lines = []
    for where, title in (('fit', 'on the demonstrations'), ('grid', 'on the 4^4 grid over '
                                                            'the state box')):
        lines.append(f'RMS {title}:\n')
        lines.append('| d | ' + ' | '.join(_label(v, summary) for v in variants) + ' |')
        lines.append('|---' * (len(variants) + 1) + '|')
        for d in range(n):
            cells = [f'{res[v][f"{where}_z"]["mean"][d]:.3f} ± {res[v][f"{where}_z"]["sd"][d]:.3f}'
                     for v in variants]
            lines.append(f'| {d + 1} | ' + ' | '.join(cells) + ' |')
        lines.append('')
    c = summary['claim']
    p = c.get('paired_t_p')
    lines.append(f'Thesis: {c["text"]}. Here at d = 1 (mean over sets): CAE '
                 f'{c["cae_d1_mean"]:.3f} vs PCA {c["pca_d1_mean"]:.3f} '
                 f'({100 * c["relative_reduction"]:.0f}% lower; lower in '
                 f'{c["sets_where_cae_lower"]} of {c["sets"]} sets'
                 f'{"" if p is None else f", paired t-test p = {p:.2g}"}): '
                 f'{"holds" if c["holds"] else "does not hold"}.')
    fits = ', '.join(f'{_label(v, summary)} {res[v]["fit_seconds_mean"]:.1f} s' for v in variants)
    lines.append(f'\nMean fit time per set: {fits}.')
    return head + '\n'.join(lines) + '\n'


def plot_reconstruction(summary: dict[str, Any], path: Path) -> Path:
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    res = summary['results']
    fig, axes = pyplot().subplots(1, 2, figsize=(11, 4.2), dpi=110)
    n = len(res['pca']['fit_z']['mean'])
    d = np.arange(1, n + 1)
    for ax, where, title in ((axes[0], 'fit', 'on the demonstrations'),
                             (axes[1], 'grid', 'on the 4^4 grid over the state box')):
        for j, v in enumerate(v for v in VARIANTS if v in res):
            m = np.asarray(res[v][f'{where}_z']['mean'])
            s = np.asarray(res[v][f'{where}_z']['sd'])
            ax.errorbar(d + (j - 1) * 0.06, m, yerr=s, marker='o', capsize=3,
                        label=_label(v, summary),
                        ls='-' if v != 'cae_holdout' else '--')
        ax.set_xticks(d)
        ax.set_xlabel('dimension d (codes used)')
        ax.set_ylabel('reconstruction RMS (standardised units)')
        ax.set_title(f'Reconstruction RMS {title}', fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f'{summary["figure"]}: {summary["title"]}'
                 + (' [quick]' if summary['quick'] else ''), fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def run(*, out: Path, seed: int = 0, demo_sets: int | None = None,
        demo_states: int | None = None, quick: bool = False, reading: str = 'text') -> int:
    """Fig 4.17 with fig4.16's demonstrations and Q settings (in ``reading``); prints the
    table. Exit status.

    Defaults: 5 demonstration sets (2 with ``quick``) of fig4.16's 10,000 states.
    """
    from idrrl_learner.experiments.registry import EXPERIMENTS, for_reading

    exp = for_reading(EXPERIMENTS['fig4.16'], reading)
    cond = next(c for c in exp.conditions if c.reducer == 'cae')
    sets = demo_sets if demo_sets is not None else (2 if quick else 5)
    n_states = demo_states if demo_states is not None else cond.n_demo_states
    if sets < 1 or n_states < 20:
        print(f'fig4.17: error: demonstration sets must be >= 1 and states >= 20 (got {sets}, '
              f'{n_states})', file=sys.stderr)
        return 2
    try:
        summary = reconstruction_rms(
            out=out, q_cfg=exp.q, domain=exp.domain, quality=cond.demos, n_states=n_states,
            seed=seed, demo_sets=sets, quick=quick, reading=reading,
            variants=('pca', 'cae') if reading == 'code' else VARIANTS)
    except IdrrlError as err:
        print(f'fig4.17: error: {err}', file=sys.stderr)
        return 1
    print(reconstruction_markdown(summary))
    for name in ('summary.json', 'table.md', 'plot.png'):
        print(f'{name.split(".")[0] + ":":9s}{out / name}')
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m idrrl_learner.experiments.reconstruction``: run Fig 4.17."""
    p = argparse.ArgumentParser(prog='fig4.17', description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true',
                   help='2 demonstration sets instead of 5 (same states and CAE budget)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--demo-sets', type=int, default=None, help='default: 5 (2 with --quick)')
    p.add_argument('--demo-states', type=int, default=None,
                   help='states per demonstration set (default: 10000)')
    p.add_argument('--reading', choices=('text', 'code'), default='text',
                   help="the thesis's text (default) or its author's code (fig4.16's readings)")
    p.add_argument('--out', type=Path, default=None,
                   help='default: results/fig4.17 (results/fig4.17-code with --reading code)')
    args = p.parse_args(argv)
    out = args.out if args.out is not None else Path('results') / (
        'fig4.17-code' if args.reading == 'code' else 'fig4.17')
    return run(out=out, seed=args.seed, demo_sets=args.demo_sets,
               demo_states=args.demo_states, quick=args.quick, reading=args.reading)


if __name__ == '__main__':
    sys.exit(main())
