"""The errors of bags, run indexes and replay (all :class:`RecordingError`)."""

from __future__ import annotations

from idrrl_interfaces.errors import RecordingError

__all__ = ['RecordingError', 'BagExistsError', 'RunIndexError', 'DamagedChunkError',
           'ReplayError', 'ChunkReadError']


class BagExistsError(RecordingError, FileExistsError):
    """The bag directory exists already; bags are never overwritten."""


class RunIndexError(RecordingError):
    """``index.json`` is missing, malformed, of an unknown version, or inconsistent."""


class DamagedChunkError(RecordingError):
    """A chunk's data does not decompress, has the wrong size or fails its CRC."""


class ReplayError(RecordingError):
    """A bag cannot be played: missing, unreadable or corrupt, an unknown topic, a bad option."""


class ChunkReadError(RecordingError):
    """A chunk of an opened bag cannot be read (it turned out corrupt, or the file changed)."""
