"""Fig 4.2: which Mario state features the principal components of demonstrations weigh.

Thesis Sec 4.1.1.1 computes "all the principal components of the Mario domain" from "a variety
of Mario demonstrations" (how they were played is not said) and plots "the emphasis of each
feature relative to the principal component" (Fig 4.2). Its claims: *jump*, *ground* and
*current direction* are heavily represented in the first few components; the features of
enemies in close proximity lie entirely in the last few; a 3-4 dimensional projection
represents *jump*, *ground*, *current direction*, *shoot*, *closest enemy Y* and *obstacles*.

Here: demonstration states from the NES emulator (:mod:`idrrl_learner.domains.mario`), played by
the scripted demonstrator of :mod:`~idrrl_learner.domains.mario.learner` (or a uniformly random
policy, ``--demonstrator random``) on ``workers`` emulators at once (one thread per
:class:`~idrrl_learner.domains.mario.env.MarioEnv`, each blocked on its worker's pipe, so the
emulators step in parallel); one PCA (``make_reducer('pca')``) fitted on all of them. The thesis
does not say whether it standardised; the default here is standardised (PCA of the correlation
matrix: the features' ranges differ from 0-1 to 0-255, and the DRRL learner of Sec 4.1.1.1 in
this project fits the same reducer), and the covariance PCA of the raw features is reported
beside it (``raw``).

What is reported (``summary.json``, ``table.md``, ``fig4.2.png``):

* per component the explained-variance ratio and its loadings (the unit eigenvector, one entry
  per feature, in the standardised space), and the features ranked by |loading|;
* per feature its *home* component (the one weighing it most, ``argmax_k |W[k, f]|``) and the
  share of its variance that the first d components keep (``sum_{k<=d} lambda_k W[k, f]^2``
  over the same sum for all k);
* the thesis's three claims, each evaluated by a rule fixed in :data:`CLAIMS` before any run;
* the same fit on each worker's states alone (independent halves of the data at 2 workers):
  how stable the components and rankings are.

Run: ``scripts/ws-env.sh python -m idrrl_learner.experiments.mario_pca [--states N] [--seed S]
[--out results/fig4.2]``; needs ``.venv-mario`` (``make mario-setup``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from idrrl_common.validation import check_int, doc
from idrrl_learner.atomic import atomic_open
from idrrl_learner.demonstrations import Demonstrations
from idrrl_learner.domains.mario import ram as mario_ram
from idrrl_learner.domains.mario.env import DEFAULT_MODES, DEFAULT_STAGES, MarioEnv
from idrrl_learner.errors import ConfigError, IdrrlError, ReducerError
from idrrl_learner.reducers import PCAReducer, make_reducer

FEATURES = mario_ram.FEATURE_NAMES
# The thesis's words for our features (Sec 3.2's list and Sec 4.1.1.1's text).
THESIS_NAMES = {
    'can_jump': 'jump', 'on_ground': 'ground', 'can_shoot': 'shoot',
    'direction': 'current direction', 'mode': 'mode', 'enemies_close': 'enemies close',
    'enemies_mid': 'enemies mid-range', 'obstacles': 'obstacles',
    'closest_enemy_x': 'closest enemy X', 'closest_enemy_y': 'closest enemy Y',
}
DEMONSTRATORS = {'scripted': 'good', 'random': 'random'}

THESIS_CLAIMS = (
    'The jump, ground and current direction features are heavily represented in the first '
    'few principal components',
    'PCA associated features related to enemies within close proximity to Mario entirely '
    'in the last few principal components',
    'In the 3 or 4 dimensional manifold the features jump, ground, current direction, '
    'shoot, closest enemy Y and obstacles are all represented',
)
THESIS = {
    'source': 'Curran 2017, Sec 4.1.1.1 and Fig 4.2 ("The emphasis of each feature relative to '
              'the principal component")',
    'demonstrations': 'a variety of Mario demonstrations on Infinite Mario Bros. (the Mario AI '
                      'benchmark); how they were played and how many states is not said',
    'standardised': 'not said',
    'claims': list(THESIS_CLAIMS),
}

# The rules that turn each claim into a yes/no, fixed before the first run.
TOP_K = 2  # "represented in a component" = among its TOP_K features by |loading|


class Claim(NamedTuple):
    """One claim of the thesis and the rule that decides it: each of ``features`` is among the
    top :data:`TOP_K` of one of the first ``first_pcs`` components, or (``last_pcs``) of one
    of the last ``last_pcs`` and of none before them. A feature that is constant in the
    demonstrations makes its claim untestable (``holds`` None): its loadings are arbitrary."""

    key: str
    thesis: str
    rule: str
    features: tuple[str, ...]
    first_pcs: int = 0
    last_pcs: int = 0


CLAIMS = (
    Claim('jump_ground_direction_first_pcs', THESIS_CLAIMS[0],
          f'can_jump, on_ground and direction are each among the top {TOP_K} by |loading| of '
          'at least one of PC1-PC3',
          ('can_jump', 'on_ground', 'direction'), first_pcs=3),
    Claim('enemies_close_last_pcs', THESIS_CLAIMS[1],
          f'enemies_close is among the top {TOP_K} by |loading| of one of the last three '
          'components (PC8-PC10) and of none of PC1-PC7',
          ('enemies_close',), last_pcs=3),
    Claim('six_features_in_first_4', THESIS_CLAIMS[2],
          f'can_jump, on_ground, direction, can_shoot, closest_enemy_y and obstacles are each '
          f'among the top {TOP_K} by |loading| of at least one of PC1-PC4',
          ('can_jump', 'on_ground', 'direction', 'can_shoot', 'closest_enemy_y', 'obstacles'),
          first_pcs=4),
)


@dataclass(frozen=True)
class Fig42Config:
    """The settings of one Fig 4.2 run (the CLI's flags)."""

    states: int = doc('Demonstration states in all, split evenly over the workers.', low=20,
                      default=20000)
    seed: int = doc('Seed of the whole collection (the workers get seeds spawned from it).',
                    default=0)
    workers: int = doc('Emulator workers collecting at once, one demonstration stream each.',
                       low=1, high=8, default=2)
    demonstrator: str = doc("'scripted' (learner.scripted_policy: run right, jump at obstacles "
                            "and enemies ahead, fire, 10% random actions) or 'random'.",
                            default='scripted')
    max_episode_steps: int = doc('Episode cap in steps of frame_skip frames (600 = 20 game '
                                 'seconds): bounds the states of an episode stuck at a wall.',
                                 low=1, default=600)
    frame_skip: int = doc('Frames each action is held (the domain default 2: 30 decisions/s).',
                          low=1, default=2)
    stages: tuple[tuple[int, int], ...] = doc(
        'Stages drawn uniformly per episode (the 4 of world 1: closest to difficulty 0).',
        default=DEFAULT_STAGES)
    modes: tuple[int, ...] = doc('Start modes drawn uniformly per episode (small, large, fire, '
                                 'as the thesis randomised them).', default=DEFAULT_MODES)
    standardize: bool = doc('Standardise the features before PCA (the raw covariance PCA is '
                            'reported beside it either way).', default=True)

    def __post_init__(self) -> None:
        check_int('states', self.states, 20)
        check_int('seed', self.seed, 0)
        check_int('workers', self.workers, 1, 8)
        check_int('max_episode_steps', self.max_episode_steps, 1)
        check_int('frame_skip', self.frame_skip, 1)
        if self.demonstrator not in DEMONSTRATORS:
            msg = (f'demonstrator must be one of {sorted(DEMONSTRATORS)}, '
                   f'got {self.demonstrator!r}')
            raise ConfigError(msg)
        if self.states < 10 * self.workers:
            msg = (f'states must be at least 10 per worker ({10 * self.workers} for '
                   f'{self.workers} workers), got {self.states}')
            raise ConfigError(msg)


def _split(n: int, parts: int) -> list[int]:
    return [n // parts + (1 if k < n % parts else 0) for k in range(parts)]


def _collect_one(cfg: Fig42Config, n_states: int, seed: int
                 ) -> tuple[Demonstrations, dict[str, Any], float]:
    from idrrl_learner.domains.mario import learner as mario_learner

    with MarioEnv(stages=cfg.stages, modes=cfg.modes, frame_skip=cfg.frame_skip,
                  max_episode_steps=cfg.max_episode_steps) as env:
        hello = dict(env.vector.hello[0])
        t0 = time.perf_counter()
        demos = mario_learner.demonstrations(env, n_states, seed=seed,
                                             quality=DEMONSTRATORS[cfg.demonstrator])
        return demos, hello, time.perf_counter() - t0


def collect_states(cfg: Fig42Config) -> tuple[list[Demonstrations], list[int], dict[str, Any]]:
    """One demonstration set per worker, collected in parallel; deterministic in ``cfg.seed``
    (each set depends only on its own spawned seed, not on how the threads interleave)."""
    seeds = [int(s.generate_state(1)[0])
             for s in np.random.SeedSequence(cfg.seed).spawn(cfg.workers)]
    counts = _split(cfg.states, cfg.workers)
    with ThreadPoolExecutor(max_workers=cfg.workers) as pool:
        results = list(pool.map(lambda a: _collect_one(cfg, *a), zip(counts, seeds,
                                                                      strict=True)))
    sets = [r[0] for r in results]
    info = {'emulator': results[0][1], 'collect_seconds_per_worker': [r[2] for r in results]}
    return sets, seeds, info


def _ranking(row: np.ndarray) -> list[dict[str, Any]]:
    order = np.argsort(-np.abs(row), kind='stable')
    return [{'feature': FEATURES[j], 'loading': float(row[j])} for j in order]


def analyse(states: np.ndarray, *, standardize: bool) -> dict[str, Any]:
    """Fit the project's PCA on ``states`` (N, 10) and describe every component."""
    reducer = make_reducer('pca', standardize=standardize)
    if not isinstance(reducer, PCAReducer):  # the registry maps 'pca' to PCAReducer
        msg = f"make_reducer('pca') built a {type(reducer).__name__}, not a PCAReducer"
        raise ReducerError(msg)
    reducer.fit(states)
    w = reducer.components  # rows: unit eigenvectors, in the space PCA was fitted in
    ev = reducer.eigenvalues
    ratio = reducer.explained_variance_ratio
    n = w.shape[0]
    # Each feature's variance in the fitted space split over the components: lambda_k W_kf^2.
    parts = ev[:, None] * w**2
    total = parts.sum(axis=0)
    is_constant = states.std(axis=0) == 0.0  # its loadings are arbitrary, its share undefined
    constant = [FEATURES[j] for j in np.flatnonzero(is_constant)]
    share = np.cumsum(parts, axis=0) / np.where(total > 0, total, 1.0)
    home = np.argmax(np.abs(w), axis=0)
    # Not the same thing: two correlated features (can_jump, on_ground) load most on the
    # small component of their difference, while most of their variance is in an early one.
    variance_home = np.argmax(parts, axis=0)
    return {
        'standardize': standardize,
        'explained_variance_ratio': ratio.tolist(),
        'cumulative_ratio': np.cumsum(ratio).tolist(),
        'eigenvalues': ev.tolist(),
        'loadings': w.tolist(),
        'loadings_by_feature': [dict(zip(FEATURES, (float(x) for x in row), strict=True))
                                for row in w],
        'ranking': [_ranking(w[k]) for k in range(n)],
        'home_pc': {f: int(home[j]) + 1 for j, f in enumerate(FEATURES)},
        'variance_home_pc': {f: (None if is_constant[j] else int(variance_home[j]) + 1)
                             for j, f in enumerate(FEATURES)},
        # share[d - 1][f]: the part of feature f's variance the first d components keep
        'variance_share_first_d': [
            {f: (None if is_constant[j] else float(share[d, j])) for j, f in enumerate(FEATURES)}
            for d in range(n)],
        'constant_features': constant,
    }


def evaluate_claims(fit: dict[str, Any]) -> list[dict[str, Any]]:
    """Each claim of :data:`CLAIMS` on one fit: the measured facts and whether it holds."""
    n = len(fit['ranking'])
    top = [[r['feature'] for r in fit['ranking'][k][:TOP_K]] for k in range(n)]
    out = []
    for c in CLAIMS:
        measured: dict[str, str]
        if c.first_pcs:
            where = {f: [k + 1 for k in range(c.first_pcs) if f in top[k]] for f in c.features}
            holds = all(where.values())
            measured = {f: (f'top {TOP_K} of PC' + ', PC'.join(str(k) for k in ks) if ks
                            else f'in the top {TOP_K} of none of PC1-PC{c.first_pcs}')
                        for f, ks in where.items()}
        else:
            where = {f: [k + 1 for k in range(n) if f in top[k]] for f in c.features}
            holds = all(ks and min(ks) > n - c.last_pcs for ks in where.values())
            measured = {f: (f'top {TOP_K} of PC' + ', PC'.join(str(k) for k in ks) if ks
                            else f'in the top {TOP_K} of no component')
                        for f, ks in where.items()}
        constant = [f for f in c.features if f in fit['constant_features']]
        for f in constant:
            measured[f] = 'constant in the demonstrations'
        out.append({'key': c.key, 'thesis': c.thesis, 'rule': c.rule, 'measured': measured,
                    'holds': None if constant else bool(holds)})
    return out


def _halves(sets: list[Demonstrations], full: dict[str, Any], standardize: bool
            ) -> list[dict[str, Any]]:
    """The fit on each worker's states alone, against the fit on all of them."""
    w_full = np.asarray(full['loadings'])
    out = []
    for k, d in enumerate(sets):
        try:
            fit = analyse(np.asarray(d.states), standardize=standardize)
        except ReducerError as err:
            out.append({'worker': k, 'error': str(err)})
            continue
        w = np.asarray(fit['loadings'])
        out.append({
            'worker': k, 'states': len(d),
            'explained_variance_ratio': fit['explained_variance_ratio'],
            'top_features': [[r['feature'] for r in rank[:3]] for rank in fit['ranking']],
            # |cos| of each component with the same-numbered one of the full fit (sign-free)
            'abs_cos_with_full': np.abs(np.sum(w * w_full, axis=1)).tolist(),
            'home_pc': fit['home_pc'],
            'claims_hold': {c['key']: c['holds'] for c in evaluate_claims(fit)},
        })
    return out


def run_fig42(cfg: Fig42Config, out: Path) -> dict[str, Any]:
    """Collect, fit, and write summary.json, table.md and fig4.2.png (+ .pdf/.svg) to ``out``."""
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    sets, seeds, info = collect_states(cfg)
    t_collect = time.perf_counter() - t0
    states = np.concatenate([np.asarray(d.states) for d in sets])
    main_fit = analyse(states, standardize=cfg.standardize)
    raw_fit = analyse(states, standardize=False)
    lengths = np.concatenate([np.asarray(d.episode_length) for d in sets])
    returns = np.concatenate([np.asarray(d.episode_return) for d in sets])
    steps = int(lengths.sum())
    settings = dataclasses.asdict(cfg)
    settings['stages'] = [list(s) for s in cfg.stages]
    settings['modes'] = list(cfg.modes)
    summary: dict[str, Any] = {
        'experiment': 'fig4.2', 'figure': 'Fig 4.2',
        'title': 'Mario: the emphasis of each feature relative to the principal component',
        'settings': settings,
        'worker_seeds': seeds,
        'features': list(FEATURES),
        'thesis_names': THESIS_NAMES,
        'demonstrations': {
            'quality': sets[0].quality,
            'states': int(states.shape[0]),
            'states_per_worker': [len(d) for d in sets],
            'episodes': int(lengths.size),
            'episode_length_mean': float(lengths.mean()),
            'episode_length_max': int(lengths.max()),
            'episodes_at_cap': int(np.sum(lengths >= cfg.max_episode_steps)),
            'episode_return_mean': float(returns.mean()),
            'episodes_finished': int(sum(int(np.sum(d.reached_goal)) for d in sets)),
            'feature_mean': states.mean(axis=0).tolist(),
            'feature_std': states.std(axis=0).tolist(),
            'feature_distinct_values': [int(np.unique(states[:, j]).size)
                                        for j in range(states.shape[1])],
            'emulator_steps': steps,
        },
        'pca': main_fit,
        'claims': evaluate_claims(main_fit),
        'raw': {**raw_fit, 'claims': evaluate_claims(raw_fit)},
        'per_worker': _halves(sets, main_fit, cfg.standardize) if cfg.workers > 1 else [],
        'thesis': THESIS,
        'emulator': info['emulator'],
        'collect_seconds': t_collect,
        'collect_seconds_per_worker': info['collect_seconds_per_worker'],
        'steps_per_second': steps / t_collect if t_collect > 0 else None,
    }
    summary['seconds'] = time.perf_counter() - t0
    text = json.dumps(summary, indent=2, allow_nan=False)
    with atomic_open(out / 'summary.json', 'wb', overwrite=True) as fh:
        fh.write(text.encode())
    with atomic_open(out / 'table.md', 'wb', overwrite=True) as fh:
        fh.write(fig42_markdown(summary).encode())
    plot_fig42(summary, out / 'fig4.2.png')
    return summary


def _pct(x: float) -> str:
    return f'{100 * x:.1f}%'


def _verdict(holds: bool | None) -> str:
    return 'untestable' if holds is None else ('yes' if holds else 'no')


def fig42_markdown(summary: dict[str, Any]) -> str:
    s, d, fit = summary['settings'], summary['demonstrations'], summary['pca']
    n = len(fit['ranking'])
    kind = 'standardised' if fit['standardize'] else 'raw covariance'
    lines = [
        f'### {summary["figure"]}: {summary["title"]}',
        '',
        f'{d["states"]:,} states of the {s["demonstrator"]} demonstrator ({d["episodes"]} '
        f'episodes, mean length {d["episode_length_mean"]:.0f} steps, {d["episodes_at_cap"]} at '
        f'the {s["max_episode_steps"]}-step cap, {d["episodes_finished"]} finished; stages '
        + ', '.join(f'{w}-{st}' for w, st in s['stages'])
        + f', start modes {s["modes"]}), {s["workers"]} workers, seed {s["seed"]}; '
        f'PCA {kind}. Loadings are the unit eigenvectors (signs arbitrary: the largest entry '
        'is made positive).',
        '',
        '| PC | variance | cumulative | features by \\|loading\\| (top 3) |',
        '|---|---|---|---|',
    ]
    for k in range(n):
        top = ', '.join(f'{r["feature"]} {r["loading"]:+.2f}' for r in fit['ranking'][k][:3])
        lines.append(f'| {k + 1} | {_pct(fit["explained_variance_ratio"][k])} | '
                     f'{_pct(fit["cumulative_ratio"][k])} | {top} |')
    lines += ['', 'Loadings (rows: components; columns: features):', '',
              '| PC | ' + ' | '.join(FEATURES) + ' |', '|---' * (len(FEATURES) + 1) + '|']
    for k, row in enumerate(fit['loadings']):
        lines.append(f'| {k + 1} | ' + ' | '.join(f'{x:+.2f}' for x in row) + ' |')
    share4 = fit['variance_share_first_d'][min(3, n - 1)]
    lines += ['', 'Per feature: the component with its largest \\|loading\\|, the one holding '
              'most of its variance (lambda_k W_kf^2), and the share of its variance the first '
              '4 components keep:', '',
              '| feature | thesis name | largest \\|loading\\| | most variance | kept by PC1-4 |',
              '|---|---|---|---|---|']
    for f in FEATURES:
        v, vh = share4[f], fit['variance_home_pc'][f]
        lines.append(f'| {f} | {summary["thesis_names"][f]} | PC{fit["home_pc"][f]} | '
                     f'{"-" if vh is None else f"PC{vh}"} | '
                     f'{"constant" if v is None else _pct(v)} |')
    lines += ['', '| thesis claim | rule here | measured | holds |', '|---|---|---|---|']
    for c in summary['claims']:
        measured = '; '.join(f'{f}: {m}' for f, m in c['measured'].items())
        rule = c['rule'].replace('|', '\\|')  # a table cell
        lines.append(f'| {c["thesis"]} | {rule} | {measured} | {_verdict(c["holds"])} |')
    raw = summary['raw']
    lines += ['', 'Raw covariance PCA of the same states: '
              + ', '.join(f'PC{k + 1} {_pct(r)} ({raw["ranking"][k][0]["feature"]})'
                          for k, r in enumerate(raw['explained_variance_ratio'][:4]))
              + '; claims: ' + ', '.join(f'{c["key"]} {_verdict(c["holds"])}'
                                         for c in raw['claims']) + '.']
    halves = [h for h in summary['per_worker'] if 'error' not in h]
    if halves:
        lines += ['', "Each worker's states fitted alone (|cos| with the full fit's component; "
                  'top feature):', '',
                  '| PC | ' + ' | '.join(f'worker {h["worker"]} ({h["states"]:,} states)'
                                         for h in halves) + ' |',
                  '|---' * (len(halves) + 1) + '|']
        for k in range(n):
            lines.append(f'| {k + 1} | ' + ' | '.join(
                f'{h["abs_cos_with_full"][k]:.2f} ({h["top_features"][k][0]})' for h in halves)
                + ' |')
        lines.append('')
        lines.append('Claims per worker: ' + '; '.join(
            f'worker {h["worker"]}: ' + ', '.join(f'{k} {_verdict(v)}'
                                                  for k, v in h['claims_hold'].items())
            for h in halves) + '.')
    lines += ['', f'Collection {summary["collect_seconds"]:.0f} s '
              f'({summary["steps_per_second"]:.0f} emulator steps/s over all workers), '
              f'{summary["seconds"]:.0f} s in all.', '']
    return '\n'.join(lines)


def plot_fig42(summary: dict[str, Any], path: Path, *, leading: int = 4) -> Path:
    """Left: the loadings of the leading components per feature (bars); middle: |loading| of
    every component (the thesis's "emphasis"); right: the explained variance."""
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    fit = summary['pca']
    w = np.asarray(fit['loadings'])
    n, m = w.shape
    labels = [summary['thesis_names'][f] for f in FEATURES]
    plt = pyplot()
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(17, 5.2), dpi=110,
                                        gridspec_kw={'width_ratios': [1.5, 1.3, 0.8]})
    lead = min(leading, n)
    x = np.arange(m)
    width = 0.8 / lead
    for k in range(lead):
        ax1.bar(x + (k - (lead - 1) / 2) * width, w[k], width,
                label=f'PC{k + 1} ({_pct(fit["explained_variance_ratio"][k])})')
    ax1.axhline(0.0, color='0.3', lw=0.8)
    ax1.set_xticks(x, labels, rotation=40, ha='right')
    ax1.set_ylabel('loading (unit eigenvector)')
    ax1.set_title(f'Loadings of PC1-PC{lead} per feature', fontsize=9)
    ax1.grid(axis='y', alpha=0.3)
    ax1.legend(fontsize=8, frameon=False)
    im = ax2.imshow(np.abs(w), cmap='Greys', vmin=0.0, vmax=1.0, aspect='auto')
    for k in range(n):
        for j in range(m):
            ax2.text(j, k, f'{w[k, j]:+.2f}', ha='center', va='center', fontsize=6.5,
                     color='white' if abs(w[k, j]) > 0.55 else 'black')
    ax2.set_xticks(x, labels, rotation=40, ha='right')
    ax2.set_yticks(np.arange(n), [f'PC{k + 1}' for k in range(n)])
    ax2.set_title('|loading| of every component (signed values printed)', fontsize=9)
    fig.colorbar(im, ax=ax2, fraction=0.046, pad=0.02)
    pcs = np.arange(1, n + 1)
    ax3.bar(pcs, 100 * np.asarray(fit['explained_variance_ratio']), color='0.5')
    ax3.plot(pcs, 100 * np.asarray(fit['cumulative_ratio']), marker='.', color='k', lw=1)
    ax3.set_xticks(pcs)
    ax3.set_xlabel('principal component')
    ax3.set_ylabel('explained variance, % (line: cumulative)')
    ax3.set_ylim(0, 105)
    ax3.grid(alpha=0.3)
    d, s = summary['demonstrations'], summary['settings']
    kind = 'standardised' if fit['standardize'] else 'raw covariance'
    fig.suptitle(f'{summary["figure"]}: {summary["title"]} — {d["states"]:,} states of the '
                 f'{s["demonstrator"]} demonstrator on SMB (NES) '
                 + ', '.join(f'{w}-{st}' for w, st in s['stages']) + f', PCA {kind}, '
                 f'seed {s["seed"]}', fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def _parser() -> argparse.ArgumentParser:
    fields = {f.name: f for f in dataclasses.fields(Fig42Config)}
    defaults = Fig42Config()
    p = argparse.ArgumentParser(prog='fig4.2', description=__doc__.splitlines()[0])

    def add(name: str, **kw: Any) -> None:
        help_text = f'{fields[name].metadata["help"]} Default: {getattr(defaults, name)}.'
        p.add_argument(f'--{name.replace("_", "-")}', default=getattr(defaults, name),
                       help=help_text.replace('%', '%%'), **kw)

    add('states', type=int)
    add('seed', type=int)
    add('workers', type=int)
    add('demonstrator', choices=sorted(DEMONSTRATORS))
    add('max_episode_steps', type=int)
    p.add_argument('--raw', action='store_true',
                   help='the main fit on the raw features (covariance PCA) instead of '
                        'standardised ones')
    p.add_argument('--out', type=Path, default=Path('results') / 'fig4.2',
                   help='output directory (default: results/fig4.2)')
    return p


def main(argv: list[str] | None = None) -> int:
    """``python -m idrrl_learner.experiments.mario_pca``: run Fig 4.2; prints the table."""
    args = _parser().parse_args(argv)
    try:
        cfg = Fig42Config(states=args.states, seed=args.seed, workers=args.workers,
                          demonstrator=args.demonstrator,
                          max_episode_steps=args.max_episode_steps, standardize=not args.raw)
    except ConfigError as err:
        print(f'fig4.2: error: {err}', file=sys.stderr)
        return 2
    try:
        summary = run_fig42(cfg, args.out)
    except IdrrlError as err:
        print(f'fig4.2: error: {err}', file=sys.stderr)
        return 1
    print(fig42_markdown(summary))
    for name in ('summary.json', 'table.md', 'fig4.2.png'):
        print(f'{name.rsplit(".", 1)[0] + ":":13s}{args.out / name}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
