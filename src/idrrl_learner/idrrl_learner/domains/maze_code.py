r"""The maze as the author's code poses it ('maze-code'): a TurtleBot in a walled U, 3 actions.

The thesis's text (Sec 5.3.1, :mod:`idrrl_learner.domains.maze`) describes a 10 m x 10 m arena
with one wall. The author's code (GitHub ``curranw/Core``, commit ``b54a1af``) drives a
simulated TurtleBot through another maze: a walled box of about 14.7 m x 14.7 m (inside)
with an inner U that opens at its bottom right. The robot starts inside the U; the goal box
lies just behind the U's left wall. Driving straight at the goal ends at that wall. The true
path leaves the U at the bottom right, goes up the right corridor, left along the top and
down the left corridor (38.6 m; the goal's target point is 7.6 m away in a straight line).

Layout (metres; the code's ``map`` frame; :data:`CODE_LAYOUT`)::

    y (m)
     7 +------------------------------------------------+
       | wp2  <------------ top corridor ------   wp1   |
     4 |      +==================================+      |
       |   |  |                                  |   ^  |
       |   |  |                                  |   |  |
     0 |   |  |             S (0, 0)             |  wp0 |   right corridor, upwards
       |   |  |                                  |   |  |
       |   v  |      the trap: inside the inner U+   |  |   inner right wall ends, y -3.48
    -5 | +--+ |                                      |  |
       | |G | |    ------------------------------->  |  |   exit below it
    -7 | +--+ |                                         |
    -8 +------+-----------------------------------------+
     -6.8   -2.65            0                   4.67   8.2  x (m)

Walls (:data:`WALLS`, from ``Domains/TurtleMaze/maze.world``): each of the 13 Gazebo walls is
a box of 7.5 m x 0.2 m (x 2.8 m high) with a pose (x, y, yaw). The world file's ``<model>``
poses are where the walls were inserted; its ``<state>`` block holds where the author then
dragged them (the saved world state, which Gazebo applies on load), so the poses here are the
``<state>`` ones, yaw included (up to 0.0099 rad off the axes, i.e. up to 3.7 cm at a wall's
end). Each wall is the rectangle ``centre +- 3.75 m * (cos yaw, sin yaw) +- 0.1 m *
(-sin yaw, cos yaw)`` in the plane; the height does not matter, and nothing is snapped to the
axes. Nine walls make the closed outer box (inner faces at about x = -6.66 and 8.05 m,
y = -7.79 and 6.90 m; one bottom wall sticks out to x = -10 m, outside), four the inner U:
left wall x = -2.65 +- 0.1 m from y = -7.99 to 4.02 m (two boxes), top wall y = 4 +- 0.1 m
from x = -2.75 to 4.75 m, right wall x = 4.67 +- 0.1 m from y = -3.48 to 4.02 m.

Observation (3 floats, what the code's learner gets from ``TurtleMaze::get_state``):

    =====  ===========  ======  =====  ==========================================
    Index  Variable     Min     Max    Unit
    =====  ===========  ======  =====  ==========================================
    0      x            -7      8.2    m (robot base, ``/ground_truth`` pose)
    1      y            -8      7      m
    2      theta        -pi     pi     rad, yaw from +x, counter-clockwise
    =====  ===========  ======  =====  ==========================================

The box is the code's ``get_min_ranges`` / ``get_max_ranges``; it holds the outer box. The
code's learner tiles it with 32 tilings of 0.05 m x 0.05 m x 0.1 rad (``HRI2016.cpp``), which
is the learner's configuration, not this domain's.

Actions (3; ``compute_possible_actions``): every action drives forward at ``speed_m_s`` =
0.5 m/s; 0 ``forward`` (omega 0), 1 ``forward+left`` (omega +1 rad/s), 2 ``forward+right``
(omega -1 rad/s). There is no stop and no reverse.

Dynamics, one step of ``dt_s`` = 0.1 s (one ``/ground_truth`` pose: the p3d plugin publishes
at 10 Hz and ``TurtleMaze::step`` returns on the next pose)::

    v      = 0 if blocked else speed_m_s
    theta' = wrap(theta + omega * dt)                         into [-pi, pi)
    p'     = p + v * dt * sinc(omega dt / 2) * (cos, sin)(theta + omega dt / 2)

that is the exact arc of a unicycle with constant (v, omega) over the step (a chord of
0.04998 m for a turning action, 0.05 m straight). ``blocked`` is the laser rule at the pose
*before* the step: the code publishes the command only while ``safe``; otherwise a turning
action is sent with linear.x = 0 (the robot turns on the spot by 0.1 rad) and the straight
action is not sent at all (the robot stays as it is; the step still counts).

The laser rule (``laser_subscriber``: ``safe`` is false when any range < 0.5 m): the Hokuyo
sits 0.15 m ahead of the base centre (``hokuyo.urdf.xacro``) and scans 180 degrees
(-pi/2..pi/2 about the heading, ``turtlebot_gazebo.urdf.xacro``). So a pose is *unsafe* when
a wall point lies within ``laser_range_m`` = 0.5 m of the laser point
``L = p + 0.15 m * (cos theta, sin theta)`` in the closed half-plane ahead of it (see
:meth:`CodeMazeLayout.laser_range`). A wall behind the laser does not count: that is what lets
a blocked robot turn away and drive off. (A rule on the distance from the base centre in all
directions would hold a robot that came within 0.5 m of a wall there for good, since turning
on the spot does not change that distance.) Not modelled: the laser's 0.01 m noise, its
0.10 m minimum range and its 720 discrete rays (0.25 degree apart: 2 mm at 0.5 m), and the
robot's body (radius 0.18 m). As a safety net a move that would end inside a wall's rectangle
is cancelled (the heading still changes); with the laser rule it does not happen in practice.

Reward of a step (``TurtleMaze::get_reward``; ``d`` is the straight-line distance of the base
to the code's target point ``(-4.0, -6.5)`` (``target_position_x/y``), ignoring walls)::

    r = 1000                     if p' is in the goal box (the episode ends)
        -10                      else if the pose after the step is unsafe (laser)
        10 * (d(p) - d(p'))      else

The first two replace the distance term (they are not added to it). The -10 therefore falls
on every step that ends unsafe: the step that brings the laser within 0.5 m of a wall and each
following step until the robot has turned away. d(start) = sqrt(4^2 + 6.5^2) = 7.63 m.

Goal box and waypoints (``make_waypoints``, ``check_waypoints``): four closed boxes
``x0 <= x <= x1, y0 <= y <= y1`` -- wp0 (4.7..8.2, -3.4..-1.0) at the bottom of the right
corridor, wp1 (4.7..8.2, 4.0..7.0) the top right corner, wp2 (-6.5..-2.5, 4.0..7.0) the top
left corner and wp3 = the goal box (-6.5..-2.5, -7.0..-5.0). The code's per-episode
"performance" (``get_performance``) is the number of them entered (:attr:`MazeCodeVectorEnv.
waypoints_hit`); entering wp3 ends the episode. The goal box's last 4.7 cm (x > -2.547 m) lie
on the start side of the inner left wall, which the laser keeps the robot from reaching (the
rule holds the base about 0.5 m from every wall: no closer than 0.45 m in the tests' random
driving).

Start (``TurtleMaze::init``): (0, 0) with a heading uniform in [-pi, pi) (the code:
``rand() / RAND_MAX * 2 * 3.14159 - 3.14159``). The start pose is safe (2.5 m from the
nearest wall).

Episode end: termination in the goal box (``terminated=True``); truncation after
``max_episode_steps`` (default 1,000, ``HRI2016.cpp``'s ``num_steps``; the code ran 200
episodes x 20 runs); a goal on the last step is termination only.

Geometry helpers (on :class:`CodeMazeLayout`) for experiments: :meth:`~CodeMazeLayout.
distance_to_walls`, :meth:`~CodeMazeLayout.laser_range` / :meth:`~CodeMazeLayout.unsafe`,
:meth:`~CodeMazeLayout.in_goal`, :meth:`~CodeMazeLayout.in_waypoints`, :meth:`~CodeMazeLayout.
in_trap`, the true path (:attr:`~CodeMazeLayout.true_path`, :attr:`~CodeMazeLayout.
true_path_length_m`, :meth:`~CodeMazeLayout.path_position`, :meth:`~CodeMazeLayout.
path_point`).

* **The trap** is the inside of the inner U: ``-2.55 < x < 4.57`` and ``-7.79 < y < 3.90`` m
  (between the faces of the inner left and right walls, the bottom outer wall and the inner
  top wall, rounded to 1 cm). Every episode starts in it. From every point in it the straight
  line to the target crosses the inner left wall, so reducing the straight-line distance
  leads to that wall and no further. The greedy driver of ``test_maze_code.py`` (always the
  action nearest the target) ends against it in 20 episodes out of 20: at x = -2.0 m,
  y = -4.6 to -1.4 m, 2.7 to 5.5 m from the target, with 85 to 93 % of its 1,000 steps at
  -10 (returns about -8,500 to -9,300). The true path leaves the trap through the gap below
  the inner right wall after about 6 m.
* **The true path** (:data:`TRUE_PATH`) is a hand-made polyline through the corridors,
  1.0 m from the inner walls' corners and through each of the code's waypoint boxes in their
  order: (0, 0), (4.0, -4.5), (5.8, -4.5), (5.8, 5.1), (-3.75, 5.1), (-4.0, -6.5) (the
  target); 38.6 m long. The author's code has no path; its waypoint boxes give the route.
  A pure-pursuit driver using only the 3 actions (aim 1 m ahead on the path) follows it into
  the goal box in 709 to 745 steps (20 start headings) without a -10 step; the 1,000-step
  limit leaves about 250 steps of slack.

Seeding: ``reset(seed=)`` reseeds one :class:`numpy.random.Generator` (only the start headings
are random). :class:`MazeCodeEnv` is a batch of one of :class:`MazeCodeVectorEnv`, so the two
agree bit for bit. Stepping an ended episode raises :class:`~idrrl_learner.errors.IdrrlError`.

Recorded episodes: as the text maze (:mod:`idrrl_learner.feedback_bags`, ``domain='maze-code'``
there, also in the bag's metadata), ``/maze/cmd_vel`` carrying this domain's velocities
(0.5 m/s, 0 or +-1 rad/s: the action chosen, also on a blocked step).

Where the code is read (``curranw/Core`` at ``b54a1af``; line numbers counted in that copy):
``Domains/TurtleMaze/src/TurtleMaze.cpp`` -- target (-4.0, -6.5) l. 24-25; ``init`` (random
yaw, start (0, 0)) l. 33-88; ``step`` (the ``safe`` branches) l. 100-130; ``end_of_episode``
l. 132-136; ``get_reward`` (1000, -10, 10 x distance decrease) l. 138-158;
``compute_possible_actions`` (0.5 m/s with 0, +1, -1 rad/s) l. 160-188; ``get_min_ranges`` /
``get_max_ranges`` l. 195-211; ``odom_subscriber`` (``last_position`` = the previous pose)
l. 230-251; ``laser_subscriber`` (< 0.5 m) l. 253-263; ``check_waypoints`` (closed boxes)
l. 270-291; ``make_waypoints`` l. 293-299.
``Domains/TurtleMaze/turtlebot_description/urdf/turtlebot_library.urdf.xacro`` (p3d
``ground_truth`` at 10 Hz), ``.../urdf/turtlebot_gazebo.urdf.xacro`` (laser -pi/2..pi/2,
0.10-30 m, 40 Hz), ``.../urdf/sensors/hokuyo.urdf.xacro`` (laser 0.15 m ahead of the base),
``src/HRI2016.cpp`` (20 runs l. 5-8; 32 tilings of 0.05, 0.05, 0.1 l. 19-25; 1,000 steps x
200 episodes l. 30-31).
The version at ``db1837f`` gives 100 for the goal instead of 1000 and also reads
``/amcl_pose``; the ``0a0a35e`` version is an empty stub. This module follows ``b54a1af``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from idrrl_common.validation import check_int
from idrrl_interfaces.maze import (
    CODE_DOMAIN,
    CODE_START,
    CODE_STATE_HIGH,
    CODE_STATE_LOW,
    CODE_TARGET,
    CODE_TRAP_BOX,
    CODE_TRUE_PATH,
    CODE_WALLS,
    CODE_WAYPOINTS,
    Box,
    Point,
    WallBox,
)
from idrrl_learner.domains.base import (
    DomainSpec,
    check_actions,
    check_can_step,
    check_reset_mask,
)
from idrrl_learner.domains.maze import _check_positive
from idrrl_learner.domains.maze import wrap_angle as wrap_angle  # part of this module's API
from idrrl_learner.errors import ConfigError, IdrrlError

DOMAIN_NAME = CODE_DOMAIN
GOAL_REWARD = 1000.0
WALL_PENALTY = 10.0
DISTANCE_GAIN = 10.0
N_ACTIONS = 3
ACTION_NAMES = ('forward', 'forward+left', 'forward+right')
ANGULAR_SIGNS = (0.0, 1.0, -1.0)
SPEED_M_S = 0.5
TURN_RATE_RAD_S = 1.0
DT_S = 0.1
LASER_RANGE_M = 0.5
LASER_OFFSET_M = 0.15
MAX_EPISODE_STEPS = 1000

# The world is the maze's description (idrrl_interfaces.maze), under this module's names.
WALLS = CODE_WALLS
WAYPOINTS = CODE_WAYPOINTS
TARGET = CODE_TARGET
START = CODE_START
TRAP_BOX = CODE_TRAP_BOX
TRUE_PATH = CODE_TRUE_PATH
STATE_LOW = CODE_STATE_LOW
STATE_HIGH = CODE_STATE_HIGH


def _clip_to_rectangle(lo: np.ndarray, hi: np.ndarray,
                       axes: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...],
                       parallel: float) -> tuple[np.ndarray, np.ndarray]:
    """Liang-Barsky: narrow the parameter range ``[lo, hi]`` of lines ``coord + t n`` to the
    slabs ``|coord + t n| <= lim`` of a rectangle's axes (``|n| < parallel``: parallel to the
    slab, inside it or never). An empty range has ``lo > hi``."""
    for coord, n, lim in axes:
        par = np.abs(n) < parallel
        with np.errstate(divide='ignore', invalid='ignore'):
            t0 = (-lim - coord) / n
            t1 = (lim - coord) / n
        lo = np.where(par, np.where(np.abs(coord) <= lim, lo, np.inf),
                      np.maximum(lo, np.minimum(t0, t1)))
        hi = np.where(par, np.where(np.abs(coord) <= lim, hi, -np.inf),
                      np.minimum(hi, np.maximum(t0, t1)))
    return lo, hi


def _in_boxes(p: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N, B) whether positions (N, 2) are in closed boxes (B, 4) ``x0, y0, x1, y1``."""
    x, y = p[:, 0:1], p[:, 1:2]
    return ((x >= boxes[:, 0]) & (x <= boxes[:, 2]) & (y >= boxes[:, 1])
            & (y <= boxes[:, 3]))


