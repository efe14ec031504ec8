"""Input checks shared by the core: one place that says what a valid state is.

Two limits apply to every state the core takes in:

* finite: NaN and +-inf are refused;
* :data:`MAX_ABS_STATE`: no state variable of any domain here comes near 10^9 in magnitude (the
  largest physical range is the code arm's unbounded joints, at most 2,500 rad in a 100 s
  episode; Mountain Car, the mazes, the swimmers and the text's arm stay below 10 in their
  units). A larger value is a corrupt or hostile input, not a state: squared and summed over
  the demonstrations it would overflow float64 (a PCA scale of inf) and make every checkpoint
  after it unloadable. Callers that take in states from outside (the reducers' fit, the
  demonstrations, the online learner) pass ``max_abs=MAX_ABS_STATE``; the learner node checks
  each field against its tighter physical range first (README, "Plausible ranges").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from idrrl_learner.errors import StateError

MAX_ABS_STATE = 1e9


def as_states(states: object, width: int, name: str = 'state', *,
              max_abs: float | None = None) -> np.ndarray:
    """Return ``states`` as a float64 array of shape (..., width) or raise StateError.

    A 1-D input is one state; a 2-D input is a batch. Non-finite entries are refused
    with the index of the first offending row; with ``max_abs``, so are entries of a larger
    magnitude.
    """
    try:
        arr = np.asarray(states, dtype=np.float64)
    except (TypeError, ValueError) as err:
        msg = f'{name} must be numeric, got {type(states).__name__}'
        raise StateError(msg) from err
    if arr.ndim == 0 or arr.shape[-1] != width:
        msg = f'{name} must have {width} components, got shape {arr.shape}'
        raise StateError(msg)
    if not np.all(np.isfinite(arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        msg = f'{name} holds a non-finite value at index {bad}: {arr[bad]}'
        raise StateError(msg)
    if max_abs is not None and arr.size and float(np.max(np.abs(arr))) > max_abs:
        bad = tuple(int(i) for i in np.argwhere(np.abs(arr) > max_abs)[0])
        msg = (f'{name} holds an implausible value at index {bad}: {arr[bad]:g} is outside '
               f'[-{max_abs:g}, {max_abs:g}] (validation.MAX_ABS_STATE)')
        raise StateError(msg)
    return arr


def first_outside(values: Sequence[float], low: Sequence[float],
                  high: Sequence[float]) -> int | None:
    """Index of the first value not in ``[low, high]`` (NaN is never in), else None.

    A Python loop: a third of numpy's cost on the dozen values of one message.
    """
    for i, (v, lo, hi) in enumerate(zip(values, low, high, strict=True)):
        if not lo <= v <= hi:
            return i
    return None
