"""Exceptions of the reel's Qt-free core, under the project's one root (``IdrrlError``).

Messages name the offending path or value and what was expected; wrapping code builds the
message first and then raises ``X(msg) from err``. Annotation problems (a bad span, a
malformed or newer annotation file) are :class:`idrrl_interfaces.annotations.AnnotationError`,
shared with the learner.

The bag model (:mod:`reel_annotator.bagmodel`) raises only these, whatever a file holds (the
boundary maps everything its libraries raise on damaged input -- ``McapError``,
``ZstdError``, lz4's ``RuntimeError``, ``struct.error``, ``ValueError``, ``MemoryError``,
``OverflowError``, sqlite errors -- to them; the fuzz test ``test_bag_fuzz.py`` holds it to
that):

* opening (``open_path``, ``EpisodeBag(...)``, ``RunSource(...)``, ``open_episode``):
  :class:`BagOpenError`;
* reading an open bag: ``message``/``latest_at``/``messages_between`` return a
  ``DecodedMessage`` whose ``error`` says why a message is unreadable (a chunk found
  damaged after the open) and raise :class:`BagReadError` only on a closed bag; ``raw`` and
  ``series`` raise :class:`BagReadError`; a topic the bag lacks is
  :class:`UnknownTopicError`; an index out of range or not an int is the caller's mistake
  (``IndexError`` / ``TypeError``).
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


BAG_MODEL_ERRORS: tuple[type[Exception], ...] = (BagOpenError, BagReadError, UnknownTopicError)
"""Everything the bag model raises for what a file holds (see the module docstring)."""
