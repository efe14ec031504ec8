"""The reward graph under the timeline (Fig 5.2 c): domain reward, return, human feedback.

Two rows sharing one time axis with the timeline above them (same visible range; the left
axis is as wide as the timeline's topic-name column, so a time sits at the same x in both):

* reward: ``/reward`` vector.x per step (the domain reward; the axis fits the typical
  rewards and marks rare outliers such as the arm's -1000 fall on its edge), with the
  annotation spans as shaded bands coloured by sign and labelled with their reward;
* return: the running return of the episode (C's ``series('/reward')['return']``).

A click sets the playhead. The series is computed by the bag loader in its worker thread
(decoding every /reward message), never here.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QLineF, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QPainter, QPen
from PySide6.QtWidgets import QGraphicsItem, QWidget

from reel_annotator.time_axis import TimeAxis
from reel_annotator.timeline_items import LABEL_W, reward_colour
from reel_annotator.timemap import ViewRange

PLAYHEAD_PEN = pg.mkPen('#d01c1c', width=1)
LABEL_MIN_PX = 24.0  # a span narrower than this on screen gets no reward label
MAX_LABELS = 60  # labels drawn at once (the widest visible spans)


class SpanBands(pg.GraphicsObject):
    """Every annotation span of the episode as one item: shaded bands over the row's whole
    height, coloured by the reward's sign, with their edges.

    One ``LinearRegionItem`` and one ``TextItem`` per span (what this replaced) cost 4 ms
    each to create and 0.2 ms each per repaint: 0.4 s to add a span to an episode of 100,
    and the reel refused to shade more than 100. Here a repaint draws only the spans in view,
    as one ``drawRects`` call per colour (``bench/reward_bands.py`` measures both).
    """

    def __init__(self) -> None:
        super().__init__()
        self.setZValue(-10)
        # The playhead moving over the bands repaints them: blit from a pixmap instead.
        self.setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)
        self.x0 = np.zeros(0)
        self.x1 = np.zeros(0)
        self.reward = np.zeros(0)
        self._max_len = 0.0

    def count(self) -> int:
        return int(self.x0.size)

    def set_spans(self, x0: np.ndarray, x1: np.ndarray, reward: np.ndarray) -> None:
        """The spans, in seconds on the plot's x axis (sorted here by start)."""
        order = np.argsort(x0, kind='stable')
        self.prepareGeometryChange()
        self.x0, self.x1, self.reward = x0[order], np.maximum(x1[order], x0[order]), reward[order]
        self._max_len = float((self.x1 - self.x0).max()) if self.x0.size else 0.0
        self.update()

    def visible(self, lo: float, hi: float, min_width: float = 0.0) -> np.ndarray:
        """Indices of the spans overlapping [lo, hi] whose visible part is at least
        ``min_width`` wide, widest first."""
        if self.x0.size == 0:
            return np.zeros(0, dtype=np.int64)
        # Spans start before hi; those starting before lo - the longest span end before lo.
        first = int(np.searchsorted(self.x0, lo - self._max_len, side='left'))
        last = int(np.searchsorted(self.x0, hi, side='right'))
        idx = np.arange(first, last)
        width = np.minimum(self.x1[idx], hi) - np.maximum(self.x0[idx], lo)
        keep = (self.x1[idx] >= lo) & (width >= min_width)
        idx, width = idx[keep], width[keep]
        return idx[np.argsort(-width, kind='stable')]

    def boundingRect(self) -> QRectF:  # Qt API
        vb = self.getViewBox()
        if self.x0.size == 0 or vb is None:
            return QRectF()
        (_, _), (y0, y1) = vb.viewRange()
        lo, hi = float(self.x0[0]), float(self.x1.max())
        return QRectF(lo, y0, max(hi - lo, 1e-9), y1 - y0)

    def viewRangeChanged(self) -> None:  # pyqtgraph API
        self.prepareGeometryChange()
        super().viewRangeChanged()

    def paint(self, painter: QPainter, *args: Any) -> None:
        vb = self.getViewBox()
        if self.x0.size == 0 or vb is None:
            return
        (x0, x1), (y0, y1) = vb.viewRange()
        idx = self.visible(x0, x1)
        if idx.size == 0:
            return
        sign = np.sign(self.reward[idx])
        for value in (-1.0, 0.0, 1.0):
            mine = idx[sign == value]
            if mine.size == 0:
                continue
            colour_of = reward_colour(value)
            fill = QColor(colour_of)
            fill.setAlpha(60)
            edge = QPen(QColor(colour_of.red(), colour_of.green(), colour_of.blue(), 160))
            edge.setCosmetic(True)
            painter.setPen(Qt.PenStyle.NoPen)
            painter.setBrush(fill)
            painter.drawRects([QRectF(a, y0, max(b - a, 0.0), y1 - y0)
                               for a, b in zip(self.x0[mine], self.x1[mine], strict=True)])
            painter.setPen(edge)
            painter.drawLines([QLineF(a, y0, a, y1) for a in self.x0[mine]]
                              + [QLineF(b, y0, b, y1) for b in self.x1[mine]])


