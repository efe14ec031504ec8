"""The message at the playhead as a tree (the raw view): nested fields, arrays, joint names.

:func:`message_rows` turns a decoded (rosbags) message into rows, Qt-free: a nested message
is a node with its fields under it, an array or sequence a node ``[n]`` with its elements
(at most :data:`MAX_ELEMENTS` of them, then a ``... n more`` row); in a
``sensor_msgs/msg/JointState`` the elements of ``position``, ``velocity`` and ``effort`` are
labelled by the joint of the ``name`` array. :func:`hex_rows` shows an undecodable message's
CDR bytes.

:class:`MessageTree` shows rows in a ``QTreeWidget`` cheaply as the playhead moves: when the
next message has the same shape (same fields, same array lengths) only the value texts that
changed are set on the existing items; another shape rebuilds the items, keeping what the
user expanded or collapsed (by field path).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, is_dataclass
from typing import Any

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QTreeWidget, QTreeWidgetItem

from reel_annotator.state_fields import JOINT_QUANTITIES, JOINT_STATE_TYPE

MAX_ELEMENTS = 256
EXPAND_LIMIT = 12
PREVIEW_ELEMENTS = 4
MAX_TEXT = 160
HEX_BYTES = 512
_PATH_ROLE = Qt.ItemDataRole.UserRole


@dataclass(frozen=True)
class Row:
    """One row: ``parent`` is the index of its parent row (-1: a top row)."""

    parent: int
    name: str
    value: str
    kind: str
    path: str
    big: bool = False
    """A node collapsed by default (an array of more than :data:`EXPAND_LIMIT` elements)."""


def format_value(value: Any) -> str:
    if isinstance(value, bool | np.bool_):
        return 'true' if value else 'false'
    if isinstance(value, float | np.floating):
        return f'{float(value):.6g}'
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, str):
        text = repr(value)
        return text if len(text) <= MAX_TEXT else text[:MAX_TEXT - 1] + '\u2026'
    if isinstance(value, bytes | bytearray):
        return f'{len(value)} bytes'
    text = str(value)
    return text if len(text) <= MAX_TEXT else text[:MAX_TEXT - 1] + '\u2026'


def _type_of(value: Any) -> str:
    msgtype = getattr(value, '__msgtype__', None)
    if isinstance(msgtype, str):
        return msgtype.rsplit('/', 1)[-1]
    if isinstance(value, np.generic):
        return value.dtype.name
    return type(value).__name__


def _preview(values: Any) -> str:
    n = len(values)
    head = ', '.join(format_value(v) for v in list(values[:PREVIEW_ELEMENTS]))
    return f'[{n}]' + (f' {head}' if head else '') + (', \u2026' if n > PREVIEW_ELEMENTS else '')


def _add(rows: list[Row], parent: int, name: str, value: Any, path: str,
         labels: list[str] | None = None) -> None:
    if is_dataclass(value) and not isinstance(value, type):
        rows.append(Row(parent, name, '', _type_of(value), path))
        me = len(rows) - 1
        names: list[str] | None = None
        if getattr(value, '__msgtype__', '') == JOINT_STATE_TYPE:
            names = [str(n) for n in getattr(value, 'name', [])]
        for f in fields(value):
            if f.name.startswith('__') or f.name.isupper():
                continue  # a constant of the type, not data
            child = getattr(value, f.name)
            _add(rows, me, f.name, child, f'{path}.{f.name}' if path else f.name,
                 names if names and f.name in JOINT_QUANTITIES else None)
        return
    if isinstance(value, np.ndarray | list | tuple):
        n = len(value)
        kind = (f'{value.dtype.name}[{n}]' if isinstance(value, np.ndarray)
                else f'{_type_of(value[0]) if n else "list"}[{n}]')
        structured = n > 0 and is_dataclass(value[0])
        rows.append(Row(parent, name, f'[{n}]' if structured else _preview(value), kind, path,
                        big=n > EXPAND_LIMIT))
        me = len(rows) - 1
        for i in range(min(n, MAX_ELEMENTS)):
            label = labels[i] if labels is not None and i < len(labels) else f'[{i}]'
            _add(rows, me, label, value[i], f'{path}[{i}]')
        if n > MAX_ELEMENTS:
            rows.append(Row(me, '\u2026', f'{n - MAX_ELEMENTS} more', '', f'{path}[...]'))
        return
    rows.append(Row(parent, name, format_value(value), _type_of(value), path))


def message_rows(msg: Any) -> list[Row]:
    """The rows of a decoded message's fields (see the module docstring)."""
    rows: list[Row] = []
    if not is_dataclass(msg):
        return [Row(-1, 'value', format_value(msg), _type_of(msg), 'value')]
    for f in fields(msg):
        if f.name.startswith('__') or f.name.isupper():
            continue  # a constant of the type, not data
        labels = None
        if getattr(msg, '__msgtype__', '') == JOINT_STATE_TYPE and f.name in JOINT_QUANTITIES:
            labels = [str(n) for n in getattr(msg, 'name', [])]
        _add(rows, -1, f.name, getattr(msg, f.name), f.name, labels)
    return rows


