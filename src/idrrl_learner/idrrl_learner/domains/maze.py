r"""Deceptive maze navigation (thesis Sec 5.3.1, Fig 5.3): a wall between the start and the goal.

A differential-drive robot (a point) drives in a 10 m x 10 m arena from the start ``S`` to the
goal ``G``. A wall stands between them, so the reward -- the distance moved towards the goal --
lures the robot against the wall, on the wrong side of it. The true path first leads *away* from
the goal: up along the start side to the gap at the top of the wall, over, and down to the goal.

Layout (:data:`DEFAULT_LAYOUT`; a picture: ``docs/figures/maze-layout.png``, drawn by
``idrrl-experiment maze-layout``)::

    y (m)
    10 +-------------------+-------------------+
       |          gap: 8 < y < 10              |
     8 |          .------> + -------.          |   true path: towards the top of the
       |         /         |         \         |   wall (away from G), over, down to G
       |        /          |          \        |
       |       /           | wall      v       |
     2 |      S --lure-->  |           G       |   lure: straight at G, into the wall
       |                   |                   |
     0 +-------------------+-------------------+
       0                   5                   10 x (m)

* Arena: ``0 <= x <= 10``, ``0 <= y <= 10`` m; its boundary is a wall.
* Inner wall: the segment from (5, 0) to (5, 8) m (zero thickness); the gap is ``8 < y < 10``.
* Start ``S`` = (2.5, 2.0) m, heading uniform in ``[-pi, pi)`` (the thesis: "spawns in a
  random orientation at the start location").
* Goal ``G`` = (7.5, 2.0) m, reached when the robot is within ``goal_radius_m`` = 0.5 m of it.

Straight-line distance ``S``-``G`` is 5 m; the shortest path around the wall is 13 m and its
first 6.5 m (to the top of the wall) move the robot away from the goal, from 5 m to 6.5 m.

Observation (3 floats):

    =====  ===========  ======  =====  ==================================
    Index  Variable     Min     Max    Unit
    =====  ===========  ======  =====  ==================================
    0      x            0       10     m
    1      y            0       10     m
    2      theta        -pi     pi     rad, heading from +x, counter-clockwise
    =====  ===========  ======  =====  ==================================

Actions (9 discrete): ``a = 3 * i + j`` with angular velocity ``omega = (-1, 0, +1)[i] *
turn_rate_rad_s`` (right, straight, left) and linear velocity ``v = (+1, 0, -1)[j] *
speed_m_s`` (forward, none, reverse) -- the thesis's "three angular velocities (-1, 0, 1) and
three x velocities (forward, neutral, reverse)". Defaults: 1 rad/s, 1 m/s.

Dynamics, one step of ``dt_s`` (default 0.25 s)::

    theta' = wrap(theta + omega * dt)                      into [-pi, pi)
    p'     = p + v * dt * (cos theta', sin theta')         the heading turns first, then moves

If the straight move from ``p`` to ``p'`` touches or crosses a wall (the inner wall or the arena
boundary), the robot does not move (``p' = p``; the turn still happens) and the step is a *wall
hit*.

Reward of a step (``d`` is the straight-line distance to the goal, ignoring walls)::

    r = (d(p) - d(p')) - 10 * hit + 1000 * reached

So the return of an episode telescopes: ``d(S) - d(end) - 10 * hits + 1000 * reached``; without
reaching the goal it is at most ``d(S) - d_min`` (about +2.4 at the wall), and with it about
+1005. ``spec.r_max`` is 1000 (the goal reward).

Episode end:

* Termination: ``d(p') <= goal_radius_m`` (the goal); ``terminated=True``.
* Truncation: ``max_episode_steps`` steps (default 1000, the thesis's) without the goal. A goal
  reached on the last step is termination only.

Seeding is as in :mod:`~idrrl_learner.domains.mountain_car`: ``reset(seed=)`` reseeds one
:class:`numpy.random.Generator` (only the start headings are random); :class:`MazeEnv` is a
batch of one of :class:`MazeVectorEnv`, so the two agree bit for bit. Stepping an ended episode
raises :class:`~idrrl_learner.errors.IdrrlError`.

Recorded episodes (``idrrl_learner.feedback_bags``): ``/maze/pose`` (geometry_msgs/PoseStamped,
frame ``maze``, position in m, orientation = yaw ``theta``), ``/maze/cmd_vel``
(geometry_msgs/TwistStamped: the action taken in the state of that stamp, linear.x in m/s,
angular.z in rad/s), ``/reward`` (geometry_msgs/Vector3Stamped as on the arm: vector.x reward of
the step that led to the state, vector.y status 0 running / 1 terminated (goal) / 2 truncated /
3 start, vector.z episode number, 1 = the first) and ``/episode/events`` (std_msgs/String JSON).
"""

