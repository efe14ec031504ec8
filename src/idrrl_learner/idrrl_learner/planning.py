"""Personalized path planning (Sec 5.3.2, Fig 5.5): a grid planner that human feedback steers.

Pure (no rclpy, no Qt, no bag I/O): the world, the cost map, an A* planner, a traversal of a
path (the states a robot following it would record), and the measures of Fig 5.5. The
experiment that records the traversal as a bag, annotates it through the annotation contract
and re-plans is :mod:`idrrl_learner.experiments.personalized`.

World (:class:`HallwayWorld`, metres; the default is drawn in ``docs/figures/fig5.5.png``)
    A hallway runs east from the start, ``y`` in [1, 4], to a sharp corner and turns north,
    ``x`` in [12, 15], up to the goal. In the hallway's north wall, ``x`` in [8, 10], opens a
    descending stairway (the stairwell, ``y`` in [4, 6]): the robot's sensors do not see a drop,
    so the stairs are free space in the cost map, and the opening has no wall to keep away
    from. The inner corner of the turn is the point (12, 4); the cheapest path runs from the
    start diagonally towards it, so it passes the stairwell and the corner closely.

Cost (:func:`cost_grid`), per cell, like a ROS costmap (Dijkstra global planning on a weighted
combination of distance and obstacle cost)::

    lethal (not traversable)      if the distance to the nearest obstacle < robot_radius_m
    c = 1 + obstacle_weight * exp(-(d_obstacle - robot_radius_m) / obstacle_decay_m)
          + feedback_weight * max(0, -H(x, y))                           otherwise

    and a move between neighbouring cells costs its length (m) times the mean c of the two.

``H`` is the human-feedback function of :mod:`idrrl_learner.feedback`, built from annotations
of a recorded traversal; only negative feedback adds cost (a planner's cost per metre never
drops below 1, so positive feedback is ignored here). "The more extreme the negative feedback
[...] the more the planner is incentivized to avoid those states" -- the added cost is
proportional to ``-H``.

Planner (:func:`plan`): A* on the 16-connected grid with the straight-line distance as the
heuristic (admissible: every metre costs at least 1), so it returns a cheapest path.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from idrrl_common.validation import doc as _doc
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.errors import ConfigError, IdrrlError

Rect = tuple[float, float, float, float]  # x0, y0, x1, y1


class PlanningError(IdrrlError):
    """No path exists, or a start / goal is not traversable."""


@dataclass(frozen=True)
class PlannerConfig:
    """Grid and cost-map settings."""

    resolution_m: float = _doc('Grid cell size, m.', default=0.1)
    robot_radius_m: float = _doc('Cells closer than this to an obstacle are lethal, m.',
                                 default=0.3)
    obstacle_weight: float = _doc('Obstacle cost at the robot radius (per metre).',
                                  default=2.0)
    obstacle_decay_m: float = _doc('Decay length of the obstacle cost, m (ROS costmaps: a '
                                   'cost_scaling_factor of 10 / m).', default=0.1)
    feedback_weight: float = _doc('Cost per metre added per unit of negative feedback.',
                                  default=8.0)

    def __post_init__(self) -> None:
        for name in ('resolution_m', 'robot_radius_m', 'obstacle_decay_m'):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not (math.isfinite(v) and v > 0):
                msg = f'{name} = {v!r} is invalid: expected a positive number'
                raise ConfigError(msg)
        for name in ('obstacle_weight', 'feedback_weight'):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not (math.isfinite(v) and v >= 0):
                msg = f'{name} = {v!r} is invalid: expected a number >= 0'
                raise ConfigError(msg)


@dataclass(frozen=True)
class HallwayWorld:
    """Free space as a union of rectangles, the stairs, the corner, start and goal (m)."""

    width_m: float = 16.0
    height_m: float = 12.0
    free: tuple[Rect, ...] = ((0.5, 1.0, 15.0, 4.0),    # the east-west hallway
                              (12.0, 1.0, 15.0, 11.5),  # the north hallway
                              (8.0, 4.0, 10.0, 6.0))    # the stairwell (free: not sensed)
    stairs: Rect = (8.0, 4.0, 10.0, 6.0)
    corner: tuple[float, float] = (12.0, 4.0)
    start: tuple[float, float] = (1.5, 2.5)
    goal: tuple[float, float] = (13.5, 10.5)


def hallway_spec(world: HallwayWorld) -> DomainSpec:
    """The robot state (x, y, theta) of a traversal, as a DomainSpec (for H's box)."""
    low = np.array([0.0, 0.0, -math.pi])
    high = np.array([world.width_m, world.height_m, math.pi])
    return DomainSpec(name='hallway', state_low=low, state_high=high,
                      state_names=('x_m', 'y_m', 'theta_rad'), n_actions=1,
                      action_names=('follow',), max_episode_steps=1, r_max=0.0)


def human_cost(feedback: Any, grid: GridMap, learner: int = 0) -> np.ndarray:
    """``-H(x, y)`` at every cell centre (heading 0), the planner's feedback cost per unit.

    ``feedback`` is a :class:`~idrrl_learner.feedback.HumanFeedback` over (x, y, theta)
    whose ``variables`` should be the position (``'0,1'``): a cost map has no heading.
    """
    xs, ys = grid.centres()
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    return -feedback.value_at(learner, pts).reshape(gx.shape)


class GridMap(NamedTuple):
    """A rasterised world: ``free[iy, ix]`` for the cell centred at ``(x, y)``."""

    free: np.ndarray          # (ny, nx) bool
    stairs: np.ndarray        # (ny, nx) bool
    obstacle_distance: np.ndarray  # (ny, nx) m, distance from the cell centre to an obstacle
    resolution_m: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates (x (nx,), y (ny,))."""
        ny, nx = self.free.shape
        r = self.resolution_m
        return (np.arange(nx) + 0.5) * r, (np.arange(ny) + 0.5) * r

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """``(iy, ix)`` of the cell holding ``(x, y)``."""
        r = self.resolution_m
        return int(y // r), int(x // r)

    def world(self, cells: np.ndarray) -> np.ndarray:
        """Cell centres (N, 2) of ``cells`` (N, 2) given as ``(iy, ix)``."""
        c = np.asarray(cells, dtype=np.float64)
        return np.column_stack([(c[:, 1] + 0.5) * self.resolution_m,
                                (c[:, 0] + 0.5) * self.resolution_m])


def _in_rects(x: np.ndarray, y: np.ndarray, rects: tuple[Rect, ...]) -> np.ndarray:
    out = np.zeros(np.broadcast(x, y).shape, dtype=bool)
    for x0, y0, x1, y1 in rects:
        out |= (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    return out


def distance_to_mask(points: np.ndarray, mask: np.ndarray, resolution_m: float,
                     chunk: int = 4096) -> np.ndarray:
    """Exact distance (m) from each point (N, 2) to the nearest cell centre of ``mask``.

    Only the mask's boundary cells can be nearest to a point outside it, so only those are
    compared; a point inside the mask is at distance 0.
    """
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return np.full(len(points), np.inf)
    # Cells beyond the grid count as part of the mask, so the grid's own border is not a
    # boundary (a mask of obstacles then has the outside as obstacle too).
    pad = np.pad(mask, 1, constant_values=True)
    inner = (pad[1:-1, 1:-1] & pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2]
             & pad[1:-1, 2:])
    iy, ix = np.nonzero(mask & ~inner)
    targets = np.column_stack([(ix + 0.5) * resolution_m, (iy + 0.5) * resolution_m])
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    out = np.empty(len(pts))
    for i in range(0, len(pts), chunk):
        d = pts[i:i + chunk, None, :] - targets[None, :, :]
        out[i:i + chunk] = np.sqrt((d * d).sum(axis=2).min(axis=1))
    r = resolution_m
    cy = np.clip((pts[:, 1] // r).astype(np.int64), 0, mask.shape[0] - 1)
    cx = np.clip((pts[:, 0] // r).astype(np.int64), 0, mask.shape[1] - 1)
    out[mask[cy, cx]] = 0.0
    return out


def rasterize(world: HallwayWorld, resolution_m: float = 0.1) -> GridMap:
    """The world on a grid; obstacle distances measured to obstacle cell *edges*."""
    nx = int(round(world.width_m / resolution_m))
    ny = int(round(world.height_m / resolution_m))
    xs = (np.arange(nx) + 0.5) * resolution_m
    ys = (np.arange(ny) + 0.5) * resolution_m
    gx, gy = np.meshgrid(xs, ys)
    free = _in_rects(gx, gy, world.free)
    stairs = _in_rects(gx, gy, (world.stairs,))
    # Centre-to-centre distance minus half a cell: the distance to the obstacle cell's edge
    # (0 in obstacles; only free cells need computing).
    dist = np.zeros(free.shape)
    dist[free] = distance_to_mask(np.column_stack([gx[free], gy[free]]), ~free,
                                  resolution_m) - resolution_m / 2
    return GridMap(free, stairs, np.maximum(dist, 0.0), resolution_m)


def cost_grid(grid: GridMap, cfg: PlannerConfig, human_cost: np.ndarray | None = None
              ) -> np.ndarray:
    """Cost per metre of every cell (``inf`` where lethal); see the module docstring."""
    d = grid.obstacle_distance
    cost = 1.0 + cfg.obstacle_weight * np.exp(-(d - cfg.robot_radius_m) / cfg.obstacle_decay_m)
    if human_cost is not None:
        if human_cost.shape != cost.shape:
            msg = f'human_cost has shape {human_cost.shape}, the grid {cost.shape}'
            raise ConfigError(msg)
        cost = cost + cfg.feedback_weight * np.maximum(np.asarray(human_cost), 0.0)
    return np.where(grid.free & (d >= cfg.robot_radius_m), cost, np.inf)


# 16-connected moves: the 8 neighbours plus the 8 knight moves, so that a path can head in
# 16 directions (every 22.5-26.6 degrees) and the grid's metric is within 2.7% of the
# Euclidean one (8-connected: 8.2%, which makes "straight, then diagonal" as cheap as the
# direct line and the cheapest path an artefact of the grid).
_MOVES: tuple[tuple[int, int, tuple[tuple[int, int], ...]], ...] = (
    *((dy, dx, ((0, dx), (dy, 0)) if dy and dx else ())
      for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx),
    *((dy, dx, ((0, int(math.copysign(1, dx))), (dy, int(math.copysign(1, dx))))
       if abs(dx) == 2 else ((int(math.copysign(1, dy)), 0), (int(math.copysign(1, dy)), dx)))
      for dy, dx in ((1, 2), (2, 1), (-1, 2), (-2, 1), (1, -2), (2, -1), (-1, -2), (-2, -1))),
)


def plan(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
         resolution_m: float) -> np.ndarray:
    """Cheapest 16-connected path of cells ``(iy, ix)`` from ``start`` to ``goal`` (A*).

    A move costs its length times the mean cost of the cells it touches (its two ends, and for
    a diagonal or knight move the two cells it passes between or through, which must be
    traversable too: no corner cutting).

    Raises:
        PlanningError: ``start`` or ``goal`` is lethal or outside, or no path exists.
    """
    ny, nx = cost.shape
    for name, (iy, ix) in (('start', start), ('goal', goal)):
        if not (0 <= iy < ny and 0 <= ix < nx) or not math.isfinite(cost[iy, ix]):
            msg = f'{name} cell {(iy, ix)} is outside the grid or not traversable'
            raise PlanningError(msg)
    flat = cost.ravel().tolist()
    gy, gx = goal
    r = resolution_m
    moves = [(dy, dx, via, math.hypot(dy, dx) * r) for dy, dx, via in _MOVES]
    best = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(math.hypot(start[0] - gy, start[1] - gx) * r, 0.0, start)]
    closed: set[tuple[int, int]] = set()
    inf = math.inf
    while heap:
        _, g, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == goal:
            break
        closed.add(cur)
        cy, cx = cur
        c0 = flat[cy * nx + cx]
        for dy, dx, via, length in moves:
            y, x = cy + dy, cx + dx
            if not (0 <= y < ny and 0 <= x < nx):
                continue
            c1 = flat[y * nx + x]
            if c1 == inf:
                continue
            if via:
                (ay, ax), (by, bx) = via
                ca, cb = flat[(cy + ay) * nx + cx + ax], flat[(cy + by) * nx + cx + bx]
                if ca == inf or cb == inf:
                    continue
                mean = (c0 + c1 + ca + cb) / 4.0
            else:
                mean = (c0 + c1) / 2.0
            ng = g + length * mean
            if ng < best.get((y, x), inf):
                best[(y, x)] = ng
                parent[(y, x)] = cur
                heapq.heappush(heap, (ng + math.hypot(y - gy, x - gx) * r, ng, (y, x)))
    if goal not in best:
        msg = f'no path from {start} to {goal}'
        raise PlanningError(msg)
    path = [goal]
    while path[-1] != start:
        path.append(parent[path[-1]])
    return np.array(path[::-1], dtype=np.int64)


def path_cost(cost: np.ndarray, cells: np.ndarray, resolution_m: float) -> float:
    """The cost of a path of cells, as :func:`plan` counts it."""
    vias = {(dy, dx): via for dy, dx, via in _MOVES}
    c = np.asarray(cells)
    total = 0.0
    for (y0, x0), (y1, x1) in zip(c[:-1].tolist(), c[1:].tolist(), strict=True):
        via = vias[(y1 - y0, x1 - x0)]
        vals = [cost[y0, x0], cost[y1, x1]] + [cost[y0 + a, x0 + b] for a, b in via]
        total += math.hypot(y1 - y0, x1 - x0) * resolution_m * sum(vals) / len(vals)
    return total


def segment_cost(cost: np.ndarray, a: np.ndarray, b: np.ndarray, resolution_m: float
                 ) -> float:
    """Cost of the straight move ``a -> b`` (m): its length times the mean cost along it.

    Sampled every quarter cell; ``inf`` if any sample lies in a lethal cell.
    """
    length = math.dist(a, b)
    n = max(2, int(math.ceil(length / (resolution_m / 4))) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = np.asarray(a) + t * (np.asarray(b) - np.asarray(a))
    iy = np.clip((pts[:, 1] // resolution_m).astype(np.int64), 0, cost.shape[0] - 1)
    ix = np.clip((pts[:, 0] // resolution_m).astype(np.int64), 0, cost.shape[1] - 1)
    vals = cost[iy, ix]
    if not np.all(np.isfinite(vals)):
        return math.inf
    return length * float(vals.mean())


def smooth(points: np.ndarray, cost: np.ndarray, resolution_m: float) -> np.ndarray:
    """Shortcut a grid path: replace sub-paths by straight moves that are no costlier.

    From each kept point, jump to the furthest later point whose straight move is
    traversable and costs at most the grid path between them (:func:`segment_cost` of each
    grid step, so costs are compared on the same footing). The result is never costlier than
    the input; this removes the grid's artefacts (where along a straight stretch the 16
    directions are mixed) so that the path goes where the cost, not the grid, sends it.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) <= 2:
        return p.copy()
    step = np.array([segment_cost(cost, p[i], p[i + 1], resolution_m)
                     for i in range(len(p) - 1)])
    prefix = np.concatenate([[0.0], np.cumsum(step)])
    out = [p[0]]
    i = 0
    while i < len(p) - 1:
        j = len(p) - 1
        while j > i + 1:
            direct = segment_cost(cost, p[i], p[j], resolution_m)
            if direct <= prefix[j] - prefix[i] + 1e-9:
                break
            j -= 1
        out.append(p[j])
        i = j
    return np.array(out)