@dataclass(frozen=True)
class CodeMazeLayout:
    """Walls, start, target, waypoint boxes, trap and true path of the code's maze (metres).

    Attributes:
        walls: The wall boxes (:data:`WALLS`).
        start: Start position.
        target: The point the distance reward is measured to.
        waypoints: Closed boxes ``(x0, y0, x1, y1)``; the last one is the goal box.
        trap: The trap box (open), see the module docstring.
        true_path: The true path's corners, from the start to the target.
        state_low: Lower corner of the observation box (x, y, theta).
        state_high: Upper corner of the observation box.
    """

    walls: tuple[WallBox, ...] = WALLS
    start: Point = START
    target: Point = TARGET
    waypoints: tuple[Box, ...] = WAYPOINTS
    trap: Box = TRAP_BOX
    true_path: tuple[Point, ...] = TRUE_PATH
    state_low: tuple[float, float, float] = STATE_LOW
    state_high: tuple[float, float, float] = STATE_HIGH

    def __post_init__(self) -> None:
        if not self.walls or not self.waypoints:
            msg = 'CodeMazeLayout needs at least one wall and one waypoint (the goal box)'
            raise ConfigError(msg)
        for box in (*self.waypoints, self.trap):
            x0, y0, x1, y1 = box
            if not (x0 < x1 and y0 < y1):
                msg = f'CodeMazeLayout box {box} is invalid: expected x0 < x1 and y0 < y1'
                raise ConfigError(msg)
        if len(self.true_path) < 2:
            msg = f'CodeMazeLayout.true_path has {len(self.true_path)} points, expected >= 2'
            raise ConfigError(msg)
        if self.distance_to_walls(np.array([self.start]))[0] <= 0.0:
            msg = f'CodeMazeLayout.start {self.start} lies in a wall'
            raise ConfigError(msg)

    # --- walls --------------------------------------------------------------------------------

    @functools.cached_property
    def _frames(self) -> tuple[np.ndarray, ...]:
        """Per wall: centre (W, 2), unit length axis (W, 2), unit width axis, half sizes."""
        c = np.array([[w.x_m, w.y_m] for w in self.walls])
        yaw = np.array([w.yaw_rad for w in self.walls])
        e1 = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        e2 = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
        half = np.array([[w.length_m / 2.0, w.thickness_m / 2.0] for w in self.walls])
        return c, e1, e2, half

    def wall_polygons(self) -> np.ndarray:
        """Every wall's rectangle as 4 corners (W, 4, 2), for drawing."""
        return np.stack([w.corners() for w in self.walls])

    def _local(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 2) in every wall's frame: coordinates along e1 and e2, (N, W) each."""
        c = self._frames[0]
        dx, dy = p[:, 0:1] - c[:, 0], p[:, 1:2] - c[:, 1]
        return self._rotate(dx, dy)

    def _rotate(self, dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectors (dx, dy) (N, 1 or W) in every wall's axes (N, W).

        Written out rather than as a matrix product: BLAS may round differently for different
        batch sizes, and a copy must not depend on how many others are stepped with it.
        """
        _, e1, e2, _ = self._frames
        return dx * e1[:, 0] + dy * e1[:, 1], dx * e2[:, 0] + dy * e2[:, 1]

    def distance_to_walls(self, p: np.ndarray) -> np.ndarray:
        """Distance (m) of positions (N, 2) to the nearest wall rectangle (0 inside one)."""
        pts = np.atleast_2d(np.asarray(p, dtype=np.float64))
        u, v = self._local(pts)
        half = self._frames[3]
        du = np.maximum(np.abs(u) - half[:, 0], 0.0)
        dv = np.maximum(np.abs(v) - half[:, 1], 0.0)
        distance: np.ndarray = np.hypot(du, dv).min(axis=1)
        return distance

    def inside_walls(self, p: np.ndarray) -> np.ndarray:
        """Whether positions (N, 2) lie in (or on) a wall rectangle."""
        inside: np.ndarray = self.distance_to_walls(p) <= 0.0
        return inside

    def laser_point(self, states: np.ndarray, offset_m: float = LASER_OFFSET_M) -> np.ndarray:
        """The laser's position (N, 2) for poses (N, 3): ``offset_m`` ahead of the base."""
        s = np.atleast_2d(np.asarray(states, dtype=np.float64))
        laser: np.ndarray = s[:, :2] + offset_m * np.stack([np.cos(s[:, 2]), np.sin(s[:, 2])],
                                                           axis=1)
        return laser

    def laser_range(self, states: np.ndarray,
                    offset_m: float = LASER_OFFSET_M) -> np.ndarray:
        """The laser's shortest reading (m) for poses (N, 3) ``(x, y, theta)``.

        The distance from the laser point ``L`` (``offset_m`` ahead of the base) to the
        nearest wall point in the closed half-plane ahead of ``L`` (the 180 degree scan);
        ``inf`` if no wall is ahead. Per wall: if the rectangle's point nearest ``L`` is
        ahead, that distance; otherwise (by convexity) the nearest point ahead lies on the
        scan's edge line through ``L`` across the heading, where the line meets the rectangle.
        """
        s = np.atleast_2d(np.asarray(states, dtype=np.float64))
        lp = self.laser_point(s, offset_m)
        half = self._frames[3]
        u, v = self._local(lp)                                  # (N, W)
        hu, hv = self._rotate(np.cos(s[:, 2:3]), np.sin(s[:, 2:3]))  # heading, wall frames
        a, b = half[:, 0], half[:, 1]
        cu, cv = np.clip(u, -a, a) - u, np.clip(v, -b, b) - v   # L -> nearest point
        ahead = cu * hu + cv * hv >= 0.0
        near = np.hypot(cu, cv)
        # The edge line L + t n, n = heading turned by +90 degrees: clip t to the rectangle.
        nu, nv = -hv, hu
        lo, hi = _clip_to_rectangle(np.full(u.shape, -np.inf), np.full(u.shape, np.inf),
                                    ((u, nu, a), (v, nv, b)), 1e-12)
        on_edge = np.where(lo > hi, np.inf,
                           np.where((lo <= 0.0) & (hi >= 0.0), 0.0,
                                    np.minimum(np.abs(lo), np.abs(hi))))
        distance: np.ndarray = np.where(ahead, near, on_edge).min(axis=1)
        return distance

    def unsafe(self, states: np.ndarray, range_m: float = LASER_RANGE_M,
               offset_m: float = LASER_OFFSET_M) -> np.ndarray:
        """The laser rule: whether a wall is within ``range_m`` of the laser, ahead of it."""
        return self.laser_range(states, offset_m) < range_m

    def segment_clear(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Whether the segments ``p[i] -> q[i]`` (N, 2) touch no wall rectangle."""
        p = np.atleast_2d(np.asarray(p, dtype=np.float64))
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        half = self._frames[3]
        pu, pv = self._local(p)
        du, dv = self._rotate(q[:, 0:1] - p[:, 0:1], q[:, 1:2] - p[:, 1:2])
        lo, hi = _clip_to_rectangle(np.zeros(pu.shape), np.ones(pu.shape),
                                    ((pu, du, half[:, 0]), (pv, dv, half[:, 1])), 1e-15)
        clear: np.ndarray = ~np.any(lo <= hi, axis=1)
        return clear

    # --- goal, waypoints, trap ----------------------------------------------------------------

    @property
    def goal_box(self) -> Box:
        """The goal box ``(x0, y0, x1, y1)`` (the last waypoint)."""
        return self.waypoints[-1]

    def in_waypoints(self, p: np.ndarray) -> np.ndarray:
        """(N, len(waypoints)) whether positions (N, 2) are in each (closed) waypoint box."""
        pts = np.atleast_2d(np.asarray(p, dtype=np.float64))
        return _in_boxes(pts, np.asarray(self.waypoints, dtype=np.float64))

    def in_goal(self, p: np.ndarray) -> np.ndarray:
        """Whether positions (N, 2) are in the closed goal box."""
        pts = np.atleast_2d(np.asarray(p, dtype=np.float64))
        return _in_boxes(pts, np.asarray([self.goal_box], dtype=np.float64))[:, 0]

    def in_trap(self, p: np.ndarray) -> np.ndarray:
        """Whether positions (N, 2) are inside the inner U (the open trap box)."""
        pts = np.atleast_2d(np.asarray(p, dtype=np.float64))
        x0, y0, x1, y1 = self.trap
        x, y = pts[:, 0], pts[:, 1]
        return (x > x0) & (x < x1) & (y > y0) & (y < y1)

    def distance_to_target(self, p: np.ndarray) -> np.ndarray:
        """Straight-line distance (m) of positions (..., 2) to the target: the lure."""
        p = np.asarray(p, dtype=np.float64)
        distance: np.ndarray = np.hypot(p[..., 0] - self.target[0], p[..., 1] - self.target[1])
        return distance

    # --- the true path ------------------------------------------------------------------------

    @functools.cached_property
    def _path(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        poly = np.asarray(self.true_path, dtype=np.float64)
        seg = np.hypot(*np.diff(poly, axis=0).T)
        return poly, seg, np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def true_path_length_m(self) -> float:
        """Length (m) of the true path."""
        return float(self._path[2][-1])

    def path_point(self, along_m: np.ndarray | float) -> np.ndarray:
        """Points (N, 2) at arc length ``along_m`` on the true path (clipped to its ends)."""
        poly, seg, cum = self._path
        s = np.clip(np.atleast_1d(np.asarray(along_m, dtype=np.float64)), 0.0, cum[-1])
        k = np.clip(np.searchsorted(cum, s, side='right') - 1, 0, len(seg) - 1)
        t = (s - cum[k]) / np.maximum(seg[k], 1e-300)
        points: np.ndarray = poly[k] + t[:, None] * (poly[k + 1] - poly[k])
        return points

    def path_position(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where positions (N, 2) are along the true path: ``(along_m, off_m)``.

        Each position is projected onto the nearest path segment it can see (the straight
        line to the projection touches no wall); ``along_m`` is the arc length from the start
        to the projection, ``off_m`` the distance to it. So a robot pressed against the inner
        left wall is 0.3 to 2.1 m along (on the first segment), not near the end of the last
        segment behind the wall. A position that sees no segment (inside a wall) gets
        ``nan``, ``inf``.
        """
        pts = np.atleast_2d(np.asarray(p, dtype=np.float64))
        poly, seg, cum = self._path
        a, b = poly[:-1], poly[1:]                                  # (S, 2)
        ab = b - a
        t = ((pts[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300)
        t = np.clip(t, 0.0, 1.0)                                    # (N, S)
        proj = a[None] + t[..., None] * ab[None]
        off = np.hypot(*(pts[:, None] - proj).transpose(2, 0, 1))
        n, s = t.shape
        clear = self.segment_clear(np.repeat(pts, s, axis=0), proj.reshape(-1, 2)).reshape(n, s)
        off = np.where(clear, off, np.inf)
        k = off.argmin(axis=1)
        rows = np.arange(n)
        best = off[rows, k]
        along = np.where(np.isfinite(best), cum[k] + t[rows, k] * seg[k], np.nan)
        return along, best


CODE_LAYOUT = CodeMazeLayout()


def maze_code_spec(layout: CodeMazeLayout = CODE_LAYOUT,
                   max_episode_steps: int = MAX_EPISODE_STEPS) -> DomainSpec:
    """The DomainSpec of the code's maze ('maze-code')."""
    low = np.array(layout.state_low, dtype=np.float64)
    high = np.array(layout.state_high, dtype=np.float64)
    low.flags.writeable = False
    high.flags.writeable = False
    return DomainSpec(name=DOMAIN_NAME, state_low=low, state_high=high,
                      state_names=('x_m', 'y_m', 'theta_rad'), n_actions=N_ACTIONS,
                      action_names=ACTION_NAMES,
                      max_episode_steps=check_int('max_episode_steps', max_episode_steps, 1),
                      r_max=GOAL_REWARD)


def action_velocities(actions: np.ndarray | int, speed_m_s: float = SPEED_M_S,
                      turn_rate_rad_s: float = TURN_RATE_RAD_S) -> tuple[np.ndarray, np.ndarray]:
    """``(v m/s, omega rad/s)`` commanded by action indices (the robot's, when not blocked)."""
    a = np.asarray(actions, dtype=np.int64)
    omega = np.asarray(ANGULAR_SIGNS)[a] * turn_rate_rad_s
    return np.full(a.shape, float(speed_m_s)), omega


def move(states: np.ndarray, v_m_s: np.ndarray, omega_rad_s: np.ndarray,
         dt_s: float = DT_S) -> np.ndarray:
    """Poses (N, 3) after driving ``dt_s`` with constant ``(v, omega)``: the unicycle's arc."""
    s = np.asarray(states, dtype=np.float64)
    dtheta = omega_rad_s * dt_s
    # Chord of the arc: v dt * sin(dtheta / 2) / (dtheta / 2); np.sinc(x) = sin(pi x) / (pi x).
    chord = v_m_s * dt_s * np.sinc(dtheta / (2.0 * math.pi))
    mid = s[:, 2] + 0.5 * dtheta
    out = np.empty_like(s)
    out[:, 0] = s[:, 0] + chord * np.cos(mid)
    out[:, 1] = s[:, 1] + chord * np.sin(mid)
    theta = s[:, 2] + dtheta
    # One step turns by less than a full turn: wrap into [-pi, pi) by one shift.
    out[:, 2] = np.where(theta >= math.pi, theta - 2.0 * math.pi,
                         np.where(theta < -math.pi, theta + 2.0 * math.pi, theta))
    return out


class MazeCodeVectorEnv:
    """``num_envs`` independent copies of the code's maze stepped together (VectorEnv).

    Besides the protocol: :attr:`last_blocked` (the laser blocked forward motion in the last
    step), :attr:`last_hit` (the last step ended unsafe: the -10), :attr:`wall_hits` (-10
    steps in the current episode), :attr:`waypoints_hit` (num_envs, 4) (the code's waypoint
    boxes entered in the current episode; their count is its "performance"), :attr:`unsafe`
    (the laser sees a wall now: the next step cannot move forward).
    """

    def __init__(self, num_envs: int, max_episode_steps: int = MAX_EPISODE_STEPS, *,
                 layout: CodeMazeLayout = CODE_LAYOUT, dt_s: float = DT_S,
                 speed_m_s: float = SPEED_M_S, turn_rate_rad_s: float = TURN_RATE_RAD_S,
                 laser_range_m: float = LASER_RANGE_M, laser_offset_m: float = LASER_OFFSET_M,
                 rng: np.random.Generator | None = None) -> None:
        self.num_envs = check_int('num_envs', num_envs, 1)
        if not isinstance(layout, CodeMazeLayout):
            msg = f'layout must be a CodeMazeLayout, got {type(layout).__name__}'
            raise ConfigError(msg)
        self.layout = layout
        self.spec = maze_code_spec(layout, max_episode_steps)
        self.max_episode_steps = self.spec.max_episode_steps
        self.dt_s = _check_positive('dt_s', dt_s)
        self.speed_m_s = _check_positive('speed_m_s', speed_m_s)
        self.turn_rate_rad_s = _check_positive('turn_rate_rad_s', turn_rate_rad_s)
        self.laser_range_m = _check_positive('laser_range_m', laser_range_m)
        if isinstance(laser_offset_m, bool) or not isinstance(laser_offset_m, int | float) or \
                not (math.isfinite(laser_offset_m) and laser_offset_m >= 0):
            msg = (f'laser_offset_m = {laser_offset_m!r} is invalid: expected a finite '
                   'number >= 0')
            raise ConfigError(msg)
        self.laser_offset_m = float(laser_offset_m)
        if self.turn_rate_rad_s * self.dt_s >= math.pi:
            msg = (f'turn_rate_rad_s * dt_s = {self.turn_rate_rad_s * self.dt_s} is invalid: '
                   'expected less than pi (half a turn per step)')
            raise ConfigError(msg)
        self._rng = rng
        self._omega = np.asarray(ANGULAR_SIGNS) * self.turn_rate_rad_s
        n = self.num_envs
        self._state = np.zeros((n, 3))
        self._dist = np.zeros(n)
        self._unsafe = np.zeros(n, dtype=bool)
        self._steps = np.zeros(n, dtype=np.int64)
        self._done = np.zeros(n, dtype=bool)
        self._started = False
        self.last_blocked = np.zeros(n, dtype=bool)
        self.last_hit = np.zeros(n, dtype=bool)
        self.wall_hits = np.zeros(n, dtype=np.int64)
        self.waypoints_hit = np.zeros((n, len(layout.waypoints)), dtype=bool)

    @property
    def elapsed_steps(self) -> np.ndarray:
        return self._steps.copy()

    @property
    def ended(self) -> np.ndarray:
        return self._done.copy()

    @property
    def unsafe(self) -> np.ndarray:
        """Whether the laser sees a wall within range now (the next step cannot go forward)."""
        return self._unsafe.copy()

    def _unsafe_at(self, states: np.ndarray) -> np.ndarray:
        return self.layout.laser_range(states, self.laser_offset_m) < self.laser_range_m

    def _starts(self, count: int) -> np.ndarray:
        assert self._rng is not None  # set by reset before any call
        theta = -math.pi + 2.0 * math.pi * self._rng.random(count)
        out = np.empty((count, 3))
        out[:, 0], out[:, 1] = self.layout.start
        out[:, 2] = theta
        return out

    def _restart(self, mask: np.ndarray, count: int) -> None:
        start = self._starts(count)
        self._state[mask] = start
        self._dist[mask] = self.layout.distance_to_target(start[:, :2])
        self._unsafe[mask] = self._unsafe_at(start)
        self._steps[mask] = 0
        self._done[mask] = False
        self.last_blocked[mask] = False
        self.last_hit[mask] = False
        self.wall_hits[mask] = 0
        self.waypoints_hit[mask] = False

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Restart every copy at (0, 0) with a random heading; returns obs (num_envs, 3)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self._restart(np.ones(self.num_envs, dtype=bool), self.num_envs)
        self._started = True
        return self._state.copy()

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        """Restart the copies where ``mask`` (bool, (num_envs,)) is True; returns all obs."""
        mask = check_reset_mask('MazeCodeVectorEnv', self._started, mask, self.num_envs)
        count = int(mask.sum())
        if count:
            self._restart(mask, count)
        return self._state.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every copy; returns ``(obs, reward, terminated, truncated)``, batch-first."""
        check_can_step('MazeCodeVectorEnv', self._started, self._done)
        acts = check_actions(actions, self.num_envs, N_ACTIONS)
        # The laser's verdict on the current pose decides (TurtleMaze::step's `safe`): blocked,
        # a turning action turns on the spot and the straight one does nothing.
        blocked = self._unsafe
        v = np.where(blocked, 0.0, self.speed_m_s)
        new = move(self._state, v, self._omega[acts], self.dt_s)
        collide = (v != 0.0) & self.layout.inside_walls(new[:, :2])
        if collide.any():
            new[collide, :2] = self._state[collide, :2]
        d1 = self.layout.distance_to_target(new[:, :2])
        inside = self.layout.in_waypoints(new[:, :2])
        self.waypoints_hit |= inside
        reached = inside[:, -1]
        unsafe = self._unsafe_at(new)
        # get_reward: the goal first, then the laser after the step, else 10 x progress.
        reward = np.where(reached, GOAL_REWARD,
                          np.where(unsafe, -WALL_PENALTY, DISTANCE_GAIN * (self._dist - d1)))
        self._state = new
        self._dist = d1
        self._unsafe = unsafe
        self._steps += 1
        self.last_blocked = blocked | collide
        self.last_hit = unsafe & ~reached
        self.wall_hits += self.last_hit
        terminated = reached
        # The time limit only truncates copies that did not also reach the goal.
        truncated = ~terminated & (self._steps >= self.max_episode_steps)
        self._done = terminated | truncated
        return self._state.copy(), reward, terminated.copy(), truncated


class MazeCodeEnv:
    """One episode of the code's maze at a time: a batch of one of :class:`MazeCodeVectorEnv`."""

    def __init__(self, max_episode_steps: int = MAX_EPISODE_STEPS, *,
                 layout: CodeMazeLayout = CODE_LAYOUT, dt_s: float = DT_S,
                 speed_m_s: float = SPEED_M_S, turn_rate_rad_s: float = TURN_RATE_RAD_S,
                 laser_range_m: float = LASER_RANGE_M, laser_offset_m: float = LASER_OFFSET_M,
                 rng: np.random.Generator | None = None) -> None:
        self._venv = MazeCodeVectorEnv(1, max_episode_steps, layout=layout, dt_s=dt_s,
                                       speed_m_s=speed_m_s, turn_rate_rad_s=turn_rate_rad_s,
                                       laser_range_m=laser_range_m,
                                       laser_offset_m=laser_offset_m, rng=rng)
        self.spec = self._venv.spec
        self.layout = layout
        self.max_episode_steps = self.spec.max_episode_steps
        self._started = False

    @property
    def dt_s(self) -> float:
        return self._venv.dt_s

    @property
    def speed_m_s(self) -> float:
        return self._venv.speed_m_s

    @property
    def turn_rate_rad_s(self) -> float:
        return self._venv.turn_rate_rad_s

    @property
    def elapsed_steps(self) -> int:
        return int(self._venv.elapsed_steps[0])

    @property
    def unsafe(self) -> bool:
        """Whether the laser sees a wall within range now (the next step cannot go forward)."""
        return bool(self._venv.unsafe[0])

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; returns ``(obs, info)``. ``seed`` reseeds the generator."""
        obs = self._venv.reset(seed=seed)
        self._started = True
        return obs[0], {'elapsed_steps': 0}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action``; returns ``(obs, reward, terminated, truncated, info)``.

        ``info`` holds ``elapsed_steps``, ``reached_goal``, ``wall_hit`` (the -10),
        ``blocked`` (no forward motion) and ``waypoints`` (how many waypoint boxes so far).
        """
        if not self._started:
            msg = 'MazeCodeEnv.step called before reset(); call reset(seed=...) first'
            raise IdrrlError(msg)
        if (isinstance(action, bool | np.bool_) or not isinstance(action, int | np.integer)
                or not 0 <= action < N_ACTIONS):
            msg = f'action must be an int in 0..{N_ACTIONS - 1}, got {action!r}'
            raise ConfigError(msg)
        if self._venv.ended[0]:
            msg = (f'MazeCodeEnv.step called after the episode ended (at step '
                   f'{self.elapsed_steps}); call reset() first')
            raise IdrrlError(msg)
        obs, r, term, trunc = self._venv.step(np.array([action], dtype=np.int64))
        info = {'elapsed_steps': self.elapsed_steps, 'reached_goal': bool(term[0]),
                'wall_hit': bool(self._venv.last_hit[0]),
                'blocked': bool(self._venv.last_blocked[0]),
                'waypoints': int(self._venv.waypoints_hit[0].sum())}
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), info
