"""Human reward annotations of recorded episodes: the one format of the file and the topic.

The reel annotator writes annotations; the learner reads them (from the file at start and
from the topic live). Pure: no rclpy (only :func:`annotation_qos_profile` imports it, lazily),
no Qt. The full specification, with examples, is ``docs/annotations.md``.

Model
    An :class:`Annotation` gives a span of one recorded episode a human reward: the run id
    and episode number (``number`` of the run index, i.e. the bag directory name), the span
    ``start_ns <= end_ns`` in the **bag's log time** (integer nanoseconds, both ends
    inclusive), a finite ``reward``, a stable ``id`` and the wall-clock creation and last-edit
    times. An :class:`AnnotationSet` is everything known about one run at one ``revision``:
    the unit of saving and of sending.

Snapshot semantics
    A set always carries *all* annotations of its run, so re-sending is idempotent and a
    deleted annotation is simply absent from the next revision. Receivers key by ``run_id``
    and keep the set with the highest ``revision`` (:class:`LatestSnapshots`); a set with a
    lower or equal revision than the one held changes nothing.

Document (the file ``<run_dir>/annotations.json`` and each ``/reward_annotations`` message)::

    {"format": "idrrl-annotations", "version": 1, "run_id": "demo", "revision": 3,
     "annotations": [{"id": "3f2b...", "run_id": "demo", "episode": 0,
                      "start_ns": 1000000000, "end_ns": 1500000000, "reward": -1.0,
                      "created_ns": 1717000000000000000, "edited_ns": 1717000000000000000}]}

    Times are JSON integers (64-bit: parse them as integers, not doubles). Unknown extra
    keys are ignored (a later minor addition stays readable); a ``version`` above
    :data:`ANNOTATION_VERSION` is refused, naming the file and both versions.

Saving is atomic (:func:`save_annotations`: temporary file in the same directory, fsync,
rename, directory fsync): a crash or kill at any moment leaves the old file or the new one,
never a part. Leftover temporary files (``.annotations.json.*.tmp``) are ignored by
:func:`load_annotations`.

Bounds (hostile or broken input is refused with :class:`AnnotationError` naming the limit,
before any expensive work): every integer (``revision``, ``episode``, the times) lies in
``[0, 2**63 - 1]`` and a JSON integer literal of more than 20 characters is refused while
parsing; ``|reward| <= MAX_ABS_REWARD`` (1e6); a set holds at most :data:`MAX_ANNOTATIONS`
(10,000); a document (file or message) is at most :data:`MAX_DOCUMENT_BYTES` (8 MiB).
:func:`loads` and :func:`load_annotations` raise nothing but :class:`AnnotationError`
(fuzzed by the tests).
"""

from __future__ import annotations

import json
import math
import os
import re
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from idrrl_common.atomic import atomic_write_bytes
from idrrl_common.errors import IdrrlError
from idrrl_common.validation import BRIEF_CHARS, brief
from idrrl_interfaces import run_ids
from idrrl_interfaces.qos import QosSpec, qos_profile

ANNOTATION_FORMAT = 'idrrl-annotations'
ANNOTATION_VERSION = 1
ANNOTATIONS_FILE = 'annotations.json'
ANNOTATION_TOPIC = '/reward_annotations'
ANNOTATION_TYPE = 'std_msgs/msg/String'
# QoS of the topic: reliable, transient local (a learner started later still gets the
# newest snapshots), KEEP_LAST with this depth.
ANNOTATION_QOS_DEPTH = 100
ANNOTATION_QOS = QosSpec('annotations', reliable=True, transient_local=True,
                         depth=ANNOTATION_QOS_DEPTH)

