"""Tile coding (Alg. 2): dense numbering, generalisation, clipping, hashing, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from idrrl_learner.config import TileCodingConfig
from idrrl_learner.errors import ConfigError
from idrrl_learner.tilecoding import TileCoder


def coder(dims: int, n_tilings: int = 16, intervals: int = 10, low: float = 0.0,
          high: float = 1.0, **kw: int) -> TileCoder:
    cfg = TileCodingConfig(n_tilings=n_tilings, intervals=intervals, **kw)
    return TileCoder(np.full(dims, low), np.full(dims, high), cfg)


def shared(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Number of tilings in which two (batches of) states have the same active tile."""
    return (a == b).sum(axis=-1)


# --- dense numbering --------------------------------------------------------------------------

@pytest.mark.parametrize(('dims', 'n_tilings', 'intervals'), [(1, 16, 10), (2, 8, 4), (4, 16, 10)])
def test_dense_indices_are_in_range_and_each_tiling_has_its_own_block(
        dims: int, n_tilings: int, intervals: int) -> None:
    tc = coder(dims, n_tilings, intervals)
    tiles_per_tiling = (intervals + 1) ** dims
    assert not tc.hashed
    assert tc.n_rows == tiles_per_tiling * n_tilings
    states = np.random.default_rng(0).uniform(0.0, 1.0, size=(2000, dims))
    idx = tc.indices(states)
    # Exactly one active tile per tiling: one index per (state, tiling).
    assert idx.shape == (2000, n_tilings)
    assert idx.dtype == np.int64
    assert idx.min() >= 0 and idx.max() < tc.n_rows
    # Tiling t owns rows [t * tiles_per_tiling, (t + 1) * tiles_per_tiling): no two tilings
    # ever share a row, which the agent's exact post-update shortcut relies on.
    np.testing.assert_array_equal(idx // tiles_per_tiling,
                                  np.broadcast_to(np.arange(n_tilings), idx.shape))


def test_box_corners_reach_the_first_and_last_tile() -> None:
    tc = coder(2, n_tilings=4, intervals=3)
    first = tc.indices(np.array([0.0, 0.0]))
    last = tc.indices(np.array([1.0, 1.0]))
    side = 4
    np.testing.assert_array_equal(first, np.arange(4) * side**2)
    np.testing.assert_array_equal(last, np.arange(4) * side**2 + side**2 - 1)


def test_batch_shape_is_kept() -> None:
    tc = coder(3, n_tilings=8, intervals=5)
    states = np.random.default_rng(1).uniform(size=(4, 5, 3))
    idx = tc.indices(states)
    assert idx.shape == (4, 5, 8)
    np.testing.assert_array_equal(idx[2, 3], tc.indices(states[2, 3]))


def test_indices_do_not_modify_the_input() -> None:
    tc = coder(2)
    states = np.array([[-5.0, 0.5], [0.3, 7.0]])
    before = states.copy()
    tc.indices(states)
    np.testing.assert_array_equal(states, before)


# --- generalisation ---------------------------------------------------------------------------

def test_states_in_the_same_cell_of_every_tiling_get_identical_indices() -> None:
    tc = coder(4, n_tilings=16, intervals=10)
    rng = np.random.default_rng(2)
    # A cell of the finest grid (1/T of a tile) lies inside one tile of every tiling.
    cell = 1.0 / (10 * 16)
    corner = (rng.integers(0, 10 * 16, size=(500, 4)) + 0.25) * cell
    jitter = rng.uniform(0.0, 0.5 * cell, size=(500, 4))
    np.testing.assert_array_equal(tc.indices(corner), tc.indices(corner + jitter))


def test_states_more_than_one_tile_apart_share_no_tile() -> None:
    tc = coder(3, n_tilings=16, intervals=10)
    rng = np.random.default_rng(3)
    a = rng.uniform(0.0, 0.85, size=(1000, 3))
    b = a.copy()
    axis = rng.integers(0, 3, size=1000)
    # 1.05 tile widths along one axis, the other axes identical.
    b[np.arange(1000), axis] += 0.105
    assert shared(tc.indices(a), tc.indices(b)).max() == 0


