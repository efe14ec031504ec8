"""Exceptions of the IDRRL core, under the project's one root so callers can catch the family.

Messages name the offending value and what was expected; wrapping code builds the
message first and then raises ``X(msg) from err``.
"""

from __future__ import annotations

# The root and ConfigError are shared with arm_sim and reel_annotator (idrrl_common).
from idrrl_common.errors import ConfigError, IdrrlError

__all__ = [
    'CheckpointError',
    'ConfigError',
    'DemonstrationError',
    'IdrrlError',
    'ReducerError',
    'StateError',
]


class StateError(IdrrlError, ValueError):
    """A state has the wrong shape or holds non-finite values."""


class ReducerError(IdrrlError, ValueError):
    """A reducer was asked for an impossible dimension, or cannot be fitted."""


class DemonstrationError(IdrrlError):
    """Demonstration data is empty, malformed, missing or corrupt."""


class CheckpointError(IdrrlError):
    """A checkpoint is missing, corrupt, of an unknown version or mismatched."""
