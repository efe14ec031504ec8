"""Tile coding (CMAC) per Alg. 2 of the thesis, vectorised over batches of states.

A state is normalised to [0, 1] per variable using its box, multiplied by the number of
intervals (``1 / g`` for the generalisation factor g), and mapped to one active tile in each of
``n_tilings`` tilings. Tiling ``t`` is displaced along variable ``j`` by ``t * (2j + 1) / T``
of a tile (Sutton's asymmetric offsets; taken modulo a whole tile, which yields the same
partitions and keeps each variable at ``intervals + 1`` tile coordinates).

If every tile of every tiling fits in ``memory_size`` rows, tiles are numbered densely (no
collisions). Otherwise, as in 12-dimensional spaces with 8^12 tiles per tiling, the tile
coordinates are hashed into ``memory_size`` rows with a seeded 64-bit mixing hash; distinct
tiles may then share a row (a collision), which tile coding tolerates as extra
generalisation.

With ``widths`` (:class:`~idrrl_learner.config.TileCodingConfig`) the tiles have those absolute
sizes from the origin instead, over an unbounded space (the thesis author's arm tiling), and are
always hashed.

Each row holds one weight per action, so the values of all actions in a state cost one gather.
"""

from __future__ import annotations

import numpy as np

from idrrl_learner import table_kernels
from idrrl_learner.config import TileCodingConfig
from idrrl_learner.errors import ConfigError

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


