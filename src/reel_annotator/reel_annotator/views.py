"""State views: what the robot was doing at the playhead (Fig 5.2 d).

A view is a :class:`StateView`: ``accepts(bag)`` says whether it can show a bag, ``widget()``
is its Qt widget and ``show_at(t_ns)`` shows the state at bag time ``t_ns``. The main window
asks every registered view class (:func:`register_view`, in registration order) and shows the
accepting ones as tabs. A domain added later registers its own view::

    from reel_annotator.views import StateView, register_view

    @register_view
    class SwimmerView(StateView):
        title = 'Swimmer'
        @classmethod
        def accepts(cls, bag): return '/swimmer/joints' in bag.tracks
        ...

Built in:

* :class:`ArmView` (bags with ``/joint_states`` and ``/ball/odom``): a side view of the MH5F's
  links with the plate, and a top view of the 0.5 m x 0.25 m plate with the ball, its
  velocity and the downhill direction (Eq. 3.4-3.6); for a bag of the simulator's code task
  (metadata ``custom_data`` ``domain: arm-code``, the recorder's ``domain`` parameter) the
  0.25 m square plate and the code's tilt (:mod:`arm_sim.task_code`);
* :class:`StatePlotView` (any bag): the numeric fields of one topic plotted over time, with a
  cursor at the playhead;
* :class:`RawView` (any bag): the message of one topic at the playhead, field by field, or
  its CDR bytes in hex when its type is unknown.

Views decode only the messages they show (``latest_at``); a view that is not visible does
no work until it is shown.
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt
from PySide6.QtGui import QBrush, QColor, QFont, QPainter, QPaintEvent, QPen, QPolygonF
from PySide6.QtWidgets import (
    QComboBox,
    QLabel,
    QPlainTextEdit,
    QVBoxLayout,
    QWidget,
)

from arm_sim import interfaces as ifc
from idrrl_common.errors import ConfigError

# Topics of this many messages or fewer are plotted whole (at most MAX_SAMPLES of them
# decoded); larger ones in a window of WINDOW_MESSAGES around the playhead.
WHOLE_SERIES_LIMIT = 20_000
MAX_SAMPLES = 1500
WINDOW_MESSAGES = 1000
MAX_PLOT_FIELDS = 12
HEX_BYTES = 512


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


_REGISTRY: list[type[StateView]] = []


def register_view(cls: type[StateView]) -> type[StateView]:
    """Register a view class (usable as a decorator); registering twice is a no-op."""
    if not (isinstance(cls, type) and issubclass(cls, StateView)):
        msg = f'register_view needs a StateView subclass, got {cls!r}'
        raise TypeError(msg)
    if cls not in _REGISTRY:
        _REGISTRY.append(cls)
    return cls


def registered_views() -> tuple[type[StateView], ...]:
    return tuple(_REGISTRY)


def views_for(bag: Any) -> list[StateView]:
    """One instance of every registered view that accepts ``bag``, in registration order."""
    return [cls(bag) for cls in _REGISTRY if cls.accepts(bag)]


# --------------------------------------------------------------------------------------------
# The arm
# --------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def _arm_params() -> Any:
    from arm_sim.physics import ArmParams

    return ArmParams()


def arm_task_of(bag: Any) -> str:
    """``'code'`` for a bag of the simulator's code task (metadata ``custom_data``
    ``domain: arm-code``), else ``'text'``."""
    from arm_sim.sim_core import task_of_domain

    custom = getattr(bag, 'custom_data', None)
    return task_of_domain(custom.get('domain') if isinstance(custom, dict) else None)


def _tilted(x_tilt: float, y_tilt: float) -> np.ndarray:
    """Plate to world rotation (3, 3) lowering the +x edge by ``x_tilt`` and the +y edge by
    ``y_tilt`` (the convention of :func:`arm_sim.physics.plate_pose`)."""
    cx, sx, cy, sy = math.cos(x_tilt), math.sin(x_tilt), math.cos(y_tilt), math.sin(y_tilt)
    about_y = np.array([[cx, 0.0, sx], [0.0, 1.0, 0.0], [-sx, 0.0, cx]])
    about_x = np.array([[1.0, 0.0, 0.0], [0.0, cy, sy], [0.0, -sy, cy]])
    return about_y @ about_x


class ArmState:
    """What the arm view draws, computed from one /joint_states and one /ball/odom message.

    ``task`` (:data:`arm_sim.sim_core.TASKS`) is the simulator's: ``'text'`` (Eq. 3.4: the
    ball's x follows roll = u + b, y pitch = l + r; a 0.5 m x 0.25 m plate) or ``'code'`` (x
    follows pitch = u + b - l, y roll = r + t; a 0.25 m square plate). ``x_tilt_rad`` /
    ``y_tilt_rad`` are the angles that send the ball along x / y. Both draw the same MH5F
    links.
    """

    def __init__(self, joints: dict[str, float], ball_xy: tuple[float, float] | None,
                 ball_v: tuple[float, float] | None, task: str = 'text') -> None:
        from arm_sim.physics import (
            JOINT_NAMES,
            USED_JOINT_INDICES,
            link_points,
            plate_angles,
            plate_pose,
            side_view_points,
        )
        from arm_sim.sim_core import TASKS

        if task not in TASKS:
            msg = f'task = {task!r} is invalid: expected one of {TASKS}'
            raise ConfigError(msg)
        params = _arm_params()
        self.task = task
        self.q = np.array([float(joints.get(n, 0.0)) for n in JOINT_NAMES])
        self.side = side_view_points(self.q, params.geometry)  # (7, 2): x forward, z up
        if task == 'code':
            from arm_sim import task_code

            pitch, roll = task_code.plate_angles(self.q[list(task_code.JOINT_INDICES)])
            self.pitch_rad, self.roll_rad = float(pitch), float(roll)
            self.x_tilt_rad, self.y_tilt_rad = self.pitch_rad, self.roll_rad
            half = task_code.CodeArmParams().half_size_m
            self.plate_half = (half, half)
            centre = link_points(self.q, params.geometry)[-1]
            rotation = _tilted(self.x_tilt_rad, self.y_tilt_rad)
            local = np.array([[half, half, 0.0], [-half, half, 0.0], [-half, -half, 0.0],
                              [half, -half, 0.0]])
            corners = centre + local @ rotation.T
        else:
            pitch, roll = plate_angles(self.q[list(USED_JOINT_INDICES)])
            self.pitch_rad, self.roll_rad = float(pitch), float(roll)
            self.x_tilt_rad, self.y_tilt_rad = self.roll_rad, self.pitch_rad
            pose = plate_pose(self.q, params)
            centre, rotation, corners = pose.centre_m, pose.rotation, pose.corners_m
            self.plate_half = params.plate_half_sizes_m
        self.plate_side = corners[:, [0, 2]]
        self.ball_xy = ball_xy
        self.ball_v = ball_v
        self.ball_side: tuple[float, float] | None = None
        if ball_xy is not None:
            world = centre + rotation @ np.array([ball_xy[0], ball_xy[1], 0.02])
            self.ball_side = (float(world[0]), float(world[2]))

    @property
    def on_plate(self) -> bool:
        if self.ball_xy is None:
            return False
        return abs(self.ball_xy[0]) <= self.plate_half[0] and abs(
            self.ball_xy[1]) <= self.plate_half[1]


def joint_positions(message: Any) -> dict[str, float]:
    """``name -> position`` of a decoded sensor_msgs/JointState (``{}`` if malformed)."""
    msg = getattr(message, 'msg', None)
    if msg is None:
        return {}
    names = list(getattr(msg, 'name', []))
    positions = list(getattr(msg, 'position', []))
    return {str(n): float(p) for n, p in zip(names, positions, strict=False)
            if math.isfinite(float(p))}


def ball_state(message: Any) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """Ball ``(x, y)`` and ``(vx, vy)`` of a decoded nav_msgs/Odometry (plate frame)."""
    msg = getattr(message, 'msg', None)
    if msg is None:
        return None
    try:
        p = msg.pose.pose.position
        v = msg.twist.twist.linear
        return (float(p.x), float(p.y)), (float(v.x), float(v.y))
    except AttributeError:
        return None


class ArmCanvas(QWidget):
    """Paints an :class:`ArmState`: side view on the left, plate top view on the right."""

    def __init__(self) -> None:
        super().__init__()
        self.state: ArmState | None = None
        self.caption = 'no state yet'
        self.setMinimumSize(320, 160)

    def set_state(self, state: ArmState | None, caption: str) -> None:
        self.state = state
        self.caption = caption
        self.update()

    def paintEvent(self, event: QPaintEvent) -> None:  # noqa: N802 (Qt API)
        painter = QPainter(self)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing, True)
        painter.fillRect(self.rect(), QColor('#ffffff'))
        w, h = self.width(), self.height()
        side_box = QRectF(8, 24, w * 0.5 - 12, h - 32)
        top_box = QRectF(w * 0.5 + 4, 24, w * 0.5 - 12, h - 32)
        painter.setPen(QColor(60, 60, 60))
        font = QFont(painter.font())
        font.setPointSizeF(8.5)
        painter.setFont(font)
        painter.drawText(QRectF(8, 2, w - 16, 20), Qt.AlignmentFlag.AlignLeft, self.caption)
        if self.state is None:
            painter.end()
            return
        self._paint_side(painter, side_box, self.state)
        self._paint_top(painter, top_box, self.state)
        painter.end()

    @staticmethod
    def _paint_side(painter: QPainter, box: QRectF, s: ArmState) -> None:
        painter.setPen(QColor(120, 120, 120))
        painter.drawText(box.adjusted(0, 0, 0, 0), Qt.AlignmentFlag.AlignTop, 'side view (x, z)')
        # World window: x -0.2 .. 0.95 m, z 0 .. 0.9 m, to scale, centred in the box.
        xmin, xmax, zmin, zmax = -0.2, 0.95, -0.02, 0.9
        scale = min(box.width() / (xmax - xmin), (box.height() - 16) / (zmax - zmin))
        left = box.left() + (box.width() - (xmax - xmin) * scale) / 2
        bottom = box.bottom() - (box.height() - 16 - (zmax - zmin) * scale) / 2

        def to_px(x: float, z: float) -> QPointF:
            return QPointF(left + (x - xmin) * scale, bottom - (z - zmin) * scale)

        painter.setPen(QPen(QColor(150, 150, 150), 2))
        painter.drawLine(to_px(-0.2, 0.0), to_px(0.95, 0.0))  # the floor
        link_pen = QPen(QColor(70, 90, 140), 6)
        link_pen.setCapStyle(Qt.PenCapStyle.RoundCap)
        painter.setPen(link_pen)
        points = [to_px(float(x), float(z)) for x, z in s.side[:6]]
        for a, b in zip(points, points[1:], strict=False):
            painter.drawLine(a, b)
        painter.setPen(QPen(QColor(30, 30, 30), 1))
        painter.setBrush(QBrush(QColor(240, 200, 80)))
        for p in points[1:5]:
            painter.drawEllipse(p, 4, 4)
        painter.setBrush(QBrush(QColor(170, 170, 190)))
        painter.setPen(QPen(QColor(90, 90, 110), 1))
        painter.drawPolygon(QPolygonF([to_px(float(x), float(z)) for x, z in s.plate_side]))
        if s.ball_side is not None:
            painter.setBrush(QBrush(QColor(200, 50, 50) if s.on_plate else QColor(120, 0, 0)))
            painter.drawEllipse(to_px(*s.ball_side), 5, 5)

    @staticmethod
    def _paint_top(painter: QPainter, box: QRectF, s: ArmState) -> None:
        painter.setPen(QColor(120, 120, 120))
        what = 'plate from above' + (' (code task)' if s.task == 'code' else '')
        painter.drawText(box, Qt.AlignmentFlag.AlignTop,
                         f'{what}: pitch {math.degrees(s.pitch_rad):+.1f}\u00b0, '
                         f'roll {math.degrees(s.roll_rad):+.1f}\u00b0')
        hx, hy = s.plate_half
        margin = 1.25
        area = box.adjusted(0, 18, 0, 0)
        scale = min(area.width() / (2 * hx * margin), area.height() / (2 * hy * margin))
        cx, cy = area.center().x(), area.center().y()

        def to_px(x: float, y: float) -> QPointF:  # plate frame: x right, y up
            return QPointF(cx + x * scale, cy - y * scale)

        plate = QRectF(to_px(-hx, hy), to_px(hx, -hy))
        # Shade by tilt: x_tilt lowers +x, y_tilt lowers +y (the ball's way; text: roll and
        # pitch, code: pitch and roll).
        painter.setPen(QPen(QColor(90, 90, 110), 1))
        painter.setBrush(QBrush(QColor(220, 222, 235)))
        painter.drawRect(plate)
        down = QPointF(math.sin(s.x_tilt_rad), math.sin(s.y_tilt_rad))
        length = math.hypot(down.x(), down.y())
        if length > 1e-6:
            k = min(hy * 0.9, 3.0 * length) / length
            painter.setPen(QPen(QColor(90, 90, 160), 2))
            painter.drawLine(to_px(0, 0), to_px(down.x() * k, down.y() * k))
        if s.ball_xy is not None:
            bx, by = s.ball_xy
            centre = to_px(bx, by)
            painter.setPen(QPen(QColor(30, 30, 30), 1))
            painter.setBrush(QBrush(QColor(200, 50, 50) if s.on_plate else QColor(120, 0, 0)))
            painter.drawEllipse(centre, 6, 6)
            if s.ball_v is not None:
                vx, vy = s.ball_v
                painter.setPen(QPen(QColor(200, 50, 50), 2))
                painter.drawLine(centre, to_px(bx + 0.3 * vx, by + 0.3 * vy))


@register_view
class ArmView(StateView):
    """Side view of the arm and top view of the plate (see the module docstring)."""

    title = 'Arm'

    def __init__(self, bag: Any) -> None:
        super().__init__(bag)
        self._canvas = ArmCanvas()
        self._shown: tuple[int, int] | None = None
        self.state: ArmState | None = None
        self.task = arm_task_of(bag)

    @classmethod
    def accepts(cls, bag: Any) -> bool:
        tracks = getattr(bag, 'tracks', {})
        js = tracks.get(ifc.JOINT_STATES)
        odom = tracks.get(ifc.BALL_ODOM)
        return (js is not None and odom is not None
                and js.type_name == 'sensor_msgs/msg/JointState'
                and odom.type_name == 'nav_msgs/msg/Odometry')

    def widget(self) -> QWidget:
        return self._canvas

    def show_at(self, t_ns: int) -> None:
        ij = self.bag.index_at(ifc.JOINT_STATES, t_ns)
        ib = self.bag.index_at(ifc.BALL_ODOM, t_ns)
        if (ij, ib) == self._shown:
            return
        self._shown = (ij, ib)
        if ij < 0:
            self.state = None
            self._canvas.set_state(None, 'before the first /joint_states message')
            return
        js = self.bag.message(ifc.JOINT_STATES, ij)
        ball = ball_state(self.bag.message(ifc.BALL_ODOM, ib)) if ib >= 0 else None
        joints = joint_positions(js)
        self.state = ArmState(joints, ball[0] if ball else None, ball[1] if ball else None,
                              self.task)
        origin = self.bag.start_ns
        caption = f'/joint_states at {(js.log_time_ns - origin) / 1e9:.3f} s'
        if ball is not None:
            x, y = ball[0]
            caption += f'; ball x {x:+.3f} m, y {y:+.3f} m'
            if not self.state.on_plate:
                caption += ' (off the plate)'
        self._canvas.set_state(self.state, caption)


# --------------------------------------------------------------------------------------------
# Generic views
# --------------------------------------------------------------------------------------------

def numeric_fields(fields: dict[str, Any]) -> dict[str, float]:
    """The scalar numeric fields of a flattened message (arrays of up to 12 expanded)."""
    out: dict[str, float] = {}
    for key, value in fields.items():
        if key.startswith('header.stamp') or isinstance(value, str):
            continue
        if isinstance(value, bool | int | float | np.number) and not isinstance(value, bool):
            out[key] = float(value)
        elif isinstance(value, np.ndarray) and value.dtype.kind in 'iuf' and value.ndim == 1 \
                and 0 < value.shape[0] <= MAX_PLOT_FIELDS:
            for i, v in enumerate(value.tolist()):
                out[f'{key}[{i}]'] = float(v)
    return out


class _LazyView(StateView):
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


def _topic_combo(bag: Any) -> QComboBox:
    combo = QComboBox()
    for name, track in bag.tracks.items():
        combo.addItem(f'{name}  ({track.type_name or "unknown type"}, {track.count})', name)
    return combo


class _ShowAware(QWidget):
    def __init__(self, on_show: Any) -> None:
        super().__init__()
        self._on_show = on_show

    def showEvent(self, event: Any) -> None:  # noqa: N802 (Qt API)
        super().showEvent(event)
        self._on_show()


@register_view
class StatePlotView(_LazyView):
    """Numeric fields of one topic over time with a playhead cursor (pyqtgraph)."""

    title = 'State plots'

    def __init__(self, bag: Any) -> None:
        super().__init__(bag)
        import pyqtgraph as pg

        from reel_annotator.time_axis import TimeAxis

        self._pg = pg
        self._widget = _ShowAware(self.refresh)
        layout = QVBoxLayout(self._widget)
        layout.setContentsMargins(2, 2, 2, 2)
        self.combo = _topic_combo(bag)
        self.time_axis = TimeAxis()
        self.time_axis.set_origin(getattr(bag, 'start_ns', 0))
        self.plot = pg.PlotWidget(background='w', axisItems={'bottom': self.time_axis})
        self.plot.addLegend(offset=(5, 5), labelTextSize='7pt')
        self.plot.showGrid(x=True, y=True, alpha=0.2)
        self.cursor = pg.InfiniteLine(angle=90, pen=pg.mkPen('#d01c1c'))
        self.note = QLabel('')
        layout.addWidget(self.combo)
        layout.addWidget(self.plot, 1)
        layout.addWidget(self.note)
        self._plotted: tuple[str, int, int] | None = None  # topic, index window
        self.combo.setCurrentIndex(self._default_topic())
        self.combo.currentIndexChanged.connect(lambda _: self.refresh())

    @classmethod
    def accepts(cls, bag: Any) -> bool:
        return bool(getattr(bag, 'tracks', None))

    def widget(self) -> QWidget:
        return self._widget

    def _default_topic(self) -> int:
        names = list(self.bag.tracks)
        for i, name in enumerate(names):
            if name not in (ifc.CLOCK, ifc.EPISODE_EVENTS, ifc.COMMANDS):
                return i
        return 0

    def _window(self, topic: str, t_ns: int) -> tuple[int, int]:
        count = self.bag.tracks[topic].count
        if count <= WHOLE_SERIES_LIMIT:
            return 0, count
        centre = max(0, self.bag.index_at(topic, t_ns))
        lo = max(0, min(centre - WINDOW_MESSAGES // 2, count - WINDOW_MESSAGES))
        return lo, min(count, lo + WINDOW_MESSAGES)

    def _render(self, t_ns: int) -> None:
        topic = self.combo.currentData()
        if topic is None:
            return
        if self._plotted is None or self._plotted[0] != topic or not self._inside_middle(
                t_ns, topic):
            lo, hi = self._window(topic, t_ns)
            self._plot(topic, lo, hi)
            self._plotted = (topic, lo, hi)
        self.cursor.setValue((t_ns - self.bag.start_ns) / 1e9)

    def _inside_middle(self, t_ns: int, topic: str) -> bool:
        """Whether the plotted window still suits the playhead (whole series always do;
        a window while the playhead is in its middle half, or at a bag end)."""
        if self._plotted is None:
            return False
        _, lo, hi = self._plotted
        count = self.bag.tracks[topic].count
        if lo == 0 and hi == count:
            return True
        i = self.bag.index_at(topic, t_ns)
        quarter = (hi - lo) // 4
        return (lo + quarter <= i <= hi - quarter or (lo == 0 and i < hi - quarter)
                or (hi == count and i > lo + quarter))

    def _plot(self, topic: str, lo: int, hi: int) -> None:
        pg = self._pg
        self.plot.clear()
        self.plot.addItem(self.cursor)
        step = max(1, math.ceil((hi - lo) / MAX_SAMPLES))
        columns: dict[str, list[float]] = {}
        times: list[float] = []
        undecodable = None
        origin = self.bag.start_ns
        for i in range(lo, hi, step):
            decoded = self.bag.message(topic, i)
            if decoded.msg is None:
                undecodable = decoded.error
                break
            values = numeric_fields(decoded.fields)
            times.append((decoded.log_time_ns - origin) / 1e9)
            for k, v in values.items():
                columns.setdefault(k, [math.nan] * (len(times) - 1)).append(v)
            for col in columns.values():
                if len(col) < len(times):
                    col.append(math.nan)
        if undecodable is not None:
            self.note.setText(f'{topic}: no plot: {undecodable}')
            return
        shown = list(columns)[:MAX_PLOT_FIELDS]
        x = np.asarray(times)
        for n, key in enumerate(shown):
            self.plot.plot(x, np.asarray(columns[key]), name=key,
                           pen=pg.mkPen(pg.intColor(n, hues=max(len(shown), 1)), width=1.5))
        extra = len(columns) - len(shown)
        note = f'{topic}: messages {lo}..{hi - 1}' + (f' (every {step}th)' if step > 1 else '')
        if extra > 0:
            note += f'; {extra} more fields not shown'
        self.note.setText(note)


@register_view
class RawView(_LazyView):
    """The message of one topic at the playhead: fields, or hex bytes of an unknown type."""

    title = 'Raw message'

    def __init__(self, bag: Any) -> None:
        super().__init__(bag)
        self._widget = _ShowAware(self.refresh)
        layout = QVBoxLayout(self._widget)
        layout.setContentsMargins(2, 2, 2, 2)
        self.combo = _topic_combo(bag)
        self.text = QPlainTextEdit()
        self.text.setReadOnly(True)
        self.text.setLineWrapMode(QPlainTextEdit.LineWrapMode.NoWrap)
        font = QFont('monospace')
        font.setStyleHint(QFont.StyleHint.Monospace)
        font.setPointSizeF(8.5)
        self.text.setFont(font)
        layout.addWidget(self.combo)
        layout.addWidget(self.text, 1)
        self._shown: tuple[str, int] | None = None
        self.combo.currentIndexChanged.connect(lambda _: self.refresh())

    @classmethod
    def accepts(cls, bag: Any) -> bool:
        return bool(getattr(bag, 'tracks', None))

    def widget(self) -> QWidget:
        return self._widget

    def _render(self, t_ns: int) -> None:
        topic = self.combo.currentData()
        if topic is None:
            return
        index = self.bag.index_at(topic, t_ns)
        if (topic, index) == self._shown:
            return
        self._shown = (topic, index)
        self.text.setPlainText(describe_message(self.bag, topic, index))


def describe_message(bag: Any, topic: str, index: int) -> str:
    """The text of the raw view for message ``index`` of ``topic`` (-1: none yet)."""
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
