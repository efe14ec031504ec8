"""The default layout is timeline first (issue 15, item 3.1), measured offscreen.

Chosen fractions: at 1280x800 the time pane (banner, timeline, reward graph: one time axis)
gets at least 60% of the window's height and the timeline the whole width (>= 95%); at
1024x700 the pane still gets at least 50% of the height; at both sizes the timeline is high
enough for every topic row, the toolbar shows every button and the docks get at least their
minimum sizes. (Before: the timeline was 575x184 px at 1280x800, 319x184 at 1024x700, with
the state views and the episode list beside it.)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from PySide6.QtWidgets import QToolBar

from reel_annotator.timeline_items import ROW_H

LOAD_TIMEOUT_MS = 20_000


def shown_window(qtbot: Any, size: tuple[int, int], path: Path) -> Any:
    from reel_annotator.main_window import MainWindow

    window = MainWindow(autosave_debounce_s=0.0)
    qtbot.addWidget(window)
    window.resize(*size)
    window.show()
    qtbot.waitExposed(window)
    with qtbot.waitSignal(window.loadFinished, timeout=LOAD_TIMEOUT_MS):
        window.open_path(path)
    qtbot.wait(50)  # let the layouts settle
    return window


@pytest.mark.parametrize(('size', 'pane_fraction'), [((1280, 800), 0.60),
                                                       ((1024, 700), 0.50)],
                         ids=['1280x800', '1024x700'])
def test_the_timeline_gets_most_of_the_window_and_every_row(
        qtbot: Any, run_dir: Path, size: tuple[int, int], pane_fraction: float) -> None:
    window = shown_window(qtbot, size, run_dir)
    try:
        assert window.size().toTuple() == size
        timeline = window.timeline
        pane = window.time_pane.geometry()
        print(f'{size}: timeline {timeline.width()}x{timeline.height()}, time pane '
              f'{pane.width()}x{pane.height()}')
        assert timeline.width() >= 0.95 * size[0], timeline.geometry()
        assert pane.height() >= pane_fraction * size[1], (pane, size)
        # Every topic row lies wholly inside the timeline's viewport.
        assert len(timeline.topics) == 7  # the contract's 7 topics, /arm/markers included
        bottom = timeline.viewport().height()
        for topic in timeline.topics:
            assert timeline.row_y(topic) + ROW_H / 2 <= bottom, (topic, bottom)
            assert timeline.row_item(topic).isVisible()
        # Nothing cut off: all toolbar buttons shown (none in the overflow menu), the docks
        # at least as big as their contents need.
        (toolbar,) = window.findChildren(QToolBar)
        for action in toolbar.actions():
            assert toolbar.widgetForAction(action).isVisible(), action.text()
        for dock in (window.episode_dock, window.state_dock, window.annotation_dock):
            assert dock.isVisible() and not dock.isFloating()
            need = dock.widget().minimumSizeHint()
            got = dock.widget().size()
            assert got.width() >= need.width() and got.height() >= need.height(), (
                dock.windowTitle(), got, need)
        assert not window.table.horizontalScrollBar().isVisible()
    finally:
        window.close()


def test_reset_layout_brings_back_the_default(qtbot: Any, run_dir: Path) -> None:
    from PySide6.QtCore import Qt

    window = shown_window(qtbot, (1280, 800), run_dir)
    try:
        window.addDockWidget(Qt.DockWidgetArea.LeftDockWidgetArea, window.state_dock)
        window.annotation_dock.setFloating(True)
        qtbot.wait(20)
        assert window.timeline.width() < 0.9 * window.width()
        window.action_map['reset_layout'].trigger()
        qtbot.wait(50)
        for dock in (window.episode_dock, window.state_dock, window.annotation_dock):
            assert window.dockWidgetArea(dock) == Qt.DockWidgetArea.BottomDockWidgetArea
            assert not dock.isFloating()
        assert window.timeline.width() >= 0.95 * window.width()
    finally:
        window.close()

