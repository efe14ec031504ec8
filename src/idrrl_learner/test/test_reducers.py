"""Reducers: PCA, sparse random projection and identity behind one nested interface."""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from idrrl_learner.errors import ConfigError, ReducerError, StateError
from idrrl_learner.reducers import (
    REDUCERS,
    IdentityReducer,
    PCAReducer,
    Reducer,
    SparseRandomProjectionReducer,
    make_reducer,
)

N_VARS = 5


def anisotropic(n_samples: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian data, std 5 along a known unit axis and 0.1 across it; returns (x, axis)."""
    rng = np.random.default_rng(seed)
    axis = np.array([1.0, 2.0, -1.0, 0.5, 0.0])
    axis /= np.linalg.norm(axis)
    other = rng.normal(size=(N_VARS, N_VARS))
    other -= np.outer(other @ axis, axis)  # remove the axis component from the noise directions
    x = (
        rng.normal(scale=5.0, size=(n_samples, 1)) * axis
        + 0.1 * rng.normal(size=(n_samples, N_VARS)) @ other / np.sqrt(N_VARS)
        + np.array([3.0, -2.0, 1.0, 0.0, 10.0])
    )
    return x, axis


def correlated(n_samples: int = 500, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mix = rng.normal(size=(N_VARS, N_VARS))
    x: np.ndarray = rng.normal(size=(n_samples, N_VARS)) @ mix
    scaled: np.ndarray = x * np.array([1.0, 0.07, 3.0, 0.5, 1.0])
    return scaled


def fitted(kind: str, data: np.ndarray) -> Reducer:
    return make_reducer(kind).fit(data)


ALL_KINDS = ['identity', 'pca', 'random']


def test_registry_has_the_three_kinds() -> None:
    assert set(ALL_KINDS) <= set(REDUCERS)
    assert isinstance(make_reducer('pca'), PCAReducer)
    assert isinstance(make_reducer('random', seed=3), SparseRandomProjectionReducer)
    assert isinstance(make_reducer('identity'), IdentityReducer)


def test_unknown_kind_lists_the_known() -> None:
    with pytest.raises(
        ReducerError,
        match=r"unknown reducer kind 'umap'; known kinds: cae, identity, kpca, "
        r'pca, random',
    ):
        make_reducer('umap')
    with pytest.raises(ReducerError, match="bad arguments for reducer 'pca'"):
        make_reducer('pca', seed=1)


def test_pca_recovers_the_principal_axis() -> None:
    x, axis = anisotropic()
    pca = PCAReducer(standardize=False).fit(x)
    first = pca.components[0]
    assert abs(first @ axis) > 0.999
    # Sign convention: the largest-magnitude entry (index 1 here) is positive.
    assert first[1] > 0.0
    assert pca.explained_variance_ratio[0] > 0.99
    np.testing.assert_allclose(pca.mean, x.mean(axis=0))


def test_pca_components_are_orthonormal_and_deterministic() -> None:
    x = correlated()
    a = PCAReducer().fit(x)
    b = PCAReducer().fit(x.copy())
    np.testing.assert_allclose(a.components @ a.components.T, np.eye(N_VARS), atol=1e-12)
    np.testing.assert_array_equal(a.components, b.components)
    lead = np.argmax(np.abs(a.components), axis=1)
    assert np.all(a.components[np.arange(N_VARS), lead] > 0.0)


@pytest.mark.parametrize('standardize', [True, False])
def test_explained_variance_ratio_sums_to_one_and_is_sorted(standardize: bool) -> None:
    pca = PCAReducer(standardize=standardize).fit(correlated())
    ratio = pca.explained_variance_ratio
    assert ratio.shape == (N_VARS,)
    assert ratio.sum() == pytest.approx(1.0)
    assert np.all(np.diff(ratio) <= 0.0)
    assert np.all(ratio >= 0.0)


def test_standardised_pca_ignores_the_units_of_each_variable() -> None:
    x = correlated()
    units = np.array([1.0, 25.0, 0.01, 3.0, 1.0])
    a = PCAReducer(standardize=True).fit(x)
    b = PCAReducer(standardize=True).fit(x * units)
    np.testing.assert_allclose(a.transform(x, 3), b.transform(x * units, 3), atol=1e-9)
    # Plain covariance PCA does depend on the units.
    c = PCAReducer(standardize=False).fit(x)
    d = PCAReducer(standardize=False).fit(x * units)
    assert not np.allclose(np.abs(c.components[0]), np.abs(d.components[0]), atol=1e-3)


@pytest.mark.parametrize('standardize', [True, False])
def test_pca_reconstruction_is_exact_at_full_dimension(standardize: bool) -> None:
    x = correlated()
    pca = PCAReducer(standardize=standardize).fit(x)
    assert pca.reprojection_error(x, N_VARS).max() < 1e-10
    assert pca.reconstruction_rms(x, N_VARS) < 1e-10
    np.testing.assert_allclose(pca.inverse_transform(pca.transform(x, N_VARS)), x, atol=1e-10)


def test_pca_reprojection_error_is_non_increasing_in_d() -> None:
    x = correlated()
    pca = PCAReducer(standardize=False).fit(x)
    errors = np.stack([pca.reprojection_error(x, d) for d in range(1, N_VARS + 1)])
    assert np.all(np.diff(errors, axis=0) <= 1e-12)
    rms = [pca.reconstruction_rms(x, d) for d in range(1, N_VARS + 1)]
    assert all(b <= a + 1e-12 for a, b in zip(rms, rms[1:], strict=False))
    # The RMS is the per-entry RMS: ||e||^2 summed over states / (N n).
    assert rms[0] == pytest.approx(np.sqrt(np.sum(errors[0] ** 2) / x.size))


def test_standardised_pca_error_falls_with_d_on_its_own_data() -> None:
    x = correlated()
    pca = PCAReducer().fit(x)
    rms = [pca.reconstruction_rms(x, d) for d in range(1, N_VARS + 1)]
    assert rms[0] > rms[-1]
    assert rms[-1] < 1e-10


@pytest.mark.parametrize('kind', ALL_KINDS)
def test_codes_are_nested_prefixes(kind: str) -> None:
    x = correlated()
    reducer = fitted(kind, x)
    for d in range(2, N_VARS + 1):
        np.testing.assert_array_equal(
            reducer.transform(x, d)[..., : d - 1], reducer.transform(x, d - 1)
        )
        np.testing.assert_array_equal(
            reducer.transform(x[7], d)[: d - 1], reducer.transform(x[7], d - 1)
        )
        low, high = reducer.code_bounds(d)
        low1, high1 = reducer.code_bounds(d - 1)
        np.testing.assert_array_equal(low[: d - 1], low1)
        np.testing.assert_array_equal(high[: d - 1], high1)


@pytest.mark.parametrize('kind', ALL_KINDS)
def test_shapes_single_and_batch(kind: str) -> None:
    x = correlated()
    reducer = fitted(kind, x)
    assert reducer.n_components == N_VARS
    for d in range(1, N_VARS + 1):
        one = reducer.transform(x[3], d)
        batch = reducer.transform(x[:10], d)
        deep = reducer.transform(x[:12].reshape(3, 4, N_VARS), d)
        assert one.shape == (d,) and batch.shape == (10, d) and deep.shape == (3, 4, d)
        np.testing.assert_allclose(one, batch[3], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(reducer.transform_unchecked(x[:10], d), batch)
        assert reducer.inverse_transform(batch).shape == (10, N_VARS)
        assert reducer.inverse_transform(one).shape == (N_VARS,)
        assert reducer.reprojection_error(x[:10], d).shape == (10,)
        assert reducer.reprojection_error(x[3], d).shape == ()


@pytest.mark.parametrize('kind', ALL_KINDS)
def test_code_bounds_cover_fit_codes_with_ten_percent_margin(kind: str) -> None:
    x = correlated()
    reducer = fitted(kind, x)
    codes = reducer.transform(x, N_VARS)
    low, high = reducer.code_bounds(N_VARS)
    span = codes.max(axis=0) - codes.min(axis=0)
    np.testing.assert_allclose(low, codes.min(axis=0) - 0.1 * span)
    np.testing.assert_allclose(high, codes.max(axis=0) + 0.1 * span)
    assert low.shape == high.shape == (N_VARS,)


def test_code_bounds_margin_is_configurable_and_checked() -> None:
    x = correlated()
    pca = PCAReducer(bounds_margin=0.0).fit(x)
    codes = pca.transform(x, 2)
    low, high = pca.code_bounds(2)
    np.testing.assert_array_equal(low, codes.min(axis=0))
    np.testing.assert_array_equal(high, codes.max(axis=0))
    with pytest.raises(ConfigError, match='bounds_margin must be finite and >= 0, got -0.1'):
        PCAReducer(bounds_margin=-0.1)


def test_constant_variable_gets_a_usable_box() -> None:
    x = correlated()
    x[:, 2] = 4.0
    for kind in ALL_KINDS:
        reducer = fitted(kind, x)
        low, high = reducer.code_bounds(N_VARS)
        assert np.all(high - low > 0.0), kind
        assert np.all(np.isfinite(reducer.transform(x, N_VARS)))


def test_identity_reducer() -> None:
    x = correlated()
    ident = IdentityReducer().fit(x)
    np.testing.assert_array_equal(ident.transform(x, 3), x[:, :3])
    recon = ident.inverse_transform(ident.transform(x, 3))
    np.testing.assert_array_equal(recon[:, :3], x[:, :3])
    np.testing.assert_allclose(recon[:, 3:], np.broadcast_to(x.mean(axis=0)[3:], (len(x), 2)))
    assert ident.reprojection_error(x, N_VARS).max() == 0.0
    code = ident.transform(x[0], 2)
    code[0] = 123.0
    assert x[0, 0] != 123.0  # codes never alias the caller's state


def test_identity_with_a_box_needs_no_fit_and_uses_the_box() -> None:
    low, high = np.array([-1.2, -0.07]), np.array([0.6, 0.07])
    ident = IdentityReducer(low, high)
    assert ident.is_fitted and ident.n_components == 2
    np.testing.assert_array_equal(ident.code_bounds(1)[0], [-1.2])
    np.testing.assert_array_equal(ident.code_bounds(2)[1], [0.6, 0.07])
    np.testing.assert_array_equal(ident.transform([0.1, 0.01], 2), [0.1, 0.01])
    np.testing.assert_allclose(ident.inverse_transform([0.1]), [0.1, 0.0])
    ident.fit(np.array([[0.0, 0.01], [0.2, 0.03]]))
    np.testing.assert_array_equal(ident.code_bounds(2)[0], low)
    np.testing.assert_allclose(ident.inverse_transform([0.1]), [0.1, 0.02])
    with pytest.raises(ReducerError, match='built for 2 variables, got 3'):
        ident.fit(np.zeros((4, 3)) + np.arange(4)[:, None])
    with pytest.raises(ConfigError, match='both low and high'):
        IdentityReducer(low)
    with pytest.raises(ConfigError, match='low < high'):
        IdentityReducer(high, low)


def test_sparse_random_projection_density_values_and_signs() -> None:
    n = 400
    data = np.random.default_rng(0).normal(size=(3, n))
    rp = SparseRandomProjectionReducer(seed=1).fit(data)
    mat = rp.matrix
    s = np.sqrt(n)
    assert rp.s_used == s
    assert mat.shape == (n, n)
    assert set(np.unique(np.abs(mat))) == {0.0, np.sqrt(s)}
    density = np.count_nonzero(mat) / mat.size
    assert density == pytest.approx(1.0 / s, abs=0.005)
    positive = np.count_nonzero(mat > 0) / np.count_nonzero(mat)
    assert positive == pytest.approx(0.5, abs=0.02)
    rp3 = SparseRandomProjectionReducer(seed=1, s=3.0).fit(data)
    assert np.count_nonzero(rp3.matrix) / mat.size == pytest.approx(1.0 / 3.0, abs=0.01)


def test_sparse_random_projection_is_deterministic_by_seed() -> None:
    x = correlated()
    a = SparseRandomProjectionReducer(seed=4).fit(x)
    b = SparseRandomProjectionReducer(seed=4).fit(x)
    c = SparseRandomProjectionReducer(seed=5).fit(x)
    np.testing.assert_array_equal(a.matrix, b.matrix)
    np.testing.assert_array_equal(a.transform(x, 3), b.transform(x, 3))
    assert not np.array_equal(a.matrix, c.matrix)


def test_sparse_random_projection_has_no_zero_rows_and_inverts_when_full_rank() -> None:
    x = correlated()
    for seed in range(30):
        rp = SparseRandomProjectionReducer(seed=seed).fit(x)
        assert np.all(np.any(rp.matrix != 0.0, axis=1))
        if np.linalg.matrix_rank(rp.matrix) == N_VARS:
            assert rp.reprojection_error(x, N_VARS).max() < 1e-9


def test_sparse_random_projection_code_formula() -> None:
    x = correlated()
    rp = SparseRandomProjectionReducer(seed=2).fit(x)
    z = (x - x.mean(axis=0)) / x.std(axis=0)
    np.testing.assert_allclose(rp.transform(x, 3), z @ rp.matrix[:3].T, atol=1e-10)
    with pytest.raises(ConfigError, match='s must be finite and >= 1, got 0.5'):
        SparseRandomProjectionReducer(s=0.5)


@pytest.mark.parametrize('kind', ALL_KINDS)
@pytest.mark.parametrize('d', [0, N_VARS + 1, -1, 2.0, True])
def test_d_out_of_range_is_refused(kind: str, d: object) -> None:
    reducer = fitted(kind, correlated())
    match = rf'd must be an int in 1\.\.{N_VARS}, got {d!r}'
    with pytest.raises(ReducerError, match=match):
        reducer.transform(np.zeros(N_VARS), d)  # type: ignore[arg-type]
    with pytest.raises(ReducerError, match=match):
        reducer.code_bounds(d)  # type: ignore[arg-type]
    with pytest.raises(ReducerError, match=match):
        reducer.reprojection_error(np.zeros(N_VARS), d)  # type: ignore[arg-type]


@pytest.mark.parametrize('kind', ALL_KINDS)
def test_wrong_width_and_nan_are_refused(kind: str) -> None:
    reducer = fitted(kind, correlated())
    with pytest.raises(StateError, match=rf'must have {N_VARS} components, got shape \(4,\)'):
        reducer.transform(np.zeros(4), 2)
    with pytest.raises(StateError, match='must have 5 components'):
        reducer.transform(np.zeros((3, 6)), 2)
    bad = np.zeros((3, N_VARS))
    bad[1, 2] = np.nan
    with pytest.raises(StateError, match=r'non-finite value at index \(1, 2\)'):
        reducer.transform(bad, 2)
    with pytest.raises(StateError, match='non-finite'):
        reducer.inverse_transform(np.array([np.inf, 0.0]))
    with pytest.raises(ReducerError, match=r'd must be an int in 1\.\.5, got 6'):
        reducer.inverse_transform(np.zeros(6))


@pytest.mark.parametrize('kind', ALL_KINDS)
def test_fit_refuses_too_few_distinct_states(kind: str) -> None:
    match = 'at least 2 distinct states to fit, got 1 distinct of 10'
    with pytest.raises(ReducerError, match=match):
        make_reducer(kind).fit(np.ones((10, N_VARS)))
    with pytest.raises(ReducerError, match=r'shape \(N, n\)'):
        make_reducer(kind).fit(np.ones(N_VARS))
    with pytest.raises(ReducerError, match=r'shape \(N, n\)'):
        make_reducer(kind).fit(np.ones((0, N_VARS)))
    nan = correlated()
    nan[4, 1] = np.nan
    with pytest.raises(StateError, match='non-finite'):
        make_reducer(kind).fit(nan)
    # Two distinct states are enough.
    make_reducer(kind).fit(np.array([[0.0] * N_VARS, [1.0] * N_VARS]))


@pytest.mark.parametrize('kind', ALL_KINDS)
def test_unfitted_reducer_says_so(kind: str) -> None:
    reducer = make_reducer(kind)
    assert not reducer.is_fitted
    with pytest.raises(ReducerError, match='not fitted'):
        reducer.transform(np.zeros(N_VARS), 1)
    with pytest.raises(ReducerError, match='not fitted'):
        reducer.state_dict()


def savez_round_trip(state: Mapping[str, Any]) -> dict[str, np.ndarray]:
    buf = io.BytesIO()
    np.savez(buf, **state)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as archive:
        return {k: archive[k] for k in archive.files}


@pytest.mark.parametrize(
    'reducer',
    [
        PCAReducer(),
        PCAReducer(standardize=False, bounds_margin=0.25),
        SparseRandomProjectionReducer(seed=3),
        SparseRandomProjectionReducer(seed=3, s=2.0, standardize=False),
        IdentityReducer(),
        IdentityReducer(-10 * np.ones(N_VARS), 10 * np.ones(N_VARS)),
    ],
    ids=['pca', 'pca-plain', 'random', 'random-s2', 'identity', 'identity-box'],
)
def test_state_dict_round_trip_gives_identical_transforms(reducer: Reducer) -> None:
    x = correlated()
    reducer.fit(x)
    loaded = savez_round_trip(reducer.state_dict())
    for rebuilt in (
        Reducer.from_state_dict(loaded),
        type(reducer).from_state_dict(loaded),
        Reducer.from_state_dict(reducer.state_dict()),
    ):
        assert type(rebuilt) is type(reducer)
        assert rebuilt.kind == reducer.kind
        assert rebuilt.n_components == N_VARS
        for d in range(1, N_VARS + 1):
            np.testing.assert_array_equal(rebuilt.transform(x, d), reducer.transform(x, d))
            codes = reducer.transform(x, d)
            np.testing.assert_array_equal(
                rebuilt.inverse_transform(codes), reducer.inverse_transform(codes)
            )
            for a, b in zip(rebuilt.code_bounds(d), reducer.code_bounds(d), strict=True):
                np.testing.assert_array_equal(a, b)


def test_state_dict_values_are_plain() -> None:
    for reducer in (PCAReducer(), SparseRandomProjectionReducer(), IdentityReducer()):
        state = reducer.fit(correlated()).state_dict()
        for key, value in state.items():
            assert isinstance(value, (np.ndarray, str, int, float)), key
            if isinstance(value, np.ndarray):
                assert value.dtype != object, key


def test_state_dict_is_checked_on_load() -> None:
    state = PCAReducer().fit(correlated()).state_dict()
    with pytest.raises(ReducerError, match="state dict is of kind 'pca', not 'random'"):
        SparseRandomProjectionReducer.from_state_dict(state)
    with pytest.raises(ReducerError, match="missing 'components'"):
        Reducer.from_state_dict({k: v for k, v in state.items() if k != 'components'})
    with pytest.raises(ReducerError, match='version 2, expected 1'):
        Reducer.from_state_dict({**state, 'format_version': 2})
    with pytest.raises(ReducerError, match="unknown reducer kind 'umap'"):
        Reducer.from_state_dict({**state, 'kind': 'umap'})
    with pytest.raises(ReducerError, match=r"'mean' must be a numeric array of shape \(5,\)"):
        Reducer.from_state_dict({**state, 'mean': np.zeros(4)})