class TileCoder:
    """Maps states of a ``dims``-dimensional box to ``n_tilings`` row indices each.

    Args:
        low: Lower corner of the box the states live in (values below are clipped); shape
            (dims,), or (learners, dims) for one box per learner of a batch (the tilings and
            the weight-row numbering are the same for every learner).
        high: Upper corner (values above are clipped), same shape as ``low``.
        cfg: Tiling parameters.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, cfg: TileCodingConfig) -> None:
        low = np.asarray(low, dtype=np.float64)
        high = np.asarray(high, dtype=np.float64)
        if (low.shape != high.shape or low.ndim not in (1, 2) or low.size == 0):
            msg = (f'box corners must be equal-shape non-empty (dims,) or (learners, dims) '
                   f'arrays, got {low.shape} and {high.shape}')
            raise ConfigError(msg)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
            msg = f'box must be finite with high > low, got low={low} high={high}'
            raise ConfigError(msg)
        self.cfg = cfg
        self.dims = int(low.shape[-1])
        widths = cfg.width_values()
        if widths and len(widths) != self.dims:
            msg = (f'tile widths {cfg.widths!r} give {len(widths)} widths for a '
                   f'{self.dims}-dimensional state: give one per state variable')
            raise ConfigError(msg)
        # Absolute widths: tiles of those sizes from the origin over an unbounded space
        # (nothing clipped; the box is not used), always hashed.
        self.unbounded = bool(widths)
        if self.unbounded:
            self.low = np.zeros(self.dims)
            self.scale = 1.0 / np.asarray(widths)
        else:
            self.low = low
            self.scale = cfg.intervals / (high - low)
        self._stacks: dict[int, CoderStack] = {}
        t = np.arange(cfg.n_tilings, dtype=np.int64)[:, None]
        j = np.arange(self.dims, dtype=np.int64)[None, :]
        self._offsets = (t * (2 * j + 1)) % cfg.n_tilings  # (T, D), in 1/T of a tile
        side = cfg.intervals + 1
        tiles_per_tiling = side ** self.dims
        self.hashed = self.unbounded or tiles_per_tiling * cfg.n_tilings > cfg.memory_size
        if self.hashed:
            self.n_rows = int(cfg.memory_size)
            rng = np.random.default_rng(np.random.SeedSequence([cfg.hash_seed, self.dims]))
            mult = rng.integers(1, 2**63, size=self.dims + 1, dtype=np.uint64) | np.uint64(1)
            self._hash_mult = mult[:-1]
            self._tiling_salt = (np.arange(cfg.n_tilings, dtype=np.uint64) * mult[-1])
        else:
            self.n_rows = int(tiles_per_tiling * cfg.n_tilings)
            self._strides = side ** np.arange(self.dims, dtype=np.int64)
            self._tiling_base = np.arange(cfg.n_tilings, dtype=np.int64) * tiles_per_tiling

    def __setstate__(self, state: dict[str, object]) -> None:
        # A coder pickled before the one-level stacks (a resumable snapshot of an earlier
        # version) kept broadcast views instead.
        state.pop('_broadcast', None)
        self.__dict__.update(state)
        self.__dict__.setdefault('_stacks', {})

    def tile_keys(self, states: np.ndarray) -> np.ndarray:
        """The exact tiles of states (..., D): ``(..., T, D + 1)`` int64 rows (tiling, coords).

        Two states share a tile of a tiling exactly when these rows are equal; a hashed coder
        maps distinct rows to one weight row when they collide (:func:`collision_rate`).
        """
        coords = self._coords(states)
        t = np.broadcast_to(np.arange(self.cfg.n_tilings, dtype=np.int64)[:, None],
                            coords.shape[:-1] + (1,))
        return np.concatenate([t, coords], axis=-1)

    def indices(self, states: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Row index of the active tile in each tiling: shape ``states.shape[:-1] + (T,)``.

        ``states`` must already be validated (finite, right width): this is the hot path.
        A batch (B, D) of float64 states goes through the compiled loop of
        :class:`CoderStack` when numba imports: the same rows, bit for bit (tested), in one
        pass instead of a dozen numpy calls (at B = 1 the dense numpy path cost 35-60 us, the
        loop ~2 us). ``out`` (B, T) int64, C-contiguous, receives the rows (a level's slot of
        the agent's stacked tiles).
        """
        if (states.ndim == 2 and states.dtype == np.float64 and table_kernels.available()
                and (out is None or out.flags.c_contiguous)):
            n = states.shape[0]
            # This coder as a one-level stack for batches of n states (the packed box of n
            # rows made once per batch size): the agent's stacked rows and these are one loop.
            stack = self._stacks.get(n)
            if stack is None:
                stack = self._stacks[n] = CoderStack([self], [True], n)
            rows3 = (np.empty((1, n, self.cfg.n_tilings), dtype=np.int64) if out is None
                     else out.reshape(1, n, self.cfg.n_tilings))
            if stack.rows(states, states, rows3):
                return rows3[0] if out is None else out
        coords = self._coords(states)
        rows: np.ndarray = (coords @ self._strides + self._tiling_base if not self.hashed
                            else self._hashed_rows(coords, self._tiling_salt))
        if out is not None:
            out[...] = rows
            return out
        return rows

    def _coords(self, states: np.ndarray) -> np.ndarray:
        """Tile coordinates (..., T, D) of states (..., D)."""
        u = (states - self.low) * self.scale
        if not self.unbounded:
            np.clip(u, 0.0, float(self.cfg.intervals), out=u)
        q = np.floor(u * self.cfg.n_tilings).astype(np.int64)  # (..., D) in 1/T tiles
        # Floor division: negative coordinates of an unbounded coder tile like positive ones.
        coords: np.ndarray = (q[..., None, :] + self._offsets) // self.cfg.n_tilings
        return coords

    def _hashed_rows(self, coords: np.ndarray, salt: np.ndarray) -> np.ndarray:
        """Row of each tile (coords (..., D), salt of its tiling broadcast to (...))."""
        # Negative coords wrap mod 2^64.
        h: np.ndarray = coords.astype(np.uint64) * self._hash_mult
        h = h.sum(axis=-1, dtype=np.uint64) + salt
        # splitmix64-style finaliser: spreads nearby tile coordinates over the table
        h ^= h >> np.uint64(30)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(27)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(31)
        rows: np.ndarray = (h % np.uint64(self.n_rows)).astype(np.int64)
        return rows


