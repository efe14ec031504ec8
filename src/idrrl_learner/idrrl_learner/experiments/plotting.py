"""Learning-curve plots: mean return per episode with a standard-error band."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from idrrl_learner.experiments import stats
from idrrl_learner.experiments.registry import Experiment
from idrrl_learner.runner import TrainingLog


def plot_experiment(exp: Experiment, logs: dict[str, TrainingLog], path: Path, *,
                    quick: bool = False) -> Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    episodes = next(iter(logs.values())).returns.shape[1]
    window = max(1, episodes // 50)
    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=110)
    for label, log in logs.items():
        # Smooth each run first, then take mean and SEM over runs: the band is the standard
        # error of the moving average, not an average of per-episode standard errors.
        per_run = np.stack([stats.smooth(row, window) for row in log.returns])
        m, s = stats.mean_sem(per_run)
        x = np.arange(1, episodes + 1)
        (line,) = ax.plot(x, m, label=f'{label} (n={log.returns.shape[0]})', lw=1.6)
        ax.fill_between(x, m - s, m + s, color=line.get_color(), alpha=0.25, lw=0)
    ax.set_xlabel('episode')
    ax.set_ylabel(f'return (mean ± SEM, {window}-episode moving average)')
    ax.set_title(f'{exp.figure}: {exp.title}' + (' [quick]' if quick else ''), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    fig.tight_layout()
    tmp = path.with_name(path.name + '.tmp.png')
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path
