"""Experiment plots: learning curves with standard-error bands, saved atomically.

Every figure is written as PNG (150 dpi) and beside it as PDF and SVG (vector; 300 dpi for
anything rasterised), with the legend outside the data (below the axes), and on learning
curves the episodes at which IDRRL's levels switch marked along the top (the median over runs
of each level's first episode).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from idrrl_learner.experiments import stats
from idrrl_learner.experiments.registry import Experiment
from idrrl_learner.runner import TrainingLog


def pyplot():
    """matplotlib's pyplot on the Agg backend (imported lazily: only plots need it)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


PNG_DPI = 150
VECTOR_DPI = 300
VECTOR_FORMATS = ('pdf', 'svg')


def save_figure(fig, path: Path, *, vectors: bool = True) -> Path:
    """Write ``fig`` to ``path`` (PNG) and, with ``vectors``, to the same name as PDF and SVG,
    each through a temporary file, so that a reader never sees half a figure."""
    targets = [(path, PNG_DPI)]
    if vectors:
        targets += [(path.with_suffix(f'.{ext}'), VECTOR_DPI) for ext in VECTOR_FORMATS]
    for target, dpi in targets:
        tmp = target.with_name(f'{target.name}.tmp{target.suffix}')
        fig.savefig(tmp, dpi=dpi, bbox_inches='tight')
        tmp.replace(target)
    pyplot().close(fig)
    return path


def legend_below(ax, n_entries: int) -> None:
    """The legend under the axes, outside the data (save_figure keeps it in the frame)."""
    ax.legend(fontsize=8, loc='upper center', bbox_to_anchor=(0.5, -0.14),
              ncol=2 if n_entries > 2 else n_entries, frameon=False)


def switch_episodes(dims: np.ndarray) -> list[tuple[int, float]]:
    """(level dimension, median over runs of the first episode learned in it) for each level
    after the first that at least half of the runs reached; episodes count from 1."""
    out: list[tuple[int, float]] = []
    levels = np.unique(dims)
    for d in levels[1:]:
        reached = dims >= d
        firsts = [int(np.argmax(row)) + 1 for row in reached if row.any()]
        if len(firsts) * 2 >= dims.shape[0]:
            out.append((int(d), float(np.median(firsts))))
    return out


