"""Fig 5.4's outputs: summary.json, curves.csv, runs.npz, table.md and the plots (learning
curves, the maze with the paths, the feedback field).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_learner.atomic import atomic_open
from idrrl_learner.domains.maze import (
    DEFAULT_LAYOUT,
    MazeLayout,
)
from idrrl_learner.domains.maze_code import (
    CODE_LAYOUT,
    CodeMazeLayout,
)
from idrrl_learner.experiments import stats
from idrrl_learner.experiments.maze_conditions import (
    SHAPING,
    ConditionResult,
    layout_box,
)


def _write_json(path: Path, data: dict[str, Any]) -> None:
    def clean(o: Any) -> Any:
        if isinstance(o, dict):
            return {str(k): clean(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [clean(v) for v in o]
        if isinstance(o, float | np.floating):
            return float(o) if math.isfinite(o) else None
        if isinstance(o, np.integer):
            return int(o)
        if isinstance(o, np.bool_):
            return bool(o)
        return o
    with atomic_open(path, 'wb', overwrite=True) as fh:
        fh.write(json.dumps(clean(data), indent=2, allow_nan=False).encode())


def _write_curves(path: Path, results: dict[str, ConditionResult], *,
                  progress: bool = False) -> None:
    """Per condition and episode; ``progress`` adds the mean best progress along the true path
    (the code reading; a condition label with a comma is quoted)."""
    lines = ['condition,episode,runs,return_mean,return_sem,goal_rate,length_mean,'
             'trap_fraction' + (',progress_m' if progress else '')]
    for lab, res in results.items():
        m, s = stats.mean_sem(res.log.returns)
        g = res.log.reached.mean(axis=0)
        ln = res.log.lengths.mean(axis=0)
        tf = res.trap.mean(axis=0) if res.trap is not None else np.full(len(m), np.nan)
        pg = res.progress.mean(axis=0) if res.progress is not None else np.full(len(m), np.nan)
        name = f'"{lab}"' if ',' in lab else lab
        for e in range(len(m)):
            lines.append(f'{name},{e + 1},{res.log.returns.shape[0]},{m[e]:.4f},{s[e]:.4f},'
                         f'{g[e]:.4f},{ln[e]:.2f},{tf[e]:.4f}'
                         + (f',{pg[e]:.3f}' if progress else ''))
    with atomic_open(path, 'wb', overwrite=True) as fh:
        fh.write(('\n'.join(lines) + '\n').encode())


def _save_runs(path: Path, results: dict[str, ConditionResult]) -> None:
    arrays: dict[str, np.ndarray] = {'labels': np.array(list(results))}
    for i, res in enumerate(results.values()):
        arrays[f'{i}.returns'] = res.log.returns
        arrays[f'{i}.reached'] = res.log.reached
        arrays[f'{i}.lengths'] = res.log.lengths
        if res.trap is not None:
            arrays[f'{i}.trap'] = res.trap
        if res.progress is not None:
            arrays[f'{i}.progress'] = res.progress
        if res.log.shaped_returns is not None:
            arrays[f'{i}.shaped_returns'] = res.log.shaped_returns
    with atomic_open(path, 'wb', overwrite=True) as fh:
        # allow_pickle spelled out (its default): no array name can then be taken for it.
        np.savez_compressed(fh, allow_pickle=True, **arrays)


def _code_markdown(summary: dict[str, Any]) -> str:
    """The code reading's tables: conditions, tests, goal rate per block, sessions, claims."""
    runs = summary['runs']
    lines = [f"The maze as the author's code poses it ('maze-code'), the code's learner "
             f"(Q(lambda), 32 tilings of 0.05 m x 0.05 m x 0.1 rad): {runs} runs x "
             f'{summary["episodes"]} episodes of at most {summary["max_episode_steps"]} steps, '
             f'seed {summary["seed"]}{" (quick mode)" if summary["quick"] else ""}; virtual-user '
             f'sessions after episodes '
             f'{", ".join(map(str, summary["virtual_user"]["sessions"]))}'
             + (f'; oracles: {summary["oracle_episodes"]} scripted true-path traversals, +1 on '
                f'all, given once, after episode {summary["virtual_user"]["sessions"][0]}'
                if summary['oracles'] else '') + '.', '',
             '| condition | mean return, last 10% | goal-reach rate, last 10% | runs that ever '
             'reached the goal | episodes at the goal (all runs) | time in the trap, first / '
             'last 10% | progress along the true path, last 10% (best) | p, return vs no '
             'feedback | p, trap time vs no feedback |',
             '|---|---|---|---|---|---|---|---|---|']
    comp = summary['comparisons']
    for lab, c in summary['conditions'].items():
        t = comp.get(lab)
        p_ret = '' if t is None else f'{t["final_return_p"]:.2g} ({t["final_return_diff"]:+.0f})'
        p_trap = '' if t is None else f'{t["trap_final_p"]:.2g} ({t["trap_final_diff"]:+.2f})'
        lines.append(f'| {lab} | {c["final_return_mean"]:.0f} ± {c["final_return_sem"]:.0f} | '
                     f'{c["goal_rate_final"]:.2f} | {c["runs_reaching_goal"]} of {runs} | '
                     f'{c["goal_episodes"]} | {c["trap_fraction_first"]:.2f} / '
                     f'{c["trap_fraction_final"]:.2f} | {c["progress_m_final"]:.1f} m '
                     f'({c["progress_m_max"]:.1f} m) | {p_ret} | {p_trap} |')
    first = next(iter(summary['conditions'].values()))
    heads = [f'{a}-{b}' if a != b else f'{a}' for a, b in first['block_episodes']]
    lines += ['', 'Goal-reach rate per block of episodes:', '',
              '| condition | ' + ' | '.join(heads) + ' |', '|---' * (len(heads) + 1) + '|']
    for lab, c in summary['conditions'].items():
        lines.append(f'| {lab} | ' + ' | '.join(f'{g:.2f}' for g in c['goal_rate_by_block'])
                     + ' |')
    rows = [(lab, k, s) for lab, c in summary['conditions'].items()
            for k, s in c['sessions'].items()]
    if rows:
        lines += ['', '| condition | session (after episode) | annotations (mean / max) | '
                  'coarse - | coarse + | fine - | fine + | modelled time, s (mean / max) | '
                  'direct Q updates (mean) |', '|---|---|---|---|---|---|---|---|---|']
        for lab, k, s in rows:
            upd = f'{summary["conditions"][lab]["direct_updates_by_session"].get(k, 0.0):.0f}'
            lines.append(f'| {lab} | {k} | {s["annotations_mean"]:.1f} / '
                         f'{s["annotations_max"]} | {s["coarse_negative_mean"]:.1f} | '
                         f'{s["coarse_positive_mean"]:.1f} | {s["fine_negative_mean"]:.1f} | '
                         f'{s["fine_positive_mean"]:.1f} | {s["seconds_mean"]:.0f} / '
                         f'{s["seconds_max"]:.0f} | {upd} |')
    lines += ['', '| claim | measured | holds here |', '|---|---|---|']
    for c in summary['claims']:
        p = f' (p = {c["p"]:.2g})' if 'p' in c else ''
        lines.append(f'| {c["text"]} | {c["measured"]:.3g}{p} | '
                     f'{"yes" if c["holds"] else "**no**"} |')
    return '\n'.join(lines) + '\n'


