"""The state plots: fields of several topics at once, decoded off the GUI thread (see
:mod:`reel_annotator.views`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from PySide6.QtCore import Qt, QTimer
from PySide6.QtGui import (
    QColor,
    QPainterPath,
    QPen,
)
from PySide6.QtWidgets import (
    QGraphicsPathItem,
    QLabel,
    QSplitter,
    QVBoxLayout,
    QWidget,
)

from reel_annotator.timemap import format_seconds
from reel_annotator.views import LazyView, ShowAware

# The state plots show this much bag time around the playhead (the whole of a shorter bag),
# SAMPLES_PER_PX samples per pixel of the plot's width per topic (within MIN_SAMPLES and
# PLOT_MAX_SAMPLES; every 2nd, 4th, ... message beyond), and draw at most MAX_CURVES of the
# ticked fields.
PLOT_SPAN_NS = 20 * 10**9
PLOT_MAX_SAMPLES = 2048
MIN_SAMPLES = 256
SAMPLES_PER_PX = 2
MAX_CURVES = 24
# The plot moves on when the playhead comes this close (a fraction of the window) to an edge.
PAGE_MARGIN = 1 / 8
LEFT_AXIS_PX = 52
PLOT_GRID_ALPHA = 0.2
# Pages are shown at most this often (a playhead jumping every frame would otherwise make the
# plot repaint everything every frame for pages nobody can read).
PAGE_MIN_INTERVAL_S = 0.1
# A jump of the playhead is decoded once it has rested this long (see StatePlotView._render).
JUMP_DEBOUNCE_S = 0.08
CURVE_COLOURS = ('#1f77b4', '#d62728', '#2ca02c', '#ff7f0e', '#9467bd', '#8c564b',
                 '#e377c2', '#17becf', '#7f7f7f', '#bcbd22', '#393b79', '#e7969c')


def curve_colour(n: int) -> str:
    """The ``n``-th curve colour (``'#rrggbb'``; distinct for the first 12, then repeating)."""
    return CURVE_COLOURS[n % len(CURVE_COLOURS)]


def nice_step(span: float) -> float:
    """The 1, 2 or 5 times a power of ten nearest above ``span`` (> 0)."""
    power = 10.0 ** math.floor(math.log10(span))
    return next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= span * (1 - 1e-12))


def steady_y_range(data: tuple[float, float] | None, current: tuple[float, float] | None
                   ) -> tuple[float, float]:
    """The y range for values spanning ``data``: ``current`` while the values fit in it and
    fill at least half of it (the axis stays put from page to page), else the values'
    range widened to multiples of a round step (a quarter of it, about)."""
    if data is None:
        return current if current is not None else (-1.0, 1.0)
    low, high = data
    if current is not None and current[0] <= low and high <= current[1] and (
            high - low) >= 0.5 * (current[1] - current[0]):
        return current
    span = high - low
    if span <= 1e-12 * max(1.0, abs(low)):
        span = max(abs(low), 1.0)
    step = nice_step(span / 4)
    out = (math.floor(low / step) * step, math.ceil(high / step) * step)
    if out[1] - out[0] < step * 1.5:  # values on a step boundary: a little room
        out = (out[0] - step / 2, out[1] + step / 2)
    return out


@dataclass(frozen=True)
class PlotPage:
    """A decoded window ready for the GUI thread: the samples, a painter path per field
    (built in the decoding thread; ``QPainterPath`` is a value type, safe to hand over) and
    the y range of the values (None if all are NaN)."""

    result: Any
    paths: dict[tuple[str, str], Any]
    y_range: tuple[float, float] | None

    @property
    def generation(self) -> int:
        return int(self.result.generation)

    @property
    def window(self) -> tuple[int, int]:
        return int(self.result.t0_ns), int(self.result.t1_ns)


def plot_page(result: Any) -> PlotPage:
    """The :class:`PlotPage` of a :class:`~reel_annotator.state_fields.WindowResult` (runs
    in the decoding thread: no widget, only value types)."""
    from pyqtgraph.functions import arrayToQPath

    paths: dict[tuple[str, str], Any] = {}
    low, high = math.inf, -math.inf
    for topic, series in result.series.items():
        for key, column in series.columns.items():
            paths[(topic, key)] = arrayToQPath(series.x_s, column, connect='finite')
            finite = column[np.isfinite(column)]
            if finite.size:
                low, high = min(low, float(finite.min())), max(high, float(finite.max()))
    return PlotPage(result, paths, (low, high) if low <= high else None)


class StatePlotView(LazyView):
    """Ticked fields of several topics over a window of bag time, a cursor at the playhead.

    The picker (:class:`reel_annotator.field_picker.FieldPicker`, beside the plot) lists
    every topic's fields by name (:mod:`reel_annotator.state_fields`: joints by name, other
    types by field path) and is the legend (each drawn field shows its curve's colour).
    At first the ball's x and y and the joint positions are ticked (else a few fields of the
    first topic); what is ticked is remembered per topic and type (:attr:`remembered`) for
    the views of later bags in this process.

    Windows: the plot shows ``span_ns`` of bag time (the whole bag if it is shorter) and
    moves on when the playhead comes within an eighth of its width of an edge: centred on
    the playhead after a jump, the playhead an eighth in after a small step forward (play,
    drag), so that playing pages every 3/4 of a window. While playing forward, the next
    window is asked for once the playhead passes the middle, and shown when it is due. A
    jump is asked for once the playhead has rested :data:`JUMP_DEBOUNCE_S` (a fast scrub
    decodes only where it stops), and pages are shown at most every
    :data:`PAGE_MIN_INTERVAL_S`.

    Threading: the data come from a worker thread (:mod:`reel_annotator.decode_worker`):
    the GUI thread submits a :class:`~reel_annotator.state_fields.WindowRequest` with the
    next ``generation``; the worker decodes (the latest request only) and builds the curves'
    paths (:func:`plot_page`); a result of an older generation is dropped
    (``stale_dropped``); the GUI thread only sets paths and ranges. The fields are read by
    the worker too, from each topic's first message, when the view is first shown.
    :meth:`close` (or destroying the widget) stops the worker before the bag is closed;
    nothing it decodes afterwards reaches the view.
    """

    title = 'State plots'
    remembered: ClassVar[dict[tuple[str, str], tuple[str, ...]]] = {}
    """(topic, type) -> the ticked field keys, for the life of the process."""

    def __init__(self, bag: Any) -> None:
        super().__init__(bag)
        import pyqtgraph as pg

        from reel_annotator.decode_worker import ResultBridge, ensure_gui_thread_gc
        from reel_annotator.field_picker import FieldPicker
        from reel_annotator.state_fields import WindowDecoder
        from reel_annotator.time_axis import TimeAxis

        ensure_gui_thread_gc()
        self.span_ns = PLOT_SPAN_NS
        self.max_samples = PLOT_MAX_SAMPLES
        self._widget = ShowAware(self.refresh)
        layout = QVBoxLayout(self._widget)
        layout.setContentsMargins(2, 2, 2, 2)
        self.time_axis = TimeAxis()
        self.time_axis.set_origin(getattr(bag, 'start_ns', 0))
        self.plot = pg.PlotWidget(background='w', axisItems={'bottom': self.time_axis})
        if PLOT_GRID_ALPHA > 0:
            self.plot.showGrid(x=True, y=True, alpha=PLOT_GRID_ALPHA)
        # A fixed width: tick labels of another width would re-lay the plot out on a page.
        self.plot.getAxis('left').setWidth(LEFT_AXIS_PX)
        # No "x1e-3" label games: an SI prefix check re-lays the axis label out on every
        # range change (~1 ms a page).
        self.plot.getAxis('left').enableAutoSIPrefix(False)
        for name in ('left', 'bottom'):
            # One level of ticks and labels: the axes' Python redraw is most of what a page
            # costs the GUI thread (the second level measured ~30% of it).
            self.plot.getAxis(name).setStyle(maxTickLevel=1, maxTextLevel=1)
        self.viewbox = self.plot.getPlotItem().getViewBox()
        self.viewbox.disableAutoRange()
        self.cursor = pg.InfiniteLine(angle=90, pen=pg.mkPen('#d01c1c'))
        self.plot.addItem(self.cursor, ignoreBounds=True)
        self.picker = FieldPicker()
        self.splitter = QSplitter(Qt.Orientation.Horizontal)
        self.splitter.addWidget(self.plot)
        self.splitter.addWidget(self.picker)
        self.splitter.setStretchFactor(0, 3)
        self.splitter.setStretchFactor(1, 2)
        self.splitter.setChildrenCollapsible(False)
        self.note = QLabel('')
        self.note.setWordWrap(True)
        layout.addWidget(self.splitter, 1)
        layout.addWidget(self.note)
        self.catalog: dict[str, Any] | None = None
        self.generation = 0
        self.window: tuple[int, int] | None = None  # on screen, or asked for to be
        self.shown: Any = None  # the WindowResult on screen
        self.y_range: tuple[float, float] | None = None
        self.stale_dropped = 0
        self.curves: dict[tuple[str, str], QGraphicsPathItem] = {}
        self._colours: dict[tuple[str, str], int] = {}
        self._next: tuple[int, int] | None = None  # the window asked for ahead
        self._ready: PlotPage | None = None  # its page, arrived before it is due
        self._last_t: int | None = None
        self._ticked: list[Any] = []  # the picker's ticked fields (asking it costs 0.5 ms)
        self._deferred: PlotPage | None = None  # the latest page, shown after a pause
        self._last_apply_s = -math.inf
        self._apply_timer = QTimer(self._widget)
        self._apply_timer.setSingleShot(True)
        self._apply_timer.timeout.connect(self._apply_deferred)
        self._wanted: tuple[int, tuple[int, int]] | None = None  # generation, window
        self._debounce_timer = QTimer(self._widget)
        self._debounce_timer.setSingleShot(True)
        self._debounce_timer.timeout.connect(self._submit_wanted)
        self._catalog_requested = False
        self._closed = False
        self._decoder = WindowDecoder(bag, finish=plot_page)
        self._bridge = ResultBridge(self._on_result)
        # A widget destroyed without close() (its owner dropped it) stops the worker too.
        self._widget.destroyed.connect(self._bridge.shutdown)
        self.picker.selectionChanged.connect(self._on_selection)

    @classmethod
    def accepts(cls, bag: Any) -> bool:
        return bool(getattr(bag, 'tracks', None))

    def widget(self) -> QWidget:
        return self._widget

    @property
    def worker(self) -> Any:
        """The decoding thread's handle (None until the view was first shown)."""
        return self._bridge.worker

    def _submit(self, job: Any) -> None:
        worker = self._bridge.worker
        if worker is None:
            # The job function is the decoder's (Qt-free, it holds only the bag): the thread
            # must never hold the last reference to anything of Qt's.
            worker = self._bridge.start(self._decoder.run, name='reel-state-plots')
        worker.submit(job)

    def close(self) -> None:
        """Stop the worker (a decode in progress is abandoned; its result never arrives)."""
        self._closed = True
        self._bridge.shutdown()

    # -- windows -------------------------------------------------------------------------------

    def window_for(self, t_ns: int, lead: float = 0.5) -> tuple[int, int]:
        """The window for playhead ``t_ns`` (at ``lead`` of its width), inside the bag."""
        from reel_annotator.state_fields import window_at

        return window_at(t_ns, int(self.bag.start_ns), int(self.bag.end_ns), self.span_ns,
                         lead)

    def _suits(self, window: tuple[int, int], t_ns: int) -> bool:
        from reel_annotator.state_fields import window_suits

        return window_suits(window, t_ns, int(self.bag.start_ns), int(self.bag.end_ns),
                            PAGE_MARGIN)

    def _render(self, t_ns: int) -> None:
        self.cursor.setValue((t_ns - self.bag.start_ns) / 1e9)
        last, self._last_t = self._last_t, t_ns
        if self._closed:
            return
        if self.catalog is None:
            if not self._catalog_requested:
                from reel_annotator.state_fields import CatalogRequest

                self._catalog_requested = True
                self.note.setText('reading the fields of the topics ...')
                self._submit(CatalogRequest())
            return
        if not self.drawn():
            return
        # A small step forward is playing or dragging: the playhead goes on that way.
        forward = last is not None and 0 < t_ns - last < self.span_ns // 4
        window = self.window
        if window is not None and self._suits(window, t_ns):
            ahead = window[1] < self.bag.end_ns and t_ns > (window[0] + window[1]) // 2
            if forward and ahead and self._next is None and self.shown is not None and \
                    (self.shown.t0_ns, self.shown.t1_ns) == window:
                # The window after this one, asked for now, shown when it is due.
                self._next = self.window_for(window[1] - round(self.span_ns * PAGE_MARGIN),
                                             PAGE_MARGIN)
                self._request(self._next)
            return
        if self._next is not None and self._suits(self._next, t_ns):
            self.window, self._next = self._next, None
            if self._ready is not None:
                page, self._ready = self._ready, None
                self._apply(page)
            return  # else its page is on the way (it is the latest request)
        self._next = self._ready = None
        self.window = self.window_for(t_ns, PAGE_MARGIN if forward else 0.5)
        # A jump is asked for once the playhead has rested a moment: while it jumps every
        # frame (a fast scrub) only the last window matters, and decoding the others would
        # only take the GIL from the GUI thread.
        self._request(self.window, debounce=not forward)

    def drawn(self) -> list[Any]:
        """The ticked fields that get a curve (the first :data:`MAX_CURVES`)."""
        return self._ticked[:MAX_CURVES]

    def _request(self, window: tuple[int, int], debounce: bool = False) -> None:
        """Ask the worker for ``window`` (a new generation: whatever is on the way is stale
        from now on); with ``debounce`` only after :data:`JUMP_DEBOUNCE_S` without another
        request."""
        self.generation += 1
        self._wanted = (self.generation, window)
        if debounce and JUMP_DEBOUNCE_S > 0:
            self._debounce_timer.start(max(1, round(JUMP_DEBOUNCE_S * 1000)))
            return
        self._debounce_timer.stop()
        self._submit_wanted()

    def _submit_wanted(self) -> None:
        from reel_annotator.state_fields import WindowRequest

        wanted, self._wanted = self._wanted, None
        if wanted is None or wanted[0] != self.generation or self._closed:
            return
        generation, window = wanted
        by_topic: dict[str, list[Any]] = {}
        for spec in self.drawn():
            by_topic.setdefault(spec.topic, []).append(spec)
        if by_topic:
            self._submit(WindowRequest(generation, window[0], window[1],
                                       tuple((t, tuple(s)) for t, s in by_topic.items()),
                                       self.samples_wanted()))

    def samples_wanted(self) -> int:
        """Samples per topic to ask for: two per pixel of the plot's width, at most
        ``max_samples`` (more cost decoding and painting and show nothing more)."""
        width = int(self.viewbox.width())
        if width <= 0:
            return self.max_samples
        return max(MIN_SAMPLES, min(self.max_samples, SAMPLES_PER_PX * width))

    # -- the picker ----------------------------------------------------------------------------

    def _initial_selection(self, catalog: dict[str, Any]) -> list[tuple[str, str]]:
        from reel_annotator.state_fields import default_selection

        known = [t for t, e in catalog.items() if (t, e.type_name) in self.remembered]
        if not known:
            return [(f.topic, f.key) for f in default_selection(catalog)]
        out: list[tuple[str, str]] = []
        for topic in known:
            keys = set(catalog[topic].by_key())
            out += [(topic, k) for k in self.remembered[(topic, catalog[topic].type_name)]
                    if k in keys]
        return out

    def _on_selection(self) -> None:
        if self._closed or self.catalog is None:
            return
        ticked = self._ticked = self.picker.selected()
        for topic, entry in self.catalog.items():
            if entry.fields:
                self.remembered[(topic, entry.type_name)] = tuple(
                    f.key for f in ticked if f.topic == topic)
        self._update_curves()
        self._next = self._ready = None
        if not self.drawn():
            self.generation += 1  # whatever is on the way is stale
            self.window = None
            self.note.setText('tick fields in the list beside the plot to plot them')
            return
        t = self._pending if self._pending is not None else int(self.bag.start_ns)
        if self.window is None:
            self.window = self.window_for(t)
        self._request(self.window)

    def _update_curves(self) -> None:
        """Curves for the drawn fields (new ones empty until their data arrive), colours in
        the picker; the curves of unticked fields go at once."""
        drawn = {(s.topic, s.key): s for s in self.drawn()}
        for fid in [f for f in self.curves if f not in drawn]:
            self.plot.removeItem(self.curves.pop(fid))
            self._colours.pop(fid, None)
        for fid, spec in drawn.items():
            if fid in self.curves:
                continue
            used = set(self._colours.values())
            self._colours[fid] = next(n for n in range(len(used) + 1) if n not in used)
            # A thin cosmetic pen: Qt's fast path (a 1.5 px pen cost 3x more per page), and
            # a plain path item (no Python in its paint or bounds).
            pen = QPen(QColor(curve_colour(self._colours[fid])))
            pen.setCosmetic(True)
            pen.setWidthF(1.0)
            curve = QGraphicsPathItem()
            curve.setPen(pen)
            curve.setToolTip(spec.label)
            self.plot.addItem(curve)
            self.curves[fid] = curve
        self.picker.set_colours({fid: curve_colour(n) for fid, n in self._colours.items()})

    def curve_data(self, topic: str, key: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The (x seconds, values) drawn for a field (None if it has no data on screen)."""
        if self.shown is None or (topic, key) not in self.curves:
            return None
        series = self.shown.series.get(topic)
        if series is None or key not in series.columns:
            return None
        return series.x_s, series.columns[key]

    # -- results -------------------------------------------------------------------------------

    def _on_result(self, result: Any) -> None:
        if self._closed:
            return
        from reel_annotator.state_fields import CatalogResult

        if isinstance(result, CatalogResult):
            self._on_catalog(result.catalog)
            return
        if result.generation != self.generation:
            self.stale_dropped += 1  # a newer window or selection was asked for meanwhile
            return
        if self._next is not None and result.window == self._next:
            self._ready = result  # ahead of time: shown when the playhead gets there
            return
        wait_s = self._last_apply_s + PAGE_MIN_INTERVAL_S - time.monotonic()
        if wait_s > 0:
            # Pages come faster than anyone can read them (the playhead jumps every frame):
            # show the latest one a little later instead of paying for each.
            self._deferred = result
            if not self._apply_timer.isActive():
                self._apply_timer.start(max(1, math.ceil(wait_s * 1000)))
            return
        self._apply(result)

    def _apply_deferred(self) -> None:
        page, self._deferred = self._deferred, None
        if page is not None and not self._closed and page.generation == self.generation:
            self._apply(page)

    def _on_catalog(self, catalog: dict[str, Any]) -> None:
        self.catalog = catalog
        self.picker.set_catalog(catalog, self._initial_selection(catalog))
        self._ticked = self.picker.selected()
        self._update_curves()
        if not self.drawn():
            self.note.setText('tick fields in the list beside the plot to plot them')
        if self._pending is not None and self._widget.isVisible():
            self._render(self._pending)

    def _apply(self, page: PlotPage) -> None:
        self._last_apply_s = time.monotonic()
        self._deferred = None
        result = page.result
        empty = QPainterPath()
        for fid, curve in self.curves.items():
            curve.setPath(page.paths.get(fid, empty))
        origin = self.bag.start_ns
        self.y_range = steady_y_range(page.y_range, self.y_range)
        self.viewbox.setRange(xRange=((result.t0_ns - origin) / 1e9,
                                      (result.t1_ns - origin) / 1e9),
                              yRange=self.y_range, padding=0)
        self.window = page.window
        self.shown = result
        notes: list[str] = []
        for topic, series in result.series.items():
            if series.step > 1:
                notes.append(f'{topic}: every {series.step}th message')
            if series.unreadable:
                notes.append(f'{topic}: {series.unreadable} messages unreadable')
        ticked = len(self._ticked)
        if ticked > MAX_CURVES:
            notes.append(f'{ticked - MAX_CURVES} more ticked fields not drawn '
                         f'(at most {MAX_CURVES})')
        span = (f'{format_seconds(result.t0_ns - origin, 3)} .. '
                f'{format_seconds(result.t1_ns - origin, 3)}')
        self.note.setText(f'{len(self.curves)} fields of {len(result.series)} topics, '
                          f'{span}' + ('; ' + '; '.join(notes) if notes else ''))
