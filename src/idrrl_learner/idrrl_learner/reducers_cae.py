"""Cascade of autoencoders (CAE, thesis Sec 4.4): a non-linear reducer with nested codes.

The cascade is n small autoencoders, one per code dimension, each encoding the *whole*
(preprocessed) state z = (x - mean) / std to a single code unit (mean 0 and std 1, i.e. the
raw state, in the ``'code'`` architecture by default; see below):

    c_i = enc_i(z),   AE_i(z) = dec_i(c_i),   i = 1..n

AE_1 is trained to reconstruct z; AE_d is trained to reconstruct the residual the earlier ones
leave (Eq. 4.4)::

    y_d = z - sum_{i<d} AE_i(z)

so that each autoencoder encodes only what the lower-dimension ones could not. The code in d
dimensions is (c_1, ..., c_d): the first d codes, so every dimension is a superset of the
lower ones (``transform(x, d)[..., :d-1] == transform(x, d-1)`` exactly) and the first code
carries as much as one number can. The reconstruction from d codes is the sum of the first d
decoders' outputs, mapped back to the state's units.

Architectures. Two are selectable with ``architecture``; both use Glorot-uniform weights, zero
biases, the mean squared error, minibatches of ``batch_size`` reshuffled every epoch, and
float64 throughout (the networks are tiny, so double precision costs little and lets the numpy
and torch encoders agree to ~1e-15).

``'text'`` (the default) is built from the thesis text alone, which does not give hidden
sizes, activations or the optimiser (it shows one hidden layer in Fig 2.2 and names sigmoid,
tanh and Gaussian activations). Chosen here, small on purpose: encoder n -> ``hidden`` (tanh)
-> 1 (linear), decoder 1 -> ``hidden`` (tanh) -> n (linear), ``hidden`` = 16; Adam with
``learning_rate`` 5e-3, ``batch_size`` 128, at most 200 epochs with early stopping on the
validation grid (below); standardised inputs.

``'code'`` is the network as the thesis author coded it (``PCAInterface/autoencoder_api.py``
of the author's ``Core`` repository, Keras 1): encoder n -> n // 2 (sigmoid) -> n // 4
(sigmoid) -> 1 (sigmoid), decoder one linear layer 1 -> n, so the code unit lies in (0, 1) and
the reconstruction from d codes is affine in them. The widths are the file's ``n / 2`` and
``int(n / 4)`` under Python 2 integer division (n = 4: 2, 1; n = 8: 4, 2); where that gives 0
units (n < 4) the layer has 1 (:func:`code_layer_sizes`). Training follows the file: RMSprop
as Keras's ``'RMSprop'`` string sets it (learning rate 1e-3, rho 0.9, epsilon 1e-8 added
outside the square root, which is torch's ``RMSprop(alpha=0.9)``), 1,000 epochs, batch 2,048,
``validation_split=.2`` (``validation='split'``: the *last* 20% of the fit states in the order
given, split off before any shuffling, never trained on; only the other 80% are shuffled, each
epoch), no early stopping (the weights after the last epoch are kept; the validation loss is
only reported), and the states fed raw, neither centred nor scaled. Each of these is a default,
overridable by its own keyword (``max_epochs``, ``batch_size``, ``learning_rate``,
``optimizer``, ``validation``, ``early_stopping``, ``standardize``); the layer sizes are not
(``hidden`` is refused). :data:`ARCHITECTURE_DEFAULTS` lists both sets of defaults. Not
reproduced: Keras's float32, and its own random streams (seeding is ours, below). Cost: one
``'code'`` fit at these defaults on 10,000 4-variable states (4 autoencoders x 1,000 epochs x
4 minibatches) took 25 s on one core (measured once, on a shared machine).

Validation and early stopping (Sec 4.4.2; ``'text'``'s defaults). The validation set is a
uniform grid of ``grid_points`` (4) values per variable over the state box, ``grid_points ** n``
states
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
``validation='split'`` (``'code'``'s default) holds out the last 20% of the fit states in
their given order, as Keras's ``validation_split=.2`` does: the first ``int(N * 0.8)`` train
(:func:`split_index`). With ``early_stopping=False`` (``'code'``'s default) every autoencoder
trains for ``max_epochs`` epochs, the final weights are kept, and the validation loss is
measured once, at those weights (``patience`` and ``min_epochs`` are then unused).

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
the n encoders are fused. For ``'text'``, into two matrix products::

    codes = tanh(x @ A + b1) @ B

where A (n, n * hidden + 1) holds every encoder's first layer with the standardisation folded
in and B (n * hidden + 1, n) is block-diagonal with each encoder's output layer, its last row
the output biases (read through one constant hidden unit). That costs four numpy calls per
state, whatever n (``bench/encode_cost.py`` measures it against PCA and
against the torch encoder, :meth:`CAEReducer.transform_torch`). For ``'code'``, into three,
the sigmoids written as ``sigmoid(u) = (1 + tanh(u / 2)) / 2`` so that each layer's halving,
scale and offset fold into the next layer's weights::

    codes = 0.5 + 0.5 * tanh(tanh(tanh(x @ A + b1) @ B) @ C)

with A (n, n * h1 + 1), B (n * h1 + 1, n * h2 + 1) block-diagonal plus a bias row and a
constant unit, and C (n * h2 + 1, n) block-diagonal plus a bias row (h1, h2 the widths of
:func:`code_layer_sizes`): nine numpy calls per state, whatever n. The two formulas of the
sigmoid differ by rounding only (the tests hold the numpy and torch encoders to 1e-12).
:meth:`CAEReducer.stacked_transform` stacks the same matrices for a batch of learners, one
batched product per layer. torch is imported only by
:meth:`~idrrl_learner.reducers.Reducer.fit`, :meth:`CAEReducer.transform_torch`,
:meth:`CAEReducer.save_torch` and :meth:`CAEReducer.load_torch`: a fitted CAE loaded from a
checkpoint encodes without it.

Persistence: :meth:`~idrrl_learner.reducers.Reducer.state_dict` stores the weights as numpy
arrays (the learner's ``.npz`` checkpoints hold it without pickle), and :meth:`save_torch` /
:meth:`load_torch` write and read the same content as a torch file, loaded with
``torch.load(..., weights_only=True)``. The architecture, optimiser and early-stopping switch
are stored with them; a state dict written before they existed (no ``architecture`` entry)
loads as ``'text'`` with Adam and early stopping, which is what it was trained as.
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

    # For annotations inside `with _torch_session(...) as torch:`, where `torch` is a local.
    from torch import Tensor
    from torch.optim import Optimizer

TORCH_FORMAT = 'idrrl-cae'
"""Marker stored in every torch file written by :meth:`CAEReducer.save_torch`."""
TORCH_FORMAT_VERSION = 1

# Relative improvement of the validation loss that resets the early-stopping patience.
_MIN_REL_IMPROVEMENT = 1e-4
# Largest grid whose points are enumerated by index (choice without replacement); beyond it
# (n > 31 at 4 points per axis) grid points are drawn digit by digit.
_MAX_ENUMERABLE = 2**62

VALIDATION_KINDS = ('grid', 'holdout', 'split')
"""Validation sets: the thesis's grid over the state box, a seeded share of the fit states, or
the last share of them in their given order (Keras's ``validation_split``)."""
HOLDOUT_FRACTION = 0.1
"""Share of the fit states held out for early stopping with ``validation='holdout'``."""
SPLIT_FRACTION = 0.2
"""Share of the fit states (the last ones) held out with ``validation='split'``."""

ARCHITECTURES = ('text', 'code')
"""``'text'``: the network chosen from the thesis text; ``'code'``: the author's (module doc)."""
OPTIMIZERS = ('adam', 'rmsprop')

ARCHITECTURE_DEFAULTS: dict[str, dict[str, Any]] = {
    'text': {'hidden': 16, 'max_epochs': 200, 'batch_size': 128, 'learning_rate': 5e-3,
             'optimizer': 'adam', 'validation': 'grid', 'early_stopping': True,
             'standardize': True},
    'code': {'hidden': None, 'max_epochs': 1000, 'batch_size': 2048, 'learning_rate': 1e-3,
             'optimizer': 'rmsprop', 'validation': 'split', 'early_stopping': False,
             'standardize': False},
}
"""What each architecture sets the keywords left at None to."""

# Keras 1's RMSprop defaults (rho, epsilon); torch's RMSprop applies epsilon as Keras does,
# outside the square root of the running mean square.
_RMSPROP_ALPHA = 0.9
_RMSPROP_EPS = 1e-8

# Pre-activation of the encoder's constant hidden unit: tanh(40.0) == 1.0 exactly in float64.
_SATURATE = 40.0

_WEIGHT_NAMES = ('enc_w1', 'enc_b1', 'enc_w2', 'enc_b2', 'dec_w1', 'dec_b1', 'dec_w2', 'dec_b2')
_CODE_WEIGHT_NAMES = ('enc_w1', 'enc_b1', 'enc_w2', 'enc_b2', 'enc_w3', 'enc_b3', 'dec_w',
                      'dec_b')


def _weight_shapes(n: int, h: int) -> dict[str, tuple[int, ...]]:
    """Shapes of the exported weights of n autoencoders with ``h`` hidden units each."""
    return {
        'enc_w1': (n, h, n), 'enc_b1': (n, h), 'enc_w2': (n, h), 'enc_b2': (n,),
        'dec_w1': (n, h), 'dec_b1': (n, h), 'dec_w2': (n, n, h), 'dec_b2': (n, n),
    }


def code_layer_sizes(n: int) -> tuple[int, int]:
    """The two hidden widths (h1, h2) of a ``'code'`` encoder for n state variables.

    The author's file sizes them ``n / 2`` and ``int(n / 4)``, integer division under the
    Python 2 it ran on: n = 4 gives (2, 1), n = 8 gives (4, 2), n = 6 gives (3, 1). Where that
    is 0 (n < 4, a layer Keras could not build) the width is 1.
    """
    return max(1, n // 2), max(1, n // 4)


def _code_weight_shapes(n: int) -> dict[str, tuple[int, ...]]:
    """Shapes of the exported weights of n ``'code'`` autoencoders for n variables."""
    h1, h2 = code_layer_sizes(n)
    return {
        'enc_w1': (n, h1, n), 'enc_b1': (n, h1), 'enc_w2': (n, h2, h1), 'enc_b2': (n, h2),
        'enc_w3': (n, h2), 'enc_b3': (n,), 'dec_w': (n, n), 'dec_b': (n, n),
    }


def split_index(n_states: int) -> int:
    """How many of ``n_states`` fit states train with ``validation='split'``: the first
    ``int(n_states * (1 - SPLIT_FRACTION))``, as Keras 1 computes ``split_at``."""
    return int(n_states * (1.0 - SPLIT_FRACTION))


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
        self.architecture = r.architecture
        self.hidden = r.hidden
        self.seed = r.seed
        self.max_epochs = r.max_epochs
        self.min_epochs = r.min_epochs
        self.patience = r.patience
        self.early_stopping = r.early_stopping
        self.batch_size = r.batch_size
        self.learning_rate = r.learning_rate
        self.optimizer = r.optimizer
        self.num_threads = r.num_threads


def _glorot(fan_out: int, fan_in: int, gen: torch.Generator) -> torch.Tensor:
    import torch

    bound = float(np.sqrt(6.0 / (fan_in + fan_out)))
    w = torch.empty(fan_out, fan_in, dtype=torch.float64)
    w.uniform_(-bound, bound, generator=gen)
    return w


def _param_shapes(s: _TrainSettings, n: int) -> tuple[list[tuple[int, ...]],
                                                      dict[str, tuple[int, ...]]]:
    """One autoencoder's parameter shapes (torch layout, in packing order) and the shapes of
    the cascade's exported arrays."""
    if s.architecture == 'text':
        h = int(s.hidden or 0)
        return ([(h, n), (h,), (1, h), (1,), (h, 1), (h,), (n, h), (n,)],
                _weight_shapes(n, h))
    h1, h2 = code_layer_sizes(n)
    return ([(h1, n), (h1,), (h2, h1), (h2,), (1, h2), (1,), (n, 1), (n,)],
            _code_weight_shapes(n))


def _export(architecture: str, params: list[np.ndarray], i: int,
            out: dict[str, np.ndarray]) -> None:
    """Copy autoencoder i's parameters (torch layout, as numpy) into the exported arrays."""
    if architecture == 'text':
        w1, b1, w2, b2, v1, c1, v2, c2 = params
        out['enc_w1'][i] = w1
        out['enc_b1'][i] = b1
        out['enc_w2'][i] = w2[0]
        out['enc_b2'][i] = b2[0]
        out['dec_w1'][i] = v1[:, 0]
        out['dec_b1'][i] = c1
        out['dec_w2'][i] = v2
        out['dec_b2'][i] = c2
        return
    w1, b1, w2, b2, w3, b3, v, c = params
    out['enc_w1'][i] = w1
    out['enc_b1'][i] = b1
    out['enc_w2'][i] = w2
    out['enc_b2'][i] = b2
    out['enc_w3'][i] = w3[0]
    out['enc_b3'][i] = b3[0]
    out['dec_w'][i] = v[:, 0]
    out['dec_b'][i] = c


def _train_cascade(z_train: np.ndarray, z_val: np.ndarray,
                   s: _TrainSettings) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Train the n autoencoders in turn on the residuals (Eq. 4.4); numpy weights + history."""
    n = z_train.shape[1]
    # One autoencoder's parameters, in the order they are packed into one flat vector (Adam
    # over one tensor costs a fraction of Adam over eight; torch's per-call overhead, not the
    # arithmetic, dominates at these sizes). Matrices (fan_out, fan_in) are Glorot-drawn from
    # the generator in this order, vectors (the biases) start at 0.
    shapes, out_shapes = _param_shapes(s, n)
    sizes = [int(np.prod(sh)) for sh in shapes]
    out = {k: np.zeros(v) for k, v in out_shapes.items()}
    hist = {k: np.zeros(n) for k in ('val_loss', 'train_loss', 'epochs', 'best_epoch')}
    with _torch_session(s.seed, s.num_threads) as torch:
        gen = torch.Generator().manual_seed(s.seed)
        xt = torch.from_numpy(np.ascontiguousarray(z_train))
        xv = torch.from_numpy(np.ascontiguousarray(z_val))
        rt = xt.clone()  # residual targets y_d on the fit data
        rv = xv.clone()  # ... and on the validation set
        n_fit = xt.shape[0]

        def unpack(theta: Tensor) -> list[Tensor]:
            return [p.view(sh) for p, sh in zip(torch.split(theta, sizes), shapes, strict=True)]

        def ae_text(theta: Tensor, x: Tensor) -> Tensor:
            w1, b1, w2, b2, v1, c1, v2, c2 = unpack(theta)
            code = torch.addmm(b2, torch.tanh(torch.addmm(b1, x, w1.T)), w2.T)   # (B, 1)
            out: Tensor = torch.addmm(c2, torch.tanh(torch.addmm(c1, code, v1.T)), v2.T)
            return out  # (B, n)

        def ae_code(theta: Tensor, x: Tensor) -> Tensor:
            w1, b1, w2, b2, w3, b3, v, c = unpack(theta)
            hid = torch.sigmoid(torch.addmm(b2, torch.sigmoid(torch.addmm(b1, x, w1.T)), w2.T))
            code = torch.sigmoid(torch.addmm(b3, hid, w3.T))  # (B, 1), in (0, 1)
            out: Tensor = torch.addmm(c, code, v.T)  # (B, n): the one linear decoder layer
            return out

        ae = ae_text if s.architecture == 'text' else ae_code
        for i in range(n):
            init = [_glorot(sh[0], sh[1], gen) if len(sh) == 2
                    else torch.zeros(sh[0], dtype=torch.float64) for sh in shapes]
            theta = torch.cat([p.reshape(-1) for p in init]).requires_grad_(True)
            if s.optimizer == 'adam':
                opt: Optimizer = torch.optim.Adam([theta], lr=s.learning_rate)
            else:
                opt = torch.optim.RMSprop([theta], lr=s.learning_rate, alpha=_RMSPROP_ALPHA,
                                          eps=_RMSPROP_EPS)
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
                if not s.early_stopping:
                    continue
                with torch.no_grad():
                    val = float(torch.nn.functional.mse_loss(ae(theta, xv), rv))
                if val < best * (1.0 - _MIN_REL_IMPROVEMENT):
                    best, best_epoch, stale = val, epoch, 0
                    best_theta = theta.detach().clone()
                else:
                    stale += 1
                    if stale >= s.patience and epoch >= s.min_epochs:
                        break
            if not s.early_stopping:
                # As Keras fits without callbacks: the last epoch's weights, validated once.
                best_theta = theta.detach().clone()
                best_epoch = epoch
                with torch.no_grad():
                    best = float(torch.nn.functional.mse_loss(ae(best_theta, xv), rv))
            with torch.no_grad():
                recon_t = ae(best_theta, xt)
                hist['train_loss'][i] = float(torch.nn.functional.mse_loss(recon_t, rt))
                # The next autoencoder learns what this one left (Eq. 4.4).
                rt -= recon_t
                rv -= ae(best_theta, xv)
            hist['val_loss'][i] = best
            hist['epochs'][i] = epoch
            hist['best_epoch'][i] = best_epoch
            _export(s.architecture, [p.numpy() for p in unpack(best_theta)], i, out)
    return out, hist


class CAEReducer(Reducer):
    """Cascade of n single-code autoencoders (thesis Sec 4.4, Eq. 4.4); see the module doc.

    Keywords left at None take the architecture's value (:data:`ARCHITECTURE_DEFAULTS`).

    Args:
        low, high: The state box the validation grid covers (both or neither), normally the
            domain's ``state_low`` / ``state_high``; without them, the fit data's bounding box.
        architecture: ``'text'`` (default: the network chosen from the thesis text) or
            ``'code'`` (the thesis author's network and training; module doc).
        hidden: Hidden units in each ``'text'`` encoder's and decoder's one hidden layer
            (16); refused for ``'code'``, whose widths follow n (:func:`code_layer_sizes`).
        seed: Seed of the weight initialisation, minibatch order and grid subsample.
        max_epochs: Epochs per autoencoder (at most, with early stopping): 200 / 1000.
        min_epochs, patience: Early stopping on the validation set, per autoencoder (module
            doc); unused without it.
        early_stopping: Stop on the validation set and keep the best epoch's weights (True
            for ``'text'``), or train ``max_epochs`` and keep the last (False for ``'code'``).
        batch_size: Minibatch size (128 / 2048).
        learning_rate: The optimiser's step size (5e-3 / 1e-3).
        optimizer: ``'adam'`` (``'text'``) or ``'rmsprop'`` (``'code'``; Keras's rho 0.9 and
            epsilon 1e-8).
        grid_points: Grid values per state variable of the validation set (thesis: 4).
        max_validation_points: Cap on the validation set; above it a seeded subsample.
        standardize: Standardise each variable by the demonstrations' mean and std before the
            autoencoders (as :class:`~idrrl_learner.reducers.PCAReducer` does; ``'text'``'s
            default); otherwise ``'text'`` only centres it and ``'code'`` feeds the raw state
            (``'code'``'s default, as the author's code does).
        bounds_margin: Margin of the code bounds (see :mod:`idrrl_learner.reducers`).
        num_threads: torch threads used for training.
        validation: ``'grid'`` (the thesis's uniform grid over the state box, ``'text'``'s
            default), ``'holdout'``: a seeded 10% of the fit states, which are then not
            trained on, or ``'split'``: the last 20% of the fit states in their given order,
            not trained on either (Keras's ``validation_split=.2``, ``'code'``'s default).
            The grid penalises any fit that maps the box's off-demonstration corners badly,
            so it stops early and keeps the cascade close to linear on data that fill little
            of their box; 'holdout' is the ordinary alternative, reported beside the thesis's
            choice in Fig 4.17.

    Fitting needs at least ``min_distinct_states`` (10) distinct states.
    """

    kind = 'cae'
    min_distinct_states = 10

    def __init__(
        self,
        low: object | None = None,
        high: object | None = None,
        *,
        architecture: str = 'text',
        hidden: int | None = None,
        seed: int = 0,
        max_epochs: int | None = None,
        min_epochs: int = 5,
        patience: int = 10,
        early_stopping: bool | None = None,
        batch_size: int | None = None,
        learning_rate: float | None = None,
        optimizer: str | None = None,
        grid_points: int = 4,
        max_validation_points: int = 4096,
        standardize: bool | None = None,
        bounds_margin: float = 0.1,
        num_threads: int = 1,
        validation: str | None = None,
    ) -> None:
        super().__init__(bounds_margin=bounds_margin)
        if architecture not in ARCHITECTURES:
            msg = f'architecture must be one of {ARCHITECTURES}, got {architecture!r}'
            raise ConfigError(msg)
        self.architecture = str(architecture)
        defaults = ARCHITECTURE_DEFAULTS[self.architecture]
        if self.architecture == 'code' and hidden is not None:
            msg = ("hidden does not apply to architecture 'code' (its encoders are "
                   'n -> n // 2 -> n // 4 -> 1)')
            raise ConfigError(msg)
        validation = defaults['validation'] if validation is None else validation
        if validation not in VALIDATION_KINDS:
            msg = f'validation must be one of {VALIDATION_KINDS}, got {validation!r}'
            raise ConfigError(msg)
        self.validation = str(validation)
        optimizer = defaults['optimizer'] if optimizer is None else optimizer
        if optimizer not in OPTIMIZERS:
            msg = f'optimizer must be one of {OPTIMIZERS}, got {optimizer!r}'
            raise ConfigError(msg)
        self.optimizer = str(optimizer)
        self.hidden: int | None = (None if self.architecture == 'code' else _int_param(
            'hidden', defaults['hidden'] if hidden is None else hidden, 1))
        self.seed = _int_param('seed', seed, 0)
        self.max_epochs = _int_param(
            'max_epochs', defaults['max_epochs'] if max_epochs is None else max_epochs, 1)
        self.min_epochs = _int_param('min_epochs', min_epochs, 0)
        self.patience = _int_param('patience', patience, 1)
        self.batch_size = _int_param(
            'batch_size', defaults['batch_size'] if batch_size is None else batch_size, 1)
        self.learning_rate = _positive_float(
            'learning_rate', defaults['learning_rate'] if learning_rate is None
            else learning_rate)
        self.grid_points = _int_param('grid_points', grid_points, 2)
        self.max_validation_points = _int_param('max_validation_points',
                                                max_validation_points, 1)
        self.num_threads = _int_param('num_threads', num_threads, 1)
        self.standardize = self._bool_param(
            'standardize', defaults['standardize'] if standardize is None else standardize)
        self.early_stopping = self._bool_param(
            'early_stopping',
            defaults['early_stopping'] if early_stopping is None else early_stopping)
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
        self._fwd3: np.ndarray | None = None  # 'code' only: the third fused layer
        self._torch_cache: Any = None

    @staticmethod
    def _bool_param(name: str, value: object) -> bool:
        if not isinstance(value, (bool, np.bool_)):
            msg = f'{name} must be a bool, got {value!r}'
            raise ConfigError(msg)
        return bool(value)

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
        """Per autoencoder (n,): validation MSE and training MSE at the kept weights, epochs
        run and the epoch whose weights were kept (in the units the autoencoders saw:
        standardised, centred or raw)."""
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
        if self.architecture == 'code' and not self.standardize:
            mean = np.zeros_like(mean)  # the raw states, as the author's code feeds them
        if self._box is not None:
            low, high = self._box
        else:
            low, high = states.min(axis=0), states.max(axis=0)
        z = (states - mean) / scale
        if self.validation == 'grid':
            grid = validation_grid(low, high, self.grid_points, self.max_validation_points,
                                   self.seed)
            z_fit, z_val = z, (grid - mean) / scale
        elif self.validation == 'split':
            # Keras's validation_split: the last SPLIT_FRACTION, in the given order, validates.
            split_at = split_index(z.shape[0])
            z_fit, z_val = z[:split_at], z[split_at:]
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
        """Store the weights and fuse the n encoders into the numpy encoder (module doc)."""
        if self.architecture == 'code':
            self._set_code_weights(mean, scale, weights)
            return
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
        self._fwd3 = None
        self._torch_cache = None

    def _set_code_weights(self, mean: np.ndarray, scale: np.ndarray,
                          weights: dict[str, np.ndarray]) -> None:
        """The ``'code'`` fusion: three tanh layers for the three sigmoid layers.

        With ``sigmoid(u) = (1 + tanh(u / 2)) / 2``, a sigmoid layer's output h = (1 + T) / 2
        feeds the next pre-activation as ``W h + b = (W / 2) T + (b + W 1 / 2)``; halving that
        again for the next tanh gives the matrices below (T the tanh of each layer).
        """
        n, h1, h2 = weights['enc_w1'].shape[0], weights['enc_w1'].shape[1], \
            weights['enc_w2'].shape[1]
        self._mean, self._scale, self._w = mean, scale, weights
        # Layer 1 on the preprocessed state, (W1 / scale) x - (W1 / scale) mean + b1, halved;
        # plus the constant unit (tanh(_SATURATE) == 1.0) that carries the next biases.
        w1 = (weights['enc_w1'] / scale).reshape(n * h1, n)
        self._fwd1 = np.ascontiguousarray(np.vstack([0.5 * w1, np.zeros((1, n))]).T)
        self._b1 = np.append(0.5 * (weights['enc_b1'].reshape(n * h1) - w1 @ mean), _SATURATE)
        # Layer 2: block-diagonal (encoder i's h2 units read only its h1 units), biases in the
        # last row, and again a constant unit in the last column.
        fwd2 = np.zeros((n * h1 + 1, n * h2 + 1))
        for i in range(n):
            w2 = weights['enc_w2'][i]  # (h2, h1)
            fwd2[i * h1:(i + 1) * h1, i * h2:(i + 1) * h2] = 0.25 * w2.T
            fwd2[-1, i * h2:(i + 1) * h2] = 0.5 * (weights['enc_b2'][i] + 0.5 * w2.sum(axis=1))
        fwd2[-1, -1] = _SATURATE
        self._fwd2 = fwd2
        # Layer 3, the code unit: block-diagonal, biases in the last row.
        fwd3 = np.zeros((n * h2 + 1, n))
        for i in range(n):
            w3 = weights['enc_w3'][i]  # (h2,)
            fwd3[i * h2:(i + 1) * h2, i] = 0.25 * w3
            fwd3[-1, i] = 0.5 * (weights['enc_b3'][i] + 0.5 * w3.sum())
        self._fwd3 = fwd3
        self._torch_cache = None

    # -- mapping -----------------------------------------------------------------------------

    def _transform_full(self, states: np.ndarray) -> np.ndarray:
        t: np.ndarray = states @ self._fwd1
        t += self._b1
        np.tanh(t, out=t)
        if self._fwd3 is None:
            codes: np.ndarray = t @ self._fwd2
            return codes
        t = t @ self._fwd2
        np.tanh(t, out=t)
        out: np.ndarray = t @ self._fwd3
        np.tanh(out, out=out)
        out *= 0.5
        out += 0.5
        return out

    def _inverse_unchecked(self, codes: np.ndarray) -> np.ndarray:
        d = codes.shape[-1]
        if self.architecture == 'code':
            # One linear layer per decoder: the sum of the d decoders is affine in the codes.
            zc = codes @ self._w['dec_w'][:d] + self._w['dec_b'][:d].sum(axis=0)
            out: np.ndarray = self._mean + zc * self._scale
            return out
        hid = np.tanh(codes[..., :, None] * self._w['dec_w1'][:d] + self._w['dec_b1'][:d])
        z = np.einsum('...ih,ioh->...o', hid, self._w['dec_w2'][:d])
        z = z + self._w['dec_b2'][:d].sum(axis=0)
        recon: np.ndarray = self._mean + z * self._scale
        return recon

    @classmethod
    def stacked_transform(cls, reducers: Sequence[Reducer]) -> Callable[[np.ndarray],
                                                                        np.ndarray] | None:
        """One function encoding state b with reducer b, for B fitted CAEs of equal shape.

        The per-learner matrices are stacked, so B learners cost one batched product per
        fused layer and step (two for ``'text'``, three for ``'code'``) instead of B Python
        calls. Returns None unless every reducer is a fitted CAEReducer of the same
        architecture, n and hidden size.
        """
        if not reducers or not all(isinstance(r, CAEReducer) and r.is_fitted
                                   for r in reducers):
            return None
        caes = [r for r in reducers if isinstance(r, CAEReducer)]
        if len({(r.architecture, r._fwd1.shape, r._fwd2.shape) for r in caes}) != 1:
            return None
        a1 = np.stack([r._fwd1 for r in caes])               # (B, n, n h + 1)
        b1 = np.stack([r._b1 for r in caes])[:, None, :]     # (B, 1, n h + 1)
        a2 = np.stack([r._fwd2 for r in caes])               # (B, n h + 1, n) for 'text'
        fwd3 = [r._fwd3 for r in caes if r._fwd3 is not None]
        if not fwd3:
            def encode(states: np.ndarray) -> np.ndarray:
                t = np.matmul(states[:, None, :], a1)
                t += b1
                np.tanh(t, out=t)
                out: np.ndarray = np.matmul(t, a2)[:, 0, :]
                return out

            return encode
        a3 = np.stack(fwd3)                                  # (B, n h2 + 1, n)

        def encode_code(states: np.ndarray) -> np.ndarray:
            t = np.matmul(states[:, None, :], a1)
            t += b1
            np.tanh(t, out=t)
            t = np.matmul(t, a2)
            np.tanh(t, out=t)
            t = np.matmul(t, a3)
            np.tanh(t, out=t)
            t *= 0.5
            t += 0.5
            out: np.ndarray = t[:, 0, :]
            return out

        return encode_code

    # -- the torch encoder (measurement and cross-check) --------------------------------------

    def torch_encoder(self) -> Any:
        """A ``torch.nn.Module`` computing all n codes of a float64 (B, n) tensor.

        Built from the exported numpy weights, running the n encoders in parallel the way the
        training graph does ((x - mean) / std, then per-encoder layers): the reference the
        fused numpy encoder is checked against, and the torch path ``bench/encode_cost.py``
        measures.
        """
        self._require_fitted()
        if self._torch_cache is None and self.architecture == 'code':
            self._torch_cache = self._torch_code_encoder()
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

    def _torch_code_encoder(self) -> Any:
        """The ``'code'`` encoders as torch runs them: three sigmoid layers per encoder."""
        import torch

        n, h1 = self._w['enc_w1'].shape[:2]
        w1 = torch.from_numpy(self._w['enc_w1'].reshape(n * h1, n).T.copy())
        b1 = torch.from_numpy(self._w['enc_b1'].reshape(n * h1).copy())
        w2 = torch.from_numpy(self._w['enc_w2'].copy())  # (n, h2, h1)
        b2 = torch.from_numpy(self._w['enc_b2'].copy())  # (n, h2)
        w3 = torch.from_numpy(self._w['enc_w3'].copy())  # (n, h2)
        b3 = torch.from_numpy(self._w['enc_b3'].copy())  # (n,)
        mean = torch.from_numpy(self._mean.copy())
        scale = torch.from_numpy(self._scale.copy())

        class _CodeEncoder(torch.nn.Module):
            def forward(self, x: torch.Tensor) -> torch.Tensor:
                z = (x - mean) / scale
                hid1 = torch.sigmoid(torch.addmm(b1, z, w1)).view(-1, n, h1)
                hid2 = torch.sigmoid(torch.einsum('bni,nji->bnj', hid1, w2) + b2)
                return torch.sigmoid((hid2 * w3).sum(dim=-1) + b3)

        return _CodeEncoder().eval()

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
            'architecture': self.architecture, 'optimizer': self.optimizer,
            'early_stopping': int(self.early_stopping),
            'seed': self.seed, 'max_epochs': self.max_epochs,
            'min_epochs': self.min_epochs, 'patience': self.patience,
            'batch_size': self.batch_size, 'learning_rate': self.learning_rate,
            'grid_points': self.grid_points, 'max_validation_points': self.max_validation_points,
            'standardize': int(self.standardize), 'num_threads': self.num_threads,
            'has_box': int(has_box), 'validation': self.validation,
            'box_low': self._box_used[0].copy(), 'box_high': self._box_used[1].copy(),
            'mean': self._mean.copy(), 'scale': self._scale.copy(),
        }
        if self.hidden is not None:  # 'code' has no such setting
            out['hidden'] = self.hidden
        for key in (_WEIGHT_NAMES if self.architecture == 'text' else _CODE_WEIGHT_NAMES):
            out[key] = self._w[key].copy()
        for key, value in self._history.items():
            out[f'history_{key}'] = value.copy()
        return out

    @classmethod
    def _from_extra_state(cls, d: Mapping[str, Any], n: int, bounds_margin: float) -> Self:
        box_low = _get_array(d, 'box_low', (n,))
        box_high = _get_array(d, 'box_high', (n,))
        has_box = bool(_get_int(d, 'has_box'))
        # A state dict from before the architectures has none of these three: it is 'text',
        # trained with Adam and early stopping.
        architecture = _get_str(d, 'architecture') if 'architecture' in d else 'text'
        optimizer = _get_str(d, 'optimizer') if 'optimizer' in d else 'adam'
        early_stopping = bool(_get_int(d, 'early_stopping')) if 'early_stopping' in d else True
        try:
            obj = cls(
                box_low if has_box else None, box_high if has_box else None,
                architecture=architecture, optimizer=optimizer, early_stopping=early_stopping,
                hidden=_get_int(d, 'hidden') if architecture == 'text' else None,
                seed=_get_int(d, 'seed'),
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
        if obj.hidden is not None:
            shapes, names = _weight_shapes(n, obj.hidden), _WEIGHT_NAMES
        else:
            shapes, names = _code_weight_shapes(n), _CODE_WEIGHT_NAMES
        weights = {k: _get_array(d, k, shapes[k]) for k in names}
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