_ID = re.compile(r'[A-Za-z0-9_-]{1,64}')
MAX_INT = 2**63 - 1
"""The largest revision, episode and time (ns) a document may hold: 64-bit signed."""
_MAX_NS = MAX_INT
MAX_ABS_REWARD = 1e6
"""Rewards lie in ``[-MAX_ABS_REWARD, MAX_ABS_REWARD]`` (the reel's editor has the same)."""
MAX_ANNOTATIONS = 10_000
"""The most annotations one set (one run) may hold."""
MAX_DOCUMENT_BYTES = 8 * 1024 * 1024
"""The largest document, file or topic message (UTF-8 bytes). A full set of
MAX_ANNOTATIONS annotations with the longest ids and run id is about 5 MB indented."""
# A JSON integer literal longer than this cannot be in range (19 digits and a sign): refused
# while parsing, before Python converts it (a 5,000-digit literal would otherwise raise
# ValueError from int(), past Python's int_max_str_digits).
_MAX_INT_CHARS = 20
_BRIEF_CHARS = BRIEF_CHARS


class AnnotationError(IdrrlError, ValueError):
    """An annotation, set or document is invalid, or a file is of a newer format version."""


def new_id() -> str:
    """A fresh annotation id: uuid4 as 32 lowercase hex digits."""
    return uuid.uuid4().hex


