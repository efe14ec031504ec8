"""Atomic file writes, as the learner's modules import them (they live in idrrl_common)."""

from __future__ import annotations

from idrrl_common.atomic import FILE_MODE, TEMP_SUFFIX, atomic_open, atomic_write_bytes

__all__ = ['FILE_MODE', 'TEMP_SUFFIX', 'atomic_open', 'atomic_write_bytes']