class PlayheadLine(pg.GraphicsObject):
    """The playhead in one plot row: a vertical line at ``x`` across the view (drawn as
    ``pg.InfiniteLine(angle=90)`` drew it, which this replaces).

    Moving an ``InfiniteLine`` recomputed its bounding rect from the view and told its view
    box that its bounds had changed, which re-ran the return row's y auto-range on every
    frame although the line is added with ``ignoreBounds``: ~1 ms of a 6 ms scrub frame.
    Here a move is a plain ``setPos`` (no geometry-change notifications), and the bounding
    rect is recomputed only when the view changes.
    """

    def __init__(self, pen: Any) -> None:
        super().__init__()
        self._pen = pg.mkPen(pen)
        self._rect: QRectF | None = None
        # No itemChange round trips (and no informViewBoundsChanged) on every setPos.
        self.setFlag(QGraphicsItem.GraphicsItemFlag.ItemSendsGeometryChanges, False)

    def set_value(self, x: float) -> None:
        self.setPos(float(x), 0.0)

    def value(self) -> float:
        return float(self.pos().x())

    def viewRangeChanged(self) -> None:  # pyqtgraph API
        self.prepareGeometryChange()
        self._rect = None

    def viewTransformChanged(self) -> None:  # pyqtgraph API
        self.prepareGeometryChange()
        self._rect = None

    def boundingRect(self) -> QRectF:  # Qt API
        if self._rect is None:
            vb = self.getViewBox()
            if vb is None:
                return QRectF()
            (_, _), (y0, y1) = vb.viewRange()
            # A few pixels wide, in data units, so that the 1 px line is always repainted.
            px = self.pixelWidth() or 1e-9
            self._rect = QRectF(-2.0 * px, y0, 4.0 * px, y1 - y0)
        return self._rect

    def paint(self, painter: QPainter, *args: Any) -> None:
        rect = self.boundingRect()
        painter.setPen(self._pen)
        painter.drawLine(QLineF(0.0, rect.top(), 0.0, rect.bottom()))