@pytest.mark.parametrize('n_tilings', [4, 8, 16])
def test_1d_offset_by_k_over_t_of_a_tile_shares_t_minus_k_tiles(n_tilings: int) -> None:
    tc = coder(1, n_tilings=n_tilings, intervals=10)
    quantum = 0.1 / n_tilings  # 1/T of a tile width
    rng = np.random.default_rng(4)
    # Mid-quantum starting points, so that the float arithmetic cannot land on a boundary.
    base = (rng.integers(0, 10 * n_tilings - n_tilings, size=200) + 0.5) * quantum
    for k in range(n_tilings + 1):
        n_shared = shared(tc.indices(base[:, None]), tc.indices(base[:, None] + k * quantum))
        np.testing.assert_array_equal(n_shared, n_tilings - k)


def test_shared_tiles_decrease_with_distance_in_4d() -> None:
    tc = coder(4, n_tilings=16, intervals=10)
    rng = np.random.default_rng(5)
    a = rng.uniform(0.2, 0.6, size=(3000, 4))
    direction = rng.normal(size=(3000, 4))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    fractions = []
    for dist in (0.0, 0.01, 0.025, 0.05, 0.075, 0.1):
        b = a + dist * direction
        fractions.append(shared(tc.indices(a), tc.indices(b)).mean() / 16)
    assert fractions[0] == 1.0
    assert all(x > y for x, y in zip(fractions, fractions[1:], strict=False))
    # A whole tile width apart along a random direction: almost nothing in common.
    assert fractions[-1] < 0.25


# --- clipping ---------------------------------------------------------------------------------

def test_states_outside_the_box_are_clipped_to_its_faces() -> None:
    low, high = np.array([-1.2, -0.07]), np.array([0.6, 0.07])
    tc = TileCoder(low, high, TileCodingConfig())
    inside = np.array([[-0.5, 0.01], [0.2, -0.03]])
    outside = inside.copy()
    outside[0, 0] = -40.0   # below the low face on x
    outside[1, 1] = 3.0     # above the high face on v
    clipped = inside.copy()
    clipped[0, 0] = -1.2
    clipped[1, 1] = 0.07
    np.testing.assert_array_equal(tc.indices(outside), tc.indices(clipped))
    assert tc.indices(np.array([1e9, -1e9])).max() < tc.n_rows
    assert tc.indices(np.array([-1e9, 1e9])).min() >= 0


# --- hashing ----------------------------------------------------------------------------------

def test_hashing_kicks_in_exactly_when_the_tiles_do_not_fit() -> None:
    exact = 11**3 * 16
    dense = coder(3, memory_size=exact)
    hashed = coder(3, memory_size=exact - 1)
    assert not dense.hashed and dense.n_rows == exact
    assert hashed.hashed and hashed.n_rows == exact - 1


def test_hashed_indices_are_in_range_and_deterministic_per_seed() -> None:
    states = np.random.default_rng(6).uniform(-1.0, 1.0, size=(2000, 12))
    a = coder(12, n_tilings=64, intervals=8, low=-1.0, memory_size=2**16, hash_seed=7)
    b = coder(12, n_tilings=64, intervals=8, low=-1.0, memory_size=2**16, hash_seed=7)
    c = coder(12, n_tilings=64, intervals=8, low=-1.0, memory_size=2**16, hash_seed=8)
    assert a.hashed and a.n_rows == 2**16
    ia, ib, ic = a.indices(states), b.indices(states), c.indices(states)
    assert ia.shape == (2000, 64)
    assert ia.min() >= 0 and ia.max() < 2**16
    np.testing.assert_array_equal(ia, ib)
    # Another seed is another hash: (almost) every index moves.
    assert (ia != ic).mean() > 0.99
    # Nearby states still share their tiles (hashing keeps the tiles, not just the rows).
    np.testing.assert_array_equal(a.indices(states + 1e-9), ia)