def path_length(points: np.ndarray) -> float:
    """Length (m) of a polyline (N, 2)."""
    p = np.asarray(points, dtype=np.float64)
    return float(np.hypot(*(np.diff(p, axis=0).T)).sum())


def traverse(points: np.ndarray, speed_m_s: float = 0.5, dt_s: float = 0.2,
             start_ns: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A robot following the polyline at constant speed: ``(stamps_ns (K,), states (K, 3))``.

    States are ``(x, y, theta)`` every ``dt_s`` along the path (the last one at its end),
    ``theta`` the heading of the path there.
    """
    p = np.asarray(points, dtype=np.float64)
    seg = np.hypot(*(np.diff(p, axis=0).T))
    s_cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = s_cum[-1]
    step = speed_m_s * dt_s
    s = np.append(np.arange(0.0, total, step), total)
    x = np.interp(s, s_cum, p[:, 0])
    y = np.interp(s, s_cum, p[:, 1])
    idx = np.clip(np.searchsorted(s_cum, s, side='right') - 1, 0, len(seg) - 1)
    d = np.diff(p, axis=0)
    theta = np.arctan2(d[idx, 1], d[idx, 0])
    stamps = start_ns + np.round(np.arange(len(s)) * dt_s * 1e9).astype(np.int64)
    return stamps, np.column_stack([x, y, theta])


class Clearances(NamedTuple):
    stairs_m: float   # smallest distance of the path to the stairs region
    corner_m: float   # smallest distance of the path to the inner corner
    length_m: float


def clearances(points: np.ndarray, world: HallwayWorld, grid: GridMap) -> Clearances:
    """The Fig 5.5 measures of a path (polyline of points, m)."""
    p = np.asarray(points, dtype=np.float64)
    # Densify so that a long straight segment's closest approach is not missed.
    dense = traverse(p, speed_m_s=1.0, dt_s=grid.resolution_m / 4)[1][:, :2]
    stairs = float(_rect_distance(dense, world.stairs).min())
    corner = float(np.hypot(dense[:, 0] - world.corner[0], dense[:, 1] - world.corner[1]).min())
    return Clearances(stairs, corner, path_length(p))


def _rect_distance(p: np.ndarray, rect: Rect) -> np.ndarray:
    x0, y0, x1, y1 = rect
    dx = np.maximum(np.maximum(x0 - p[:, 0], 0.0), p[:, 0] - x1)
    dy = np.maximum(np.maximum(y0 - p[:, 1], 0.0), p[:, 1] - y1)
    return np.hypot(dx, dy)


def near_spans(stamps_ns: np.ndarray, states: np.ndarray, world: HallwayWorld,
               near_m: float = 1.0) -> list[tuple[str, int, int]]:
    """The spans of a traversal a user would mark: close to the stairs or to the corner.

    Returns ``(what, start_ns, end_ns)`` for each maximal run of states within ``near_m`` of
    the stairs region (``'stairs'``) or of the corner point (``'corner'``).
    """
    p = np.asarray(states, dtype=np.float64)[:, :2]
    out: list[tuple[str, int, int]] = []
    for what, dist in (('stairs', _rect_distance(p, world.stairs)),
                       ('corner', np.hypot(p[:, 0] - world.corner[0],
                                           p[:, 1] - world.corner[1]))):
        near = dist <= near_m
        k = 0
        while k < len(near):
            if not near[k]:
                k += 1
                continue
            j = k
            while j + 1 < len(near) and near[j + 1]:
                j += 1
            out.append((what, int(stamps_ns[k]), int(stamps_ns[j])))
            k = j + 1
    return out


def plan_world(world: HallwayWorld, cfg: PlannerConfig, grid: GridMap | None = None,
               human_cost: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Plan from the world's start to its goal.

    Returns ``(cells, points)``: the A* grid path (N, 2) of ``(iy, ix)`` and the smoothed path
    (M, 2) in metres (:func:`smooth`), the one a robot follows.
    """
    grid = grid if grid is not None else rasterize(world, cfg.resolution_m)
    cost = cost_grid(grid, cfg, human_cost)
    cells = plan(cost, grid.cell(*world.start), grid.cell(*world.goal), cfg.resolution_m)
    return cells, smooth(grid.world(cells), cost, cfg.resolution_m)
