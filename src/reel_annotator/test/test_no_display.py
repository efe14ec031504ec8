"""Without a display server the ``reel`` command says what is missing (issue 15, item 3.6)
instead of letting Qt abort with its xcb message."""

from __future__ import annotations

import os
import subprocess
import sys

from reel_annotator import app


def _env(**changes: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ('DISPLAY', 'WAYLAND_DISPLAY')}
    env.update(changes)
    return env


def test_no_display_names_what_is_missing_and_exits_3() -> None:
    result = subprocess.run([sys.executable, '-m', 'reel_annotator.app', '--quit-after-ms',
                             '100'], capture_output=True, text=True,
                            env=_env(QT_QPA_PLATFORM='xcb'), timeout=120)
    assert result.returncode == app.EXIT_NO_DISPLAY, (result.returncode, result.stderr)
    err = result.stderr
    assert 'no display' in err and 'DISPLAY' in err and 'WAYLAND_DISPLAY' in err
    assert 'QT_QPA_PLATFORM=offscreen' in err and 'libxcb-cursor0' in err
    assert '(QT_QPA_PLATFORM=xcb)' in err
    assert 'could not connect to display' not in err  # Qt never got to abort
    assert 'Traceback' not in err


def test_missing_display_decides_from_the_environment() -> None:
    assert app.missing_display({}) is not None
    assert app.missing_display({'QT_QPA_PLATFORM': 'xcb'}) is not None
    assert app.missing_display({'DISPLAY': ':0'}) is None
    assert app.missing_display({'WAYLAND_DISPLAY': 'wayland-0'}) is None
    assert app.missing_display({'QT_QPA_PLATFORM': 'offscreen'}) is None
    assert app.missing_display({'QT_QPA_PLATFORM': 'minimal:fontengine=freetype'}) is None


def test_offscreen_without_a_display_still_runs() -> None:
    result = subprocess.run([sys.executable, '-m', 'reel_annotator.app', '--quit-after-ms',
                             '100'], capture_output=True, text=True,
                            env=_env(QT_QPA_PLATFORM='offscreen'), timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'no display' not in result.stderr
