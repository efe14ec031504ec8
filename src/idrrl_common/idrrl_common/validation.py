"""The config dataclasses' shared pieces: documented fields and the value checks.

Every config of the workspace (the learner's families, the simulator's, the feedback's, the
virtual user's, the planner's) is a frozen dataclass whose fields carry their documentation,
so that one object feeds the ROS parameter declarations, the CLI options and the docs.
"""

from __future__ import annotations

import numbers
from dataclasses import field
from typing import Any, cast

from idrrl_common.errors import ConfigError


def doc(help_text: str, *, low: float | None = None, high: float | None = None,
        **kw: Any) -> Any:
    """A dataclass field documented by ``help_text`` (``metadata['help']``); ``low`` /
    ``high``, when given, are the range a ROS parameter descriptor states
    (``metadata['range']``). Other keywords go to :func:`dataclasses.field`."""
    metadata: dict[str, Any] = {'help': help_text}
    if low is not None or high is not None:
        metadata['range'] = (low, high)
    return field(metadata=metadata, **kw)


def is_int(value: object) -> bool:
    """An integer, numpy's included, not a bool (16.0 tilings would give float indices)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_real(value: object) -> bool:
    """A real number, numpy's included, not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def require(ok: bool, name: str, value: object, expected: str, *, what: str = '') -> None:
    """:class:`ConfigError` ``[what ]name = value is invalid: expected ...`` unless ``ok``."""
    if not ok:
        prefix = f'{what} ' if what else ''
        msg = f'{prefix}{name} = {value!r} is invalid: expected {expected}'
        raise ConfigError(msg)


def check_int(name: str, value: object, low: int, high: int | None = None) -> int:
    """``value`` as an int if it is one (numpy's included, not a bool) within ``low..high``;
    else :class:`ConfigError` naming ``name``, the value and what was expected."""
    if not is_int(value):
        msg = f'{name} must be an int, got {value!r} ({type(value).__name__})'
        raise ConfigError(msg)
    number = int(cast('numbers.Integral', value))  # an Integral: is_int just checked it
    if number < low or (high is not None and number > high):
        expected = f'>= {low}' if high is None else f'in {low}..{high}'
        msg = f'{name} must be {expected}, got {value}'
        raise ConfigError(msg)
    return number


BRIEF_CHARS = 60
"""How much of a value an error message quotes (:func:`brief`)."""


def brief(value: object) -> str:
    """``repr(value)`` for an error message, cut to a readable length.

    Safe for any value: a huge integer (whose ``repr`` Python refuses beyond 4,300 digits) is
    described by its size, a long string or container is cut.
    """
    if isinstance(value, int) and not isinstance(value, bool) and \
            value.bit_length() > 4 * BRIEF_CHARS:
        return f'an integer of {value.bit_length()} bits'
    try:
        text = repr(value)
    except Exception as err:
        return f'<{type(value).__name__}: unprintable, {type(err).__name__}>'
    if len(text) > BRIEF_CHARS:
        text = f'{text[:BRIEF_CHARS]}... ({len(text)} characters)'
    return text
