"""Fixtures of the reel GUI tests: real recorded arm runs (made once per session by the
project's recorder pipeline, see :mod:`arm_sim.sample_run`) copied per test, and a
window that has finished opening one of them."""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from arm_sim.sample_run import record_arm_run

LOAD_TIMEOUT_MS = 20_000


@pytest.fixture(autouse=True)
def private_settings(tmp_path_factory: pytest.TempPathFactory,
                     monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every test keeps the reel's QSettings in its own directory, never the user's: in this
    process (QSettings.setPath) and in the ``reel`` processes it starts (XDG_CONFIG_HOME)."""
    from PySide6.QtCore import QSettings

    where = tmp_path_factory.mktemp('settings')
    for fmt in (QSettings.Format.IniFormat, QSettings.Format.NativeFormat):
        QSettings.setPath(fmt, QSettings.Scope.UserScope, str(where))
    monkeypatch.setenv('XDG_CONFIG_HOME', str(where))
    return where


@pytest.fixture(scope='session')
def recorded_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two runs, never modified: 'run' (3 complete episodes) and 'crashed' (its second and
    last episode left open, as a killed recorder leaves it)."""
    root = tmp_path_factory.mktemp('recorded')
    return {
        'run': record_arm_run(root, 'run', episodes=3, max_episode_steps=250, seed=3),
        'crashed': record_arm_run(root, 'crashed', episodes=2, max_episode_steps=150, seed=4,
                                  leave_last_open=True),
    }


@pytest.fixture
def run_dir(recorded_runs: dict[str, Path], tmp_path: Path) -> Path:
    """A private copy of the 3-episode run (tests write annotations beside its bags)."""
    return Path(shutil.copytree(recorded_runs['run'], tmp_path / 'run'))


@pytest.fixture
def crashed_dir(recorded_runs: dict[str, Path], tmp_path: Path) -> Path:
    return Path(shutil.copytree(recorded_runs['crashed'], tmp_path / 'crashed'))


@pytest.fixture
def open_window(qtbot: Any) -> Iterator[Callable[..., Any]]:
    """``open_window(path, **kwargs)``: a shown MainWindow that has finished opening path."""
    from reel_annotator.main_window import MainWindow

    windows: list[Any] = []

    def make(path: Path | None, **kwargs: Any) -> Any:
        window = MainWindow(autosave_debounce_s=kwargs.pop('autosave_debounce_s', 0.0),
                            **kwargs)
        qtbot.addWidget(window)
        window.resize(1300, 850)
        window.show()
        windows.append(window)
        if path is not None:
            with qtbot.waitSignal(window.loadFinished, timeout=LOAD_TIMEOUT_MS) as blocker:
                window.open_path(path)
            window.load_ok = blocker.args[0]
        return window

    yield make
    for window in windows:
        window.close()


@pytest.fixture
def wait_loaded(qtbot: Any) -> Callable[[Any, Callable[[], Any]], list[Any]]:
    """``wait_loaded(window, action)``: run ``action`` (it starts an open) and wait for the
    window to finish it; returns the ``loadFinished`` arguments (ok, message)."""

    def wait(window: Any, action: Callable[[], Any]) -> list[Any]:
        with qtbot.waitSignal(window.loadFinished, timeout=LOAD_TIMEOUT_MS) as blocker:
            action()
        return list(blocker.args)

    return wait
