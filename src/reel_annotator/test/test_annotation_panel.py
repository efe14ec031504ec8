"""The annotation table model over the real AnnotationStore, the editor and undo actions."""

from __future__ import annotations

from typing import Any

import pytest
from PySide6.QtCore import QModelIndex, QObject, Qt

from idrrl_interfaces.annotations import Annotation, AnnotationSet
from reel_annotator.annotation_panel import (
    COL_END,
    COL_EPISODE,
    COL_LENGTH,
    COL_REWARD,
    COL_START,
    COLUMNS,
    PRESETS,
    AnnotationTableModel,
    RewardDialog,
    RewardEditor,
    make_undo_actions,
)
from reel_annotator.store import AnnotationStore

S = 1_000_000_000
ORIGINS = {0: 100 * S, 1: 200 * S}
DISPLAY = Qt.ItemDataRole.DisplayRole
EDIT = Qt.ItemDataRole.EditRole


class Clock:
    def __init__(self) -> None:
        self.now = 1_700_000_000 * S

    def __call__(self) -> int:
        self.now += 1
        return self.now


@pytest.fixture
def store() -> AnnotationStore:
    st = AnnotationStore('run-1', clock=Clock())
    st.set_episode_bounds(0, 100 * S, 110 * S)
    st.set_episode_bounds(1, 200 * S, 210 * S)
    return st


@pytest.fixture
def model(qtbot: Any, store: AnnotationStore) -> AnnotationTableModel:
    return AnnotationTableModel(store, ORIGINS.get)


def cell(model: AnnotationTableModel, row: int, col: int, role: int = DISPLAY) -> Any:
    return model.data(model.index(row, col), role)


def test_model_passes_qt_model_tester_through_edits(qtmodeltester: Any, store: AnnotationStore,
                                                    model: AnnotationTableModel) -> None:
    qtmodeltester.check(model, force_py=True)
    a = store.add(1, 201 * S, 202 * S, -1.0)
    b = store.add(0, 101 * S, 103 * S, 0.5)
    store.add(0, 105 * S, 106 * S, 1.0)
    store.update(b.id, start_ns=104 * S, end_ns=108 * S)  # moves in the sort order
    store.remove(a.id)
    store.undo()
    qtmodeltester.check(model, force_py=True)


def test_rows_are_sorted_and_shown_from_the_episode_start(store: AnnotationStore,
                                                          model: AnnotationTableModel) -> None:
    store.add(1, 201 * S, 202_500_000_000, -1.0)
    store.add(0, 101_250_000_000, 103 * S, 0.1)
    assert model.rowCount() == 2 and model.columnCount() == len(COLUMNS)
    assert [cell(model, r, COL_EPISODE) for r in range(2)] == ['0', '1']
    assert cell(model, 0, COL_START) == '1.250' and cell(model, 0, COL_END) == '3.000'
    assert cell(model, 0, COL_LENGTH) == '1.750' and cell(model, 0, COL_REWARD) == '+0.1'
    assert cell(model, 1, COL_START, EDIT) == pytest.approx(1.0)
    assert cell(model, 1, COL_REWARD, EDIT) == -1.0
    assert model.headerData(COL_REWARD, Qt.Orientation.Horizontal) == 'Reward'
    assert cell(model, 5, 0) is None


def test_store_events_become_narrow_notifications(qtbot: Any, store: AnnotationStore,
                                                  model: AnnotationTableModel) -> None:
    first = store.add(0, 101 * S, 102 * S, 1.0)
    with qtbot.waitSignal(model.rowsInserted) as blocker:
        store.add(0, 100 * S, 100_500_000_000, -1.0)  # sorts before the first
    assert blocker.args[1:] == [0, 0]
    with qtbot.waitSignal(model.dataChanged):
        store.update(first.id, reward=-0.5)
    assert cell(model, 1, COL_REWARD) == '-0.5'
    with qtbot.waitSignal(model.rowsRemoved) as blocker:
        store.remove(first.id)
    assert blocker.args[1:] == [1, 1] and model.rowCount() == 1
    others = AnnotationSet('run-1', 99, tuple(
        Annotation(f'id{k}', 'run-1', 1, (201 + k) * S, (202 + k) * S, 1.0, 5, 5)
        for k in range(3)))
    with qtbot.waitSignal(model.modelReset):
        store.replace_all(others)  # a loaded file: everything changed
    assert model.rowCount() == 3 and cell(model, 2, COL_START) == '3.000'


