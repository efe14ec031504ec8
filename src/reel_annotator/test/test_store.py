"""The annotation store: changes, validation, undo/redo, events, files and autosave."""

from __future__ import annotations

import json
import math
import os
import threading
from pathlib import Path
from typing import Any

import pytest

from idrrl_interfaces.annotations import (
    AnnotationError,
    AnnotationSet,
    load_annotations,
    save_annotations,
)
from reel_annotator.store import AnnotationStore, AutoSaver, StoreEvent

S = 1_000_000_000


class FakeClock:
    def __init__(self, start: int = 1_700_000_000 * S) -> None:
        self.now = start

    def __call__(self) -> int:
        self.now += 1_000
        return self.now


def make_store(**kw: Any) -> tuple[AnnotationStore, list[StoreEvent]]:
    store = AnnotationStore('run1', clock=FakeClock(), **kw)
    events: list[StoreEvent] = []
    store.subscribe(events.append)
    return store, events


def spans(store: AnnotationStore) -> list[tuple[int, int, int, float]]:
    return [(a.episode, a.start_ns, a.end_ns, a.reward) for a in store.all()]


def test_add_update_remove_with_events_and_revisions() -> None:
    store, events = make_store()
    a = store.add(0, 2 * S, 3 * S, -1.0)
    assert len(a.id) == 32 and a.created_ns == a.edited_ns and a.run_id == 'run1'
    b = store.add(0, 1 * S, 4 * S, 0.5)
    c = store.add(1, 0, S, 1.0)
    assert [x.id for x in store.for_episode(0)] == [b.id, a.id]  # sorted by start
    assert store.revision == 3 and store.get(c.id) == c
    a2 = store.update(a.id, reward=0.25, end_ns=5 * S)
    assert (a2.reward, a2.end_ns, a2.created_ns) == (0.25, 5 * S, a.created_ns)
    assert a2.edited_ns > a.edited_ns
    assert store.update(a.id, reward=0.25) is a2 and store.revision == 4  # no-op: no change
    store.remove(b.id)
    assert [e.kind for e in events] == ['added', 'added', 'added', 'updated', 'removed']
    assert [e.annotation_id for e in events] == [a.id, b.id, c.id, a.id, b.id]
    snap = store.snapshot()
    assert snap.revision == 5 and snap.run_id == 'run1'
    assert [x.id for x in snap.annotations] == [a.id, c.id]
    with pytest.raises(AnnotationError, match="no annotation with id 'nope'"):
        store.remove('nope')


@pytest.mark.parametrize(('call', 'match'), [
    (lambda s: s.add(0, 5, 4, 1.0), 'end_ns 4 is before start_ns 5'),
    (lambda s: s.add(0, 0, 4, math.nan), 'reward must be a finite number, got nan'),
    (lambda s: s.add(0, 0, 4, math.inf), 'reward must be a finite number, got inf'),
    (lambda s: s.add(0, -5, 4, 1.0), 'start_ns must be an integer'),
    (lambda s: s.add(-1, 0, 4, 1.0), 'episode must be an integer'),
    (lambda s: s.add(3, 9 * S, 21 * S, 1.0), r'span \[9000000000, 21000000000\] ns is outside '
                                             r'episode 3 \[10000000000, 20000000000\]'),
    (lambda s: s.add(3, 11 * S, 21 * S, 1.0), 'is outside episode 3'),
    (lambda s: s.update(s.all()[0].id, end_ns=0), 'is before start_ns'),
    (lambda s: s.update(s.all()[0].id, reward=float('nan')), 'got nan'),
    (lambda s: s.update(s.all()[0].id, start_ns=S), 'is outside episode 3'),
])
def test_invalid_values_raise_with_the_value(call: Any, match: str) -> None:
    store, events = make_store(episode_bounds={3: (10 * S, 20 * S)})
    store.add(3, 12 * S, 13 * S, 1.0)
    before = (store.snapshot(), len(events))
    with pytest.raises(AnnotationError, match=match):
        call(store)
    assert (store.snapshot(), len(events)) == before  # nothing changed, nothing sent


def test_span_exactly_on_the_episode_bounds_is_valid() -> None:
    store, _ = make_store()
    store.set_episode_bounds(0, 10, 20)
    assert store.add(0, 10, 20, -1.0).duration_ns == 10
    assert store.add(0, 15, 15, 1.0).start_ns == 15  # a single instant
    with pytest.raises(AnnotationError, match='end_ns 5 is before start_ns 10'):
        store.set_episode_bounds(1, 10, 5)


