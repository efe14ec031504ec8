"""The arm's state view: a side view of the MH5F's links with the plate and a top view of
the plate with the ball (see :mod:`reel_annotator.views`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt
from PySide6.QtGui import (
    QBrush,
    QColor,
    QFont,
    QPainter,
    QPaintEvent,
    QPen,
    QPolygonF,
)
from PySide6.QtWidgets import (
    QWidget,
)

from idrrl_common.errors import ConfigError
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.arm_description import (
    CODE_JOINT_INDICES,
    CODE_PLATE_SIZE_M,
    JOINT_NAMES,
    TASKS,
    TEXT_PLATE_HALF_SIZES_M,
    USED_JOINT_INDICES,
    ArmGeometry,
    code_plate_angles,
    link_points,
    plate_angles,
    plate_pose,
    side_view_points,
    task_of_domain,
)
from reel_annotator.views import StateView


def arm_task_of(bag: Any) -> str:
    """``'code'`` for a bag of the simulator's code task (metadata ``custom_data``
    ``domain: arm-code``), else ``'text'``."""
    custom = getattr(bag, 'custom_data', None)
    return task_of_domain(custom.get('domain') if isinstance(custom, dict) else None)


def _tilted(x_tilt: float, y_tilt: float) -> np.ndarray:
    """Plate to world rotation (3, 3) lowering the +x edge by ``x_tilt`` and the +y edge by
    ``y_tilt`` (the convention of :func:`idrrl_interfaces.arm_description.plate_pose`)."""
    cx, sx, cy, sy = math.cos(x_tilt), math.sin(x_tilt), math.cos(y_tilt), math.sin(y_tilt)
    about_y = np.array([[cx, 0.0, sx], [0.0, 1.0, 0.0], [-sx, 0.0, cx]])
    about_x = np.array([[1.0, 0.0, 0.0], [0.0, cy, sy], [0.0, -sy, cy]])
    return about_y @ about_x


class ArmState:
    """What the arm view draws, computed from one /joint_states and one /ball/odom message.

    ``task`` (:data:`idrrl_interfaces.arm_description.TASKS`) is the simulator's: ``'text'``
    (Eq. 3.4: the ball's x follows roll = u + b, y pitch = l + r; a 0.5 m x 0.25 m plate) or
    ``'code'`` (x follows pitch = u + b - l, y roll = r + t; a 0.25 m square plate).
    ``x_tilt_rad`` / ``y_tilt_rad`` are the angles that send the ball along x / y. Both draw
    the same MH5F links.
    """

    def __init__(self, joints: dict[str, float], ball_xy: tuple[float, float] | None,
                 ball_v: tuple[float, float] | None, task: str = 'text') -> None:
        if task not in TASKS:
            msg = f'task = {task!r} is invalid: expected one of {TASKS}'
            raise ConfigError(msg)
        geometry = ArmGeometry()
        self.task = task
        self.q = np.array([float(joints.get(n, 0.0)) for n in JOINT_NAMES])
        self.side = side_view_points(self.q, geometry)  # (7, 2): x forward, z up
        if task == 'code':
            pitch, roll = code_plate_angles(self.q[list(CODE_JOINT_INDICES)])
            self.pitch_rad, self.roll_rad = float(pitch), float(roll)
            self.x_tilt_rad, self.y_tilt_rad = self.pitch_rad, self.roll_rad
            half = 0.5 * CODE_PLATE_SIZE_M
            self.plate_half = (half, half)
            centre = link_points(self.q, geometry)[-1]
            rotation = _tilted(self.x_tilt_rad, self.y_tilt_rad)
            local = np.array([[half, half, 0.0], [-half, half, 0.0], [-half, -half, 0.0],
                              [half, -half, 0.0]])
            corners = centre + local @ rotation.T
        else:
            pitch, roll = plate_angles(self.q[list(USED_JOINT_INDICES)])
            self.pitch_rad, self.roll_rad = float(pitch), float(roll)
            self.x_tilt_rad, self.y_tilt_rad = self.roll_rad, self.pitch_rad
            pose = plate_pose(self.q, geometry, TEXT_PLATE_HALF_SIZES_M)
            centre, rotation, corners = pose.centre_m, pose.rotation, pose.corners_m
            self.plate_half = TEXT_PLATE_HALF_SIZES_M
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
        # paintEvent fills every pixel first: the dock and tabs under it need not repaint
        # on every playhead move (~0.4 ms a frame).
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent, True)

    def set_state(self, state: ArmState | None, caption: str) -> None:
        self.state = state
        self.caption = caption
        self.update()

    def paintEvent(self, event: QPaintEvent) -> None:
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


