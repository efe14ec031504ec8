"""The root of every exception the project raises, and the one error all packages share.

Each package adds its own subclasses (``idrrl_learner.errors``, ``idrrl_bags``) so
callers can catch the whole family with :class:`IdrrlError`. Messages name the offending value
and what was expected; wrapping code builds the message first and then raises
``X(msg) from err``.
"""

from __future__ import annotations


class IdrrlError(Exception):
    """Root of every error raised by the project's packages."""


class ConfigError(IdrrlError, ValueError):
    """A configuration value is out of range or inconsistent with another."""