def test_undo_redo_sequences() -> None:
    store, events = make_store()
    a = store.add(0, 1, 2, 1.0)
    store.update(a.id, reward=-1.0)
    b = store.add(0, 5, 6, 0.5)
    store.remove(a.id)
    states = [spans(store)]
    assert states[0] == [(0, 5, 6, 0.5)]
    assert store.undo()                    # remove a
    assert spans(store) == [(0, 1, 2, -1.0), (0, 5, 6, 0.5)]
    assert store.undo()                    # add b
    assert spans(store) == [(0, 1, 2, -1.0)]
    assert store.undo()                    # update a
    assert store.get(a.id) == a            # the original, edit time included
    assert store.undo()                    # add a
    assert spans(store) == [] and not store.can_undo and store.can_redo
    assert not store.undo()
    assert store.redo() and store.redo()   # add a, update a
    assert spans(store) == [(0, 1, 2, -1.0)]
    assert store.redo()                    # add b again, with its id
    assert store.get(b.id) == b
    # A new change clears the redo history.
    store.update(b.id, start_ns=4)
    assert not store.can_redo and not store.redo()
    assert store.undo() and store.get(b.id) == b
    assert store.revision == 13            # 5 changes, 5 undos, 3 redos: each counted
    assert [(e.kind, e.annotation_id == a.id) for e in events] == [
        ('added', True), ('updated', True), ('added', False), ('removed', True),  # changes
        ('added', True), ('removed', False), ('updated', True), ('removed', True),  # undos
        ('added', True), ('updated', True), ('added', False),                     # redos
        ('updated', False), ('updated', False)]                                   # edit, undo


def test_revision_increases_on_undo_so_receivers_take_it() -> None:
    store, _ = make_store()
    store.add(0, 1, 2, 1.0)
    first = store.snapshot()
    store.undo()
    undone = store.snapshot()
    assert undone.revision > first.revision and undone.annotations == ()


def test_group_is_one_undo_step_and_one_event_per_annotation() -> None:
    store, events = make_store()
    keep = store.add(0, 0, 10, 1.0)
    events.clear()
    with store.group():
        for end in range(11, 20):           # a drag: many intermediate updates
            store.update(keep.id, end_ns=end)
        temp = store.add(0, 30, 40, 1.0)
        store.remove(temp.id)               # created and deleted inside: nothing
        other = store.add(0, 50, 60, -1.0)
        assert events == []                 # sent when the group ends
    assert events == [StoreEvent('updated', keep.id), StoreEvent('added', other.id)]
    assert store.get(keep.id).end_ns == 19
    assert store.undo()
    assert spans(store) == [(0, 0, 10, 1.0)] and store.can_undo  # the add of keep remains
    assert store.get(keep.id) == keep and other.id not in store
    assert store.redo() and store.get(keep.id).end_ns == 19 and other.id in store


def test_unsubscribe_and_callbacks_may_read_the_store() -> None:
    store = AnnotationStore('run1', clock=FakeClock())
    seen: list[int] = []
    unsubscribe = store.subscribe(lambda e: seen.append(len(store.all())))
    store.add(0, 1, 2, 1.0)
    unsubscribe()
    unsubscribe()  # idempotent
    store.add(0, 3, 4, 1.0)
    assert seen == [1]


def test_save_load_round_trip_continues_the_revision(tmp_path: Path) -> None:
    path = tmp_path / 'annotations.json'
    store, _ = make_store()
    a = store.add(0, 1, 2, 1.0)
    store.add(1, 3, 4, -1.0)
    assert store.dirty
    saved = store.save(path)
    assert not store.dirty and saved == load_annotations(path)
    other, events = make_store()
    other.load(path)
    assert events == [StoreEvent('reset', None)]
    assert other.snapshot().annotations == saved.annotations and not other.dirty
    assert other.revision == saved.revision and not other.can_undo
    other.update(a.id, reward=0.5)
    assert other.revision == saved.revision + 1 and other.dirty
    wrong = tmp_path / 'wrong.json'
    save_annotations(wrong, AnnotationSet('run2', 1))
    with pytest.raises(AnnotationError, match="is of run 'run2', not 'run1'"):
        other.load(wrong)


