"""The reel's view of a deceptive-maze episode: the maze from above and the path so far.

Accepts bags with ``/maze/pose`` (geometry_msgs/PoseStamped in the maze frame, metres; written
by :func:`idrrl_learner.feedback_bags.write_maze_episode`). Shows the maze's walls, start and
goal, the robot's path from the episode start up to the playhead, and the robot with its
heading at the playhead -- what a person needs to judge "this stretch heads into the trap"
before annotating it.

Two mazes, told apart by the bag's metadata (``custom_data`` ``domain``): 'maze-code' is the
author's code's maze (13 wall boxes, the goal box at x -6.5..-2.5 m, y -7..-5 m); any other
bag, including those written before 'maze-code' existed, shows the text's maze (the 10 m arena,
one inner wall, the goal circle). Both come from the mazes' description,
:mod:`idrrl_interfaces.maze`, which the learner's maze domains are built from too; what is
drawn is its Qt-free :class:`~idrrl_interfaces.maze.MazeDrawing`
(:func:`~idrrl_interfaces.maze.maze_drawing`).

The path is decoded once, on first show, from at most :data:`MAX_PATH_POSES` evenly spaced
poses (a maze episode has 1,000); the playhead then only indexes into it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt
from PySide6.QtGui import QBrush, QColor, QPainter, QPaintEvent, QPen, QPolygonF
from PySide6.QtWidgets import QWidget

from idrrl_interfaces.maze import MAZE_POSE, POSE_TYPE, MazeDrawing, maze_drawing
from idrrl_interfaces.maze import domain_of as maze_domain_of
from reel_annotator.views import StateView

POSE_TOPIC = MAZE_POSE
MAX_PATH_POSES = 5000
_MARGIN_PX = 12.0


def domain_of(bag: Any) -> str:
    """'maze-code' for a bag whose metadata names that domain, else 'maze'."""
    return maze_domain_of(getattr(bag, 'custom_data', None))


def pose_xyt(msg: Any) -> tuple[float, float, float]:
    """(x, y, heading) of a decoded PoseStamped (heading from the z-rotation quaternion)."""
    p, q = msg.pose.position, msg.pose.orientation
    theta = 2.0 * math.atan2(float(q.z), float(q.w))
    return float(p.x), float(p.y), math.atan2(math.sin(theta), math.cos(theta))


class MazeCanvas(QWidget):
    """Paints the maze (:class:`MazeDrawing`), the path up to the playhead and the robot."""

    def __init__(self, drawing: MazeDrawing | None = None) -> None:
        super().__init__()
        self.setMinimumSize(240, 240)
        self.drawing = drawing if drawing is not None else maze_drawing()
        self.path = np.empty((0, 3))
        self.caption = ''

    def set_path(self, path: np.ndarray, caption: str) -> None:
        self.path = path
        self.caption = caption
        self.update()

    def _scale(self) -> float:
        x0, y0, x1, y1 = self.drawing.bounds
        w = max(1.0, self.width() - 2 * _MARGIN_PX)
        h = max(1.0, self.height() - 2 * _MARGIN_PX - 16.0)
        return min(w / (x1 - x0), h / (y1 - y0))

    def to_px(self, x: float, y: float) -> QPointF:
        x0, _, _, y1 = self.drawing.bounds
        scale = self._scale()
        # Maze frame: x to the right, y up.
        return QPointF(_MARGIN_PX + (x - x0) * scale, _MARGIN_PX + 16.0 + (y1 - y) * scale)

    def paintEvent(self, event: QPaintEvent) -> None:
        d = self.drawing
        x0, y0, x1, y1 = d.bounds
        painter = QPainter(self)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        painter.drawText(QRectF(4, 0, self.width() - 8, 16), Qt.AlignmentFlag.AlignLeft,
                         self.caption)
        area = QRectF(self.to_px(x0, y1), self.to_px(x1, y0))
        if d.border:
            painter.setPen(QPen(QColor('black'), 2))
            painter.drawRect(area)
        painter.save()
        painter.setClipRect(area.adjusted(-3, -3, 3, 3))
        painter.setPen(QPen(QColor('#444444'), 4))
        for (ax, ay), (bx, by) in d.wall_lines:
            painter.drawLine(self.to_px(ax, ay), self.to_px(bx, by))
        painter.setPen(QPen(QColor('#444444'), 1))
        painter.setBrush(QBrush(QColor('#444444')))
        for poly in d.wall_polygons:
            painter.drawPolygon(QPolygonF([self.to_px(x, y) for x, y in poly]))
        painter.restore()
        painter.setPen(QPen(QColor('#2e7d32'), 2))
        painter.setBrush(QBrush(QColor(46, 125, 50, 60)))
        if d.goal_circle is not None:
            gx, gy, r = d.goal_circle
            r_px = r * self._scale()
            painter.drawEllipse(self.to_px(gx, gy), r_px, r_px)
        if d.goal_box is not None:
            bx0, by0, bx1, by1 = d.goal_box
            painter.drawRect(QRectF(self.to_px(bx0, by1), self.to_px(bx1, by0)))
        painter.setBrush(QBrush(QColor('#1565c0')))
        painter.drawEllipse(self.to_px(*d.start), 4.0, 4.0)
        if len(self.path):
            painter.setPen(QPen(QColor('#ef6c00'), 1.5))
            painter.setBrush(Qt.BrushStyle.NoBrush)
            painter.drawPolyline(QPolygonF([self.to_px(x, y) for x, y, _ in self.path]))
            x, y, th = self.path[-1]
            tip = self.to_px(x + 0.35 * math.cos(th), y + 0.35 * math.sin(th))
            painter.setPen(QPen(QColor('#b71c1c'), 2))
            painter.setBrush(QBrush(QColor('#e53935')))
            painter.drawEllipse(self.to_px(x, y), 5.0, 5.0)
            painter.drawLine(self.to_px(x, y), tip)
        painter.end()


class MazeView(StateView):
    """Top view of the maze with the path up to the playhead."""

    title = 'Maze'

    def __init__(self, bag: Any) -> None:
        super().__init__(bag)
        self._canvas = MazeCanvas(maze_drawing(domain_of(bag)))
        self._poses: np.ndarray | None = None   # (K, 3) x, y, heading of the sampled poses
        self._indices = np.empty(0, dtype=np.int64)  # message index of each sampled pose
        self._shown: int | None = None

    @classmethod
    def accepts(cls, bag: Any) -> bool:
        track = getattr(bag, 'tracks', {}).get(POSE_TOPIC)
        return track is not None and track.type_name == POSE_TYPE

    def widget(self) -> QWidget:
        return self._canvas

    @property
    def drawing(self) -> MazeDrawing:
        """The maze drawn (the code's for a 'maze-code' bag, else the text's)."""
        return self._canvas.drawing

    def _load(self) -> None:
        count = self.bag.tracks[POSE_TOPIC].count
        step = max(1, math.ceil(count / MAX_PATH_POSES))
        indices = np.arange(0, count, step, dtype=np.int64)
        poses = []
        for i in indices:
            msg = self.bag.message(POSE_TOPIC, int(i)).msg
            poses.append(pose_xyt(msg) if msg is not None else (math.nan,) * 3)
        self._indices = indices
        self._poses = np.array(poses, dtype=np.float64).reshape(-1, 3)

    @property
    def path(self) -> np.ndarray:
        """The poses drawn at the last :meth:`show_at` (x, y, heading), oldest first."""
        return self._canvas.path

    def show_at(self, t_ns: int) -> None:
        i = self.bag.index_at(POSE_TOPIC, t_ns)
        if i == self._shown:
            return
        self._shown = i
        if i < 0:
            self._canvas.set_path(np.empty((0, 3)), 'before the first /maze/pose message')
            return
        if self._poses is None:
            self._load()
        poses = self._poses if self._poses is not None else np.empty((0, 3))
        upto = int(np.searchsorted(self._indices, i, side='right'))
        path = poses[:upto]
        if self._indices[upto - 1] != i:  # the playhead's own pose, decoded exactly
            msg = self.bag.message(POSE_TOPIC, i).msg
            if msg is not None:
                path = np.vstack([path, np.array(pose_xyt(msg))[None, :]])
        path = path[np.isfinite(path).all(axis=1)]
        origin = self.bag.start_ns
        msg_t = self.bag.tracks[POSE_TOPIC].stamps_ns[i]
        caption = f'/maze/pose at {(int(msg_t) - origin) / 1e9:.2f} s'
        if len(path):
            caption += f'; x {path[-1, 0]:.2f} m, y {path[-1, 1]:.2f} m'
        self._canvas.set_path(path, caption)
