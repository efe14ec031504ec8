"""Errors of recorded data shared by the packages that read or write it."""

from __future__ import annotations

from idrrl_common.errors import IdrrlError


class RecordingError(IdrrlError):
    """Root of the recording errors: a bag, the run index or a recorded message is unusable."""
