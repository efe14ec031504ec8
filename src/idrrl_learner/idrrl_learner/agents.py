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

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from idrrl_learner.config import DRRLConfig, IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.errors import ConfigError
from idrrl_learner.reducers import IdentityReducer, Reducer
from idrrl_learner.tilecoding import TileCoder
from idrrl_learner.validation import as_states


class Features(NamedTuple):
    """Active tiles of a batch of states: one (B, T) index array per computed level."""

    tiles: tuple[np.ndarray, ...]


class StepResult(NamedTuple):
    """What one learning step tells the caller."""

    td_error: np.ndarray        # (B,) delta of the update (0 for inactive learners)
    q_next: np.ndarray          # (B, A) Q(s', .) after the update, for the next action
    greedy_unchanged: np.ndarray  # (B,) bool: greedy action at s unchanged by the update


class Level:
    """One tile-coded Q-function for B learners over a ``dim``-dimensional input box."""

    def __init__(self, dim: int, low: np.ndarray, high: np.ndarray, n_actions: int,
                 cfg: TileCodingConfig, num_learners: int) -> None:
        self.dim = dim
        self.coder = TileCoder(low, high, cfg)
        self.n_actions = n_actions
        self.weights = np.empty((num_learners, self.coder.n_rows, n_actions),
                                dtype=np.dtype(cfg.weight_dtype))
        # Write every page now: np.zeros maps pages lazily, and the first touch of each page
        # during learning then costs a page fault inside the hot loop (measured: ~20x slower
        # updates in the first episodes).
        self.weights.fill(0.0)
        # Flat view: row r of learner b is flat row b * n_rows + r.
        self._flat = self.weights.reshape(-1, n_actions)
        self._flat1d = self.weights.reshape(-1)
        self._row_base = (np.arange(num_learners, dtype=np.int64) * self.coder.n_rows)[:, None]

    def q(self, tiles: np.ndarray, learners: np.ndarray | None = None) -> np.ndarray:
        """Q-values (B', A) of the learners ``learners`` (all if None) at their tiles."""
        base = self._row_base if learners is None else self._row_base[learners]
        return self._flat[tiles + base].sum(axis=1, dtype=np.float64)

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


