"""Entry point of ``reel`` / ``reel-annotator`` (``ros2 run reel_annotator reel``).

``reel [PATH]`` opens a run directory (episode list beside the timeline), an episode bag
directory or a single ``.mcap`` file, in the bag loader's worker thread. A PATH that cannot
be opened (missing, empty, corrupt, not a bag) prints a message naming it and what is wrong
on stderr and exits with status 2; from File > Open the same message appears in a dialog.
``--quit-after-ms N`` closes the window after N ms (smoke tests). PySide6 is imported inside
the functions that need it so that ``--help`` is fast and works without Qt libraries; set
``QT_QPA_PLATFORM=offscreen`` to run without a display. Without a display (no ``DISPLAY`` nor
``WAYLAND_DISPLAY``) and without a platform that needs none, ``reel`` says so and what to do
and exits with status 3, before Qt would abort with its xcb message.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from idrrl_common.cli import ArgumentParser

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
    'libxcb-cursor0 libxcb-icccm4 libxcb-keysyms1 libxkbcommon-x11-0).')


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


def _non_negative_ms(text: str) -> int:
    try:
        value = int(text)
    except ValueError as err:
        msg = f'expected an integer number of milliseconds, got {text!r}'
        raise argparse.ArgumentTypeError(msg) from err
    if value < 0:
        msg = f'expected milliseconds >= 0, got {value}'
        raise argparse.ArgumentTypeError(msg)
    return value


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
        type=_non_negative_ms,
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

    app = QApplication.instance()
    if app is None:
        problem = missing_display()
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
