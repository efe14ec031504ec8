"""The assembled annotator on real recorded episodes: open, annotate (API, mouse, keys),
undo, autosave and reopen, episode switching, salvage and bad paths."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from PySide6.QtCore import QPoint, Qt

from idrrl_interfaces import arm as ifc
from idrrl_interfaces.annotations import ANNOTATIONS_FILE, load_annotations
from reel_annotator.bagmodel import EpisodeBag, open_path
from reel_annotator.timemap import ViewRange

MS = 1_000_000
KEY = Qt.Key
NOMOD = Qt.KeyboardModifier.NoModifier
CTRL = Qt.KeyboardModifier.ControlModifier
SHIFT = Qt.KeyboardModifier.ShiftModifier
LEFT = Qt.MouseButton.LeftButton

OpenWindow = Callable[..., Any]


class FakeClock:
    def __init__(self) -> None:
        self.now = 5 * 10**12

    def __call__(self) -> int:
        return self.now


def key(qtbot: Any, window: Any, k: Qt.Key, mod: Qt.KeyboardModifier = NOMOD) -> None:
    qtbot.keyClick(window.timeline, k, mod)


def drag(qtbot: Any, widget: Any, p0: QPoint, p1: QPoint) -> None:
    qtbot.mousePress(widget, LEFT, NOMOD, p0)
    for k in range(1, 5):
        qtbot.mouseMove(widget, p0 + (p1 - p0) * (k / 4))
    qtbot.mouseRelease(widget, LEFT, NOMOD, p1)


def test_open_a_run_shows_its_episodes_topics_views_and_rewards(qtbot: Any,
                                                                open_window: OpenWindow,
                                                                run_dir: Path) -> None:
    window = open_window(run_dir)
    assert window.load_ok
    assert window.episode_list.count() == 3 and window.episode_dock.isVisible()
    assert window.episode == 0
    bag = window.bag
    assert set(window.timeline.topics) == {t.name for t in ifc.TOPICS}
    assert window.playback.bounds == (bag.start_ns, bag.end_ns)
    assert [window.view_tabs.tabText(i) for i in range(window.view_tabs.count())] == [
        'Arm', 'State plots', 'Raw message']
    # The reward series follows the bag from the worker.
    qtbot.waitUntil(lambda: window.reward_plot.return_curve.getData()[0] is not None
                    and len(window.reward_plot.return_curve.getData()[0]) > 0)
    x, y = window.reward_plot.return_curve.getData()
    assert len(x) == bag.tracks[ifc.REWARD].count and y[-1] == pytest.approx(
        window.source.episodes[0].return_)
    assert window.reward_plot.x_range_s()[0] < 0 < window.reward_plot.x_range_s()[1]
    # One time convention (issue 15): the playhead reads in episode time by default.
    assert window.time_label.text() == 'episode time 0.000 s'
    assert '>> 1x' in window.speed_label.text()
    assert not (run_dir / ANNOTATIONS_FILE).exists()  # opening writes nothing


def test_whole_episode_minus_one_in_two_gestures(qtbot: Any, open_window: OpenWindow,
                                                 run_dir: Path) -> None:
    window = open_window(run_dir)
    key(qtbot, window, KEY.Key_A, CTRL)  # 1: select the whole episode
    key(qtbot, window, KEY.Key_1)  # 2: the -1 preset
    (ann,) = window.store.for_episode(0)
    assert (ann.start_ns, ann.end_ns, ann.reward) == (window.bag.start_ns, window.bag.end_ns,
                                                      -1.0)
    assert window.timeline.selected_span_ids() == [ann.id]
    assert window.table_model.rowCount() == 1
    assert window.reward_plot.band_count() == 1


def test_a_50_ms_span_by_mouse_in_annotation_mode(qtbot: Any, open_window: OpenWindow,
                                                  run_dir: Path) -> None:
    window = open_window(run_dir)
    tl = window.timeline
    t0 = window.bag.start_ns + 500 * MS
    tl.set_view_range(ViewRange(t0, t0 + 300 * MS))
    key(qtbot, window, KEY.Key_A)  # annotation mode
    assert tl.annotation_mode and window.action_map['annotation_mode'].isChecked()
    y = round(tl.row_y(ifc.BALL_ODOM))
    x0, x1 = round(tl.x_for(t0 + 100 * MS)), round(tl.x_for(t0 + 150 * MS))
    drag(qtbot, tl.viewport(), QPoint(x0, y), QPoint(x1, y))
    key(qtbot, window, KEY.Key_3)  # the fine +0.1 preset
    (ann,) = window.store.for_episode(0)
    tol = 2 * tl.time_map().ns_per_px
    assert abs(ann.duration_ns - 50 * MS) <= tol and ann.reward == pytest.approx(0.1)
    key(qtbot, window, KEY.Key_Z, CTRL)
    assert window.store.for_episode(0) == []
    key(qtbot, window, KEY.Key_Y, CTRL)
    assert [a.id for a in window.store.for_episode(0)] == [ann.id]


def test_dragging_a_span_is_one_undo_step(qtbot: Any, open_window: OpenWindow,
                                          run_dir: Path) -> None:
    window = open_window(run_dir)
    bag = window.bag
    ann = window.store.add(0, bag.start_ns + 500 * MS, bag.start_ns + 900 * MS, -0.5)
    tl = window.timeline
    y = round(tl.lane_y())
    x = round(tl.x_for(ann.start_ns + 200 * MS))
    drag(qtbot, tl.viewport(), QPoint(x, y), QPoint(x + 60, y))
    moved = window.store.get(ann.id)
    shift = round(60 * tl.time_map().ns_per_px)
    assert moved.duration_ns == ann.duration_ns
    assert abs(moved.start_ns - ann.start_ns - shift) <= 2 * tl.time_map().ns_per_px
    assert tl.span_item(ann.id).start_ns == moved.start_ns
    window.action_map['undo'].trigger()
    assert window.store.get(ann.id).start_ns == ann.start_ns
    assert tl.span_item(ann.id).start_ns == ann.start_ns


def test_double_click_edits_and_delete_removes(qtbot: Any, open_window: OpenWindow,
                                               run_dir: Path) -> None:
    window = open_window(run_dir)
    bag = window.bag
    ann = window.store.add(0, bag.start_ns + 200 * MS, bag.start_ns + 800 * MS, 1.0)
    tl = window.timeline
    qtbot.mouseDClick(tl.viewport(), LEFT, pos=QPoint(round(tl.x_for(ann.start_ns + 300 * MS)),
                                                      round(tl.lane_y())))
    dialog = window.reward_dialog
    assert dialog is not None and dialog.isVisible()
    dialog.editor.set_value(-0.3)
    dialog.editor.apply_button.click()
    assert window.store.get(ann.id).reward == pytest.approx(-0.3)
    tl.select_spans([ann.id])
    key(qtbot, window, KEY.Key_Delete)
    assert len(window.store) == 0


def test_presets_change_the_selected_span(qtbot: Any, open_window: OpenWindow,
                                          run_dir: Path) -> None:
    window = open_window(run_dir)
    bag = window.bag
    a = window.store.add(0, bag.start_ns, bag.start_ns + 100 * MS, 1.0)
    b = window.store.add(0, bag.start_ns + 200 * MS, bag.start_ns + 300 * MS, 1.0)
    window.timeline.select_spans([a.id, b.id])
    key(qtbot, window, KEY.Key_2)
    assert {window.store.get(i).reward for i in (a.id, b.id)} == {-0.1}
    window.action_map['undo'].trigger()  # both in one step
    assert {window.store.get(i).reward for i in (a.id, b.id)} == {1.0}
    window.clear_selection()
    key(qtbot, window, KEY.Key_4)  # nothing selected: nothing happens, the status says why
    assert len(window.store) == 2 and 'nothing selected' in window.info_label.text()


def test_keyboard_shortcuts_drive_playback_and_view(qtbot: Any, open_window: OpenWindow,
                                                    run_dir: Path) -> None:
    clock = FakeClock()
    window = open_window(run_dir, clock=clock)
    pb, tl, bag = window.playback, window.timeline, window.bag
    stamps = bag.tracks[ifc.JOINT_STATES].stamps_ns
    key(qtbot, window, KEY.Key_Right)
    assert pb.position_ns == int(stamps[1])  # every contract topic shares the step stamps
    key(qtbot, window, KEY.Key_End)
    assert pb.position_ns == bag.end_ns
    key(qtbot, window, KEY.Key_Left)
    assert pb.position_ns == int(stamps[-2])
    key(qtbot, window, KEY.Key_Home)
    assert pb.position_ns == bag.start_ns
    key(qtbot, window, KEY.Key_BracketRight)
    key(qtbot, window, KEY.Key_BracketRight)
    assert pb.speed == 4
    key(qtbot, window, KEY.Key_Space)
    assert pb.playing
    clock.now += 100 * MS
    pb.tick()
    assert pb.position_ns == bag.start_ns + 400 * MS
    assert '>> 4x playing' in window.speed_label.text()
    assert window.views[0].state is not None  # the arm view follows the playhead
    key(qtbot, window, KEY.Key_Space)
    assert not pb.playing
    span = tl.view_range().span_ns
    key(qtbot, window, KEY.Key_Plus)
    assert tl.view_range().span_ns < span
    start = tl.view_range().start_ns
    key(qtbot, window, KEY.Key_Right, SHIFT)
    assert tl.view_range().start_ns > start
    key(qtbot, window, KEY.Key_Minus)
    key(qtbot, window, KEY.Key_F)
    assert tl.view_range().contains(bag.start_ns) and tl.view_range().contains(bag.end_ns)
    key(qtbot, window, KEY.Key_R)
    key(qtbot, window, KEY.Key_L)
    assert pb.reverse and pb.loop
    key(qtbot, window, KEY.Key_A, CTRL)
    key(qtbot, window, KEY.Key_Escape)
    assert tl.selection() is None


def test_playback_follows_and_loops_inside_the_selection(qtbot: Any, open_window: OpenWindow,
                                                         run_dir: Path) -> None:
    clock = FakeClock()
    window = open_window(run_dir, clock=clock)
    pb, tl, bag = window.playback, window.timeline, window.bag
    lo, hi = bag.start_ns + 1000 * MS, bag.start_ns + 1200 * MS
    tl.set_selection((lo, hi))
    tl.set_view_range(ViewRange(bag.start_ns, bag.start_ns + 300 * MS))
    window.action_map['loop'].setChecked(True)
    pb.play()
    clock.now += 50 * MS
    pb.tick()
    assert pb.position_ns == lo + 50 * MS
    assert tl.view_range().contains(pb.position_ns)  # the view followed the playhead
    clock.now += 200 * MS
    pb.tick()
    assert pb.position_ns == lo + 50 * MS and pb.playing  # looped
    pb.pause()


def test_autosave_and_reopen_restore_the_annotations(qtbot: Any, open_window: OpenWindow,
                                                     run_dir: Path) -> None:
    window = open_window(run_dir)
    bag = window.bag
    ann = window.store.add(0, bag.start_ns + 100 * MS, bag.start_ns + 200 * MS, -1.0)
    path = run_dir / ANNOTATIONS_FILE
    saved = load_annotations(path)  # debounce 0 in the tests: written at once
    assert [a.id for a in saved.annotations] == [ann.id] and saved.run_id == 'run'
    window.store.update(ann.id, reward=0.25)
    window.close()
    again = open_window(run_dir)
    (back,) = again.store.all()
    assert back.id == ann.id and back.reward == 0.25
    assert again.timeline.span_item(ann.id).reward == 0.25
    assert again.table_model.rowCount() == 1
    assert json.loads(path.read_text())['format'] == 'idrrl-annotations'


def test_switching_episodes_keeps_each_ones_annotations(qtbot: Any, open_window: OpenWindow,
                                                        run_dir: Path,
                                                        wait_loaded: Callable[..., Any]) -> None:
    window = open_window(run_dir)
    first = window.store.add(0, window.bag.start_ns, window.bag.start_ns + 100 * MS, -1.0)
    ok, _ = wait_loaded(window, lambda: window.open_episode(1))
    assert ok and window.episode == 1 and window.bag.path.name == '00001'
    assert window.timeline.selected_span_ids() == [] and window.store.for_episode(1) == []
    key(qtbot, window, KEY.Key_A, CTRL)
    key(qtbot, window, KEY.Key_4)
    (second,) = window.store.for_episode(1)
    assert second.start_ns == window.bag.start_ns
    with pytest.raises(KeyError):
        window.timeline.span_item(first.id)  # episode 0's span is not on this timeline
    wait_loaded(window, lambda: window.step_episode(-1))  # PageUp's action
    assert window.episode == 0
    assert window.timeline.span_item(first.id).reward == -1.0
    assert window.table_model.rowCount() == 2
    assert '[1 ann.]' in window.episode_list.item(1).text()


def test_a_span_outside_the_episode_is_refused(open_window: OpenWindow, run_dir: Path) -> None:
    window = open_window(run_dir)
    ann = window.store.add(0, window.bag.start_ns, window.bag.start_ns + 100 * MS, 1.0)
    window.timeline.spanEdited.emit(ann.id, window.bag.start_ns, window.bag.end_ns + 10**9)
    assert window.store.get(ann.id) == ann
    assert 'outside episode 0' in window.info_label.text()


def test_a_salvaged_episode_opens_and_says_so(open_window: OpenWindow, crashed_dir: Path,
                                              wait_loaded: Callable[..., Any]) -> None:
    window = open_window(crashed_dir)
    assert window.episode_list.count() == 2
    assert '(salvage)' in window.episode_list.item(1).text()
    ok, _ = wait_loaded(window, lambda: window.open_episode(1))
    assert ok and window.bag.salvaged
    assert 'SALVAGED' in window.info_label.text()
    assert window.bag.tracks[ifc.JOINT_STATES].count > 0
    assert not (crashed_dir / '00001' / 'metadata.yaml').exists()  # nothing written to a bag


def corrupt(tmp_path: Path, good: Path) -> Path:
    bag = tmp_path / 'corrupt'
    bag.mkdir()
    mcap = next((good / '00000').glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    data[8:] = bytes(len(data) - 8)  # the magic, then zeros: no valid record
    (bag / mcap.name).write_bytes(bytes(data))
    return bag


@pytest.mark.parametrize(('make', 'says'), [
    (lambda tmp, good: tmp / 'missing', 'does not exist'),
    (lambda tmp, good: (tmp / 'empty').mkdir() or tmp / 'empty', 'empty directory'),
    (lambda tmp, good: (tmp / 'notes.txt').write_text('hello') and tmp / 'notes.txt',
     'is not a bag'),
    (lambda tmp, good: (tmp / 'notes.mcap').write_text('hello') and tmp / 'notes.mcap',
     'not an MCAP file'),
    (lambda tmp, good: (tmp / 'zero.mcap').write_bytes(b'') or tmp / 'zero.mcap', 'empty'),
    (corrupt, 'corrupt'),
])
def test_bad_paths_give_an_error_dialog(qtbot: Any, open_window: OpenWindow, tmp_path: Path,
                                        recorded_runs: dict[str, Path], make: Any,
                                        says: str, wait_loaded: Callable[..., Any]) -> None:
    bad = make(tmp_path, recorded_runs['run'])
    window = open_window(None)
    ok, message = wait_loaded(window, lambda: window.open_path(bad))
    assert not ok and str(bad) in message and says in message
    assert window.error_dialog is not None and window.error_dialog.isVisible()
    assert str(bad) in window.error_dialog.text()
    window.error_dialog.accept()
    ok, _ = wait_loaded(window, lambda: window.open_path(recorded_runs['run']))
    assert ok  # still working


def test_a_newer_annotation_file_is_refused_and_never_overwritten(
        open_window: OpenWindow, run_dir: Path) -> None:
    path = run_dir / ANNOTATIONS_FILE
    text = json.dumps({'format': 'idrrl-annotations', 'version': 2, 'run_id': 'run',
                       'revision': 1, 'annotations': []})
    path.write_text(text)
    window = open_window(run_dir)
    assert 'newer than this reader' in window.last_error
    assert window.save_label.text() == 'autosave OFF'
    window.store.add(0, window.bag.start_ns, window.bag.start_ns + MS, 1.0)
    window.close()
    assert path.read_text() == text


def test_export_writes_a_replayable_annotation_bag(open_window: OpenWindow, run_dir: Path,
                                                   tmp_path: Path) -> None:
    window = open_window(run_dir)
    window.store.add(0, window.bag.start_ns, window.bag.start_ns + MS, -1.0)
    out = tmp_path / 'exported'
    assert window.export_annotations(out)
    bag = open_path(out)
    assert isinstance(bag, EpisodeBag)
    assert bag.tracks['/reward_annotations'].count == 1
    bag.close()
    assert not window.export_annotations(out)  # never overwritten
    assert 'exists already' in window.last_error


def test_enter_and_escape_act_in_the_timeline_and_end_edits_elsewhere(
        qtbot: Any, open_window: OpenWindow, run_dir: Path) -> None:
    window = open_window(run_dir)
    bag = window.bag
    window.timeline.set_selection((bag.start_ns, bag.start_ns + 200 * MS))
    window.editor.set_value(-0.7)
    key(qtbot, window, KEY.Key_Return)  # in the timeline: the editor's value
    (ann,) = window.store.all()
    assert ann.reward == pytest.approx(-0.7)
    window.timeline.set_selection((bag.start_ns + 300 * MS, bag.start_ns + 400 * MS))
    key(qtbot, window, KEY.Key_Escape)
    assert window.timeline.selection() is None and window.timeline.selected_span_ids() == []
    # Return in a table cell editor commits the cell (it is not taken by a shortcut).
    index = window.table_model.index(0, 4)
    window.table.setCurrentIndex(index)
    window.table.edit(index)
    from PySide6.QtWidgets import QDoubleSpinBox

    editors = window.table.viewport().findChildren(QDoubleSpinBox)
    assert len(editors) == 1  # the delegate's editor of the reward cell
    editors[0].lineEdit().selectAll()
    qtbot.keyClicks(editors[0], '0.5')
    qtbot.keyClick(editors[0], KEY.Key_Return)
    qtbot.waitUntil(lambda: window.store.get(ann.id).reward == 0.5)  # the commit is queued
    assert len(window.store) == 1