@pytest.mark.parametrize('memory', [2**20, 2**22])
def test_hash_collision_rate_in_12d_with_64_tilings_is_that_of_a_uniform_hash(
        memory: int) -> None:
    n_states, n_tilings = 3000, 64
    states = np.random.default_rng(7).uniform(-1.0, 1.0, size=(n_states, 12))
    kw = {'n_tilings': n_tilings, 'intervals': 8, 'low': -1.0}
    # The same tiles numbered densely (9^12 * 64 fits int64) identify each distinct tile.
    exact = coder(12, memory_size=2**62, **kw)
    hashed = coder(12, memory_size=memory, **kw)
    assert not exact.hashed and hashed.hashed
    tile_id = exact.indices(states).reshape(-1)
    row = hashed.indices(states).reshape(-1)
    tile_id, first = np.unique(tile_id, return_index=True)
    row = row[first]
    m = tile_id.size                       # distinct tiles touched
    _, inverse, counts = np.unique(row, return_inverse=True, return_counts=True)
    collided = (counts[inverse] > 1).mean()   # fraction of tiles that share their row
    uniform = 1.0 - (1.0 - 1.0 / memory) ** (m - 1)   # an ideal uniform hash
    # Measured (state seeds 7, 8, 9): 192,000 distinct tiles; 2^20 rows: 0.1677 / 0.1675 /
    # 0.1657 against 0.1673 ideal; 2^22 rows: 0.0437 / 0.0453 / 0.0443 against 0.0447 ideal
    # (ratio 0.98-1.01). The bound allows 10% over the ideal rate and fails a clustering hash.
    assert m > 0.99 * n_states * n_tilings
    assert collided < 1.10 * uniform
    if memory == 2**22:
        assert collided < 0.05


# --- bad input --------------------------------------------------------------------------------