def fig54_markdown(summary: dict[str, Any]) -> str:
    """The per-condition table and the claims."""
    if summary.get('reading') == 'code':
        return _code_markdown(summary)
    lines = [f'{summary["runs"]} runs x {summary["episodes"]} episodes of at most '
             f'{summary["max_episode_steps"]} steps, seed {summary["seed"]}'
             f'{" (quick mode)" if summary["quick"] else ""}; sessions after episodes '
             f'{", ".join(map(str, summary["virtual_user"]["sessions"]))}.', '',
             '| condition | mean return, last 10% | goal-reach rate, last 10% | goal rate, last '
             'episode | runs that ever reached the goal | episodes at the goal (all runs) | '
             'time in the trap, first / last 10% | progress along the true path, last 10% '
             '(best) |',
             '|---|---|---|---|---|---|---|---|']
    for lab, c in summary['conditions'].items():
        lines.append(f'| {lab} | {c["final_return_mean"]:.1f} ± {c["final_return_sem"]:.1f} | '
                     f'{c["goal_rate_final"]:.2f} | {c["goal_rate_last_episode"]:.2f} | '
                     f'{c["runs_reaching_goal"]} of {summary["runs"]} | {c["goal_episodes"]} | '
                     f'{c["trap_fraction_first"]:.2f} / {c["trap_fraction_final"]:.2f} | '
                     f'{c["progress_m_final"]:.1f} m ({c["progress_m_max"]:.1f} m) |')
    sess = summary['conditions'].get(SHAPING, {}).get('sessions', {})
    if sess:
        lines += ['', '| session (after episode) | annotations (mean / max) | coarse - | '
                  'coarse + | fine - | fine + | modelled time, s (mean / max) |',
                  '|---|---|---|---|---|---|---|']
        for k, s in sess.items():
            lines.append(f'| {k} | {s["annotations_mean"]:.1f} / {s["annotations_max"]} | '
                         f'{s["coarse_negative_mean"]:.1f} | {s["coarse_positive_mean"]:.1f} | '
                         f'{s["fine_negative_mean"]:.1f} | {s["fine_positive_mean"]:.1f} | '
                         f'{s["seconds_mean"]:.0f} / {s["seconds_max"]:.0f} |')
    lines += ['', '| thesis claim | measured | holds here |', '|---|---|---|']
    for c in summary['claims']:
        lines.append(f'| {c["text"]} | {c["measured"]:.3g}'
                     f'{"" if "p" not in c else f" (p = {c[chr(112)]:.2g})"} | '
                     f'{"yes" if c["holds"] else "**no**"} |')
    return '\n'.join(lines) + '\n'