def test_load_refuses_a_newer_version_and_keeps_the_store(tmp_path: Path) -> None:
    path = tmp_path / 'annotations.json'
    store, _ = make_store()
    store.add(0, 1, 2, 1.0)
    store.save(path)
    doc = json.loads(path.read_text())
    doc['version'] = 2
    path.write_text(json.dumps(doc))
    fresh, _ = make_store()
    fresh.add(0, 7, 8, 1.0)
    with pytest.raises(AnnotationError, match=f'{path}: annotation document version 2 is newer'):
        fresh.load(path)
    assert spans(fresh) == [(0, 7, 8, 1.0)]


def test_autosave_synchronous_and_debounced(tmp_path: Path) -> None:
    path = tmp_path / 'annotations.json'
    store, _ = make_store()
    with AutoSaver(store, path, debounce_s=0) as saver:
        assert not path.exists()  # nothing changed yet: nothing written
        a = store.add(0, 1, 2, 1.0)
        assert load_annotations(path).annotations == (a,)
        store.update(a.id, reward=-0.5)
        assert load_annotations(path).annotations[0].reward == -0.5
        assert saver.saves == 2
    store2, _ = make_store()
    saved = threading.Event()
    saver2 = AutoSaver(store2, tmp_path / 'b.json', debounce_s=30.0,
                       on_saved=lambda aset: saved.set())
    for i in range(5):
        store2.add(0, i, i + 1, 1.0)
    assert saver2.pending and not (tmp_path / 'b.json').exists()   # debounced
    saver2.close()                                                  # flushes
    assert saved.is_set() and saver2.saves == 1
    assert len(load_annotations(tmp_path / 'b.json')) == 5
    store2.add(0, 9, 10, 1.0)                                       # closed: no more saves
    assert len(load_annotations(tmp_path / 'b.json')) == 5


def test_autosave_timer_fires_on_its_own(tmp_path: Path) -> None:
    path = tmp_path / 'annotations.json'
    store, _ = make_store()
    saved = threading.Event()
    saver = AutoSaver(store, path, debounce_s=0.05, on_saved=lambda aset: saved.set())
    store.add(0, 1, 2, 1.0)
    assert saved.wait(timeout=30.0)
    assert len(load_annotations(path)) == 1 and not saver.pending
    saver.close()


def test_autosave_crash_at_the_rename_leaves_the_old_file(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    path = tmp_path / 'annotations.json'
    store, _ = make_store()
    errors: list[Exception] = []
    saver = AutoSaver(store, path, debounce_s=0, on_error=errors.append)
    store.add(0, 1, 2, 1.0)
    good = path.read_bytes()

    def broken_replace(src: Any, dst: Any) -> None:
        raise OSError('power cut at the rename')

    monkeypatch.setattr(os, 'replace', broken_replace)
    store.add(0, 3, 4, 1.0)              # the save fails: reported, not raised
    assert errors and 'power cut' in str(errors[-1]) and saver.last_error is errors[-1]
    assert path.read_bytes() == good     # the old file, complete
    assert store.dirty
    monkeypatch.undo()
    assert saver.flush()                 # the next save succeeds
    assert len(load_annotations(path)) == 2 and saver.last_error is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ['annotations.json']
    saver.close()


def test_a_loaded_store_is_not_rewritten(tmp_path: Path) -> None:
    path = tmp_path / 'annotations.json'
    store, _ = make_store()
    store.add(0, 1, 2, 1.0)
    store.save(path)
    mtime = path.stat().st_mtime_ns
    fresh, _ = make_store()
    saver = AutoSaver(fresh, path, debounce_s=0)
    fresh.load(path)
    saver.close()
    assert path.stat().st_mtime_ns == mtime and not fresh.dirty


def test_bad_constructor_arguments() -> None:
    with pytest.raises(AnnotationError, match='run_id must be'):
        AnnotationStore('bad run id')
    store, _ = make_store()
    with pytest.raises(AnnotationError, match='debounce_s must be a finite number >= 0'):
        AutoSaver(store, 'x.json', debounce_s=-1)
    broken = AnnotationStore('run1', clock=lambda: 1.5)  # type: ignore[arg-type, return-value]
    with pytest.raises(AnnotationError, match='store clock must return integer nanoseconds'):
        broken.add(0, 1, 2, 1.0)
