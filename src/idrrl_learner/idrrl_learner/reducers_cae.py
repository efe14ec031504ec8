"""Cascade of autoencoders (CAE, thesis Sec 4.4): a non-linear reducer with nested codes.

The cascade is n small autoencoders, one per code dimension, each encoding the *whole*
(standardised) state z = (x - mean) / std to a single code unit:

    c_i = enc_i(z),   AE_i(z) = dec_i(c_i),   i = 1..n

AE_1 is trained to reconstruct z; AE_d is trained to reconstruct the residual the earlier ones
leave (Eq. 4.4)::

    y_d = z - sum_{i<d} AE_i(z)

so that each autoencoder encodes only what the lower-dimension ones could not. The code in d
dimensions is (c_1, ..., c_d): the first d codes, so every dimension is a superset of the
lower ones (``transform(x, d)[..., :d-1] == transform(x, d-1)`` exactly) and the first code
carries as much as one number can. The reconstruction from d codes is the sum of the first d
decoders' outputs, mapped back to the state's units.

Architecture. The thesis does not give hidden sizes, activations or the optimiser (it shows
one hidden layer in Fig 2.2 and names sigmoid, tanh and Gaussian activations). Chosen here,
small on purpose: encoder n -> ``hidden`` (tanh) -> 1 (linear), decoder 1 -> ``hidden``
(tanh) -> n (linear), ``hidden`` = 16 by default; Glorot-uniform weights, zero biases; Adam
(``learning_rate``) on the mean squared error, minibatches of ``batch_size``; float64
throughout (the networks are tiny, so double precision costs little and lets the numpy and
torch encoders agree to ~1e-15).

Validation and early stopping (Sec 4.4.2). The validation set is a uniform grid of
``grid_points`` (4) values per variable over the state box, ``grid_points ** n`` states
(``np.linspace`` from low to high on each axis, corners included). Above
``max_validation_points`` (4,096, i.e. beyond n = 6) a seeded subsample of that grid is used:
``max_validation_points`` distinct grid points drawn without replacement (a generator seeded
with ``seed``), so that an 8-variable swimmer validates on 4,096 of its 65,536 grid points.
After each epoch the validation MSE of the autoencoder being trained is measured against the
grid's own residual; training stops when it has not improved (by a relative 1e-4) for
``patience`` epochs (but not before ``min_epochs``), or at ``max_epochs``, and the weights of
the best epoch are kept.

``validation='holdout'`` replaces the grid by a seeded 10% of the fit states (not trained
on); it is not the thesis's rule, and exists to measure what the grid costs (Fig 4.17).

State box: the constructor's ``low`` / ``high`` (the domain's ``DomainSpec.state_low`` /
``state_high``); when they are not given, the bounding box of the fit data is used instead,
which makes the grid cover only the demonstrated region.

Determinism: training runs under ``torch.random.fork_rng`` with ``torch.manual_seed(seed)``
(the caller's global torch RNG state is restored afterwards), draws the initial weights and
the minibatch order from a local ``torch.Generator`` seeded with ``seed``, enables
``torch.use_deterministic_algorithms`` and uses ``num_threads`` torch threads (1 by default;
previous settings are restored afterwards). The grid subsample comes from a local numpy
generator. Two fits with the same data, seed and settings give bit-identical weights on one
machine.

Per-step encoding never touches torch. After training the weights are exported to numpy and
the n encoders are fused into two matrix products::

    codes = tanh(x @ A + b1) @ B

where A (n, n * hidden + 1) holds every encoder's first layer with the standardisation folded
in and B (n * hidden + 1, n) is block-diagonal with each encoder's output layer, its last row
the output biases (read through one constant hidden unit). That costs four numpy calls per
state, whatever n (``bench/encode_cost.py`` measures it against PCA and
against the torch encoder, :meth:`CAEReducer.transform_torch`). torch is imported only by
:meth:`~idrrl_learner.reducers.Reducer.fit`, :meth:`CAEReducer.transform_torch`,
:meth:`CAEReducer.save_torch` and :meth:`CAEReducer.load_torch`: a fitted CAE loaded from a
checkpoint encodes without it.

Persistence: :meth:`~idrrl_learner.reducers.Reducer.state_dict` stores the weights as numpy
arrays (the learner's ``.npz`` checkpoints hold it without pickle), and :meth:`save_torch` /
:meth:`load_torch` write and read the same content as a torch file, loaded with
``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

import contextlib
import pickle
import time
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

import numpy as np

from idrrl_learner.atomic import atomic_open
from idrrl_learner.errors import ConfigError, ReducerError
from idrrl_learner.reducers import (
    Reducer,
    StateDict,
    _get_array,
    _get_float,
    _get_int,
    _get_str,
    _safe_scale,
    register_reducer,
)
from idrrl_learner.validation import as_states

if TYPE_CHECKING:
    import torch

TORCH_FORMAT = 'idrrl-cae'
"""Marker stored in every torch file written by :meth:`CAEReducer.save_torch`."""
TORCH_FORMAT_VERSION = 1

# Relative improvement of the validation loss that resets the early-stopping patience.
_MIN_REL_IMPROVEMENT = 1e-4
# Largest grid whose points are enumerated by index (choice without replacement); beyond it
# (n > 31 at 4 points per axis) grid points are drawn digit by digit.
_MAX_ENUMERABLE = 2**62

VALIDATION_KINDS = ('grid', 'holdout')
"""Early-stopping sets: the thesis's grid over the state box, or held-out fit states."""
HOLDOUT_FRACTION = 0.1
"""Share of the fit states held out for early stopping with ``validation='holdout'``."""