class CoderStack:
    """The tile coders of an agent's levels packed for one compiled call per batch of states.

    A step of a single learner at d = n = 12 looked its rows up level by level: twelve
    compiled calls of a few microseconds of argument checking each, for a few hundred
    nanoseconds of work. :meth:`rows` does every level at once with each coder's own numbers
    (box, scale, offsets, hash), so the rows are those of :meth:`TileCoder.indices` (tested).

    Args:
        coders: One coder per level, all with the same number of tilings.
        raw: Per level, whether it reads the raw state instead of the codes.
        num_learners: B; a coder's box of shape (dims,) is shared by every learner.
    """

    def __init__(self, coders: list[TileCoder], raw: list[bool], num_learners: int) -> None:
        tilings = {c.cfg.n_tilings for c in coders}
        if len(tilings) != 1 or len(raw) != len(coders):
            msg = (f'a coder stack needs one raw flag per coder and one number of tilings, '
                   f'got {len(raw)} flags for {len(coders)} coders and tilings {tilings}')
            raise ConfigError(msg)
        n_levels, t, b = len(coders), tilings.pop(), num_learners
        width = max(c.dims for c in coders)
        offsets = np.zeros((n_levels, t, width), dtype=np.int64)
        strides = np.zeros((n_levels, width), dtype=np.int64)
        tiling_base = np.zeros((n_levels, t), dtype=np.int64)
        low = np.zeros((n_levels, b, width))
        scale = np.zeros((n_levels, b, width))
        mult = np.zeros((n_levels, width), dtype=np.uint64)
        salt = np.zeros((n_levels, t), dtype=np.uint64)
        for j, c in enumerate(coders):
            d = c.dims
            low[j, :, :d] = c.low
            scale[j, :, :d] = c.scale
            offsets[j, :, :d] = c._offsets
            if c.hashed:
                mult[j, :d] = c._hash_mult
                salt[j] = c._tiling_salt
            else:
                strides[j, :d] = c._strides
                tiling_base[j] = c._tiling_base
        # Three flat arrays (the layout table_kernels._stack_rows_loops unpacks): a compiled
        # call checks each argument's type, ~0.3 us apiece, so fewer arguments are cheaper.
        self.ints = np.concatenate([
            [n_levels, t, width, b], np.asarray(raw, dtype=np.int64),
            [c.dims for c in coders], [int(c.hashed) for c in coders],
            [int(not c.unbounded) for c in coders], [c.n_rows for c in coders],
            offsets.ravel(), strides.ravel(), tiling_base.ravel()]).astype(np.int64)
        self.floats = np.concatenate([[float(c.cfg.intervals) for c in coders], low.ravel(),
                                      scale.ravel()])
        self.uints = np.concatenate([mult.ravel(), salt.ravel()]).astype(np.uint64)

    def rows(self, codes: np.ndarray, states: np.ndarray, out: np.ndarray) -> bool:
        """Rows (levels, B, T) of levels ``0..len(out) - 1`` into ``out`` (int64,
        C-contiguous); float64 ``codes`` (B, >= the highest reduced level's d) and ``states``
        (B, n). False without numba (the caller then asks each coder)."""
        return table_kernels.stack_rows(codes, states, self.ints, self.floats, self.uints, out)


def collision_rate(coder: TileCoder, states: np.ndarray) -> tuple[float, int]:
    """Share of the distinct tiles of ``states`` (N, D) that share a weight row with another.

    Returns ``(rate, distinct tiles)``; a densely numbered coder has rate 0 by construction.
    Measured on the tiles the states touch, i.e. on what a learner that visited them stored.
    """
    keys = coder.tile_keys(np.asarray(states, dtype=np.float64)).reshape(-1, coder.dims + 1)
    uniq = np.unique(keys, axis=0)
    if not coder.hashed or uniq.shape[0] == 0:
        return 0.0, int(uniq.shape[0])
    # The coder's own hash, so the rows are exactly those indices() gives these tiles.
    rows = coder._hashed_rows(uniq[:, 1:], coder._tiling_salt[uniq[:, 0]])
    _, inverse, counts = np.unique(rows, return_inverse=True, return_counts=True)
    shared = counts[inverse] > 1
    return float(shared.mean()), int(uniq.shape[0])
