"""Input checks shared by the core: one place that says what a valid state is."""

from __future__ import annotations

import numpy as np

from idrrl_learner.errors import StateError


def as_states(states: object, width: int, name: str = 'state') -> np.ndarray:
    """Return ``states`` as a float64 array of shape (..., width) or raise StateError.

    A 1-D input is one state; a 2-D input is a batch. Non-finite entries are refused
    with the index of the first offending row.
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
    return arr