# Pre-activation of the encoder's constant hidden unit: tanh(40.0) == 1.0 exactly in float64.
_SATURATE = 40.0

_WEIGHT_NAMES = ('enc_w1', 'enc_b1', 'enc_w2', 'enc_b2', 'dec_w1', 'dec_b1', 'dec_w2', 'dec_b2')


def _weight_shapes(n: int, h: int) -> dict[str, tuple[int, ...]]:
    """Shapes of the exported weights of n autoencoders with ``h`` hidden units each."""
    return {
        'enc_w1': (n, h, n), 'enc_b1': (n, h), 'enc_w2': (n, h), 'enc_b2': (n,),
        'dec_w1': (n, h), 'dec_b1': (n, h), 'dec_w2': (n, n, h), 'dec_b2': (n, n),
    }


def _int_param(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        msg = f'{name} must be an int >= {minimum}, got {value!r}'
        raise ConfigError(msg)
    return int(value)


def _positive_float(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        msg = f'{name} must be a positive number, got {value!r}'
        raise ConfigError(msg)
    out = float(value)
    if not np.isfinite(out) or out <= 0.0:
        msg = f'{name} must be finite and > 0, got {value!r}'
        raise ConfigError(msg)
    return out


def validation_grid(low: np.ndarray, high: np.ndarray, points: int = 4, max_points: int = 4096,
                    seed: int = 0) -> np.ndarray:
    """The uniform ``points ** n`` grid over the box [low, high], or a seeded subsample of it.

    Each axis takes ``np.linspace(low_k, high_k, points)``. When the grid has more than
    ``max_points`` points, ``max_points`` distinct grid points are drawn without replacement
    by a generator seeded with ``seed`` (sorted by grid index, so the order is reproducible).
    Returns an array (m, n), m = min(points ** n, max_points).
    """
    lo = np.asarray(low, dtype=np.float64)
    hi = np.asarray(high, dtype=np.float64)
    n = lo.shape[0]
    total = points**n  # a Python int: exact for any n
    if total <= max_points:
        index = np.arange(total, dtype=np.int64)
        digits = (index[:, None] // points ** np.arange(n, dtype=np.int64)) % points
    elif total <= _MAX_ENUMERABLE:
        rng = np.random.default_rng(seed)
        index = np.sort(rng.choice(total, size=max_points, replace=False))
        digits = (index[:, None] // points ** np.arange(n, dtype=np.int64)) % points
    else:
        # 4^32 and beyond: a draw of max_points random digits per axis repeats a point with
        # probability ~ max_points^2 / 4^n, which is 0 to double precision here.
        rng = np.random.default_rng(seed)
        digits = rng.integers(0, points, size=(max_points, n))
    frac = digits / (points - 1)
    grid: np.ndarray = lo + frac * (hi - lo)
    return grid


@contextlib.contextmanager
def _torch_session(seed: int, num_threads: int) -> Iterator[Any]:
    """Seeded, deterministic, ``num_threads``-thread torch; every global setting restored."""
    import torch

    previous_threads = torch.get_num_threads()
    previous_det = torch.are_deterministic_algorithms_enabled()
    previous_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    try:
        torch.set_num_threads(num_threads)
        torch.use_deterministic_algorithms(True)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            yield torch
    finally:
        torch.use_deterministic_algorithms(previous_det, warn_only=previous_warn)
        torch.set_num_threads(previous_threads)


class _TrainSettings:
    """The training hyper-parameters, in one place for :func:`_train_cascade`."""

    def __init__(self, r: CAEReducer) -> None:
        self.hidden = r.hidden
        self.seed = r.seed
        self.max_epochs = r.max_epochs
        self.min_epochs = r.min_epochs
        self.patience = r.patience
        self.batch_size = r.batch_size
        self.learning_rate = r.learning_rate
        self.num_threads = r.num_threads


def _glorot(fan_out: int, fan_in: int, gen: torch.Generator) -> torch.Tensor:
    import torch

    bound = float(np.sqrt(6.0 / (fan_in + fan_out)))
    w = torch.empty(fan_out, fan_in, dtype=torch.float64)
    w.uniform_(-bound, bound, generator=gen)
    return w


def _train_cascade(z_train: np.ndarray, z_val: np.ndarray,
                   s: _TrainSettings) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Train the n autoencoders in turn on the residuals (Eq. 4.4); numpy weights + history."""
    n = z_train.shape[1]
    h = s.hidden
    # One autoencoder's parameters, in the order they are packed into one flat vector (Adam
    # over one tensor costs a fraction of Adam over eight; torch's per-call overhead, not the
    # arithmetic, dominates at these sizes).
    shapes = [(h, n), (h,), (1, h), (1,), (h, 1), (h,), (n, h), (n,)]
    sizes = [int(np.prod(sh)) for sh in shapes]
    out = {k: np.zeros(v) for k, v in _weight_shapes(n, h).items()}
    hist = {k: np.zeros(n) for k in ('val_loss', 'train_loss', 'epochs', 'best_epoch')}
    with _torch_session(s.seed, s.num_threads) as torch:
        gen = torch.Generator().manual_seed(s.seed)
        xt = torch.from_numpy(np.ascontiguousarray(z_train))
        xv = torch.from_numpy(np.ascontiguousarray(z_val))
        rt = xt.clone()  # residual targets y_d on the fit data
        rv = xv.clone()  # ... and on the validation grid
        n_fit = xt.shape[0]

        def unpack(theta: torch.Tensor) -> list[torch.Tensor]:
            return [p.view(sh) for p, sh in zip(torch.split(theta, sizes), shapes, strict=True)]

        def ae(theta: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
            w1, b1, w2, b2, v1, c1, v2, c2 = unpack(theta)
            code = torch.addmm(b2, torch.tanh(torch.addmm(b1, x, w1.T)), w2.T)   # (B, 1)
            return torch.addmm(c2, torch.tanh(torch.addmm(c1, code, v1.T)), v2.T)  # (B, n)

        for i in range(n):
            init = [_glorot(h, n, gen), torch.zeros(h, dtype=torch.float64),
                    _glorot(1, h, gen), torch.zeros(1, dtype=torch.float64),
                    _glorot(h, 1, gen), torch.zeros(h, dtype=torch.float64),
                    _glorot(n, h, gen), torch.zeros(n, dtype=torch.float64)]
            theta = torch.cat([p.reshape(-1) for p in init]).requires_grad_(True)
            opt = torch.optim.Adam([theta], lr=s.learning_rate)
            best = float('inf')
            best_theta = theta.detach().clone()
            best_epoch = 0
            stale = 0
            epoch = 0
            for epoch in range(1, s.max_epochs + 1):
                order = torch.randperm(n_fit, generator=gen)
                for start in range(0, n_fit, s.batch_size):
                    idx = order[start:start + s.batch_size]
                    opt.zero_grad(set_to_none=True)
                    loss = torch.nn.functional.mse_loss(ae(theta, xt[idx]), rt[idx])
                    loss.backward()
                    opt.step()
                with torch.no_grad():
                    val = float(torch.nn.functional.mse_loss(ae(theta, xv), rv))
                if val < best * (1.0 - _MIN_REL_IMPROVEMENT):
                    best, best_epoch, stale = val, epoch, 0
                    best_theta = theta.detach().clone()
                else:
                    stale += 1
                    if stale >= s.patience and epoch >= s.min_epochs:
                        break
            with torch.no_grad():
                recon_t = ae(best_theta, xt)
                hist['train_loss'][i] = float(torch.nn.functional.mse_loss(recon_t, rt))
                # The next autoencoder learns what this one left (Eq. 4.4).
                rt -= recon_t
                rv -= ae(best_theta, xv)
            hist['val_loss'][i] = best
            hist['epochs'][i] = epoch
            hist['best_epoch'][i] = best_epoch
            w1, b1, w2, b2, v1, c1, v2, c2 = (p.numpy() for p in unpack(best_theta))
            out['enc_w1'][i] = w1
            out['enc_b1'][i] = b1
            out['enc_w2'][i] = w2[0]
            out['enc_b2'][i] = b2[0]
            out['dec_w1'][i] = v1[:, 0]
            out['dec_b1'][i] = c1
            out['dec_w2'][i] = v2
            out['dec_b2'][i] = c2
    return out, hist


class CAEReducer(Reducer):
    """Cascade of n single-code autoencoders (thesis Sec 4.4, Eq. 4.4); see the module doc.

    Args:
        low, high: The state box the validation grid covers (both or neither), normally the
            domain's ``state_low`` / ``state_high``; without them, the fit data's bounding box.
        hidden: Hidden units in each encoder's and each decoder's one hidden layer.
        seed: Seed of the weight initialisation, minibatch order and grid subsample.
        max_epochs, min_epochs, patience: Early stopping on the validation grid, per
            autoencoder (module doc).
        batch_size: Minibatch size of Adam.
        learning_rate: Adam's step size.
        grid_points: Grid values per state variable of the validation set (thesis: 4).
        max_validation_points: Cap on the validation set; above it a seeded subsample.
        standardize: Standardise each variable by the demonstrations' mean and std before the
            autoencoders (as :class:`~idrrl_learner.reducers.PCAReducer` does); otherwise only
            centre it.
        bounds_margin: Margin of the code bounds (see :mod:`idrrl_learner.reducers`).
        num_threads: torch threads used for training.
        validation: ``'grid'`` (the thesis's uniform grid over the state box, default) or
            ``'holdout'``: early stopping on a seeded 10% of the fit states, which are then not
            trained on. The grid penalises any fit that maps the box's off-demonstration
            corners badly, so it stops early and keeps the cascade close to linear on data
            that fill little of their box; 'holdout' is the ordinary alternative, reported
            beside the thesis's choice in Fig 4.17.

    Fitting needs at least ``min_distinct_states`` (10) distinct states.
    """

    kind = 'cae'
    min_distinct_states = 10

    def __init__(
        self,
        low: object | None = None,
        high: object | None = None,
        *,
        hidden: int = 16,
        seed: int = 0,
        max_epochs: int = 200,
        min_epochs: int = 5,
        patience: int = 10,
        batch_size: int = 128,
        learning_rate: float = 5e-3,
        grid_points: int = 4,
        max_validation_points: int = 4096,
        standardize: bool = True,
        bounds_margin: float = 0.1,
        num_threads: int = 1,
        validation: str = 'grid',
    ) -> None:
        super().__init__(bounds_margin=bounds_margin)
        if validation not in VALIDATION_KINDS:
            msg = f'validation must be one of {VALIDATION_KINDS}, got {validation!r}'
            raise ConfigError(msg)
        self.validation = str(validation)
        self.hidden = _int_param('hidden', hidden, 1)
        self.seed = _int_param('seed', seed, 0)
        self.max_epochs = _int_param('max_epochs', max_epochs, 1)
        self.min_epochs = _int_param('min_epochs', min_epochs, 0)
        self.patience = _int_param('patience', patience, 1)
        self.batch_size = _int_param('batch_size', batch_size, 1)
        self.learning_rate = _positive_float('learning_rate', learning_rate)
        self.grid_points = _int_param('grid_points', grid_points, 2)
        self.max_validation_points = _int_param('max_validation_points',
                                                max_validation_points, 1)
        self.num_threads = _int_param('num_threads', num_threads, 1)
        if not isinstance(standardize, (bool, np.bool_)):
            msg = f'standardize must be a bool, got {standardize!r}'
            raise ConfigError(msg)
        self.standardize = bool(standardize)
        self._box = self._check_box(low, high)
        self._box_used = (np.empty(0), np.empty(0))
        self._mean = np.empty(0)
        self._scale = np.empty(0)
        self._w: dict[str, np.ndarray] = {}
        self._history: dict[str, np.ndarray] = {}
        self._fit_seconds = float('nan')
        self._fwd1 = np.empty((0, 0))
        self._b1 = np.empty(0)
        self._fwd2 = np.empty((0, 0))
        self._torch_cache: Any = None

    @staticmethod
    def _check_box(low: object | None, high: object | None) -> tuple[np.ndarray,
                                                                     np.ndarray] | None:
        if low is None and high is None:
            return None
        if low is None or high is None:
            msg = 'CAEReducer needs both low and high, or neither'
            raise ConfigError(msg)
        try:
            lo = np.array(low, dtype=np.float64)
            hi = np.array(high, dtype=np.float64)
        except (TypeError, ValueError) as err:
            msg = f'low and high must be numeric, got {low!r} and {high!r}'
            raise ConfigError(msg) from err
        if lo.ndim != 1 or lo.shape != hi.shape or lo.shape[0] == 0:
            msg = f'low and high must be 1-D of equal length >= 1, got {lo.shape} and {hi.shape}'
            raise ConfigError(msg)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            msg = f'low and high must be finite with low < high, got low={lo} high={hi}'
            raise ConfigError(msg)
        return lo, hi

    # -- introspection -----------------------------------------------------------------------

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """The state box the validation grid covered: the given box or the fit data's."""
        self._require_fitted()
        return self._box_used[0].copy(), self._box_used[1].copy()

    @property
    def training_history(self) -> dict[str, np.ndarray]:
        """Per autoencoder (n,): best validation MSE, training MSE at the kept weights, epochs
        run and the epoch whose weights were kept (standardised units)."""
        self._require_fitted()
        return {k: v.copy() for k, v in self._history.items()}

    @property
    def fit_seconds(self) -> float:
        """Wall-clock seconds of the last training (NaN for a reducer loaded from a file)."""
        return self._fit_seconds

    @property
    def weights(self) -> dict[str, np.ndarray]:
        """The exported numpy weights (copies), keyed as in the state dict."""
        self._require_fitted()
        return {k: v.copy() for k, v in self._w.items()}

    # -- fitting -----------------------------------------------------------------------------

    def _fit_width(self, width: int) -> int:
        if self._box is not None and width != self._box[0].shape[0]:
            msg = f'CAEReducer was built for a box of {self._box[0].shape[0]} variables, ' \
                  f'got states of {width}'
            raise ReducerError(msg)
        return width

    def _fit(self, states: np.ndarray) -> None:
        t0 = time.perf_counter()
        mean, scale = _safe_scale(states, self.standardize)
        if self._box is not None:
            low, high = self._box
        else:
            low, high = states.min(axis=0), states.max(axis=0)
        z = (states - mean) / scale
        if self.validation == 'grid':
            grid = validation_grid(low, high, self.grid_points, self.max_validation_points,
                                   self.seed)
            z_fit, z_val = z, (grid - mean) / scale
        else:
            # 'holdout': a seeded HOLDOUT_FRACTION of the fit states validates, the rest trains.
            order = np.random.default_rng(self.seed).permutation(z.shape[0])
            n_val = max(1, int(round(HOLDOUT_FRACTION * z.shape[0])))
            z_fit, z_val = z[np.sort(order[n_val:])], z[np.sort(order[:n_val])]
        weights, history = _train_cascade(z_fit, z_val, _TrainSettings(self))
        self._box_used = (np.array(low, dtype=np.float64), np.array(high, dtype=np.float64))
        self._set_weights(mean, scale, weights)
        self._history = history
        self._fit_seconds = time.perf_counter() - t0

    def _set_weights(self, mean: np.ndarray, scale: np.ndarray,
                     weights: dict[str, np.ndarray]) -> None:
        """Store the weights and fuse the n encoders into the two-matmul numpy encoder."""
        n, h = weights['enc_w1'].shape[0], weights['enc_w1'].shape[1]
        self._mean, self._scale, self._w = mean, scale, weights
        # pre-activations = W1 ((x - mean) / scale) + b1 = (W1 / scale) x + (b1 - (W1/scale) mean)
        w1 = (weights['enc_w1'] / scale).reshape(n * h, n)
        # One extra hidden unit with zero weights and bias _SATURATE: tanh gives exactly 1.0
        # there, so the output biases ride in the last row of the second matrix and a step
        # costs one numpy call less (the encoder's cost is per-call overhead, not arithmetic).
        self._fwd1 = np.ascontiguousarray(np.vstack([w1, np.zeros((1, n))]).T)
        self._b1 = np.append(weights['enc_b1'].reshape(n * h) - w1 @ mean, _SATURATE)
        # Block-diagonal output layer: code i reads only encoder i's hidden units.
        fwd2 = np.zeros((n * h + 1, n))
        for i in range(n):
            fwd2[i * h:(i + 1) * h, i] = weights['enc_w2'][i]
        fwd2[-1] = weights['enc_b2']
        self._fwd2 = fwd2
        self._torch_cache = None

    # -- mapping -----------------------------------------------------------------------------

    def _transform_full(self, states: np.ndarray) -> np.ndarray:
        t = states @ self._fwd1
        t += self._b1
        np.tanh(t, out=t)
        codes: np.ndarray = t @ self._fwd2
        return codes

    def _inverse_unchecked(self, codes: np.ndarray) -> np.ndarray:
        d = codes.shape[-1]
        hid = np.tanh(codes[..., :, None] * self._w['dec_w1'][:d] + self._w['dec_b1'][:d])
        z = np.einsum('...ih,ioh->...o', hid, self._w['dec_w2'][:d])
        z = z + self._w['dec_b2'][:d].sum(axis=0)
        recon: np.ndarray = self._mean + z * self._scale
        return recon

    @classmethod
    def stacked_transform(cls, reducers: Sequence[Reducer]) -> Callable[[np.ndarray],
                                                                        np.ndarray] | None:
        """One function encoding state b with reducer b, for B fitted CAEs of equal shape.

        The per-learner matrices are stacked, so B learners cost two batched products per
        step instead of B Python calls. Returns None unless every reducer is a fitted
        CAEReducer with the same n and hidden size.
        """
        if not reducers or not all(isinstance(r, CAEReducer) and r.is_fitted
                                   for r in reducers):
            return None
        caes = [r for r in reducers if isinstance(r, CAEReducer)]
        if len({r._fwd1.shape for r in caes}) != 1:
            return None
        a1 = np.stack([r._fwd1 for r in caes])               # (B, n, n h + 1)
        b1 = np.stack([r._b1 for r in caes])[:, None, :]     # (B, 1, n h + 1)
        a2 = np.stack([r._fwd2 for r in caes])               # (B, n h + 1, n)

        def encode(states: np.ndarray) -> np.ndarray:
            t = np.matmul(states[:, None, :], a1)
            t += b1
            np.tanh(t, out=t)
            out: np.ndarray = np.matmul(t, a2)[:, 0, :]
            return out

        return encode

    # -- the torch encoder (measurement and cross-check) --------------------------------------

    def torch_encoder(self) -> Any:
        """A ``torch.nn.Module`` computing all n codes of a float64 (B, n) tensor.

        Built from the exported numpy weights, running the n encoders in parallel the way the
        training graph does ((x - mean) / std, then per-encoder layers): the reference the
        fused numpy encoder is checked against, and the torch path ``bench/encode_cost.py``
        measures.
        """
        self._require_fitted()
        if self._torch_cache is None:
            import torch

            n, h = self._w['enc_w1'].shape[:2]
            w1 = torch.from_numpy(self._w['enc_w1'].reshape(n * h, n).T.copy())
            b1 = torch.from_numpy(self._w['enc_b1'].reshape(n * h).copy())
            w2 = torch.from_numpy(self._w['enc_w2'].copy())
            b2 = torch.from_numpy(self._w['enc_b2'].copy())
            mean = torch.from_numpy(self._mean.copy())
            scale = torch.from_numpy(self._scale.copy())

            class _Encoder(torch.nn.Module):
                def forward(self, x: torch.Tensor) -> torch.Tensor:
                    z = (x - mean) / scale
                    hid = torch.tanh(torch.addmm(b1, z, w1)).view(-1, n, h)
                    return (hid * w2).sum(dim=-1) + b2

            self._torch_cache = _Encoder().eval()
        return self._torch_cache

    def transform_torch(self, states: object, d: int) -> np.ndarray:
        """Like :meth:`transform`, but through :meth:`torch_encoder` (slow per call)."""
        import torch

        d = self._check_d(d)
        x = as_states(states, self._require_fitted())
        flat = x.reshape(-1, x.shape[-1])
        with torch.no_grad():
            codes = self.torch_encoder()(torch.from_numpy(flat)).numpy()
        out: np.ndarray = codes.reshape(x.shape[:-1] + (codes.shape[-1],))[..., :d]
        return out

    # -- persistence -------------------------------------------------------------------------

    def _extra_state(self) -> StateDict:
        has_box = self._box is not None
        out: StateDict = {
            'hidden': self.hidden, 'seed': self.seed, 'max_epochs': self.max_epochs,
            'min_epochs': self.min_epochs, 'patience': self.patience,
            'batch_size': self.batch_size, 'learning_rate': self.learning_rate,
            'grid_points': self.grid_points, 'max_validation_points': self.max_validation_points,
            'standardize': int(self.standardize), 'num_threads': self.num_threads,
            'has_box': int(has_box), 'validation': self.validation,
            'box_low': self._box_used[0].copy(), 'box_high': self._box_used[1].copy(),
            'mean': self._mean.copy(), 'scale': self._scale.copy(),
        }
        for key in _WEIGHT_NAMES:
            out[key] = self._w[key].copy()
        for key, value in self._history.items():
            out[f'history_{key}'] = value.copy()
        return out

    @classmethod
    def _from_extra_state(cls, d: Mapping[str, Any], n: int, bounds_margin: float) -> Self:
        box_low = _get_array(d, 'box_low', (n,))
        box_high = _get_array(d, 'box_high', (n,))
        has_box = bool(_get_int(d, 'has_box'))
        try:
            obj = cls(
                box_low if has_box else None, box_high if has_box else None,
                hidden=_get_int(d, 'hidden'), seed=_get_int(d, 'seed'),
                max_epochs=_get_int(d, 'max_epochs'), min_epochs=_get_int(d, 'min_epochs'),
                patience=_get_int(d, 'patience'), batch_size=_get_int(d, 'batch_size'),
                learning_rate=_get_float(d, 'learning_rate'),
                grid_points=_get_int(d, 'grid_points'),
                max_validation_points=_get_int(d, 'max_validation_points'),
                standardize=bool(_get_int(d, 'standardize')), bounds_margin=bounds_margin,
                num_threads=_get_int(d, 'num_threads'), validation=_get_str(d, 'validation'),
            )
        except ConfigError as err:
            msg = f'bad CAE reducer state dict: {err}'
            raise ReducerError(msg) from err
        scale = _get_array(d, 'scale', (n,))
        if np.any(scale <= 0.0):
            msg = f'CAE reducer state dict has a non-positive scale: {scale}'
            raise ReducerError(msg)
        shapes = _weight_shapes(n, obj.hidden)
        weights = {k: _get_array(d, k, shapes[k]) for k in _WEIGHT_NAMES}
        obj._box_used = (box_low, box_high)
        obj._set_weights(_get_array(d, 'mean', (n,)), scale, weights)
        obj._history = {k: _get_array(d, f'history_{k}', (n,))
                        for k in ('val_loss', 'train_loss', 'epochs', 'best_epoch')}
        return obj

    def save_torch(self, path: str | Path, *, overwrite: bool = True) -> Path:
        """Write the fitted reducer as a torch file (tensors, strings and numbers only)."""
        import torch

        state = {k: torch.from_numpy(np.array(v)) if isinstance(v, np.ndarray) else v
                 for k, v in self.state_dict().items()}
        payload = {'format': TORCH_FORMAT, 'format_version': TORCH_FORMAT_VERSION,
                   'state': state}
        path = Path(path)
        with atomic_open(path, 'wb', overwrite=overwrite) as fh:
            torch.save(payload, fh)
        return path

    @classmethod
    def load_torch(cls, path: str | Path) -> CAEReducer:
        """Read a file written by :meth:`save_torch` (``torch.load(..., weights_only=True)``).

        Raises ReducerError if the file is missing, corrupt, not a CAE file or of another
        format version.
        """
        import torch

        path = Path(path)
        if not path.is_file():
            msg = f'CAE file {path} does not exist'
            raise ReducerError(msg)
        try:
            payload = torch.load(path, map_location='cpu', weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError,
                KeyError, AttributeError, zipfile.BadZipFile) as err:
            msg = f'CAE file {path} is corrupt or not a torch file: {err}'
            raise ReducerError(msg) from err
        if not isinstance(payload, dict) or payload.get('format') != TORCH_FORMAT:
            msg = f'{path} is not a CAE reducer file (no {TORCH_FORMAT!r} marker)'
            raise ReducerError(msg)
        version = payload.get('format_version')
        if version != TORCH_FORMAT_VERSION:
            msg = (f'CAE file {path} has format version {version!r}; this build reads '
                   f'version {TORCH_FORMAT_VERSION}')
            raise ReducerError(msg)
        state = payload.get('state')
        if not isinstance(state, dict):
            msg = f'CAE file {path} has no state dictionary'
            raise ReducerError(msg)
        plain: dict[str, Any] = {}
        for key, value in state.items():
            if isinstance(value, torch.Tensor):
                plain[key] = value.detach().cpu().numpy()
            elif isinstance(value, (str, int, float)):
                plain[key] = value
            else:
                msg = f'CAE file {path}: entry {key!r} is a {type(value).__name__}'
                raise ReducerError(msg)
        try:
            obj = cls.from_state_dict(plain)
        except ReducerError as err:
            msg = f'CAE file {path} cannot be restored: {err}'
            raise ReducerError(msg) from err
        if not isinstance(obj, CAEReducer):  # from_state_dict on cls refuses other kinds
            msg = f'CAE file {path} holds a {type(obj).__name__}'
            raise ReducerError(msg)
        return obj


register_reducer(CAEReducer)