def plot_fig54(summary: dict[str, Any], results: dict[str, ConditionResult], path: Path
               ) -> Path:
    """Return (mean ± SEM) and goal-reach rate per episode, one curve per condition."""
    from idrrl_learner.experiments.plotting import mean_band, pyplot, save_figure

    plt = pyplot()
    code = summary.get('reading') == 'code'
    if code:
        fig, axes = plt.subplots(1, 4, figsize=(21, 4.8), dpi=110)
        ax1, ax2, ax3, ax4 = axes
    else:
        fig, axes = plt.subplots(1, 3, figsize=(16, 4.5), dpi=110)
        ax1, ax2, ax3 = axes
    episodes = summary['episodes']
    window = max(1, episodes // 40)
    x = np.arange(1, episodes + 1)
    for lab, res in results.items():
        line = mean_band(ax1, res.log.returns, window, f'{lab} (n={res.log.returns.shape[0]})')
        rate = stats.smooth(res.log.reached.mean(axis=0), window)
        ax2.plot(x, rate, color=line.get_color(), lw=1.6, label=lab)
        if res.trap is not None:
            ax3.plot(x, stats.smooth(res.trap.mean(axis=0), window), color=line.get_color(),
                     lw=1.6, label=lab)
        if code and res.progress is not None:
            ax4.plot(x, stats.smooth(res.progress.mean(axis=0), window),
                     color=line.get_color(), lw=1.6, label=lab)
    if code:
        length = summary['layout']['true_path_length_m']
        ax4.axhline(length, color='0.3', ls='--', lw=0.9)
        ax4.set_ylabel(f'best progress along the true path (of {length:.1f} m), m',
                       fontsize=9)
        ax4.legend(fontsize=7, loc='upper left')
    for ax in axes:
        for s in summary['virtual_user']['sessions']:
            ax.axvline(s, color='0.5', ls=':', lw=0.9)
        ax.set_xlabel('episode')
        ax.grid(alpha=0.3)
    ax1.set_ylabel(f'return (mean ± SEM, {window}-episode moving average)')
    ax2.set_ylabel(f'goal-reach rate ({window}-episode moving average)')
    ax2.set_ylim(-0.03, 1.03)
    if code:
        ax3.set_ylabel(f'time in the trap, inner U (fraction of states, {window}-episode '
                       'mean)', fontsize=9)
    else:
        ax3.set_ylabel(f'time in the trap (fraction of states, {window}-episode mean)')
    ax3.set_ylim(-0.03, 1.03)
    ax1.legend(fontsize=8, loc='upper left')
    ax2.legend(fontsize=8, loc='upper left')
    ax3.legend(fontsize=8, loc='lower left')
    which = " (the author's code's maze and learner)" if code else ''
    fig.suptitle(f'Fig 5.4{which}: deceptive maze, feedback after episodes '
                 f'{", ".join(map(str, summary["virtual_user"]["sessions"]))} (dotted)'
                 + (' [quick]' if summary['quick'] else ''), fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def draw_layout(ax: Any, layout: MazeLayout = DEFAULT_LAYOUT, *, signs: bool = True) -> None:
    """The arena, walls, S, G and the true path on a matplotlib axis."""
    ax.plot([0, layout.width_m, layout.width_m, 0, 0], [0, 0, layout.height_m,
                                                         layout.height_m, 0], 'k-', lw=2)
    for (x0, y0), (x1, y1) in layout.walls:
        ax.plot([x0, x1], [y0, y1], 'k-', lw=3)
    ax.plot(*layout.start, 'o', color='tab:blue', ms=10)
    ax.annotate('S', layout.start, xytext=(-14, -14), textcoords='offset points', fontsize=12)
    ax.add_patch(_circle(layout.goal, layout.goal_radius_m))
    ax.annotate('G', layout.goal, xytext=(8, -14), textcoords='offset points', fontsize=12)
    path = true_path(layout)
    ax.plot(path[:, 0], path[:, 1], '--', color='tab:green', lw=1.5, label='true path')
    if signs:
        # The lure: contours of the straight-line distance to the goal, which the reward
        # rewards decreasing, and the wrong side of the wall, where that leads into the wall.
        xs = np.linspace(0, layout.width_m, 201)
        ys = np.linspace(0, layout.height_m, 201)
        gx, gy = np.meshgrid(xs, ys)
        d = layout.distance_to_goal(np.stack([gx, gy], axis=-1))
        cs = ax.contour(gx, gy, d, levels=np.arange(1, 12, 1.0), colors='0.7',
                        linewidths=0.6)
        ax.clabel(cs, fontsize=6, fmt='%.0f m')
        ax.annotate('trap', (4.6, 2.0), xytext=(3.4, 0.6), fontsize=9, color='tab:red',
                    arrowprops={'arrowstyle': '->', 'color': 'tab:red'})
    ax.set_xlim(-0.2, layout.width_m + 0.2)
    ax.set_ylim(-0.2, layout.height_m + 0.2)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')


def draw_code_layout(ax: Any, layout: CodeMazeLayout = CODE_LAYOUT) -> None:
    """The code's maze on a matplotlib axis: walls, goal box, trap, true path, S, target."""
    from matplotlib.patches import Polygon, Rectangle

    for poly in layout.wall_polygons():
        ax.add_patch(Polygon(poly, closed=True, color='k'))
    x0, y0, x1, y1 = layout.goal_box
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color='tab:red', alpha=0.35))
    ax.annotate('G', (x0 + 0.2, y0 + 0.2), fontsize=12)
    x0, y0, x1, y1 = layout.trap
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls=':', ec='tab:red',
                           lw=1.0))
    ax.annotate('trap (inside the inner U)', (x0 + 0.2, y1 - 0.6), fontsize=8,
                color='tab:red')
    path = np.asarray(layout.true_path)
    ax.plot(path[:, 0], path[:, 1], '--', color='tab:green', lw=1.5, label='true path')
    ax.plot(*layout.start, 'o', color='tab:blue', ms=9)
    ax.annotate('S', layout.start, xytext=(-14, -14), textcoords='offset points', fontsize=12)
    ax.plot(*layout.target, 'x', color='tab:red', ms=8)
    bx0, by0, bx1, by1 = layout_box(layout)
    ax.set_xlim(bx0 - 0.2, bx1 + 0.2)
    ax.set_ylim(by0 - 0.2, by1 + 0.2)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')


