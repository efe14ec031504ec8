"""The timeline: a QGraphicsView with one row of message ticks per topic (rqt_bag style).

Layout, top to bottom: the time ruler (labelled from the bag start; drag in it to select a
time range, drag the range's edges or body to change it), the annotation lane (one
:class:`~reel_annotator.timeline_items.SpanItem` per annotation of the episode), then one
row per topic. The left column names the topics.

Mouse, right of the names:

* ruler: drag selects a range (edges and body of an existing range drag); a click sets the
  playhead and clears the range;
* lane, or anywhere in annotation mode: drag selects a range (the span to annotate);
* rows: click or drag sets the playhead (full ns resolution, no snapping);
* middle or right drag, or Shift+drag: pan; wheel: pan; Ctrl+wheel: zoom around the mouse;
  Shift+wheel: scroll the rows when there are more topics than fit;
* spans: click selects, drag moves, edges resize, double-click asks to edit.

Keys handled here (not as window shortcuts, so that they still end edits elsewhere): Enter
emits ``enterPressed`` (apply the editor's value), Escape clears the selections.

The view emits signals and never edits annotations itself: the main window turns
``spanEdited`` into a store update (one undo step per drag).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any, Protocol

import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QKeyEvent, QMouseEvent, QPainter, QResizeEvent, QWheelEvent
from PySide6.QtWidgets import QFrame, QGraphicsScene, QGraphicsView, QWidget

from reel_annotator.timeline_items import (
    BACKGROUND,
    EDGE_GRAB_PX,
    LABEL_W,
    ROW_H,
    RULER_H,
    SUBLANE_H,
    LabelsItem,
    PlayheadItem,
    RulerItem,
    SelectionItem,
    SpanItem,
    TopicRowItem,
    assign_lanes,
    lane_height,
    lane_top,
)
from reel_annotator.timemap import (
    TimeMap,
    ViewRange,
    clamp_view,
    fit_view,
    follow,
    pan,
    zoom_around,
)

# The timeline keeps room for this many topic rows at least (a bag with more scrolls them).
MAX_FIT_ROWS = 10
CLICK_SLOP_PX = 3  # a press that moves less than this is a click
WHEEL_ZOOM_PER_NOTCH = 0.8
WHEEL_PAN_PER_NOTCH = 0.1  # of the span
BUTTON_ZOOM = 0.5


class _Track(Protocol):
    name: str
    type_name: str
    stamps_ns: np.ndarray


class _Bag(Protocol):
    start_ns: int
    end_ns: int
    tracks: dict[str, _Track]


class _Span(Protocol):
    id: str
    start_ns: int
    end_ns: int
    reward: float


class TimelineView(QGraphicsView):
    """See the module docstring. All times are int nanoseconds of bag (log) time."""

    playheadMoved = Signal(object)  # int ns: the user set the playhead
    selectionChanged = Signal(object)  # (start_ns, end_ns) or None
    viewChanged = Signal(object)  # ViewRange
    spanEdited = Signal(str, object, object)  # annotation id, start_ns, end_ns
    spanEditRequested = Signal(str)  # annotation id (double-click)
    spanSelectionChanged = Signal(list)  # selected annotation ids
    selectionActivated = Signal()  # double-click inside the range selection
    enterPressed = Signal()  # Enter/Return with the focus here: apply the editor's value

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._scene = QGraphicsScene(self)
        self.setScene(self._scene)
        self.setFrameShape(QFrame.Shape.NoFrame)
        self.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.setVerticalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.setAlignment(Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop)
        self.setBackgroundBrush(BACKGROUND)
        self.setMouseTracking(True)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setRenderHint(QPainter.RenderHint.Antialiasing, False)
        self._lane_count = 1
        self._bag_range = (0, 1_000_000_000)
        self._view = ViewRange(*self._bag_range)
        self._playhead_ns = 0
        self._selection: tuple[int, int] | None = None
        self._annotation_mode = False
        self._absolute_time = False
        self._row_scroll = 0.0
        self._rows: list[TopicRowItem] = []
        self._spans: dict[str, SpanItem] = {}
        self._drag: dict[str, Any] | None = None
        self._labels = LabelsItem()
        self._ruler = RulerItem()
        self._selection_item = SelectionItem()
        self._playhead = PlayheadItem()
        for item in (self._labels, self._ruler, self._selection_item, self._playhead):
            self._scene.addItem(item)
        self._scene.selectionChanged.connect(self._on_scene_selection)
        self._update_minimum_height()
        self._relayout()

    # -- content -------------------------------------------------------------------------

    def set_bag(self, bag: _Bag | None) -> None:
        """Show a bag's topics (None clears); fits the view and puts the playhead at the
        start. Only the tracks' stamps are read."""
        for row in self._rows:
            self._scene.removeItem(row)
        self._rows = []
        self.set_spans([])
        self._selection = None
        self._row_scroll = 0.0
        if bag is None:
            self._bag_range = (0, 1_000_000_000)
        else:
            self._bag_range = (int(bag.start_ns), int(max(bag.end_ns, bag.start_ns)))
            for track in bag.tracks.values():
                row = TopicRowItem(track.name, track.type_name, track.stamps_ns,
                                   self._bag_range)
                self._scene.addItem(row)
                self._rows.append(row)
        self._playhead_ns = self._bag_range[0]
        self._view = fit_view(*self._bag_range)
        self._update_minimum_height()
        self._relayout()
        self.viewChanged.emit(self._view)
        self.selectionChanged.emit(None)

    @property
    def bag_range(self) -> tuple[int, int]:
        return self._bag_range

    @property
    def topics(self) -> list[str]:
        return [row.name for row in self._rows]

    def set_spans(self, spans: Iterable[_Span]) -> None:
        """Show exactly these annotations (items are kept for ids that stay, so a selection
        survives an edit)."""
        wanted = {s.id: s for s in spans}
        for ann_id in list(self._spans):
            if ann_id not in wanted:
                self._scene.removeItem(self._spans.pop(ann_id))
        for ann_id, span in wanted.items():
            item = self._spans.get(ann_id)
            if item is None:
                item = SpanItem(self, ann_id, span.start_ns, span.end_ns, span.reward)
                self._scene.addItem(item)
                self._spans[ann_id] = item
            else:
                item.set_values(span.start_ns, span.end_ns, span.reward)
        self._assign_lanes()

    def _assign_lanes(self) -> None:
        """Stack overlapping spans in sub-lanes (a whole-episode span no longer hides a
        fine one inside it); the lane grows and the rows move down when needed."""
        lanes = assign_lanes([(i.ann_id, i.start_ns, i.end_ns) for i in self._spans.values()])
        for ann_id, item in self._spans.items():
            item.lane = lanes[ann_id]
        count = max([1, *(lane + 1 for lane in lanes.values())])
        if count != self._lane_count:
            self._lane_count = count
            self._update_minimum_height()
            self._relayout()
        else:
            tmap = self.time_map()
            for item in self._spans.values():
                item.relayout(tmap)

    def span_item(self, ann_id: str) -> SpanItem:
        return self._spans[ann_id]

    def selected_span_ids(self) -> list[str]:
        return sorted(i for i, item in self._spans.items() if item.isSelected())

    def select_spans(self, ids: Sequence[str]) -> None:
        chosen = set(ids)
        self._scene.blockSignals(True)
        for ann_id, item in self._spans.items():
            item.setSelected(ann_id in chosen)
        self._scene.blockSignals(False)
        self._on_scene_selection()

    # -- playhead and selection -------------------------------------------------------------

    @property
    def playhead_ns(self) -> int:
        return self._playhead_ns

    def set_playhead(self, t_ns: int) -> None:
        """Move the playhead marker (no signal: the playback controller owns the time)."""
        self._playhead_ns = int(t_ns)
        self._playhead.relayout(self.time_map().stamp_to_x(self._playhead_ns),
                                self._scene_height())

    def follow_playhead(self) -> None:
        """Page the view so that the playhead is visible (the view follows playback)."""
        new = follow(self._view, self._playhead_ns)
        if new != self._view:
            self.set_view_range(new)

    def selection(self) -> tuple[int, int] | None:
        return self._selection

    def set_selection(self, span: tuple[int, int] | None) -> None:
        """Set the range selection (clipped to the bag; an empty or reversed range clears)."""
        if span is not None:
            lo, hi = sorted((int(span[0]), int(span[1])))
            lo = max(lo, self._bag_range[0])
            hi = min(hi, self._bag_range[1])
            span = (lo, hi) if hi > lo else None
        if span == self._selection:
            return
        self._selection = span
        self._relayout_selection()
        self.selectionChanged.emit(span)

    def select_all(self) -> None:
        """Select the whole episode (Ctrl+A)."""
        self.set_selection(self._bag_range)

    @property
    def annotation_mode(self) -> bool:
        return self._annotation_mode

    def set_annotation_mode(self, on: bool) -> None:
        self._annotation_mode = bool(on)
        self.viewport().setCursor(Qt.CursorShape.IBeamCursor if on
                                  else Qt.CursorShape.ArrowCursor)

    # -- time convention ---------------------------------------------------------------------

    @property
    def absolute_time(self) -> bool:
        return self._absolute_time

    def set_absolute_time(self, on: bool) -> None:
        """Label the ruler in absolute bag time (True) or episode time (False, the default:
        seconds from the bag start)."""
        self._absolute_time = bool(on)
        self._relayout()

    def label_origin_ns(self) -> int:
        """The time the ruler's labels count from: the bag start, or 0 for absolute time."""
        return 0 if self._absolute_time else self._bag_range[0]

    def ruler_labels(self) -> list[str]:
        """The labels of the ruler's major ticks as drawn now (for tests and tools)."""
        return self._ruler.labels()

    # -- view range --------------------------------------------------------------------------

    def view_range(self) -> ViewRange:
        return self._view

    def time_map(self) -> TimeMap:
        width = max(1.0, float(self.viewport().width() - LABEL_W))
        return TimeMap(self._view, width, float(LABEL_W))

    def set_view_range(self, view: ViewRange) -> None:
        """Show ``view`` (clamped to the bag and the zoom limits)."""
        view = clamp_view(view, *self._bag_range)
        if view == self._view:
            return
        self._view = view
        self._relayout()
        self.viewChanged.emit(view)

    def zoom(self, factor: float, anchor_ns: int | None = None) -> None:
        """Scale the span by ``factor`` around ``anchor_ns`` (default: the playhead if it is
        visible, else the view's centre)."""
        if anchor_ns is None:
            anchor_ns = (self._playhead_ns if self._view.contains(self._playhead_ns)
                         else self._view.start_ns + self._view.span_ns // 2)
        self.set_view_range(zoom_around(self._view, anchor_ns, factor))

    def zoom_in(self) -> None:
        self.zoom(BUTTON_ZOOM)

    def zoom_out(self) -> None:
        self.zoom(1.0 / BUTTON_ZOOM)

    def zoom_fit(self) -> None:
        self.set_view_range(fit_view(*self._bag_range))

    def pan_fraction(self, fraction: float) -> None:
        self.set_view_range(pan(self._view, round(self._view.span_ns * fraction)))

    # -- geometry helpers (also for tests that drive the mouse) ------------------------------

    def x_for(self, t_ns: int) -> float:
        return self.time_map().stamp_to_x(t_ns)

    def stamp_at(self, x: float) -> int:
        return self.time_map().x_to_stamp(x)

    def row_y(self, topic: str) -> float:
        """The y pixel of the middle of a topic's row."""
        index = self.topics.index(topic)
        return RULER_H + self.lane_height() + index * ROW_H - self._row_scroll + ROW_H / 2

    @staticmethod
    def ruler_y() -> float:
        return RULER_H / 2

    def lane_y(self, lane: int = 0) -> float:
        """The y pixel of the middle of a sub-lane of the annotation lane (0: the top)."""
        return RULER_H + lane_top(lane) + SUBLANE_H / 2

    def lane_height(self) -> float:
        """The annotation lane's height: one sub-lane per level of overlapping spans."""
        return lane_height(self._lane_count)

    @property
    def lane_count(self) -> int:
        return self._lane_count

    def row_item(self, topic: str) -> TopicRowItem:
        return self._rows[self.topics.index(topic)]

    def constrain_span(self, mode: str, start0: int, end0: int, dt: int) -> tuple[int, int]:
        """Where a span dragged by ``dt`` ns in ``mode`` ('left', 'right', 'body') ends up:
        inside the bag, start <= end."""
        lo, hi = self._bag_range
        if mode == 'body':
            dt = min(max(dt, lo - start0), hi - end0)
            return start0 + dt, end0 + dt
        if mode == 'left':
            return min(max(start0 + dt, lo), end0), end0
        return start0, max(min(end0 + dt, hi), start0)

    def span_edited(self, ann_id: str, start_ns: int, end_ns: int) -> None:
        self.spanEdited.emit(ann_id, start_ns, end_ns)

    # -- layout ------------------------------------------------------------------------------

    def _scene_height(self) -> float:
        return float(max(self.viewport().height(), RULER_H + self.lane_height()))

    def _rows_height(self) -> float:
        return len(self._rows) * ROW_H

    def _relayout(self) -> None:
        width = float(max(self.viewport().width(), LABEL_W + 1))
        height = self._scene_height()
        self._scene.setSceneRect(QRectF(0, 0, width, height))
        tmap = self.time_map()
        top = RULER_H + self.lane_height()
        max_scroll = max(0.0, self._rows_height() - (height - top))
        self._row_scroll = min(max(self._row_scroll, 0.0), max_scroll)
        labels = []
        for i, row in enumerate(self._rows):
            y = top + i * ROW_H - self._row_scroll
            visible = y + ROW_H > top and y < height
            row.setVisible(visible)
            if visible:
                row.relayout(tmap, y)
                labels.append((y, row.name, f'{len(row.stamps_ns)}'))
        self._labels.relayout(height, labels, self.lane_height())
        self._ruler.relayout(tmap, self.label_origin_ns(), self._bag_range, self.lane_height())
        for item in self._spans.values():
            item.relayout(tmap)
        self._relayout_selection()
        self._playhead.relayout(tmap.stamp_to_x(self._playhead_ns), height)

    def _relayout_selection(self) -> None:
        tmap = self.time_map()
        if self._selection is None:
            self._ruler.selection_px = None
            self._selection_item.relayout(None, None, self._scene_height())
        else:
            x0, x1 = (tmap.stamp_to_x(t) for t in self._selection)
            self._ruler.selection_px = (x0, x1)
            self._selection_item.relayout(x0, x1, self._scene_height())
        self._ruler.update()

    def _update_minimum_height(self) -> None:
        """Never less high than all rows (up to MAX_FIT_ROWS of them; more scroll), so a
        splitter or a small window cannot cut rows off."""
        rows = min(len(self._rows), MAX_FIT_ROWS)
        self.setMinimumHeight(int(RULER_H + self.lane_height() + max(rows, 2) * ROW_H + 8))

    def content_height(self) -> int:
        """Pixels needed to show every row (a layout hint for the window)."""
        return int(RULER_H + self.lane_height() + self._rows_height() + 8)

    def resizeEvent(self, event: QResizeEvent) -> None:  # Qt API
        super().resizeEvent(event)
        self._relayout()
        self.viewChanged.emit(self._view)

    # -- mouse ---------------------------------------------------------------------------------

    def _span_at(self, pos: QPointF) -> SpanItem | None:
        for item in self._scene.items(pos):
            if isinstance(item, SpanItem):
                return item
        return None

    def mousePressEvent(self, event: QMouseEvent) -> None:
        pos = self.mapToScene(event.position().toPoint())
        x, y = pos.x(), pos.y()
        button = event.button()
        shift = bool(event.modifiers() & Qt.KeyboardModifier.ShiftModifier)
        self.setFocus()
        if button == Qt.MouseButton.LeftButton and self._span_at(pos) is not None:
            super().mousePressEvent(event)  # the span item handles select/move/resize
            return
        if x < LABEL_W:
            return
        if button in (Qt.MouseButton.MiddleButton, Qt.MouseButton.RightButton) or (
                button == Qt.MouseButton.LeftButton and shift):
            self._drag = {'mode': 'pan', 'x': x, 'view': self._view}
            self.viewport().setCursor(Qt.CursorShape.ClosedHandCursor)
            return
        if button != Qt.MouseButton.LeftButton:
            return
        if not (event.modifiers() & Qt.KeyboardModifier.ControlModifier):
            self._scene.clearSelection()
        t = self.stamp_at(x)
        if y < RULER_H:
            self._drag = {'mode': self._ruler_grab(x), 'x': x, 't': t, 'moved': False,
                          'sel': self._selection}
        elif y < RULER_H + self.lane_height() or self._annotation_mode:
            self._drag = {'mode': 'new', 'x': x, 't': t, 'moved': False, 'sel': None,
                          'click_sets_playhead': y >= RULER_H + self.lane_height()}
        else:
            self._drag = {'mode': 'scrub', 'x': x}
            self._user_playhead(t)

    def _ruler_grab(self, x: float) -> str:
        if self._selection is None:
            return 'new'
        x0, x1 = (self.x_for(t) for t in self._selection)
        if abs(x - x0) <= EDGE_GRAB_PX:
            return 'left'
        if abs(x - x1) <= EDGE_GRAB_PX:
            return 'right'
        if x0 < x < x1:
            return 'body'
        return 'new'

    def mouseMoveEvent(self, event: QMouseEvent) -> None:
        drag = self._drag
        if drag is None:
            super().mouseMoveEvent(event)
            return
        x = self.mapToScene(event.position().toPoint()).x()
        mode = drag['mode']
        if mode == 'pan':
            dt = self.time_map().px_to_duration(x - drag['x'])
            self.set_view_range(pan(drag['view'], -dt))
            # Pan is relative to where the press started in the *original* view.
            return
        if mode == 'scrub':
            self._user_playhead(self.stamp_at(x))
            return
        if abs(x - drag['x']) >= CLICK_SLOP_PX:
            drag['moved'] = True
        if not drag['moved']:
            return
        t = self.stamp_at(x)
        if mode == 'new':
            self.set_selection((drag['t'], t))
        elif drag['sel'] is not None:
            lo, hi = drag['sel']
            dt = t - drag['t']
            start, end = self.constrain_span(mode, lo, hi, dt)
            self.set_selection((start, end))

    def mouseReleaseEvent(self, event: QMouseEvent) -> None:
        drag, self._drag = self._drag, None
        if drag is None:
            super().mouseReleaseEvent(event)
            return
        self.viewport().setCursor(Qt.CursorShape.IBeamCursor if self._annotation_mode
                                  else Qt.CursorShape.ArrowCursor)
        if drag['mode'] in ('pan', 'scrub') or drag.get('moved'):
            return
        # A click (no drag): in the ruler it sets the playhead and clears the selection
        # unless it hit the selection's body; in annotation mode over the rows it sets the
        # playhead.
        if drag['mode'] == 'new':
            self.set_selection(None)
        if drag['mode'] in ('new', 'body'):
            self._user_playhead(drag['t'])

    def mouseDoubleClickEvent(self, event: QMouseEvent) -> None:
        pos = self.mapToScene(event.position().toPoint())
        if self._span_at(pos) is not None:
            super().mouseDoubleClickEvent(event)
            return
        t = self.stamp_at(pos.x())
        if self._selection is not None and self._selection[0] <= t <= self._selection[1]:
            self.selectionActivated.emit()

    def wheelEvent(self, event: QWheelEvent) -> None:
        notches = event.angleDelta().y() / 120.0 or event.angleDelta().x() / 120.0
        if notches == 0:
            return
        mods = event.modifiers()
        x = self.mapToScene(event.position().toPoint()).x()
        if mods & Qt.KeyboardModifier.ControlModifier:
            anchor = self.stamp_at(max(x, float(LABEL_W)))
            self.zoom(WHEEL_ZOOM_PER_NOTCH ** notches, anchor)
        elif mods & Qt.KeyboardModifier.ShiftModifier:
            self._row_scroll -= notches * ROW_H * 2
            self._relayout()
        else:
            self.pan_fraction(-notches * WHEEL_PAN_PER_NOTCH)
        event.accept()

    def keyPressEvent(self, event: QKeyEvent) -> None:
        if event.key() in (Qt.Key.Key_Return, Qt.Key.Key_Enter):
            self.enterPressed.emit()
        elif event.key() == Qt.Key.Key_Escape:
            self.set_selection(None)
            self.select_spans([])
        else:
            super().keyPressEvent(event)
            return
        event.accept()

    def _user_playhead(self, t_ns: int) -> None:
        lo, hi = self._bag_range
        t_ns = min(max(int(t_ns), lo), hi)
        self.set_playhead(t_ns)
        self.playheadMoved.emit(t_ns)

    def _on_scene_selection(self) -> None:
        self.spanSelectionChanged.emit(self.selected_span_ids())
