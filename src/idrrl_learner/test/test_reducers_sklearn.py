"""The project's PCA and sparse random projection against scikit-learn's, the author's library.

The learner keeps its own reducers for the per-step hot path (bench/encode_cost.py measures
scikit-learn's transform beside them); these tests pin that they compute what scikit-learn
computes, and that the author's "no centring" of the random projection changes no tile of the
code reading (its boxes are the projected corners of the state box, so a constant shift of
every code shifts the box with it).
"""

from __future__ import annotations

import numpy as np
import pytest

from idrrl_learner.agents import corner_box
from idrrl_learner.config import TileCodingConfig
from idrrl_learner.domains import make_vector_env
from idrrl_learner.reducers import PCAReducer, SparseRandomProjectionReducer
from idrrl_learner.tilecoding import TileCoder


def _states(n: int = 4, count: int = 3000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(count, n)) @ rng.normal(size=(n, n)) + rng.normal(size=n)


@pytest.mark.parametrize('n', [4, 6, 12])
def test_unstandardised_pca_equals_sklearn_pca_up_to_sign(n: int) -> None:
    from sklearn.decomposition import PCA

    x = _states(n)
    ours = PCAReducer(standardize=False).fit(x)
    theirs = PCA(n_components=n, svd_solver='full').fit(x)
    np.testing.assert_allclose(ours.explained_variance_ratio,
                               theirs.explained_variance_ratio_, rtol=1e-9, atol=1e-12)
    signs = np.sign(np.sum(ours.components * theirs.components_, axis=1))
    np.testing.assert_allclose(ours.components, signs[:, None] * theirs.components_,
                               atol=1e-9)
    np.testing.assert_allclose(ours.transform(x[:50], n),
                               theirs.transform(x[:50]) * signs, atol=1e-8)


def test_random_projection_has_sklearns_density_and_values() -> None:
    from sklearn.random_projection import SparseRandomProjection

    n = 16
    x = _states(n, 200)
    ours = SparseRandomProjectionReducer(seed=1, standardize=False).fit(x).matrix
    theirs = SparseRandomProjection(n_components=n, density=1 / np.sqrt(n),
                                    random_state=1).fit(x).components_.toarray()
    # Same distribution up to one constant scale: non-zeros +-c, density 1/sqrt(n).
    for m in (ours, theirs):
        nz = m[m != 0]
        assert np.allclose(np.abs(nz), np.abs(nz[0]))
    assert abs(np.mean(ours != 0) - 1 / np.sqrt(n)) < 0.08
    assert abs(np.mean(theirs != 0) - 1 / np.sqrt(n)) < 0.08


@pytest.mark.parametrize('kind', ['pca', 'random'])
def test_centring_changes_no_tile_over_the_corner_box(kind: str) -> None:
    spec = make_vector_env('mc3d-code', 1).spec
    x = np.random.default_rng(3).uniform(spec.state_low, spec.state_high, (2000, 4))
    red = (PCAReducer(standardize=False) if kind == 'pca'
           else SparseRandomProjectionReducer(seed=2, standardize=False)).fit(x)
    offset, matrix = red.affine()
    cfg = TileCodingConfig(n_tilings=32, intervals=4)
    for d in (1, 2, 3):
        low, high = corner_box(red, spec, d)
        centred = TileCoder(low, high, cfg).indices(red.transform(x, d))
        raw_codes = x @ matrix[:, :d]           # the author's: no centring
        shift = offset @ matrix[:, :d]
        raw = TileCoder(low + shift, high + shift, cfg).indices(raw_codes)
        # Equal up to a code landing exactly on a tile edge after rounding.
        assert np.mean(centred == raw) > 0.999
