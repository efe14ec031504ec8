"""Fig 4.18's "% better" figures, computed from an experiment's ``summary.json``.

The thesis: "IDRRL-CAE learns a 71% better policy at a faster rate than Q-Learning and a 26%
better policy than IDRRL-PCA" (Sec 4.4.3), for the 3-link swimmer whose performance is the
distance swum to the right. Read here as ``100 * (a - b) / |b|`` of the mean return over the last
10% of episodes (the final policy; ``final_mean`` in summary.json), and, beside it, of the mean
over all episodes (``auc_mean``, which also counts how fast). A baseline whose mean is 0 has no
percentage (None).

``python -m idrrl_learner.experiments.percent results/fig4.18/summary.json`` prints the table.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

# (a, b, thesis percentage) for Fig 4.18.
FIG418_PAIRS = (('IDRRL-CAE', 'Q-learning', 71.0), ('IDRRL-CAE', 'IDRRL-PCA', 26.0))


def percent_better(a: float, b: float) -> float | None:
    """How much better ``a`` is than ``b``, in percent of ``|b|`` (None when b is 0)."""
    if b == 0.0:
        return None
    return 100.0 * (a - b) / abs(b)


def comparisons(summary: dict[str, Any],
                pairs: tuple[tuple[str, str, float], ...] = FIG418_PAIRS) -> list[dict[str, Any]]:
    """Per pair: both means and percentages (final and all-episode) beside the thesis's."""
    conds = summary['conditions']
    out = []
    for a, b, thesis in pairs:
        if a not in conds or b not in conds:
            msg = f'summary of {summary.get("experiment")!r} has no condition {a!r} or {b!r}'
            raise KeyError(msg)
        ca, cb = conds[a], conds[b]
        out.append({
            'a': a, 'b': b, 'thesis_percent': thesis,
            'final_a': ca['final_mean'], 'final_b': cb['final_mean'],
            'final_percent': percent_better(ca['final_mean'], cb['final_mean']),
            'auc_a': ca['auc_mean'], 'auc_b': cb['auc_mean'],
            'auc_percent': percent_better(ca['auc_mean'], cb['auc_mean']),
        })
    return out


def _fmt(p: float | None) -> str:
    return 'n/a' if p is None else f'{p:+.0f}%'


def comparisons_markdown(rows: list[dict[str, Any]]) -> str:
    lines = ['| comparison | thesis | ours, final (last 10%) | ours, all episodes |',
             '|---|---|---|---|']
    for r in rows:
        lines.append(
            f'| {r["a"]} vs {r["b"]} | +{r["thesis_percent"]:.0f}% | '
            f'{_fmt(r["final_percent"])} ({r["final_a"]:.2f} vs {r["final_b"]:.2f}) | '
            f'{_fmt(r["auc_percent"])} ({r["auc_a"]:.2f} vs {r["auc_b"]:.2f}) |')
    return '\n'.join(lines) + '\n'


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print('usage: python -m idrrl_learner.experiments.percent SUMMARY_JSON', file=sys.stderr)
        return 2
    summary = json.loads(Path(args[0]).read_text())
    print(comparisons_markdown(comparisons(summary)), end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