def _circle(center: tuple[float, float], r: float) -> Any:
    from matplotlib.patches import Circle
    return Circle(center, r, color='tab:red', alpha=0.6)


def true_path(layout: MazeLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """The shortest path from S to G around the walls (the thesis's white line)."""
    return layout.shortest_path()


def plot_layout(path: Path, layout: MazeLayout | CodeMazeLayout = DEFAULT_LAYOUT) -> Path:
    """``maze-layout.png``: the deceptive maze of Fig 5.3 (or the code's, for its layout)."""
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(5.5, 5.5), dpi=110)
    if isinstance(layout, CodeMazeLayout):
        draw_code_layout(ax, layout)
        d = float(layout.distance_to_target(np.array(layout.start)))
        ax.set_title(f"The author's code's maze: S-target {d:.1f} m straight, "
                     f'{layout.true_path_length_m:.1f} m along the true path', fontsize=9)
        ax.legend(fontsize=8, loc='upper right')
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        return save_figure(fig, path)
    draw_layout(ax, layout)
    d = math.dist(layout.start, layout.goal)
    g = float(layout.geodesic_distance(np.array([layout.start]))[0])
    ax.set_title(f'Deceptive maze: S-G {d:.1f} m straight, {g:.1f} m around the wall;\n'
                 'grey: distance to the goal (the reward rewards reducing it)', fontsize=9)
    ax.legend(fontsize=8, loc='upper right')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path)


