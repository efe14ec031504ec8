"""The timeline widget: tick decimation, range selection, spans and zoom, by API and mouse."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QPointF, Qt
from PySide6.QtGui import QWheelEvent
from PySide6.QtWidgets import QApplication

from reel_annotator.timeline import TimelineView
from reel_annotator.timeline_items import LABEL_W, occupied_runs
from reel_annotator.timemap import TimeMap, ViewRange

MS = 1_000_000
S = 1_000_000_000
T0 = 1_700_000_000_000_000_000  # wall-clock bag times
LEFT = Qt.MouseButton.LeftButton


def fake_bag(duration_ns: int = 10 * S, start_ns: int = T0) -> SimpleNamespace:
    rng = np.random.default_rng(7)
    tracks = {}
    for name, count in (('/joint_states', 1000), ('/ball/odom', 1000), ('/episode/events', 2)):
        stamps = np.sort(start_ns + rng.integers(0, duration_ns + 1, count)).astype(np.int64)
        stamps[0], stamps[-1] = start_ns, start_ns + duration_ns
        tracks[name] = SimpleNamespace(name=name, type_name=f'pkg/msg/{name[1:3]}',
                                       stamps_ns=stamps)
    return SimpleNamespace(start_ns=start_ns, end_ns=start_ns + duration_ns, tracks=tracks)


@pytest.fixture
def timeline(qtbot: Any) -> TimelineView:
    view = TimelineView()
    qtbot.addWidget(view)
    view.resize(LABEL_W + 1000, 200)
    view.show()
    qtbot.waitExposed(view)
    view.set_bag(fake_bag())
    return view


def pt(x: float, y: float) -> QPoint:
    return QPoint(round(x), round(y))


def drag(qtbot: Any, view: TimelineView, x0: float, y0: float, x1: float, y1: float,
         button: Qt.MouseButton = LEFT,
         modifier: Qt.KeyboardModifier = Qt.KeyboardModifier.NoModifier) -> None:
    vp = view.viewport()
    qtbot.mousePress(vp, button, modifier, pt(x0, y0))
    steps = 4
    for k in range(1, steps + 1):
        qtbot.mouseMove(vp, pt(x0 + (x1 - x0) * k / steps, y0 + (y1 - y0) * k / steps))
    qtbot.mouseRelease(vp, button, modifier, pt(x1, y1))


# -- decimation ------------------------------------------------------------------------------

def brute_force_columns(stamps: np.ndarray, tmap: TimeMap) -> set[int]:
    width = int(tmap.width_px)
    cols = set()
    for t in stamps.tolist():
        for c in range(width):
            lo = tmap.view.start_ns + (c * tmap.view.span_ns) // width
            hi = tmap.view.start_ns + ((c + 1) * tmap.view.span_ns) // width
            if lo <= t < hi:
                cols.add(c)
    return cols


@pytest.mark.parametrize(('span', 'offset'), [(10 * S, 0), (1 * S, 3 * S), (20 * MS, 5 * S),
                                              (30 * S, -10 * S)])
def test_occupied_columns_match_a_brute_force_count(span: int, offset: int) -> None:
    rng = np.random.default_rng(1)
    stamps = np.sort(T0 + rng.integers(0, 10 * S, 300)).astype(np.int64)
    tmap = TimeMap(ViewRange(T0 + offset, T0 + offset + span), 200.0, 0.0)
    first, end = occupied_runs(stamps, tmap)
    got = {c for a, b in zip(first.tolist(), end.tolist(), strict=True) for c in range(a, b)}
    assert got == brute_force_columns(stamps, tmap)
    assert all(b > a for a, b in zip(first, end, strict=True))


def test_a_million_messages_decimate_to_at_most_one_mark_per_column() -> None:
    stamps = T0 + np.arange(1_000_000, dtype=np.int64) * 2 * MS  # 2000 s at 500 Hz
    whole = TimeMap(ViewRange(T0, T0 + 2000 * S), 1000.0)
    first, end = occupied_runs(stamps, whole)
    assert list(zip(first.tolist(), end.tolist(), strict=True)) == [(0, 1000)]  # one block
    zoomed = TimeMap(ViewRange(T0, T0 + 100 * MS), 1000.0)  # 50 messages, 20 px apart
    first, end = occupied_runs(stamps, zoomed)
    assert len(first) == 50 and np.all(end - first == 1)
    assert np.all(np.diff(first) == 20)


def test_rows_hold_the_decimated_runs_of_their_topic(timeline: TimelineView) -> None:
    row = timeline.row_item('/joint_states')
    expected = occupied_runs(row.stamps_ns, timeline.time_map())
    assert all(np.array_equal(a, b) for a, b in zip(row.runs, expected, strict=True))
    timeline.zoom(0.01)
    expected = occupied_runs(row.stamps_ns, timeline.time_map())
    assert all(np.array_equal(a, b) for a, b in zip(row.runs, expected, strict=True))
    assert timeline.topics == ['/joint_states', '/ball/odom', '/episode/events']


# -- view range ----------------------------------------------------------------------------

def test_zoom_fit_pan_and_limits(timeline: TimelineView) -> None:
    view = timeline.view_range()
    assert view.start_ns < T0 and view.end_ns > T0 + 10 * S
    timeline.zoom_in()
    assert timeline.view_range().span_ns == pytest.approx(view.span_ns / 2, abs=2)
    timeline.pan_fraction(0.05)
    for _ in range(40):
        timeline.zoom_in()
    assert timeline.view_range().span_ns == 1 * MS  # the narrowest view
    timeline.zoom_fit()
    assert timeline.view_range() == view
    for _ in range(10):
        timeline.zoom_out()
    assert timeline.view_range() == view  # never wider than the bag plus margins


def test_ctrl_wheel_zooms_around_the_mouse(timeline: TimelineView) -> None:
    x = LABEL_W + 300.0
    before = timeline.stamp_at(x)
    event = QWheelEvent(QPointF(x, 100), QPointF(x, 100), QPoint(0, 0), QPoint(0, 120),
                        Qt.MouseButton.NoButton, Qt.KeyboardModifier.ControlModifier,
                        Qt.ScrollPhase.NoScrollPhase, False)
    span = timeline.view_range().span_ns
    QApplication.sendEvent(timeline.viewport(), event)
    assert timeline.view_range().span_ns < span
    assert abs(timeline.stamp_at(x) - before) <= timeline.time_map().ns_per_px


def test_middle_drag_pans(qtbot: Any, timeline: TimelineView) -> None:
    timeline.zoom(0.2)
    before = timeline.view_range()
    drag(qtbot, timeline, LABEL_W + 600, 120, LABEL_W + 400, 120,
         button=Qt.MouseButton.MiddleButton)
    after = timeline.view_range()
    assert after.span_ns == before.span_ns
    assert after.start_ns - before.start_ns == pytest.approx(
        200 * timeline.time_map().ns_per_px, rel=0.02)


def test_follow_pages_to_the_playhead(timeline: TimelineView) -> None:
    timeline.set_view_range(ViewRange(T0, T0 + S))
    timeline.set_playhead(T0 + 5 * S)
    timeline.follow_playhead()
    assert timeline.view_range().contains(T0 + 5 * S)


# -- playhead and selection by mouse -------------------------------------------------------------

def test_click_in_the_rows_sets_the_playhead_at_full_resolution(qtbot: Any,
                                                                timeline: TimelineView) -> None:
    x = LABEL_W + 333
    with qtbot.waitSignal(timeline.playheadMoved) as blocker:
        qtbot.mouseClick(timeline.viewport(), LEFT, pos=pt(x, timeline.row_y('/ball/odom')))
    t = blocker.args[0]
    assert t == timeline.stamp_at(x) == timeline.playhead_ns
    assert t % S != 0  # not snapped to seconds (rqt_bag #175)


def test_drag_in_the_ruler_selects_a_range(qtbot: Any, timeline: TimelineView) -> None:
    x0, x1 = LABEL_W + 200, LABEL_W + 500
    drag(qtbot, timeline, x0, timeline.ruler_y(), x1, timeline.ruler_y())
    assert timeline.selection() == (timeline.stamp_at(x0), timeline.stamp_at(x1))
    # A plain click in the ruler clears it and sets the playhead there.
    qtbot.mouseClick(timeline.viewport(), LEFT, pos=pt(LABEL_W + 800, timeline.ruler_y()))
    assert timeline.selection() is None
    assert timeline.playhead_ns == timeline.stamp_at(LABEL_W + 800)


def test_selection_edges_and_body_drag(qtbot: Any, timeline: TimelineView) -> None:
    lo, hi = T0 + 2 * S, T0 + 4 * S
    timeline.set_selection((lo, hi))
    ns_px = timeline.time_map().ns_per_px
    y = timeline.ruler_y()
    x_hi = timeline.x_for(hi)
    drag(qtbot, timeline, x_hi, y, x_hi + 100, y)  # right edge
    s0, s1 = timeline.selection()
    assert s0 == lo and s1 - hi == pytest.approx(100 * ns_px, abs=2 * ns_px)
    x_lo = timeline.x_for(s0)
    drag(qtbot, timeline, x_lo, y, x_lo - 50, y)  # left edge
    s0b, s1b = timeline.selection()
    assert s1b == s1 and lo - s0b == pytest.approx(50 * ns_px, abs=2 * ns_px)
    mid = (timeline.x_for(s0b) + timeline.x_for(s1b)) / 2
    drag(qtbot, timeline, mid, y, mid + 80, y)  # body: moves, keeps the length
    s0c, s1c = timeline.selection()
    assert s1c - s0c == s1b - s0b and s0c > s0b


def test_a_50_ms_span_is_selectable_at_high_zoom(qtbot: Any, timeline: TimelineView) -> None:
    timeline.set_view_range(ViewRange(T0 + 3 * S, T0 + 3 * S + 400 * MS))  # 0.4 ms per px
    x0 = timeline.x_for(T0 + 3100 * MS)
    x1 = timeline.x_for(T0 + 3150 * MS)
    assert x1 - x0 == pytest.approx(125, abs=1)  # 50 ms is 125 pixels wide
    drag(qtbot, timeline, x0, timeline.lane_y(), x1, timeline.lane_y())  # the annotation lane
    s0, s1 = timeline.selection()
    tol = timeline.time_map().ns_per_px
    assert abs(s0 - (T0 + 3100 * MS)) <= tol and abs(s1 - (T0 + 3150 * MS)) <= tol
    assert abs((s1 - s0) - 50 * MS) <= 2 * tol


def test_annotation_mode_drag_over_rows_selects(qtbot: Any, timeline: TimelineView) -> None:
    y = timeline.row_y('/joint_states')
    timeline.set_annotation_mode(True)
    drag(qtbot, timeline, LABEL_W + 100, y, LABEL_W + 250, y)
    assert timeline.selection() == (timeline.stamp_at(LABEL_W + 100),
                                    timeline.stamp_at(LABEL_W + 250))
    timeline.set_annotation_mode(False)
    timeline.set_selection(None)
    drag(qtbot, timeline, LABEL_W + 100, y, LABEL_W + 250, y)  # normal mode: scrubs
    assert timeline.selection() is None
    assert timeline.playhead_ns == timeline.stamp_at(LABEL_W + 250)


def test_select_all_is_the_whole_bag(timeline: TimelineView) -> None:
    timeline.select_all()
    assert timeline.selection() == (T0, T0 + 10 * S)
    timeline.set_selection((T0 - 5 * S, T0 + S))  # clipped to the bag
    assert timeline.selection() == (T0, T0 + S)
    timeline.set_selection((T0 + S, T0 + S))  # empty: cleared
    assert timeline.selection() is None


# -- spans ---------------------------------------------------------------------------------------

def span(ann_id: str, start: int, end: int, reward: float) -> SimpleNamespace:
    return SimpleNamespace(id=ann_id, start_ns=start, end_ns=end, reward=reward)


def test_spans_move_resize_and_edit_by_mouse(qtbot: Any, timeline: TimelineView) -> None:
    timeline.set_spans([span('a', T0 + 2 * S, T0 + 4 * S, -1.0),
                        span('b', T0 + 6 * S, T0 + 7 * S, 0.5)])
    edits: list[tuple[str, int, int]] = []
    timeline.spanEdited.connect(lambda i, s, e: edits.append((i, s, e)))
    ns_px = timeline.time_map().ns_per_px
    y = timeline.lane_y()
    mid = timeline.x_for(T0 + 3 * S)
    drag(qtbot, timeline, mid, y, mid + 100, y)  # move the body
    (ann_id, s0, s1), = edits
    assert ann_id == 'a' and s1 - s0 == 2 * S
    assert s0 - (T0 + 2 * S) == pytest.approx(100 * ns_px, abs=2 * ns_px)
    assert timeline.selected_span_ids() == ['a']
    edits.clear()
    x_right = timeline.x_for(T0 + 7 * S)
    drag(qtbot, timeline, x_right - 1, y, x_right + 50, y)  # resize b's end
    (ann_id, b0, b1), = edits
    assert ann_id == 'b' and b0 == T0 + 6 * S
    assert b1 - (T0 + 7 * S) == pytest.approx(51 * ns_px, abs=3 * ns_px)
    with qtbot.waitSignal(timeline.spanEditRequested) as blocker:
        qtbot.mouseDClick(timeline.viewport(), LEFT, pos=pt(timeline.x_for(T0 + 6500 * MS), y))
    assert blocker.args == ['b']


def test_a_span_cannot_be_dragged_out_of_the_bag(qtbot: Any, timeline: TimelineView) -> None:
    timeline.set_spans([span('a', T0 + 1 * S, T0 + 2 * S, 1.0)])
    edits: list[tuple[str, int, int]] = []
    timeline.spanEdited.connect(lambda i, s, e: edits.append((i, s, e)))
    x = timeline.x_for(T0 + 1500 * MS)
    drag(qtbot, timeline, x, timeline.lane_y(), LABEL_W - 100, timeline.lane_y())
    assert edits == [('a', T0, T0 + S)]


def test_set_spans_keeps_items_and_selection(timeline: TimelineView) -> None:
    timeline.set_spans([span('a', T0, T0 + S, 1.0), span('b', T0 + S, T0 + 2 * S, 1.0)])
    item = timeline.span_item('a')
    timeline.select_spans(['a'])
    timeline.set_spans([span('a', T0, T0 + 3 * S, -1.0)])
    assert timeline.span_item('a') is item and item.reward == -1.0
    assert timeline.selected_span_ids() == ['a']
    with pytest.raises(KeyError):
        timeline.span_item('b')
