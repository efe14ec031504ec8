"""Without a display server the ``reel`` command says what is missing (issue 15, item 3.6)
instead of letting Qt abort with its xcb message."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from reel_annotator import app


def _env(**changes: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ('DISPLAY', 'WAYLAND_DISPLAY')}
    env.update(changes)
    return env


@pytest.mark.gui   # the reel program (Qt's widgets imported) in a child process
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


@pytest.mark.gui   # the reel program's window, offscreen, in a child process
def test_offscreen_without_a_display_still_runs() -> None:
    result = subprocess.run([sys.executable, '-m', 'reel_annotator.app', '--quit-after-ms',
                             '100'], capture_output=True, text=True,
                            env=_env(QT_QPA_PLATFORM='offscreen'), timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'no display' not in result.stderr


@pytest.mark.gui   # the reel program (Qt's widgets imported) in a child process
def test_missing_xcb_libraries_are_named_with_their_packages_and_exit_3() -> None:
    """With a display but without a library Qt's xcb platform needs, ``reel`` names the
    libraries and the apt packages before Qt would abort (the check's ldd answer is
    replaced, so that the test does not depend on what this machine has installed)."""
    code = ('import sys; from reel_annotator import app; '
            "app._not_found = lambda lib: ['libxcb-icccm.so.4', 'libxkbcommon-x11.so.0']; "
            "sys.exit(app.main(['--quit-after-ms', '100']))")
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            env=_env(DISPLAY=':99', QT_QPA_PLATFORM='xcb'), timeout=120)
    assert result.returncode == app.EXIT_NO_DISPLAY, (result.returncode, result.stderr)
    err = result.stderr
    assert 'libxcb-icccm.so.4, libxkbcommon-x11.so.0' in err
    assert 'sudo apt install libxcb-icccm4 libxkbcommon-x11-0' in err
    assert 'QT_QPA_PLATFORM=offscreen' in err and 'Traceback' not in err
    assert 'could not connect to display' not in err


def test_debian_package_names_follow_the_soname() -> None:
    assert app.debian_package('libxcb-icccm.so.4') == 'libxcb-icccm4'
    assert app.debian_package('libxkbcommon-x11.so.0') == 'libxkbcommon-x11-0'
    assert app.debian_package('libdbus-1.so.3') == 'libdbus-1-3'
    assert app.debian_package('libEGL.so.1') == 'libegl1'
    assert app.debian_package('libX11-xcb.so.1.0.0') == 'libx11-xcb1'


def test_only_the_x11_platform_is_checked_for_libraries() -> None:
    if not sys.platform.startswith('linux'):
        return
    assert app.uses_xcb({'DISPLAY': ':0'})
    assert app.uses_xcb({'QT_QPA_PLATFORM': 'xcb', 'WAYLAND_DISPLAY': 'w'})
    assert not app.uses_xcb({'WAYLAND_DISPLAY': 'wayland-0'})
    assert not app.uses_xcb({'QT_QPA_PLATFORM': 'offscreen', 'DISPLAY': ':0'})
    assert not app.uses_xcb({'QT_QPA_PLATFORM': 'wayland'})


def test_ldd_not_found_lines_are_parsed(monkeypatch: pytest.MonkeyPatch) -> None:
    ldd = ('\tlinux-vdso.so.1 (0x00007ffd)\n'
           '\tlibxcb-icccm.so.4 => not found\n'
           '\tlibxcb.so.1 => /lib/x86_64-linux-gnu/libxcb.so.1 (0x00007f)\n'
           '\tlibxcb-keysyms.so.1 => not found\n')
    with monkeypatch.context() as mp:
        mp.setattr(app.subprocess, 'run', lambda *a, **k: subprocess.CompletedProcess(
            a, 0, stdout=ldd, stderr=''))
        assert app._not_found(app.Path('/x/libqxcb.so')) == ['libxcb-icccm.so.4',
                                                            'libxcb-keysyms.so.1']
    # The real ldd on a real program: a system with its dependencies has none missing.
    assert app._not_found(app.Path(sys.executable)) == []
