"""Compiled loops for the weight tables' hot path: Q lookup, the Q-learning step, selection.

With B = 10 learners and 32 tilings a step of the code's arm (Fig 4.11) spends most of its
time in the overhead of a dozen small numpy calls per level (fancy indexing, ``np.add.at``,
broadcast comparisons), not in arithmetic (profiled: ~1.3 ms per batched step, of which the
learner's share is ~0.8 ms). Each function here does one of those operations in one pass,
with the same floating-point operations in the same order as the numpy expression it
replaces, so the results are bit for bit the same (tested against the numpy path):

* :func:`gather_q`: ``flat[tiles + base[:, None]].sum(axis=1, dtype=float64)``; numpy reduces
  the tiling axis (not the contiguous one) element by element in tiling order;
* :func:`q_step`: one Q-learning step of a single-level agent (target, update, the values
  after it), as :meth:`idrrl_learner.agents.ReuseAgent.update` computes it;
* :func:`select`: epsilon-greedy selection with ties broken by the same random numbers;
* :func:`trace_step`: one step of Watkins Q(lambda) over sparse per-learner traces (no numpy
  expression to match: without numba the same loops run as Python);
* :func:`touch`: marking the rows a learner looked up (an author's-code table with random
  initial values, ``init_high``): numpy's fancy assignment cost half of the tile lookup.

IDRRL's multi-level update keeps numpy: separate compiled scatter-add and tile-overlap loops
for it were measured on MC4D's code reading (10 learners at d = 2) and gave no speed-up
beyond run-to-run noise, so they were removed.

numba is optional (as for the hashed tile rows, tilecoding._hashed_kernel): without it, or for
inputs these loops are not written for, the callers keep the numpy expressions.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np


def _gather_q_loops(flat: np.ndarray, tiles: np.ndarray, base: np.ndarray,
                    out: np.ndarray) -> None:
    n, t_count = tiles.shape
    n_actions = flat.shape[1]
    for i in range(n):
        b = base[i]
        for a in range(n_actions):
            out[i, a] = 0.0
        for t in range(t_count):
            r = tiles[i, t] + b
            for a in range(n_actions):
                out[i, a] += np.float64(flat[r, a])


OPERATOR_CODES = {'bellman': 0, 'consistent': 1, 'al': 2, 'pal': 3}


def _q_step_loops(q_s: np.ndarray, q_next: np.ndarray, actions: np.ndarray,
                  rewards: np.ndarray, no_future: np.ndarray, active: np.ndarray,
                  gamma: float, op: int, kappa: float, step_size: float,
                  tiles_s: np.ndarray, tiles_n: np.ndarray, flat1d: np.ndarray,
                  row_base: np.ndarray, hashed: bool, vals: np.ndarray,
                  delta_out: np.ndarray, q_next_after: np.ndarray,
                  unchanged: np.ndarray) -> None:
    """ReuseAgent.update for one level that every learner learns in (Q-learning): the TD
    error of the operator, the weight update and the values after it, per learner."""
    n, n_actions = q_s.shape
    t_count = tiles_s.shape[1]
    for i in range(n):
        a = actions[i]
        v_next = q_next[i, 0]
        v_s = q_s[i, 0]
        for k in range(1, n_actions):
            v_next = max(v_next, q_next[i, k])
            v_s = max(v_s, q_s[i, k])
        best_next = v_next
        if op == 1:
            same = True
            for t in range(t_count):
                if tiles_s[i, t] != tiles_n[i, t]:
                    same = False
                    break
            if same:
                v_next = q_next[i, a]
        future = 0.0 if no_future[i] else v_next
        target = rewards[i] + gamma * future
        if op == 2 or op == 3:
            al = target - kappa * (v_s - q_s[i, a])
            if op == 3:
                gap_next = 0.0 if no_future[i] else best_next - q_next[i, a]
                al = max(al, target - kappa * gap_next)
            target = al
        delta = target - q_s[i, a]
        if not active[i]:
            delta = 0.0
        delta_out[i] = delta
        for k in range(n_actions):
            q_next_after[i, k] = q_next[i, k]
        # argmax of q_s (first maximum), before and after the update of q_s[i, a]
        arg_before = 0
        for k in range(1, n_actions):
            if q_s[i, k] > q_s[i, arg_before]:
                arg_before = k
        if delta == 0.0:
            unchanged[i] = True
            continue
        step = step_size * delta
        vals[i] = step
        v = vals[i]
        off = row_base[i]
        for t in range(t_count):
            j = (tiles_s[i, t] + off) * n_actions + a
            flat1d[j] = flat1d[j] + v
        ov_self = 0
        ov_next = 0
        if hashed:
            for t in range(t_count):
                x = tiles_s[i, t]
                for u in range(t_count):
                    if x == tiles_s[i, u]:
                        ov_self += 1
                    if x == tiles_n[i, u]:
                        ov_next += 1
        else:
            ov_self = t_count
            for t in range(t_count):
                if tiles_s[i, t] == tiles_n[i, t]:
                    ov_next += 1
        q_next_after[i, a] = q_next[i, a] + step * ov_next
        after_a = q_s[i, a] + step * ov_self
        arg_after = 0
        first = after_a if a == 0 else q_s[i, 0]
        best = first
        for k in range(1, n_actions):
            x = after_a if k == a else q_s[i, k]
            if x > best:
                best = x
                arg_after = k
        unchanged[i] = arg_before == arg_after


def _select_loops(q: np.ndarray, ties: np.ndarray, explore: np.ndarray,
                  random_a: np.ndarray, eps: float, out: np.ndarray) -> None:
    """ReuseAgent.select given its random numbers: the greedy action is the first maximum
    of ``ties * (q == max q)``; with ``explore[i] < eps`` it is ``random_a[i]`` instead."""
    n, n_actions = q.shape
    for i in range(n):
        m = q[i, 0]
        for k in range(1, n_actions):
            m = max(m, q[i, k])
        best_k = 0
        best_v = ties[i, 0] * (1.0 if q[i, 0] == m else 0.0)
        for k in range(1, n_actions):
            v = ties[i, k] * (1.0 if q[i, k] == m else 0.0)
            if v > best_v:
                best_v = v
                best_k = k
        out[i] = random_a[i] if explore[i] < eps else best_k


def _trace_step_loops(rows: np.ndarray, acts: np.ndarray, trace: np.ndarray,
                      count: np.ndarray, learners: np.ndarray, cut: np.ndarray,
                      tiles: np.ndarray, actions: np.ndarray, step: np.ndarray, decay: float,
                      min_trace: float, replacing: bool, flat1d: np.ndarray,
                      row_base: np.ndarray, n_actions: int, vals: np.ndarray) -> int:
    """One Watkins Q(lambda) step for ``learners`` (:class:`idrrl_learner.agents.Traces`).

    Per learner ``b = learners[i]``, its sparse trace (``count[b]`` entries of weight row,
    action and value in ``rows[b]``, ``acts[b]``, ``trace[b]``): first the previous step's
    decay (times ``decay`` = gamma lambda, or 0 where ``cut[i]``: the action now taken was
    exploratory), entries below ``min_trace`` dropped; then the tiles of s with the action
    taken get +1 (accumulating) or are set to 1 (replacing); then every entry's weight moves
    by ``step[i] * value``. Returns -1, or the learner whose trace ran out of room."""
    capacity = rows.shape[1]
    t_count = tiles.shape[1]
    for i in range(learners.shape[0]):
        b: int = learners[i]
        f = 0.0 if cut[i] else decay
        n = 0
        for c in range(count[b]):
            v = trace[b, c] * f
            if v >= min_trace:
                rows[b, n] = rows[b, c]
                acts[b, n] = acts[b, c]
                trace[b, n] = v
                n += 1
        a = actions[i]
        for t in range(t_count):
            r = tiles[i, t]
            found = -1
            for c in range(n):
                if rows[b, c] == r and acts[b, c] == a:
                    found = c
                    break
            if found >= 0:
                trace[b, found] = 1.0 if replacing else trace[b, found] + 1.0
            else:
                if n == capacity:
                    count[b] = n
                    return b
                rows[b, n] = r
                acts[b, n] = a
                trace[b, n] = 1.0
                n += 1
        count[b] = n
        off = row_base[b]
        for c in range(n):
            vals[0] = step[i] * trace[b, c]
            j = (rows[b, c] + off) * n_actions + acts[b, c]
            flat1d[j] = flat1d[j] + vals[0]
    return -1


def _touch_loops(touched: np.ndarray, learners: np.ndarray, tiles: np.ndarray) -> None:
    for i in range(learners.shape[0]):
        b = learners[i]
        for t in range(tiles.shape[1]):
            touched[b, tiles[i, t]] = True


@functools.cache
def _compiled() -> dict[str, Callable[..., Any]] | None:
    try:
        import numba
    except ImportError:
        return None
    jit = numba.njit(cache=True)
    return {'gather_q': jit(_gather_q_loops), 'q_step': jit(_q_step_loops),
            'select': jit(_select_loops), 'touch': jit(_touch_loops),
            'trace_step': jit(_trace_step_loops)}


def available() -> bool:
    return _compiled() is not None


def gather_q(flat: np.ndarray, tiles: np.ndarray, base: np.ndarray) -> np.ndarray | None:
    """Q-values (B', A) in float64 of rows ``tiles + base[:, None]``; None without numba."""
    k = _compiled()
    if k is None or tiles.ndim != 2:
        return None
    out = np.empty((tiles.shape[0], flat.shape[1]), dtype=np.float64)
    k['gather_q'](flat, np.ascontiguousarray(tiles, dtype=np.int64),
                  np.ascontiguousarray(base, dtype=np.int64), out)
    return out


def q_step(q_s: np.ndarray, q_next: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
           no_future: np.ndarray, active: np.ndarray, gamma: float, operator: str,
           kappa: float, step_size: float, tiles_s: np.ndarray, tiles_n: np.ndarray,
           flat1d: np.ndarray, row_base: np.ndarray,
           hashed: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """One learning step of a single-level learner batch, fused (:func:`_q_step_loops`):
    ``(delta, q_next_after, unchanged)``, the weights updated in place; None without numba."""
    k = _compiled()
    if k is None:
        return None
    n = q_s.shape[0]
    delta = np.empty(n, dtype=np.float64)
    q_next_after = np.empty_like(q_next, dtype=np.float64)
    unchanged = np.empty(n, dtype=np.bool_)
    vals = np.empty(n, dtype=flat1d.dtype)
    k['q_step'](np.ascontiguousarray(q_s, dtype=np.float64),
                np.ascontiguousarray(q_next, dtype=np.float64),
                np.ascontiguousarray(actions, dtype=np.int64),
                np.ascontiguousarray(rewards, dtype=np.float64),
                np.ascontiguousarray(no_future, dtype=np.bool_),
                np.ascontiguousarray(active, dtype=np.bool_), float(gamma),
                OPERATOR_CODES[operator], float(kappa), float(step_size),
                np.ascontiguousarray(tiles_s, dtype=np.int64),
                np.ascontiguousarray(tiles_n, dtype=np.int64), flat1d,
                np.ascontiguousarray(row_base, dtype=np.int64), bool(hashed), vals, delta,
                q_next_after, unchanged)
    return delta, q_next_after, unchanged


def touch(touched: np.ndarray, learners: np.ndarray, tiles: np.ndarray) -> bool:
    """``touched[learners[i], tiles[i, t]] = True`` for all i, t (the rows a learner looked up);
    False without numba (the caller then does it with numpy)."""
    k = _compiled()
    if k is None or tiles.ndim != 2 or touched.ndim != 2:
        return False
    k['touch'](touched, np.ascontiguousarray(learners, dtype=np.int64),
               np.ascontiguousarray(tiles, dtype=np.int64))
    return True


def trace_step(*args: Any) -> int:
    """:func:`_trace_step_loops`, compiled when numba imports; without numba the same loops
    run as Python (slow, the same numbers). The caller passes contiguous arrays."""
    k = _compiled()
    return int((k['trace_step'] if k is not None else _trace_step_loops)(*args))


def select(q: np.ndarray, ties: np.ndarray, explore: np.ndarray, random_a: np.ndarray,
           eps: float) -> np.ndarray | None:
    """Epsilon-greedy actions from the caller's random numbers; None without numba."""
    k = _compiled()
    if k is None or q.ndim != 2:
        return None
    out = np.empty(q.shape[0], dtype=np.int64)
    k['select'](np.ascontiguousarray(q, dtype=np.float64), ties, explore,
                np.ascontiguousarray(random_a, dtype=np.int64), float(eps), out)
    return out
