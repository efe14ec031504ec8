"""Kernel PCA (RBF), the per-step-expensive baseline of Sec 2.2.3: correctness and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from idrrl_learner.errors import ConfigError, ReducerError, StateError
from idrrl_learner.reducers import REDUCERS, PCAReducer, Reducer, make_reducer
from idrrl_learner.reducers_kpca import KernelPCAReducer


def data(n_samples: int = 300, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1.0, 1.0, n_samples)
    x = np.stack([t, np.sin(3 * t), 0.3 * rng.normal(size=n_samples)], axis=1)
    scaled: np.ndarray = x * np.array([2.0, 1.0, 0.5]) + np.array([1.0, -1.0, 0.0])
    return scaled


@pytest.fixture(scope='module')
def kpca() -> KernelPCAReducer:
    return KernelPCAReducer(gamma=0.5).fit(data())


def reference_codes(fit: np.ndarray, new: np.ndarray, gamma: float, n: int) -> np.ndarray:
    """Textbook Kernel PCA with the centring matrix H = I - 1/N (Schoelkopf et al. 1998)."""
    mean, std = fit.mean(axis=0), fit.std(axis=0)
    z, zn = (fit - mean) / std, (new - mean) / std
    big_n = z.shape[0]
    k = np.exp(-gamma * ((z[:, None, :] - z[None, :, :]) ** 2).sum(-1))
    h = np.eye(big_n) - 1.0 / big_n
    evals, evecs = np.linalg.eigh(h @ k @ h)
    evals, evecs = evals[::-1][:n], evecs[:, ::-1][:, :n]
    kn = np.exp(-gamma * ((zn[:, None, :] - z[None, :, :]) ** 2).sum(-1))
    ones = np.full((new.shape[0], big_n), 1.0 / big_n)
    kn_c = kn - ones @ k - kn @ (np.ones((big_n, big_n)) / big_n) + ones @ k @ (
        np.ones((big_n, big_n)) / big_n)
    codes: np.ndarray = kn_c @ (evecs / np.sqrt(evals))
    return codes


def test_registry_knows_kpca() -> None:
    assert REDUCERS['kpca'] is KernelPCAReducer
    assert isinstance(make_reducer('kpca', gamma=1.0), KernelPCAReducer)


def test_codes_match_textbook_kernel_pca_up_to_sign(kpca: KernelPCAReducer) -> None:
    new = data(40, seed=3)
    ours = kpca.transform(new, 3)
    ref = reference_codes(data(), new, 0.5, 3)
    for k in range(3):
        sign = np.sign(ours[:, k] @ ref[:, k])
        np.testing.assert_allclose(ours[:, k], sign * ref[:, k], atol=1e-8)


def test_codes_are_nested_and_ordered_by_eigenvalue(kpca: KernelPCAReducer) -> None:
    x = data()
    full = kpca.transform(x, 3)
    for d in (1, 2):
        np.testing.assert_array_equal(kpca.transform(x, d), full[:, :d])
    # Fit-set codes are sqrt(lambda_k) v_k: uncorrelated, with sum of squares lambda_k.
    np.testing.assert_allclose((full**2).sum(axis=0), kpca.eigenvalues, rtol=1e-8)
    gram = full.T @ full
    np.testing.assert_allclose(gram - np.diag(np.diag(gram)), 0.0, atol=1e-8 * gram.max())
    assert np.all(np.diff(kpca.eigenvalues) < 0)


def test_small_gamma_approaches_linear_pca() -> None:
    # exp(-g r^2) ~ 1 - g r^2: the centred RBF kernel becomes 2 g times the centred linear one.
    x = data()
    small = KernelPCAReducer(gamma=1e-5).fit(x).transform(x, 3)
    linear = PCAReducer().fit(x).transform(x, 3)
    for k in range(3):
        assert abs(np.corrcoef(small[:, k], linear[:, k])[0, 1]) > 0.9999


def test_lanczos_path_agrees_with_the_dense_eigensolver() -> None:
    x = data(1100, seed=5)  # above the dense-eigh limit: eigsh
    r = KernelPCAReducer(gamma=0.5, max_fit_states=None).fit(x)
    assert r.n_fit_states == 1100
    new = data(20, seed=6)
    ref = reference_codes(x, new, 0.5, 3)
    ours = r.transform(new, 3)
    for k in range(3):
        sign = np.sign(ours[:, k] @ ref[:, k])
        np.testing.assert_allclose(ours[:, k], sign * ref[:, k], atol=1e-6)


def test_fit_subsample_is_seeded() -> None:
    x = data(500, seed=2)
    a = KernelPCAReducer(max_fit_states=100, seed=1).fit(x)
    b = KernelPCAReducer(max_fit_states=100, seed=1).fit(x)
    c = KernelPCAReducer(max_fit_states=100, seed=2).fit(x)
    assert a.n_fit_states == 100
    np.testing.assert_array_equal(a.transform(x, 3), b.transform(x, 3))
    assert not np.allclose(a.transform(x, 3), c.transform(x, 3))
    assert a.gamma_used == pytest.approx(1.0 / 3.0)  # default gamma = 1 / n


def test_inverse_is_the_nested_least_squares_linear_preimage(kpca: KernelPCAReducer) -> None:
    x = data()
    codes = kpca.transform(x, 3)
    for d in (1, 2, 3):
        coef, *_ = np.linalg.lstsq(codes[:, :d], x - x.mean(axis=0), rcond=None)
        np.testing.assert_allclose(kpca.inverse_transform(codes[:, :d]),
                                   x.mean(axis=0) + codes[:, :d] @ coef, atol=1e-8)
    rms = [kpca.reconstruction_rms(x, d) for d in (1, 2, 3)]
    assert rms[0] > rms[1] > rms[2]


def test_state_dict_round_trip(kpca: KernelPCAReducer, tmp_path: Path) -> None:
    path = tmp_path / 'k.npz'
    np.savez(path, **{k: np.asarray(v) for k, v in kpca.state_dict().items()})
    with np.load(path, allow_pickle=False) as d:
        loaded = Reducer.from_state_dict(dict(d))
    assert isinstance(loaded, KernelPCAReducer)
    x = data(25, seed=8)
    np.testing.assert_array_equal(loaded.transform(x, 3), kpca.transform(x, 3))
    np.testing.assert_array_equal(loaded.inverse_transform(loaded.transform(x, 2)),
                                  kpca.inverse_transform(kpca.transform(x, 2)))


def test_bad_state_dicts_fail_clearly(kpca: KernelPCAReducer) -> None:
    good = kpca.state_dict()
    with pytest.raises(ReducerError, match="'alphas'"):
        Reducer.from_state_dict({k: v for k, v in good.items() if k != 'alphas'})
    with pytest.raises(ReducerError, match='basis'):
        Reducer.from_state_dict(dict(good, n_fit=int(good['n_fit']) + 1))
    with pytest.raises(ReducerError, match='gamma_used'):
        Reducer.from_state_dict(dict(good, gamma_used=0.0))


@pytest.mark.parametrize('d', [0, 4, 2.0, False])
def test_bad_d_is_refused(kpca: KernelPCAReducer, d: object) -> None:
    with pytest.raises(ReducerError, match=r'd must be an int in 1\.\.3'):
        kpca.transform(np.zeros(3), d)  # type: ignore[arg-type]


def test_wrong_width_and_non_finite_states_are_refused(kpca: KernelPCAReducer) -> None:
    with pytest.raises(StateError, match='3 components'):
        kpca.transform(np.zeros(4), 1)
    with pytest.raises(StateError, match='non-finite'):
        kpca.transform(np.array([0.0, np.nan, 1.0]), 1)


def test_too_few_or_degenerate_fit_states_are_refused() -> None:
    with pytest.raises(ReducerError, match='more than n = 3 fit states'):
        KernelPCAReducer().fit(data(3))
    # Two distinct states repeated: the centred kernel has rank 1 < n.
    x = np.repeat(data(2), 20, axis=0)
    with pytest.raises(ReducerError, match='fewer than n = 3 clearly positive'):
        KernelPCAReducer().fit(x)


@pytest.mark.parametrize('kw, match', [
    ({'gamma': 0.0}, 'gamma'), ({'gamma': 'wide'}, 'gamma'), ({'max_fit_states': 1},
                                                              'max_fit_states'),
    ({'seed': -3}, 'seed'), ({'standardize': 1}, 'standardize'),
])
def test_bad_settings_are_refused(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        KernelPCAReducer(**kw)  # type: ignore[arg-type]
