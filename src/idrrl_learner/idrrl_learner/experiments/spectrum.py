"""Table 4.1 / Fig 4.12-4.13: the PCA spectrum of the ball-balancing demonstrations.

The thesis fits PCA on "learned trajectories from Q-Learning" (Sec 4.2.1.3) and reports that the
first 4 principal components explain ~98% of the variance (PC1 41%, PC2 30%, PC3 and PC4 ~10%
each), with the eigenvectors in Table 4.1. It does not say whether the variables were
standardised, and the spectrum depends on it (the 12 variables are in rad, rad/s, m and m/s),
so both are reported: ``standardised`` (PCA of the correlation matrix, the reducer default that
the fig4.11 IDRRL runs use) and ``raw`` (PCA of the covariance matrix in the state's own units).

Table 4.1 lists 8 variables only, theta and theta-dot of joints 4 and 5 and the ball's y, x,
y-dot and x-dot, although the domain has 12; the spectrum of that 8-variable subset is reported
as well (``subset8_*``), in the thesis's column order.

The demonstration sets are those of
:func:`~idrrl_learner.experiments.demos.make_demonstration_sets` with the same seeds and cache as
an experiment run with the same ``--seed`` and ``--demo-sets``, so a fig4.11 run and this table
share (and describe) the same demonstrations.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_learner.atomic import atomic_open
from idrrl_learner.config import QLearningConfig, to_flat_dict
from idrrl_learner.experiments.demos import make_demonstration_sets
from idrrl_learner.experiments.execute import RunSettings, demo_seeds
from idrrl_learner.reducers import PCAReducer

THESIS = {
    'source': 'Curran 2017, Sec 4.2.1.3, Fig 4.12-4.13 and Table 4.1',
    'explained_variance_ratio': {'PC1': 0.41, 'PC2': 0.30, 'PC3': 0.10, 'PC4': 0.10},
    'first_4_cumulative': 0.98,
    # Table 4.1, rows 1-4 (columns SUBSET8_NAMES); signs of eigenvectors are arbitrary.
    'table4.1_rows_1_to_4': [
        [-0.1858, 0.4815, 0.1892, 0.3144, -0.3664, 0.3950, -0.3365, 0.4422],
        [0.5299, 0.2157, 0.2246, -0.0082, 0.4164, 0.3415, 0.4871, 0.3082],
        [0.3633, -0.0579, 0.6145, 0.4826, -0.2277, -0.3312, -0.0263, -0.3032],
        [0.0154, 0.3010, -0.5899, 0.6667, 0.1567, -0.2222, 0.1963, -0.0652],
    ],
    'note': 'PC3 and PC4 are "around 10%" each; the thesis does not say whether it '
            'standardised; Table 4.1 shows 8 variables (joints 4-5 and the ball), not 12',
}

# Table 4.1's columns: theta(4), theta(5), theta-dot(4), theta-dot(5), y, x, y-dot, x-dot, as
# indices into the arm's 12-dim state (see arm_sim.env: 2, 3 = joint_4_r, joint_5_b angles;
# 6, 7 = their velocities; 8..11 = ball x, y, vx, vy).
SUBSET8 = (2, 3, 6, 7, 9, 8, 11, 10)
SUBSET8_NAMES = ('theta(4)', 'theta(5)', 'theta_dot(4)', 'theta_dot(5)', 'y', 'x', 'y_dot',
                 'x_dot')


def _fit(states: np.ndarray, standardize: bool) -> PCAReducer:
    red = PCAReducer(standardize=standardize)
    red.fit(states)
    return red


def _spectrum_stats(ratios: np.ndarray) -> dict[str, Any]:
    """Mean and standard deviation over demonstration sets of the ratios and their cumsum."""
    cum = np.cumsum(ratios, axis=1)
    return {
        'ratio_mean': ratios.mean(axis=0).tolist(),
        'ratio_sd': ratios.std(axis=0, ddof=1).tolist() if len(ratios) > 1
        else [0.0] * ratios.shape[1],
        'cumulative_mean': cum.mean(axis=0).tolist(),
        'per_set_ratio': ratios.tolist(),
    }


def pca_spectrum(*, out: Path, q_cfg: QLearningConfig, domain: str = 'arm',
                 quality: str = 'learned', n_states: int = 10000, seed: int = 0,
                 demo_sets: int = 5, quick: bool = False,
                 cache_dir: Path | None = None) -> dict[str, Any]:
    """Fit PCA on each demonstration set and write summary.json, table.md and plot.png."""
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    settings = RunSettings(runs=demo_sets, episodes=1, seed=seed, out=out, quick=quick,
                           demo_sets=demo_sets)
    seeds = demo_seeds(settings, demo_sets)
    cache = cache_dir if cache_dir is not None else out.parent / '_demos'
    sets = make_demonstration_sets(domain, quality, n_states, seeds, q_cfg=q_cfg,
                                   cache_dir=cache)
    names = [str(n) for n in _state_names(domain, sets[0].states.shape[1])]
    variants: dict[str, dict[str, Any]] = {}
    first: dict[str, PCAReducer] = {}
    for key, standardize, cols in (('standardised', True, None), ('raw', False, None),
                                   ('subset8_standardised', True, SUBSET8),
                                   ('subset8_raw', False, SUBSET8)):
        if cols is not None and (domain != 'arm' or sets[0].states.shape[1] != 12):
            continue
        fits = [_fit(d.states if cols is None else d.states[:, cols], standardize) for d in sets]
        first[key] = fits[0]
        ratios = np.stack([f.explained_variance_ratio for f in fits])
        variants[key] = {
            'standardize': standardize,
            'variables': names if cols is None else list(SUBSET8_NAMES),
            **_spectrum_stats(ratios),
            # Eigenvectors (rows) of the first set's fit, in the space PCA was fitted in.
            'components_set0': fits[0].components.tolist(),
        }
    summary = {
        'experiment': 'table4.1', 'figure': 'Table 4.1, Fig 4.12-4.13',
        'title': 'Ball balancing: PCA spectrum of the learned Q-learning demonstrations',
        'domain': domain, 'quality': quality, 'n_states': n_states, 'demo_sets': demo_sets,
        'demo_seeds': seeds, 'seed': seed, 'quick': quick,
        'demo_episodes_per_set': [int(len(d.episode_length)) for d in sets],
        'demo_mean_episode_length': [float(np.mean(d.episode_length)) for d in sets],
        'q_config': to_flat_dict(q_cfg),
        'variants': variants,
        'thesis': THESIS,
        'seconds': time.perf_counter() - t0,
    }
    text = json.dumps(summary, indent=2, allow_nan=False)
    with atomic_open(out / 'summary.json', 'wb', overwrite=True) as fh:
        fh.write(text.encode())
    with atomic_open(out / 'table.md', 'wb', overwrite=True) as fh:
        fh.write(spectrum_markdown(summary).encode())
    plot_spectrum(summary, out / 'plot.png')
    return summary


def _state_names(domain: str, n: int) -> list[str]:
    if domain == 'arm':
        from arm_sim.physics import STATE_NAMES
        return list(STATE_NAMES)
    return [f'x{i}' for i in range(n)]


def spectrum_markdown(summary: dict[str, Any]) -> str:
    v = summary['variants']
    thesis = summary['thesis']['explained_variance_ratio']
    head = (f'### {summary["figure"]}: {summary["title"]}\n\n'
            f'{summary["demo_sets"]} demonstration sets of {summary["n_states"]} states '
            f'("{summary["quality"]}": every episode of a learning Q-learner), seed '
            f'{summary["seed"]}{" (quick mode)" if summary["quick"] else ""}. Mean ± sd over '
            f'sets of the explained-variance ratio (cumulative in brackets).\n\n')
    keys = list(v)
    lines = ['| PC | thesis | ' + ' | '.join(keys) + ' |', '|---' * (len(keys) + 2) + '|']
    n = max(len(v[k]['ratio_mean']) for k in keys)
    for i in range(n):
        t = thesis.get(f'PC{i + 1}')
        cells = []
        for k in keys:
            if i < len(v[k]['ratio_mean']):
                cells.append(f'{100 * v[k]["ratio_mean"][i]:.1f} ± {100 * v[k]["ratio_sd"][i]:.1f}'
                             f'% ({100 * v[k]["cumulative_mean"][i]:.1f}%)')
            else:
                cells.append('')
        lines.append(f'| {i + 1} | {"" if t is None else f"{100 * t:.0f}%"} | '
                     + ' | '.join(cells) + ' |')
    tail = [f'\nThesis: first 4 components {100 * summary["thesis"]["first_4_cumulative"]:.0f}%; '
            + '; '.join(f'{k}: first 4 = {100 * v[k]["cumulative_mean"][3]:.1f}%' for k in keys)]
    # Loadings of the first 4 PCs (set 0, standardised, all variables), like Table 4.1's rows.
    s = v['standardised']
    tail.append('\nFirst four eigenvectors (standardised PCA, demonstration set 0):\n')
    tail.append('| PC | ' + ' | '.join(s['variables']) + ' |')
    tail.append('|---' * (len(s['variables']) + 1) + '|')
    for i, row in enumerate(s['components_set0'][:4]):
        tail.append(f'| {i + 1} | ' + ' | '.join(f'{x:.3f}' for x in row) + ' |')
    if 'subset8_standardised' in v:
        s8 = v['subset8_standardised']
        tail.append('\nTable 4.1 layout: first four eigenvectors of the 8-variable subset '
                    '(standardised, set 0), each beside the thesis row (signs are arbitrary):\n')
        tail.append('| PC | source | ' + ' | '.join(s8['variables']) + ' |')
        tail.append('|---' * (len(s8['variables']) + 2) + '|')
        for i, row in enumerate(s8['components_set0'][:4]):
            t_row = summary['thesis']['table4.1_rows_1_to_4'][i]
            tail.append(f'| {i + 1} | thesis | ' + ' | '.join(f'{x:.3f}' for x in t_row) + ' |')
            tail.append(f'| {i + 1} | ours | ' + ' | '.join(f'{x:.3f}' for x in row) + ' |')
    return head + '\n'.join(lines) + '\n' + '\n'.join(tail) + '\n'


def plot_spectrum(summary: dict[str, Any], path: Path) -> Path:
    """Fig 4.12 (per-component variance) and Fig 4.13 (first 4 eigenvectors) in one figure."""
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    v = summary['variants']
    fig, (ax1, ax2) = pyplot().subplots(1, 2, figsize=(13, 4.8), dpi=110)
    keys = [k for k in ('standardised', 'raw') if k in v]
    n = len(v['standardised']['ratio_mean'])
    x = np.arange(1, n + 1)
    width = 0.8 / (len(keys) + 1)
    thesis = summary['thesis']['explained_variance_ratio']
    t = [thesis.get(f'PC{i}', np.nan) for i in x]
    ax1.bar(x - width, np.array(t) * 100, width, color='0.6', label='thesis (PC1-4)')
    for j, k in enumerate(keys):
        m = np.array(v[k]['ratio_mean']) * 100
        s = np.array(v[k]['ratio_sd']) * 100
        bars = ax1.bar(x + j * width, m, width, yerr=s, capsize=2, label=f'ours, {k}')
        ax1.plot(x + j * width, np.array(v[k]['cumulative_mean']) * 100, marker='.',
                 color=bars.patches[0].get_facecolor(), lw=1)
    ax1.set_xticks(x)
    ax1.set_xlabel('principal component')
    ax1.set_ylabel('explained variance, % (bars; line: cumulative)')
    ax1.set_title('Fig 4.12: explained variance per component', fontsize=9)
    ax1.grid(alpha=0.3, axis='y')
    ax1.legend(fontsize=8)
    s = v['standardised']
    comps = np.array(s['components_set0'])[:4]
    names = s['variables']
    xi = np.arange(len(names))
    w = 0.2
    for i in range(comps.shape[0]):
        ax2.bar(xi + (i - 1.5) * w, comps[i] * s['per_set_ratio'][0][i], w,
                label=f'PC{i + 1} ({100 * s["per_set_ratio"][0][i]:.0f}%)')
    ax2.set_xticks(xi)
    ax2.set_xticklabels(names, rotation=60, ha='right', fontsize=7)
    ax2.set_ylabel('eigenvector entry x explained-variance ratio')
    ax2.set_title('Fig 4.13: first 4 eigenvectors weighted by their variance '
                  '(standardised, set 0)', fontsize=9)
    ax2.grid(alpha=0.3, axis='y')
    ax2.legend(fontsize=8)
    fig.suptitle(f'{summary["figure"]}: {summary["title"]}'
                 + (' [quick]' if summary['quick'] else ''), fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)
