"""Exceptions of the Mario domain, under the project's root :class:`IdrrlError`."""

from __future__ import annotations

from idrrl_common.errors import IdrrlError

__all__ = ['MarioError', 'MarioSetupError', 'MarioWorkerError']


class MarioError(IdrrlError):
    """Anything that went wrong in the Mario domain."""


class MarioSetupError(MarioError):
    """The emulator's environment is missing: no ``.venv-mario`` (``make mario-setup``), no
    Python 3.13 to build it with, or its packages do not import."""


class MarioWorkerError(MarioError):
    """An emulator worker died, broke its pipe, did not answer in time, or raised."""
