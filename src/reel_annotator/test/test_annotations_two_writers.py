"""Two writers on one annotation file never lose an edit: the first session (window) holds a
cross-process lock and edits; a second one, in this process or another, opens read-only and
says so. Stale temporary files of interrupted saves are removed when a writer opens."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from idrrl_interfaces.annotations import ANNOTATIONS_FILE, AnnotationError, load_annotations
from reel_annotator.session import AnnotationSession, AnnotationTarget, lock_path

MS = 1_000_000
OpenWindow = Callable[..., Any]


def _session(path: Path, **kwargs: Any) -> AnnotationSession:
    return AnnotationSession(AnnotationTarget('run', path), debounce_s=0.0, **kwargs)


def test_a_second_store_on_the_file_is_read_only_and_the_first_keeps_its_work(
        tmp_path: Path) -> None:
    path = tmp_path / ANNOTATIONS_FILE
    first = _session(path)
    a = first.store.add(0, 10, 20, 1.0)
    second = _session(path)  # opened after the first saved: it sees a, cannot change anything
    assert first.read_only is None
    assert second.read_only is not None and 'holds the write lock' in second.read_only
    assert [x.id for x in second.store.all()] == [a.id]
    for change in (lambda: second.store.add(0, 30, 40, -1.0),
                   lambda: second.store.update(a.id, reward=0.5),
                   lambda: second.store.remove(a.id)):
        with pytest.raises(AnnotationError, match='read-only: another reel window'):
            change()
    assert not second.save_now()
    with pytest.raises(AnnotationError, match='read-only'):
        second.save_for_send()
    b = first.store.add(0, 50, 60, -1.0)  # the writer goes on
    second.close()
    first.store.update(a.id, reward=0.25)
    assert {x.id: x.reward for x in load_annotations(path).annotations} == \
        {a.id: 0.25, b.id: -1.0}
    first.close()
    third = _session(path)  # the lock went with the first: editable again, with all the work
    assert third.read_only is None
    assert {x.id for x in third.store.all()} == {a.id, b.id}
    third.store.add(0, 70, 80, 1.0)
    third.close()
    assert len(load_annotations(path).annotations) == 3


_HOLDER = """
import sys, time
from pathlib import Path
from reel_annotator.session import AnnotationSession, AnnotationTarget
s = AnnotationSession(AnnotationTarget('run', Path(sys.argv[1])), debounce_s=0.0)
assert s.read_only is None, s.read_only
s.store.add(0, 10, 20, 1.0)
print('holding', flush=True)
time.sleep(120)
"""


def test_another_process_holds_the_lock_until_it_dies(tmp_path: Path) -> None:
    path = tmp_path / ANNOTATIONS_FILE
    holder = subprocess.Popen([sys.executable, '-c', _HOLDER, str(path)],
                              stdout=subprocess.PIPE, text=True, env=os.environ.copy())
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == 'holding'
        mine = _session(path)
        assert mine.read_only is not None  # the other process edits
        assert len(mine.store) == 1
        with pytest.raises(AnnotationError, match='read-only'):
            mine.store.add(0, 30, 40, -1.0)
        mine.close()
    finally:
        holder.send_signal(signal.SIGKILL)  # a crash: the kernel drops its flock
        holder.wait(30)
    assert lock_path(path).exists()  # the lock file stays; the lock does not
    after = _session(path)
    assert after.read_only is None and len(after.store) == 1
    after.close()


def test_two_windows_on_one_run_the_second_is_read_only_and_says_so(
        open_window: OpenWindow, run_dir: Path) -> None:
    path = run_dir / ANNOTATIONS_FILE
    first = open_window(run_dir)
    bag = first.bag
    a = first.store.add(0, bag.start_ns + 10 * MS, bag.start_ns + 20 * MS, -1.0)
    second = open_window(run_dir)
    assert second.load_ok  # the run opens; only the annotations are read-only
    assert second.save_label.text() == 'READ-ONLY'
    assert 'READ-ONLY' in second.windowTitle()
    assert 'another reel window' in second.last_error
    assert second.error_dialog is not None and second.error_dialog.isVisible()
    for name in ('send', 'save', 'delete', 'preset_1', 'preset_4'):
        assert not second.action_map[name].isEnabled(), name
    assert first.action_map['send'].isEnabled()
    # Edits through the window's own paths are refused and reported, nothing is written.
    second.timeline.set_selection((bag.start_ns + 30 * MS, bag.start_ns + 40 * MS))
    second.apply_reward(1.0)
    assert 'read-only' in second.info_label.text()
    assert not second.send_to_learner()
    b = first.store.add(0, bag.start_ns + 50 * MS, bag.start_ns + 60 * MS, 1.0)
    second.close()  # closing the read-only window writes nothing
    assert {x.id for x in load_annotations(path).annotations} == {a.id, b.id}
    first.store.remove(a.id)
    first.close()
    assert {x.id for x in load_annotations(path).annotations} == {b.id}


def test_stale_temporary_files_of_interrupted_saves_are_removed_at_start(
        open_window: OpenWindow, run_dir: Path) -> None:
    old = time.time() - 3600
    stale = run_dir / '.annotations.json.k3j9x0qa.tmp'  # the name atomic_open gives
    fresh = run_dir / '.annotations.json.p0q1r2s3.tmp'  # a save in progress elsewhere
    other = run_dir / 'notes.tmp'  # not ours
    for p in (stale, fresh, other):
        p.write_text('{"partial')
    for p in (stale, other):
        os.utime(p, (old, old))
    window = open_window(run_dir)
    assert window.session.removed_temps == [stale]
    assert not stale.exists() and fresh.exists() and other.exists()
    assert 'removed 1 stale temporary file' in window.info_label.text()
    assert (run_dir / 'index.json').exists()  # the run itself untouched


def test_a_read_only_session_removes_no_temporary_file(tmp_path: Path) -> None:
    path = tmp_path / ANNOTATIONS_FILE
    first = _session(path)
    stale = tmp_path / '.annotations.json.abcdefgh.tmp'
    stale.write_text('x')
    os.utime(stale, (time.time() - 3600,) * 2)
    second = _session(path)
    assert second.read_only is not None and second.removed_temps == [] and stale.exists()
    second.close()
    first.close()
