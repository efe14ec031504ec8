"""Exceptions of the reel's Qt-free core, under the project's one root (``IdrrlError``).

Messages name the offending path or value and what was expected; wrapping code builds the
message first and then raises ``X(msg) from err``. Annotation problems (a bad span, a
malformed or newer annotation file) are :class:`idrrl_learner.annotations.AnnotationError`,
shared with the learner.
"""

from __future__ import annotations

from idrrl_common.errors import IdrrlError


class ReelError(IdrrlError):
    """Root of the reel annotator's errors."""


class BagOpenError(ReelError):
    """A path cannot be opened as a bag or a run: missing, empty, corrupt or not a bag.

    The message names the path and what is wrong with it.
    """


class BagReadError(ReelError):
    """An opened bag cannot deliver a message (a chunk turned out corrupt, the file changed)."""


class UnknownTopicError(ReelError, KeyError):
    """The bag has no topic of that name."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ''


class SenderError(ReelError):
    """Publishing or exporting annotations failed (closed sender, existing export path)."""
