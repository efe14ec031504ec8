"""The editable annotation model under the reel's table and timeline spans (Qt-free).

:class:`AnnotationStore` holds the annotations of one run, validates every change, keeps an
undo/redo history and notifies subscribers; :meth:`AnnotationStore.snapshot` gives the
:class:`~idrrl_interfaces.annotations.AnnotationSet` to save or send. :class:`AutoSaver` saves
it atomically after changes (debounced, on a timer thread). All methods are thread-safe (one
re-entrant lock); callbacks run on the thread that made the change, after the lock is
released, so a callback may read the store.

Revisions
    ``revision`` counts changes: every add/update/remove, undo and redo increments it, so a
    receiver that keeps the highest revision per run always ends up with the newest state,
    an undone edit included. :meth:`load` continues from the loaded file's revision.

Validation (``AnnotationError`` naming the value): ``end_ns < start_ns``, a non-finite or
non-numeric reward, a negative time or episode, an unknown id, and - when bounds are known
for the episode (``episode_bounds`` or :meth:`set_episode_bounds`, the bag's first and last
log time) - a span that does not lie within them.

Bounds
    A run holds at most :data:`~idrrl_interfaces.annotations.MAX_ANNOTATIONS` annotations (an
    add beyond it is refused), rewards lie within ``MAX_ABS_REWARD`` and every integer in
    ``[0, 2**63)`` (the document's bounds, ``docs/annotations.md``).

Read-only
    :meth:`set_read_only` (the session does it when another window holds the run's write
    lock) makes every change raise :class:`AnnotationError` with the reason; reading, loading
    and snapshots still work.

Saving
    :meth:`save` is serialised (one save at a time per store, the snapshot taken inside), so
    an older snapshot never replaces a newer one on disk. :meth:`persist` returns the
    snapshot that is on disk, saving first if needed: what "Send to learner" publishes, so a
    revision that was sent is always durable and is never reused for other content.

Groups
    ``with store.group():`` merges the changes made inside into one undo step and one event
    per annotation (e.g. a drag that updates a span many times; or several spans deleted at
    once).

API (contract shared with the GUI; *added* marks additions to the first draft)::

    AnnotationStore(run_id, *, clock=time.time_ns, episode_bounds=None *added*)
    add(episode, start_ns, end_ns, reward) -> Annotation
    update(ann_id, *, start_ns=None, end_ns=None, reward=None) -> Annotation
    remove(ann_id) -> None
    undo() -> bool; redo() -> bool; can_undo, can_redo
    for_episode(episode) -> list[Annotation]       (sorted by start, then end, then id)
    all() -> list[Annotation]; get(ann_id) -> Annotation
    snapshot() -> AnnotationSet                     (revision = change counter)
    subscribe(callback) -> unsubscribe              (callback(StoreEvent))
    load(path) / save(path)
    revision *added*, dirty *added* (changed since the last load/save), group() *added*,
    set_episode_bounds(episode, start_ns, end_ns) *added*, replace_all(aset) *added*
    persist(path) -> AnnotationSet *added*, set_read_only(reason) / read_only *added*
    AutoSaver(store, path, debounce_s=0.5): flush(), close(), last_error *added*
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from idrrl_interfaces.annotations import (
    MAX_ANNOTATIONS,
    Annotation,
    AnnotationError,
    AnnotationSet,
    load_annotations,
    new_id,
    save_annotations,
)

EventKind = Literal['added', 'updated', 'removed', 'reset']
DEFAULT_DEBOUNCE_S = 0.5
MAX_UNDO = 1000


@dataclass(frozen=True)
class StoreEvent:
    """One change: ``kind`` and the annotation id (None for ``'reset'``: everything changed)."""

    kind: EventKind
    annotation_id: str | None


@dataclass(frozen=True)
class _Change:
    """One undoable step: for each id, the annotation before and after (None: absent)."""

    items: tuple[tuple[str, Annotation | None, Annotation | None], ...]


class AnnotationStore:
    """The annotations of one run, with undo/redo, validation and change events."""

    def __init__(self, run_id: str, *, clock: Callable[[], int] = time.time_ns,
                 episode_bounds: Mapping[int, tuple[int, int]] | None = None) -> None:
        # Validates the run id the same way the document does.
        AnnotationSet(run_id, 0)
        self.run_id = run_id
        self._clock = clock
        self._lock = threading.RLock()
        self._save_lock = threading.RLock()  # one save at a time, snapshot taken inside
        self._read_only: str | None = None
        self._items: dict[str, Annotation] = {}
        self._undo: list[_Change] = []
        self._redo: list[_Change] = []
        self._revision = 0
        self._saved_revision = 0
        self._bounds: dict[int, tuple[int, int]] = {}
        self._subscribers: list[Callable[[StoreEvent], None]] = []
        self._group_depth = 0
        self._group_items: dict[str, tuple[Annotation | None, Annotation | None]] = {}
        self._pending_events: list[StoreEvent] = []
        for episode, (lo, hi) in (episode_bounds or {}).items():
            self.set_episode_bounds(episode, lo, hi)

    # -- reading -----------------------------------------------------------------------------

    @property
    def revision(self) -> int:
        return self._revision

    @property
    def dirty(self) -> bool:
        """Changed since the last :meth:`load`/:meth:`save` (or since creation)."""
        return self._revision != self._saved_revision

    @property
    def read_only(self) -> str | None:
        """Why changes are refused (None: the store is editable)."""
        return self._read_only

    def set_read_only(self, reason: str | None) -> None:
        """Refuse every change from now on with ``reason`` (None: editable again)."""
        with self._lock:
            self._read_only = reason

    def _check_writable(self) -> None:
        if self._read_only is not None:
            msg = f'read-only: {self._read_only}'
            raise AnnotationError(msg)

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def get(self, ann_id: str) -> Annotation:
        with self._lock:
            try:
                return self._items[ann_id]
            except KeyError:
                msg = f'no annotation with id {ann_id!r} in run {self.run_id!r}'
                raise AnnotationError(msg) from None

    def all(self) -> list[Annotation]:
        """Every annotation, sorted by episode, start, end, id."""
        with self._lock:
            return sorted(self._items.values(),
                          key=lambda a: (a.episode, a.start_ns, a.end_ns, a.id))

    def for_episode(self, episode: int) -> list[Annotation]:
        with self._lock:
            return sorted((a for a in self._items.values() if a.episode == episode),
                          key=lambda a: (a.start_ns, a.end_ns, a.id))

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, ann_id: object) -> bool:
        return ann_id in self._items

    def snapshot(self) -> AnnotationSet:
        """The whole run at the current revision (annotations in :meth:`all` order)."""
        with self._lock:
            return AnnotationSet(self.run_id, self._revision, tuple(self.all()))

    def episode_bounds(self, episode: int) -> tuple[int, int] | None:
        return self._bounds.get(episode)

    # -- bounds ------------------------------------------------------------------------------

    def set_episode_bounds(self, episode: int, start_ns: int, end_ns: int) -> None:
        """Spans of ``episode`` must lie in ``[start_ns, end_ns]`` from now on."""
        for name, value in (('episode', episode), ('start_ns', start_ns), ('end_ns', end_ns)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                msg = f'episode bounds: {name} must be an integer >= 0, got {value!r}'
                raise AnnotationError(msg)
        if end_ns < start_ns:
            msg = f'episode {episode} bounds: end_ns {end_ns} is before start_ns {start_ns}'
            raise AnnotationError(msg)
        with self._lock:
            self._bounds[episode] = (start_ns, end_ns)

    def _check_bounds(self, ann: Annotation) -> None:
        bounds = self._bounds.get(ann.episode)
        if bounds is None:
            return
        lo, hi = bounds
        if ann.start_ns < lo or ann.end_ns > hi:
            msg = (f'span [{ann.start_ns}, {ann.end_ns}] ns is outside episode {ann.episode} '
                   f'[{lo}, {hi}] ns')
            raise AnnotationError(msg)

    # -- changes -----------------------------------------------------------------------------

    def add(self, episode: int, start_ns: int, end_ns: int, reward: float) -> Annotation:
        """Create an annotation (fresh uuid4 id, created = edited = the clock)."""
        now = self._now()
        ann = Annotation(new_id(), self.run_id, episode, start_ns, end_ns, reward, now, now)
        with self._lock:
            self._check_writable()
            if len(self._items) >= MAX_ANNOTATIONS:
                msg = (f'run {self.run_id!r} has {len(self._items):,} annotations, the most a '
                       f'run may hold (MAX_ANNOTATIONS); delete some first')
                raise AnnotationError(msg)
            self._check_bounds(ann)
            self._commit(((ann.id, None, ann),))
        self._emit()
        return ann

    def update(self, ann_id: str, *, start_ns: int | None = None, end_ns: int | None = None,
               reward: float | None = None) -> Annotation:
        """Change the span and/or reward; ``edited_ns`` becomes the clock. Same values: no-op."""
        with self._lock:
            self._check_writable()
            old = self.get(ann_id)
            changes: dict[str, Any] = {}
            if start_ns is not None:
                changes['start_ns'] = start_ns
            if end_ns is not None:
                changes['end_ns'] = end_ns
            if reward is not None:
                if isinstance(reward, bool) or not isinstance(reward, int | float) or \
                        not math.isfinite(reward):
                    msg = f'reward must be a finite number, got {reward!r}'
                    raise AnnotationError(msg)
                changes['reward'] = float(reward)
            if all(getattr(old, k) == v for k, v in changes.items()):
                return old
            new = old.edited(now_ns=self._now(), **changes)
            self._check_bounds(new)
            self._commit(((ann_id, old, new),))
        self._emit()
        return new

    def remove(self, ann_id: str) -> None:
        with self._lock:
            self._check_writable()
            old = self.get(ann_id)
            self._commit(((ann_id, old, None),))
        self._emit()

    def undo(self) -> bool:
        """Revert the last change (or group); False if there is nothing to undo."""
        with self._lock:
            if self._group_depth:
                msg = 'undo inside a group() is not allowed'
                raise AnnotationError(msg)
            if not self._undo:
                return False
            self._check_writable()
            change = self._undo.pop()
            self._apply(tuple((i, after, before) for i, before, after in change.items))
            self._redo.append(change)
        self._emit()
        return True

    def redo(self) -> bool:
        """Re-apply the last undone change; False if there is nothing to redo."""
        with self._lock:
            if self._group_depth:
                msg = 'redo inside a group() is not allowed'
                raise AnnotationError(msg)
            if not self._redo:
                return False
            self._check_writable()
            change = self._redo.pop()
            self._apply(change.items)
            self._undo.append(change)
        self._emit()
        return True

    @contextlib.contextmanager
    def group(self) -> Iterator[None]:
        """Merge the changes made inside into one undo step (events are sent at the end)."""
        with self._lock:
            self._group_depth += 1
        try:
            yield
        finally:
            with self._lock:
                self._group_depth -= 1
                if self._group_depth == 0 and self._group_items:
                    items = tuple((i, b, a) for i, (b, a) in self._group_items.items()
                                  if b != a)
                    self._group_items = {}
                    if items:
                        self._push_undo(_Change(items))
            self._emit()

    def replace_all(self, aset: AnnotationSet) -> None:
        """Replace everything by ``aset`` (its run), clearing the history: a 'reset' event.

        The revision becomes ``max(current + 1, aset.revision)``.
        """
        with self._lock:
            self._check_writable()
            self._replace(aset)
        self._emit()

    def _replace(self, aset: AnnotationSet) -> None:
        if aset.run_id != self.run_id:
            msg = f'annotations of run {aset.run_id!r} cannot go into the store of {self.run_id!r}'
            raise AnnotationError(msg)
        if self._group_depth:
            msg = 'replace_all/load inside a group() is not allowed'
            raise AnnotationError(msg)
        for ann in aset.annotations:
            self._check_bounds(ann)
        self._items = {a.id: a for a in aset.annotations}
        self._undo.clear()
        self._redo.clear()
        self._revision = max(self._revision + 1, aset.revision)
        self._pending_events.append(StoreEvent('reset', None))

    # -- files -------------------------------------------------------------------------------

    def load(self, path: str | os.PathLike[str]) -> None:
        """Replace the contents by an annotation file (``replace_all``); marks the store clean."""
        aset = load_annotations(path)
        if aset.run_id != self.run_id:
            msg = f'annotation file {path} is of run {aset.run_id!r}, not {self.run_id!r}'
            raise AnnotationError(msg)
        with self._lock:
            self._replace(aset)
            self._saved_revision = self._revision
        self._emit()

    def save(self, path: str | os.PathLike[str]) -> AnnotationSet:
        """Save the current snapshot atomically; returns what was saved.

        Saves are serialised and each takes its snapshot when its turn comes, so concurrent
        saves (the autosave timer and the GUI thread) end with the newest one on disk.
        """
        with self._save_lock:
            with self._lock:
                self._check_writable()
                aset = self.snapshot()
            save_annotations(path, aset)
            with self._lock:
                self._saved_revision = max(self._saved_revision, aset.revision)
        return aset

    def persist(self, path: str | os.PathLike[str]) -> AnnotationSet:
        """The current snapshot, durably on disk at ``path`` when this returns.

        Saves first unless the snapshot is already the saved (or loaded) one and the file
        exists: a run that was only opened is not rewritten. Raises what :meth:`save` raises
        (``OSError``, :class:`AnnotationError`); then nothing may be sent.
        """
        with self._save_lock:
            with self._lock:
                aset = self.snapshot()
                clean = aset.revision == self._saved_revision
            if clean and os.path.isfile(path):
                return aset
            return self.save(path)

    # -- events ------------------------------------------------------------------------------

    def subscribe(self, callback: Callable[[StoreEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` after each change; returns the function that unsubscribes."""
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock, contextlib.suppress(ValueError):
                self._subscribers.remove(callback)

        return unsubscribe

    # -- internals ---------------------------------------------------------------------------

    def _now(self) -> int:
        now = self._clock()
        if isinstance(now, bool) or not isinstance(now, int) or now < 0:
            msg = f'the store clock must return integer nanoseconds >= 0, got {now!r}'
            raise AnnotationError(msg)
        return now

    def _commit(self, items: tuple[tuple[str, Annotation | None, Annotation | None], ...]
                ) -> None:
        self._apply(items)
        if self._group_depth:
            for ann_id, before, after in items:
                first = self._group_items.get(ann_id)
                self._group_items[ann_id] = (before if first is None else first[0], after)
        else:
            self._push_undo(_Change(items))
        self._redo.clear()

    def _push_undo(self, change: _Change) -> None:
        self._undo.append(change)
        if len(self._undo) > MAX_UNDO:
            del self._undo[0]

    def _apply(self, items: tuple[tuple[str, Annotation | None, Annotation | None], ...]
               ) -> None:
        for ann_id, before, after in items:
            if after is None:
                self._items.pop(ann_id, None)
                kind: EventKind = 'removed'
            else:
                kind = 'added' if before is None else 'updated'
                self._items[ann_id] = after
            self._pending_events.append(StoreEvent(kind, ann_id))
        self._revision += 1

    def _emit(self) -> None:
        with self._lock:
            if self._group_depth:
                return
            events, self._pending_events = self._pending_events, []
            if not events:
                return
            subscribers = list(self._subscribers)
        for event in _merge_events(events):
            for callback in subscribers:
                callback(event)


