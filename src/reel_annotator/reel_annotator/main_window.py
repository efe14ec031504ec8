"""The reel's main window: assembly of the timeline, reward graph, state views, episode list,
annotation table and editor, and the glue between them.

Layout (timeline first, :meth:`MainWindow.apply_default_layout`): the time pane across the
whole width on top -- a banner for a salvaged or damaged bag, the timeline, the reward graph
under it (one time axis, one playhead); under it one row of docks: the run's episodes (only for
a run), the state views (tabs), the annotation editor and table. The docks' layout, the window
geometry, the time convention and the last opened path are kept in ``settings`` (View > Reset
layout restores the default). Actions and shortcuts are in :mod:`reel_annotator.window_actions`.

Data flow: the :class:`~reel_annotator.loader.BagLoader` worker opens bags and hands them
over by signal; the :class:`~reel_annotator.playback.PlaybackController` owns the playhead;
the :class:`~reel_annotator.session.AnnotationSession` owns the store and its autosave. Widgets
never edit annotations directly: timeline drags, the table and the editor all go through the
store, whose change events redraw the spans everywhere.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from PySide6.QtCore import QByteArray, QItemSelectionModel, QSettings, Qt, Signal
from PySide6.QtGui import QCloseEvent, QShowEvent
from PySide6.QtWidgets import (
    QAbstractItemView,
    QDialog,
    QDockWidget,
    QFileDialog,
    QHeaderView,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QMainWindow,
    QMessageBox,
    QSplitter,
    QTableView,
    QTabWidget,
    QToolBar,
    QVBoxLayout,
    QWidget,
)

from idrrl_interfaces.annotations import AnnotationError, AnnotationSet
from reel_annotator.annotation_panel import (
    AnnotationTableModel,
    RewardDialog,
    RewardEditor,
    refresh_undo_actions,
)
from reel_annotator.banner import BagBanner, banner_lines
from reel_annotator.gui_gc import collect_garbage_in_the_gui_thread
from reel_annotator.icons import icon
from reel_annotator.loader import BagLoader, LoadResult
from reel_annotator.playback import PlaybackController
from reel_annotator.reward_plot import RewardPlot
from reel_annotator.session import AnnotationSession, annotation_target
from reel_annotator.timeline import TimelineView
from reel_annotator.timemap import format_seconds
from reel_annotator.views import StateView, views_for
from reel_annotator.window_actions import build_actions, shortcuts_dialog
from reel_annotator.window_outputs import OutputChannels, choose_topics

WINDOW_TITLE = 'Reel annotator'
PAN_STEP = 0.05
# The default layout (apply_default_layout): the docks' row under the time pane is this
# fraction of the window's height, and the episodes, state and annotation docks share its
# width in these fractions.
DOCK_HEIGHT_FRACTION = 0.27
DOCK_WIDTH_FRACTIONS = (0.16, 0.42, 0.42)
EPISODE_DOCK_MIN_W = 170  # "  12  250 steps  R -861  [3 ann.]" fits
# Bump when the docks change, so that a saved layout of another version is not restored.
LAYOUT_VERSION = 2
SETTINGS_GEOMETRY = 'window/geometry'
SETTINGS_STATE = 'window/state'
SETTINGS_LAST_PATH = 'paths/last_opened'
SETTINGS_ABSOLUTE_TIME = 'time/absolute'


def _as_bool(value: Any) -> bool:
    """A QSettings value as a bool (an INI file gives back the string 'true'/'false')."""
    if isinstance(value, str):
        return value.strip().lower() in ('1', 'true', 'yes', 'on')
    return bool(value)


def format_bag_time(t_ns: int) -> str:
    """Bag time in seconds with all nine decimals (the status bar's tooltip: the exact
    playhead)."""
    return format_seconds(t_ns, 9)


class MainWindow(QMainWindow):
    """See the module docstring.

    Test and embedding hooks: ``clock`` for playback, ``autosave_debounce_s``,
    ``sender_factory()`` (default :class:`reel_annotator.sender.AnnotationSender`) and
    ``publisher_factory(bag, topics)`` (default
    :class:`reel_annotator.ros_publish.PlaybackPublisher`).

    ``settings``: where the window keeps its geometry, dock layout, time convention and last
    opened path (the ``reel`` command passes :func:`reel_annotator.settings.user_settings`);
    None keeps nothing (tests, embedding).
    """

    loadFinished = Signal(bool, str)  # ok, message (error text when not ok)
    openFailed = Signal(str)  # the path could not be opened (the message names it)
    closed = Signal()  # the window closed (annotations flushed, threads stopped)
    rewardsShown = Signal()  # the reward graph of the shown bag is filled (or says why not)
    _autosaved = Signal(object)
    _autosave_failed = Signal(str)

    def __init__(self, *, clock: Callable[[], int] | None = None,
                 autosave_debounce_s: float = 0.5,
                 sender_factory: Callable[[], Any] | None = None,
                 publisher_factory: Callable[[Any, Sequence[str]], Any] | None = None,
                 settings: QSettings | None = None) -> None:
        super().__init__()
        self.settings = settings
        self.absolute_time = False
        collect_garbage_in_the_gui_thread()
        self.setWindowTitle(WINDOW_TITLE)
        self.resize(1280, 820)
        self._debounce_s = autosave_debounce_s
        self.outputs = OutputChannels(sender_factory, publisher_factory)
        self.source: Any = None
        self.bag: Any = None
        self.episode: int | None = None
        self.session: AnnotationSession | None = None
        self.views: list[StateView] = []
        self.table_model: AnnotationTableModel | None = None
        self.reward_dialog: RewardDialog | None = None
        self.error_dialog: QMessageBox | None = None
        self.shortcuts_dialog: QDialog | None = None
        self.last_error: str | None = None
        self._wanted_request = 0
        self._shown_request = 0
        self._quiet_failure = False
        self._syncing_selection = False
        self._store_unsubscribe: Callable[[], None] | None = None

        self.loader = BagLoader(self)
        self.loader.loaded.connect(self._on_loaded)
        self.loader.failed.connect(self._on_failed)
        self.loader.rewardsReady.connect(self._on_rewards)
        self.playback = PlaybackController(clock=clock or time.monotonic_ns, parent=self)
        self.playback.positionChanged.connect(self._on_position)
        self.playback.stateChanged.connect(self._on_playback_state)

        self.timeline = TimelineView()
        self.reward_plot = RewardPlot()
        self.splitter = QSplitter(Qt.Orientation.Vertical)
        self.splitter.setObjectName('time-pane-splitter')
        self.splitter.addWidget(self.timeline)
        self.splitter.addWidget(self.reward_plot)
        self.splitter.setStretchFactor(0, 3)
        self.splitter.setStretchFactor(1, 2)
        self.splitter.setChildrenCollapsible(False)
        self.banner = BagBanner()
        # The time pane: the damaged-bag banner over the timeline over the reward graph, the
        # whole width of the window (the docks sit under it, see apply_default_layout).
        self.time_pane = QWidget()
        pane_layout = QVBoxLayout(self.time_pane)
        pane_layout.setContentsMargins(0, 0, 0, 0)
        pane_layout.setSpacing(0)
        pane_layout.addWidget(self.banner)
        pane_layout.addWidget(self.splitter, 1)
        self.setCentralWidget(self.time_pane)

        self.episode_list = QListWidget()
        self.episode_dock = self._dock('Episodes', self.episode_list)
        self.episode_dock.hide()
        self.view_tabs = QTabWidget()
        self.state_dock = self._dock('State', self.view_tabs)
        self.table = QTableView()
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        # Columns share the dock's width (no horizontal scrolling in the default layout).
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.table.verticalHeader().setDefaultSectionSize(20)
        self.editor = RewardEditor()
        bottom = QWidget()
        bottom_layout = QVBoxLayout(bottom)
        bottom_layout.setContentsMargins(0, 0, 0, 0)
        bottom_layout.addWidget(self.editor)
        bottom_layout.addWidget(self.table, 1)
        self.annotation_dock = self._dock('Annotations', bottom)
        self._layout_applied = False
        self._banner_source: tuple[Any, list[str]] | None = None

        self.time_label = QLabel()
        self.speed_label = QLabel()
        self.info_label = QLabel()
        self.save_label = QLabel()
        status = self.statusBar()
        for label in (self.time_label, self.speed_label):
            status.addPermanentWidget(label)
        status.addWidget(self.info_label, 1)
        status.addPermanentWidget(self.save_label)

        self.action_map = build_actions(self, {
            'open': self.open_dialog, 'save': self.save_annotations,
            'export': self.export_dialog, 'send': self.send_to_learner, 'quit': self.close,
            'select_all': self.timeline.select_all,
            'clear_selection': self.clear_selection, 'delete': self.delete_selected,
            'annotation_mode': self.set_annotation_mode,
            'apply_value': lambda: self.apply_reward(self.editor.value()),
            'play': self.playback.toggle_play, 'prev': lambda: self.playback.step(False),
            'next': lambda: self.playback.step(True), 'start': self.playback.to_start,
            'end': self.playback.to_end, 'slower': self.playback.slower,
            'faster': self.playback.faster, 'reverse': self.playback.set_reverse,
            'loop': self.playback.set_loop,
            'prev_episode': lambda: self.step_episode(-1),
            'next_episode': lambda: self.step_episode(1),
            'publish': self._toggle_publishing, 'zoom_in': self.timeline.zoom_in,
            'zoom_out': self.timeline.zoom_out, 'zoom_fit': self.timeline.zoom_fit,
            'pan_left': lambda: self.timeline.pan_fraction(-PAN_STEP),
            'pan_right': lambda: self.timeline.pan_fraction(PAN_STEP),
            'reset_layout': self.reset_layout, 'absolute_time': self.set_absolute_time,
        })

        self.timeline.playheadMoved.connect(self.playback.set_position)
        self.timeline.viewChanged.connect(self.reward_plot.set_view_range)
        self.timeline.selectionChanged.connect(self._on_selection)
        self.timeline.spanEdited.connect(self._on_span_edited)
        self.timeline.spanEditRequested.connect(self.edit_span_dialog)
        self.timeline.spanSelectionChanged.connect(self._on_span_selection)
        self.timeline.selectionActivated.connect(self.new_span_dialog)
        self.timeline.enterPressed.connect(lambda: self.apply_reward(self.editor.value()))
        self.reward_plot.playheadRequested.connect(self.playback.set_position)
        self.editor.rewardChosen.connect(self.apply_reward)
        self.editor.deleteRequested.connect(self.delete_selected)
        self.episode_list.itemActivated.connect(self._on_episode_item)
        self.episode_list.itemClicked.connect(self._on_episode_item)
        self.view_tabs.currentChanged.connect(lambda _: self._show_views())
        self.table.doubleClicked.connect(self._on_table_double_click)
        self._autosaved.connect(self._on_autosaved)
        self._autosave_failed.connect(self._on_autosave_failed)
        self._update_status()
        self._set_enabled(False)
        self._layout_applied = self._restore_settings()
        if self.absolute_time:
            self.set_absolute_time(True)

    def _dock(self, title: str, widget: QWidget) -> QDockWidget:
        dock = QDockWidget(title, self)
        dock.setObjectName(title.lower())
        dock.setWidget(widget)
        dock.setFeatures(QDockWidget.DockWidgetFeature.DockWidgetMovable
                         | QDockWidget.DockWidgetFeature.DockWidgetFloatable)
        self.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, dock)
        return dock

    # -- layout and settings -------------------------------------------------------------------

    def apply_default_layout(self) -> None:
        """Timeline first: the time pane (timeline over the reward graph) across the whole
        width on top; the episodes, the state views and the annotations side by side in one
        row under it, :data:`DOCK_HEIGHT_FRACTION` of the window high. The timeline gets the
        height of all its rows (up to :data:`TIMELINE_MAX_FIT_ROWS`), the reward graph the
        rest of the pane. Also View > Reset layout."""
        self._layout_applied = True
        docks = (self.episode_dock, self.state_dock, self.annotation_dock)
        for dock in docks:
            dock.setFloating(False)
            self.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, dock)
        self.splitDockWidget(self.episode_dock, self.state_dock, Qt.Orientation.Horizontal)
        self.splitDockWidget(self.state_dock, self.annotation_dock, Qt.Orientation.Horizontal)
        self.state_dock.show()
        self.annotation_dock.show()
        self.episode_dock.setVisible(self.source is not None)
        for toolbar in self.findChildren(QToolBar):
            self.addToolBar(Qt.ToolBarArea.TopToolBarArea, toolbar)
            toolbar.show()
        width, height = max(self.width(), 640), max(self.height(), 480)
        self.resizeDocks(list(docks), [int(width * f) for f in DOCK_WIDTH_FRACTIONS],
                         Qt.Orientation.Horizontal)
        self.resizeDocks([self.state_dock], [int(height * DOCK_HEIGHT_FRACTION)],
                         Qt.Orientation.Vertical)
        self._fit_timeline_rows()

    def _fit_timeline_rows(self) -> None:
        """Give the timeline the height of its rows and the reward graph the rest."""
        total = sum(self.splitter.sizes()) or self.splitter.height() or 400
        rows = min(self.timeline.content_height(), int(total * 0.7))
        self.splitter.setSizes([rows, max(total - rows, self.reward_plot.minimumHeight())])

    def reset_layout(self) -> None:
        """View > Reset layout: the default layout now and at the next start."""
        self.apply_default_layout()
        if self.settings is not None:
            self.settings.remove(SETTINGS_STATE)
            self.settings.sync()

    def _restore_settings(self) -> bool:
        """Window geometry and dock layout from ``self.settings``; True if a layout was
        restored (an unreadable or older one is ignored: the default layout is used)."""
        settings = self.settings
        if settings is None:
            return False
        self.absolute_time = _as_bool(settings.value(SETTINGS_ABSOLUTE_TIME, False))
        geometry = settings.value(SETTINGS_GEOMETRY)
        if isinstance(geometry, QByteArray) and not geometry.isEmpty():
            self.restoreGeometry(geometry)
        state = settings.value(SETTINGS_STATE)
        return isinstance(state, QByteArray) and not state.isEmpty() and \
            bool(self.restoreState(state, LAYOUT_VERSION))

    def save_settings(self) -> None:
        """Write the window geometry, the dock layout and the time convention (on close)."""
        settings = self.settings
        if settings is None:
            return
        settings.setValue(SETTINGS_GEOMETRY, self.saveGeometry())
        settings.setValue(SETTINGS_STATE, self.saveState(LAYOUT_VERSION))
        settings.setValue(SETTINGS_ABSOLUTE_TIME, bool(self.absolute_time))
        settings.sync()

    @property
    def last_opened_path(self) -> str | None:
        """The path of the last bag or run that opened (from the settings)."""
        if self.settings is None:
            return None
        value = self.settings.value(SETTINGS_LAST_PATH)
        return str(value) if value else None

    def showEvent(self, event: QShowEvent) -> None:
        super().showEvent(event)
        if not self._layout_applied:
            self.apply_default_layout()

    # -- opening -----------------------------------------------------------------------------

    @property
    def store(self) -> Any:
        return None if self.session is None else self.session.store

    @property
    def busy(self) -> bool:
        """An open is in progress."""
        return self._wanted_request in self.loader.pending

    def open_path(self, path: str | Path, *, from_command_line: bool = False) -> int:
        """Open a run, an episode bag or an .mcap in the worker; returns the request id.

        A failure shows an error dialog; with ``from_command_line`` it only emits
        ``openFailed`` (the command line prints it and exits non-zero).
        """
        self.info_label.setText(f'opening {path} ...')
        self._quiet_failure = from_command_line
        self._wanted_request = self.loader.request(path)
        return self._wanted_request

    def open_episode(self, number: int) -> int | None:
        """Open another episode of the current run (annotations of all episodes are kept)."""
        if self.source is None:
            return None
        if number == self.episode and self.bag is not None:
            return None
        self.playback.pause()
        self.info_label.setText(f'opening episode {number} ...')
        self._quiet_failure = False
        self._wanted_request = self.loader.request(source=self.source, episode=number)
        return self._wanted_request

    def step_episode(self, delta: int) -> None:
        if self.source is None or self.episode is None:
            return
        numbers = [e.number for e in self.source.episodes]
        if self.episode in numbers:
            i = numbers.index(self.episode) + delta
            if 0 <= i < len(numbers):
                self.open_episode(numbers[i])

    def open_dialog(self) -> None:
        last = self.last_opened_path
        start = str(Path(last).parent) if last else ''
        path = QFileDialog.getExistingDirectory(self, 'Open a run or an episode bag directory',
                                                start)
        if path:
            self.open_path(path)

    def _on_failed(self, request_id: int, message: str) -> None:
        if request_id != self._wanted_request:
            return
        self.last_error = message
        self.info_label.setText('could not open: ' + message)
        self.openFailed.emit(message)
        self.loadFinished.emit(False, message)
        if not self._quiet_failure:
            box = QMessageBox(QMessageBox.Icon.Critical, 'Cannot open', message,
                              QMessageBox.StandardButton.Ok, self)
            box.setWindowModality(Qt.WindowModality.WindowModal)
            box.open()  # non-blocking: the GUI keeps running
            self.error_dialog = box

    def _on_loaded(self, request_id: int, result: LoadResult) -> None:
        if request_id != self._wanted_request:
            result.bag.close()  # superseded by a later request
            return
        try:
            self._show(result)
        except Exception as err:  # showing must not crash the GUI; report and keep going
            self._on_failed(request_id, f'{result.bag.path}: cannot be shown: '
                                        f'{type(err).__name__}: {err}')
            return
        self.loadFinished.emit(True, '')

    def _on_rewards(self, request_id: int, series: Any, note: str) -> None:
        if request_id != self._shown_request or self.bag is None:
            return  # the series of a bag no longer shown
        self.reward_plot.set_series(self.bag.start_ns, series, note)
        self.reward_plot.set_view_range(self.timeline.view_range())
        self.rewardsShown.emit()

    def _new_session(self, result: LoadResult) -> None:
        if self.session is not None:
            self.session.close()
        if self._store_unsubscribe is not None:
            self._store_unsubscribe()
        if self.table_model is not None:
            self.table_model.detach()
        target = annotation_target(result.source, result.bag)
        self.session = AnnotationSession(
            target, debounce_s=self._debounce_s,
            on_saved=lambda aset: self._autosaved.emit(aset),
            on_error=lambda err: self._autosave_failed.emit(str(err)))
        self._store_unsubscribe = self.session.store.subscribe(self._on_store_event)
        self.table_model = AnnotationTableModel(self.session.store, self._episode_origin, self)
        self.table_model.editRefused.connect(self._refused)
        self.table.setModel(self.table_model)
        self.table.selectionModel().selectionChanged.connect(self._on_table_selection)
        if self.session.read_only:
            self._show_error('Annotations opened read-only', self.session.read_only)
            self.save_label.setText('READ-ONLY')
            self.save_label.setToolTip(self.session.read_only)
        elif self.session.load_error:
            self._show_error('Annotation file not loaded', self.session.load_error)
            self.save_label.setText('autosave OFF')
        else:
            self.save_label.setText(f'annotations: {target.path.name}')
        if self.session.read_only and self.session.load_error:
            self.last_error = f'{self.session.read_only}\n{self.session.load_error}'
        if result.source is not None:
            for entry in result.source.episodes:
                if entry.start_ns is not None and entry.end_ns is not None:
                    self.session.set_episode_bounds(entry.number, entry.start_ns, entry.end_ns)

    def _show(self, result: LoadResult) -> None:
        same_run = result.source is not None and self.source is not None and \
            Path(result.source.path) == Path(self.source.path)
        self._stop_publishing()
        old_bag = self.bag
        if not same_run:
            self.source = result.source
            self._new_session(result)
        # The old views read the old bag: drop them before anything moves the playhead.
        self._clear_views()
        self.bag = result.bag
        self.episode = result.episode if result.episode is not None else 0
        if old_bag is not None and old_bag is not self.bag:
            old_bag.close()
        bag = self.bag
        if self.session is None:
            msg = 'internal error: a bag was shown without an annotation session'
            raise RuntimeError(msg)
        self.session.set_episode_bounds(self.episode, bag.start_ns, bag.end_ns)
        self.timeline.set_bag(bag)
        self._fit_timeline_rows()
        self.playback.set_bounds(bag.start_ns, bag.end_ns,
                                 [t.stamps_ns for t in bag.tracks.values()])
        self._shown_request = self._wanted_request
        self.reward_plot.set_series(bag.start_ns, None, 'reading /reward ...' if
                                    result.wants_rewards else result.reward_note)
        self.reward_plot.set_view_range(self.timeline.view_range())
        self._rebuild_views()
        self._refresh_episode_list()
        self._refresh_spans()
        self._on_position(self.playback.position_ns)
        name = f'run {self.source.run_id}, episode {self.episode}' if self.source else \
            str(bag.path)
        read_only = ' [READ-ONLY: open for editing in another window]' if \
            self.session.read_only else ''
        self.setWindowTitle(f'{WINDOW_TITLE} — {name}{read_only}')
        self._banner_source = (bag, list(result.warnings))
        self.banner.set_lines(banner_lines(bag, result.warnings, self.format_time))
        notes = []
        if bag.salvaged:
            notes.append('SALVAGED (truncated bag): ' + '; '.join(bag.warnings))
        elif result.warnings:
            notes.append('; '.join(result.warnings))
        if result.reward_note:
            notes.append(result.reward_note)
        if self.session.removed_temps:
            notes.append(f'removed {len(self.session.removed_temps)} stale temporary file(s) '
                         'of interrupted annotation saves')
        if not result.wants_rewards:
            self.rewardsShown.emit()
        self.info_label.setText(' | '.join(notes) or
                                f'{bag.message_count} messages, {len(bag.tracks)} topics')
        self.info_label.setToolTip('\n'.join(result.warnings))
        self._set_enabled(True)
        if self.settings is not None:
            opened = result.source.path if result.source is not None else bag.path
            self.settings.setValue(SETTINGS_LAST_PATH, str(opened))

    # Actions that change the annotations or send them: off in a read-only window.
    _WRITING_ACTIONS = ('save', 'send', 'delete', 'apply_value')

    def _set_enabled(self, on: bool) -> None:
        read_only = self.session is not None and self.session.read_only is not None
        for name, action in self.action_map.items():
            if name not in ('open', 'quit', 'shortcuts', 'undo', 'redo', 'reset_layout',
                            'absolute_time'):
                writing = name in self._WRITING_ACTIONS or name.startswith('preset_')
                action.setEnabled(on and not (read_only and writing))
        if self.store is not None:
            refresh_undo_actions(self.store, self.action_map['undo'], self.action_map['redo'])

    def _clear_views(self) -> None:
        for view in self.views:
            view.close()
        self.views = []
        self.view_tabs.clear()

    def _rebuild_views(self) -> None:
        self._clear_views()
        self.views = views_for(self.bag)
        for view in self.views:
            self.view_tabs.addTab(view.widget(), view.title)

    def _refresh_episode_list(self) -> None:
        self.episode_list.blockSignals(True)
        self.episode_list.clear()
        if self.source is None:
            self.episode_dock.hide()
            self.episode_list.blockSignals(False)
            return
        if self.episode_dock.isHidden():
            self.episode_dock.show()
            width = max(EPISODE_DOCK_MIN_W, int(self.width() * DOCK_WIDTH_FRACTIONS[0]))
            self.resizeDocks([self.episode_dock], [width], Qt.Orientation.Horizontal)
        counts: dict[int, int] = {}
        for ann in self.store.all():
            counts[ann.episode] = counts.get(ann.episode, 0) + 1
        for entry in self.source.episodes:
            text = f'{entry.number:5d}'
            if entry.steps is not None:
                text += f'  {entry.steps} steps'
            if entry.return_ is not None:
                text += f'  R {entry.return_:g}'
            if not entry.complete:
                text += '  (salvage)'
            if counts.get(entry.number):
                text += f'  [{counts[entry.number]} ann.]'
            item = QListWidgetItem(text)
            item.setData(Qt.ItemDataRole.UserRole, entry.number)
            self.episode_list.addItem(item)
            if entry.number == self.episode:
                self.episode_list.setCurrentItem(item)
        self.episode_list.blockSignals(False)

    def _on_episode_item(self, item: QListWidgetItem) -> None:
        self.open_episode(int(item.data(Qt.ItemDataRole.UserRole)))

    def _episode_origin(self, episode: int) -> int | None:
        if self.absolute_time:
            return 0
        if self.bag is not None and episode == self.episode:
            return int(self.bag.start_ns)
        if self.source is not None:
            for entry in self.source.episodes:
                if entry.number == episode:
                    return entry.start_ns
        return None

    # -- playhead ------------------------------------------------------------------------------

    def _on_position(self, t_ns: int) -> None:
        self.timeline.set_playhead(t_ns)
        self.timeline.follow_playhead()
        self.reward_plot.set_playhead(t_ns)
        self._show_views()
        self.outputs.advance(t_ns)
        self._update_status()

    def _show_views(self) -> None:
        if self.bag is None:
            return
        t = self.playback.position_ns
        current = self.view_tabs.currentWidget()
        for view in self.views:
            if view.widget() is current:
                view.show_at(t)

    def _on_playback_state(self) -> None:
        self.action_map['reverse'].blockSignals(True)
        self.action_map['reverse'].setChecked(self.playback.reverse)
        self.action_map['reverse'].blockSignals(False)
        label = 'Pause' if self.playback.playing else 'Play'
        self.action_map['play'].setText(label)
        self.action_map['play'].setIconText(label)
        self.action_map['play'].setIcon(icon('pause' if self.playback.playing else 'play'))
        self._update_status()

    # -- time convention ----------------------------------------------------------------------

    def format_time(self, t_ns: int) -> str:
        """A bag time as the window shows times: episode time (seconds from the bag start)
        with milliseconds, ``'12.345 s'``, or absolute bag time with View > Absolute bag
        time."""
        origin = 0 if self.absolute_time or self.bag is None else int(self.bag.start_ns)
        return format_seconds(int(t_ns) - origin)

    def time_name(self) -> str:
        return 'bag time' if self.absolute_time else 'episode time'

    def set_absolute_time(self, on: bool) -> None:
        """Show times as absolute bag time (True) or episode time (False, the default) in
        the ruler, the reward graph, the table, the status bar and the banner."""
        self.absolute_time = bool(on)
        action = self.action_map['absolute_time']
        if action.isChecked() != self.absolute_time:
            action.blockSignals(True)
            action.setChecked(self.absolute_time)
            action.blockSignals(False)
        self.timeline.set_absolute_time(self.absolute_time)
        self.reward_plot.set_absolute_time(self.absolute_time)
        if self.table_model is not None:
            self.table_model.refresh_times()
        if self._banner_source is not None:
            self.banner.set_lines(banner_lines(*self._banner_source, self.format_time))
        self._update_status()

    def _update_status(self) -> None:
        t = self.playback.position_ns
        self.time_label.setText(f'{self.time_name()} {self.format_time(t)}')
        origin = self.bag.start_ns if self.bag is not None else 0
        self.time_label.setToolTip(f'playhead: bag (log) time {format_bag_time(t)}, '
                                   f'{format_seconds(t - origin, 9)} from the episode start')
        state = 'playing' if self.playback.playing else 'paused'
        self.speed_label.setText(f'{self.playback.status_text()} {state}')

    # -- selection and annotation ------------------------------------------------------------

    def set_annotation_mode(self, on: bool) -> None:
        self.timeline.set_annotation_mode(on)
        if self.action_map['annotation_mode'].isChecked() != bool(on):
            self.action_map['annotation_mode'].setChecked(bool(on))

    def clear_selection(self) -> None:
        self.timeline.set_selection(None)
        self.timeline.select_spans([])

    def _on_selection(self, span: tuple[int, int] | None) -> None:
        self.playback.set_loop_range(span)
        if span is not None:
            self.info_label.setText(
                f'selection {(span[1] - span[0]) / 1e9:.3f} s: press 1-4 for a preset reward, '
                'Enter for the editor value, or double-click it')

    def apply_reward(self, value: float) -> None:
        """Give the range selection (a new annotation) or the selected spans this reward."""
        store = self.store
        if store is None or self.episode is None:
            return
        span = self.timeline.selection()
        try:
            if span is not None:
                ann = store.add(self.episode, span[0], span[1], float(value))
                self.timeline.set_selection(None)
                self.timeline.select_spans([ann.id])
                self.info_label.setText(f'annotated {(span[1] - span[0]) / 1e9:.3f} s with '
                                        f'{value:+g}')
                return
            ids = self.timeline.selected_span_ids()
            if not ids:
                self.info_label.setText('nothing selected: drag in the ruler or the '
                                        'annotation lane, or Ctrl+A for the whole episode')
                return
            with store.group():
                for ann_id in ids:
                    store.update(ann_id, reward=float(value))
        except AnnotationError as err:
            self._refused(str(err))

    def delete_selected(self) -> None:
        store = self.store
        ids = self.timeline.selected_span_ids()
        if store is None or not ids:
            if self.timeline.selection() is not None:
                self.timeline.set_selection(None)
            return
        try:
            with store.group():
                for ann_id in ids:
                    store.remove(ann_id)
        except AnnotationError as err:
            self._refused(str(err))

    def _on_span_edited(self, ann_id: str, start_ns: int, end_ns: int) -> None:
        try:
            self.store.update(ann_id, start_ns=start_ns, end_ns=end_ns)
        except AnnotationError as err:
            self._refused(str(err))
            self._refresh_spans()  # put the item back where the store has it

    def _on_span_selection(self, ids: list[str]) -> None:
        if ids and self.store is not None:
            self.editor.set_value(self.store.get(ids[0]).reward)
        self._select_table_rows(ids)

    def edit_span_dialog(self, ann_id: str) -> RewardDialog:
        ann = self.store.get(ann_id)
        dialog = RewardDialog(f'Reward of {(ann.end_ns - ann.start_ns) / 1e9:.3f} s',
                              ann.reward, self)

        def done() -> None:
            if dialog.chosen is not None:
                try:
                    self.store.update(ann_id, reward=dialog.chosen)
                except AnnotationError as err:
                    self._refused(str(err))

        dialog.accepted.connect(done)
        dialog.open()
        self.reward_dialog = dialog
        return dialog

    def new_span_dialog(self) -> RewardDialog | None:
        span = self.timeline.selection()
        if span is None:
            return None
        dialog = RewardDialog(f'New annotation of {(span[1] - span[0]) / 1e9:.3f} s',
                              self.editor.value(), self)

        def done() -> None:
            if dialog.chosen is not None:
                self.apply_reward(dialog.chosen)

        dialog.accepted.connect(done)
        dialog.open()
        self.reward_dialog = dialog
        return dialog

    def _on_store_event(self, event: Any) -> None:
        self._refresh_spans()
        refresh_undo_actions(self.store, self.action_map['undo'], self.action_map['redo'])
        if event.kind in ('added', 'removed', 'reset'):
            self._refresh_episode_list()

    def _refresh_spans(self) -> None:
        if self.store is None or self.episode is None:
            return
        spans = self.store.for_episode(self.episode)
        self.timeline.set_spans(spans)
        self.reward_plot.set_annotations(spans)

    def _select_table_rows(self, ids: list[str]) -> None:
        if self.table_model is None or self._syncing_selection:
            return
        self._syncing_selection = True
        try:
            selection = self.table.selectionModel()
            selection.clearSelection()
            flags = (QItemSelectionModel.SelectionFlag.Select
                     | QItemSelectionModel.SelectionFlag.Rows)
            for ann_id in ids:
                row = self.table_model.row_of(ann_id)
                if row >= 0:
                    selection.select(self.table_model.index(row, 0), flags)
        finally:
            self._syncing_selection = False

    def _on_table_selection(self, *_: Any) -> None:
        if self.table_model is None or self._syncing_selection:
            return
        rows = {i.row() for i in self.table.selectionModel().selectedRows()}
        ids = [self.table_model.annotation(r).id for r in sorted(rows)]
        mine = [i for i in ids if self.store.get(i).episode == self.episode]
        self._syncing_selection = True
        try:
            self.timeline.select_spans(mine)
        finally:
            self._syncing_selection = False
        if mine:
            self.editor.set_value(self.store.get(mine[0]).reward)

    def _on_table_double_click(self, index: Any) -> None:
        if self.table_model is None or index.column() not in (0, 3, 5):
            return  # editable cells edit; the others jump to the annotation
        ann = self.table_model.annotation(index.row())
        if ann.episode != self.episode:
            self.open_episode(ann.episode)
            return
        self.playback.set_position(ann.start_ns)

    def _refused(self, message: str) -> None:
        self.info_label.setText('refused: ' + message)

    # -- saving, sending, exporting, publishing ------------------------------------------

    def save_annotations(self) -> bool:
        if self.session is None:
            return False
        try:
            ok = self.session.save_now()
        except (AnnotationError, OSError) as err:
            self._show_error('Annotations not saved', str(err))
            return False
        if ok:
            self.save_label.setText(f'saved {time.strftime("%H:%M:%S")}')
        return ok

    def _on_autosaved(self, aset: AnnotationSet) -> None:
        self.save_label.setText(f'saved rev {aset.revision} at {time.strftime("%H:%M:%S")}')

    def _on_autosave_failed(self, message: str) -> None:
        self.save_label.setText('NOT SAVED')
        self.save_label.setToolTip(message)
        self.info_label.setText('autosave failed: ' + message)

    def send_to_learner(self) -> bool:
        """Save, then publish the saved snapshot on /reward_annotations (the sender stays up
        so that a learner started later still gets it: transient local).

        Nothing is sent unless the snapshot is durably in the annotation file first: a
        revision the learner has seen is then never reused for other content, even if the
        reel is killed right after sending.
        """
        if self.session is None:
            return False
        try:
            snapshot = self.session.save_for_send()
        except (AnnotationError, OSError) as err:
            self._show_error('Not sent', f'the annotations were not saved, so nothing was '
                             f'sent: {err}')
            return False
        self.save_label.setText(f'saved rev {snapshot.revision} at {time.strftime("%H:%M:%S")}')
        try:
            self.outputs.send(snapshot)
        except Exception as err:  # rclpy and the sender raise several types
            self._show_error('Not sent', f'{type(err).__name__}: {err}')
            return False
        self.info_label.setText(f'sent {len(snapshot)} annotations (revision '
                                f'{snapshot.revision}) to the learner')
        return True

    def export_annotations(self, out_dir: str | Path) -> bool:
        if self.store is None:
            return False
        try:
            self.outputs.export(self.store.snapshot(), out_dir)
        except Exception as err:  # SenderError, OSError: tell the user, keep running
            self._show_error('Not exported', str(err))
            return False
        self.info_label.setText(f'annotations exported to {out_dir}')
        return True

    def export_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, 'Export annotations as a new bag '
                                              'directory')
        if path:
            self.export_annotations(path)

    @property
    def sender(self) -> Any:
        return self.outputs.sender

    @property
    def publisher(self) -> Any:
        return self.outputs.publisher

    def start_publishing(self, topics: Sequence[str]) -> Any:
        """Publish ``topics`` of the current bag as the playhead moves (plus /clock)."""
        self._stop_publishing()
        if self.bag is None:
            return None
        try:
            publisher = self.outputs.start_publishing(self.bag, topics,
                                                      self.playback.position_ns)
        except Exception as err:  # rclpy errors: report, never crash
            self._show_error('Cannot publish', f'{type(err).__name__}: {err}')
            publisher = None
        self._check_publish_action(publisher is not None)
        if publisher is not None:
            skipped = getattr(publisher, 'skipped', {})
            self.info_label.setText(f'publishing {", ".join(topics)} and /clock' + (
                f'; skipped {skipped}' if skipped else ''))
        return publisher

    def _check_publish_action(self, on: bool) -> None:
        action = self.action_map['publish']
        action.blockSignals(True)
        action.setChecked(on)
        action.blockSignals(False)

    def _stop_publishing(self) -> None:
        self.outputs.stop_publishing()
        if hasattr(self, 'action_map'):
            self._check_publish_action(False)

    def _toggle_publishing(self, on: bool) -> None:
        topics = choose_topics(self, self.bag) if on and self.bag is not None else []
        if topics:
            self.start_publishing(topics)
        else:
            self._stop_publishing()

    # -- misc --------------------------------------------------------------------------

    def _show_error(self, title: str, message: str) -> None:
        self.last_error = message
        self.info_label.setText(f'{title}: {message}')
        box = QMessageBox(QMessageBox.Icon.Warning, title, message,
                          QMessageBox.StandardButton.Ok, self)
        box.setWindowModality(Qt.WindowModality.WindowModal)
        box.open()
        self.error_dialog = box

    def show_shortcuts(self) -> None:
        """Help > Keyboard shortcuts: a two-column table (keys, what), non-modal."""
        if self.shortcuts_dialog is None:
            self.shortcuts_dialog = shortcuts_dialog(self)
        self.shortcuts_dialog.show()
        self.shortcuts_dialog.raise_()

    def closeEvent(self, event: QCloseEvent) -> None:
        self.save_settings()
        self.playback.pause()
        self._stop_publishing()
        if self.session is not None:
            self.session.close()
        for problem in self.outputs.close():
            print(f'reel: {problem}', file=sys.stderr)
        for view in self.views:
            view.close()
        if self.bag is not None:
            self.bag.close()
        self.loader.shutdown()
        super().closeEvent(event)
        self.closed.emit()
