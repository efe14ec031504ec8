"""Experiment plots: learning curves with standard-error bands, saved atomically."""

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


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` through a temporary file, so a reader never sees half a PNG."""
    tmp = path.with_name(path.name + '.tmp.png')
    fig.savefig(tmp)
    pyplot().close(fig)
    tmp.replace(path)
    return path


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
    fig, ax = pyplot().subplots(figsize=(7.5, 4.5), dpi=110)
    for label, log in logs.items():
        mean_band(ax, log.returns, window, f'{label} (n={log.returns.shape[0]})')
    ax.set_xlabel('episode')
    ax.set_ylabel(f'return (mean ± SEM, {window}-episode moving average)')
    ax.set_title(f'{exp.figure}: {exp.title}' + (' [quick]' if quick else ''), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    fig.tight_layout()
    return save_figure(fig, path)


def plot_balance(exp: Experiment, logs: dict[str, TrainingLog], path: Path, dt_s: float, *,
                 quick: bool = False) -> Path:
    """Fig 4.11 style: balance time (s) per episode, mean ± SEM over runs, and the run max."""
    episodes = next(iter(logs.values())).lengths.shape[1]
    window = max(1, episodes // 50)
    fig, ax = pyplot().subplots(figsize=(7.5, 4.5), dpi=110)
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
    ax.legend(fontsize=8, loc='upper left')
    fig.tight_layout()
    return save_figure(fig, path)


def plot_greedy(exp: Experiment, logs: dict[str, TrainingLog], path: Path, dt_s: float, *,
                quick: bool = False) -> Path | None:
    """The greedy evaluations: balance time from the fixed start set after each block of
    episodes, mean over starts, mean ± SEM over runs, and the worst start's mean; None if the
    runs had no evaluations."""
    evaluated = {k: v for k, v in logs.items() if v.greedy is not None}
    if not evaluated:
        return None
    fig, ax = pyplot().subplots(figsize=(7.5, 4.5), dpi=110)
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
    ax.legend(fontsize=8, loc='upper left')
    fig.tight_layout()
    return save_figure(fig, path)