def test_set_data_edits_through_the_store(store: AnnotationStore,
                                          model: AnnotationTableModel) -> None:
    ann = store.add(0, 101 * S, 102 * S, 1.0)
    assert model.setData(model.index(0, COL_REWARD), -0.25, EDIT)
    assert store.get(ann.id).reward == -0.25
    assert model.setData(model.index(0, COL_END), 4.5, EDIT)  # seconds from episode start
    assert store.get(ann.id).end_ns == 104_500_000_000
    assert model.setData(model.index(0, COL_START), '1.000000001', EDIT)
    assert store.get(ann.id).start_ns == 101 * S + 1  # ns survive the seconds column
    assert store.can_undo


@pytest.mark.parametrize(('col', 'value', 'why'), [
    (COL_REWARD, 'lots', 'not a number'),
    (COL_REWARD, float('nan'), 'not a finite number'),
    (COL_END, 0.5, 'before start_ns'),  # end before start
    (COL_END, 50.0, 'outside episode 0'),  # past the episode's end
])
def test_bad_edits_are_refused_with_the_reason(qtbot: Any, store: AnnotationStore,
                                               model: AnnotationTableModel, col: int,
                                               value: Any, why: str) -> None:
    ann = store.add(0, 101 * S, 102 * S, 1.0)
    with qtbot.waitSignal(model.editRefused) as blocker:
        assert not model.setData(model.index(0, col), value, EDIT)
    assert why in blocker.args[0]
    assert store.get(ann.id) == ann


def test_only_times_and_reward_are_editable(model: AnnotationTableModel,
                                            store: AnnotationStore) -> None:
    store.add(0, 101 * S, 102 * S, 1.0)
    editable = [c for c in range(len(COLUMNS))
                if model.flags(model.index(0, c)) & Qt.ItemFlag.ItemIsEditable]
    assert editable == [COL_START, COL_END, COL_REWARD]
    assert model.flags(QModelIndex()) == Qt.ItemFlag.NoItemFlags


def test_editor_presets_slider_and_apply(qtbot: Any) -> None:
    editor = RewardEditor()
    qtbot.addWidget(editor)
    chosen: list[float] = []
    editor.rewardChosen.connect(chosen.append)
    for button in editor.preset_buttons:
        button.click()
    assert chosen == [v for v, _ in PRESETS]
    editor.slider.setValue(-35)
    assert editor.value() == pytest.approx(-0.35)
    editor.set_value(7.5)  # beyond the slider: the slider pins at +1, the value stays
    assert editor.slider.value() == editor.slider.maximum() and editor.value() == 7.5
    editor.apply_button.click()
    assert chosen[-1] == 7.5


def test_reward_dialog_accepts_with_the_chosen_value(qtbot: Any) -> None:
    dialog = RewardDialog('edit', 0.3)
    qtbot.addWidget(dialog)
    assert dialog.editor.value() == pytest.approx(0.3)
    with qtbot.waitSignal(dialog.accepted):
        dialog.editor.preset_buttons[0].click()
    assert dialog.chosen == -1.0


def test_undo_actions_follow_the_store(qtbot: Any, store: AnnotationStore) -> None:
    owner = QObject()
    undo, redo = make_undo_actions(lambda: store, owner)
    assert not undo.isEnabled() and not redo.isEnabled()
    store.add(0, 101 * S, 102 * S, 1.0)
    from reel_annotator.annotation_panel import refresh_undo_actions

    refresh_undo_actions(store, undo, redo)
    assert undo.isEnabled()
    undo.trigger()
    assert len(store) == 0
    refresh_undo_actions(store, undo, redo)
    assert redo.isEnabled() and not undo.isEnabled()
    redo.trigger()
    assert len(store) == 1
    assert [s.toString() for s in undo.shortcuts()] == ['Ctrl+Z']
    assert 'Ctrl+Y' in [s.toString() for s in redo.shortcuts()]