class RewardPlot(pg.GraphicsLayoutWidget):
    """See the module docstring. Times on the x axis are seconds from the bag start,
    labelled by :class:`~reel_annotator.time_axis.TimeAxis` in the reel's time convention."""

    playheadRequested = Signal(object)  # int ns

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setBackground('w')
        self.ci.layout.setContentsMargins(0, 2, 0, 0)
        self.ci.layout.setSpacing(0)
        self._origin_ns = 0
        self.time_axis = TimeAxis()
        self.reward_plot = self.addPlot(row=0, col=0)
        self.return_plot = self.addPlot(row=1, col=0, axisItems={'bottom': self.time_axis})
        for plot, label in ((self.reward_plot, 'reward'), (self.return_plot, 'return')):
            plot.setMenuEnabled(False)
            plot.setMouseEnabled(x=False, y=False)
            plot.hideButtons()
            plot.showGrid(x=False, y=True, alpha=0.15)
            plot.getAxis('left').setWidth(LABEL_W)
            plot.setLabel('left', label)
            plot.layout.setContentsMargins(0, 0, 0, 0)
            plot.getViewBox().setDefaultPadding(0.0)
            plot.getAxis('left').setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)
        self.return_plot.setXLink(self.reward_plot)
        self.reward_plot.hideAxis('bottom')
        self.reward_curve = self.reward_plot.plot([], [], pen=pg.mkPen('#4060a0', width=1),
                                                  symbol=None)
        self.return_curve = self.return_plot.plot([], [], pen=pg.mkPen('#207040', width=1))
        for curve in (self.reward_curve, self.return_curve):
            curve.setClipToView(True)
            curve.setDownsampling(auto=True, method='peak')
            # A moving playhead repaints the plot under it: blit the curves from a pixmap
            # instead of re-stroking thousands of segments every frame.
            curve.curve.setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)
        self._playheads: list[PlayheadLine] = []
        for plot in (self.reward_plot, self.return_plot):
            line = PlayheadLine(PLAYHEAD_PEN)
            plot.addItem(line, ignoreBounds=True)
            self._playheads.append(line)
        self.bands = SpanBands()
        self.reward_plot.addItem(self.bands, ignoreBounds=True)
        self._labels: list[pg.TextItem] = []
        self._outliers: list[Any] = []
        self._outlier_text: list[str] = []
        self.note = pg.TextItem('', color='#808080', anchor=(0, 0))
        self.reward_plot.addItem(self.note, ignoreBounds=True)
        self.scene().sigMouseClicked.connect(self._on_click)
        self.setMinimumHeight(120)

    # -- content -------------------------------------------------------------------------

    def set_series(self, origin_ns: int, series: dict[str, np.ndarray] | None,
                   note: str = '') -> None:
        """Plot ``series`` (columns 'stamp_ns', 'reward', 'return'; None: nothing to plot,
        ``note`` says why)."""
        self._origin_ns = int(origin_ns)
        self.time_axis.set_origin(self._origin_ns)
        if series is None or 'reward' not in series or len(series['stamp_ns']) == 0:
            self.reward_curve.setData([], [])
            self.return_curve.setData([], [])
            self._fit_reward_axis(np.zeros(0), np.zeros(0))
            self.note.setText(note or 'no /reward in this bag')
            return
        x = (np.asarray(series['stamp_ns'], dtype=np.int64) - self._origin_ns) / 1e9
        reward = np.asarray(series['reward'], dtype=np.float64)
        self.reward_curve.setData(x, reward)
        self.return_curve.setData(x, np.asarray(series['return'], dtype=np.float64))
        self._fit_reward_axis(x, reward)
        self.note.setText('   '.join([note, *self._outlier_text]).strip())

    def _fit_reward_axis(self, x: np.ndarray, reward: np.ndarray) -> None:
        """Scale the reward row to the typical rewards, not to a rare huge one.

        The arm's reward is +1 per step and -1000 for the fall: on a linear axis fitted to
        both, the +1 steps vanish. Rewards outside the 1st..99th percentile band (widened to
        at least -1.5..1.5) are drawn as triangles on the row's edge; the note names their
        values (one text, not a label per point: labels re-render on every view change).
        """
        for item in self._outliers:
            self.reward_plot.removeItem(item)
        self._outliers = []
        self._outlier_text = []
        finite = reward[np.isfinite(reward)]
        if finite.size == 0:
            return
        lo_q, hi_q = np.percentile(finite, [1.0, 99.0])
        lo, hi = min(-1.5, float(lo_q)), max(1.5, float(hi_q))
        pad = 0.15 * (hi - lo)
        lo, hi = lo - pad, hi + pad
        self.reward_plot.setYRange(lo, hi, padding=0.0)
        for below, edge, symbol in ((True, lo, 't'), (False, hi, 't1')):  # down, up
            mask = (reward < lo) if below else (reward > hi)
            if not mask.any():
                continue
            xs = x[mask]
            marks = pg.ScatterPlotItem(xs, np.full(xs.shape, edge + (0.04 if below else -0.04)
                                                   * (hi - lo)), symbol=symbol, size=10,
                                       brush=pg.mkBrush('#c03030'), pen=None)
            self.reward_plot.addItem(marks, ignoreBounds=True)
            self._outliers.append(marks)
            values = sorted(set(reward[mask].tolist()))
            shown = ', '.join(f'{v:g}' for v in values[:4]) + (' ...' if len(values) > 4 else '')
            arrow = '\u25bc' if below else '\u25b2'
            self._outlier_text.append(f'{arrow} {shown} ({int(mask.sum())}x, off the axis)')

    def set_annotations(self, spans: Iterable[Any]) -> None:
        """Shade each annotation's span (objects with start_ns, end_ns, reward)."""
        spans = list(spans)
        self.bands.set_spans(
            np.array([(s.start_ns - self._origin_ns) / 1e9 for s in spans], dtype=np.float64),
            np.array([(s.end_ns - self._origin_ns) / 1e9 for s in spans], dtype=np.float64),
            np.array([s.reward for s in spans], dtype=np.float64))
        self._place_labels()

    def band_count(self) -> int:
        return self.bands.count()

    def label_texts(self) -> list[str]:
        """The reward labels shown now (only over spans wide enough on screen for one)."""
        return [label.toPlainText() for label in self._labels if label.isVisible()]

    # -- shared axis and playhead ---------------------------------------------------------------

    def set_view_range(self, view: ViewRange) -> None:
        self.reward_plot.setXRange((view.start_ns - self._origin_ns) / 1e9,
                                   (view.end_ns - self._origin_ns) / 1e9, padding=0.0)
        self._place_labels()

    def set_absolute_time(self, on: bool) -> None:
        """Label the time axis in absolute bag time (True) or episode time."""
        self.time_axis.set_absolute(on)

    def time_labels(self) -> list[str]:
        """The time axis's tick labels for the current range (what it draws)."""
        axis = self.time_axis
        lo, hi = self.x_range_s()
        size = max(1.0, float(axis.geometry().width()))
        labels = []
        for spacing, values in axis.tickValues(lo, hi, size):
            labels.extend(axis.tickStrings(values, axis.scale, spacing))
        return labels

    def x_range_s(self) -> tuple[float, float]:
        lo, hi = self.reward_plot.getViewBox().viewRange()[0]
        return float(lo), float(hi)

    def set_playhead(self, t_ns: int) -> None:
        x = (int(t_ns) - self._origin_ns) / 1e9
        for line in self._playheads:
            line.set_value(x)

    def playhead_s(self) -> float:
        return float(self._playheads[0].value())

    def _place_labels(self) -> None:
        """Label the visible spans at least :data:`LABEL_MIN_PX` wide, at most
        :data:`MAX_LABELS` of them (the widest), from a pool of reused text items."""
        vb = self.reward_plot.getViewBox()
        (x0, x1), (_, y1) = vb.viewRange()
        self.note.setPos(x0, y1)
        px_per_s = max(1.0, vb.width()) / max(x1 - x0, 1e-12)
        chosen = self.bands.visible(x0, x1, min_width=LABEL_MIN_PX / px_per_s)
        chosen = chosen[:MAX_LABELS]
        while len(self._labels) < len(chosen):
            label = pg.TextItem('', anchor=(0.5, 0))
            self.reward_plot.addItem(label, ignoreBounds=True)
            self._labels.append(label)
        for label, k in zip(self._labels, chosen, strict=False):
            reward = float(self.bands.reward[k])
            label.setText(f'{reward:+g}', color=reward_colour(reward))
            left, right = max(self.bands.x0[k], x0), min(self.bands.x1[k], x1)
            label.setPos((left + right) / 2, y1)
            label.setVisible(True)
        for label in self._labels[len(chosen):]:
            label.setVisible(False)

    def _on_click(self, event: Any) -> None:
        for plot in (self.reward_plot, self.return_plot):
            vb = plot.getViewBox()
            if vb.sceneBoundingRect().contains(event.scenePos()):
                x = vb.mapSceneToView(event.scenePos()).x()
                self.playheadRequested.emit(self._origin_ns + round(x * 1e9))
                return