def plot_paths(results: dict[str, ConditionResult], layout: MazeLayout | CodeMazeLayout,
               path: Path, *, quick: bool = False) -> Path:
    """The last episode of the first runs of each condition, over run 0's H."""
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    labs = list(results)
    fig, axes = pyplot().subplots(1, len(labs), figsize=(5.2 * len(labs), 5.2), dpi=110)
    x0, y0, x1, y1 = layout_box(layout)
    for ax, lab in zip(np.atleast_1d(axes), labs, strict=True):
        res = results[lab]
        if res.h_grid is not None:
            lim = max(1e-9, float(np.abs(res.h_grid).max()))
            im = ax.imshow(res.h_grid, origin='lower', extent=(x0, x1, y0, y1),
                           cmap='RdBu', vmin=-lim, vmax=lim, alpha=0.7)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04,
                         label='H of run 0, mean over headings')
        if isinstance(layout, CodeMazeLayout):
            draw_code_layout(ax, layout)
        else:
            draw_layout(ax, layout, signs=False)
        for b, pts in sorted(res.last_paths.items()):
            ax.plot(pts[:, 0], pts[:, 1], lw=0.9, alpha=0.8, label=f'run {b}')
        ax.set_title(f'{lab}: last episode' + (' [quick]' if quick else ''), fontsize=9)
        ax.legend(fontsize=7, loc='upper right')
    fig.tight_layout()
    return save_figure(fig, path)
