"""The banner over the timeline for a bag that opened incompletely (salvaged or damaged).

A truncated bag (its recorder was killed: ``EpisodeBag.salvaged``) or one with unreadable
chunks (``EpisodeBag.damaged``) opens with what could be read; the banner says so in full,
word-wrapped, where the user looks (the status bar cuts such a text off). It stays until the
next bag is shown or the user hides it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QFrame, QHBoxLayout, QLabel, QPushButton, QWidget

# More lines than this are summarised ("... and N more"); the tooltip holds them all.
MAX_BANNER_LINES = 8
BANNER_STYLE = ('QFrame#bag-banner { background: #fff3cd; border: 1px solid #e0b030; }'
                'QLabel { color: #5a4300; }')


def banner_lines(bag: Any, warnings: Sequence[str],
                 format_time: Callable[[int], str] | None = None) -> list[str]:
    """The banner's text for ``bag`` (empty: the bag is complete and undamaged).

    The first line says what happened; then each damaged chunk (its time range through
    ``format_time``, default ns) and the other warnings of the open (``warnings``, without
    repeating the damaged chunks they also name).
    """
    salvaged = bool(getattr(bag, 'salvaged', False))
    damaged = tuple(getattr(bag, 'damaged', ()) or ())
    if not salvaged and not damaged:
        return []
    fmt = format_time or (lambda t: f'{t} ns')
    head = []
    if salvaged:
        head.append('SALVAGED: its recorder did not finish this bag; what could be read is '
                    'shown')
    if damaged:
        lost = sum(d.message_count or 0 for d in damaged)
        unknown = any(d.message_count is None for d in damaged)
        head.append(f'DAMAGED: {len(damaged)} unreadable chunk(s), '
                    f'{lost}{"+" if unknown else ""} messages left out')
    lines = ['; '.join(head) + '.']
    for d in damaged:
        count = 'an unknown number of' if d.message_count is None else str(d.message_count)
        lines.append(f'damaged chunk at byte {d.offset}: {fmt(d.start_ns)} to '
                     f'{fmt(d.end_ns)}, {count} messages lost: {d.reason}')
    described = {d.describe() for d in damaged}
    for warning in warnings:
        if not any(text in warning for text in described):
            lines.append(warning)
    return lines


class BagBanner(QFrame):
    """A yellow, word-wrapped notice over the timeline (hidden while there is none)."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName('bag-banner')
        self.setStyleSheet(BANNER_STYLE)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(8, 4, 4, 4)
        self.label = QLabel()
        self.label.setWordWrap(True)
        self.label.setTextFormat(Qt.TextFormat.PlainText)
        self.label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        layout.addWidget(self.label, 1)
        self.hide_button = QPushButton('Hide')
        self.hide_button.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.hide_button.clicked.connect(self.hide)
        layout.addWidget(self.hide_button, 0, Qt.AlignmentFlag.AlignTop)
        self.lines: list[str] = []
        self.hide()

    def set_lines(self, lines: Sequence[str]) -> None:
        """Show these lines (none: hide the banner)."""
        self.lines = list(lines)
        shown = self.lines[:MAX_BANNER_LINES]
        if len(self.lines) > MAX_BANNER_LINES:
            shown.append(f'... and {len(self.lines) - MAX_BANNER_LINES} more (hover for all)')
        self.label.setText('\n'.join(shown))
        self.setToolTip('\n'.join(self.lines) if len(self.lines) > MAX_BANNER_LINES else '')
        self.setVisible(bool(self.lines))

    def text(self) -> str:
        return self.label.text()