@pytest.mark.parametrize(('low', 'high', 'match'), [
    ([0.0, 0.0], [1.0],
     r'box corners must be equal-shape non-empty .*, got \(2,\) and \(1,\)'),
    ([], [], r'box corners must be equal-shape non-empty'),
    ([0.0, 1.0], [1.0, 1.0], r'box must be finite with high > low'),
    ([0.0, 2.0], [1.0, 1.0], r'box must be finite with high > low'),
    ([0.0, -np.inf], [1.0, 1.0], r'box must be finite with high > low'),
    ([0.0, 0.0], [np.nan, 1.0], r'box must be finite with high > low'),
])
def test_bad_box_raises(low: list[float], high: list[float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TileCoder(np.array(low), np.array(high), TileCodingConfig())


@pytest.mark.parametrize(('kw', 'match'), [
    ({'n_tilings': 0}, r'n_tilings = 0 is invalid: expected a positive integer'),
    ({'intervals': -3}, r'intervals = -3 is invalid: expected a positive integer'),
    ({'n_tilings': 16, 'memory_size': 8}, r'memory_size = 8 is invalid: expected at least '
                                          r'n_tilings = 16'),
    ({'weight_dtype': 'float16'}, r"weight_dtype = 'float16' is invalid"),
])
def test_bad_tiling_config_raises(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TileCoder(np.zeros(2), np.ones(2), TileCodingConfig(**kw))  # type: ignore[arg-type]


# --- absolute widths (the thesis author's arm tiling) ------------------------------------------

def _width_coder(widths: str, n_tilings: int = 1, dims: int = 2) -> TileCoder:
    cfg = TileCodingConfig(n_tilings=n_tilings, intervals=4, widths=widths, memory_size=2**16)
    return TileCoder(np.full(dims, -1.0), np.full(dims, 1.0), cfg)


def test_widths_tile_from_the_origin_with_floor_on_both_sides() -> None:
    coder = _width_coder('0.025,0.5')
    assert coder.hashed and coder.unbounded
    keys = coder.tile_keys(np.array([[0.0125, 0.2], [0.026, 0.6], [-0.001, -0.2],
                                     [-0.0251, -0.5]]))
    # (tiling, coord of variable 0, coord of variable 1) for one tiling.
    np.testing.assert_array_equal(keys[:, 0, 1:], [[0, 0], [1, 1], [-1, -1], [-2, -1]])


def test_widths_do_not_clip_outside_the_box() -> None:
    """A box coder merges everything beyond its faces; absolute widths keep tiling."""
    far = np.array([[50.0, 0.0], [50.1, 0.0]])
    box = TileCoder(np.full(2, -1.0), np.full(2, 1.0),
                    TileCodingConfig(n_tilings=4, intervals=4, memory_size=2**16))
    assert np.array_equal(box.indices(far[:1]), box.indices(far[1:]))
    wide = _width_coder('0.025,0.025', n_tilings=4)
    shared = np.isin(wide.indices(far[:1]), wide.indices(far[1:])).sum()
    assert shared == 0
    assert wide.indices(far).max() < wide.n_rows and wide.indices(far).min() >= 0


def test_widths_give_t_offset_tilings_of_that_size() -> None:
    """With T tilings, states 1/T of a width apart share T - 1 tiles, a width apart none."""
    coder = _width_coder('0.1', n_tilings=8, dims=1)
    a = np.array([[0.0]])
    for k in range(9):
        b = np.array([[k * 0.1 / 8 + 1e-12]])
        shared = (coder.tile_keys(a) == coder.tile_keys(b)).all(axis=-1).sum()
        assert shared == 8 - k


def test_bad_widths_are_named() -> None:
    with pytest.raises(ConfigError, match=r"widths\[1\].*'x'"):
        TileCodingConfig(widths='0.1,x')
    with pytest.raises(ConfigError, match=r'widths\[0\]'):
        TileCodingConfig(widths='-0.1')
    with pytest.raises(ConfigError, match='3 widths for a 2-dimensional state'):
        _width_coder('0.1,0.1,0.1')


def test_widths_reach_q_learning_and_the_raw_top_level_only() -> None:
    from idrrl_learner.agents import IDRRLAgent, QLearningAgent
    from idrrl_learner.config import IDRRLConfig, QLearningConfig
    from idrrl_learner.domains import make_env
    from idrrl_learner.reducers import PCAReducer

    spec = make_env('mc3d').spec
    q = QLearningConfig(tiles=TileCodingConfig(n_tilings=4, intervals=4,
                                               widths='0.1,0.1,0.01,0.01', memory_size=2**12))
    agent = QLearningAgent(spec, q)
    assert agent.levels[0].coder.unbounded
    np.testing.assert_allclose(agent.levels[0].coder.scale, [10, 10, 100, 100])
    rng = np.random.default_rng(0)
    demos = rng.uniform(spec.state_low, spec.state_high, size=(200, 4))
    reducer = PCAReducer().fit(demos)
    cfg = IDRRLConfig(q=q, top_level='raw')
    idrrl = IDRRLAgent(spec, cfg, reducer)
    assert [lv.coder.unbounded for lv in idrrl.levels] == [False, False, False, True]
    text = IDRRLAgent(spec, IDRRLConfig(q=q), reducer)  # top level over codes: no widths
    assert not any(lv.coder.unbounded for lv in text.levels)


@pytest.mark.parametrize('widths', ['', '0.025,0.5,0.03125'])
def test_the_compiled_hashed_kernel_gives_the_numpy_rows_bit_for_bit(widths: str) -> None:
    """Hashed coders look their rows up in a compiled kernel when numba imports; it must be
    the numpy arithmetic exactly: in and outside the box, negative coordinates, one box per
    learner, non-contiguous input."""
    from idrrl_learner import table_kernels

    if not table_kernels.available():
        pytest.skip('numba is not installed: the numpy path is the only one')
    cfg = TileCodingConfig(n_tilings=16, intervals=7, widths=widths, memory_size=1021)
    rng = np.random.default_rng(3)
    low = rng.uniform(-1.0, 0.0, size=(5, 3))
    coder = TileCoder(low, low + rng.uniform(0.5, 2.0, size=(5, 3)), cfg)
    assert coder.hashed
    wide = rng.uniform(-4.0, 4.0, size=(5, 6))
    states = wide[:, ::2]  # a strided view
    got = coder.indices(states)
    want = coder._hashed_rows(coder._coords(states), coder._tiling_salt)
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.int64 and got.min() >= 0 and got.max() < 1021