def _overlap(tiles_a: np.ndarray, tiles_b: np.ndarray, hashed: bool) -> np.ndarray:
    """Per learner, how many (tiling, tiling') pairs of two tile sets share a weight row.

    An update of ``step`` at tiles_a changes Q at tiles_b by ``step * overlap`` for the
    updated action. Densely numbered tilings never share rows across tilings.
    """
    if not hashed:
        return (tiles_a == tiles_b).sum(axis=1)
    return (tiles_a[:, :, None] == tiles_b[:, None, :]).sum(axis=(1, 2))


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
                 seed: int = 0, r_max: float = 0.0) -> None:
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
        self._batched_affine = (
            (np.stack([m[0] for m in maps]), np.stack([m[1] for m in maps]))
            if maps and all(m is not None for m in maps) else None)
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
        bounds = [r.code_bounds(self.dims[-1]) for r in reducers]
        low = np.stack([b[0] for b in bounds]) if len(bounds) > 1 else bounds[0][0]
        high = np.stack([b[1] for b in bounds]) if len(bounds) > 1 else bounds[0][1]
        self.levels = [Level(d, low[..., :d], high[..., :d], spec.n_actions, q_cfg.tiles,
                             num_learners) for d in self.dims]
        self.level_of = np.zeros(num_learners, dtype=np.int64)
        self.episodes_in_level = np.zeros(num_learners, dtype=np.int64)
        self._step = q_cfg.alpha / q_cfg.tiles.n_tilings
        self._all = np.arange(num_learners)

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
            return np.matmul((states - offset)[:, None, :], matrix)[:, 0, :d]
        if self._batched_encoder is not None:
            return self._batched_encoder(states)[:, :d]
        return np.stack([r.transform_unchecked(states[b], d)
                         for b, r in enumerate(self.reducers)])

    def features(self, states: np.ndarray) -> Features:
        """Tiles of every level up to the highest current one; ``states`` is (B, n), trusted."""
        top = int(self.level_of.max())
        codes = self.codes(states, self.dims[top])
        return Features(tuple(self.levels[j].coder.indices(codes[:, :self.dims[j]])
                              for j in range(top + 1)))

    def q_values(self, feats: Features) -> np.ndarray:
        """Combined Q(s, .) of Eq. 4.1 for every learner, shape (B, A)."""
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
        best = q == q.max(axis=1, keepdims=True)
        greedy = np.argmax(self.rng.random(q.shape) * best, axis=1)
        if eps <= 0.0:
            return greedy
        explore = self.rng.random(q.shape[0]) < eps
        random_a = self.rng.integers(0, q.shape[1], size=q.shape[0])
        return np.where(explore, random_a, greedy)

    def act_one(self, state: np.ndarray, epsilon: float | None = None) -> int:
        """Single-learner decision: validate one state, return an action (B must be 1)."""
        if self.num_learners != 1:
            msg = f'act_one needs num_learners = 1, this agent has {self.num_learners}'
            raise ConfigError(msg)
        s = as_states(state, self.spec.n_states).reshape(1, -1)
        return int(self.select(self.q_values(self.features(s)), epsilon)[0])

    # --- learning -------------------------------------------------------------------------

    def update(self, feats: Features, q_s: np.ndarray, actions: np.ndarray,
               rewards: np.ndarray, feats_next: Features, q_next: np.ndarray,
               terminated: np.ndarray, active: np.ndarray | None = None) -> StepResult:
        """One Q-learning step (Alg. 1 lines 10-12) on the current level of each learner.

        ``q_s`` and ``q_next`` are the combined values at s and s' before the update. A
        terminal s' has no future: the target is r alone. A truncated episode (step limit)
        is not terminal: s' is a real state and is bootstrapped from, so callers pass
        ``terminated`` only, never ``terminated | truncated``.
        """
        b = self._all
        future = np.where(terminated, 0.0, q_next.max(axis=1))
        delta = rewards + self.q_cfg.gamma * future - q_s[b, actions]
        if active is not None:
            delta = np.where(active, delta, 0.0)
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

    def end_episodes(self, mask: np.ndarray, unchanged_fraction: np.ndarray) -> np.ndarray:
        """Bookkeeping after the learners in ``mask`` ended an episode; returns who moved up.

        Fixed-level agents (Q-learning, DRRL) never move.
        """
        self.episodes_in_level[mask] += 1
        return np.zeros(self.num_learners, dtype=bool)

    # --- persistence ------------------------------------------------------------------------

    def extra_state(self) -> dict[str, np.ndarray]:
        """Arrays besides the weights that a checkpoint must keep (none here)."""
        return {}

    def load_extra_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`extra_state` from a checkpoint (nothing here)."""

    def tiles_visited(self) -> np.ndarray:
        """Per learner, number of weight rows (tiles) of the current level ever updated."""
        counts = np.zeros(self.num_learners, dtype=np.int64)
        for j, level in enumerate(self.levels):
            sel = self.level_of == j
            if sel.any():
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
        super().__init__(spec, cfg.q, reducer, [cfg.d], num_learners, seed)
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
                         num_learners, seed, r_max)
        self.cfg = cfg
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
        return {'plateau.ep_return': self._ep_return, 'plateau.window': self._window,
                'plateau.best_window_mean': self._best_window_mean,
                'plateau.since_best': self._since_best}

    def load_extra_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`extra_state`; keys it lacks keep their fresh values."""
        for key, current in self.extra_state().items():
            if key not in state:
                continue  # a checkpoint written before the plateau state was saved
            value = np.asarray(state[key])
            if value.shape != current.shape:
                msg = f'{key} has shape {value.shape}, expected {current.shape}'
                raise ValueError(msg)
            current[...] = value

    def update(self, feats: Features, q_s: np.ndarray, actions: np.ndarray,
               rewards: np.ndarray, feats_next: Features, q_next: np.ndarray,
               terminated: np.ndarray, active: np.ndarray | None = None) -> StepResult:
        """:meth:`ReuseAgent.update`, also summing the episode return for the plateau rule."""
        res = super().update(feats, q_s, actions, rewards, feats_next, q_next, terminated,
                             active)
        if self.cfg.plateau_window > 0:
            self._ep_return += rewards if active is None else np.where(active, rewards, 0.0)
        return res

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
        self.episodes_in_level[mask] += 1
        enough = self.episodes_in_level >= self.cfg.min_episodes_per_dim
        converged = unchanged_fraction >= self.cfg.convergence_threshold
        if self.cfg.plateau_window > 0:
            converged = converged & self._plateaued(mask)
        forced = (self.cfg.max_episodes_per_dim > 0) & (
            self.episodes_in_level >= self.cfg.max_episodes_per_dim)
        can_rise = self.level_of < len(self.levels) - 1
        rise = mask & can_rise & ((enough & converged) | forced)
        self.level_of[rise] += 1
        self.episodes_in_level[rise] = 0
        self._best_window_mean[rise] = -np.inf
        self._since_best[rise] = 0
        return rise
