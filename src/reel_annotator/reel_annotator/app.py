"""Entry point of ``reel`` / ``reel-annotator`` (``ros2 run reel_annotator reel``).

``reel [PATH]`` opens a run directory (episode list beside the timeline), an episode bag
directory or a single ``.mcap`` file, in the bag loader's worker thread. A PATH that cannot
be opened (missing, empty, corrupt, not a bag) prints a message naming it and what is wrong
on stderr and exits with status 2; from File > Open the same message appears in a dialog.
``--quit-after-ms N`` closes the window after N ms (smoke tests). PySide6 is imported inside
the functions that need it so that ``--help`` is fast and works without Qt libraries; set
``QT_QPA_PLATFORM=offscreen`` to run without a display. Without a display (no ``DISPLAY`` nor
``WAYLAND_DISPLAY``) and without a platform that needs none, ``reel`` says so and what to do
and exits with status 3, before Qt would abort with its xcb message; so it does, naming the
libraries and their Debian/Ubuntu packages, when Qt would use X11 (xcb) and the system lacks a
library that platform needs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, cast

from idrrl_common.cli import ArgumentParser, bounded

if TYPE_CHECKING:
    from reel_annotator.main_window import MainWindow

WINDOW_TITLE = 'Reel annotator'
EXIT_BAD_PATH = 2
EXIT_NO_DISPLAY = 3
# Qt platforms that draw without a display server.
HEADLESS_PLATFORMS = ('offscreen', 'minimal', 'vnc', 'eglfs', 'linuxfb', 'vkkhrdisplay')
NO_DISPLAY_MESSAGE = (
    'reel: no display: neither DISPLAY nor WAYLAND_DISPLAY is set{platform}, so Qt cannot '
    'open a window. Run it in a desktop session (or ssh -X), or start a virtual one '
    '(xvfb-run reel ...), or render without one: QT_QPA_PLATFORM=offscreen reel ... '
    'On Debian/Ubuntu the Qt xcb platform also needs libxcb-cursor0 (apt install '
    'libxcb-cursor0 libxcb-icccm4 libxcb-keysyms1 libxkbcommon-x11-0; docs/setup.md, '
    '"The reel\'s system packages").')


def missing_display(environ: dict[str, str] | os._Environ[str] | None = None) -> str | None:
    """Why the GUI cannot start here (a message for the user), or None if it can.

    Only Linux and other X11/Wayland systems need a display server; macOS and Windows
    always have one.
    """
    env = os.environ if environ is None else environ
    if sys.platform in ('darwin', 'win32'):
        return None
    platform = env.get('QT_QPA_PLATFORM', '').split(':', 1)[0].strip().lower()
    if platform in HEADLESS_PLATFORMS:
        return None
    if env.get('DISPLAY') or env.get('WAYLAND_DISPLAY'):
        return None
    shown = f' (QT_QPA_PLATFORM={env["QT_QPA_PLATFORM"]})' if env.get('QT_QPA_PLATFORM') \
        else ''
    return NO_DISPLAY_MESSAGE.format(platform=shown)


def uses_xcb(environ: dict[str, str] | os._Environ[str] | None = None) -> bool:
    """Whether Qt will pick its xcb (X11) platform: Linux, and QT_QPA_PLATFORM xcb or unset
    without a Wayland session."""
    env = os.environ if environ is None else environ
    if not sys.platform.startswith('linux'):
        return False
    platform = env.get('QT_QPA_PLATFORM', '').split(':', 1)[0].strip().lower()
    if platform:
        return platform == 'xcb' or platform.startswith('xcb;') or ';xcb' in platform
    return not env.get('WAYLAND_DISPLAY')


def debian_package(soname: str) -> str:
    """The usual Debian/Ubuntu package of a shared library: libxcb-icccm.so.4 ->
    libxcb-icccm4, libxkbcommon-x11.so.0 -> libxkbcommon-x11-0 (a '-' before the version
    when the name ends in a digit), libEGL.so.1 -> libegl1."""
    name, _, version = soname.partition('.so')
    base = name.removeprefix('lib').lower()
    version = version.lstrip('.').split('.')[0]
    return f'lib{base}{"-" if base[-1:].isdigit() else ""}{version}'


def _not_found(library: Path) -> list[str]:
    """The sonames ``ldd`` reports as not found for ``library`` ([] if ldd is missing)."""
    try:
        out = subprocess.run(['ldd', str(library)], capture_output=True, text=True,
                             timeout=10, check=False).stdout
    except (OSError, subprocess.TimeoutExpired):
        return []
    return [line.split('=>')[0].strip() for line in out.splitlines()
            if '=> not found' in line]


def missing_xcb_libraries(qt_dir: Path | None = None) -> list[str]:
    """The shared libraries Qt's xcb platform (X11) needs that this system lacks, as sonames:
    those its plugin links to (by ``ldd``) and libxcb-cursor, which Qt 6.5+ opens at run time.
    ``qt_dir`` is PySide6's ``Qt`` directory (default: the installed one)."""
    if qt_dir is None:
        import importlib.util
        spec = importlib.util.find_spec('PySide6')
        if spec is None or spec.origin is None:
            return []
        qt_dir = Path(spec.origin).parent / 'Qt'
    found: list[str] = []
    for lib in (qt_dir / 'plugins' / 'platforms' / 'libqxcb.so',
                qt_dir / 'lib' / 'libQt6XcbQpa.so.6'):
        if lib.exists():
            found += _not_found(lib)
    import ctypes.util
    if ctypes.util.find_library('xcb-cursor') is None:
        found.append('libxcb-cursor.so.0')
    return list(dict.fromkeys(found))


