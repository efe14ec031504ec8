"""Compiled loops for the weight tables' hot path: Q lookup, the Q-learning step, selection.

With B = 10 learners and 32 tilings a step of the code's arm (Fig 4.11) spends most of its
time in the overhead of a dozen small numpy calls per level (fancy indexing, ``np.add.at``,
broadcast comparisons), not in arithmetic (profiled: ~1.3 ms per batched step, of which the
learner's share is ~0.8 ms). Each function here does one of those operations in one pass,
with the same floating-point operations in the same order as the numpy expression it
replaces, so the results are bit for bit the same (tested against the numpy path):

* :func:`gather_q`: ``flat[tiles + base[:, None]].sum(axis=1, dtype=float64)``; numpy reduces
  the tiling axis (not the contiguous one) element by element in tiling order;
* :func:`reuse_q`: Q-Value Reuse (Eq. 4.1) over all of a batch's levels in one pass, as
  :meth:`idrrl_learner.agents.ReuseAgent.q_values` sums it level by level;
* :func:`reuse_step`: one learning step without traces (target, the update of each learner's
  current level, the values after it), as :meth:`idrrl_learner.agents.ReuseAgent.update`
  computes it for Q-learning, DRRL and every IDRRL level;
* :func:`select`: epsilon-greedy selection with ties broken by the same random numbers;
* :func:`trace_step`: one step of Watkins Q(lambda) over sparse per-learner traces (no numpy
  expression to match: without numba the same loops run as Python);
* :func:`touch`: marking the rows a learner looked up (an author's-code table with random
  initial values, ``init_high``): numpy's fancy assignment cost half of the tile lookup.

Separate compiled scatter-add and tile-overlap loops for IDRRL's multi-level update were
measured on MC4D's code reading (10 learners at d = 2) and gave no speed-up beyond run-to-run
noise; what pays, above all for one learner (B = 1: the ROS node, interactive use), is one
call per operation over every level (:func:`reuse_q`, :func:`reuse_step`), since a compiled
call costs a few microseconds of argument checking whatever its work.

numba is optional: without it, or for inputs these loops are not written for, the callers
(also :class:`idrrl_learner.tilecoding.CoderStack` for the tile rows) keep the numpy
expressions.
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




def _reuse_q_loops(tables: Any, tiles: np.ndarray, level_of: np.ndarray,
                   n_rows: np.ndarray, r_max: float, out: np.ndarray) -> None:
    """ReuseAgent.q_values (Eq. 4.1) over every level at once: per learner ``i`` the sum of
    its levels ``j <= level_of[i]``, each level's value summed over its tilings first (as
    :func:`_gather_q_loops`), plus ``r_max`` per frozen source. ``tables`` holds each level's
    flat 1-D weights, ``tiles`` (levels computed, B, T) the rows of each level."""
    n, n_actions = out.shape
    t_count = tiles.shape[2]
    part = np.empty(n_actions, dtype=np.float64)
    for i in range(n):
        top = min(level_of[i], tiles.shape[0] - 1)
        for j in range(top + 1):
            flat = tables[j]
            off = i * n_rows[j]
            for a in range(n_actions):
                part[a] = 0.0
            for t in range(t_count):
                r = (tiles[j, i, t] + off) * n_actions
                for a in range(n_actions):
                    part[a] += np.float64(flat[r + a])
            for a in range(n_actions):
                out[i, a] = part[a] if j == 0 else out[i, a] + part[a]
        if r_max != 0.0:
            extra = r_max * np.float64(level_of[i])
            for a in range(n_actions):
                out[i, a] += extra


def _stack_rows_loops(codes: np.ndarray, states: np.ndarray, top: int, ci: np.ndarray,
                      cf: np.ndarray, cu: np.ndarray, out: np.ndarray) -> None:
    """The tile rows of levels 0..top of a :class:`idrrl_learner.tilecoding.CoderStack` in one
    call, into ``out[j]`` (B, T): level ``j`` reads ``states`` if it is raw, else ``codes``.

    Per level the float operations of ``TileCoder._coords`` in its order, then its dense
    numbering or its hash (``TileCoder._coords`` and ``_hashed_rows``, loop by loop), so the
    rows are those of each coder's :meth:`~idrrl_learner.tilecoding.TileCoder.indices`.
    ``ci`` / ``cf`` / ``cu`` are the stack's packed ints, floats and hash words."""
    n_levels, n_tilings, width, n_boxes = ci[0], ci[1], ci[2], ci[3]
    p = 4
    raw = ci[p:p + n_levels]
    p += n_levels
    dims = ci[p:p + n_levels]
    p += n_levels
    hashed = ci[p:p + n_levels]
    p += n_levels
    clip = ci[p:p + n_levels]
    p += n_levels
    n_rows = ci[p:p + n_levels]
    p += n_levels
    offsets = ci[p:p + n_levels * n_tilings * width].reshape((n_levels, n_tilings, width))
    p += n_levels * n_tilings * width
    strides = ci[p:p + n_levels * width].reshape((n_levels, width))
    p += n_levels * width
    tiling_base = ci[p:p + n_levels * n_tilings].reshape((n_levels, n_tilings))
    intervals = cf[:n_levels]
    box = n_levels * n_boxes * width
    low = cf[n_levels:n_levels + box].reshape((n_levels, n_boxes, width))
    scale = cf[n_levels + box:n_levels + 2 * box].reshape((n_levels, n_boxes, width))
    mult = cu[:n_levels * width].reshape((n_levels, width))
    salt = cu[n_levels * width:].reshape((n_levels, n_tilings))
    n = out.shape[1]
    t_float = float(n_tilings)
    m1 = np.uint64(0xBF58476D1CE4E5B9)
    m2 = np.uint64(0x94D049BB133111EB)
    s30, s27, s31 = np.uint64(30), np.uint64(27), np.uint64(31)
    q = np.empty(width, dtype=np.int64)
    for j in range(top + 1):
        d_j = dims[j]
        rows = np.uint64(n_rows[j])
        for i in range(n):
            for k in range(d_j):
                x = states[i, k] if raw[j] != 0 else codes[i, k]
                u = (x - low[j, i, k]) * scale[j, i, k]
                if clip[j] != 0:
                    u = min(max(u, 0.0), intervals[j])
                q[k] = np.int64(np.floor(u * t_float))
            for t in range(n_tilings):
                if hashed[j] != 0:
                    h = np.uint64(0)
                    for k in range(d_j):
                        c = (q[k] + offsets[j, t, k]) // n_tilings
                        h += np.uint64(c) * mult[j, k]
                    h += salt[j, t]
                    h ^= h >> s30
                    h *= m1
                    h ^= h >> s27
                    h *= m2
                    h ^= h >> s31
                    out[j, i, t] = np.int64(h % rows)
                else:
                    r = tiling_base[j, t]
                    for k in range(d_j):
                        r += ((q[k] + offsets[j, t, k]) // n_tilings) * strides[j, k]
                    out[j, i, t] = r


OPERATOR_CODES = {'bellman': 0, 'consistent': 1, 'al': 2, 'pal': 3}


def _reuse_step_loops(q_s: np.ndarray, q_next: np.ndarray, actions: np.ndarray,
                      rewards: np.ndarray, no_future: np.ndarray, active: np.ndarray,
                      gamma: float, op: int, kappa: float, step_size: float,
                      tiles_s: np.ndarray, tiles_n: np.ndarray, tables: Any,
                      n_rows: np.ndarray, hashed: np.ndarray, level_of: np.ndarray,
                      vals: np.ndarray, delta_out: np.ndarray, q_next_after: np.ndarray,
                      unchanged: np.ndarray) -> None:
    """ReuseAgent.update without traces, every level at once: the TD error of the operator,
    the update of each learner's current level ``level_of[i]`` (the sources below stay
    frozen), and the values after it, per learner. ``tiles_s`` / ``tiles_n`` are (levels
    computed, B, T); ``tables`` each level's flat 1-D weights; the consistent operator's
    "s' indistinguishable from s" looks at every computed level, as the numpy path does."""
    n, n_actions = q_s.shape
    n_levels = tiles_s.shape[0]
    t_count = tiles_s.shape[2]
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
            for lv in range(n_levels):
                for t in range(t_count):
                    if tiles_s[lv, i, t] != tiles_n[lv, i, t]:
                        same = False
                        break
                if not same:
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
        lv = level_of[i]
        flat1d = tables[lv]
        step = step_size * delta
        vals[i] = step
        v = vals[i]
        off = i * n_rows[lv]
        for t in range(t_count):
            j = (tiles_s[lv, i, t] + off) * n_actions + a
            flat1d[j] = flat1d[j] + v
        ov_self = 0
        ov_next = 0
        if hashed[lv]:
            for t in range(t_count):
                x = tiles_s[lv, i, t]
                for u in range(t_count):
                    if x == tiles_s[lv, i, u]:
                        ov_self += 1
                    if x == tiles_n[lv, i, u]:
                        ov_next += 1
        else:
            ov_self = t_count
            for t in range(t_count):
                if tiles_s[lv, i, t] == tiles_n[lv, i, t]:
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


def _observe_loops(codes: np.ndarray, states2: np.ndarray, ci: np.ndarray, cf: np.ndarray,
                   cu: np.ndarray, tables: Any, level_of: np.ndarray, q_s: np.ndarray,
                   tiles_s: np.ndarray,
                   actions: np.ndarray, rewards: np.ndarray, no_future: np.ndarray,
                   active: np.ndarray, params: np.ndarray, op: int, vals: np.ndarray,
                   tiles_n: np.ndarray, q_next: np.ndarray, delta: np.ndarray,
                   q_next_after: np.ndarray, unchanged: np.ndarray) -> None:
    """What a learning loop does after each env step, in one call: the rows of s' at every
    computed level (:func:`_stack_rows_loops`), Q(s', .) before the update
    (:func:`_reuse_q_loops`) and the update (:func:`_reuse_step_loops`). ``params`` is
    (gamma, kappa, step size, r_max); the levels' row counts and hashed flags are read from
    the stack's packed ints (``ci``)."""
    n_levels = ci[0]
    hashed = ci[4 + 2 * n_levels:4 + 3 * n_levels]
    n_rows = ci[4 + 4 * n_levels:4 + 5 * n_levels]
    _stack_rows_loops(codes, states2, tiles_n.shape[0] - 1, ci, cf, cu, tiles_n)
    _reuse_q_loops(tables, tiles_n, level_of, n_rows, params[3], q_next)
    _reuse_step_loops(q_s, q_next, actions, rewards, no_future, active, params[0], op,
                      params[1], params[2], tiles_s, tiles_n, tables, n_rows, hashed,
                      level_of, vals, delta, q_next_after, unchanged)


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
    # The loops that _observe_loops calls become compiled functions under their own names
    # first: a compiled function calls the compiled functions it finds among the globals.
    module = globals()
    for name in ('_stack_rows_loops', '_reuse_q_loops', '_reuse_step_loops'):
        if not isinstance(module[name], numba.core.registry.CPUDispatcher):
            module[name] = jit(module[name])
    return {'gather_q': jit(_gather_q_loops), 'reuse_q': module['_reuse_q_loops'],
            'reuse_step': module['_reuse_step_loops'],
            'stack_rows': module['_stack_rows_loops'], 'observe': jit(_observe_loops),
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


def reuse_q(tables: tuple[np.ndarray, ...], tiles: np.ndarray, level_of: np.ndarray,
            n_rows: np.ndarray, r_max: float, n_actions: int) -> np.ndarray | None:
    """Combined Q(s, .) (B, A) of Eq. 4.1 in one pass (:func:`_reuse_q_loops`); None without
    numba. ``tables``: every level's flat weights; ``tiles``: (levels computed, B, T)."""
    k = _compiled()
    if k is None:
        return None
    out = np.empty((tiles.shape[1], n_actions), dtype=np.float64)
    k['reuse_q'](tables, tiles, level_of, n_rows, float(r_max), out)
    return out


def stack_rows(codes: np.ndarray, states: np.ndarray, ci: np.ndarray, cf: np.ndarray,
               cu: np.ndarray, out: np.ndarray) -> bool:
    """:func:`_stack_rows_loops` for levels ``0..len(out) - 1``; False without numba or for
    inputs that are not float64."""
    k = _compiled()
    if k is None or codes.dtype != np.float64 or states.dtype != np.float64:
        return False
    k['stack_rows'](codes, states, out.shape[0] - 1, ci, cf, cu, out)
    return True


def observe(codes: np.ndarray, states2: np.ndarray, coders: Any, tables: tuple[np.ndarray, ...],
            level_of: np.ndarray, q_s: np.ndarray,
            tiles_s: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
            no_future: np.ndarray, active: np.ndarray, params: np.ndarray, operator: str,
            n_actions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                     np.ndarray] | None:
    """:func:`_observe_loops`: ``(tiles of s', Q(s', .) before the update, delta, Q(s', .)
    after it, greedy unchanged)``, the weights updated in place; None without numba. The
    caller passes contiguous arrays of the kernel's dtypes (the agent keeps them so)."""
    k = _compiled()
    if k is None:
        return None
    n = q_s.shape[0]
    tiles_n = np.empty(tiles_s.shape, dtype=np.int64)
    q = np.empty((2, n, n_actions))
    delta = np.empty(n)
    unchanged = np.empty(n, dtype=np.bool_)
    k['observe'](codes, states2, coders.ints, coders.floats, coders.uints, tables, level_of,
                 q_s, tiles_s, actions, rewards, no_future, active, params,
                 OPERATOR_CODES[operator], np.empty(n, dtype=tables[0].dtype), tiles_n, q[0],
                 delta, q[1], unchanged)
    return tiles_n, q[0], delta, q[1], unchanged


def reuse_step(q_s: np.ndarray, q_next: np.ndarray, actions: np.ndarray,
               rewards: np.ndarray, no_future: np.ndarray, active: np.ndarray, gamma: float,
               operator: str, kappa: float, step_size: float, tiles_s: np.ndarray,
               tiles_n: np.ndarray, tables: tuple[np.ndarray, ...], n_rows: np.ndarray,
               hashed: np.ndarray,
               level_of: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """One learning step of a learner batch over its levels, fused (:func:`_reuse_step_loops`):
    ``(delta, q_next_after, unchanged)``, the weights updated in place; None without numba.
    The caller passes contiguous arrays of the kernel's dtypes (the agent keeps them so)."""
    k = _compiled()
    if k is None:
        return None
    n = q_s.shape[0]
    delta = np.empty(n, dtype=np.float64)
    q_next_after = np.empty_like(q_next, dtype=np.float64)
    unchanged = np.empty(n, dtype=np.bool_)
    vals = np.empty(n, dtype=tables[0].dtype)
    k['reuse_step'](np.ascontiguousarray(q_s, dtype=np.float64),
                    np.ascontiguousarray(q_next, dtype=np.float64),
                    np.ascontiguousarray(actions, dtype=np.int64), rewards,
                    np.ascontiguousarray(no_future, dtype=np.bool_),
                    np.ascontiguousarray(active, dtype=np.bool_), float(gamma),
                    OPERATOR_CODES[operator], float(kappa), float(step_size), tiles_s, tiles_n,
                    tables, n_rows, hashed, level_of, vals, delta, q_next_after, unchanged)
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