from __future__ import annotations

import functools
import heapq
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from idrrl_common.validation import check_int
from idrrl_interfaces.maze import (
    TEXT_ARENA_M,
    TEXT_GOAL,
    TEXT_GOAL_RADIUS_M,
    TEXT_START,
    TEXT_WALLS,
)
from idrrl_learner.domains.base import (
    DomainSpec,
    check_actions,
    check_can_step,
    check_reset_mask,
)
from idrrl_learner.errors import ConfigError, IdrrlError

GOAL_REWARD = 1000.0
WALL_PENALTY = 10.0
N_ACTIONS = 9
ANGULAR_SIGNS = (-1.0, 0.0, 1.0)
LINEAR_SIGNS = (1.0, 0.0, -1.0)
_ANGULAR_NAMES = ('right', 'straight', 'left')
_LINEAR_NAMES = ('forward', 'stop', 'reverse')
ACTION_NAMES = tuple(f'{a}+{b}' for a in _ANGULAR_NAMES for b in _LINEAR_NAMES)

Point = tuple[float, float]
Segment = tuple[Point, Point]


def _cross(ax: np.ndarray | np.float64, ay: np.ndarray | np.float64, bx: np.ndarray,
           by: np.ndarray) -> np.ndarray:
    cross: np.ndarray = ax * by - ay * bx
    return cross


def segments_touch(p: np.ndarray, q: np.ndarray, a: Point, b: Point) -> np.ndarray:
    """Whether each segment ``p[i] -> q[i]`` touches or crosses the segment ``a -> b``.

    ``p`` and ``q`` have shape (N, 2). Touching (an end point on the other segment, or a
    collinear overlap) counts, so a robot can never come to rest on a wall.
    """
    ax, ay = a
    bx, by = b
    px, py, qx, qy = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    d1 = _cross(np.float64(bx - ax), np.float64(by - ay), px - ax, py - ay)
    d2 = _cross(np.float64(bx - ax), np.float64(by - ay), qx - ax, qy - ay)
    d3 = _cross(qx - px, qy - py, ax - px, ay - py)
    d4 = _cross(qx - px, qy - py, bx - px, by - py)
    hit: np.ndarray = (d1 * d2 <= 0.0) & (d3 * d4 <= 0.0)
    collinear = (d1 == 0.0) & (d2 == 0.0)
    if collinear.any():
        # On one line: the sign tests pass trivially, so compare the extents along the line.
        ux, uy = bx - ax, by - ay
        t_p = (px - ax) * ux + (py - ay) * uy
        t_q = (qx - ax) * ux + (qy - ay) * uy
        length2 = ux * ux + uy * uy
        overlap = (np.maximum(t_p, t_q) >= 0.0) & (np.minimum(t_p, t_q) <= length2)
        hit = np.where(collinear, overlap, hit)
    return hit


