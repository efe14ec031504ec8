"""The two mazes as the graph describes them: their topics and frame, their domain tags, and the
worlds (walls, start, goal) both the learner's domains and the reel's maze view are built from;
rclpy-free.

Maze episodes are recorded to bags (:mod:`idrrl_learner.feedback_bags`) with ``/maze/pose``
(geometry_msgs/PoseStamped in frame ``maze``: x, y in m, heading as a z rotation),
``/maze/cmd_vel`` (TwistStamped) and /reward; the bag's ``custom_data`` ``domain`` says which
maze: :data:`CODE_DOMAIN` for the author's code's, anything else (also bags written before it
existed) the text's.

* The text's maze (Sec 5.4.1.2): a 10 m x 10 m arena, one inner wall from (5, 0) to (5, 8), the
  start at (2.5, 2) and the goal circle of radius 0.5 m at (7.5, 2).
* The code's maze (maze.world of the author's TurtleMaze): 13 wall boxes of 7.5 m x 0.2 m, the
  start at the origin inside the U of walls, the goal box the last of :data:`CODE_WAYPOINTS`.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

MAZE_POSE = '/maze/pose'
MAZE_CMD = '/maze/cmd_vel'
MAZE_FRAME = 'maze'
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
TWIST_TYPE = 'geometry_msgs/msg/TwistStamped'

TEXT_DOMAIN = 'maze'
CODE_DOMAIN = 'maze-code'

Point = tuple[float, float]
Segment = tuple[Point, Point]
Box = tuple[float, float, float, float]  # x0, y0, x1, y1 (closed)

# --- the text's maze --------------------------------------------------------------------------

TEXT_ARENA_M: tuple[float, float] = (10.0, 10.0)
TEXT_WALLS: tuple[Segment, ...] = (((5.0, 0.0), (5.0, 8.0)),)
TEXT_START: Point = (2.5, 2.0)
TEXT_GOAL: Point = (7.5, 2.0)
TEXT_GOAL_RADIUS_M = 0.5

# --- the code's maze --------------------------------------------------------------------------

class WallBox(NamedTuple):
    """One Gazebo wall: a box ``length_m`` x ``thickness_m`` centred at (x, y), turned by yaw."""

    name: str
    x_m: float
    y_m: float
    yaw_rad: float
    length_m: float = 7.5
    thickness_m: float = 0.2

    def corners(self) -> np.ndarray:
        """The rectangle's 4 corners (4, 2), counter-clockwise."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        a, b = self.length_m / 2.0, self.thickness_m / 2.0
        local = np.array([[-a, -b], [a, -b], [a, b], [-a, b]])
        rot = np.array([[c, -s], [s, c]])
        corners: np.ndarray = local @ rot.T + np.array([self.x_m, self.y_m])
        return corners


# maze.world, <state world_name='default'>: the walls' saved poses (x, y, yaw); all 7.5 x 0.2 m.
CODE_WALLS: tuple[WallBox, ...] = (
    WallBox('grey_wall', -6.77591, -4.10103, 1.56676),      # outer left, lower half
    WallBox('grey_wall_0', -6.75902, 3.34127, 1.5729),      # outer left, upper half
    WallBox('grey_wall_1', -3.0, 7.0, 0.0),                 # outer top, left half
    WallBox('grey_wall_3', 4.4339, 7.01989, 0.0),           # outer top, right half
    WallBox('grey_wall_9', 8.16528, 3.30305, -1.56524),     # outer right, upper half
    WallBox('grey_wall_10', 8.22829, -4.13628, -1.56083),   # outer right, lower half
    WallBox('grey_wall_2', -6.28602, -7.88523, 0.0),        # outer bottom, left
    WallBox('grey_wall_8', 1.11554, -7.89445, 0.0),         # outer bottom, middle
    WallBox('grey_wall_11', 4.56844, -7.88641, 0.0),        # outer bottom, right
    WallBox('grey_wall_4', -2.647, -4.23549, 1.56895),      # inner left, lower half
    WallBox('grey_wall_5', -2.63654, 0.269292, -1.57988),   # inner left, upper half
    WallBox('grey_wall_6', 1.0, 4.0, 0.0),                  # inner top
    WallBox('grey_wall_7', 4.6699, 0.269386, -1.57294),     # inner right
)

# make_waypoints: (x0, y0, x1, y1); the last is the goal box.
CODE_WAYPOINTS: tuple[Box, ...] = (
    (4.7, -3.4, 8.2, -1.0),
    (4.7, 4.0, 8.2, 7.0),
    (-6.5, 4.0, -2.5, 7.0),
    (-6.5, -7.0, -2.5, -5.0),
)
CODE_TARGET: Point = (-4.0, -6.5)
CODE_START: Point = (0.0, 0.0)
# The inside of the inner U (idrrl_learner.domains.maze_code's docstring), rounded to 1 cm.
CODE_TRAP_BOX: Box = (-2.55, -7.79, 4.57, 3.90)
CODE_TRUE_PATH: tuple[Point, ...] = (
    (0.0, 0.0), (4.0, -4.5), (5.8, -4.5), (5.8, 5.1), (-3.75, 5.1), CODE_TARGET,
)
CODE_STATE_LOW: tuple[float, float, float] = (-7.0, -8.0, -math.pi)
CODE_STATE_HIGH: tuple[float, float, float] = (8.2, 7.0, math.pi)


def domain_of(custom_data: Any) -> str:
    """The maze a bag records, from its metadata's ``custom_data``: :data:`CODE_DOMAIN` or
    :data:`TEXT_DOMAIN` (also for a bag that names no domain)."""
    domain = custom_data.get('domain') if isinstance(custom_data, dict) else None
    return CODE_DOMAIN if domain == CODE_DOMAIN else TEXT_DOMAIN


class MazeDrawing(NamedTuple):
    """What a viewer draws of a maze (metres, maze frame: x to the right, y up).

    Attributes:
        domain: 'maze' or 'maze-code'.
        bounds: ``(x_min, y_min, x_max, y_max)`` shown; drawing is clipped to it.
        border: Draw ``bounds`` as a wall (the text maze's arena boundary).
        wall_lines: Walls as segments (the text maze's zero-thickness walls).
        wall_polygons: Walls as filled polygons (the code maze's 0.2 m boxes).
        goal_circle: ``(x, y, radius)`` of a round goal, or None.
        goal_box: ``(x0, y0, x1, y1)`` of a rectangular goal, or None.
        start: The start position.
    """

    domain: str
    bounds: tuple[float, float, float, float]
    border: bool
    wall_lines: tuple[Segment, ...]
    wall_polygons: tuple[tuple[Point, ...], ...]
    goal_circle: tuple[float, float, float] | None
    goal_box: Box | None
    start: Point


def maze_drawing(domain: str | None = None) -> MazeDrawing:
    """The drawing of maze ``domain``: the code's for :data:`CODE_DOMAIN`, else the text's."""
    if domain == CODE_DOMAIN:
        polys = tuple(tuple((float(x), float(y)) for x, y in w.corners()) for w in CODE_WALLS)
        (x0, y0, _), (x1, y1, _) = CODE_STATE_LOW, CODE_STATE_HIGH
        return MazeDrawing(CODE_DOMAIN, (x0, y0, x1, y1), False, (), polys, None,
                           CODE_WAYPOINTS[-1], CODE_START)
    goal = (TEXT_GOAL[0], TEXT_GOAL[1], TEXT_GOAL_RADIUS_M)
    return MazeDrawing(TEXT_DOMAIN, (0.0, 0.0, *TEXT_ARENA_M), True, TEXT_WALLS, (), goal, None,
                       TEXT_START)
