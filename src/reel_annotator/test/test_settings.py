"""QSettings keep the docks, the window geometry, the time convention and the last opened
path (issue 15, item 3.2); every test uses its own settings file, never the user's."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from PySide6.QtCore import QSettings, Qt

from reel_annotator.main_window import SETTINGS_STATE, MainWindow
from reel_annotator.settings import user_settings

LOAD_TIMEOUT_MS = 20_000


def settings_at(path: Path) -> QSettings:
    return QSettings(str(path), QSettings.Format.IniFormat)


def make(qtbot: Any, settings: QSettings | None,
         size: tuple[int, int] | None = (1100, 760)) -> Any:
    """A shown window; ``size`` None keeps the geometry the settings restored."""
    window = MainWindow(autosave_debounce_s=0.0, settings=settings)
    qtbot.addWidget(window)
    if size is not None:
        window.resize(*size)
    window.show()
    qtbot.waitExposed(window)
    return window


def test_docks_geometry_time_and_last_path_survive_a_restart(qtbot: Any, run_dir: Path,
                                                             tmp_path: Path) -> None:
    ini = tmp_path / 'reel.ini'
    first = make(qtbot, settings_at(ini))
    with qtbot.waitSignal(first.loadFinished, timeout=LOAD_TIMEOUT_MS):
        first.open_path(run_dir)
    first.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, first.state_dock)
    first.action_map['absolute_time'].setChecked(True)
    first.resize(1050, 700)
    qtbot.wait(20)
    first.close()
    assert ini.exists()

    second = make(qtbot, settings_at(ini), size=None)
    try:
        assert second.dockWidgetArea(second.state_dock) == Qt.DockWidgetArea.RightDockWidgetArea
        # Not the default 1280x820: the saved size (restoring fits the width to the
        # screen, 800 px wide on the offscreen platform).
        screen_w = second.screen().availableGeometry().width()
        assert second.size().toTuple() == (min(1050, screen_w), 700)
        assert second.absolute_time and second.action_map['absolute_time'].isChecked()
        assert second.timeline.absolute_time
        assert second.last_opened_path == str(run_dir)
        # Reset layout: the default now, and no saved layout for the next start.
        second.action_map['reset_layout'].trigger()
        assert second.dockWidgetArea(second.state_dock) == \
            Qt.DockWidgetArea.BottomDockWidgetArea
        assert settings_at(ini).value(SETTINGS_STATE) is None
    finally:
        second.close()


def test_a_window_without_settings_keeps_nothing(qtbot: Any, private_settings: Path,
                                                 run_dir: Path) -> None:
    # The test's private location (conftest) is where user_settings() now points.
    assert Path(user_settings().fileName()).is_relative_to(private_settings)
    window = make(qtbot, None)
    with qtbot.waitSignal(window.loadFinished, timeout=LOAD_TIMEOUT_MS):
        window.open_path(run_dir)
    assert window.last_opened_path is None
    window.close()
    assert list(private_settings.rglob('*')) == []


def test_an_unreadable_saved_layout_falls_back_to_the_default(qtbot: Any,
                                                              tmp_path: Path) -> None:
    ini = tmp_path / 'reel.ini'
    settings = settings_at(ini)
    settings.setValue(SETTINGS_STATE, b'not a Qt state')
    settings.sync()
    window = make(qtbot, settings_at(ini), size=(1280, 800))
    try:
        assert window.dockWidgetArea(window.state_dock) == \
            Qt.DockWidgetArea.BottomDockWidgetArea
        assert window.timeline.width() >= 0.95 * window.width()
    finally:
        window.close()
