"""Fig 5.5: personalized path planning -- negative feedback near the stairs and the corner.

``idrrl-experiment fig5.5`` (seconds):

1. plan from the start to the goal in the default :class:`~idrrl_learner.planning.HallwayWorld`
   (A* on the distance + obstacle cost map, then shortcut smoothing): the path passes close to
   the stairwell and tightly around the corner;
2. let a robot follow it (0.5 m/s, a state every 0.2 s) and record the traversal as an episode
   bag (``bags/hallway/00000``: ``/planner/pose``, geometry_msgs/PoseStamped, frame ``map``);
3. a scripted user scans the recording "to where the robot moved in front of the stairs and
   around the corner" and gives those spans negative feedback (-1; states within ``near_m`` of
   the stairs or the corner), saved as ``bags/hallway/annotations.json`` through the
   annotation contract;
4. the planner's feedback source reads the annotations and the bag back
   (:class:`~idrrl_learner.feedback_bags.BagEpisodeSource`), builds H over (x, y)
   (:class:`~idrrl_learner.feedback.HumanFeedback`) and plans again with ``-H`` added to the
   cost;
5. measure both paths: smallest distance to the stairs region and to the corner, length.

Outputs in ``--out`` (default ``results/fig5.5``): ``summary.json``, ``table.md``,
``plot.png`` (the map, both paths, the annotated states and the feedback cost).
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_bags.run_index import open_run
from idrrl_interfaces.annotations import (
    Annotation,
    AnnotationSet,
    annotations_path,
    load_annotations,
    save_annotations,
)
from idrrl_learner.atomic import atomic_open
from idrrl_learner.config import to_flat_dict
from idrrl_learner.feedback import FeedbackConfig, HumanFeedback
from idrrl_learner.feedback_bags import BagEpisodeSource, MazeDecoder, write_pose_episode
from idrrl_learner.planning import (
    HallwayWorld,
    PlannerConfig,
    clearances,
    cost_grid,
    hallway_spec,
    human_cost,
    near_spans,
    path_cost,
    plan_world,
    rasterize,
    traverse,
)

POSE_TOPIC = '/planner/pose'
FRAME = 'map'
RUN_ID = 'hallway'
# H over the position, with tiles of 16 m / 12 = 1.33 m and 12 m / 12 = 1 m: feedback reaches
# about a metre around the annotated states.
PLANNING_FEEDBACK = FeedbackConfig(width=1 / 12, n_tilings=16, variables='0,1')


def run_fig55(out: Path, *, world: HallwayWorld | None = None,
              planner: PlannerConfig | None = None,
              feedback: FeedbackConfig = PLANNING_FEEDBACK, near_m: float = 1.0,
              speed_m_s: float = 0.5, dt_s: float = 0.2, plot: bool = True) -> dict[str, Any]:
    """Run steps 1-5 of the module docstring; returns (and writes) the summary."""
    world = world or HallwayWorld()
    cfg = planner or PlannerConfig()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    grid = rasterize(world, cfg.resolution_m)
    cells0, path0 = plan_world(world, cfg, grid)
    stamps, states = traverse(path0, speed_m_s, dt_s, start_ns=1_000_000_000)
    bags_root = out / 'bags'
    run_dir = bags_root / RUN_ID
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run = open_run(bags_root, RUN_ID)
    write_pose_episode(run, 0, stamps_ns=stamps, states=states, pose_topic=POSE_TOPIC,
                       frame_id=FRAME)
    spans = near_spans(stamps, states, world, near_m)
    anns = tuple(Annotation(f'{what}-{i}', RUN_ID, 0, a, b, -1.0, time.time_ns(),
                            time.time_ns()) for i, (what, a, b) in enumerate(spans))
    save_annotations(annotations_path(run_dir), AnnotationSet(RUN_ID, 1, anns))
    # The planner side: only the files.
    aset = load_annotations(annotations_path(run_dir))
    source = BagEpisodeSource(bags_root, MazeDecoder(pose_topic=POSE_TOPIC))
    fb = HumanFeedback(hallway_spec(world), feedback, source)
    report = fb.apply(aset)
    hcost = human_cost(fb, grid)
    cells1, path1 = plan_world(world, cfg, grid, hcost)
    before = clearances(path0, world, grid)
    after = clearances(path1, world, grid)
    cost0, cost1 = cost_grid(grid, cfg), cost_grid(grid, cfg, hcost)
    summary = {
        'experiment': 'fig5.5', 'figure': 'Fig 5.5',
        'title': 'Personalized path planning: negative feedback near the stairs and the corner',
        'world': asdict(world), 'planner': asdict(cfg), 'feedback_config': to_flat_dict(feedback),
        'tile_width_m': fb.tile_width.tolist(), 'near_m': near_m,
        'traversal': {'states': int(len(states)), 'speed_m_s': speed_m_s, 'dt_s': dt_s,
                      'duration_s': float((stamps[-1] - stamps[0]) * 1e-9)},
        'annotations': [{'id': a.id, 'start_ns': a.start_ns, 'end_ns': a.end_ns,
                         'reward': a.reward, 'duration_s': a.duration_ns * 1e-9}
                        for a in aset.annotations],
        'feedback_samples': report.samples, 'rejected': dict(report.rejected),
        'before': before._asdict(), 'after': after._asdict(),
        'path_cost_before': {'without_feedback_cost': path_cost(cost0, cells0, cfg.resolution_m),
                             'with_feedback_cost': path_cost(cost1, cells0, cfg.resolution_m)},
        'path_cost_after': {'without_feedback_cost': path_cost(cost0, cells1, cfg.resolution_m),
                            'with_feedback_cost': path_cost(cost1, cells1, cfg.resolution_m)},
        'valid_after': path_is_valid(cells1, cost1, grid.cell(*world.start),
                                     grid.cell(*world.goal)),
        'seconds': time.perf_counter() - t0,
        'thesis': 'with negative feedback near the stairs and the corner the planned path '
                  'moves away from the stairs and further away from the corner',
    }
    with atomic_open(out / 'summary.json', 'wb', overwrite=True) as fh:
        fh.write(json.dumps(summary, indent=2).encode())
    with atomic_open(out / 'table.md', 'wb', overwrite=True) as fh:
        fh.write(fig55_markdown(summary).encode())
    if plot:
        plot_fig55(out / 'plot.png', world, grid, path0, path1, stamps, states, spans, hcost,
                   summary)
    return summary


def path_is_valid(cells: np.ndarray, cost: np.ndarray, start: tuple[int, int],
                  goal: tuple[int, int]) -> bool:
    """Starts and ends right, every cell traversable, every move to a 16-neighbour."""
    c = np.asarray(cells)
    steps = np.abs(np.diff(c, axis=0))
    return bool(tuple(c[0]) == start and tuple(c[-1]) == goal
                and np.all(np.isfinite(cost[c[:, 0], c[:, 1]]))
                and np.all((steps.max(axis=1) <= 2) & (steps.sum(axis=1) >= 1)
                           & (steps.sum(axis=1) <= 3)))


def fig55_markdown(summary: dict[str, Any]) -> str:
    b, a = summary['before'], summary['after']
    lines = ['| path | smallest distance to the stairs | smallest distance to the corner | '
             'length |', '|---|---|---|---|',
             f'| planned (no feedback) | {b["stairs_m"]:.2f} m | {b["corner_m"]:.2f} m | '
             f'{b["length_m"]:.2f} m |',
             f'| re-planned with the feedback | {a["stairs_m"]:.2f} m | {a["corner_m"]:.2f} m | '
             f'{a["length_m"]:.2f} m |', '',
             f'{len(summary["annotations"])} annotations (-1 each: '
             + ', '.join(f'{x["id"]} {x["duration_s"]:.1f} s' for x in summary['annotations'])
             + f') on a {summary["traversal"]["duration_s"]:.0f} s traversal; '
             f'{summary["feedback_samples"]} states; H tiles '
             + ' x '.join(f'{w:.2f}' for w in summary['tile_width_m']) + ' m.']
    return '\n'.join(lines) + '\n'


def plot_fig55(path: Path, world: HallwayWorld, grid: Any, path0: np.ndarray,
               path1: np.ndarray, stamps: np.ndarray, states: np.ndarray,
               spans: list[tuple[str, int, int]], hcost: np.ndarray,
               summary: dict[str, Any]) -> Path:
    from matplotlib.patches import Rectangle

    from idrrl_learner.experiments.plotting import pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(7.5, 6.0), dpi=110)
    ext = (0, world.width_m, 0, world.height_m)
    ax.imshow(~grid.free, origin='lower', extent=ext, cmap='Greys', vmin=0, vmax=1.4)
    masked = np.ma.masked_where(~grid.free | (hcost <= 1e-9), hcost)
    im = ax.imshow(masked, origin='lower', extent=ext, cmap='Reds', vmin=0, vmax=1, alpha=0.6)
    fig.colorbar(im, ax=ax, fraction=0.035, pad=0.02, label='feedback cost -H (per unit)')
    x0, y0, x1, y1 = world.stairs
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, hatch='///',
                           edgecolor='tab:orange', lw=1.2, label='stairs (not in the cost map)'))
    ax.plot(*world.corner, 'kx', ms=8)
    b, a = summary['before'], summary['after']
    ax.plot(path0[:, 0], path0[:, 1], '-', color='0.15', lw=2.2,
            label=f'planned: stairs {b["stairs_m"]:.2f} m, corner {b["corner_m"]:.2f} m')
    ax.plot(path1[:, 0], path1[:, 1], '-', color='tab:cyan', lw=2.2,
            label=f'with feedback: stairs {a["stairs_m"]:.2f} m, corner {a["corner_m"]:.2f} m')
    marked = np.zeros(len(states), dtype=bool)
    for _, a0, a1 in spans:
        marked |= (stamps >= a0) & (stamps <= a1)
    ax.plot(states[marked, 0], states[marked, 1], 'o', ms=3.5, mfc='none', color='tab:red',
            label='annotated states (-1)')
    ax.plot(*world.start, 'o', color='tab:blue', ms=8)
    ax.plot(*world.goal, '*', color='tab:red', ms=12)
    ax.set_xlim(0, world.width_m)
    ax.set_ylim(0, world.height_m)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.legend(fontsize=7, loc='upper left')
    ax.set_title('Fig 5.5: negative feedback on the recorded traversal near the stairs and '
                 'the corner;\nthe planner adds it to its cost', fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)
