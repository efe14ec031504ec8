"""Print each saved condition's greedy balance per evaluation (runs that balance every start,
the mean over runs and starts) and the final greedy balance against the directory's first
condition (Welch's t-test over runs). Usage: show-greedy.py RESULT_DIR..."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

DT_S = 0.01  # the arm's step


def main(dirs: list[str]) -> None:
    from scipy import stats

    for d in dirs:
        first = None
        for f in sorted(Path(d, 'conditions').glob('*.npz')):
            z = np.load(f, allow_pickle=False)
            if 'log.greedy' not in z:
                continue
            g = z['log.greedy'] * DT_S           # (runs, evaluations, starts)
            limit = g.max()
            after = z['log.greedy_after']
            full = (g >= min(limit, 60.0)).all(axis=2).sum(axis=0)
            print(f'{f.name}: after {after.tolist()}')
            print('  runs balancing every start:', full.tolist(), f'of {g.shape[0]}')
            print('  mean greedy (s):', np.round(g.mean(axis=(0, 2)), 1).tolist())
            final = g[:, -1, :].mean(axis=1)          # per run, over the starts
            if first is None:
                first = final
            elif np.ptp(np.concatenate([final, first])) > 0:
                p = stats.ttest_ind(final, first, equal_var=False).pvalue
                print(f'  final greedy vs the first condition: Welch p = {p:.2g}')
            lengths = z['log.lengths'] * DT_S
            print(f'  epsilon on, mean episode: {lengths.mean():.2f} s, last 10%: '
                  f'{lengths[:, -max(1, lengths.shape[1] // 10):].mean():.2f} s')


if __name__ == '__main__':
    main(sys.argv[1:])
