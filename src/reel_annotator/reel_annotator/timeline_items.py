"""The graphics items of the timeline (see :mod:`reel_annotator.timeline` for the layout).

Scene coordinates are viewport pixels: the timeline never transforms its scene, it
re-positions items from its :class:`~reel_annotator.timemap.TimeMap` whenever the view range
changes. Dense message ticks are one cached painted item per topic row
(:class:`TopicRowItem`); the things a user edits (annotation spans) are real items
(:class:`SpanItem`).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from PySide6.QtCore import QLineF, QPointF, QRectF, Qt
from PySide6.QtGui import QBrush, QColor, QFont, QPainter, QPen, QPolygonF
from PySide6.QtWidgets import (
    QGraphicsItem,
    QGraphicsSceneHoverEvent,
    QGraphicsSceneMouseEvent,
    QStyleOptionGraphicsItem,
    QWidget,
)

from reel_annotator.timemap import Tick, TimeMap, format_offset, ruler_ticks

if TYPE_CHECKING:
    from reel_annotator.timeline import TimelineView

LABEL_W = 190  # topic-name column
RULER_H = 30
LANE_H = 26  # the annotation lane under the ruler, with one sub-lane
SUBLANE_H = 20  # the pitch of the sub-lanes overlapping spans are stacked in
MAX_LANES = 6  # more levels of overlap share the last sub-lane
ROW_H = 20
EDGE_GRAB_PX = 5  # how close to a span edge a press resizes instead of moving
MIN_MAJOR_PX = 90.0  # the narrowest spacing of labelled ruler ticks
MIN_LABEL_STEP_NS = 1_000_000  # labels have at least milliseconds (a 1 ms step's decimals)

BACKGROUND = QColor('#fbfbfb')
RULER_BG = QColor('#ececec')
LANE_BG = QColor('#f3f3f7')
OUTSIDE_BAG = QColor(0, 0, 0, 28)
SELECTION_FILL = QColor(60, 120, 220, 45)
SELECTION_EDGE = QColor(40, 90, 200)
PLAYHEAD = QColor('#d01c1c')
POSITIVE = QColor(30, 150, 60)
NEGATIVE = QColor(200, 40, 40)


def type_colour(type_name: str) -> QColor:
    """A stable, readable colour per message type (the same type, the same colour)."""
    hue = zlib.crc32(type_name.encode()) % 360
    return QColor.fromHsv(hue, 150, 170)


def reward_colour(reward: float, alpha: int = 255) -> QColor:
    base = POSITIVE if reward > 0 else NEGATIVE if reward < 0 else QColor(120, 120, 120)
    colour = QColor(base)
    colour.setAlpha(alpha)
    return colour


def lane_height(count: int) -> float:
    """The annotation lane's height with ``count`` sub-lanes (1: :data:`LANE_H`)."""
    return float(LANE_H + (max(1, min(count, MAX_LANES)) - 1) * SUBLANE_H)


def lane_top(lane: int) -> float:
    """The top of sub-lane ``lane`` below the ruler."""
    return 3.0 + min(max(lane, 0), MAX_LANES - 1) * SUBLANE_H


def assign_lanes(spans: list[tuple[str, int, int]]) -> dict[str, int]:
    """Sub-lanes ``{id: lane}`` for spans ``(id, start_ns, end_ns)`` so that no two spans of
    one lane overlap (spans that only touch may share one).

    Longer spans go first at equal starts, so a span that contains others is on top (lane 0)
    and the ones inside it below; each span takes the topmost free lane. Beyond
    :data:`MAX_LANES` levels spans share the last lane.
    """
    lane_ends: list[int] = []
    lanes: dict[str, int] = {}
    for ann_id, start, end in sorted(spans, key=lambda s: (s[1], -s[2], s[0])):
        free = [k for k, lane_end in enumerate(lane_ends) if start >= lane_end]
        if free:
            lane = free[0]
        elif len(lane_ends) < MAX_LANES:
            lane = len(lane_ends)
            lane_ends.append(end)
        else:
            lane = MAX_LANES - 1
        lane_ends[lane] = max(lane_ends[lane], end)
        lanes[ann_id] = lane
    return lanes


