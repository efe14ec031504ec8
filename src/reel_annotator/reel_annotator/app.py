"""Entry point of ``reel`` / ``reel-annotator`` — SKELETON.

Today it parses its arguments and opens one main window that says the annotator is not
implemented yet (naming PATH if one was given); nothing is read from PATH. PySide6 is imported
inside the functions that need it so that ``--help`` is fast and works without Qt libraries.
Set ``QT_QPA_PLATFORM=offscreen`` to run it without a display (tests do).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from PySide6.QtWidgets import QMainWindow

WINDOW_TITLE = 'Reel annotator'
NOT_IMPLEMENTED_TEXT = 'The Reel annotator is not implemented yet.'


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
    parser = argparse.ArgumentParser(
        prog='reel',
        description='Annotate episode bags (SKELETON: opens a placeholder window only).',
    )
    parser.add_argument(
        'path',
        nargs='?',
        type=Path,
        default=None,
        metavar='PATH',
        help='a bag or run directory to open (not read yet)',
    )
    parser.add_argument(
        '--quit-after-ms',
        type=_non_negative_ms,
        default=None,
        metavar='N',
        help='close the window and exit after N milliseconds (for tests and smoke runs)',
    )
    return parser


def create_main_window(path: Path | None = None) -> QMainWindow:
    """Build the placeholder main window (a QApplication must exist)."""
    from PySide6.QtCore import Qt
    from PySide6.QtWidgets import QLabel, QMainWindow

    window = QMainWindow()
    window.setWindowTitle(WINDOW_TITLE if path is None else f'{WINDOW_TITLE} — {path}')
    text = NOT_IMPLEMENTED_TEXT
    if path is not None:
        text += f'\n\n{path} was not opened.'
    label = QLabel(text)
    label.setAlignment(Qt.AlignmentFlag.AlignCenter)
    window.setCentralWidget(label)
    window.resize(640, 360)
    return window


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; ``argv`` excludes the program name (like argparse)."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.path is not None and not args.path.exists():
        parser.error(f'PATH does not exist: {args.path}')

    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication([sys.argv[0]])
    window = create_main_window(args.path)
    window.show()
    if args.quit_after_ms is not None:
        QTimer.singleShot(args.quit_after_ms, app.quit)
    return int(app.exec())


if __name__ == '__main__':
    sys.exit(main())
