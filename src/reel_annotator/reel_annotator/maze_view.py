"""The reel's view of a deceptive-maze episode: the maze from above and the path so far.

Accepts bags with ``/maze/pose`` (geometry_msgs/PoseStamped in the maze frame, metres; written
by :func:`idrrl_learner.feedback_bags.write_maze_episode`). Shows the arena, its walls, start
and goal of :data:`idrrl_learner.domains.maze.DEFAULT_LAYOUT`, the robot's path from the
episode start up to the playhead, and the robot with its heading at the playhead — what a
person needs to judge "this stretch heads into the trap" before annotating it.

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

from reel_annotator.views import StateView, register_view

POSE_TOPIC = '/maze/pose'
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
MAX_PATH_POSES = 5000
_MARGIN_PX = 12.0


def _layout() -> Any:
    from idrrl_learner.domains.maze import DEFAULT_LAYOUT

    return DEFAULT_LAYOUT


def pose_xyt(msg: Any) -> tuple[float, float, float]:
    """(x, y, heading) of a decoded PoseStamped (heading from the z-rotation quaternion)."""
    p, q = msg.pose.position, msg.pose.orientation
    theta = 2.0 * math.atan2(float(q.z), float(q.w))
    return float(p.x), float(p.y), math.atan2(math.sin(theta), math.cos(theta))


class MazeCanvas(QWidget):
    """Paints the layout, the path up to the playhead and the robot."""

    def __init__(self) -> None:
        super().__init__()
        self.setMinimumSize(240, 240)
        self.layout_ = _layout()
        self.path = np.empty((0, 3))
        self.caption = ''

    def set_path(self, path: np.ndarray, caption: str) -> None:
        self.path = path
        self.caption = caption
        self.update()

    def to_px(self, x: float, y: float) -> QPointF:
        lay = self.layout_
        w = max(1.0, self.width() - 2 * _MARGIN_PX)
        h = max(1.0, self.height() - 2 * _MARGIN_PX - 16.0)
        scale = min(w / lay.width_m, h / lay.height_m)
        # Maze frame: x to the right, y up.
        return QPointF(_MARGIN_PX + x * scale, _MARGIN_PX + 16.0 + (lay.height_m - y) * scale)

    def paintEvent(self, event: QPaintEvent) -> None:  # noqa: N802 (Qt API)
        lay = self.layout_
        painter = QPainter(self)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        painter.drawText(QRectF(4, 0, self.width() - 8, 16), Qt.AlignmentFlag.AlignLeft,
                         self.caption)
        painter.setPen(QPen(QColor('black'), 2))
        painter.drawRect(QRectF(self.to_px(0.0, lay.height_m), self.to_px(lay.width_m, 0.0)))
        painter.setPen(QPen(QColor('#444444'), 4))
        for (x0, y0), (x1, y1) in lay.walls:
            painter.drawLine(self.to_px(x0, y0), self.to_px(x1, y1))
        r_px = abs(self.to_px(lay.goal_radius_m, 0.0).x() - self.to_px(0.0, 0.0).x())
        painter.setPen(QPen(QColor('#2e7d32'), 2))
        painter.setBrush(QBrush(QColor(46, 125, 50, 60)))
        painter.drawEllipse(self.to_px(*lay.goal), r_px, r_px)
        painter.setBrush(QBrush(QColor('#1565c0')))
        painter.drawEllipse(self.to_px(*lay.start), 4.0, 4.0)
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


@register_view
class MazeView(StateView):
    """Top view of the maze with the path up to the playhead."""

    title = 'Maze'

    def __init__(self, bag: Any) -> None:
        super().__init__(bag)
        self._canvas = MazeCanvas()
        self._poses: np.ndarray | None = None   # (K, 3) x, y, heading of the sampled poses
        self._indices = np.empty(0, dtype=np.int64)  # message index of each sampled pose
        self._shown: int | None = None

    @classmethod
    def accepts(cls, bag: Any) -> bool:
        track = getattr(bag, 'tracks', {}).get(POSE_TOPIC)
        return track is not None and track.type_name == POSE_TYPE

    def widget(self) -> QWidget:
        return self._canvas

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
