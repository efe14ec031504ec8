"""Exceptions of the IDRRL core, all under one root so callers can catch the family.

Messages name the offending value and what was expected; wrapping code builds the
message first and then raises ``X(msg) from err``.
"""

from __future__ import annotations


class IdrrlError(Exception):
    """Root of every error raised by the idrrl_learner core."""


class ConfigError(IdrrlError, ValueError):
    """A configuration value is out of range or inconsistent with another."""


class StateError(IdrrlError, ValueError):
    """A state has the wrong shape or holds non-finite values."""


class ReducerError(IdrrlError, ValueError):
    """A reducer was asked for an impossible dimension, or cannot be fitted."""


class DemonstrationError(IdrrlError):
    """Demonstration data is empty, malformed, missing or corrupt."""


class CheckpointError(IdrrlError):
    """A checkpoint is missing, corrupt, of an unknown version or mismatched."""
