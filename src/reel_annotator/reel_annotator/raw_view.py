"""The raw message view: the message at the playhead as a tree (see
:mod:`reel_annotator.views`)."""

from __future__ import annotations

from typing import Any

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QLabel,
    QVBoxLayout,
    QWidget,
)

from idrrl_interfaces import arm as ifc
from reel_annotator.timemap import format_seconds
from reel_annotator.views import LazyView, ShowAware, topic_combo

HEX_BYTES = 512


class RawView(LazyView):
    """The message of one topic at the playhead as a tree (:mod:`reel_annotator.message_tree`):
    nested fields, arrays with their length and elements, joints by name; hex bytes of a
    message that cannot be decoded. Updated as the playhead moves, only when the message
    changes (and then only the values, while its shape stays)."""

    title = 'Raw message'

    def __init__(self, bag: Any) -> None:
        super().__init__(bag)
        from reel_annotator.message_tree import MessageTree

        self._widget = ShowAware(self.refresh)
        layout = QVBoxLayout(self._widget)
        layout.setContentsMargins(2, 2, 2, 2)
        self.combo = topic_combo(bag)
        self.header = QLabel('')
        self.header.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.tree = MessageTree()
        layout.addWidget(self.combo)
        layout.addWidget(self.header)
        layout.addWidget(self.tree, 1)
        self._shown: tuple[str, int] | None = None
        self.combo.setCurrentIndex(self._default_topic())
        self.combo.currentIndexChanged.connect(lambda _: self.refresh())

    @classmethod
    def accepts(cls, bag: Any) -> bool:
        return bool(getattr(bag, 'tracks', None))

    def widget(self) -> QWidget:
        return self._widget

    def _default_topic(self) -> int:
        for i, name in enumerate(self.bag.tracks):
            if name not in (ifc.CLOCK, ifc.EPISODE_EVENTS, ifc.COMMANDS):
                return i
        return 0

    def _render(self, t_ns: int) -> None:
        from reel_annotator.message_tree import hex_rows, message_rows

        topic = self.combo.currentData()
        if topic is None:
            return
        index = self.bag.index_at(topic, t_ns)
        if (topic, index) == self._shown:
            return
        self._shown = (topic, index)
        track = self.bag.tracks[topic]
        if index < 0:
            self.header.setText(f'{topic}: no message at or before the playhead '
                                f'({track.count} in the bag)')
            self.tree.show_rows([])
            return
        decoded = self.bag.message(topic, index)
        self.header.setText(
            f'{topic} [{index + 1}/{track.count}]  {track.type_name or "unknown type"}  '
            f'log time {format_seconds(decoded.log_time_ns - self.bag.start_ns, 6)}')
        rows = (message_rows(decoded.msg) if decoded.msg is not None
                else hex_rows(decoded.raw, decoded.error))
        self.tree.show_rows(rows)


def describe_message(bag: Any, topic: str, index: int) -> str:
    """The message ``index`` of ``topic`` (-1: none yet) as text (fields, or hex bytes)."""
    track = bag.tracks[topic]
    if index < 0:
        return f'{topic}: no message at or before the playhead ({track.count} in the bag)'
    decoded = bag.message(topic, index)
    head = (f'{topic} [{index + 1}/{track.count}]  {track.type_name or "unknown type"}\n'
            f'log time {decoded.log_time_ns} ns '
            f'({(decoded.log_time_ns - bag.start_ns) / 1e9:.6f} s from the bag start)\n')
    if decoded.msg is None:
        data = decoded.raw[:HEX_BYTES]
        lines = [f'{i:06x}  {data[i:i + 16].hex(" ")}' for i in range(0, len(data), 16)]
        more = f'\n... {len(decoded.raw) - HEX_BYTES} more bytes' if len(
            decoded.raw) > HEX_BYTES else ''
        return (head + f'not decoded: {decoded.error}\n{len(decoded.raw)} bytes of CDR:\n'
                + '\n'.join(lines) + more)
    body = []
    for key, value in decoded.fields.items():
        if isinstance(value, np.ndarray):
            value = np.array2string(value, precision=6, max_line_width=200, threshold=64)
        body.append(f'{key}: {value}')
    return head + '\n'.join(body)
