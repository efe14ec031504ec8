"""The main window's actions, menus, toolbar and keyboard shortcuts (one table of them).

Every command is a ``QAction`` with its shortcuts, added to the window so the shortcuts work
wherever the focus is (except where a text field needs the key). :data:`SHORTCUTS` is the
list the README prints.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from PySide6.QtCore import Qt
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (
    QAbstractItemView,
    QDialog,
    QDialogButtonBox,
    QHeaderView,
    QTableWidget,
    QTableWidgetItem,
    QToolBar,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from reel_annotator.annotation_panel import PRESETS, make_undo_actions
from reel_annotator.icons import PAINTERS, icon

if TYPE_CHECKING:
    from reel_annotator.main_window import MainWindow


@dataclass(frozen=True)
class Command:
    name: str
    text: str
    keys: tuple[str, ...]
    menu: str
    tip: str
    checkable: bool = False
    toolbar: bool = False
    short: str = ''  # the toolbar's text (default: ``text``), short so the bar fits 1024 px


COMMANDS: tuple[Command, ...] = (
    Command('open', '&Open...', ('Ctrl+O',), 'File', 'open a run, an episode bag or an .mcap'),
    Command('save', '&Save annotations', ('Ctrl+S',), 'File',
            'write the annotation file now (autosave does it after every change)'),
    Command('export', '&Export annotations as bag...', ('Ctrl+E',), 'File',
            'write the annotations into a new bag (/reward_annotations)'),
    Command('send', 'Send to &learner', ('Ctrl+Return',), 'File',
            'publish the annotations on /reward_annotations (reliable, transient local)'),
    Command('quit', '&Quit', ('Ctrl+Q',), 'File', 'close the window (annotations are saved)'),
    Command('select_all', 'Select whole &episode', ('Ctrl+A',), 'Edit',
            'select the whole episode as the span to annotate'),
    # Escape and Enter act in the timeline only (TimelineView.keyPressEvent): as window
    # shortcuts they would steal the keys that end an edit in the table or the value field.
    Command('clear_selection', 'Clear selection', (), 'Edit',
            'clear the range (Escape in the timeline)'),
    Command('delete', '&Delete annotation', ('Delete', 'Backspace'), 'Edit',
            'delete the selected annotation(s)'),
    Command('annotation_mode', '&Annotation mode', ('A',), 'Edit',
            'drag over the topic rows selects a span to annotate', checkable=True,
            toolbar=True, short='Annotate'),
    Command('apply_value', 'Apply editor value', (), 'Edit',
            'give the selection the reward in the editor (Enter in the timeline or the '
            'value field)'),
    Command('play', '&Play/Pause', ('Space',), 'Playback', 'play or pause', toolbar=True,
            short='Play'),
    Command('prev', 'Previous message', ('Left',), 'Playback', 'step to the previous message',
            toolbar=True, short='< Msg'),
    Command('next', 'Next message', ('Right',), 'Playback', 'step to the next message',
            toolbar=True, short='Msg >'),
    Command('start', 'Go to start', ('Home',), 'Playback', 'jump to the bag start',
            toolbar=True, short='|<'),
    Command('end', 'Go to end', ('End',), 'Playback', 'jump to the bag end', toolbar=True,
            short='>|'),
    Command('slower', 'Slower', ('[',), 'Playback', 'halve the speed (down to 1/16x)',
            toolbar=True),
    Command('faster', 'Faster', (']',), 'Playback', 'double the speed (up to 16x)',
            toolbar=True),
    Command('reverse', '&Reverse', ('R',), 'Playback', 'play backwards', checkable=True,
            toolbar=True),
    Command('loop', '&Loop', ('L',), 'Playback', 'loop (inside the selection if there is one)',
            checkable=True, toolbar=True),
    Command('prev_episode', 'Previous episode', ('PgUp',), 'Playback', 'open the previous '
            'episode of the run'),
    Command('next_episode', 'Next episode', ('PgDown',), 'Playback', 'open the next episode'),
    Command('publish', 'Publish topics during playback...', (), 'Playback',
            'publish chosen topics with their recorded QoS, plus /clock', checkable=True),
    Command('zoom_in', 'Zoom &in', ('+', '='), 'View', 'zoom in around the playhead',
            toolbar=True, short='Zoom +'),
    Command('zoom_out', 'Zoom &out', ('-',), 'View', 'zoom out', toolbar=True,
            short='Zoom -'),
    Command('zoom_fit', 'Zoom to &fit', ('F',), 'View', 'show the whole episode', toolbar=True,
            short='Fit'),
    Command('pan_left', 'Pan left', ('Shift+Left',), 'View', 'pan 5% to the left'),
    Command('pan_right', 'Pan right', ('Shift+Right',), 'View', 'pan 5% to the right'),
    Command('absolute_time', '&Absolute bag time', (), 'View',
            'show times as absolute bag (log) time instead of episode time (seconds from the '
            'bag start)', checkable=True),
    Command('reset_layout', '&Reset layout', (), 'View',
            'the default layout: the timeline across the top, the docks in one row under it'),
)

# (keys, what) for the README and the Help menu.
SHORTCUTS: tuple[tuple[str, str], ...] = tuple(
    (' / '.join(c.keys), c.text.replace('&', '').rstrip('.')) for c in COMMANDS if c.keys
) + tuple((k, f'preset reward {v:+g}') for v, k in PRESETS) + (
    ('Ctrl+Z / Ctrl+Y', 'undo / redo'),
    ('Enter (timeline, value field)', 'apply the editor value'),
    ('Escape (timeline)', 'clear the selection'),
    ('Ctrl+wheel', 'zoom around the mouse'),
    ('wheel, middle/right drag, Shift+drag', 'pan'),
    ('double-click a span', 'edit its reward'),
)


def build_actions(window: MainWindow, handlers: dict[str, Callable[..., object]]
                  ) -> dict[str, QAction]:
    """Create the actions, menus and toolbar of ``window``; returns actions by name."""
    actions: dict[str, QAction] = {}
    menus = {name: window.menuBar().addMenu('&' + name)
             for name in ('File', 'Edit', 'Playback', 'View', 'Help')}
    toolbar = QToolBar('Playback')
    toolbar.setObjectName('playback-toolbar')
    toolbar.setFocusPolicy(Qt.FocusPolicy.NoFocus)
    window.addToolBar(toolbar)
    for cmd in COMMANDS:
        action = QAction(cmd.text, window)
        action.setShortcuts([QKeySequence(k) for k in cmd.keys])
        action.setToolTip(f'{cmd.tip} ({", ".join(cmd.keys)})' if cmd.keys else cmd.tip)
        action.setStatusTip(cmd.tip)
        action.setCheckable(cmd.checkable)
        if cmd.short:
            action.setIconText(cmd.short)
        handler = handlers[cmd.name]
        if cmd.checkable:
            action.toggled.connect(handler)
        else:
            action.triggered.connect(lambda _=False, h=handler: h())
        window.addAction(action)
        menus[cmd.menu].addAction(action)
        if cmd.toolbar:
            if cmd.name in PAINTERS:
                action.setIcon(icon(cmd.name))
            toolbar.addAction(action)
        actions[cmd.name] = action
    for value, key in PRESETS:
        action = QAction(f'Reward {value:+g}', window)
        action.setShortcut(QKeySequence(key))
        action.triggered.connect(lambda _=False, v=value: window.apply_reward(v))
        window.addAction(action)
        menus['Edit'].addAction(action)
        actions[f'preset_{key}'] = action
    undo, redo = make_undo_actions(lambda: window.store, window)
    for action in (undo, redo):
        window.addAction(action)
        menus['Edit'].insertAction(menus['Edit'].actions()[0], action)
    actions['undo'], actions['redo'] = undo, redo
    shortcuts = QAction('Keyboard shortcuts', window)
    shortcuts.triggered.connect(window.show_shortcuts)
    menus['Help'].addAction(shortcuts)
    actions['shortcuts'] = shortcuts
    # Icons only (the name and the keys are in each tooltip), except the annotation mode,
    # whose state matters when dragging: its button says "Annotate" beside its icon.
    toolbar.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonIconOnly)
    for button in toolbar.findChildren(QToolButton):
        button.setFocusPolicy(Qt.FocusPolicy.NoFocus)
    annotate = toolbar.widgetForAction(actions['annotation_mode'])
    if isinstance(annotate, QToolButton):
        annotate.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
    return actions


def shortcuts_dialog(parent: QWidget) -> QDialog:
    """Help > Keyboard shortcuts: :data:`SHORTCUTS` as a read-only table, keys then action."""
    dialog = QDialog(parent)
    dialog.setWindowTitle('Keyboard shortcuts')
    dialog.setObjectName('shortcuts-dialog')
    table = QTableWidget(len(SHORTCUTS), 2, dialog)
    table.setObjectName('shortcuts-table')
    table.setHorizontalHeaderLabels(['Keys', 'Action'])
    table.verticalHeader().setVisible(False)
    table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
    table.setSelectionMode(QAbstractItemView.SelectionMode.NoSelection)
    table.setFocusPolicy(Qt.FocusPolicy.NoFocus)
    table.verticalHeader().setDefaultSectionSize(table.fontMetrics().height() + 8)
    table.setAlternatingRowColors(True)
    for row, (keys, what) in enumerate(SHORTCUTS):
        key_item = QTableWidgetItem(keys)
        font = key_item.font()
        font.setBold(True)
        key_item.setFont(font)
        table.setItem(row, 0, key_item)
        table.setItem(row, 1, QTableWidgetItem(what))
    header = table.horizontalHeader()
    header.setSectionResizeMode(0, QHeaderView.ResizeMode.ResizeToContents)
    header.setSectionResizeMode(1, QHeaderView.ResizeMode.Stretch)
    buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close, dialog)
    buttons.rejected.connect(dialog.close)
    layout = QVBoxLayout(dialog)
    layout.addWidget(table)
    layout.addWidget(buttons)
    rows_h = (table.fontMetrics().height() + 8) * len(SHORTCUTS)
    dialog.resize(600, min(760, 90 + rows_h))
    return dialog
