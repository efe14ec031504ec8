"""Statistics over seeded runs: means, standard errors, Welch's t-test, learning-speed metrics."""

from __future__ import annotations

import math

import numpy as np


def mean_sem(x: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error of the mean along ``axis`` (SEM 0 for a single run)."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[axis]
    mean = x.mean(axis=axis)
    if n < 2:
        return mean, np.zeros_like(mean)
    return mean, x.std(axis=axis, ddof=1) / math.sqrt(n)


def smooth(curve: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (window clipped at the start), for plots only."""
    if window <= 1:
        return np.asarray(curve, dtype=np.float64)
    c = np.cumsum(np.insert(np.asarray(curve, dtype=np.float64), 0, 0.0))
    idx = np.arange(1, len(curve) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def welch_t(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Welch's t statistic and two-sided p-value for the difference of two sample means."""
    from scipy import stats  # local: scipy is only needed for reporting

    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.size < 2 or b.size < 2 or (a.var() == 0 and b.var() == 0):
        same = bool(np.isclose(a.mean(), b.mean()))
        return (0.0, 1.0) if same else (math.copysign(math.inf, a.mean() - b.mean()), 0.0)
    res = stats.ttest_ind(a, b, equal_var=False)
    return float(res.statistic), float(res.pvalue)


def per_run_metrics(returns: np.ndarray, early_fraction: float = 0.2,
                    final_fraction: float = 0.1) -> dict[str, np.ndarray]:
    """Per-run learning metrics from returns of shape (runs, episodes).

    - ``auc``: mean return over all episodes (area under the learning curve: speed + level);
    - ``early``: mean return over the first ``early_fraction`` of episodes;
    - ``final``: mean return over the last ``final_fraction`` of episodes.
    """
    r = np.asarray(returns, dtype=np.float64)
    e = r.shape[1]
    k_early = max(1, int(round(e * early_fraction)))
    k_final = max(1, int(round(e * final_fraction)))
    return {'auc': r.mean(axis=1), 'early': r[:, :k_early].mean(axis=1),
            'final': r[:, -k_final:].mean(axis=1)}


def episodes_to_reach(returns: np.ndarray, level: float, window: int) -> np.ndarray:
    """Per run, the first episode at which the trailing mean return reaches ``level``.

    Runs that never reach it get the number of episodes (censored).
    """
    r = np.asarray(returns, dtype=np.float64)
    out = np.full(r.shape[0], r.shape[1], dtype=np.int64)
    for i, row in enumerate(r):
        hit = np.flatnonzero(smooth(row, window) >= level)
        if hit.size:
            out[i] = int(hit[0])
    return out
