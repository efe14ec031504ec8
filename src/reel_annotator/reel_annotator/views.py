"""State views: what the robot was doing at the playhead (Fig 5.2 d).

A view is a :class:`StateView`: ``accepts(bag)`` says whether it can show a bag, ``widget()``
is its Qt widget and ``show_at(t_ns)`` shows the state at bag time ``t_ns``. The main window
asks every view class (:func:`registered_views`: the built-in ones, named by entry point in
:data:`BUILTIN_VIEWS` and imported when first asked for, then the registered ones) and shows
the accepting ones as tabs. A domain added later registers its own view::

    from reel_annotator.views import StateView, register_view

    @register_view
    class SwimmerView(StateView):
        title = 'Swimmer'
        @classmethod
        def accepts(cls, bag): return '/swimmer/joints' in bag.tracks
        ...

Built in:

* :class:`~reel_annotator.arm_view.ArmView` (bags with ``/joint_states`` and
  ``/ball/odom``): a side view of the MH5F's links with the plate, and a top view of the
  0.5 m x 0.25 m plate with the ball, its velocity and the downhill direction (Eq. 3.4-3.6);
  for a bag of the simulator's code task (metadata ``custom_data`` ``domain: arm-code``, the
  recorder's ``domain`` parameter) the 0.25 m square plate and the code's tilt
  (:mod:`arm_sim.task_code`);
* :class:`~reel_annotator.state_plot.StatePlotView` (any bag): fields of several topics at
  once, picked by name (joints by the JointState ``name`` array, other types by field path)
  in a checkable tree beside the plot that is also its legend, over a window of bag time
  with a cursor at the playhead; the window's messages are decoded in a worker thread
  (:mod:`reel_annotator.state_fields`, :mod:`reel_annotator.decode_worker`,
  :mod:`reel_annotator.field_picker`);
* :class:`~reel_annotator.raw_view.RawView` (any bag): the message of one topic at the
  playhead as a tree (nested fields, arrays with their elements, joints by name;
  :mod:`reel_annotator.message_tree`), or its CDR bytes in hex when its type is unknown;
* :class:`~reel_annotator.maze_view.MazeView` (maze bags): the maze and the robot's path;
* :class:`~reel_annotator.mario_view.MarioView` (Mario bags: ``/mario/frame`` or
  ``/mario/state``): the recorded screen nearest the playhead and the feature state (second in
  the table, so that it is a Mario bag's first tab).

Views decode only the messages they show (``latest_at``; the state plots the window around
the playhead, off the GUI thread); a view that is not visible does no work until it is
shown.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

from PySide6.QtWidgets import (
    QComboBox,
    QWidget,
)

from idrrl_common.registry import load_entry_point as load


class StateView(ABC):
    """One way of showing the state at the playhead (see the module docstring)."""

    title: ClassVar[str] = 'State'

    def __init__(self, bag: Any) -> None:
        self.bag = bag

    @classmethod
    @abstractmethod
    def accepts(cls, bag: Any) -> bool:
        """Whether this view can show ``bag`` (an :class:`~reel_annotator.bagmodel.EpisodeBag`)."""

    @abstractmethod
    def widget(self) -> QWidget:
        """The view's widget (created once)."""

    @abstractmethod
    def show_at(self, t_ns: int) -> None:
        """Show the state at bag time ``t_ns`` (cheap when nothing changed)."""

    def close(self) -> None:  # noqa: B027 (optional hook)
        """Release what the view holds (the bag is closed by its owner)."""


# The built-in views, by entry point ("module:Class"), in the order of their tabs; imported
# when first asked for (so that this module imports none of them, and the order does not
# depend on which module was imported first). Views of other domains register_view().
BUILTIN_VIEWS = (
    'reel_annotator.arm_view:ArmView',
    'reel_annotator.mario_view:MarioView',
    'reel_annotator.state_plot:StatePlotView',
    'reel_annotator.raw_view:RawView',
    'reel_annotator.maze_view:MazeView',
)
_REGISTRY: list[type[StateView]] = []


def load_entry_point(entry: str) -> type[StateView]:
    """The view class named by ``"module:Class"``."""
    cls = load(entry)
    if not (isinstance(cls, type) and issubclass(cls, StateView)):
        msg = f'view entry point {entry!r} names no StateView subclass'
        raise TypeError(msg)
    return cls


def register_view(cls: type[StateView]) -> type[StateView]:
    """Register a view class (usable as a decorator); registering twice is a no-op."""
    if not (isinstance(cls, type) and issubclass(cls, StateView)):
        msg = f'register_view needs a StateView subclass, got {cls!r}'
        raise TypeError(msg)
    if cls not in _REGISTRY:
        _REGISTRY.append(cls)
    return cls


def registered_views() -> tuple[type[StateView], ...]:
    """The built-in views (:data:`BUILTIN_VIEWS`), then the registered ones, each once."""
    views = [load_entry_point(e) for e in BUILTIN_VIEWS]
    return tuple(dict.fromkeys([*views, *_REGISTRY]))


def views_for(bag: Any) -> list[StateView]:
    """One instance of every view that accepts ``bag``, in :func:`registered_views` order."""
    return [cls(bag) for cls in registered_views() if cls.accepts(bag)]


class LazyView(StateView):
    """A view that works only while its widget is visible (it remembers the last time)."""

    def __init__(self, bag: Any) -> None:
        super().__init__(bag)
        self._pending: int | None = None

    def show_at(self, t_ns: int) -> None:
        self._pending = int(t_ns)
        if self.widget().isVisible():
            self._render(self._pending)

    def refresh(self) -> None:
        if self._pending is not None:
            self._render(self._pending)

    @abstractmethod
    def _render(self, t_ns: int) -> None: ...


def topic_combo(bag: Any) -> QComboBox:
    combo = QComboBox()
    for name, track in bag.tracks.items():
        combo.addItem(f'{name}  ({track.type_name or "unknown type"}, {track.count})', name)
    return combo


class ShowAware(QWidget):
    def __init__(self, on_show: Any) -> None:
        super().__init__()
        self._on_show = on_show

    def showEvent(self, event: Any) -> None:  # Qt API
        super().showEvent(event)
        self._on_show()
