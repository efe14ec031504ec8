"""Hostile or oversized annotation files in the reel: the run still opens, the annotation
file is refused with a message that names it and the limit, and is never overwritten; a file
at the documented maximum opens within the time a person waits."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from idrrl_interfaces.annotations import (
    ANNOTATIONS_FILE,
    MAX_ANNOTATIONS,
    Annotation,
    AnnotationError,
    AnnotationSet,
    save_annotations,
)
from reel_annotator import store as store_module
from reel_annotator.reward_plot import MAX_LABELS
from reel_annotator.store import AnnotationStore

MS = 1_000_000
OPEN_LIMIT_S = 5.0
OpenWindow = Callable[..., Any]


def _open_timed(qtbot: Any, open_window: OpenWindow, run_dir: Path
                ) -> tuple[Any, float, float]:
    """The window, the wall time and the CPU time (all threads of this process) to open.

    The limit is checked on the CPU time: the machines that run the tests are shared, and
    the wall time there says more about the others' load than about the reel.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    window = open_window(run_dir)
    qtbot.wait(1)  # let the window paint once with what it holds
    return window, time.perf_counter() - t0, time.process_time() - c0


def test_a_5000_digit_revision_refuses_the_file_not_the_run(open_window: OpenWindow,
                                                            run_dir: Path) -> None:
    path = run_dir / ANNOTATIONS_FILE
    text = json.dumps({'format': 'idrrl-annotations', 'version': 1, 'run_id': 'run',
                       'revision': 0, 'annotations': []}).replace('"revision": 0',
                                                                  '"revision": ' + '7' * 5000)
    path.write_text(text)
    window = open_window(run_dir)
    assert window.load_ok and window.bag is not None  # the bag is fine, and shown
    assert f'annotation file {path}' in window.last_error
    assert 'integer of 5000 digits is out of range' in window.last_error
    assert len(window.last_error) < 1000
    assert window.save_label.text() == 'autosave OFF'
    window.close()
    assert path.read_text() == text  # never overwritten


def test_a_50_mb_file_is_refused_clearly_and_fast(qtbot: Any, open_window: OpenWindow,
                                                  run_dir: Path) -> None:
    path = run_dir / ANNOTATIONS_FILE
    one = json.dumps({'id': 'a0', 'run_id': 'run', 'episode': 0, 'start_ns': 1, 'end_ns': 2,
                      'reward': -1.0, 'created_ns': 1, 'edited_ns': 1}, indent=1)
    count = 50 * 1024 * 1024 // len(one) + 1
    body = ',\n'.join(one.replace('"a0"', f'"a{i}"') for i in range(count))
    path.write_text('{"format": "idrrl-annotations", "version": 1, "run_id": "run", '
                    f'"revision": 3, "annotations": [\n{body}\n]}}\n')
    size = path.stat().st_size
    assert size >= 50 * 1024 * 1024
    window, elapsed, cpu = _open_timed(qtbot, open_window, run_dir)
    print(f'50 MB annotation file ({size} bytes, {count} annotations): window open and '
          f'refusal shown in {elapsed:.2f} s wall, {cpu:.2f} s CPU')
    assert window.load_ok
    assert f'annotation file {path} is {size:,} bytes, over the limit' in window.last_error
    assert cpu < OPEN_LIMIT_S
    window.close()
    assert path.stat().st_size == size


