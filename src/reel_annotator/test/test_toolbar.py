"""The toolbar's icons and the Help menu's shortcuts table (issue 15, item 3)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from PySide6.QtGui import QColor, QImage
from PySide6.QtWidgets import QTableWidget, QToolBar, QToolButton

from reel_annotator.icons import PAINTERS, icon
from reel_annotator.window_actions import COMMANDS, SHORTCUTS

README = (Path(__file__).resolve().parents[3] / 'README.md').read_text(encoding='utf-8')


def _image(action_icon: Any) -> QImage:
    return action_icon.pixmap(32, 32).toImage()


def _ink(image: QImage) -> int:
    """Pixels with any opacity: how much the icon draws."""
    return sum(image.pixelColor(x, y).alpha() > 0
               for x in range(image.width()) for y in range(image.height()))


def test_every_toolbar_command_has_its_own_visible_icon(qapp: Any) -> None:
    names = [c.name for c in COMMANDS if c.toolbar]
    assert set(names) <= set(PAINTERS), set(names) - set(PAINTERS)
    images = {name: _image(icon(name, QColor('black'))) for name in [*names, 'pause']}
    for name, image in images.items():
        ink = _ink(image)
        assert 40 < ink < 0.8 * 32 * 32, (name, ink)  # something drawn, not a filled square
    # No two commands share a picture.
    distinct = {bytes(image.constBits()) for image in images.values()}
    assert len(distinct) == len(images)


def test_an_unknown_icon_is_named_in_the_error(qapp: Any) -> None:
    with pytest.raises(KeyError, match="'rewind'.*known: .*play"):
        icon('rewind')


def test_the_toolbar_shows_icons_and_play_turns_into_pause(
        open_window: Any, run_dir: Path, qtbot: Any) -> None:
    window = open_window(run_dir)
    (toolbar,) = window.findChildren(QToolBar)
    for action in toolbar.actions():
        assert not action.icon().isNull(), action.text()
        button = toolbar.widgetForAction(action)
        assert isinstance(button, QToolButton) and button.isVisible(), action.text()
        assert action.toolTip(), action.text()  # the name and keys, since the bar shows icons
    assert '(Space)' in window.action_map['play'].toolTip()
    annotate = toolbar.widgetForAction(window.action_map['annotation_mode'])
    assert annotate.text() == 'Annotate'
    playing = _image(icon('pause'))
    paused = _image(window.action_map['play'].icon())
    assert paused != playing
    window.action_map['play'].trigger()
    qtbot.waitUntil(lambda: window.playback.playing, timeout=2000)
    assert _image(window.action_map['play'].icon()) == playing
    assert window.action_map['play'].text() == 'Pause'
    window.action_map['play'].trigger()
    qtbot.waitUntil(lambda: not window.playback.playing, timeout=2000)
    assert _image(window.action_map['play'].icon()) == paused


def test_the_shortcuts_table_lists_every_shortcut_in_two_columns(
        open_window: Any, qtbot: Any) -> None:
    window = open_window(None)
    window.action_map['shortcuts'].trigger()
    dialog = window.shortcuts_dialog
    qtbot.waitUntil(dialog.isVisible, timeout=2000)
    assert not dialog.isModal()  # it can stay open beside the reel
    (table,) = dialog.findChildren(QTableWidget)
    assert (table.rowCount(), table.columnCount()) == (len(SHORTCUTS), 2)
    rows = [(table.item(r, 0).text(), table.item(r, 1).text()) for r in range(table.rowCount())]
    assert rows == list(SHORTCUTS)
    assert ('Space', 'Play/Pause') in rows and ('1', 'preset reward -1') in rows
    # Opening it again shows the same window, not a second one.
    window.action_map['shortcuts'].trigger()
    assert window.shortcuts_dialog is dialog


def test_the_readme_table_names_every_key_of_the_reel() -> None:
    """Each command's first key and each preset key is in the README's shortcuts table."""
    table = README.split('| keys | action |', 1)[1].split('\n\n', 1)[0]
    for keys, what in SHORTCUTS:
        first = keys.split(' / ')[0].split(' (')[0]
        if first.startswith(('wheel', 'double-click', 'Ctrl+wheel')):
            continue  # mouse gestures, described in the rows' text
        assert f'`{first}`' in table, (keys, what)
