"""Q-learning, DRRL and IDRRL over tile-coded value functions, batched over learners.

All three are one mechanism: a stack of *levels*, each a tile-coded Q-function over a
projection of the state to ``dims[j]`` dimensions, and for each learner the index of its
current level. The value used to act and to learn is Q-Value Reuse (Eq. 4.1)::

    Q(s, a) = sum_{j < L} (Q_j(chi_j(s), a) + r_max) + Q_L(chi_L(s), a)

where ``L`` is the learner's current level: the lower levels are frozen sources and only
``Q_L`` is updated. Q-learning is one level over the full state (identity projection), DRRL
(Alg. 3) one level over a fixed d-dimensional projection, IDRRL (Alg. 4) levels for
d = 1..n with the 90% convergence test moving each learner up after an episode.

Every array has a leading learner axis of size ``num_learners`` (B): many seeded statistical
runs step together in one vectorised batch, and B = 1 is the single-learner path the ROS node
uses.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from idrrl_learner import table_kernels
from idrrl_learner.config import DRRLConfig, IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.errors import ConfigError
from idrrl_learner.reducers import IdentityReducer, Reducer
from idrrl_learner.tilecoding import CoderStack, TileCoder
from idrrl_learner.validation import as_states


class Features(NamedTuple):
    """Active tiles of a batch of states: one (B, T) index array per computed level.

    ``stack`` is the same rows as one (levels, B, T) array when :meth:`ReuseAgent.features`
    made them (``tiles[j]`` are its views): the compiled kernels take every level in one call.
    """

    tiles: tuple[np.ndarray, ...]
    stack: np.ndarray | None = None


class StepResult(NamedTuple):
    """What one learning step tells the caller."""

    td_error: np.ndarray        # (B,) delta of the update (0 for inactive learners)
    q_next: np.ndarray          # (B, A) Q(s', .) after the update, for the next action
    greedy_unchanged: np.ndarray  # (B,) bool: greedy action at s unchanged by the update


class Level:
    """One tile-coded Q-function for B learners over a ``dim``-dimensional input box.

    ``raw`` marks a level fed the raw state instead of reducer codes (the author's top level).
    With ``init_high > 0`` every weight starts uniform in [0, init_high] (drawn from ``rng``),
    and ``touched`` records which rows each learner has looked up, so that the rows it never
    saw can be emptied when the level is frozen (:meth:`ReuseAgent.freeze`).
    """

    def __init__(self, dim: int, low: np.ndarray, high: np.ndarray, n_actions: int,
                 cfg: TileCodingConfig, num_learners: int, *, raw: bool = False,
                 init_high: float = 0.0, rng: np.random.Generator | None = None) -> None:
        self.dim = dim
        self.raw = raw
        self.coder = TileCoder(low, high, cfg)
        self.n_actions = n_actions
        self.weights = np.empty((num_learners, self.coder.n_rows, n_actions),
                                dtype=np.dtype(cfg.weight_dtype))
        # Write every page now: np.zeros maps pages lazily, and the first touch of each page
        # during learning then costs a page fault inside the hot loop (measured: ~20x slower
        # updates in the first episodes).
        self.init_high = float(init_high)
        self.touched: np.ndarray | None = None
        if self.init_high > 0.0:
            # The author's table draws a tile's values when the tile is first seen; drawing
            # every row now gives each tile the same independent U[0, init_high] values.
            gen = rng if rng is not None else np.random.default_rng(0)
            for b in range(num_learners):  # per learner: no (B, rows, A) float64 temporary
                self.weights[b] = gen.random((self.coder.n_rows, n_actions),
                                             dtype=np.float64) * self.init_high
            self.touched = np.zeros((num_learners, self.coder.n_rows), dtype=bool)
        else:
            self.weights.fill(0.0)
        # Flat view: row r of learner b is flat row b * n_rows + r.
        self._flat = self.weights.reshape(-1, n_actions)
        self._flat1d = self.weights.reshape(-1)
        self._row_base = (np.arange(num_learners, dtype=np.int64) * self.coder.n_rows)[:, None]

    def __getstate__(self) -> dict[str, Any]:
        # The flat views are rebuilt on loading: pickled, each would become a copy of the
        # table of its own, and an update through it would no longer reach ``weights``.
        state = dict(self.__dict__)
        del state['_flat'], state['_flat1d']
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._flat = self.weights.reshape(-1, self.n_actions)
        self._flat1d = self.weights.reshape(-1)

    def touch(self, learners: np.ndarray, tiles: np.ndarray) -> None:
        """Record that ``learners`` looked up rows ``tiles`` (B', T) (only with init_high)."""
        if self.touched is not None and learners.size:
            if table_kernels.touch(self.touched, learners, tiles):
                return
            self.touched.reshape(-1)[(tiles + self._row_base[learners]).reshape(-1)] = True

    def forget_untouched(self, learners: np.ndarray) -> None:
        """Zero the rows ``learners`` never looked up: a frozen level of the author's code
        creates no new tiles, so a tile it never saw adds nothing to Q-Value Reuse."""
        if self.touched is None:
            return
        for b in learners:
            self.weights[b][~self.touched[b]] = 0.0

    def q(self, tiles: np.ndarray, learners: np.ndarray | None = None) -> np.ndarray:
        """Q-values (B', A) of the learners ``learners`` (all if None) at their tiles."""
        base = self._row_base if learners is None else self._row_base[learners]
        fast = table_kernels.gather_q(self._flat, tiles, base[:, 0])
        if fast is not None:
            return fast
        q: np.ndarray = self._flat[tiles + base].sum(axis=1, dtype=np.float64)
        return q

    def add(self, learners: np.ndarray, tiles: np.ndarray, actions: np.ndarray,
            step: np.ndarray) -> None:
        """theta[phi, a] += step for each learner (step already holds alpha/n * delta)."""
        # One flat index per (row, action) weight: 1-D fancy indexing is two orders of
        # magnitude faster than indexing with a (rows, cols) pair here.
        flat = ((tiles + self._row_base[learners]) * self.n_actions
                + actions[:, None]).reshape(-1)
        vals = np.repeat(step, tiles.shape[1]).astype(self.weights.dtype)
        if self.coder.hashed:
            # Two tilings may hash to one row: accumulate instead of overwriting.
            np.add.at(self._flat1d, flat, vals)
        else:
            self._flat1d[flat] += vals


class Traces:
    """Sparse eligibility traces of B learners (Watkins's Q(lambda), ``QLearningConfig.traces``).

    Each learner keeps a short list of (weight row of its current level, action, trace). A
    trace lives only a few steps: it decays by gamma lambda per step and is dropped below
    ``trace_min``, so at most ``capacity`` entries are ever alive, and a step costs a pass over
    them (:func:`idrrl_learner.table_kernels.trace_step`) instead of over a 2^22-row table.
    """

    def __init__(self, cfg: QLearningConfig, num_learners: int) -> None:
        self.decay = cfg.gamma * cfg.trace_lambda
        self.min_trace = cfg.trace_min
        self.replacing = cfg.traces == 'replacing'
        t = cfg.tiles.n_tilings
        # The largest trace one (row, action) can reach: 1 when replacing; accumulating, T per
        # step (all T tilings hashed to one row) summed over a geometric series.
        top = 1.0 if self.replacing else t / (1.0 - self.decay)
        steps = 1 if self.decay <= 0.0 else 1 + math.ceil(
            math.log(self.min_trace / top) / math.log(self.decay))
        self.capacity = max(1, steps) * t
        self.rows = np.zeros((num_learners, self.capacity), dtype=np.int64)
        self.acts = np.zeros((num_learners, self.capacity), dtype=np.int64)
        self.values = np.zeros((num_learners, self.capacity))
        self.count = np.zeros(num_learners, dtype=np.int64)

    def clear(self, learners: np.ndarray) -> None:
        """Forget the traces of ``learners`` (index array or mask): an episode ended, or the
        level they learn in changed."""
        self.count[learners] = 0

    def step(self, level: Level, learners: np.ndarray, cut: np.ndarray, tiles: np.ndarray,
             actions: np.ndarray, step: np.ndarray) -> None:
        """Decay (or cut), add the tiles of s with the action taken, update ``level``."""
        vals = np.empty(1, dtype=level.weights.dtype)
        full = table_kernels.trace_step(
            self.rows, self.acts, self.values, self.count,
            np.ascontiguousarray(learners, dtype=np.int64),
            np.ascontiguousarray(cut, dtype=np.bool_),
            np.ascontiguousarray(tiles, dtype=np.int64),
            np.ascontiguousarray(actions, dtype=np.int64),
            np.ascontiguousarray(step, dtype=np.float64), float(self.decay),
            float(self.min_trace), self.replacing, level._flat1d,
            np.ascontiguousarray(level._row_base[:, 0]), level.n_actions, vals)
        if full >= 0:  # the capacity bound above was wrong: a bug, not a user error
            msg = f'eligibility trace of learner {full} exceeded its {self.capacity} entries'
            raise RuntimeError(msg)


def corner_box(reducer: Reducer, spec: DomainSpec, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box (low (d,), high (d,)) of the codes of the 2^n corners of the state box.

    The author's code tiles each level d < n over this box, so no state of the box is ever
    clipped by an affine reducer (its codes of the box lie within the corners' hull). For an
    affine reducer the box is computed in closed form, otherwise from the 2^n corners (n <= 20).
    """
    lo = np.asarray(spec.state_low, dtype=np.float64)
    hi = np.asarray(spec.state_high, dtype=np.float64)
    affine = reducer.affine()
    if affine is not None:
        offset, matrix = affine
        m = matrix[:, :d]
        a = (lo - offset)[:, None] * m
        c = (hi - offset)[:, None] * m
        low, high = np.minimum(a, c).sum(axis=0), np.maximum(a, c).sum(axis=0)
    else:
        n = lo.shape[0]
        if n > 20:
            msg = f'corner_box of a non-affine reducer needs n <= 20 state variables, got {n}'
            raise ConfigError(msg)
        bits = (np.arange(2 ** n)[:, None] >> np.arange(n)) & 1
        codes = reducer.transform_unchecked(np.where(bits == 1, hi, lo), d)
        low, high = codes.min(axis=0), codes.max(axis=0)
    # A component constant over the box (a zero column) still needs a box of positive width.
    flat = high - low <= 1e-12 * np.maximum(1.0, np.abs(high))
    return np.where(flat, low - 0.5, low), np.where(flat, high + 0.5, high)


def _overlap(tiles_a: np.ndarray, tiles_b: np.ndarray, hashed: bool) -> np.ndarray:
    """Per learner, how many (tiling, tiling') pairs of two tile sets share a weight row.

    An update of ``step`` at tiles_a changes Q at tiles_b by ``step * overlap`` for the
    updated action. Densely numbered tilings never share rows across tilings.
    """
    if not hashed:
        same_tiling: np.ndarray = (tiles_a == tiles_b).sum(axis=1)
        return same_tiling
    any_tiling: np.ndarray = (tiles_a[:, :, None] == tiles_b[:, None, :]).sum(axis=(1, 2))
    return any_tiling


class ReuseAgent:
    """Levels of tile-coded Q-functions combined by Q-Value Reuse; see the module doc.

    Args:
        spec: The domain (state width, actions, box, r_max).
        q_cfg: Q-learning parameters shared by all levels.
        reducer: Fitted projection, shared or one per learner;
            ``transform(s, d)[..., :k] == transform(s, k)`` must hold.
        dims: Dimension of each level, increasing.
        num_learners: B, the number of independent learners stepped together.
        seed: Seed of the exploration generator.
        r_max: Optimism added per frozen source level.
    """

    kind = 'reuse'

    def __init__(self, spec: DomainSpec, q_cfg: QLearningConfig,
                 reducer: Reducer | Sequence[Reducer], dims: list[int], num_learners: int = 1,
                 seed: int = 0, r_max: float = 0.0, *, raw_top: bool = False,
                 level_box: str = 'demos', level_intervals: int = 0) -> None:
        n = spec.n_states
        if num_learners < 1:
            msg = f'num_learners = {num_learners} is invalid: expected >= 1'
            raise ConfigError(msg)
        for d in dims:
            if not 1 <= d <= n:
                msg = f'dimension d = {d} is out of range: expected 1..{n} for {spec.name}'
                raise ConfigError(msg)
        reducers = [reducer] if isinstance(reducer, Reducer) else list(reducer)
        if len(reducers) not in (1, num_learners):
            msg = (f'got {len(reducers)} reducers for {num_learners} learners: expected one '
                   'shared reducer or one per learner')
            raise ConfigError(msg)
        for r in reducers:
            if r.n_components != n:
                msg = (f'reducer has {r.n_components} components but {spec.name} has '
                       f'{n} state variables')
                raise ConfigError(msg)
        self.spec = spec
        self.q_cfg = q_cfg
        # One reducer shared by every learner, or one per learner (each run fitted on its own
        # demonstrations, so that statistics over runs include the demonstrations' variance).
        self.reducers = reducers
        # Per-learner affine reducers project the whole batch in one batched product.
        maps = [r.affine() for r in reducers] if len(reducers) > 1 else []
        affines = [m for m in maps if m is not None]
        self._batched_affine = (
            (np.stack([m[0] for m in affines]), np.stack([m[1] for m in affines]))
            if maps and len(affines) == len(maps) else None)
        # Per-learner non-linear reducers of one kind (the CAE) may offer a stacked encoder:
        # B learners then cost a few batched products per step, not B Python calls.
        self._batched_encoder = (
            type(reducers[0]).stacked_transform(reducers)
            if len(reducers) > 1 and self._batched_affine is None
            and all(type(r) is type(reducers[0]) for r in reducers) else None)
        self.dims = list(dims)
        self.num_learners = num_learners
        self.r_max = float(r_max)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        if level_box not in ('demos', 'corners'):
            msg = f"level_box = {level_box!r} is invalid: expected 'demos' or 'corners'"
            raise ConfigError(msg)
        # The author's code learns d = n on the raw state with the domain's own tiling.
        self.raw_top = bool(raw_top) and self.dims[-1] == n
        reduced = self.dims[:-1] if self.raw_top else self.dims
        lower_tiles = dataclasses.replace(
            q_cfg.tiles, widths='',
            intervals=level_intervals if level_intervals > 0 else q_cfg.tiles.intervals)
        # Levels over codes tile the codes' box: absolute widths are the raw state's, and
        # only the identity's codes (Q-learning) are raw variables, its first d.
        widths = q_cfg.tiles.width_values()
        identity = bool(widths) and all(isinstance(r, IdentityReducer) for r in reducers)

        def level_tiles(d: int) -> TileCodingConfig:
            if not identity:
                return lower_tiles
            return dataclasses.replace(lower_tiles,
                                       widths=','.join(repr(w) for w in widths[:d]))
        init_rng = np.random.default_rng(np.random.SeedSequence([seed, 0x1D77]))
        self.levels = []
        if reduced:
            top_d = reduced[-1]
            bounds = [corner_box(r, spec, top_d) if level_box == 'corners'
                      else r.code_bounds(top_d) for r in reducers]
            low = np.stack([b[0] for b in bounds]) if len(bounds) > 1 else bounds[0][0]
            high = np.stack([b[1] for b in bounds]) if len(bounds) > 1 else bounds[0][1]
            self.levels = [Level(d, low[..., :d], high[..., :d], spec.n_actions, level_tiles(d),
                                 num_learners, init_high=q_cfg.init_high, rng=init_rng)
                           for d in reduced]
        if self.raw_top:
            self.levels.append(Level(n, np.asarray(spec.state_low), np.asarray(spec.state_high),
                                     spec.n_actions, q_cfg.tiles, num_learners, raw=True,
                                     init_high=q_cfg.init_high, rng=init_rng))
        self.level_of = np.zeros(num_learners, dtype=np.int64)
        self.episodes_in_level = np.zeros(num_learners, dtype=np.int64)
        self._step = q_cfg.alpha / q_cfg.tiles.n_tilings
        self._all = np.arange(num_learners)
        # What the compiled kernels need of the levels besides their tables (every level has
        # the configured number of tilings: only widths and intervals differ between them).
        self._n_rows = np.array([lv.coder.n_rows for lv in self.levels], dtype=np.int64)
        self._hashed = np.array([lv.coder.hashed for lv in self.levels], dtype=np.bool_)
        self._everyone = np.ones(num_learners, dtype=np.bool_)
        self._tables = tuple(lv._flat1d for lv in self.levels)
        self._params = np.array([q_cfg.gamma, q_cfg.gap_kappa, self._step, self.r_max])
        self._coders = CoderStack([lv.coder for lv in self.levels],
                                  [lv.raw for lv in self.levels], num_learners)
        self.traces = Traces(q_cfg, num_learners) if q_cfg.traces != 'none' else None

    def __getstate__(self) -> dict[str, Any]:
        # The levels' flat views are rebuilt when they are loaded (Level.__setstate__), and
        # the tuple of them with them.
        state = dict(self.__dict__)
        state.pop('_tables', None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        # Every level's flat weights for the compiled kernels: views of the loaded tables.
        self._tables = tuple(lv._flat1d for lv in self.levels)
        # An agent pickled before the kernels' level arrays existed (a resumable experiment
        # snapshot of an earlier version) gets them from its levels.
        if '_params' not in state:
            cfg = self.q_cfg
            self._params = np.array([cfg.gamma, cfg.gap_kappa, self._step, self.r_max])
        if '_coders' not in state:
            self._coders = CoderStack([lv.coder for lv in self.levels],
                                      [lv.raw for lv in self.levels], self.num_learners)
        if '_n_rows' not in state:
            self._n_rows = np.array([lv.coder.n_rows for lv in self.levels], dtype=np.int64)
            self._hashed = np.array([lv.coder.hashed for lv in self.levels], dtype=np.bool_)
            self._everyone = np.ones(self.num_learners, dtype=np.bool_)

    # --- acting ---------------------------------------------------------------------------

    @property
    def current_dim(self) -> np.ndarray:
        """Dimension each learner currently learns in, shape (B,)."""
        return np.asarray(self.dims)[self.level_of]

    def codes(self, states: np.ndarray, d: int) -> np.ndarray:
        """Each learner's state projected to d dimensions by its reducer, shape (B, d)."""
        if len(self.reducers) == 1:
            return self.reducers[0].transform_unchecked(states, d)
        if self._batched_affine is not None:
            offset, matrix = self._batched_affine
            # A stack of (1, n) @ (n, n) products: the same arithmetic as each learner's own
            # transform, bit for bit (an einsum would round differently), 20x faster.
            codes: np.ndarray = np.matmul((states - offset)[:, None, :], matrix)[:, 0, :d]
            return codes
        if self._batched_encoder is not None:
            return self._batched_encoder(states)[:, :d]
        return np.stack([r.transform_unchecked(states[b], d)
                         for b, r in enumerate(self.reducers)])

    def features(self, states: np.ndarray, *, touch: bool = True) -> Features:
        """Tiles of every level up to the highest current one; ``states`` is (B, n), trusted.

        ``touch=False`` looks without recording the rows as seen (evaluation: a greedy
        rollout must leave the learner as it was)."""
        top = int(self.level_of[0]) if self.num_learners == 1 else int(self.level_of.max())
        n_coded = top if self.levels[top].raw else top + 1
        codes = self.codes(states, self.dims[n_coded - 1]) if n_coded else states
        stack = np.empty((top + 1, states.shape[0], self.q_cfg.tiles.n_tilings),
                         dtype=np.int64)
        if self._coders.rows(codes, states, stack):
            tiles = tuple(stack)
        else:
            tiles = tuple(self.levels[j].coder.indices(states if self.levels[j].raw
                                                       else codes[:, :self.dims[j]],
                                                       out=stack[j])
                          for j in range(top + 1))
        if touch and self.q_cfg.init_high > 0.0:
            for j in range(top + 1):
                sel = self._all if top == 0 else np.flatnonzero(self.level_of == j)
                self.levels[j].touch(sel, tiles[j][sel])
        return Features(tiles, stack)

    def q_values(self, feats: Features) -> np.ndarray:
        """Combined Q(s, .) of Eq. 4.1 for every learner, shape (B, A)."""
        if feats.stack is not None and feats.stack.shape[1] == self.num_learners:
            fast = table_kernels.reuse_q(self._tables, feats.stack, self.level_of,
                                         self._n_rows, self.r_max, self.spec.n_actions)
            if fast is not None:
                return fast
        total = self.levels[0].q(feats.tiles[0])
        for j in range(1, len(feats.tiles)):
            mask = self.level_of >= j
            if mask.all():
                total += self.levels[j].q(feats.tiles[j])
            elif mask.any():
                total[mask] += self.levels[j].q(feats.tiles[j][mask], np.flatnonzero(mask))
        if self.r_max:
            total += self.r_max * self.level_of[:, None]  # one r_max per frozen source
        return total

    def select(self, q: np.ndarray, epsilon: float | None = None) -> np.ndarray:
        """Epsilon-greedy actions (B,), ties among greedy actions broken uniformly."""
        eps = self.q_cfg.epsilon if epsilon is None else epsilon
        ties = self.rng.random(q.shape)
        if q.shape[0] == 1:
            return self._select_one(q, ties, eps)
        return self._select_rows(q, ties, eps)

    def _select_rows(self, q: np.ndarray, ties: np.ndarray, eps: float) -> np.ndarray:
        """:meth:`select` for any number of learners, given the tie-breaking numbers."""
        n_rows: int = q.shape[0]
        if eps > 0.0 and table_kernels.available():
            # The same random numbers, drawn in the same order, then one compiled pass.
            u = self.rng.random(n_rows)
            random_a = self.rng.integers(0, q.shape[1], size=n_rows)
            fast = table_kernels.select(q, ties, u, random_a, eps)
            assert fast is not None   # available() said the kernels compiled
            return fast
        best = q == q.max(axis=1, keepdims=True)
        greedy: np.ndarray = np.argmax(ties * best, axis=1)
        if eps <= 0.0:
            return greedy
        explore = self.rng.random(n_rows) < eps
        random_a = self.rng.integers(0, q.shape[1], size=n_rows)
        return np.where(explore, random_a, greedy)

    def _select_one(self, q: np.ndarray, ties: np.ndarray, eps: float) -> np.ndarray:
        """:meth:`select` for one learner (q (1, A)) in plain Python: the same random numbers
        drawn in the same order (scalar draws give the numbers of size-1 arrays and leave the
        generator in the same state: tested), the same choice, without a dozen numpy calls
        on arrays of one row (the single learner of the ROS node and of interactive use)."""
        if eps > 0.0:
            u = self.rng.random()
            random_a = int(self.rng.integers(0, q.shape[1]))
            if u < eps:
                return np.array([random_a], dtype=np.int64)
        row = q[0].tolist()
        total = sum(row)  # NaN if a value is NaN (or for inf - inf): then look closer
        if total != total and any(x != x for x in row):
            return np.zeros(1, dtype=np.int64)  # numpy's choice when a value is NaN
        tie = ties[0].tolist()
        m = max(row)
        best_k = 0
        best_v = tie[0] if row[0] == m else 0.0
        for k in range(1, len(row)):
            v = tie[k] if row[k] == m else 0.0
            if v > best_v:
                best_v, best_k = v, k
        return np.array([best_k], dtype=np.int64)

    def act_one(self, state: np.ndarray, epsilon: float | None = None) -> int:
        """Single-learner decision: validate one state, return an action (B must be 1)."""
        if self.num_learners != 1:
            msg = f'act_one needs num_learners = 1, this agent has {self.num_learners}'
            raise ConfigError(msg)
        s = as_states(state, self.spec.n_states).reshape(1, -1)
        return int(self.select(self.q_values(self.features(s)), epsilon)[0])

    # --- learning -------------------------------------------------------------------------

    def warm_up(self) -> None:
        """Run one step's compiled kernels once without changing the agent: the features and
        values of the state box's centre (nothing touched) and, without traces, the fused step
        with no learner active. numba loads its cached machine code at a kernel's first call:
        ~3.5 s measured at the arm learner's first state, which a lockstep simulator then
        waits for; a node calls this before it subscribes."""
        b = self.num_learners
        centre = 0.5 * (self.spec.state_low + self.spec.state_high)
        states = np.repeat(np.asarray(centre, dtype=np.float64)[None], b, axis=0)
        feats = self.features(states, touch=False)
        q = self.q_values(feats)
        if self.q_cfg.traces == 'none':
            # No learner active: the kernel updates no weight and _learned adds nothing.
            self.observe(feats, q, np.zeros(b, dtype=np.int64), np.zeros(b), states,
                         np.zeros(b, dtype=bool), np.zeros(b, dtype=bool))

    def _learned(self, rewards: np.ndarray, active: np.ndarray | None) -> None:
        """Called after every learning step with its rewards (IDRRL's plateau rule sums
        them); nothing here."""

    def observe(self, feats: Features, q_s: np.ndarray, actions: np.ndarray,
                rewards: np.ndarray, states_next: np.ndarray, terminated: np.ndarray,
                active: np.ndarray | None = None) -> tuple[Features, np.ndarray, StepResult]:
        """What a learning loop does after each env step: ``feats_next =
        features(states_next)``, ``q_next = q_values(feats_next)`` and
        ``update(feats, q_s, actions, rewards, feats_next, q_next, terminated, active)``;
        returns ``(feats_next, q_next, step result)``.

        Without traces or random initial values this is one compiled call (the same numbers:
        tested), since for one learner the three calls' fixed costs were most of a step.
        """
        cfg = self.q_cfg
        b = self.num_learners
        if (cfg.traces == 'none' and cfg.init_high <= 0.0 and feats.stack is not None
                and feats.stack.shape[1] == b and rewards.dtype == np.float64
                and rewards.flags.c_contiguous and states_next.dtype == np.float64):
            top = int(self.level_of[0]) if b == 1 else int(self.level_of.max())
            if feats.stack.shape[0] == top + 1:
                n_coded = top if self.levels[top].raw else top + 1
                codes = (self.codes(states_next, self.dims[n_coded - 1]) if n_coded
                         else states_next)
                no_future = (np.zeros(b, dtype=bool) if cfg.bootstrap_terminal
                             else np.ascontiguousarray(terminated, dtype=bool))
                fused = table_kernels.observe(
                    codes, states_next, self._coders, self._tables, self.level_of,
                    np.ascontiguousarray(q_s, dtype=np.float64), feats.stack,
                    np.ascontiguousarray(actions, dtype=np.int64), rewards,
                    no_future, self._everyone if active is None
                    else np.ascontiguousarray(active, dtype=bool), self._params,
                    cfg.operator, self.spec.n_actions)
                if fused is not None:
                    tiles_n, q_next, delta, q_after, unchanged = fused
                    self._learned(rewards, active)
                    return (Features(tuple(tiles_n), tiles_n), q_next,
                            StepResult(delta, q_after, unchanged))
        feats_next = self.features(states_next)
        q_next = self.q_values(feats_next)
        return feats_next, q_next, self.update(feats, q_s, actions, rewards, feats_next,
                                               q_next, terminated, active)

    def update(self, feats: Features, q_s: np.ndarray, actions: np.ndarray,
               rewards: np.ndarray, feats_next: Features, q_next: np.ndarray,
               terminated: np.ndarray, active: np.ndarray | None = None, *,
               cut: np.ndarray | None = None) -> StepResult:
        """One Q-learning step (Alg. 1 lines 10-12) on the current level of each learner.

        ``q_s`` and ``q_next`` are the combined values at s and s' before the update. A
        terminal s' has no future: the target is r alone. A truncated episode (step limit)
        is not terminal: s' is a real state and is bootstrapped from, so callers pass
        ``terminated`` only, never ``terminated | truncated``.

        With eligibility traces, ``cut`` (B,) says whose traces are cut before this step;
        by default those whose action is not greedy in ``q_s`` (Watkins). Unused without
        traces.
        """
        res = self._update(feats, q_s, actions, rewards, feats_next, q_next, terminated,
                           active, cut)
        self._learned(rewards, active)
        return res

    def _update(self, feats: Features, q_s: np.ndarray, actions: np.ndarray,
                rewards: np.ndarray, feats_next: Features, q_next: np.ndarray,
                terminated: np.ndarray, active: np.ndarray | None,
                cut: np.ndarray | None) -> StepResult:
        b = self._all
        cfg = self.q_cfg
        no_future = (np.zeros(b.size, dtype=bool) if cfg.bootstrap_terminal
                     else np.asarray(terminated, dtype=bool))
        if self.traces is not None:
            return self._update_traced(feats, q_s, actions, rewards, feats_next, q_next,
                                       no_future, active, cut)
        if (rewards.dtype == np.float64 and rewards.flags.c_contiguous
                and feats.stack is not None and feats_next.stack is not None
                and feats.stack.shape == feats_next.stack.shape
                and feats.stack.shape[1] == b.size):
            # Every level of every learner in one fused kernel, the same arithmetic in the
            # same order (test_table_kernels).
            fused = table_kernels.reuse_step(
                q_s, q_next, actions, rewards, no_future,
                self._everyone if active is None else active, cfg.gamma,
                cfg.operator, cfg.gap_kappa, self._step, feats.stack, feats_next.stack,
                self._tables, self._n_rows, self._hashed, self.level_of)
            if fused is not None:
                return StepResult(*fused)
        delta = self._td_error(feats, q_s, actions, rewards, feats_next, q_next, no_future,
                               active)
        step = self._step * delta
        q_s_after = q_s.copy()
        q_next_after = q_next.copy()
        for j, level in enumerate(self.levels):
            sel = np.flatnonzero((self.level_of == j) & (delta != 0.0))
            if sel.size == 0:
                continue
            # Only the current level learns: the sources below it stay frozen (Eq. 4.1).
            ts, tn = feats.tiles[j][sel], feats_next.tiles[j][sel]
            level.add(sel, ts, actions[sel], step[sel])
            self_overlap = _overlap(ts, ts, level.coder.hashed)
            q_s_after[sel, actions[sel]] += step[sel] * self_overlap
            q_next_after[sel, actions[sel]] += step[sel] * _overlap(ts, tn, level.coder.hashed)
        unchanged = np.argmax(q_s, axis=1) == np.argmax(q_s_after, axis=1)
        return StepResult(delta, q_next_after, unchanged)

    def _td_error(self, feats: Features, q_s: np.ndarray, actions: np.ndarray,
                  rewards: np.ndarray, feats_next: Features, q_next: np.ndarray,
                  no_future: np.ndarray, active: np.ndarray | None) -> np.ndarray:
        """delta (B,) of the configured operator (0 for inactive learners)."""
        b = self._all
        cfg = self.q_cfg
        v_next = q_next.max(axis=1)
        if cfg.operator == 'consistent':
            # s' indistinguishable from s (the same rows at every level in use): the action
            # taken is taken again, so its own value is the future, not the best action's.
            same = np.ones(b.size, dtype=bool)
            for ts, tn in zip(feats.tiles, feats_next.tiles, strict=True):
                same &= (ts == tn).all(axis=1)
            v_next = np.where(same, q_next[b, actions], v_next)
        # The text: a terminal s' has no future. The author's code bootstraps from it anyway.
        future = np.where(no_future, 0.0, v_next)
        target = rewards + cfg.gamma * future
        if cfg.operator in ('al', 'pal'):
            q_sa = q_s[b, actions]
            al = target - cfg.gap_kappa * (q_s.max(axis=1) - q_sa)
            if cfg.operator == 'pal':
                gap_next = np.where(no_future, 0.0, q_next.max(axis=1) - q_next[b, actions])
                al = np.maximum(al, target - cfg.gap_kappa * gap_next)
            target = al
        delta: np.ndarray = target - q_s[b, actions]
        if active is not None:
            delta = np.where(active, delta, 0.0)
        return delta

    def _update_traced(self, feats: Features, q_s: np.ndarray, actions: np.ndarray,
                       rewards: np.ndarray, feats_next: Features, q_next: np.ndarray,
                       no_future: np.ndarray, active: np.ndarray | None,
                       cut: np.ndarray | None = None) -> StepResult:
        """Watkins's Q(lambda) on the current level of each learner (``q_cfg.traces``).

        ``q_s`` must be the values the actions were selected from: an action whose value is
        below the maximum was exploratory, and cuts the learner's trace before this step's
        (the author's code cuts after the step, when it picks the next action: the same).
        Ties count as greedy (the author's code compares with the first maximum only; with
        its random initial values ties do not occur)."""
        assert self.traces is not None
        delta = self._td_error(feats, q_s, actions, rewards, feats_next, q_next, no_future,
                               active)
        b = self._all
        live = np.ones(b.size, dtype=bool) if active is None else np.asarray(active, bool)
        if cut is None:
            cut = q_s[b, actions] < q_s.max(axis=1)
        step = self._step * delta
        for j, level in enumerate(self.levels):
            sel = np.flatnonzero((self.level_of == j) & live)
            if sel.size:
                self.traces.step(level, sel, cut[sel], feats.tiles[j][sel], actions[sel],
                                 step[sel])
        # Many rows moved: look the values up again rather than track overlaps.
        q_s_after = self.q_values(feats)
        unchanged = np.argmax(q_s, axis=1) == np.argmax(q_s_after, axis=1)
        return StepResult(delta, self.q_values(feats_next), unchanged)

    def clear_traces(self, learners: np.ndarray | None = None) -> None:
        """Forget the eligibility traces of ``learners`` (all if None): a new episode starts
        with none. A no-op without traces."""
        if self.traces is not None:
            self.traces.clear(self._all if learners is None else learners)

    def end_episodes(self, mask: np.ndarray, unchanged_fraction: np.ndarray) -> np.ndarray:
        """Bookkeeping after the learners in ``mask`` ended an episode; returns who moved up.

        Fixed-level agents (Q-learning, DRRL) never move.
        """
        if self.traces is not None:
            self.traces.clear(mask)
        self.episodes_in_level[mask] += 1
        return np.zeros(self.num_learners, dtype=bool)

    # --- persistence ------------------------------------------------------------------------

    def extra_state(self) -> dict[str, np.ndarray]:
        """Arrays besides the weights that a checkpoint must keep (none here)."""
        return {}

    def load_extra_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`extra_state` from a checkpoint (nothing here)."""

    def freeze(self, learners: np.ndarray, j: int) -> None:
        """Level ``j`` of ``learners`` becomes a frozen source (the learners moved above it)."""
        self.levels[j].forget_untouched(learners)

    def tiles_visited(self) -> np.ndarray:
        """Per learner, number of weight rows (tiles) of the current level ever updated (with
        random initial weights: ever looked up)."""
        counts = np.zeros(self.num_learners, dtype=np.int64)
        for j, level in enumerate(self.levels):
            sel = self.level_of == j
            if not sel.any():
                continue
            if level.touched is not None:
                counts[sel] = np.count_nonzero(level.touched[sel], axis=1)
            else:
                counts[sel] = np.count_nonzero(np.any(level.weights[sel] != 0, axis=2), axis=1)
        return counts


class QLearningAgent(ReuseAgent):
    """Q-learning in the full state space (Alg. 1): one level over the identity projection."""

    kind = 'q'

    def __init__(self, spec: DomainSpec, cfg: QLearningConfig, num_learners: int = 1,
                 seed: int = 0) -> None:
        reducer = IdentityReducer(low=spec.state_low, high=spec.state_high)
        reducer.fit(np.stack([spec.state_low, spec.state_high]))
        super().__init__(spec, cfg, reducer, [spec.n_states], num_learners, seed)
        self.cfg = cfg


class DRRLAgent(ReuseAgent):
    """DRRL (Alg. 3): Q-learning in one fixed d-dimensional projection."""

    kind = 'drrl'

    def __init__(self, spec: DomainSpec, cfg: DRRLConfig, reducer: Reducer | Sequence[Reducer],
                 num_learners: int = 1, seed: int = 0) -> None:
        super().__init__(spec, cfg.q, reducer, [cfg.d], num_learners, seed,
                         level_box=cfg.level_box, level_intervals=cfg.level_intervals)
        self.cfg = cfg


class IDRRLAgent(ReuseAgent):
    """IDRRL (Alg. 4): levels d = start_dim..n, moving up on the 90% convergence test."""

    kind = 'idrrl'

    def __init__(self, spec: DomainSpec, cfg: IDRRLConfig, reducer: Reducer | Sequence[Reducer],
                 num_learners: int = 1, seed: int = 0) -> None:
        n = spec.n_states
        if cfg.start_dim > n:
            msg = f'start_dim = {cfg.start_dim} is out of range: expected 1..{n} for {spec.name}'
            raise ConfigError(msg)
        r_max = spec.r_max if cfg.r_max is None else cfg.r_max
        super().__init__(spec, cfg.q, reducer, list(range(cfg.start_dim, n + 1)),
                         num_learners, seed, r_max, raw_top=cfg.top_level == 'raw',
                         level_box=cfg.level_box, level_intervals=cfg.level_intervals)
        self.cfg = cfg
        # Consecutive counting episodes in the current level (the switching test's streak).
        self._streak = np.zeros(num_learners, dtype=np.int64)
        # Plateau rule state (cfg.plateau_window > 0), per learner, reset at each rise: the
        # running episode return (the rewards the agent learned from), the last window of
        # returns in this level, the best windowed mean and the episodes since it improved.
        # Saved in checkpoints (:meth:`extra_state`), so a resumed run switches when the
        # uninterrupted one would.
        b, w = self.num_learners, max(cfg.plateau_window, 1)
        self._ep_return = np.zeros(b)
        self._window = np.zeros((b, w))
        self._best_window_mean = np.full(b, -np.inf)
        self._since_best = np.zeros(b, dtype=np.int64)

    def extra_state(self) -> dict[str, np.ndarray]:
        """The plateau rule's bookkeeping, for checkpoints."""
        out = {'plateau.ep_return': self._ep_return, 'plateau.window': self._window,
               'plateau.best_window_mean': self._best_window_mean,
               'plateau.since_best': self._since_best, 'switch.streak': self._streak}
        for j, level in enumerate(self.levels):
            if level.touched is not None:
                out[f'init.touched{j}'] = level.touched
        return out

    def load_extra_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`extra_state`; keys it lacks keep their fresh values."""
        for key, current in self.extra_state().items():
            if key not in state:
                continue  # a checkpoint written before this state was saved
            value = np.asarray(state[key])
            if value.shape != current.shape:
                msg = f'{key} has shape {value.shape}, expected {current.shape}'
                raise ValueError(msg)
            current[...] = value

    def _learned(self, rewards: np.ndarray, active: np.ndarray | None) -> None:
        """Sum the episode return for the plateau rule."""
        if self.cfg.plateau_window > 0:
            self._ep_return += rewards if active is None else np.where(active, rewards, 0.0)

    def _plateaued(self, mask: np.ndarray) -> np.ndarray:
        """Record the episodes just ended in ``mask``; who has levelled off (plateau rule)."""
        w = self.cfg.plateau_window
        idx = np.flatnonzero(mask)
        # episodes_in_level already counts the episode just ended: slot (count - 1) % w.
        slot = (self.episodes_in_level[idx] - 1) % w
        self._window[idx, slot] = self._ep_return[idx]
        self._ep_return[idx] = 0.0
        full = idx[self.episodes_in_level[idx] >= w]
        mean = self._window[full].mean(axis=1)
        best = self._best_window_mean[full]
        seen = np.isfinite(best)
        bar = np.where(seen, best + self.cfg.plateau_tolerance * np.abs(np.where(seen, best, 0)),
                       -np.inf)
        better = ~seen | (mean > bar)
        self._since_best[full] = np.where(better, 0, self._since_best[full] + 1)
        self._best_window_mean[full] = np.where(better, mean, best)
        out = np.zeros(self.num_learners, dtype=bool)
        out[full] = self._since_best[full] >= self.cfg.plateau_patience
        return out

    def end_episodes(self, mask: np.ndarray, unchanged_fraction: np.ndarray) -> np.ndarray:
        """Apply Alg. 4 lines 23-25 (plus the min/max episode guards) to learners in ``mask``.

        With ``cfg.plateau_window > 0`` the convergence test also needs the plateau rule
        (:class:`~idrrl_learner.config.IDRRLConfig`); ``max_episodes_per_dim`` still forces.
        """
        cfg = self.cfg
        if self.traces is not None:
            self.traces.clear(mask)  # and so also of every learner that moves up
        self.episodes_in_level[mask] += 1
        k = self.episodes_in_level
        d = self.current_dim
        passed = (unchanged_fraction > cfg.convergence_threshold if cfg.convergence_strict
                  else unchanged_fraction >= cfg.convergence_threshold)
        if cfg.plateau_window > 0:
            passed = passed & self._plateaued(mask)
        counts = passed | ((cfg.count_cap > 0) & (k > cfg.count_cap))
        counts &= (k > cfg.min_episodes_factor * d) & (k >= cfg.min_episodes_per_dim)
        self._streak[mask] = np.where(counts[mask], self._streak[mask] + 1, 0)
        forced = (cfg.max_episodes_per_dim > 0) & (k >= cfg.max_episodes_per_dim)
        can_rise = self.level_of < len(self.levels) - 1
        rise: np.ndarray = mask & can_rise & ((self._streak >= cfg.streak) | forced)
        for j in np.unique(self.level_of[rise]):
            self.freeze(np.flatnonzero(rise & (self.level_of == j)), int(j))
        self.level_of[rise] += 1
        self.episodes_in_level[rise] = 0
        self._streak[rise] = 0
        self._best_window_mean[rise] = -np.inf
        self._since_best[rise] = 0
        return rise