def test_a_file_at_the_annotation_limit_opens_within_5_s(qtbot: Any, open_window: OpenWindow,
                                                         run_dir: Path) -> None:
    from reel_annotator.bagmodel import open_path

    source = open_path(run_dir)
    entries = [e for e in source.episodes if e.start_ns is not None and e.end_ns is not None]
    anns = []
    for i in range(MAX_ANNOTATIONS):
        e = entries[i % len(entries)]
        t = e.start_ns + (i * 7919 * MS) % max(1, e.end_ns - e.start_ns - MS)
        anns.append(Annotation(f'{i:032x}', 'run', e.number, t, t + MS // 2, -1.0,
                               1738367999000000000, 1738367999000000000))
    save_annotations(run_dir / ANNOTATIONS_FILE, AnnotationSet('run', 9, tuple(anns)))
    size = (run_dir / ANNOTATIONS_FILE).stat().st_size
    window, elapsed, cpu = _open_timed(qtbot, open_window, run_dir)
    print(f'{MAX_ANNOTATIONS} annotations ({size} bytes): window open in {elapsed:.2f} s '
          f'wall, {cpu:.2f} s CPU')
    assert window.load_ok and window.session.load_error is None
    assert len(window.store) == MAX_ANNOTATIONS
    assert window.table_model.rowCount() == MAX_ANNOTATIONS
    assert cpu < OPEN_LIMIT_S
    # every span of the episode is shaded (one item for all of them), labels only a few
    assert window.reward_plot.band_count() == len(window.store.for_episode(window.episode))
    assert len(window.reward_plot.label_texts()) <= MAX_LABELS
    t0, c0 = time.perf_counter(), time.process_time()
    window.store.update(window.store.for_episode(window.episode)[0].id, reward=0.5)
    edit_s, edit_cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f'one edit at {MAX_ANNOTATIONS} annotations (redraw, table, autosave): '
          f'{edit_s:.2f} s wall, {edit_cpu:.2f} s CPU')
    assert edit_cpu < OPEN_LIMIT_S
    # At the limit, one more is refused with the reason; the file is unchanged.
    bag = window.bag
    window.timeline.set_selection((bag.start_ns, bag.start_ns + MS))
    window.apply_reward(1.0)
    assert 'the most a run may hold' in window.info_label.text()
    assert len(window.store) == MAX_ANNOTATIONS


def test_the_store_refuses_annotations_beyond_the_limit(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(store_module, 'MAX_ANNOTATIONS', 3)
    store = AnnotationStore('run')
    first = store.add(0, 1, 2, 1.0)
    store.add(0, 3, 4, 1.0)
    store.add(0, 5, 6, 1.0)
    with pytest.raises(AnnotationError, match=r"run 'run' has 3 annotations, the most"):
        store.add(0, 7, 8, 1.0)
    store.remove(first.id)
    store.add(0, 7, 8, 1.0)  # room again
    assert len(store) == 3
    with pytest.raises(AnnotationError, match='reward must lie in'):
        store.update(first.id if first.id in store else store.all()[0].id, reward=2e6)


def test_every_span_is_shaded_and_the_widest_visible_ones_labelled(
        open_window: OpenWindow, run_dir: Path) -> None:
    window = open_window(run_dir)
    bag = window.bag
    step = (bag.end_ns - bag.start_ns) // 2500  # 500 narrow spans in the first 40%
    with window.store.group():
        for i in range(500):
            window.store.add(0, bag.start_ns + 2 * i * step, bag.start_ns + (2 * i + 1) * step,
                             -1.0)
    wide = window.store.add(0, bag.start_ns + 1500 * step, bag.start_ns + 2200 * step, 0.5)
    assert window.reward_plot.band_count() == 501
    window.action_map['zoom_fit'].trigger()
    plot = window.reward_plot
    # The whole episode in view: the narrow spans are sub-pixel, so only the wide one has a
    # label; every span is in view (and drawn).
    assert plot.label_texts() == ['+0.5']
    assert plot.bands.visible(*plot.x_range_s()).size == 501
    # Zoomed into the first 10 narrow spans: each is now wide enough for its label.
    lo = (bag.start_ns - plot._origin_ns) / 1e9
    hi = lo + 20 * step / 1e9
    plot.reward_plot.setXRange(lo, hi, padding=0.0)
    plot._place_labels()
    assert plot.reward_plot.getViewBox().width() / 20 >= 24  # px per span in this view
    assert plot.label_texts() == ['-1'] * 10
    assert plot.bands.visible(lo, hi).size in (10, 11)  # the 11th touching hi
    window.store.remove(wide.id)
    assert plot.band_count() == 500
