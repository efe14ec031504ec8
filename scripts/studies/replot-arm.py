"""Redraw balance.png and greedy.png of finished arm experiments from their runs.npz.

Usage: scripts/ws-env.sh python scripts/studies/replot-arm.py NAME [NAME ...]  (results/NAME-code/)
"""

from __future__ import annotations

import sys
from pathlib import Path

from idrrl_learner.experiments.execute import _arm_dt, load_logs
from idrrl_learner.experiments.plotting import plot_balance, plot_greedy
from idrrl_learner.experiments.registry import EXPERIMENTS, for_reading

for name in sys.argv[1:]:
    exp = EXPERIMENTS[name]
    out = Path('results') / (name if exp.reading == 'text' else f'{name}-{exp.reading}')
    exp = for_reading(exp, exp.reading)
    logs = load_logs(out / 'runs.npz')
    plot_balance(exp, logs, out / 'balance.png', _arm_dt())
    plot_greedy(exp, logs, out / 'greedy.png', _arm_dt())
    print(out / 'greedy.png')