def _touch_any(p: np.ndarray, q: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """:func:`segments_touch` of each move against every wall (W, 2, 2) at once: any hit."""
    a = walls[None, :, 0, :]                # (1, W, 2)
    u = walls[None, :, 1, :] - a            # wall direction
    pp, qq = p[:, None, :], q[:, None, :]   # (N, 1, 2)
    m = qq - pp
    d1 = u[..., 0] * (pp[..., 1] - a[..., 1]) - u[..., 1] * (pp[..., 0] - a[..., 0])
    d2 = u[..., 0] * (qq[..., 1] - a[..., 1]) - u[..., 1] * (qq[..., 0] - a[..., 0])
    ap = a - pp
    bp = ap + u
    d3 = m[..., 0] * ap[..., 1] - m[..., 1] * ap[..., 0]
    d4 = m[..., 0] * bp[..., 1] - m[..., 1] * bp[..., 0]
    hit = (d1 * d2 <= 0.0) & (d3 * d4 <= 0.0)
    collinear = (d1 == 0.0) & (d2 == 0.0)
    if collinear.any():
        t_p = -(ap * u).sum(axis=-1)
        t_q = ((qq - a) * u).sum(axis=-1)
        length2 = (u * u).sum(axis=-1)
        overlap = (np.maximum(t_p, t_q) >= 0.0) & (np.minimum(t_p, t_q) <= length2)
        hit = np.where(collinear, overlap, hit)
    touched: np.ndarray = hit.any(axis=1)
    return touched


@dataclass(frozen=True)
class MazeLayout:
    """Arena, walls, start and goal of a maze (all in metres).

    Attributes:
        width_m: Arena extent in x (the arena is ``[0, width_m] x [0, height_m]``).
        height_m: Arena extent in y.
        walls: Inner wall segments ``((x0, y0), (x1, y1))``; the arena boundary is a wall too.
        start: Start position ``S``.
        goal: Goal position ``G``.
        goal_radius_m: The goal is reached within this distance of ``G``.
    """

    width_m: float = TEXT_ARENA_M[0]
    height_m: float = TEXT_ARENA_M[1]
    walls: tuple[Segment, ...] = TEXT_WALLS
    start: Point = TEXT_START
    goal: Point = TEXT_GOAL
    goal_radius_m: float = TEXT_GOAL_RADIUS_M

    def __post_init__(self) -> None:
        for name in ('width_m', 'height_m', 'goal_radius_m'):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                msg = f'MazeLayout.{name} = {v!r} is invalid: expected a positive number'
                raise ConfigError(msg)
        for name in ('start', 'goal'):
            x, y = getattr(self, name)
            if not (0.0 < x < self.width_m and 0.0 < y < self.height_m):
                msg = (f'MazeLayout.{name} = {(x, y)} is outside the arena '
                       f'(0, {self.width_m}) x (0, {self.height_m})')
                raise ConfigError(msg)
        s = np.array([self.start])
        for wall in self.walls:
            if segments_touch(s, s, *wall)[0]:
                msg = f'MazeLayout.start {self.start} lies on the wall {wall}'
                raise ConfigError(msg)

    @property
    def low(self) -> np.ndarray:
        return np.array([0.0, 0.0, -math.pi])

    @property
    def high(self) -> np.ndarray:
        return np.array([self.width_m, self.height_m, math.pi])

    def blocked(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Whether the straight moves ``p[i] -> q[i]`` (shape (N, 2)) hit a wall."""
        out = ((q[:, 0] <= 0.0) | (q[:, 0] >= self.width_m)
               | (q[:, 1] <= 0.0) | (q[:, 1] >= self.height_m))
        if self.walls:
            out |= _touch_any(p, q, self._wall_array)
        return out

    @functools.cached_property
    def _wall_array(self) -> np.ndarray:
        """The inner walls as an array (W, 2, 2), built on first use."""
        return np.array(self.walls, dtype=np.float64).reshape(-1, 2, 2)

    def distance_to_goal(self, p: np.ndarray) -> np.ndarray:
        """Straight-line distance (m) of positions ``p`` (..., 2) to the goal: the lure."""
        p = np.asarray(p, dtype=np.float64)
        distance: np.ndarray = np.hypot(p[..., 0] - self.goal[0], p[..., 1] - self.goal[1])
        return distance

    def sees_goal(self, p: np.ndarray) -> np.ndarray:
        """Whether the straight line from each position (N, 2) to the goal is free of walls."""
        p = np.atleast_2d(np.asarray(p, dtype=np.float64))
        g = np.broadcast_to(np.array(self.goal), p.shape)
        out = np.ones(len(p), dtype=bool)
        for wall in self.walls:
            out &= ~segments_touch(p, g, *wall)
        return out

    def _corners(self) -> list[Point]:
        return [pt for wall in self.walls for pt in wall
                if 0.0 < pt[0] < self.width_m and 0.0 < pt[1] < self.height_m]

    def _clear(self, p: np.ndarray, q: np.ndarray, *, p_corner: bool = False,
               q_corner: bool = True) -> np.ndarray:
        """Whether segments ``p[i] -> q[i]`` touch no wall on the way.

        An end that is a wall's end point (a corner of a path: ``p_corner`` / ``q_corner``) is
        pulled 1 um towards the other end first, so that the segment is not blocked by touching
        the corner it ends at; one running along or through a wall still is. Other ends are
        not moved: a position next to a wall must not see through it.
        """
        d = q - p
        length = np.hypot(d[:, 0], d[:, 1])[:, None]
        eps = np.where(length > 2e-6, 1e-6 / np.maximum(length, 1e-300), 0.0)
        a = p + eps * d if p_corner else p
        b = q - eps * d if q_corner else q
        out = np.ones(len(p), dtype=bool)
        for wall in self.walls:
            out &= ~segments_touch(a, b, *wall)
        return out

    def geodesic_distance(self, p: np.ndarray) -> np.ndarray:
        """Shortest-path distance (m) to the goal around the walls, for positions (N, 2).

        Shortest paths among segment obstacles bend only at segment end points, so this is a
        visibility graph over the inner walls' end points (those inside the arena), solved once
        from the goal with Dijkstra.
        """
        p = np.atleast_2d(np.asarray(p, dtype=np.float64))
        corners = self._corners()
        to_goal = self._corner_distances(tuple(corners))
        g = np.broadcast_to(np.array(self.goal, dtype=np.float64), p.shape)
        best = np.where(self._clear(p, g, q_corner=False), self.distance_to_goal(p), np.inf)
        for c, dc in zip(corners, to_goal, strict=True):
            if not math.isfinite(dc):
                continue
            cp = np.broadcast_to(np.array(c, dtype=np.float64), p.shape)
            d = np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) + dc
            best = np.where(self._clear(p, cp), np.minimum(best, d), best)
        return best

    def shortest_path(self, start: Point | None = None) -> np.ndarray:
        """The shortest path from ``start`` (default ``S``) to the goal: polyline (M, 2)."""
        p = np.array(self.start if start is None else start, dtype=np.float64)
        corners = self._corners()
        to_goal = self._corner_distances(tuple(corners))
        out = [p]
        goal = np.array(self.goal, dtype=np.float64)
        for k in range(len(corners) + 1):
            if self._clear(p[None], goal[None], p_corner=k > 0, q_corner=False)[0]:
                break
            here = float(self.geodesic_distance(p[None])[0])
            nxt = None
            for c, dc in zip(corners, to_goal, strict=True):
                cp = np.array(c, dtype=np.float64)
                if (not np.array_equal(cp, p)
                        and self._clear(p[None], cp[None], p_corner=k > 0)[0]
                        and abs(math.dist(p, c) + dc - here) < 1e-9):
                    nxt = cp
                    break
            if nxt is None:
                break
            out.append(nxt)
            p = nxt
        out.append(goal)
        return np.array(out)

    def distance_to_walls(self, p: np.ndarray) -> np.ndarray:
        """Distance (m) of positions (N, 2) to the nearest inner wall (inf without walls)."""
        pts = np.atleast_2d(np.asarray(p, dtype=np.float64))
        if not self.walls:
            return np.full(len(pts), np.inf)
        w = self._wall_array
        return self.distance_to_path(pts, w[0]) if len(w) == 1 else np.min(
            [self.distance_to_path(pts, seg) for seg in w], axis=0)

    def distance_to_path(self, p: np.ndarray, path: np.ndarray | None = None) -> np.ndarray:
        """Distance (m) of positions (N, 2) to a polyline (default: :meth:`shortest_path`)."""
        pts = np.atleast_2d(np.asarray(p, dtype=np.float64))
        poly = self.shortest_path() if path is None else np.asarray(path, dtype=np.float64)
        a, b = poly[:-1][None], poly[1:][None]          # (1, S, 2)
        ab = b - a
        t = ((pts[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300)
        proj = a + np.clip(t, 0.0, 1.0)[..., None] * ab
        distance: np.ndarray = np.hypot(*(pts[:, None] - proj).transpose(2, 0, 1)).min(axis=1)
        return distance

    def _corner_distances(self, corners: tuple[Point, ...]) -> list[float]:
        """Dijkstra from the goal over the visibility graph of the corners."""
        n = len(corners)
        dist = [math.inf] * n
        if n == 0:
            return dist
        pts = np.array(corners, dtype=np.float64).reshape(-1, 2)
        goal = np.broadcast_to(np.array(self.goal, dtype=np.float64), pts.shape)
        sees = self._clear(pts, goal, p_corner=True, q_corner=False)
        heap: list[tuple[float, int]] = []
        for i in range(n):
            if sees[i]:
                dist[i] = math.dist(corners[i], self.goal)
                heap.append((dist[i], i))
        heapq.heapify(heap)
        while heap:
            d, i = heapq.heappop(heap)
            if d > dist[i]:
                continue
            others = np.broadcast_to(pts[i], pts.shape)
            free = self._clear(pts, others, p_corner=True)
            for j in range(n):
                if j == i or not free[j]:
                    continue
                nd = d + math.dist(corners[i], corners[j])
                if nd < dist[j]:
                    dist[j] = nd
                    heapq.heappush(heap, (nd, j))
        return dist


DEFAULT_LAYOUT = MazeLayout()


def _check_positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and value > 0):
        msg = f'{name} = {value!r} is invalid: expected a positive finite number'
        raise ConfigError(msg)
    return float(value)


def maze_spec(layout: MazeLayout = DEFAULT_LAYOUT, max_episode_steps: int = 1000) -> DomainSpec:
    """The DomainSpec of the maze ('maze')."""
    low, high = layout.low, layout.high
    low.flags.writeable = False
    high.flags.writeable = False
    return DomainSpec(name='maze', state_low=low, state_high=high,
                      state_names=('x_m', 'y_m', 'theta_rad'), n_actions=N_ACTIONS,
                      action_names=ACTION_NAMES,
                      max_episode_steps=check_int('max_episode_steps', max_episode_steps, 1),
                      r_max=GOAL_REWARD)


def action_velocities(actions: np.ndarray | int, speed_m_s: float = 1.0,
                      turn_rate_rad_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(v m/s, omega rad/s)`` of action indices (see the module docstring)."""
    a = np.asarray(actions, dtype=np.int64)
    omega = np.asarray(ANGULAR_SIGNS)[a // 3] * turn_rate_rad_s
    v = np.asarray(LINEAR_SIGNS)[a % 3] * speed_m_s
    return v, omega


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Angles wrapped into ``[-pi, pi)``."""
    wrapped: np.ndarray = (np.asarray(theta) + math.pi) % (2.0 * math.pi) - math.pi
    return wrapped


class MazeVectorEnv:
    """``num_envs`` independent copies of the maze stepped together (the VectorEnv protocol).

    Besides the protocol, :attr:`last_hit` says which copies hit a wall in the last step and
    :attr:`wall_hits` counts each copy's hits in its current episode.
    """

    def __init__(self, num_envs: int, layout: MazeLayout = DEFAULT_LAYOUT,
                 max_episode_steps: int = 1000, *, dt_s: float = 0.25, speed_m_s: float = 1.0,
                 turn_rate_rad_s: float = 1.0, rng: np.random.Generator | None = None) -> None:
        self.num_envs = check_int('num_envs', num_envs, 1)
        if not isinstance(layout, MazeLayout):
            msg = f'layout must be a MazeLayout, got {type(layout).__name__}'
            raise ConfigError(msg)
        self.layout = layout
        self.spec = maze_spec(layout, max_episode_steps)
        self.max_episode_steps = self.spec.max_episode_steps
        self.dt_s = _check_positive('dt_s', dt_s)
        self.speed_m_s = _check_positive('speed_m_s', speed_m_s)
        self.turn_rate_rad_s = _check_positive('turn_rate_rad_s', turn_rate_rad_s)
        self._rng = rng
        self._state = np.zeros((self.num_envs, 3))
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._done = np.zeros(self.num_envs, dtype=bool)
        self._started = False
        self.last_hit = np.zeros(self.num_envs, dtype=bool)
        self.wall_hits = np.zeros(self.num_envs, dtype=np.int64)
        # Per action: distance moved along the heading in one step, and the turn in one step.
        v, omega = action_velocities(np.arange(N_ACTIONS), self.speed_m_s, self.turn_rate_rad_s)
        self._v_table = v * self.dt_s
        self._w_table = omega * self.dt_s
        if self.turn_rate_rad_s * self.dt_s >= math.pi:
            msg = (f'turn_rate_rad_s * dt_s = {self.turn_rate_rad_s * self.dt_s} is invalid: '
                   'expected less than pi (half a turn per step)')
            raise ConfigError(msg)
        self._dist = np.zeros(self.num_envs)

    @property
    def elapsed_steps(self) -> np.ndarray:
        return self._steps.copy()

    @property
    def ended(self) -> np.ndarray:
        return self._done.copy()

    def _starts(self, count: int) -> np.ndarray:
        assert self._rng is not None  # set by reset before any call
        theta = -math.pi + 2.0 * math.pi * self._rng.random(count)
        out = np.empty((count, 3))
        out[:, 0], out[:, 1] = self.layout.start
        out[:, 2] = theta
        return out

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Restart every copy at the start with a random heading; returns obs (num_envs, 3)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self._state = self._starts(self.num_envs)
        self._dist = self.layout.distance_to_goal(self._state[:, :2])
        self._steps[:] = 0
        self._done[:] = False
        self.wall_hits[:] = 0
        self.last_hit[:] = False
        self._started = True
        return self._state.copy()

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        """Restart the copies where ``mask`` (bool, (num_envs,)) is True; returns all obs."""
        mask = check_reset_mask('MazeVectorEnv', self._started, mask, self.num_envs)
        count = int(mask.sum())
        if count:
            self._state[mask] = self._starts(count)
            self._dist[mask] = self.layout.distance_to_goal(self._state[mask, :2])
            self._steps[mask] = 0
            self._done[mask] = False
            self.wall_hits[mask] = 0
            self.last_hit[mask] = False
        return self._state.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every copy; returns ``(obs, reward, terminated, truncated)``, batch-first."""
        check_can_step('MazeVectorEnv', self._started, self._done)
        acts = check_actions(actions, self.num_envs, N_ACTIONS)
        v = self._v_table[acts]
        theta = self._state[:, 2] + self._w_table[acts]
        # Wrap into [-pi, pi): one step turns by less than a full turn.
        theta = np.where(theta >= math.pi, theta - 2.0 * math.pi,
                         np.where(theta < -math.pi, theta + 2.0 * math.pi, theta))
        p = self._state[:, :2]
        q = np.empty_like(p)
        q[:, 0] = p[:, 0] + v * np.cos(theta)
        q[:, 1] = p[:, 1] + v * np.sin(theta)
        hit = self.layout.blocked(p, q) & (v != 0.0)
        if hit.any():
            q[hit] = p[hit]
        d0 = self._dist
        d1 = np.hypot(q[:, 0] - self.layout.goal[0], q[:, 1] - self.layout.goal[1])
        reached = d1 <= self.layout.goal_radius_m
        reward = (d0 - d1) - WALL_PENALTY * hit + GOAL_REWARD * reached
        state = np.empty_like(self._state)
        state[:, :2] = q
        state[:, 2] = theta
        self._state = state
        self._dist = d1
        self._steps += 1
        self.last_hit = hit
        self.wall_hits += hit
        terminated = reached
        # The time limit only truncates copies that did not also reach the goal.
        truncated = ~terminated & (self._steps >= self.max_episode_steps)
        self._done = terminated | truncated
        return self._state.copy(), reward, terminated.copy(), truncated


class MazeEnv:
    """One maze episode at a time, Gymnasium-style: a batch of one of :class:`MazeVectorEnv`."""

    def __init__(self, layout: MazeLayout = DEFAULT_LAYOUT, max_episode_steps: int = 1000, *,
                 dt_s: float = 0.25, speed_m_s: float = 1.0, turn_rate_rad_s: float = 1.0,
                 rng: np.random.Generator | None = None) -> None:
        self._venv = MazeVectorEnv(1, layout, max_episode_steps, dt_s=dt_s,
                                   speed_m_s=speed_m_s, turn_rate_rad_s=turn_rate_rad_s,
                                   rng=rng)
        self.spec = self._venv.spec
        self.layout = layout
        self.max_episode_steps = self.spec.max_episode_steps
        self._started = False

    @property
    def dt_s(self) -> float:
        return self._venv.dt_s

    @property
    def elapsed_steps(self) -> int:
        return int(self._venv.elapsed_steps[0])

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; returns ``(obs, info)``. ``seed`` reseeds the generator."""
        obs = self._venv.reset(seed=seed)
        self._started = True
        return obs[0], {'elapsed_steps': 0}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action``; returns ``(obs, reward, terminated, truncated, info)``.

        ``info`` holds ``elapsed_steps``, ``reached_goal`` and ``wall_hit``.
        """
        if not self._started:
            msg = 'MazeEnv.step called before reset(); call reset(seed=...) first'
            raise IdrrlError(msg)
        if (isinstance(action, bool | np.bool_) or not isinstance(action, int | np.integer)
                or not 0 <= action < N_ACTIONS):
            msg = f'action must be an int in 0..{N_ACTIONS - 1}, got {action!r}'
            raise ConfigError(msg)
        if self._venv.ended[0]:
            msg = (f'MazeEnv.step called after the episode ended (at step '
                   f'{self.elapsed_steps}); call reset() first')
            raise IdrrlError(msg)
        obs, r, term, trunc = self._venv.step(np.array([action], dtype=np.int64))
        info = {'elapsed_steps': self.elapsed_steps, 'reached_goal': bool(term[0]),
                'wall_hit': bool(self._venv.last_hit[0])}
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), info