def _merge_events(events: list[StoreEvent]) -> list[StoreEvent]:
    """One event per id (its net effect), or a single reset if a reset happened."""
    if any(e.kind == 'reset' for e in events):
        return [StoreEvent('reset', None)]
    first: dict[str, str] = {}
    last: dict[str, str] = {}
    for e in events:
        if e.annotation_id is None:  # only 'reset' has no id, handled above
            continue
        first.setdefault(e.annotation_id, e.kind)
        last[e.annotation_id] = e.kind
    out: list[StoreEvent] = []
    for ann_id, kind in last.items():
        start = first[ann_id]
        if start == 'added' and kind == 'removed':
            continue  # created and deleted inside one group: nothing happened
        net: EventKind = 'added' if start == 'added' else (
            'removed' if kind == 'removed' else 'updated')
        out.append(StoreEvent(net, ann_id))
    return out


class AutoSaver:
    """Save a store atomically to ``path`` after each change, at most once per ``debounce_s``.

    A change starts (or leaves running) a timer of ``debounce_s``; when it fires, the
    current snapshot is saved (:func:`~idrrl_interfaces.annotations.save_annotations`: the
    file on disk is always a complete old or new version). ``debounce_s=0`` saves
    synchronously inside the change. :meth:`flush` saves now if anything is unsaved;
    :meth:`close` flushes and stops listening (call it when the window closes). A failed save
    is kept in :attr:`last_error` and passed to ``on_error`` (the next change retries).
    """

    def __init__(self, store: AnnotationStore, path: str | os.PathLike[str],
                 debounce_s: float = DEFAULT_DEBOUNCE_S, *,
                 on_error: Callable[[Exception], None] | None = None,
                 on_saved: Callable[[AnnotationSet], None] | None = None) -> None:
        if isinstance(debounce_s, bool) or not isinstance(debounce_s, int | float) or \
                not math.isfinite(debounce_s) or debounce_s < 0:
            msg = f'debounce_s must be a finite number >= 0, got {debounce_s!r}'
            raise AnnotationError(msg)
        self.store = store
        self.path = Path(path)
        self.debounce_s = float(debounce_s)
        self.on_error = on_error
        self.on_saved = on_saved
        self.last_error: Exception | None = None
        self.saves = 0
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._closed = False
        self._unsubscribe = store.subscribe(self._on_change)

    @property
    def pending(self) -> bool:
        """A save is scheduled or the store has unsaved changes."""
        return self._timer is not None or self.store.dirty

    def _on_change(self, event: StoreEvent) -> None:
        if self._closed:
            return
        if self.debounce_s == 0:
            self.flush()
            return
        with self._lock:
            if self._timer is None:
                self._timer = threading.Timer(self.debounce_s, self._fire)
                self._timer.daemon = True
                self._timer.start()

    def _fire(self) -> None:
        with self._lock:
            self._timer = None
        self.flush()

    def flush(self) -> bool:
        """Save now if the store has unsaved changes (:attr:`AnnotationStore.dirty`).

        Returns True if a file was written. A store that was only loaded is not rewritten.
        """
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            if not self.store.dirty:
                return False
            try:
                aset = self.store.save(self.path)
            except Exception as err:  # an unwritable disk must not take the GUI down
                self.last_error = err
                callback = self.on_error
            else:
                self.last_error = None
                self.saves += 1
                callback = None
        if callback is not None:
            callback(self.last_error)  # type: ignore[arg-type]
            return False
        if self.on_saved is not None:
            self.on_saved(aset)
        return True

    def close(self) -> None:
        """Flush and stop listening (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._unsubscribe()
        self.flush()

    def __enter__(self) -> AutoSaver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
