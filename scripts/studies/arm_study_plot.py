"""Plot balance curves from ``arm_learning_study.py --json`` logs (Fig 4.11 investigation).

Investigation script, not part of the packages. Draws, per log, the mean over runs of the
balance time per episode (running mean of 25 episodes) and a dashed line for the random-action
reference. docs/figures/fig4.11-deg-study.png::

    .venv/bin/python scripts/studies/arm_study_plot.py docs/figures/fig4.11-deg-study.png \
        /tmp/e2/q_deg.json=Q-learning "/tmp/e2/id_deg_bm05.json=IDRRL, >= 100 episodes per d"
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('out', type=Path)
    p.add_argument('logs', nargs='+', help='PATH=LABEL')
    p.add_argument('--random-s', type=float, default=5.84, help='random-action reference (s)')
    p.add_argument('--window', type=int, default=25)
    p.add_argument('--title', default='Ball balancing, actions of 0.5 deg/s$^2$ '
                                      '(small study, 3 runs)')
    args = p.parse_args()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    k = args.window
    for item in args.logs:
        path, _, label = item.partition('=')
        mean = np.asarray(json.loads(Path(path).read_text())['balance_s']).mean(axis=0)
        smooth = np.convolve(mean, np.ones(k) / k, mode='valid')
        ax.plot(np.arange(k - 1, len(mean)), smooth, label=label or path)
    ax.axhline(args.random_s, color='k', ls='--', lw=1,
               label=f'uniformly random actions ({args.random_s:.2f} s)')
    ax.set_xlabel('episode')
    ax.set_ylabel(f'balance time (s), mean of runs,\nrunning mean of {k} episodes')
    ax.set_title(args.title)
    ax.set_ylim(0, 8)
    ax.legend(fontsize=8, loc='lower right')
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