def _require_int(name: str, value: Any, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= _MAX_NS:
        msg = f'{name} must be an integer in [{minimum}, 2**63), got {brief(value)}'
        raise AnnotationError(msg)
    return value


def _require_reward(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        msg = f'reward must be a finite number, got {brief(value)}'
        raise AnnotationError(msg)
    try:
        reward = float(value)
    except OverflowError:  # an int too large for a double
        reward = math.inf
    if not math.isfinite(reward):
        msg = f'reward must be a finite number, got {brief(value)}'
        raise AnnotationError(msg)
    if abs(reward) > MAX_ABS_REWARD:
        msg = (f'reward must lie in [-{MAX_ABS_REWARD:g}, {MAX_ABS_REWARD:g}] '
               f'(MAX_ABS_REWARD), got {brief(value)}')
        raise AnnotationError(msg)
    return reward


def check_run_id(run_id: Any) -> str:
    """A run id as the recorder names run directories (:mod:`idrrl_interfaces.run_ids`)."""
    return run_ids.check_run_id(run_id, AnnotationError)


def check_document_size(size: int, what: str = 'annotation document') -> None:
    """Refuse a document of more than :data:`MAX_DOCUMENT_BYTES` bytes."""
    if size > MAX_DOCUMENT_BYTES:
        msg = (f'{what} is {size:,} bytes, over the limit of {MAX_DOCUMENT_BYTES:,} bytes '
               f'(MAX_DOCUMENT_BYTES; a set holds at most {MAX_ANNOTATIONS:,} annotations)')
        raise AnnotationError(msg)


@dataclass(frozen=True)
class Annotation:
    """A human reward for a span of one recorded episode (validated on construction)."""

    id: str
    """Stable identity across edits: 1-64 of ``[A-Za-z0-9_-]`` (new ones: uuid4 hex)."""
    run_id: str
    episode: int
    """Episode number as in the run index (the bag directory's number), >= 0."""
    start_ns: int
    """Span start, bag log time, ns (inclusive)."""
    end_ns: int
    """Span end, bag log time, ns (inclusive); ``start_ns <= end_ns``."""
    reward: float
    """The human reward given to every state of the span; finite."""
    created_ns: int
    """Wall clock (``time.time_ns()``) at creation."""
    edited_ns: int
    """Wall clock at the last edit (== created_ns until edited)."""

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not _ID.fullmatch(self.id):
            msg = f'annotation id must be 1-64 of [A-Za-z0-9_-], got {brief(self.id)}'
            raise AnnotationError(msg)
        check_run_id(self.run_id)
        _require_int('episode', self.episode)
        _require_int('start_ns', self.start_ns)
        _require_int('end_ns', self.end_ns)
        if self.end_ns < self.start_ns:
            msg = (f'annotation {self.id}: end_ns {self.end_ns} is before start_ns '
                   f'{self.start_ns}')
            raise AnnotationError(msg)
        object.__setattr__(self, 'reward', _require_reward(self.reward))
        _require_int('created_ns', self.created_ns)
        _require_int('edited_ns', self.edited_ns)

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns

    def contains(self, t_ns: int) -> bool:
        """Whether ``t_ns`` lies in the span (both ends inclusive)."""
        return self.start_ns <= t_ns <= self.end_ns

    def edited(self, *, now_ns: int, **changes: Any) -> Annotation:
        """A copy with ``changes`` (start_ns, end_ns, reward) and ``edited_ns = now_ns``."""
        allowed = {'start_ns', 'end_ns', 'reward'}
        bad = set(changes) - allowed
        if bad:
            msg = f'only {sorted(allowed)} can be edited, got {sorted(bad)}'
            raise AnnotationError(msg)
        return replace(self, **changes, edited_ns=now_ns)

    def to_json(self) -> dict[str, Any]:
        return {'id': self.id, 'run_id': self.run_id, 'episode': self.episode,
                'start_ns': self.start_ns, 'end_ns': self.end_ns, 'reward': self.reward,
                'created_ns': self.created_ns, 'edited_ns': self.edited_ns}

    @classmethod
    def from_json(cls, doc: Any) -> Annotation:
        if not isinstance(doc, Mapping):
            msg = f'an annotation must be a JSON object, got {type(doc).__name__}'
            raise AnnotationError(msg)
        missing = [k for k in ('id', 'run_id', 'episode', 'start_ns', 'end_ns', 'reward',
                               'created_ns', 'edited_ns') if k not in doc]
        if missing:
            msg = f'annotation {brief(doc.get("id", "?"))} lacks {missing}'
            raise AnnotationError(msg)
        return cls(doc['id'], doc['run_id'], doc['episode'], doc['start_ns'], doc['end_ns'],
                   doc['reward'], doc['created_ns'], doc['edited_ns'])


@dataclass(frozen=True)
class AnnotationSet:
    """All annotations of one run at one revision (ids unique, all of this run)."""

    run_id: str
    revision: int
    """Increases with every change; receivers keep the highest per run."""
    annotations: tuple[Annotation, ...] = ()

    def __post_init__(self) -> None:
        check_run_id(self.run_id)
        _require_int('revision', self.revision)
        anns = tuple(self.annotations)
        if len(anns) > MAX_ANNOTATIONS:
            msg = (f'run {self.run_id!r} has {len(anns):,} annotations, more than the '
                   f'{MAX_ANNOTATIONS:,} a set may hold (MAX_ANNOTATIONS)')
            raise AnnotationError(msg)
        object.__setattr__(self, 'annotations', anns)
        seen: set[str] = set()
        for ann in anns:
            if not isinstance(ann, Annotation):
                msg = f'AnnotationSet holds Annotation objects, got {type(ann).__name__}'
                raise AnnotationError(msg)
            if ann.run_id != self.run_id:
                msg = (f'annotation {ann.id} is of run {ann.run_id!r}, not of the set\'s run '
                       f'{self.run_id!r}')
                raise AnnotationError(msg)
            if ann.id in seen:
                msg = f'annotation id {ann.id} appears twice in run {self.run_id!r}'
                raise AnnotationError(msg)
            seen.add(ann.id)

    def __len__(self) -> int:
        return len(self.annotations)

    def by_id(self) -> dict[str, Annotation]:
        return {a.id: a for a in self.annotations}

    def for_episode(self, episode: int) -> list[Annotation]:
        """The annotations of one episode, sorted by start (then end, then id)."""
        return sorted((a for a in self.annotations if a.episode == episode),
                      key=lambda a: (a.start_ns, a.end_ns, a.id))

    def to_json(self) -> dict[str, Any]:
        return {'format': ANNOTATION_FORMAT, 'version': ANNOTATION_VERSION,
                'run_id': self.run_id, 'revision': self.revision,
                'annotations': [a.to_json() for a in self.annotations]}

    @classmethod
    def from_json(cls, doc: Any) -> AnnotationSet:
        if not isinstance(doc, Mapping):
            msg = f'an annotation document must be a JSON object, got {type(doc).__name__}'
            raise AnnotationError(msg)
        fmt = doc.get('format')
        if fmt != ANNOTATION_FORMAT:
            msg = (f'not an annotation document: format {brief(fmt)}, expected '
                   f'{ANNOTATION_FORMAT!r}')
            raise AnnotationError(msg)
        version = doc.get('version')
        if isinstance(version, bool) or not isinstance(version, int) or version < 1:
            msg = f'annotation document version must be an integer >= 1, got {brief(version)}'
            raise AnnotationError(msg)
        if version > ANNOTATION_VERSION:
            msg = (f'annotation document version {version} is newer than this reader '
                   f'(version {ANNOTATION_VERSION}); update the software to read it')
            raise AnnotationError(msg)
        anns = doc.get('annotations')
        if not isinstance(anns, list):
            msg = f'"annotations" must be a list, got {type(anns).__name__}'
            raise AnnotationError(msg)
        if len(anns) > MAX_ANNOTATIONS:
            msg = (f'the document has {len(anns):,} annotations, more than the '
                   f'{MAX_ANNOTATIONS:,} a set may hold (MAX_ANNOTATIONS)')
            raise AnnotationError(msg)
        run_id: Any = doc.get('run_id')      # checked by the set itself
        revision: Any = doc.get('revision')
        return cls(run_id, revision, tuple(Annotation.from_json(a) for a in anns))


def dumps(aset: AnnotationSet, *, indent: int | None = None) -> str:
    """The JSON document of a set (compact by default; the file uses ``indent=1``)."""
    if not isinstance(aset, AnnotationSet):
        msg = f'dumps takes an AnnotationSet, got {type(aset).__name__}'
        raise AnnotationError(msg)
    separators = (',', ':') if indent is None else (',', ': ')
    return json.dumps(aset.to_json(), indent=indent, separators=separators, allow_nan=False)


def _parse_int(literal: str) -> int:
    if len(literal) > _MAX_INT_CHARS:
        msg = (f'an integer of {len(literal.lstrip("-"))} digits is out of range (integers are '
               f'at most 2**63 - 1, 19 digits)')
        raise AnnotationError(msg)
    return int(literal)


def _parse_constant(name: str) -> float:
    msg = f'{name} is not a number an annotation document may hold (numbers must be finite)'
    raise AnnotationError(msg)


def loads(text: str | bytes | bytearray) -> AnnotationSet:
    """Parse and validate a JSON document (:class:`AnnotationError` says what is wrong).

    The only error raised is :class:`AnnotationError`: also for a document over
    :data:`MAX_DOCUMENT_BYTES`, an out-of-range integer literal of any length, nesting too
    deep for the parser, or input that is not text.
    """
    if isinstance(text, bytes | bytearray):
        size = len(text)
    elif isinstance(text, str):
        size = len(text)
        if MAX_DOCUMENT_BYTES < size * 4 and size <= MAX_DOCUMENT_BYTES:
            # Only then can the UTF-8 form be over the limit while the text is not.
            size = len(text.encode('utf-8', 'surrogatepass'))
    else:
        msg = f'an annotation document must be JSON text, got {type(text).__name__}'
        raise AnnotationError(msg)
    check_document_size(size)
    try:
        doc = json.loads(text, parse_int=_parse_int, parse_constant=_parse_constant)
    except AnnotationError:
        raise
    except (ValueError, RecursionError, TypeError) as err:
        # ValueError covers json.JSONDecodeError and UnicodeDecodeError.
        msg = f'annotation document is not valid JSON: {brief_error(err)}'
        raise AnnotationError(msg) from err
    return AnnotationSet.from_json(doc)


def brief_error(err: BaseException) -> str:
    """``str(err)`` cut to a readable length (a JSON error may quote the input)."""
    text = str(err)
    if len(text) > 4 * _BRIEF_CHARS:
        text = f'{text[:4 * _BRIEF_CHARS]}...'
    return text or type(err).__name__


def annotations_path(run_dir: str | os.PathLike[str]) -> Path:
    """Where a run's annotations live: ``<run_dir>/annotations.json`` (beside the bags)."""
    return Path(run_dir) / ANNOTATIONS_FILE


def file_text(aset: AnnotationSet) -> str:
    """The document as the file holds it: the set's keys one per line, then one annotation
    per line (readable and diffable).

    Written by formatting, not by ``json.dumps(indent=...)`` (which falls back to the
    pure-Python encoder: half a second for 10,000 annotations): every value is already
    validated, ids and run ids need no escaping, and a float's ``repr`` is what ``json``
    writes for it.
    """
    if not isinstance(aset, AnnotationSet):
        msg = f'file_text takes an AnnotationSet, got {type(aset).__name__}'
        raise AnnotationError(msg)
    head = (f'{{\n "format": "{ANNOTATION_FORMAT}",\n "version": {ANNOTATION_VERSION},\n'
            f' "run_id": "{aset.run_id}",\n "revision": {aset.revision},\n "annotations": [')
    rows = ',\n'.join(
        f'  {{"id": "{a.id}", "run_id": "{a.run_id}", "episode": {a.episode}, '
        f'"start_ns": {a.start_ns}, "end_ns": {a.end_ns}, "reward": {a.reward!r}, '
        f'"created_ns": {a.created_ns}, "edited_ns": {a.edited_ns}}}'
        for a in aset.annotations)
    return f'{head}\n{rows}\n ]\n}}\n' if rows else f'{head}\n ]\n}}\n'


# One writer per annotation file: the reel's session (reel_annotator/session.py) and the
# virtual user hold ``.<name>.lock`` beside it (filelock) while they may write it.
LOCK_SUFFIX = '.lock'


def lock_path(path: str | os.PathLike[str]) -> Path:
    """The write lock of an annotation file: ``.<name>.lock`` beside it."""
    p = Path(path)
    return p.with_name(f'.{p.name}{LOCK_SUFFIX}')


def save_annotations(path: str | os.PathLike[str], aset: AnnotationSet) -> None:
    """Write ``aset`` to ``path`` atomically (as :func:`file_text`), replacing the file."""
    data = file_text(aset).encode('utf-8')
    check_document_size(len(data), f'annotation file {path} would be')
    atomic_write_bytes(path, data, overwrite=True)


def load_annotations(path: str | os.PathLike[str]) -> AnnotationSet:
    """Read an annotation file; :class:`AnnotationError` names the path and the problem.

    A missing file is an error too (``FileNotFoundError`` is its cause); callers that start
    empty check ``path.exists()`` first.
    """
    p = Path(path)
    try:
        with p.open('rb') as handle:
            # Never read more than the limit (+1 to see that there is more).
            data = handle.read(MAX_DOCUMENT_BYTES + 1)
            if len(data) > MAX_DOCUMENT_BYTES:
                size = os.fstat(handle.fileno()).st_size
                check_document_size(max(size, len(data)), f'annotation file {p}')
    except OSError as err:
        msg = f'cannot read annotation file {p}: {err}'
        raise AnnotationError(msg) from err
    try:
        return loads(data)
    except AnnotationError as err:
        msg = f'annotation file {p}: {err}'
        raise AnnotationError(msg) from err


class LatestSnapshots:
    """What a receiver keeps: the highest revision per run (older or equal ones are ignored).

    :meth:`offer` returns True when the set replaced (or was the first for) its run.
    """

    def __init__(self, initial: Iterable[AnnotationSet] = ()) -> None:
        self._sets: dict[str, AnnotationSet] = {}
        for aset in initial:
            self.offer(aset)

    def offer(self, aset: AnnotationSet) -> bool:
        held = self._sets.get(aset.run_id)
        if held is not None and aset.revision <= held.revision:
            return False
        self._sets[aset.run_id] = aset
        return True

    def get(self, run_id: str) -> AnnotationSet | None:
        return self._sets.get(run_id)

    def runs(self) -> list[str]:
        return sorted(self._sets)

    def annotations(self) -> list[Annotation]:
        """Every annotation held, over all runs (run, episode, start order)."""
        return sorted((a for s in self._sets.values() for a in s.annotations),
                      key=lambda a: (a.run_id, a.episode, a.start_ns, a.end_ns, a.id))

    def __len__(self) -> int:
        return len(self._sets)


def annotation_qos_profile() -> Any:
    """The rclpy QoS of :data:`ANNOTATION_TOPIC` (:data:`ANNOTATION_QOS`; imports rclpy lazily)."""
    return qos_profile(ANNOTATION_QOS)
