"""What a playhead move costs, and that the cheaper frames still show what a full repaint
shows (issue 17: the ruler, the topic names and the reward graph's playhead no longer redraw
or re-range on every move; bench/reel_frames.py measures the frame times)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PySide6.QtGui import QImage
from PySide6.QtWidgets import QApplication

from reel_annotator import reward_plot as reward_plot_module
from reel_annotator import timeline_items
from reel_annotator.reward_plot import PlayheadLine, RewardPlot
from reel_annotator.timemap import ViewRange

OpenWindow = Callable[..., Any]


def _pixels(image: QImage) -> np.ndarray:
    image = image.convertToFormat(QImage.Format.Format_RGB32)
    rows = np.frombuffer(image.constBits(), dtype=np.uint8).reshape(
        image.height(), image.bytesPerLine())
    return rows[:, :image.width() * 4].copy()


def _ready(qtbot: Any, open_window: OpenWindow, run_dir: Path) -> Any:
    window = open_window(run_dir)
    assert window.load_ok
    def filled() -> bool:
        x = window.reward_plot.return_curve.getData()[0]
        return x is not None and len(x) > 0

    qtbot.waitUntil(filled)
    QApplication.processEvents()
    return window


def test_the_window_after_playhead_moves_is_what_a_full_repaint_draws(
        qtbot: Any, open_window: OpenWindow, run_dir: Path) -> None:
    """Cached items (ruler, topic names), the opaque arm view and the reward graph's own
    playhead lines leave no stale pixels: the window as the moves left it on screen equals
    the window painted afresh."""
    window = _ready(qtbot, open_window, run_dir)
    lo, hi = window.bag.start_ns, window.bag.end_ns
    screen = QApplication.primaryScreen()

    def same_as_fresh() -> bool:
        """Once what the move queued is painted (stale pixels would stay for good)."""
        def equal() -> bool:
            QApplication.processEvents()
            shown = _pixels(screen.grabWindow(window.winId()).toImage())
            fresh = _pixels(window.grab().toImage())
            return shown.shape == fresh.shape and bool(np.array_equal(shown, fresh))

        try:
            qtbot.waitUntil(equal, timeout=3000)
        except AssertionError:
            return False
        return True

    for fraction in (0.1, 0.83, 0.37, 0.5):  # jumps with the whole episode in view
        window.playback.set_position(lo + round((hi - lo) * fraction))
        assert same_as_fresh(), fraction
    window.timeline.set_view_range(ViewRange(lo, lo + (hi - lo) // 5))  # zoomed: it pages
    for fraction in (0.05, 0.12, 0.19, 0.26, 0.6):
        window.playback.set_position(lo + round((hi - lo) * fraction))
        assert same_as_fresh(), fraction
    window.timeline.set_selection((lo + (hi - lo) // 2, lo + (hi - lo) * 2 // 3))
    assert same_as_fresh()


def test_a_playhead_move_neither_redraws_the_ruler_nor_reranges_the_reward_graph(
        qtbot: Any, open_window: OpenWindow, run_dir: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    painted: list[str] = []
    # Patched before the window exists (the bindings resolve an item's Python paint once).
    for cls in (timeline_items.RulerItem, timeline_items.LabelsItem):
        original = cls.paint

        def paint(self: Any, *args: Any, _original: Any = original,
                  _name: str = cls.__name__) -> None:
            painted.append(_name)
            _original(self, *args)

        monkeypatch.setattr(cls, 'paint', paint)
    window = _ready(qtbot, open_window, run_dir)
    assert 'RulerItem' in painted and 'LabelsItem' in painted  # the patch sees the paints
    # Let the paints the opening queued run first (a view box's pending auto-range, from the
    # curves set while the window opened, would otherwise land on the first move's frame).
    for _ in range(3):
        window.grab()
        qtbot.wait(50)
    painted.clear()
    reranged: list[Any] = []
    boxes = [window.reward_plot.reward_plot.getViewBox(),
             window.reward_plot.return_plot.getViewBox()]
    for box in boxes:
        original_update = box.updateAutoRange

        def update(*args: Any, _box: Any = box, _original: Any = original_update) -> Any:
            reranged.append(_box)
            return _original(*args)

        monkeypatch.setattr(box, 'updateAutoRange', update)
    lo, hi = window.bag.start_ns, window.bag.end_ns
    for k in range(1, 12):
        window.playback.set_position(lo + (hi - lo) * k // 13)
        qtbot.wait(5)
    assert painted == [] and reranged == []
    assert window.reward_plot.playhead_s() == pytest.approx(
        (lo + (hi - lo) * 11 // 13 - window.reward_plot._origin_ns) / 1e9)
    # A new view redraws the ruler (its cached picture is not stale).
    before = window.timeline.ruler_labels()
    window.timeline.set_view_range(ViewRange(lo, lo + (hi - lo) // 7))
    qtbot.wait(30)
    assert 'RulerItem' in painted and window.timeline.ruler_labels() != before


def test_the_playhead_line_spans_its_row_at_the_playhead(qtbot: Any) -> None:
    plot = RewardPlot()
    qtbot.addWidget(plot)
    plot.resize(800, 300)
    plot.show()
    stamps = np.arange(0, 10_000_000_000, 10_000_000, dtype=np.int64)
    reward = np.sin(stamps / 1e9)
    plot.set_series(0, {'stamp_ns': stamps, 'reward': reward, 'return': np.cumsum(reward)})
    plot.set_view_range(ViewRange(0, 10_000_000_000))
    plot.set_playhead(2_500_000_000)
    QApplication.processEvents()
    assert all(isinstance(line, PlayheadLine) for line in plot._playheads)
    for line, row in zip(plot._playheads, (plot.reward_plot, plot.return_plot), strict=True):
        assert line.value() == pytest.approx(2.5)
        (x0, x1), (y0, y1) = row.getViewBox().viewRange()
        rect = line.mapRectToParent(line.boundingRect())
        assert rect.top() == pytest.approx(y0) and rect.bottom() == pytest.approx(y1)
        assert rect.left() < 2.5 < rect.right() and rect.width() < 0.05 * (x1 - x0)
    # Zooming changes the rect (it is recomputed from the new view), not the value.
    plot.set_view_range(ViewRange(2_000_000_000, 3_000_000_000))
    QApplication.processEvents()
    line = plot._playheads[0]
    rect = line.mapRectToParent(line.boundingRect())
    assert line.value() == pytest.approx(2.5) and rect.width() < 0.05 * 1.0
    assert reward_plot_module.PLAYHEAD_PEN.isCosmetic()
