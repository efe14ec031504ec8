"""Personalized path planning: the planner, smoothing, and Fig 5.5's clearances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from idrrl_interfaces.annotations import annotations_path, load_annotations
from idrrl_learner.experiments.personalized import path_is_valid, run_fig55
from idrrl_learner.planning import (
    GridMap,
    HallwayWorld,
    PlannerConfig,
    PlanningError,
    clearances,
    cost_grid,
    near_spans,
    path_cost,
    plan,
    plan_world,
    rasterize,
    segment_cost,
    smooth,
    traverse,
)

WORLD = HallwayWorld()
CFG = PlannerConfig()


@pytest.fixture(scope='module')
def grid() -> GridMap:
    return rasterize(WORLD, CFG.resolution_m)


@pytest.fixture(scope='module')
def fig55(tmp_path_factory):
    return run_fig55(tmp_path_factory.mktemp('fig55'), plot=False)


def open_grid(n: int = 40) -> np.ndarray:
    return np.ones((n, n))


def test_astar_is_near_euclidean_on_an_open_grid() -> None:
    cost = open_grid()
    cells = plan(cost, (2, 3), (30, 37), 0.1)
    length = path_cost(cost, cells, 0.1)
    straight = math.hypot(28, 34) * 0.1
    assert straight <= length <= straight * 1.03  # 16-connected: within 2.7%
    assert tuple(cells[0]) == (2, 3) and tuple(cells[-1]) == (30, 37)


def test_astar_finds_the_cheaper_of_two_routes() -> None:
    cost = open_grid(30)
    cost[5:30, 15] = np.inf          # a wall with a gap at the top (rows 0..4)
    cost[0:5, 10:20] = 20.0          # ... which is expensive to cross
    cheap = plan(cost, (25, 5), (25, 25), 0.1)
    assert np.all(np.isfinite(cost[cheap[:, 0], cheap[:, 1]]))
    cost2 = cost.copy()
    cost2[0:5, 10:20] = 1.0
    assert path_cost(cost2, plan(cost2, (25, 5), (25, 25), 0.1), 0.1) < path_cost(
        cost, cheap, 0.1)
    cost[0:5, 15] = np.inf
    with pytest.raises(PlanningError, match='no path'):
        plan(cost, (25, 5), (25, 25), 0.1)
    with pytest.raises(PlanningError, match='not traversable'):
        plan(cost, (10, 15), (25, 25), 0.1)


def test_no_corner_cutting_through_lethal_cells() -> None:
    cost = open_grid(5)
    cost[1, 2] = cost[2, 1] = np.inf
    cells = plan(cost, (1, 1), (2, 2), 0.1)
    # The diagonal (1,1)->(2,2) would squeeze between two lethal cells: not allowed.
    assert len(cells) > 2


def test_smoothing_never_costs_more_and_stays_traversable(grid) -> None:
    cost = cost_grid(grid, CFG)
    cells, pts = plan_world(WORLD, CFG, grid)
    raw = grid.world(cells)
    smoothed = smooth(raw, cost, CFG.resolution_m)
    c_raw = sum(segment_cost(cost, a, b, 0.1) for a, b in zip(raw[:-1], raw[1:], strict=True))
    c_smooth = sum(segment_cost(cost, a, b, 0.1)
                   for a, b in zip(smoothed[:-1], smoothed[1:], strict=True))
    assert c_smooth <= c_raw + 1e-9 and len(smoothed) < len(raw) / 5
    np.testing.assert_array_equal(pts, smoothed)
    assert math.isfinite(c_smooth)


def test_the_plain_plan_passes_the_stairs_and_cuts_the_corner(grid) -> None:
    _, pts = plan_world(WORLD, CFG, grid)
    c = clearances(pts, WORLD, grid)
    assert c.stairs_m < 1.0          # close to the stairwell (which the cost map cannot see)
    assert c.corner_m < 0.6          # tight around the corner (robot radius 0.3 m)
    # Free but never entered: the stairs are no shortcut.
    assert not np.any((pts[:, 1] > 4.0) & (pts[:, 0] < 11.5))


def test_near_spans_mark_the_stairs_and_the_corner(grid) -> None:
    _, pts = plan_world(WORLD, CFG, grid)
    stamps, states = traverse(pts, 0.5, 0.2)
    assert np.all(np.diff(stamps) == 200_000_000)
    steps = np.hypot(*np.diff(states[:, :2], axis=0).T)
    # Samples every 0.1 m along the path (chords cut its few bends by millimetres).
    assert np.all(steps <= 0.1 + 1e-9) and abs(steps.sum() - c_len(pts)) < 0.02
    spans = near_spans(stamps, states, WORLD, 1.0)
    assert {w for w, _, _ in spans} == {'stairs', 'corner'}
    for what, a, b in spans:
        sel = (stamps >= a) & (stamps <= b)
        p = states[sel, :2]
        if what == 'corner':
            assert np.all(np.hypot(p[:, 0] - 12.0, p[:, 1] - 4.0) <= 1.0)
        else:
            assert np.all((p[:, 0] >= 7.0) & (p[:, 0] <= 11.0))


def c_len(pts: np.ndarray) -> float:
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


def test_fig55_feedback_moves_the_path_away_from_both(fig55) -> None:
    before, after = fig55['before'], fig55['after']
    assert fig55['rejected'] == {} and fig55['feedback_samples'] > 20
    assert [a['id'].split('-')[0] for a in fig55['annotations']] == ['stairs', 'corner']
    # Measured here: stairs 0.75 -> 1.92 m, corner 0.51 -> 1.74 m; a broken H or cost would
    # leave the path where it was.
    assert after['stairs_m'] >= before['stairs_m'] + 0.7
    assert after['corner_m'] >= before['corner_m'] + 0.7
    assert fig55['valid_after']
    # Longer, but not absurdly: it still goes down the hallway and round the corner.
    assert before['length_m'] < after['length_m'] < 1.25 * before['length_m']
    # The new path is cheaper under the feedback cost than the old one, as it must be.
    assert (fig55['path_cost_after']['with_feedback_cost']
            < fig55['path_cost_before']['with_feedback_cost'])


def test_fig55_goes_through_the_annotation_files(tmp_path) -> None:
    s = run_fig55(tmp_path, plot=False)
    aset = load_annotations(annotations_path(tmp_path / 'bags' / 'hallway'))
    assert len(aset.annotations) == len(s['annotations']) and aset.revision == 1
    assert all(a.reward == -1.0 for a in aset.annotations)
    assert (tmp_path / 'bags' / 'hallway' / '00000' / 'metadata.yaml').is_file()


def test_path_validity_check() -> None:
    cost = open_grid(20)
    cells = plan(cost, (1, 1), (8, 8), 0.1)
    assert path_is_valid(cells, cost, (1, 1), (8, 8))
    broken = cells.copy()
    broken[len(broken) // 2] += 5  # a jump of 5 cells
    assert not path_is_valid(broken, cost, (1, 1), (8, 8))
    assert not path_is_valid(cells, cost, (1, 1), (8, 9))
    cost[tuple(cells[3])] = np.inf
    assert not path_is_valid(cells, cost, (1, 1), (8, 8))


def test_planner_config_validation() -> None:
    from idrrl_learner.errors import ConfigError

    with pytest.raises(ConfigError, match='resolution_m'):
        PlannerConfig(resolution_m=0.0)
    with pytest.raises(ConfigError, match='feedback_weight'):
        PlannerConfig(feedback_weight=-1.0)
