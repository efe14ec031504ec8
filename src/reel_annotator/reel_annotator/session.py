"""Where a bag's annotations live and the store that edits them (Qt-free).

One :class:`AnnotationSession` per opened run (or lone episode bag): the
:class:`~reel_annotator.store.AnnotationStore` of the run, loaded from its annotation file
when there is one, and autosaved to it after every change
(:class:`~reel_annotator.store.AutoSaver`, atomic). Switching episodes of a run keeps the
session, so every episode keeps its annotations.

The annotation file (never inside a bag directory):

* a run directory, or an episode bag inside one (its parent has ``index.json``):
  ``<run_dir>/annotations.json``;
* a bag directory on its own: ``<bag_dir>.annotations.json`` beside it;
* a lone ``.mcap`` file: ``<file>.annotations.json`` beside it (beside its directory if that
  is a rosbag2 bag directory).

A file that cannot be loaded (corrupt, of a newer format version, of another run, over the
size limit) is never overwritten: the session starts empty with autosave off and says why in
``load_error``.

One writer per file
    The session holds a cross-process lock (:mod:`filelock`, ``flock`` on
    ``.<file name>.lock`` beside the annotation file) for as long as it is open. A second
    session on the same file (another reel window, in this process or another) opens
    **read-only**: it loads and shows the file, refuses every change and never writes, and
    ``read_only`` says why. The lock goes with the process, so a crashed reel leaves no lock
    behind. The writer removes the stale temporary files of interrupted saves at start
    (:func:`idrrl_common.atomic.remove_stale_temps`).

Sending
    :meth:`AnnotationSession.save_for_send` returns the snapshot that is durably in the file
    (saved first if needed); only that may be published, so a revision that reached the
    learner is never reused for other content after a crash.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

from idrrl_common.atomic import remove_stale_temps
from idrrl_interfaces.annotations import (
    ANNOTATIONS_FILE,
    AnnotationError,
    AnnotationSet,
)
from idrrl_interfaces.annotations import lock_path as _lock_path
from reel_annotator.store import AnnotationStore, AutoSaver, StoreEvent

INDEX_FILE = 'index.json'
METADATA_FILE = 'metadata.yaml'
SIDE_SUFFIX = '.annotations.json'
AUTOSAVE_DEBOUNCE_S = 0.5


def lock_path(path: Path) -> Path:
    """The write lock of an annotation file: ``.<name>.lock`` beside it."""
    return _lock_path(path)


@dataclass(frozen=True)
class AnnotationTarget:
    run_id: str
    path: Path


def _safe_run_id(text: str) -> str:
    cleaned = re.sub(r'[^A-Za-z0-9._-]', '_', text).lstrip('._-')[:128]
    return cleaned or 'bag'


def annotation_target(source: Any, bag: Any) -> AnnotationTarget:
    """The run id and annotation file for an opened run ``source`` (or None) and ``bag``."""
    if source is not None:
        return AnnotationTarget(source.run_id, Path(source.path) / ANNOTATIONS_FILE)
    path = Path(bag.path)
    if path.is_dir():
        bag_dir = path
    elif (path.parent / METADATA_FILE).is_file() or (path.parent.parent / INDEX_FILE).is_file():
        bag_dir = path.parent  # the .mcap of a bag directory
    else:
        bag_dir = None
    if bag_dir is not None and (bag_dir.parent / INDEX_FILE).is_file():
        run_id = bag.run_id or _safe_run_id(bag_dir.parent.name)
        return AnnotationTarget(run_id, bag_dir.parent / ANNOTATIONS_FILE)
    if bag_dir is not None:
        return AnnotationTarget(bag.run_id or _safe_run_id(bag_dir.name),
                                bag_dir.parent / (bag_dir.name + SIDE_SUFFIX))
    return AnnotationTarget(bag.run_id or _safe_run_id(path.stem),
                            path.with_name(path.name + SIDE_SUFFIX))


class AnnotationSession:
    """The store of one run plus its autosave (see the module docstring).

    ``on_saved(aset)`` and ``on_error(exc)`` are called from the autosave timer thread:
    a GUI must hop to its own thread (a queued signal) before touching widgets.
    """

    def __init__(self, target: AnnotationTarget, *,
                 debounce_s: float = AUTOSAVE_DEBOUNCE_S,
                 on_saved: Callable[[AnnotationSet], None] | None = None,
                 on_error: Callable[[Exception], None] | None = None) -> None:
        self.target = target
        self.store = AnnotationStore(target.run_id)
        self.load_error: str | None = None
        self.read_only: str | None = None
        """Why this session may not write (another holds the lock), or None."""
        self.removed_temps: list[Path] = []
        self._debounce_s = debounce_s
        self._on_saved = on_saved
        self._on_error = on_error
        self.autosaver: AutoSaver | None = None
        self.autosave = True
        self._lock: FileLock | None = FileLock(lock_path(target.path), thread_local=False)
        try:
            self._lock.acquire(timeout=0)
        except Timeout:
            self._lock = None
            self.read_only = (f'another reel window or process is editing {target.path} '
                              '(it holds the write lock); this window shows the file as it '
                              'is and cannot change it. Close the other window and reopen to '
                              'edit.')
            self.autosave = False
        except OSError as err:  # e.g. a read-only directory: nothing could be saved either
            self._lock = None
            self.read_only = f'cannot take the write lock of {target.path}: {err}'
            self.autosave = False
        else:
            self.removed_temps = remove_stale_temps(target.path.parent,
                                                    names={target.path.name})
        if target.path.exists():
            try:
                self.store.load(target.path)
            except AnnotationError as err:
                self.load_error = (f'{err}. Autosave is off so that {target.path} is not '
                                   'overwritten; fix or move the file and reopen.')
                self.autosave = False
        if self.read_only is not None:
            self.store.set_read_only(self.read_only)
        # The saver starts with the first change: opening and closing a run without editing
        # writes nothing.
        self._unsubscribe = self.store.subscribe(self._first_change)

    @property
    def path(self) -> Path:
        return self.target.path

    @property
    def run_id(self) -> str:
        return self.target.run_id

    def _first_change(self, event: StoreEvent) -> None:
        if not self.autosave or self.autosaver is not None:
            return
        self._unsubscribe()
        self.autosaver = AutoSaver(self.store, self.target.path, self._debounce_s,
                                   on_error=self._on_error, on_saved=self._on_saved)
        self.autosaver.flush()  # this first change; later ones are debounced by the saver

    def set_episode_bounds(self, episode: int, start_ns: int, end_ns: int) -> None:
        """Spans of ``episode`` must stay inside its bag (ignored for invalid bounds)."""
        try:
            self.store.set_episode_bounds(episode, start_ns, max(start_ns, end_ns))
        except AnnotationError:
            pass

    def save_now(self) -> bool:
        """Write the file now (also without autosave, e.g. File > Save); True if written."""
        if self.read_only is not None:
            return False
        if self.autosaver is not None:
            self.autosaver.flush()
            return self.autosaver.last_error is None
        if not self.autosave:
            return False
        self.store.save(self.target.path)
        return True

    def save_for_send(self) -> AnnotationSet:
        """The snapshot to publish: durably in the file when this returns (saved if needed).

        Raises :class:`AnnotationError` when this session may not write (read-only, or a file
        it could not load) and ``OSError``/:class:`AnnotationError` when the save fails:
        then nothing may be sent, since a revision sent but not saved could be reused for
        other content after a crash.
        """
        if self.read_only is not None:
            msg = f'read-only: {self.read_only}'
            raise AnnotationError(msg)
        if not self.autosave:
            msg = f'the annotation file was not loaded, so nothing can be saved: {self.load_error}'
            raise AnnotationError(msg)
        return self.store.persist(self.target.path)

    def close(self) -> None:
        """Flush pending changes, stop autosaving and release the write lock."""
        self._unsubscribe()
        try:
            if self.autosaver is not None:
                self.autosaver.close()
        finally:
            if self._lock is not None:
                lock, self._lock = self._lock, None
                lock.release()
