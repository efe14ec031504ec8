"""The annotation table (a QAbstractTableModel over the Qt-free AnnotationStore), the reward
editor (value field, slider, presets) and the undo/redo actions.

The model holds no annotations of its own: it caches the store's sorted list and refreshes
it from the store's change events, emitting the narrowest Qt notification that is correct
(row inserted, row removed, one row changed, else a reset), so a selection in the table
survives ordinary edits. Edits in the table go to the store (``update``), which validates
them; a refused value leaves the store unchanged and the error is reported through
``editRefused``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, Protocol

from PySide6.QtCore import (
    QAbstractTableModel,
    QModelIndex,
    QObject,
    QPersistentModelIndex,
    Qt,
    Signal,
)
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QDoubleSpinBox,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSlider,
    QVBoxLayout,
    QWidget,
)

# Coarse and fine presets (Ch. 5: "a slightly negative reward" for a small mistake); the
# key is the shortcut the main window gives each.
PRESETS: tuple[tuple[float, str], ...] = ((-1.0, '1'), (-0.1, '2'), (0.1, '3'), (1.0, '4'))
SLIDER_STEPS = 100  # the slider covers -1 .. +1 in 0.01 steps
VALUE_LIMIT = 1e6

COLUMNS = ('Episode', 'Start (s)', 'End (s)', 'Length (s)', 'Reward', 'Edited')
COL_EPISODE, COL_START, COL_END, COL_LENGTH, COL_REWARD, COL_EDITED = range(len(COLUMNS))
EDITABLE = (COL_START, COL_END, COL_REWARD)

_Index = QModelIndex | QPersistentModelIndex


class _Store(Protocol):
    def all(self) -> list[Any]: ...
    def update(self, ann_id: str, *, start_ns: int | None = None, end_ns: int | None = None,
               reward: float | None = None) -> Any: ...
    def subscribe(self, callback: Callable[[Any], None]) -> Callable[[], None]: ...


def _sort_key(ann: Any) -> tuple[int, int, int, str]:
    return ann.episode, ann.start_ns, ann.end_ns, ann.id


class AnnotationTableModel(QAbstractTableModel):
    """All annotations of a run, sorted by episode and start (see the module docstring).

    ``origin_ns(episode)`` gives the bag start of an episode so times show as seconds from
    it (None: shown from 0).
    """

    editRefused = Signal(str)

    def __init__(self, store: _Store, origin_ns: Callable[[int], int | None] | None = None,
                 parent: QObject | None = None) -> None:
        super().__init__(parent)
        self._store = store
        self._origin = origin_ns or (lambda episode: None)
        self._rows: list[Any] = sorted(store.all(), key=_sort_key)
        self._unsubscribe = store.subscribe(self._on_store_event)

    def detach(self) -> None:
        """Stop following the store (before the store is replaced)."""
        self._unsubscribe()

    # -- the store's events --------------------------------------------------------------------

    def _on_store_event(self, event: Any) -> None:
        new = sorted(self._store.all(), key=_sort_key)
        old_ids = [a.id for a in self._rows]
        new_ids = [a.id for a in new]
        if len(new_ids) == len(old_ids) + 1:
            pos = next((i for i, (a, b) in enumerate(zip(old_ids, new_ids, strict=False))
                        if a != b), len(old_ids))
            if new_ids[:pos] + new_ids[pos + 1:] == old_ids:
                self.beginInsertRows(QModelIndex(), pos, pos)
                self._rows = new
                self.endInsertRows()
                return
        elif len(new_ids) + 1 == len(old_ids):
            pos = next((i for i, (a, b) in enumerate(zip(old_ids, new_ids, strict=False))
                        if a != b), len(new_ids))
            if old_ids[:pos] + old_ids[pos + 1:] == new_ids:
                self.beginRemoveRows(QModelIndex(), pos, pos)
                self._rows = new
                self.endRemoveRows()
                return
        elif new_ids == old_ids:
            changed = [i for i, (a, b) in enumerate(zip(self._rows, new, strict=True)) if a != b]
            self._rows = new
            if changed:
                self.dataChanged.emit(self.index(min(changed), 0),
                                      self.index(max(changed), len(COLUMNS) - 1))
            return
        self.beginResetModel()
        self._rows = new
        self.endResetModel()

    # -- the table ---------------------------------------------------------------------------

    def rowCount(self, parent: _Index = QModelIndex()) -> int:  # noqa: B008 (Qt API)
        return 0 if parent.isValid() else len(self._rows)

    def columnCount(self, parent: _Index = QModelIndex()) -> int:  # noqa: B008
        return 0 if parent.isValid() else len(COLUMNS)

    def annotation(self, row: int) -> Any:
        return self._rows[row]

    def row_of(self, ann_id: str) -> int:
        for i, ann in enumerate(self._rows):
            if ann.id == ann_id:
                return i
        return -1

    def refresh_times(self) -> None:
        """The origin of the times changed (the time convention): redraw every row."""
        if self._rows:
            self.dataChanged.emit(self.index(0, 0),
                                  self.index(len(self._rows) - 1, len(COLUMNS) - 1))

    def _seconds(self, ann: Any, t_ns: int) -> float:
        origin = self._origin(ann.episode)
        return (t_ns - (origin or 0)) / 1e9

    def data(self, index: _Index, role: int = Qt.ItemDataRole.DisplayRole) -> Any:
        if not index.isValid() or not 0 <= index.row() < len(self._rows):
            return None
        ann = self._rows[index.row()]
        col = index.column()
        if role == Qt.ItemDataRole.UserRole:
            return ann.id
        if role == Qt.ItemDataRole.TextAlignmentRole:
            return int(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        if role == Qt.ItemDataRole.ToolTipRole:
            return (f'{ann.id}\nstart {ann.start_ns} ns, end {ann.end_ns} ns\n'
                    f'created {time.ctime(ann.created_ns / 1e9)}')
        if role not in (Qt.ItemDataRole.DisplayRole, Qt.ItemDataRole.EditRole):
            return None
        edit = role == Qt.ItemDataRole.EditRole
        if col == COL_EPISODE:
            return ann.episode if edit else str(ann.episode)
        if col == COL_START:
            s = self._seconds(ann, ann.start_ns)
            return s if edit else f'{s:.3f}'
        if col == COL_END:
            s = self._seconds(ann, ann.end_ns)
            return s if edit else f'{s:.3f}'
        if col == COL_LENGTH:
            return f'{(ann.end_ns - ann.start_ns) / 1e9:.3f}'
        if col == COL_REWARD:
            return ann.reward if edit else f'{ann.reward:+g}'
        if col == COL_EDITED:
            return time.strftime('%H:%M:%S', time.localtime(ann.edited_ns / 1e9))
        return None

    def headerData(self, section: int, orientation: Qt.Orientation,
                   role: int = Qt.ItemDataRole.DisplayRole) -> Any:
        if role != Qt.ItemDataRole.DisplayRole:
            return None
        if orientation == Qt.Orientation.Horizontal and 0 <= section < len(COLUMNS):
            return COLUMNS[section]
        if orientation == Qt.Orientation.Vertical and 0 <= section < len(self._rows):
            return str(section + 1)
        return None

    def flags(self, index: _Index) -> Qt.ItemFlag:
        if not index.isValid():
            return Qt.ItemFlag.NoItemFlags
        flags = Qt.ItemFlag.ItemIsEnabled | Qt.ItemFlag.ItemIsSelectable
        if index.column() in EDITABLE:
            flags |= Qt.ItemFlag.ItemIsEditable
        return flags

    def setData(self, index: _Index, value: Any,
                role: int = Qt.ItemDataRole.EditRole) -> bool:
        if role != Qt.ItemDataRole.EditRole or not index.isValid() or \
                index.column() not in EDITABLE or not 0 <= index.row() < len(self._rows):
            return False
        ann = self._rows[index.row()]
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.editRefused.emit(f'not a number: {value!r}')
            return False
        if not math.isfinite(number):
            self.editRefused.emit(f'not a finite number: {value!r}')
            return False
        try:
            if index.column() == COL_REWARD:
                self._store.update(ann.id, reward=number)
            else:
                t_ns = (self._origin(ann.episode) or 0) + round(number * 1e9)
                key = 'start_ns' if index.column() == COL_START else 'end_ns'
                self._store.update(ann.id, **{key: t_ns})
        except Exception as err:  # the store validates (AnnotationError names the value)
            self.editRefused.emit(str(err))
            return False
        return True


class RewardEditor(QWidget):
    """A value field with a slider, the presets and an Apply button.

    ``rewardChosen(value)`` fires for a preset or Apply; the main window applies it to the
    selected span(s) or creates an annotation over the range selection.
    """

    rewardChosen = Signal(float)
    deleteRequested = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(4, 4, 4, 4)
        row = QHBoxLayout()
        self.spin = QDoubleSpinBox()
        self.spin.setRange(-VALUE_LIMIT, VALUE_LIMIT)
        self.spin.setDecimals(3)
        self.spin.setSingleStep(0.05)
        self.spin.setValue(-0.1)
        self.spin.setToolTip('reward of the span (any finite value)')
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setRange(-SLIDER_STEPS, SLIDER_STEPS)
        self.slider.setToolTip('-1 .. +1')
        self.apply_button = QPushButton('Apply (Enter)')
        row.addWidget(QLabel('Reward'))
        row.addWidget(self.spin)
        row.addWidget(self.slider, 1)
        row.addWidget(self.apply_button)
        layout.addLayout(row)
        presets = QHBoxLayout()
        self.preset_buttons: list[QPushButton] = []
        for value, key in PRESETS:
            button = QPushButton(f'{value:+g}  [{key}]')
            button.setToolTip(f'give the selection the reward {value:+g} (key {key})')
            button.clicked.connect(lambda _=False, v=value: self.rewardChosen.emit(v))
            button.setFocusPolicy(Qt.FocusPolicy.NoFocus)
            presets.addWidget(button)
            self.preset_buttons.append(button)
        self.delete_button = QPushButton('Delete')
        self.delete_button.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.delete_button.clicked.connect(self.deleteRequested)
        presets.addWidget(self.delete_button)
        layout.addLayout(presets)
        self.hint = QLabel('Select a span (drag in the ruler or the annotation lane, Ctrl+A for '
                           'the whole episode), then a preset or Apply.')
        self.hint.setWordWrap(True)
        self.hint.setStyleSheet('color: #666')
        layout.addWidget(self.hint)
        self.spin.valueChanged.connect(self._spin_to_slider)
        self.slider.valueChanged.connect(self._slider_to_spin)
        self.apply_button.clicked.connect(lambda: self.rewardChosen.emit(self.value()))
        self.spin.lineEdit().returnPressed.connect(
            lambda: self.rewardChosen.emit(self.value()))
        self._spin_to_slider(self.spin.value())

    def value(self) -> float:
        return float(self.spin.value())

    def set_value(self, value: float) -> None:
        self.spin.setValue(value)

    def _spin_to_slider(self, value: float) -> None:
        pos = round(max(-1.0, min(1.0, value)) * SLIDER_STEPS)
        if self.slider.value() != pos:
            self.slider.blockSignals(True)
            self.slider.setValue(pos)
            self.slider.blockSignals(False)

    def _slider_to_spin(self, pos: int) -> None:
        self.spin.setValue(pos / SLIDER_STEPS)


class RewardDialog(QDialog):
    """The double-click editor: a :class:`RewardEditor` whose preset or Apply accepts."""

    def __init__(self, title: str, value: float, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle(title)
        layout = QVBoxLayout(self)
        self.editor = RewardEditor()
        self.editor.delete_button.hide()
        self.editor.hint.setText('A preset or Apply sets the reward; Esc cancels.')
        self.editor.set_value(value)
        layout.addWidget(self.editor)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Cancel)
        buttons.rejected.connect(self.reject)
        layout.addWidget(buttons)
        self.chosen: float | None = None
        self.editor.rewardChosen.connect(self._choose)

    def _choose(self, value: float) -> None:
        self.chosen = float(value)
        self.accept()


def make_undo_actions(store_getter: Callable[[], Any],
                      parent: QObject) -> tuple[QAction, QAction]:
    """Undo (Ctrl+Z) and Redo (Ctrl+Y, Ctrl+Shift+Z) on the current store.

    ``store_getter()`` returns the store in use (the main window swaps stores when another
    run opens) or None; call :func:`refresh_undo_actions` after store events.
    """
    undo = QAction('&Undo', parent)
    undo.setShortcuts([QKeySequence(QKeySequence.StandardKey.Undo)])
    redo = QAction('&Redo', parent)
    redo.setShortcuts([QKeySequence('Ctrl+Y'), QKeySequence('Ctrl+Shift+Z')])

    def do_undo() -> None:
        store = store_getter()
        if store is not None:
            store.undo()

    def do_redo() -> None:
        store = store_getter()
        if store is not None:
            store.redo()

    undo.triggered.connect(do_undo)
    redo.triggered.connect(do_redo)
    refresh_undo_actions(store_getter(), undo, redo)
    return undo, redo


def refresh_undo_actions(store: Any, undo: QAction, redo: QAction) -> None:
    undo.setEnabled(bool(store is not None and store.can_undo))
    redo.setEnabled(bool(store is not None and store.can_redo))