def hex_rows(raw: bytes, error: str | None) -> list[Row]:
    """Why a message is not decoded and its first :data:`HEX_BYTES` bytes, 16 a row."""
    rows = [Row(-1, 'not decoded', error or 'unknown reason', '', 'error'),
            Row(-1, 'CDR bytes', f'{len(raw)} bytes', 'bytes', 'cdr', big=False)]
    data = raw[:HEX_BYTES]
    for i in range(0, len(data), 16):
        rows.append(Row(1, f'{i:06x}', data[i:i + 16].hex(' '), '', f'cdr[{i}]'))
    if len(raw) > HEX_BYTES:
        rows.append(Row(1, '\u2026', f'{len(raw) - HEX_BYTES} more bytes', '', 'cdr[...]'))
    return rows


class MessageTree(QTreeWidget):
    """Rows of :func:`message_rows` in a tree (see the module docstring).

    ``rebuilds`` and ``updates`` count how rows were shown (tests read them).
    """

    def __init__(self) -> None:
        super().__init__()
        self.setColumnCount(3)
        self.setHeaderLabels(['field', 'value', 'type'])
        self.setUniformRowHeights(True)
        self.setAlternatingRowColors(True)
        self._shape: tuple[tuple[int, str, str], ...] | None = None
        self._items: list[QTreeWidgetItem] = []
        self._values: list[str] = []
        self._expanded: dict[str, bool] = {}  # what the user chose, by path
        self._building = False
        self.rebuilds = 0
        self.updates = 0
        self.itemExpanded.connect(lambda item: self._remember(item, True))
        self.itemCollapsed.connect(lambda item: self._remember(item, False))

    def _remember(self, item: QTreeWidgetItem, expanded: bool) -> None:
        if not self._building:
            path = item.data(0, _PATH_ROLE)
            if isinstance(path, str):
                self._expanded[path] = expanded

    def show_rows(self, rows: list[Row]) -> bool:
        """Show ``rows``; True if the items were rebuilt, False if only values changed."""
        shape = tuple((r.parent, r.name, r.path) for r in rows)
        if shape == self._shape:
            for i, row in enumerate(rows):
                if self._values[i] != row.value:
                    self._values[i] = row.value
                    self._items[i].setText(1, row.value)
            self.updates += 1
            return False
        self._building = True
        self.setUpdatesEnabled(False)
        try:
            self.clear()
            items: list[QTreeWidgetItem] = []
            for row in rows:
                texts = [row.name, row.value, row.kind]
                if row.parent < 0:
                    item = QTreeWidgetItem(texts)
                    self.addTopLevelItem(item)
                else:
                    item = QTreeWidgetItem(items[row.parent], texts)
                item.setData(0, _PATH_ROLE, row.path)
                items.append(item)
            for row, item in zip(rows, items, strict=True):
                if item.childCount():
                    item.setExpanded(self._expanded.get(row.path, not row.big))
            self._items = items
            self._values = [r.value for r in rows]
            self._shape = shape
            self.resizeColumnToContents(0)
        finally:
            self.setUpdatesEnabled(True)
            self._building = False
        self.rebuilds += 1
        return True

    def item_at(self, *names: str) -> QTreeWidgetItem | None:
        """The item reached by ``names`` from the top (``item_at('header', 'stamp', 'sec')``)."""
        children = [self.topLevelItem(i) for i in range(self.topLevelItemCount())]
        found: QTreeWidgetItem | None = None
        for name in names:
            found = next((c for c in children if c is not None and c.text(0) == name), None)
            if found is None:
                return None
            children = [found.child(i) for i in range(found.childCount())]
        return found
