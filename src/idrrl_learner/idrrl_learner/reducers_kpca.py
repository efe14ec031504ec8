"""Kernel PCA with an RBF kernel (thesis Sec 2.2.3): the measured baseline the thesis rejected.

Kernel PCA (Mika et al. 1999) projects onto the leading eigenvectors of the centred kernel
matrix of the fit states. It is non-linear like the cascade of autoencoders, but encoding one
state needs its kernel against *every* fit state: O(N n) work per step for N fit states, which
is what the thesis calls "computationally intractable" for per-step use. This reducer exists to
measure that cost (``bench/encode_cost.py``), not for learning runs.

Fit, on the states standardised by their mean and std (as PCA does) and, beyond
``max_fit_states``, on a seeded random subsample of them:

* ``K_ij = exp(-gamma ||z_i - z_j||^2)`` (Eq. 2.15), ``gamma = 1 / n`` unless given;
* centring in feature space: ``Kc = K - 1_N K - K 1_N + 1_N K 1_N``;
* the n leading eigenpairs (lambda_k, v_k) of Kc (``scipy.linalg.eigh`` for up to 1,000 fit
  states, ``scipy.sparse.linalg.eigsh`` with a seeded start vector above), each eigenvector's
  sign fixed so that its largest-magnitude entry is positive;
* ``alpha_k = v_k / sqrt(lambda_k)``.

The code of a state x is ``kc(x) @ alpha`` with ``kc`` its centred kernel vector against the fit
states; component k of the code is the projection on the k-th eigenvector, so codes are nested
(every transform computes all n components and slices). Only n components are kept, the state
width, because the reducer interface maps n-dimensional states to d <= n dimensions. A fit whose
centred kernel has fewer than n clearly positive eigenvalues (too few or too clustered states)
is refused.

``inverse_transform`` is an approximation, not the exact pre-image (which does not exist in
general): the least-squares *linear* map from codes to states over the fit set. The codes of
the fit states are uncorrelated (their columns are orthogonal), so the map for d codes is the
first d rows of the map for n codes, and the reconstruction is nested too. It is as good as a
linear decoder can be, which for curved data is worse than the kernel codes deserve.

scipy is imported only by ``fit``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Self

import numpy as np

from idrrl_learner.errors import ConfigError, ReducerError
from idrrl_learner.reducers import (
    Reducer,
    StateDict,
    _get_array,
    _get_float,
    _get_int,
    _safe_scale,
    register_reducer,
)

# Above this many fit states the leading eigenpairs come from Lanczos (eigsh), not a dense eigh.
_DENSE_EIGH_MAX = 1000
# Smallest kept eigenvalue relative to the largest.
_RANK_TOL = 1e-10


def _sq_dist(a: np.ndarray, b: np.ndarray, b_sq: np.ndarray) -> np.ndarray:
    """Squared distances (..., M) between rows of a (..., n) and rows of b (M, n)."""
    a_sq = np.einsum('...j,...j->...', a, a)[..., None]
    d2: np.ndarray = a_sq + b_sq - 2.0 * (a @ b.T)
    np.maximum(d2, 0.0, out=d2)
    return d2


class KernelPCAReducer(Reducer):
    """Kernel PCA with an RBF kernel; nested codes from the leading eigenvectors (module doc).

    Args:
        gamma: RBF width ``exp(-gamma ||z - z'||^2)`` on standardised states; None means 1/n.
        max_fit_states: Fit on at most this many states (a seeded random subsample beyond);
            None keeps all. The kernel matrix takes 8 N^2 bytes (800 MB at N = 10,000).
        seed: Seed of the subsample and of the Lanczos start vector.
        standardize: Standardise each variable before the kernel (as PCA does).
        bounds_margin: Margin of the code bounds (see :mod:`idrrl_learner.reducers`).
    """

    kind = 'kpca'

    def __init__(self, *, gamma: float | None = None, max_fit_states: int | None = 10000,
                 seed: int = 0, standardize: bool = True, bounds_margin: float = 0.1) -> None:
        super().__init__(bounds_margin=bounds_margin)
        if gamma is not None:
            if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.integer,
                                                                 np.floating)):
                msg = f'gamma must be a positive number or None, got {gamma!r}'
                raise ConfigError(msg)
            if not np.isfinite(gamma) or gamma <= 0.0:
                msg = f'gamma must be finite and > 0, got {gamma!r}'
                raise ConfigError(msg)
        if max_fit_states is not None and (
                isinstance(max_fit_states, bool) or not isinstance(max_fit_states,
                                                                   (int, np.integer))
                or max_fit_states < 2):
            msg = f'max_fit_states must be an int >= 2 or None, got {max_fit_states!r}'
            raise ConfigError(msg)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            msg = f'seed must be a non-negative int, got {seed!r}'
            raise ConfigError(msg)
        if not isinstance(standardize, (bool, np.bool_)):
            msg = f'standardize must be a bool, got {standardize!r}'
            raise ConfigError(msg)
        self.gamma = None if gamma is None else float(gamma)
        self.max_fit_states = None if max_fit_states is None else int(max_fit_states)
        self.seed = int(seed)
        self.standardize = bool(standardize)
        self._gamma_used = float('nan')
        self._mean = np.empty(0)
        self._scale = np.empty(0)
        self._basis = np.empty((0, 0))     # standardised fit states (N, n)
        self._basis_sq = np.empty(0)       # their squared norms (N,)
        self._alphas = np.empty((0, 0))    # (N, n)
        self._col_mean = np.empty(0)       # column means of K (N,)
        self._all_mean = 0.0
        self._eigenvalues = np.empty(0)
        self._preimage = np.empty((0, 0))  # (n, n) linear map codes -> centred states
        self._alpha_sum = np.empty(0)
        self._offset = np.empty(0)

    @property
    def n_fit_states(self) -> int:
        """N, the number of fit states every encoding is compared against."""
        self._require_fitted()
        return int(self._basis.shape[0])

    @property
    def eigenvalues(self) -> np.ndarray:
        """The n leading eigenvalues of the centred kernel matrix, descending."""
        self._require_fitted()
        return self._eigenvalues.copy()

    @property
    def gamma_used(self) -> float:
        self._require_fitted()
        return self._gamma_used

    # -- fitting -----------------------------------------------------------------------------

    def _fit(self, states: np.ndarray) -> None:
        n = states.shape[1]
        if self.max_fit_states is not None and states.shape[0] > self.max_fit_states:
            rng = np.random.default_rng(self.seed)
            keep = np.sort(rng.choice(states.shape[0], self.max_fit_states, replace=False))
            states = states[keep]
        n_fit = states.shape[0]
        if n_fit <= n:
            msg = f'Kernel PCA needs more than n = {n} fit states, got {n_fit}'
            raise ReducerError(msg)
        mean, scale = _safe_scale(states, self.standardize)
        z = (states - mean) / scale
        gamma = 1.0 / n if self.gamma is None else self.gamma
        z_sq = np.einsum('ij,ij->i', z, z)
        k = _sq_dist(z, z, z_sq)
        k *= -gamma
        np.exp(k, out=k)
        col_mean = k.mean(axis=0)
        all_mean = float(col_mean.mean())
        # Centre in place (K is symmetric, so row means equal column means).
        k -= col_mean[None, :]
        k -= col_mean[:, None]
        k += all_mean
        evals, evecs = self._leading_eigenpairs(k, n)
        del k
        if evals[-1] <= _RANK_TOL * max(evals[0], 0.0) or evals[0] <= 0.0:
            msg = (f'Kernel PCA: the centred kernel of {n_fit} fit states has fewer than n = {n} '
                   f'clearly positive eigenvalues (leading ones {evals.tolist()}); use more or '
                   'more varied states, or a larger gamma')
            raise ReducerError(msg)
        lead = np.argmax(np.abs(evecs), axis=0)
        signs = np.where(evecs[lead, np.arange(n)] < 0.0, -1.0, 1.0)
        evecs = evecs * signs
        alphas = evecs / np.sqrt(evals)
        # Fit-set codes are sqrt(lambda_k) v_k: orthogonal, zero-mean columns, so the linear
        # least-squares decoder decouples per component.
        codes = evecs * np.sqrt(evals)
        centred = states - mean
        preimage = (codes.T @ centred) / np.einsum('ij,ij->j', codes, codes)[:, None]
        self._set_state(mean, scale, z, alphas, col_mean, all_mean, evals, preimage, gamma)

    def _leading_eigenpairs(self, kc: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The n largest eigenvalues (descending) and eigenvectors (columns) of kc."""
        n_fit: int = kc.shape[0]
        if n_fit <= _DENSE_EIGH_MAX:
            from scipy.linalg import eigh
            evals, evecs = eigh(kc, subset_by_index=[n_fit - n, n_fit - 1])
        else:
            from scipy.sparse.linalg import eigsh
            # A seeded start vector makes Lanczos deterministic (the default is random).
            v0 = np.random.default_rng(self.seed).standard_normal(n_fit)
            evals, evecs = eigsh(kc, k=n, which='LA', v0=v0)
        order = np.argsort(-evals, kind='stable')
        return evals[order], evecs[:, order]

    def _set_state(self, mean: np.ndarray, scale: np.ndarray, basis: np.ndarray,
                   alphas: np.ndarray, col_mean: np.ndarray, all_mean: float,
                   evals: np.ndarray, preimage: np.ndarray, gamma: float) -> None:
        self._mean, self._scale = mean, scale
        self._basis = np.ascontiguousarray(basis)
        self._basis_sq = np.einsum('ij,ij->i', basis, basis)
        self._alphas = np.ascontiguousarray(alphas)
        self._col_mean, self._all_mean = col_mean, float(all_mean)
        self._eigenvalues, self._preimage, self._gamma_used = evals, preimage, float(gamma)
        # kc @ alpha = k @ alpha - mean(k) * sum(alpha) - col_mean @ alpha + all_mean * sum(alpha)
        # From the stored (C-ordered) copies, so that a reloaded reducer rounds identically.
        self._alpha_sum = self._alphas.sum(axis=0)
        self._offset = self._all_mean * self._alpha_sum - col_mean @ self._alphas

    # -- mapping -----------------------------------------------------------------------------

    def _transform_full(self, states: np.ndarray) -> np.ndarray:
        z = (states - self._mean) / self._scale
        k = _sq_dist(z, self._basis, self._basis_sq)   # O(N n): the cost this baseline shows
        k *= -self._gamma_used
        np.exp(k, out=k)
        codes: np.ndarray = (k @ self._alphas - k.mean(axis=-1, keepdims=True) * self._alpha_sum
                             + self._offset)
        return codes

    def _inverse_unchecked(self, codes: np.ndarray) -> np.ndarray:
        d = codes.shape[-1]
        recon: np.ndarray = self._mean + codes @ self._preimage[:d]
        return recon

    # -- persistence -------------------------------------------------------------------------

    def _extra_state(self) -> StateDict:
        return {
            'gamma': -1.0 if self.gamma is None else self.gamma,
            'gamma_used': self._gamma_used,
            'max_fit_states': -1 if self.max_fit_states is None else self.max_fit_states,
            'seed': self.seed,
            'standardize': int(self.standardize),
            'n_fit': int(self._basis.shape[0]),
            'mean': self._mean.copy(), 'scale': self._scale.copy(),
            'basis': self._basis.copy(), 'alphas': self._alphas.copy(),
            'col_mean': self._col_mean.copy(), 'all_mean': self._all_mean,
            'eigenvalues': self._eigenvalues.copy(), 'preimage': self._preimage.copy(),
        }

    @classmethod
    def _from_extra_state(cls, d: Mapping[str, Any], n: int, bounds_margin: float) -> Self:
        gamma = _get_float(d, 'gamma')
        max_fit = _get_int(d, 'max_fit_states')
        try:
            obj = cls(gamma=None if gamma < 0 else gamma,
                      max_fit_states=None if max_fit < 0 else max_fit, seed=_get_int(d, 'seed'),
                      standardize=bool(_get_int(d, 'standardize')), bounds_margin=bounds_margin)
        except ConfigError as err:
            msg = f'bad Kernel PCA reducer state dict: {err}'
            raise ReducerError(msg) from err
        n_fit = _get_int(d, 'n_fit')
        if n_fit <= n:
            msg = f'Kernel PCA state dict has n_fit {n_fit}, expected > {n}'
            raise ReducerError(msg)
        gamma_used = _get_float(d, 'gamma_used')
        scale = _get_array(d, 'scale', (n,))
        if not gamma_used > 0.0 or np.any(scale <= 0.0):
            msg = (f'Kernel PCA state dict has gamma_used {gamma_used} or a scale <= 0: '
                   'expected both > 0')
            raise ReducerError(msg)
        obj._set_state(
            _get_array(d, 'mean', (n,)), scale, _get_array(d, 'basis', (n_fit, n)),
            _get_array(d, 'alphas', (n_fit, n)), _get_array(d, 'col_mean', (n_fit,)),
            _get_float(d, 'all_mean'), _get_array(d, 'eigenvalues', (n,)),
            _get_array(d, 'preimage', (n, n)), gamma_used)
        return obj


register_reducer(KernelPCAReducer)
