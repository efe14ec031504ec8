"""The state plots' field picker: a checkable tree of topics, groups and fields, with a filter.

Topics are the top items (``/joint_states  (JointState, 750)``), then the groups of
:attr:`~reel_annotator.state_fields.FieldSpec.group` (``position``, ``pose.pose.position``),
then the fields (``joint_2_l position``, ``x``). Ticking a topic or a group ticks what is
under it. A ticked field that is drawn shows its curve's colour as its icon: the picker is
the plot's legend, beside the data instead of on it. The filter box keeps the fields whose
name contains its words (``joint_2``, ``position.x``) and their parents.

:attr:`FieldPicker.selectionChanged` is emitted once per change, after Qt has finished
cascading a tick through the tree (a zero-time timer coalesces the item signals).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QColor, QIcon, QPixmap
from PySide6.QtWidgets import (
    QLineEdit,
    QTreeWidget,
    QTreeWidgetItem,
    QTreeWidgetItemIterator,
    QVBoxLayout,
    QWidget,
)

from reel_annotator.state_fields import FieldSpec, TopicFields

FieldId = tuple[str, str]  # (topic, key)
_SPEC_ROLE = Qt.ItemDataRole.UserRole + 1
SWATCH_PX = 12
MIN_WIDTH_PX = 170


def _short_type(type_name: str) -> str:
    return type_name.rsplit('/', 1)[-1] if type_name else 'unknown type'


def _leaf_text(spec: FieldSpec) -> str:
    if spec.joint:
        return str(spec.path[1])  # the joint's name, under its quantity
    if not spec.group:
        return spec.key
    rest = spec.key[len(spec.group):] if spec.key.startswith(spec.group) else spec.key
    return rest.lstrip('.') or spec.key


class FieldPicker(QWidget):
    """See the module docstring."""

    selectionChanged = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(2)
        self.filter = QLineEdit()
        self.filter.setPlaceholderText('filter fields, e.g. joint_2 or position.x')
        self.filter.setClearButtonEnabled(True)
        self.tree = QTreeWidget()
        self.tree.setHeaderHidden(True)
        self.tree.setUniformRowHeights(True)
        self.tree.setIndentation(14)
        self.setMinimumWidth(MIN_WIDTH_PX)
        layout.addWidget(self.filter)
        layout.addWidget(self.tree, 1)
        self._leaves: dict[FieldId, QTreeWidgetItem] = {}
        self._order: list[FieldId] = []
        self._specs: dict[FieldId, FieldSpec] = {}
        self._icons: dict[str, QIcon] = {}
        self._colours: dict[FieldId, str] = {}
        self._emit = QTimer(self)
        self._emit.setSingleShot(True)
        self._emit.setInterval(0)
        self._emit.timeout.connect(self.selectionChanged)
        self.tree.itemChanged.connect(self._on_item_changed)
        self.filter.textChanged.connect(self.apply_filter)

    # -- content -----------------------------------------------------------------------------

    def set_catalog(self, catalog: Mapping[str, TopicFields], checked: Iterable[FieldId]
                    ) -> None:
        """Show ``catalog`` (topic -> fields) with the fields ``checked`` ticked."""
        ticked = set(checked)
        self.tree.blockSignals(True)
        try:
            self.tree.clear()
            self._leaves, self._order, self._specs = {}, [], {}
            for topic, entry in catalog.items():
                top = QTreeWidgetItem([f'{topic}  ({_short_type(entry.type_name)}, '
                                       f'{entry.count})'])
                top.setToolTip(0, f'{topic}: {entry.type_name or "unknown type"}, '
                                  f'{entry.count} messages' + (f'; {entry.note}' if entry.note
                                                                 else ''))
                self.tree.addTopLevelItem(top)
                if not entry.fields:
                    top.setFlags(top.flags() & ~Qt.ItemFlag.ItemIsEnabled)
                    top.setText(0, top.text(0) + f': {entry.note or "nothing to plot"}')
                    continue
                top.setFlags(top.flags() | Qt.ItemFlag.ItemIsUserCheckable
                             | Qt.ItemFlag.ItemIsAutoTristate)
                groups: dict[str, QTreeWidgetItem] = {}
                many_groups = len({f.group for f in entry.fields}) > 1
                for spec in entry.fields:
                    parent = top
                    if spec.group and many_groups:
                        parent = groups.get(spec.group)  # type: ignore[assignment]
                        if parent is None:
                            parent = QTreeWidgetItem(top, [spec.group])
                            parent.setFlags(parent.flags() | Qt.ItemFlag.ItemIsUserCheckable
                                            | Qt.ItemFlag.ItemIsAutoTristate)
                            groups[spec.group] = parent
                    leaf = QTreeWidgetItem(parent, [_leaf_text(spec)])
                    leaf.setFlags(leaf.flags() | Qt.ItemFlag.ItemIsUserCheckable)
                    leaf.setToolTip(0, spec.label)
                    fid = (spec.topic, spec.key)
                    leaf.setData(0, _SPEC_ROLE, fid)
                    leaf.setCheckState(0, Qt.CheckState.Checked if fid in ticked
                                       else Qt.CheckState.Unchecked)
                    self._leaves[fid] = leaf
                    self._order.append(fid)
                    self._specs[fid] = spec
                # Tristate parents take their state from the leaves once these are set.
                self._settle(top)
            self._expand_ticked()
        finally:
            self.tree.blockSignals(False)
        self._apply_colours()
        self.apply_filter(self.filter.text())

    def _settle(self, item: QTreeWidgetItem) -> None:
        children = [c for i in range(item.childCount()) if (c := item.child(i)) is not None]
        for child in children:
            if child.childCount():
                self._settle(child)
        states = {child.checkState(0) for child in children}
        if states == {Qt.CheckState.Checked}:
            item.setCheckState(0, Qt.CheckState.Checked)
        elif states == {Qt.CheckState.Unchecked}:
            item.setCheckState(0, Qt.CheckState.Unchecked)
        elif states:
            item.setCheckState(0, Qt.CheckState.PartiallyChecked)

    def _expand_ticked(self) -> None:
        for fid, leaf in self._leaves.items():
            if fid and leaf.checkState(0) == Qt.CheckState.Checked:
                parent = leaf.parent()
                while parent is not None:
                    parent.setExpanded(True)
                    parent = parent.parent()

    # -- selection -----------------------------------------------------------------------------

    def selected(self) -> list[FieldSpec]:
        """The ticked fields, in the tree's order."""
        return [self._specs[fid] for fid in self._order
                if self._leaves[fid].checkState(0) == Qt.CheckState.Checked]

    def fields(self) -> list[FieldSpec]:
        return [self._specs[fid] for fid in self._order]

    def leaf(self, topic: str, key: str) -> QTreeWidgetItem | None:
        return self._leaves.get((topic, key))

    def set_checked(self, ids: Iterable[FieldId], on: bool = True, *,
                    only: bool = False) -> None:
        """Tick (or untick) fields; ``only``: untick every other field. Emits
        :attr:`selectionChanged` once (later, from the event loop)."""
        wanted = set(ids)
        unknown = wanted - set(self._leaves)
        if unknown:
            msg = f'no such fields: {sorted(unknown)}; the picker has {len(self._leaves)}'
            raise KeyError(msg)
        self.tree.blockSignals(True)
        try:
            for fid, leaf in self._leaves.items():
                if fid in wanted:
                    leaf.setCheckState(0, Qt.CheckState.Checked if on
                                       else Qt.CheckState.Unchecked)
                elif only:
                    leaf.setCheckState(0, Qt.CheckState.Unchecked)
            for i in range(self.tree.topLevelItemCount()):
                top = self.tree.topLevelItem(i)
                if top is not None and top.childCount():
                    self._settle(top)
            self._expand_ticked()
        finally:
            self.tree.blockSignals(False)
        self._emit.start()

    def _on_item_changed(self, item: QTreeWidgetItem, column: int) -> None:
        if column == 0:
            self._emit.start()

    # -- legend --------------------------------------------------------------------------------

    def set_colours(self, colours: Mapping[FieldId, str]) -> None:
        """The colour (``'#rrggbb'``) of each drawn field; the others get no swatch."""
        self._colours = dict(colours)
        self._apply_colours()

    def colour_of(self, topic: str, key: str) -> str | None:
        return self._colours.get((topic, key))

    def _icon(self, colour: str) -> QIcon:
        icon = self._icons.get(colour)
        if icon is None:
            pixmap = QPixmap(SWATCH_PX, SWATCH_PX)
            pixmap.fill(QColor(colour))
            icon = self._icons[colour] = QIcon(pixmap)
        return icon

    def _apply_colours(self) -> None:
        self.tree.blockSignals(True)
        try:
            empty = QIcon()
            for fid, leaf in self._leaves.items():
                colour = self._colours.get(fid)
                leaf.setIcon(0, self._icon(colour) if colour else empty)
                font = leaf.font(0)
                if font.bold() != bool(colour):
                    font.setBold(bool(colour))
                    leaf.setFont(0, font)
        finally:
            self.tree.blockSignals(False)

    # -- filter --------------------------------------------------------------------------------

    def apply_filter(self, text: str) -> None:
        """Show only the fields whose name (topic and key) holds every word of ``text``."""
        words = [w.lower() for w in str(text).split()]
        iterator = QTreeWidgetItemIterator(self.tree)
        items: list[QTreeWidgetItem] = []
        while iterator.value() is not None:
            items.append(iterator.value())
            iterator += 1
        if not words:
            for item in items:
                item.setHidden(False)
            return
        for item in items:
            item.setHidden(True)
        for fid, leaf in self._leaves.items():
            name = f'{fid[0]} {fid[1]}'.lower()
            if all(w in name for w in words):
                leaf.setHidden(False)
                parent: Any = leaf.parent()
                while parent is not None:
                    parent.setHidden(False)
                    parent.setExpanded(True)
                    parent = parent.parent()