def missing_libraries_message(sonames: Sequence[str]) -> str:
    packages = ' '.join(dict.fromkeys(debian_package(so) for so in sonames))
    return (f'reel: Qt\'s X11 (xcb) platform cannot load: this system lacks '
            f'{", ".join(sonames)}. On Debian/Ubuntu: sudo apt install {packages} '
            '(docs/setup.md, "The reel\'s system packages"). Without them the reel still runs '
            'with QT_QPA_PLATFORM=offscreen (no window) or on Wayland (QT_QPA_PLATFORM=wayland).')


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog='reel',
        description='Annotate recorded episodes with human reward (the movie-reel interface).',
    )
    parser.add_argument(
        'path',
        nargs='?',
        type=Path,
        default=None,
        metavar='PATH',
        help='a run directory, an episode bag directory or a .mcap file to open',
    )
    parser.add_argument(
        '--quit-after-ms',
        type=bounded(int, 0, unit=' number of milliseconds'),
        default=None,
        metavar='N',
        help='close the window and exit after N milliseconds (for tests and smoke runs)',
    )
    return parser


def create_main_window(path: Path | None = None) -> MainWindow:
    """Build the main window (a QApplication must exist) and start opening ``path``."""
    from reel_annotator.main_window import MainWindow

    window = MainWindow()
    if path is not None:
        window.open_path(path)
    return window


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; ``argv`` excludes the program name (like argparse)."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.path is not None and not args.path.exists():
        parser.error(f'PATH does not exist: {args.path}')

    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from reel_annotator.main_window import MainWindow
    from reel_annotator.settings import user_settings

    # instance() is typed QCoreApplication; the one a window runs in is a QApplication.
    app = cast('QApplication | None', QApplication.instance())
    if app is None:
        problem = missing_display()
        if problem is None and uses_xcb():
            missing = missing_xcb_libraries()
            problem = missing_libraries_message(missing) if missing else None
        if problem is not None:
            print(problem, file=sys.stderr)
            return EXIT_NO_DISPLAY
        app = QApplication([sys.argv[0]])
    # Quit when this window closes, explicitly: Qt's "last window closed" quit is a posted
    # event that would reach whatever event loop runs next if main() returns first (an
    # embedding application, the tests).
    quit_on_close = app.quitOnLastWindowClosed()
    app.setQuitOnLastWindowClosed(False)
    window = MainWindow(settings=user_settings())
    window.closed.connect(app.quit)
    status = {'code': 0}

    def bad_path(message: str) -> None:
        print(f'reel: cannot open {args.path}: {message}', file=sys.stderr)
        status['code'] = EXIT_BAD_PATH
        window.close()

    if args.path is not None:
        window.openFailed.connect(bad_path)
        window.open_path(args.path, from_command_line=True)

        def later_failures_are_dialogs(ok: bool, _message: str) -> None:
            window.openFailed.disconnect(bad_path)
            window.loadFinished.disconnect(later_failures_are_dialogs)

        window.loadFinished.connect(later_failures_are_dialogs)
    window.show()
    # A timer object (not QTimer.singleShot) so that it can be stopped: main() may return
    # early (a bad path) in a process whose QApplication lives on (tests, embedding).
    quit_timer = QTimer()
    quit_timer.setSingleShot(True)
    quit_timer.timeout.connect(window.close)
    if args.quit_after_ms is not None:
        quit_timer.start(args.quit_after_ms)
    code = int(app.exec())
    quit_timer.stop()
    if window.isVisible():
        window.close()
    window.closed.disconnect(app.quit)
    app.setQuitOnLastWindowClosed(quit_on_close)
    return status['code'] or code


if __name__ == '__main__':
    sys.exit(main())
