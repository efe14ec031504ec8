"""Dimensionality reducers: one interface for PCA, random projection and later CAE / Kernel PCA.

A reducer is fitted on demonstration states (N, n) and then maps any state to a code in any
dimension d in 1..n (thesis Sec 2.2, Alg. 3-4). Every reducer here is *nested*: the code in d
dimensions is the code in d-1 dimensions with one more component appended,
``transform(x, d)[..., :d-1] == transform(x, d-1)`` exactly, so IDRRL's chi_i(s) for all i <= d
are prefixes of one vector (Eq. 4.1) and the cascade of autoencoders (Eq. 4.4) fits the same
interface.

Code bounds: a tile coder has to normalise the codes to [0, 1], so every reducer reports the box
its codes live in (:meth:`Reducer.code_bounds`). It is computed from the codes of the fitted
demonstration states: per component the min and max over the fit data, widened on each side by
``bounds_margin`` (default 10%) of that range; a component that is constant on the fit data gets
a half-width of 0.5 around its value. States unlike the demonstrations can map outside this box,
so the tile coder must clip. :class:`IdentityReducer` can be given the state box instead.

Hot path: :meth:`Reducer.transform_unchecked` (one state per agent step) does only precomputed
arithmetic, no validation. The public :meth:`Reducer.transform` validates d, the width and that
the values are finite, then calls it. Every transform computes all n components and slices, which
costs nothing at these sizes (n <= 24) and makes the nested property exact to the bit.

Persistence: :meth:`Reducer.state_dict` returns only arrays, strings and numbers so a checkpoint
can store it with ``np.savez`` and load it with ``allow_pickle=False``;
:meth:`Reducer.from_state_dict` rebuilds the reducer (it also accepts the 0-d arrays that
``np.load`` returns for scalars).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Self

import numpy as np

from idrrl_common.registry import Registry
from idrrl_learner.errors import ConfigError, ReducerError
from idrrl_learner.validation import MAX_ABS_STATE, as_states

STATE_DICT_VERSION = 1

StateDict = dict[str, np.ndarray | str | int | float]

# Half-width of the code box of a component that is constant on the fit data.
_DEGENERATE_HALF_WIDTH = 0.5


def _check_margin(bounds_margin: object) -> float:
    if isinstance(bounds_margin, bool) or not isinstance(
        bounds_margin, (int, float, np.integer, np.floating)
    ):
        msg = f'bounds_margin must be a number, got {bounds_margin!r}'
        raise ConfigError(msg)
    value = float(bounds_margin)
    if not np.isfinite(value) or value < 0.0:
        msg = f'bounds_margin must be finite and >= 0, got {bounds_margin!r}'
        raise ConfigError(msg)
    return value


def _safe_scale(states: np.ndarray, standardize: bool) -> tuple[np.ndarray, np.ndarray]:
    """Mean and per-variable scale of the fit data; a (near-)constant variable gets scale 1."""
    mean = states.mean(axis=0)
    if not standardize:
        return mean, np.ones_like(mean)
    scale = states.std(axis=0)
    # Relative test: the std of a constant column can come out as rounding noise, not 0.
    scale = np.where(scale <= 1e-12 * np.abs(mean), 1.0, scale)
    return mean, scale


def _bounds_from_codes(codes: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    lo = codes.min(axis=0)
    hi = codes.max(axis=0)
    span = hi - lo
    # A component whose spread is rounding noise next to the largest code is constant.
    reference = float(np.max(np.abs(codes))) if codes.size else 0.0
    degenerate = span <= 1e-9 * reference
    half = np.where(degenerate, _DEGENERATE_HALF_WIDTH, 0.0)
    low = np.where(degenerate, lo - half, lo - margin * span)
    high = np.where(degenerate, hi + half, hi + margin * span)
    return low, high


def _get(d: Mapping[str, Any], key: str) -> Any:
    if key not in d:
        msg = f'reducer state dict is missing {key!r} (has {sorted(d)})'
        raise ReducerError(msg)
    return d[key]


def _get_str(d: Mapping[str, Any], key: str) -> str:
    value = np.asarray(_get(d, key))
    if value.ndim != 0 or value.dtype.kind not in 'US':
        msg = f'reducer state dict entry {key!r} must be a string, got {value!r}'
        raise ReducerError(msg)
    return str(value.item())


def _get_int(d: Mapping[str, Any], key: str) -> int:
    value = np.asarray(_get(d, key))
    if value.ndim != 0 or value.dtype.kind not in 'iub':
        msg = f'reducer state dict entry {key!r} must be an int, got {value!r}'
        raise ReducerError(msg)
    return int(value.item())


def _get_float(d: Mapping[str, Any], key: str) -> float:
    value = np.asarray(_get(d, key))
    if value.ndim != 0 or value.dtype.kind not in 'iuf':
        msg = f'reducer state dict entry {key!r} must be a number, got {value!r}'
        raise ReducerError(msg)
    return float(value.item())


def _get_array(d: Mapping[str, Any], key: str, shape: tuple[int, ...]) -> np.ndarray:
    value = np.asarray(_get(d, key))
    if value.shape != shape or value.dtype.kind not in 'iuf':
        msg = (
            f'reducer state dict entry {key!r} must be a numeric array of shape {shape}, '
            f'got dtype {value.dtype} shape {value.shape}'
        )
        raise ReducerError(msg)
    arr = np.array(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        msg = f'reducer state dict entry {key!r} holds non-finite values'
        raise ReducerError(msg)
    return arr


class Reducer(ABC):
    """A fitted map from n-dimensional states to nested d-dimensional codes, d in 1..n."""

    kind: ClassVar[str] = ''
    """Registry name of the reducer ('identity', 'pca', 'random', ...)."""

    min_distinct_states: ClassVar[int] = 2
    """Fewest distinct fit states the reducer accepts."""

    def __init__(self, *, bounds_margin: float = 0.1) -> None:
        self.bounds_margin = _check_margin(bounds_margin)
        self._n: int | None = None
        self._code_low = np.empty(0)
        self._code_high = np.empty(0)

    # -- fitting -----------------------------------------------------------------------------

    @property
    def is_fitted(self) -> bool:
        return self._n is not None

    @property
    def n_components(self) -> int:
        """The full dimension n: codes exist for every d in 1..n."""
        return self._require_fitted()

    def _require_fitted(self) -> int:
        if self._n is None:
            msg = f'{type(self).__name__} is not fitted; call fit(states) first'
            raise ReducerError(msg)
        return self._n

    def fit(self, states: object) -> Self:
        """Fit on demonstration states of shape (N, n); returns self."""
        try:
            arr = np.asarray(states, dtype=np.float64)
        except (TypeError, ValueError) as err:
            msg = f'fit states must be a numeric (N, n) array, got {type(states).__name__}'
            raise ReducerError(msg) from err
        if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
            msg = f'fit needs states of shape (N, n) with N, n >= 1, got shape {arr.shape}'
            raise ReducerError(msg)
        width = self._fit_width(arr.shape[1])
        # StateError for a NaN, an inf or an implausible magnitude, naming where it is.
        x = as_states(arr, width, 'fit state', max_abs=MAX_ABS_STATE)
        distinct = int(np.unique(x, axis=0).shape[0])
        if distinct < self.min_distinct_states:
            msg = (
                f'{type(self).__name__} needs at least {self.min_distinct_states} distinct '
                f'states to fit, got {distinct} distinct of {x.shape[0]}'
            )
            raise ReducerError(msg)
        self._fit(x)
        self._n = width
        self._code_low, self._code_high = self._fit_bounds(x)
        bad = self._non_finite_entries()
        if bad:
            # Unusable (a checkpoint of it could never be loaded): refuse, and stay unfitted.
            self._n = None
            msg = (f'{type(self).__name__} fit on {x.shape[0]} states gave non-finite '
                   f'{", ".join(bad)} (the states span {float(x.min()):g} .. '
                   f'{float(x.max()):g}); refusing the fit')
            raise ReducerError(msg)
        return self

    def _non_finite_entries(self) -> list[str]:
        """The numeric entries of :meth:`state_dict` holding NaN or inf (from_state_dict
        refuses those)."""
        bad = []
        for key, value in self.state_dict().items():
            arr = np.asarray(value)
            if arr.dtype.kind == 'f' and not np.all(np.isfinite(arr)):
                bad.append(repr(key))
        return bad

    def _fit_width(self, width: int) -> int:
        """The width fit() accepts; a reducer constructed for a fixed n overrides this."""
        return width

    def _fit_bounds(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        codes = self._transform_full(states)
        return _bounds_from_codes(codes, self.bounds_margin)

    @abstractmethod
    def _fit(self, states: np.ndarray) -> None:
        """Compute the reducer's parameters from validated fit states (N, n)."""

    # -- mapping -----------------------------------------------------------------------------

    @abstractmethod
    def _transform_full(self, states: np.ndarray) -> np.ndarray:
        """All n code components of states (..., n); no checks."""

    @abstractmethod
    def _inverse_unchecked(self, codes: np.ndarray) -> np.ndarray:
        """Reconstruction (..., n) of codes (..., d); no checks."""

    def transform_unchecked(self, states: np.ndarray, d: int) -> np.ndarray:
        """Hot path: codes (..., d) of float64 states (..., n) without any validation."""
        return self._transform_full(states)[..., :d]

    def affine(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(offset (n,), matrix (n, n))`` with codes ``(x - offset) @ matrix``, if affine.

        Lets a batch of learners with one fitted reducer each project all their states in
        one batched product. Non-linear reducers return None.
        """
        return None

    @classmethod
    def stacked_transform(cls, reducers: Sequence[Reducer]) -> Callable[[np.ndarray],
                                                                        np.ndarray] | None:
        """For non-affine reducers: one function mapping states (B, n) to all n code components
        (B, n), row b through ``reducers[b]``, or None if this kind has no such batched path
        (the caller then loops over ``transform_unchecked``)."""
        return None

    def _check_d(self, d: object) -> int:
        n = self._require_fitted()
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 1 <= d <= n:
            msg = f'd must be an int in 1..{n}, got {d!r}'
            raise ReducerError(msg)
        return int(d)

    def transform(self, states: object, d: int) -> np.ndarray:
        """Codes (..., d) of one state (n,) or a batch (..., n); validates d, width, finiteness."""
        d = self._check_d(d)
        x = as_states(states, self._require_fitted())
        return self.transform_unchecked(x, d)

    def inverse_transform(self, codes: object) -> np.ndarray:
        """Reconstruction (..., n) in the original state space of codes (..., d)."""
        n = self._require_fitted()
        arr = np.asarray(codes)
        if arr.ndim == 0:
            msg = f'codes must have shape (..., d) with d in 1..{n}, got a scalar'
            raise ReducerError(msg)
        self._check_d(arr.shape[-1])
        c = as_states(arr, arr.shape[-1], 'code')
        return self._inverse_unchecked(c)

    def reprojection_error(self, states: object, d: int) -> np.ndarray:
        """Per-state ``||x - inverse_transform(transform(x, d))||``, shape (...) (Sec 4.1)."""
        d = self._check_d(d)
        x = as_states(states, self._require_fitted())
        recon = self._inverse_unchecked(self.transform_unchecked(x, d))
        return np.asarray(np.linalg.norm(x - recon, axis=-1))

    def reconstruction_rms(self, states: object, d: int) -> float:
        """Root mean square of ``x - inverse_transform(transform(x, d))`` over all entries."""
        d = self._check_d(d)
        x = as_states(states, self._require_fitted())
        recon = self._inverse_unchecked(self.transform_unchecked(x, d))
        return float(np.sqrt(np.mean((x - recon) ** 2)))

    def code_bounds(self, d: int) -> tuple[np.ndarray, np.ndarray]:
        """``(low (d,), high (d,))``: the box of the d-dim codes (see the module docstring)."""
        d = self._check_d(d)
        return self._code_low[:d].copy(), self._code_high[:d].copy()

    # -- persistence -------------------------------------------------------------------------

    def state_dict(self) -> StateDict:
        """Everything needed to rebuild the fitted reducer, as arrays, strings and numbers."""
        n = self._require_fitted()
        out: StateDict = {
            'kind': self.kind,
            'format_version': STATE_DICT_VERSION,
            'n_components': n,
            'bounds_margin': self.bounds_margin,
            'code_low': self._code_low.copy(),
            'code_high': self._code_high.copy(),
        }
        out.update(self._extra_state())
        return out

    @abstractmethod
    def _extra_state(self) -> StateDict:
        """The reducer-specific entries of the state dict."""

    @classmethod
    def from_state_dict(cls, d: Mapping[str, Any]) -> Reducer:
        """Rebuild a reducer from :meth:`state_dict` output (or its np.load'ed copy).

        Called on :class:`Reducer` it builds whichever kind the dict names; called on a
        subclass it refuses a dict of another kind.
        """
        kind = _get_str(d, 'kind')
        target = REDUCERS.get(kind)
        if target is None:
            msg = f'unknown reducer kind {kind!r} in state dict; known kinds: {_known()}'
            raise ReducerError(msg)
        if cls is not Reducer and cls is not target:
            msg = f'state dict is of kind {kind!r}, not {cls.kind!r}'
            raise ReducerError(msg)
        version = _get_int(d, 'format_version')
        if version != STATE_DICT_VERSION:
            msg = f'reducer state dict has version {version}, expected {STATE_DICT_VERSION}'
            raise ReducerError(msg)
        n = _get_int(d, 'n_components')
        if n < 1:
            msg = f'reducer state dict has n_components {n}, expected >= 1'
            raise ReducerError(msg)
        try:
            margin = _check_margin(_get_float(d, 'bounds_margin'))
        except ConfigError as err:
            raise ReducerError(str(err)) from err
        obj = target._from_extra_state(d, n, margin)
        obj._n = n
        obj._code_low = _get_array(d, 'code_low', (n,))
        obj._code_high = _get_array(d, 'code_high', (n,))
        return obj

    @classmethod
    @abstractmethod
    def _from_extra_state(cls, d: Mapping[str, Any], n: int, bounds_margin: float) -> Self:
        """Build an instance whose parameters come from the reducer-specific entries."""


class IdentityReducer(Reducer):
    """Codes are the first d state variables; the control for plain Q-learning (d = n).

    Args:
        low, high: Optional state box (both or neither). With a box the reducer is ready at
            construction (n = len(low)) and its code bounds are the box itself, without margin;
            ``fit`` is then optional and only records the mean used by ``inverse_transform``.
        bounds_margin: Margin of the data-derived code bounds when no box is given.

    ``inverse_transform`` of a d-dim code fills the missing variables with the fit data's mean
    (the best constant under squared error), or the box centre if never fitted on data.
    """

    kind = 'identity'

    def __init__(
        self,
        low: object | None = None,
        high: object | None = None,
        *,
        bounds_margin: float = 0.1,
    ) -> None:
        super().__init__(bounds_margin=bounds_margin)
        self._box: tuple[np.ndarray, np.ndarray] | None = None
        self._mean = np.empty(0)
        if low is None and high is None:
            return
        if low is None or high is None:
            msg = 'IdentityReducer needs both low and high, or neither'
            raise ConfigError(msg)
        lo = np.array(low, dtype=np.float64)
        hi = np.array(high, dtype=np.float64)
        if lo.ndim != 1 or lo.shape != hi.shape or lo.shape[0] == 0:
            msg = f'low and high must be 1-D of equal length >= 1, got {lo.shape} and {hi.shape}'
            raise ConfigError(msg)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            msg = f'low and high must be finite with low < high, got low={lo} high={hi}'
            raise ConfigError(msg)
        self._box = (lo, hi)
        self._n = lo.shape[0]
        self._mean = 0.5 * (lo + hi)
        self._code_low, self._code_high = lo.copy(), hi.copy()

    def _fit_width(self, width: int) -> int:
        if self._box is not None and width != self._box[0].shape[0]:
            msg = f'IdentityReducer was built for {self._box[0].shape[0]} variables, got {width}'
            raise ReducerError(msg)
        return width

    def _fit(self, states: np.ndarray) -> None:
        self._mean = states.mean(axis=0)

    def _fit_bounds(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._box is not None:
            return self._box[0].copy(), self._box[1].copy()
        return super()._fit_bounds(states)

    def _transform_full(self, states: np.ndarray) -> np.ndarray:
        return states.copy()

    def transform_unchecked(self, states: np.ndarray, d: int) -> np.ndarray:
        # A copy, so that a caller keeping the code is not aliased to the caller's state.
        return states[..., :d].copy()

    def affine(self) -> tuple[np.ndarray, np.ndarray] | None:
        n = self._require_fitted()
        return np.zeros(n), np.eye(n)

    def _inverse_unchecked(self, codes: np.ndarray) -> np.ndarray:
        d = codes.shape[-1]
        rest = np.broadcast_to(self._mean[d:], codes.shape[:-1] + (self._mean.shape[0] - d,))
        return np.concatenate([codes, rest], axis=-1)

    def _extra_state(self) -> StateDict:
        has_box = self._box is not None
        return {
            'mean': self._mean.copy(),
            'has_box': int(has_box),
            'box_low': self._box[0].copy() if self._box is not None else np.empty(0),
            'box_high': self._box[1].copy() if self._box is not None else np.empty(0),
        }

    @classmethod
    def _from_extra_state(cls, d: Mapping[str, Any], n: int, bounds_margin: float) -> Self:
        if _get_int(d, 'has_box'):
            obj = cls(
                _get_array(d, 'box_low', (n,)),
                _get_array(d, 'box_high', (n,)),
                bounds_margin=bounds_margin,
            )
        else:
            obj = cls(bounds_margin=bounds_margin)
        obj._mean = _get_array(d, 'mean', (n,))
        return obj


class _LinearReducer(Reducer):
    """Shared machinery: code = ((x - mean) / scale) @ P^T for an n x n matrix P of rows."""

    def __init__(self, *, standardize: bool = True, bounds_margin: float = 0.1) -> None:
        super().__init__(bounds_margin=bounds_margin)
        if not isinstance(standardize, (bool, np.bool_)):
            msg = f'standardize must be a bool, got {standardize!r}'
            raise ConfigError(msg)
        self.standardize = bool(standardize)
        self._mean = np.empty(0)
        self._scale = np.empty(0)
        self._rows = np.empty((0, 0))
        self._forward = np.empty((0, 0))
        self._backward: dict[int, np.ndarray] = {}

    @property
    def mean(self) -> np.ndarray:
        """Mean of the fit states (the centre of the projection), shape (n,)."""
        self._require_fitted()
        return self._mean.copy()

    @property
    def scale(self) -> np.ndarray:
        """Per-variable divisor applied before projecting (all 1 without standardisation)."""
        self._require_fitted()
        return self._scale.copy()

    def _set_projection(self, mean: np.ndarray, scale: np.ndarray, rows: np.ndarray) -> None:
        """Precompute the forward matrix; reconstruction matrices are built per d on first use."""
        self._mean, self._scale, self._rows = mean, scale, rows
        # codes = (x - mean) @ forward, with the 1/scale folded into the matrix.
        self._forward = np.ascontiguousarray(rows.T / scale[:, None])
        # Not precomputed: n pseudo-inverses cost O(n^4), and inversion is not a hot path.
        self._backward = {}

    def _backward_matrix(self, d: int) -> np.ndarray:
        mat = self._backward.get(d)
        if mat is None:
            mat = np.ascontiguousarray(self._reconstruction(self._rows[:d]) * self._scale)
            self._backward[d] = mat
        return mat

    @abstractmethod
    def _reconstruction(self, rows_d: np.ndarray) -> np.ndarray:
        """(d, n) matrix M with standardised reconstruction z_hat = code @ M."""

    def _transform_full(self, states: np.ndarray) -> np.ndarray:
        codes: np.ndarray = (states - self._mean) @ self._forward
        return codes

    def affine(self) -> tuple[np.ndarray, np.ndarray] | None:
        self._require_fitted()
        return self._mean.copy(), self._forward.copy()

    def _inverse_unchecked(self, codes: np.ndarray) -> np.ndarray:
        recon: np.ndarray = self._mean + codes @ self._backward_matrix(codes.shape[-1])
        return recon


class PCAReducer(_LinearReducer):
    """Principal component analysis of the demonstration states (thesis Eq. 2.8-2.10).

    Fit: centre on the demonstration mean, optionally divide each variable by its std, take the
    covariance, eigen-decompose it (``np.linalg.eigh``), sort by descending eigenvalue and fix
    each eigenvector's sign so its largest-magnitude entry is positive (deterministic output).
    W_d is the first d eigenvectors and the code is ``((x - mean) / std) @ W_d`` (Eq. 2.10 with
    the centring made explicit).

    Args:
        standardize: Divide each variable by its demonstration std before PCA (default True).
            The thesis does not say; Mountain Car's positions and velocities differ ~25x in scale,
            so plain covariance PCA would be all position. ``False`` gives plain covariance PCA.
            A variable that is constant in the demonstrations is left unscaled.
        bounds_margin: Margin of the code bounds (module docstring).

    Reconstruction is exact at d = n. PCA minimises the squared error in the space it was fitted
    in, so with ``standardize=False`` the per-state reprojection error is non-increasing in d;
    with standardisation that holds in standardised units, while the errors reported here are in
    the original units.
    """

    kind = 'pca'

    def __init__(self, *, standardize: bool = True, bounds_margin: float = 0.1) -> None:
        super().__init__(standardize=standardize, bounds_margin=bounds_margin)
        self._eigenvalues = np.empty(0)

    @property
    def eigenvalues(self) -> np.ndarray:
        """Covariance eigenvalues in descending order (clipped at 0), shape (n,)."""
        self._require_fitted()
        return self._eigenvalues.copy()

    @property
    def explained_variance_ratio(self) -> np.ndarray:
        """Share of the (standardised) variance carried by each component; sums to 1."""
        self._require_fitted()
        ratio: np.ndarray = self._eigenvalues / self._eigenvalues.sum()
        return ratio

    @property
    def components(self) -> np.ndarray:
        """Principal axes as rows (n, n), in the (standardised) space PCA was fitted in."""
        self._require_fitted()
        return self._rows.copy()

    def _fit(self, states: np.ndarray) -> None:
        mean, scale = _safe_scale(states, self.standardize)
        z = (states - mean) / scale
        cov = z.T @ z / max(states.shape[0] - 1, 1)
        evals, evecs = np.linalg.eigh(cov)
        order = np.argsort(-evals, kind='stable')
        evals = np.clip(evals[order], 0.0, None)
        if evals.sum() <= 0.0:
            msg = 'PCA found no variance in the fit states'
            raise ReducerError(msg)
        rows = evecs[:, order].T.copy()
        # Eigenvectors are defined up to sign: make the largest-magnitude entry positive.
        lead = np.argmax(np.abs(rows), axis=1)
        signs = np.where(rows[np.arange(rows.shape[0]), lead] < 0.0, -1.0, 1.0)
        rows *= signs[:, None]
        self._eigenvalues = evals
        self._set_projection(mean, scale, rows)

    def _reconstruction(self, rows_d: np.ndarray) -> np.ndarray:
        # Orthonormal rows: the pseudo-inverse is the transpose.
        return rows_d

    def _extra_state(self) -> StateDict:
        return {
            'standardize': int(self.standardize),
            'mean': self._mean.copy(),
            'scale': self._scale.copy(),
            'components': self._rows.copy(),
            'eigenvalues': self._eigenvalues.copy(),
        }

    @classmethod
    def _from_extra_state(cls, d: Mapping[str, Any], n: int, bounds_margin: float) -> Self:
        obj = cls(standardize=bool(_get_int(d, 'standardize')), bounds_margin=bounds_margin)
        obj._eigenvalues = _get_array(d, 'eigenvalues', (n,))
        if obj._eigenvalues.sum() <= 0.0:
            msg = 'reducer state dict has eigenvalues that sum to 0'
            raise ReducerError(msg)
        obj._set_projection(
            _get_array(d, 'mean', (n,)),
            _get_array(d, 'scale', (n,)),
            _get_array(d, 'components', (n, n)),
        )
        return obj


class SparseRandomProjectionReducer(_LinearReducer):
    """Very sparse random projection (Li, Hastie and Church 2006; thesis Sec 2.2.2).

    An n x n matrix R is drawn with i.i.d. entries ``sqrt(s) * {+1 w.p. 1/(2s), 0 w.p. 1 - 1/s,
    -1 w.p. 1/(2s)}``, s = sqrt(n) by default (density 1/sqrt(n), Li et al.'s recommendation).
    The code in d dimensions uses the first d rows: ``((x - mean) / std) @ R[:d].T``, with the
    same centring and standardisation as :class:`PCAReducer`, fitted on the demonstrations. The
    thesis writes the entries as +-sqrt(s/n); the constant 1/sqrt(n) only rescales the codes,
    which the code bounds normalise away, and a d-dependent 1/sqrt(d) would break nesting.

    A row that comes out all zero carries no information (likely for small n: 1/16 per row at
    n = 4), so such a row is redrawn; for large n this changes nothing measurable.
    ``inverse_transform`` uses the pseudo-inverse of the first d rows; it is exact at d = n only
    when R is invertible, which a random sparse matrix need not be.

    Args:
        seed: Seed of the generator drawing R (drawn in ``fit``, when n is known; refitting with
            the same seed and width gives the same R).
        s: Sparsity parameter (>= 1); None means sqrt(n).
        standardize: As for :class:`PCAReducer`.
        bounds_margin: Margin of the code bounds (module docstring).
    """

    kind = 'random'
    _MAX_REDRAWS = 10000

    def __init__(
        self,
        *,
        seed: int = 0,
        s: float | None = None,
        standardize: bool = True,
        bounds_margin: float = 0.1,
    ) -> None:
        super().__init__(standardize=standardize, bounds_margin=bounds_margin)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            msg = f'seed must be a non-negative int, got {seed!r}'
            raise ConfigError(msg)
        if s is not None:
            if isinstance(s, bool) or not isinstance(s, (int, float, np.integer, np.floating)):
                msg = f's must be a number >= 1 or None, got {s!r}'
                raise ConfigError(msg)
            if not np.isfinite(s) or s < 1.0:
                msg = f's must be finite and >= 1, got {s!r}'
                raise ConfigError(msg)
        self.seed = int(seed)
        self.s = None if s is None else float(s)
        self._s_used = float('nan')

    @property
    def matrix(self) -> np.ndarray:
        """The n x n random matrix R; row i is code component i."""
        self._require_fitted()
        return self._rows.copy()

    @property
    def s_used(self) -> float:
        """The sparsity parameter actually used (sqrt(n) unless given)."""
        self._require_fitted()
        return self._s_used

    @staticmethod
    def draw_matrix(rng: np.random.Generator, n_rows: int, n_cols: int, s: float) -> np.ndarray:
        """Draw Li et al.'s sparse matrix (n_rows, n_cols), redrawing all-zero rows."""
        p_half = 1.0 / (2.0 * s)
        root = np.sqrt(s)

        def draw(shape: tuple[int, ...]) -> np.ndarray:
            u = rng.random(shape)
            return np.where(u < p_half, -root, np.where(u < 2.0 * p_half, root, 0.0))

        mat = draw((n_rows, n_cols))
        for i in range(n_rows):
            tries = 0
            while not mat[i].any():
                tries += 1
                if tries > SparseRandomProjectionReducer._MAX_REDRAWS:
                    msg = f'could not draw a non-zero row of width {n_cols} with s={s}'
                    raise ReducerError(msg)
                mat[i] = draw((n_cols,))
        return mat

    def _fit(self, states: np.ndarray) -> None:
        n = states.shape[1]
        s = float(np.sqrt(n)) if self.s is None else self.s
        rng = np.random.default_rng(self.seed)
        rows = self.draw_matrix(rng, n, n, s)
        mean, scale = _safe_scale(states, self.standardize)
        self._s_used = s
        self._set_projection(mean, scale, rows)

    def _reconstruction(self, rows_d: np.ndarray) -> np.ndarray:
        # z_hat = pinv(R_d) @ c, i.e. c @ pinv(R_d).T in row form.
        return np.linalg.pinv(rows_d).T

    def _extra_state(self) -> StateDict:
        return {
            'seed': self.seed,
            's': -1.0 if self.s is None else self.s,
            's_used': self._s_used,
            'standardize': int(self.standardize),
            'mean': self._mean.copy(),
            'scale': self._scale.copy(),
            'matrix': self._rows.copy(),
        }

    @classmethod
    def _from_extra_state(cls, d: Mapping[str, Any], n: int, bounds_margin: float) -> Self:
        s = _get_float(d, 's')
        try:
            obj = cls(
                seed=_get_int(d, 'seed'),
                s=None if s < 0 else s,
                standardize=bool(_get_int(d, 'standardize')),
                bounds_margin=bounds_margin,
            )
        except ConfigError as err:
            raise ReducerError(f'bad reducer state dict: {err}') from err
        obj._s_used = _get_float(d, 's_used')
        obj._set_projection(
            _get_array(d, 'mean', (n,)),
            _get_array(d, 'scale', (n,)),
            _get_array(d, 'matrix', (n, n)),
        )
        return obj


def _reducer_class(kind: str, obj: object) -> type[Reducer]:
    if not (isinstance(obj, type) and issubclass(obj, Reducer)):
        msg = f'reducer kind {kind!r}: its entry point names no Reducer subclass, got {obj!r}'
        raise ReducerError(msg)
    return obj


REDUCERS: Registry[type[Reducer]] = Registry('reducer kind', _reducer_class, ReducerError)
"""Registry of reducer kinds, by class or by entry point ``"module:Class"`` (imported when the
kind is first asked for); more join with :func:`register_reducer`."""


def register_reducer(cls: type[Reducer]) -> type[Reducer]:
    """Add a Reducer subclass under its ``kind``; usable as a class decorator."""
    if not cls.kind:
        msg = f'{cls.__name__} has no kind'
        raise ReducerError(msg)
    REDUCERS.register(cls.kind, cls)
    return cls


for _cls in (IdentityReducer, PCAReducer, SparseRandomProjectionReducer):
    register_reducer(_cls)
del _cls
# The kinds that live in their own modules, by entry point: a checkpoint naming 'cae' loads
# without further imports, and neither module is imported before it is needed (fitting a CAE
# imports torch, a Kernel PCA scipy; importing the modules imports neither).
REDUCERS.register('cae', 'idrrl_learner.reducers_cae:CAEReducer')
REDUCERS.register('kpca', 'idrrl_learner.reducers_kpca:KernelPCAReducer')


def _known() -> str:
    return ', '.join(sorted(REDUCERS))


def make_reducer(kind: str, **kw: Any) -> Reducer:
    """Build an unfitted reducer of ``kind`` ('identity', 'pca', 'random', ...)."""
    cls = REDUCERS.get(kind)
    if cls is None:
        msg = f'unknown reducer kind {kind!r}; known kinds: {_known()}'
        raise ReducerError(msg)
    try:
        return cls(**kw)
    except TypeError as err:
        msg = f'bad arguments for reducer {kind!r}: {err}'
        raise ReducerError(msg) from err