def occupied_runs(stamps_ns: np.ndarray, tmap: TimeMap) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-column runs ``(first, end)`` (end exclusive) holding at least one message.

    Column ``c`` covers bag times ``[e_c, e_c+1)`` with ``e_c = x_to_stamp(x0 + c)``; one
    ``np.searchsorted`` of the ``width + 1`` edges into the sorted stamps counts every
    column, so the cost depends on the width, not on the number of messages.
    """
    width = max(1, int(tmap.width_px))
    view = tmap.view
    cols = np.arange(width + 1, dtype=np.int64)
    if view.span_ns < (2**62) // (width + 1):
        edges = view.start_ns + (cols * view.span_ns) // width
    else:  # spans of decades: float edges are fine at that scale
        edges = (view.start_ns + cols.astype(np.float64) * (view.span_ns / width)).astype(
            np.int64)
    idx = np.searchsorted(stamps_ns, edges, side='left')
    occupied = np.diff(idx) > 0
    change = np.diff(np.concatenate(([False], occupied, [False])).astype(np.int8))
    return np.flatnonzero(change == 1), np.flatnonzero(change == -1)


class TopicRowItem(QGraphicsItem):
    """One topic's message ticks, decimated to one mark per occupied pixel column.

    Cached as a device pixmap: a moving playhead only blits it; it is re-rendered when the
    view range changes (:meth:`relayout`).
    """

    def __init__(self, name: str, type_name: str, stamps_ns: np.ndarray,
                 bag_range: tuple[int, int]) -> None:
        super().__init__()
        self.name = name
        self.type_name = type_name
        self.stamps_ns = stamps_ns
        self.bag_range = bag_range
        self.colour = type_colour(type_name)
        self._rect = QRectF()
        self._runs: tuple[np.ndarray, np.ndarray] = (np.empty(0, int), np.empty(0, int))
        self._tmap: TimeMap | None = None
        self.setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)
        self.setAcceptedMouseButtons(Qt.MouseButton.NoButton)

    def relayout(self, tmap: TimeMap, y: float) -> None:
        self.prepareGeometryChange()
        self._tmap = tmap
        self._rect = QRectF(tmap.x0_px, y, tmap.width_px, ROW_H)
        self._runs = occupied_runs(self.stamps_ns, tmap)
        self.update()

    @property
    def runs(self) -> tuple[np.ndarray, np.ndarray]:
        return self._runs

    def boundingRect(self) -> QRectF:  # Qt API
        return self._rect

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem,
              widget: QWidget | None = None) -> None:
        if self._tmap is None:
            return
        rect = self._rect
        tmap = self._tmap
        x_bag0 = max(rect.left(), tmap.stamp_to_x(self.bag_range[0]))
        x_bag1 = min(rect.right(), tmap.stamp_to_x(self.bag_range[1]))
        if x_bag0 > rect.left():
            painter.fillRect(QRectF(rect.left(), rect.top(), x_bag0 - rect.left(),
                                    rect.height()), OUTSIDE_BAG)
        if x_bag1 < rect.right():
            painter.fillRect(QRectF(x_bag1, rect.top(), rect.right() - x_bag1, rect.height()),
                             OUTSIDE_BAG)
        painter.setPen(QPen(QColor(0, 0, 0, 25), 0))
        painter.drawLine(QLineF(rect.left(), rect.bottom() - 0.5, rect.right(),
                                rect.bottom() - 0.5))
        first, end = self._runs
        top = rect.top() + 3
        height = rect.height() - 6
        for c0, c1 in zip(first.tolist(), end.tolist(), strict=True):
            painter.fillRect(QRectF(rect.left() + c0, top, max(1, c1 - c0), height),
                             self.colour)


class LabelsItem(QGraphicsItem):
    """Topic names and message counts in the left column (also covers scrolled rows)."""

    def __init__(self) -> None:
        super().__init__()
        self._rect = QRectF()
        self._rows: list[tuple[float, str, str]] = []
        self._lane_h = float(LANE_H)
        self.setZValue(5)
        self.setAcceptedMouseButtons(Qt.MouseButton.NoButton)
        # Blitted from a pixmap when something over it moves; redrawn on relayout().
        self.setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)

    def relayout(self, height: float, rows: list[tuple[float, str, str]],
                 lane_h: float = LANE_H) -> None:
        self.prepareGeometryChange()
        self._rect = QRectF(0, 0, LABEL_W, height)
        self._rows = rows
        self._lane_h = lane_h
        self.update()

    def boundingRect(self) -> QRectF:
        return self._rect

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem,
              widget: QWidget | None = None) -> None:
        painter.fillRect(self._rect, RULER_BG)
        painter.setPen(QColor(60, 60, 60))
        font = QFont(painter.font())
        font.setPointSizeF(8.5)
        painter.setFont(font)
        painter.drawText(QRectF(6, 0, LABEL_W - 12, RULER_H),
                         Qt.AlignmentFlag.AlignVCenter | Qt.AlignmentFlag.AlignLeft, 'time')
        painter.drawText(QRectF(6, RULER_H, LABEL_W - 12, self._lane_h),
                         Qt.AlignmentFlag.AlignVCenter | Qt.AlignmentFlag.AlignLeft,
                         'annotations')
        metrics = painter.fontMetrics()
        for y, name, count in self._rows:
            if y + ROW_H < RULER_H + self._lane_h:
                continue
            box = QRectF(6, y, LABEL_W - 12, ROW_H)
            room = int(box.width() - metrics.horizontalAdvance(count) - 8)
            shown = metrics.elidedText(name, Qt.TextElideMode.ElideMiddle, max(room, 10))
            painter.drawText(box, Qt.AlignmentFlag.AlignVCenter | Qt.AlignmentFlag.AlignLeft,
                             shown)
            painter.drawText(box, Qt.AlignmentFlag.AlignVCenter | Qt.AlignmentFlag.AlignRight,
                             count)
        painter.setPen(QColor(0, 0, 0, 60))
        painter.drawLine(QLineF(LABEL_W - 0.5, 0, LABEL_W - 0.5, self._rect.height()))


class RulerItem(QGraphicsItem):
    """The time ruler (ticks labelled from the bag start), with the range selection."""

    def __init__(self) -> None:
        super().__init__()
        self._rect = QRectF()
        self._tmap: TimeMap | None = None
        self._origin_ns = 0
        self._bag = (0, 0)
        self._lane_h = float(LANE_H)
        self.selection_px: tuple[float, float] | None = None
        self.setZValue(4)
        self.setAcceptedMouseButtons(Qt.MouseButton.NoButton)  # the view handles the ruler
        # The playhead crosses the ruler on every move: without a cache each frame re-ran
        # paint() in full (tick layout, every label: ~0.6 ms of a 6 ms scrub frame). Cached
        # as a device pixmap it is blitted; relayout() and update() (the selection) redraw.
        self.setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)

    def relayout(self, tmap: TimeMap, origin_ns: int, bag: tuple[int, int],
                 lane_h: float = LANE_H) -> None:
        self.prepareGeometryChange()
        self._tmap = tmap
        self._origin_ns = origin_ns
        self._bag = bag
        self._lane_h = lane_h
        self._rect = QRectF(tmap.x0_px, 0, tmap.width_px, RULER_H + lane_h)
        self.update()

    def boundingRect(self) -> QRectF:
        return self._rect

    def ticks(self, text_width: Callable[[str], float] | None = None) -> list[Tick]:
        """The ruler's ticks; major ones at least as far apart as their longest label
        (``text_width``: pixels of a text, default 6 per character) plus a gap."""
        tmap = self._tmap
        if tmap is None:
            return []
        width = text_width or (lambda text: 6.0 * len(text))
        widest = max(width(format_offset(t - self._origin_ns, MIN_LABEL_STEP_NS))
                     for t in (tmap.view.start_ns, tmap.view.end_ns))
        spacing = max(MIN_MAJOR_PX, widest + 16.0)
        ticks = ruler_ticks(tmap, self._origin_ns, spacing)
        # A finer step has longer labels (more decimals): widen once if they need it.
        longest = max((width(t.label) for t in ticks if t.major), default=0.0)
        if longest + 16.0 > spacing:
            ticks = ruler_ticks(tmap, self._origin_ns, longest + 16.0)
        return ticks

    def labels(self) -> list[str]:
        return [t.label for t in self.ticks() if t.major]

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem,
              widget: QWidget | None = None) -> None:
        tmap = self._tmap
        if tmap is None:
            return
        rect = self._rect
        painter.fillRect(QRectF(rect.left(), 0, rect.width(), RULER_H), RULER_BG)
        painter.fillRect(QRectF(rect.left(), RULER_H, rect.width(), self._lane_h), LANE_BG)
        x0 = max(rect.left(), tmap.stamp_to_x(self._bag[0]))
        x1 = min(rect.right(), tmap.stamp_to_x(self._bag[1]))
        if x0 > rect.left():
            painter.fillRect(QRectF(rect.left(), 0, x0 - rect.left(), rect.height()),
                             OUTSIDE_BAG)
        if x1 < rect.right():
            painter.fillRect(QRectF(x1, 0, rect.right() - x1, rect.height()), OUTSIDE_BAG)
        if self.selection_px is not None:
            s0, s1 = self.selection_px
            band = QRectF(s0, 0, max(1.0, s1 - s0), RULER_H)
            painter.fillRect(band, SELECTION_FILL.darker(110))
            painter.setPen(QPen(SELECTION_EDGE, 2))
            painter.drawLine(QLineF(s0, 0, s0, RULER_H))
            painter.drawLine(QLineF(s1, 0, s1, RULER_H))
        font = QFont(painter.font())
        font.setPointSizeF(8.0)
        painter.setFont(font)
        for tick in self.ticks(painter.fontMetrics().horizontalAdvance):
            x = tmap.stamp_to_x(tick.t_ns)
            painter.setPen(QPen(QColor(70, 70, 70) if tick.major else QColor(150, 150, 150), 0))
            length = 10 if tick.major else 4
            painter.drawLine(QLineF(x, RULER_H - length, x, RULER_H))
            if tick.major:
                painter.drawText(QPointF(x + 3, 12), tick.label)
        painter.setPen(QPen(QColor(0, 0, 0, 60), 0))
        painter.drawLine(QLineF(rect.left(), RULER_H - 0.5, rect.right(), RULER_H - 0.5))
        painter.drawLine(QLineF(rect.left(), RULER_H + self._lane_h - 0.5, rect.right(),
                                RULER_H + self._lane_h - 0.5))


class SelectionItem(QGraphicsItem):
    """The range selection as a translucent band over the lane and the topic rows."""

    def __init__(self) -> None:
        super().__init__()
        self._rect = QRectF()
        self.setZValue(2)
        self.setAcceptedMouseButtons(Qt.MouseButton.NoButton)
        self.setVisible(False)

    def relayout(self, x0: float | None, x1: float | None, height: float) -> None:
        self.prepareGeometryChange()
        if x0 is None or x1 is None:
            self.setVisible(False)
            self._rect = QRectF()
            return
        self._rect = QRectF(x0, RULER_H, max(1.0, x1 - x0), height - RULER_H)
        self.setVisible(True)
        self.update()

    def boundingRect(self) -> QRectF:
        return self._rect.adjusted(-1, 0, 1, 0)

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem,
              widget: QWidget | None = None) -> None:
        painter.fillRect(self._rect, SELECTION_FILL)
        painter.setPen(QPen(SELECTION_EDGE, 0, Qt.PenStyle.DashLine))
        painter.drawLine(QLineF(self._rect.left(), self._rect.top(), self._rect.left(),
                                self._rect.bottom()))
        painter.drawLine(QLineF(self._rect.right(), self._rect.top(), self._rect.right(),
                                self._rect.bottom()))


class PlayheadItem(QGraphicsItem):
    """A vertical line at the playhead over everything, with a marker in the ruler."""

    def __init__(self) -> None:
        super().__init__()
        self._height = 0.0
        self.setZValue(10)
        self.setAcceptedMouseButtons(Qt.MouseButton.NoButton)

    def relayout(self, x: float, height: float) -> None:
        if height != self._height:
            self.prepareGeometryChange()
            self._height = height
        self.setPos(x, 0.0)

    def boundingRect(self) -> QRectF:
        return QRectF(-6, 0, 12, self._height)

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem,
              widget: QWidget | None = None) -> None:
        painter.setPen(QPen(PLAYHEAD, 0))
        painter.drawLine(QLineF(0, 0, 0, self._height))
        painter.setBrush(QBrush(PLAYHEAD))
        painter.drawPolygon(QPolygonF([QPointF(-5, 0), QPointF(5, 0), QPointF(0, 8)]))


class SpanItem(QGraphicsItem):
    """One annotation in the lane: select (click), move (drag the body), resize (drag an
    edge), edit (double-click). Changes go to the timeline on release, never to the store
    directly, so one drag is one undo step."""

    def __init__(self, timeline: TimelineView, ann_id: str, start_ns: int, end_ns: int,
                 reward: float) -> None:
        super().__init__()
        self.timeline = timeline
        self.ann_id = ann_id
        self.start_ns = start_ns
        self.end_ns = end_ns
        self.reward = reward
        self._rect = QRectF()
        self._drag: tuple[str, float, int, int] | None = None  # mode, press x, start, end
        self._moved = False
        self.lane = 0  # the sub-lane (the timeline assigns it)
        self.setZValue(6)
        self.setFlag(QGraphicsItem.GraphicsItemFlag.ItemIsSelectable, True)
        self.setAcceptHoverEvents(True)
        self.setToolTip(self._tooltip())

    def _tooltip(self) -> str:
        return f'reward {self.reward:+g}; double-click to edit, drag to move, edges resize'

    def set_values(self, start_ns: int, end_ns: int, reward: float) -> None:
        self.start_ns, self.end_ns, self.reward = start_ns, end_ns, reward
        self.setToolTip(self._tooltip())

    def relayout(self, tmap: TimeMap) -> None:
        self.prepareGeometryChange()
        x0 = tmap.stamp_to_x(self.start_ns)
        x1 = tmap.stamp_to_x(self.end_ns)
        if x1 - x0 < 3.0:  # a span of a few ns stays visible and grabbable
            mid = 0.5 * (x0 + x1)
            x0, x1 = mid - 1.5, mid + 1.5
        self._rect = QRectF(x0, RULER_H + lane_top(self.lane), x1 - x0, SUBLANE_H - 2)
        self.update()

    def boundingRect(self) -> QRectF:
        return self._rect.adjusted(-1, -1, 1, 1)

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem,
              widget: QWidget | None = None) -> None:
        fill = reward_colour(self.reward, 150)
        edge = reward_colour(self.reward).darker(130)
        if self.isSelected():
            painter.setPen(QPen(QColor(20, 20, 20), 2))
        else:
            painter.setPen(QPen(edge, 1))
        painter.setBrush(fill)
        painter.drawRoundedRect(self._rect, 3, 3)
        if self._rect.width() > 28:
            painter.setPen(QColor(255, 255, 255))
            font = QFont(painter.font())
            font.setPointSizeF(8.0)
            font.setBold(True)
            painter.setFont(font)
            painter.drawText(self._rect, Qt.AlignmentFlag.AlignCenter, f'{self.reward:+g}')

    def grab_mode(self, x: float) -> str:
        """'left', 'right' (resize) or 'body' (move) for a press at scene x."""
        if abs(x - self._rect.left()) <= EDGE_GRAB_PX and self._rect.width() > 2 * EDGE_GRAB_PX:
            return 'left'
        if abs(x - self._rect.right()) <= EDGE_GRAB_PX:
            return 'right'
        if abs(x - self._rect.left()) <= EDGE_GRAB_PX:
            return 'left'
        return 'body'

    def hoverMoveEvent(self, event: QGraphicsSceneHoverEvent) -> None:
        mode = self.grab_mode(event.scenePos().x())
        self.setCursor(Qt.CursorShape.SizeHorCursor if mode != 'body'
                       else Qt.CursorShape.OpenHandCursor)
        super().hoverMoveEvent(event)

    def mousePressEvent(self, event: QGraphicsSceneMouseEvent) -> None:
        if event.button() != Qt.MouseButton.LeftButton:
            event.ignore()
            return
        super().mousePressEvent(event)  # selection (Ctrl+click toggles)
        self._drag = (self.grab_mode(event.scenePos().x()), event.scenePos().x(),
                      self.start_ns, self.end_ns)
        self._moved = False
        event.accept()

    def mouseMoveEvent(self, event: QGraphicsSceneMouseEvent) -> None:
        if self._drag is None:
            return
        mode, x_press, start0, end0 = self._drag
        dt = self.timeline.time_map().px_to_duration(event.scenePos().x() - x_press)
        start, end = self.timeline.constrain_span(mode, start0, end0, dt)
        if (start, end) != (self.start_ns, self.end_ns):
            self._moved = True
            self.start_ns, self.end_ns = start, end
            self.relayout(self.timeline.time_map())

    def mouseReleaseEvent(self, event: QGraphicsSceneMouseEvent) -> None:
        drag, self._drag = self._drag, None
        super().mouseReleaseEvent(event)
        if drag is not None and self._moved:
            self.timeline.span_edited(self.ann_id, self.start_ns, self.end_ns)

    def mouseDoubleClickEvent(self, event: QGraphicsSceneMouseEvent) -> None:
        self.timeline.spanEditRequested.emit(self.ann_id)
        event.accept()