def mark_switches(ax, dims: np.ndarray, color: str, row: int = 0) -> int:
    """Ticks at the top of ``ax`` where a condition's level switches (switch_episodes), the
    dimension written above every few; returns how many were marked."""
    marks = switch_episodes(dims)
    if not marks:
        return 0
    trans = ax.get_xaxis_transform()
    y = 1.0 - 0.035 * row
    xs = [x for _, x in marks]
    ax.plot(xs, [y] * len(xs), transform=trans, ls='none', marker='v', ms=4, color=color,
            clip_on=False)
    step = max(1, len(marks) // 6)
    for k, (d, x) in enumerate(marks):
        if k % step == 0 or k == len(marks) - 1:
            ax.text(x, y + 0.01, f'd={d}', transform=trans, fontsize=6, color=color,
                    ha='center', va='bottom', clip_on=False)
    return len(marks)


def mean_band(ax, runs: np.ndarray, window: int, label: str):
    """Plot the mean over runs of each run's moving average, with its SEM as a band.

    Each run is smoothed first, then mean and SEM are taken over runs: the band is the
    standard error of the moving average, not an average of per-episode standard errors.
    Returns the line, so callers can draw more in its colour.
    """
    per_run = np.stack([stats.smooth(row, window) for row in runs])
    m, s = stats.mean_sem(per_run)
    x = np.arange(1, per_run.shape[1] + 1)
    (line,) = ax.plot(x, m, label=label, lw=1.6)
    ax.fill_between(x, m - s, m + s, color=line.get_color(), alpha=0.25, lw=0)
    return line


def plot_experiment(exp: Experiment, logs: dict[str, TrainingLog], path: Path, *,
                    quick: bool = False) -> Path:
    """Mean return per episode with a standard-error band, one curve per condition."""
    episodes = next(iter(logs.values())).returns.shape[1]
    window = max(1, episodes // 50)
    fig, ax = pyplot().subplots(figsize=(7.5, 4.5))
    row = 0
    for label, log in logs.items():
        line = mean_band(ax, log.returns, window, f'{label} (n={log.returns.shape[0]})')
        row += bool(mark_switches(ax, log.dims, line.get_color(), row))
    ax.set_xlabel('episode' + ('; ▼ level switches (median over runs)' if row else ''))
    ax.set_ylabel(f'return (mean ± SEM, {window}-episode moving average)')
    ax.set_title(f'{exp.figure}: {exp.title}' + (' [quick]' if quick else ''), fontsize=9,
                 pad=14 if row else 6)
    ax.grid(alpha=0.3)
    legend_below(ax, len(logs))
    return save_figure(fig, path)


def plot_balance(exp: Experiment, logs: dict[str, TrainingLog], path: Path, dt_s: float, *,
                 quick: bool = False) -> Path:
    """Fig 4.11 style: balance time (s) per episode, mean ± SEM over runs, and the run max."""
    episodes = next(iter(logs.values())).lengths.shape[1]
    window = max(1, episodes // 50)
    fig, ax = pyplot().subplots(figsize=(7.5, 4.5))
    x = np.arange(1, episodes + 1)
    for label, log in logs.items():
        secs = log.lengths * dt_s
        line = mean_band(ax, secs, window, f'{label} mean (n={secs.shape[0]})')
        ax.plot(x, np.maximum.accumulate(secs.max(axis=0)), ls='--', lw=1.0,
                color=line.get_color(), label=f'{label}: longest so far, any run')
    ax.axhline(exp.max_episode_steps * dt_s, color='k', lw=0.8, ls=':')
    ax.set_xlabel('episode')
    ax.set_ylabel(f'balance time, s ({window}-episode moving average)')
    ax.set_title(f'{exp.figure}: {exp.title}' + (' [quick]' if quick else ''), fontsize=9)
    ax.grid(alpha=0.3)
    legend_below(ax, 2 * len(logs))
    return save_figure(fig, path)


def plot_greedy(exp: Experiment, logs: dict[str, TrainingLog], path: Path, dt_s: float, *,
                quick: bool = False) -> Path | None:
    """The greedy evaluations: balance time from the fixed start set after each block of
    episodes, mean over starts, mean ± SEM over runs, and the worst start's mean; None if the
    runs had no evaluations."""
    evaluated = {k: v for k, v in logs.items() if v.greedy is not None}
    if not evaluated:
        return None
    fig, ax = pyplot().subplots(figsize=(7.5, 4.5))
    for label, log in evaluated.items():
        assert log.greedy is not None and log.greedy_after is not None
        secs = log.greedy * dt_s                      # (runs, evaluations, starts)
        per_run = secs.mean(axis=2)
        mean = per_run.mean(axis=0)
        sem = per_run.std(axis=0, ddof=1) / np.sqrt(per_run.shape[0]) \
            if per_run.shape[0] > 1 else np.zeros_like(mean)
        x = log.greedy_after
        line, = ax.plot(x, mean, marker='o', ms=3, label=f'{label}: mean of starts '
                        f'(n={per_run.shape[0]})')
        ax.fill_between(x, mean - sem, mean + sem, color=line.get_color(), alpha=0.2)
        ax.plot(x, secs.min(axis=2).mean(axis=0), ls='--', lw=1.0, color=line.get_color(),
                label=f'{label}: worst start')
    ax.axhline(60.0, color='k', lw=0.8, ls=':')
    ax.set_xlabel('episodes of training')
    ax.set_ylabel('greedy balance time, s')
    ax.set_title(f'{exp.figure}: the greedy policy from the fixed starts'
                 + (' [quick]' if quick else '') + f'\n{exp.title}', fontsize=8)
    ax.grid(alpha=0.3)
    legend_below(ax, 2 * len(evaluated))
    return save_figure(fig, path)
