#!/usr/bin/env python3
r"""Personal preference on the arm, through the running graph (issue 6, section 3b).

A user prefers the ball kept out of one strip of the plate (ball y < REGION_Y m). Per seed:

1. ``idrrl-bringup`` runs ``base-<seed>`` without feedback: ``--episodes`` episodes, recorded.
2. The reel annotator, offscreen (MainWindow API), opens ``bags/base-<seed>`` and, on each of
   the first ``--annotate`` recorded episodes, gives HUMAN_REWARD to every stretch where the
   ball is in the strip; "Send to learner" publishes the snapshot (transient local).
3. ``idrrl-bringup`` runs ``fb-<seed>`` with the SAME seeds (simulator and learner), its learner
   taking feedback from ``base-<seed>``: it receives the snapshot at start and learns from
   r + w H(s').

Measured from the recorded bags of both runs, per episode: time in the strip (s; 0.01 s per
recorded state) and time on the plate (the episode's steps). Printed as a table (mean over
seeds, per block of episodes), with the strip's share of the time on the plate per seed over
the measured window (by default the second half of the episodes: the first episodes are
exploration), and drawn to ``--figure``; ``--json`` keeps the numbers. ``--algo`` chooses the
learner (IDRRL, the node's default, or Q-learning; :data:`LEARNERS`).

Run inside the workspace environment, e.g.::

    QT_QPA_PLATFORM=offscreen ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=75 \\
        scripts/ws-env.sh python scripts/studies/arm-region-feedback.py --out /tmp/region \\
        --seeds 0 1 2 --episodes 300 --annotate 20
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

BALL_Y = 9
REGION_Y = -0.05
HUMAN_REWARD = -1.0
STEP_S = 0.01
FEEDBACK = {'feedback.variables': str(BALL_Y), 'feedback.width': 0.1,
            'feedback.shaping_weight': 5.0}
# The learners compared. IDRRL (the learner node's default algorithm) with at least 50
# episodes per dimension and no R_max (docs/reproduction.md, Fig 4.11: the thesis's rule moves
# up after every episode on the arm, and R_max hurts); its demonstrations are the states of its
# first 20 episodes (a full-space Q-learner's). Q-learning with the same tiles.
LEARNERS = {
    'idrrl': {'algo': 'idrrl', 'demo_episodes': 20, 'idrrl.q.tiles.memory_size': 16384,
              'idrrl.r_max': 0.0, 'idrrl.min_episodes_per_dim': 50},
    'q': {'algo': 'q', 'q.tiles.memory_size': 16384},
}
ALGO_NAMES = {'idrrl': 'IDRRL', 'q': 'Q-learning'}


def _bringup() -> Path:
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix('idrrl_bringup')) / 'lib' / 'idrrl_bringup' / 'idrrl-bringup'


def _params(out: Path, name: str, seed: int, steps: int, learner: dict[str, Any]) -> Path:
    doc = {
        'arm_sim': {'ros__parameters': {
            'mode': 'lockstep', 'ball_start': 'random', 'seed': seed,
            'max_episode_steps': steps, 'shutdown_when_done': True,
            'lockstep_republish_s': 1.0}},
        'learner': {'ros__parameters': {
            'seed': seed, 'shutdown_when_done': True, **learner}},
        'recorder': {'ros__parameters': {'grace_s': 2.0}},
    }
    path = out / f'{name}.yaml'
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    return path


def run_graph(out: Path, name: str, seed: int, episodes: int, steps: int,
              learner: dict[str, Any]) -> None:
    """One idrrl-bringup run; its output goes to ``<out>/<name>.log``."""
    argv = [str(_bringup()), '--params', str(_params(out, name, seed, steps, learner)),
            '--run-id', name, '--runs-root', str(out / 'runs'), '--bags-root',
            str(out / 'bags'), '--episodes', str(episodes)]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    with (out / f'{name}.log').open('w', encoding='utf-8') as log:
        code = subprocess.call(argv, cwd=out, env=env, stdin=subprocess.DEVNULL, stdout=log,
                               stderr=subprocess.STDOUT)
    if code != 0:
        msg = f'idrrl-bringup {name} failed with exit status {code}: see {out / name}.log'
        raise SystemExit(msg)


def stretches(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each maximal run of True."""
    out, start = [], None
    for i, inside in enumerate(mask):
        if inside and start is None:
            start = i
        elif not inside and start is not None:
            out.append((start, i - 1))
            start = None
    if start is not None:
        out.append((start, len(mask) - 1))
    return out


def complete_episodes(bags: Path, run: str) -> list[int]:
    """Numbers of the complete recorded episodes of a run, in order."""
    from idrrl_bags.run_index import RunIndex

    return [r.number for r in RunIndex.load(bags / run).episodes if not r.partial]


def region_times(bags: Path, run: str, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: seconds with the ball in the strip, seconds recorded (on the plate)."""
    from idrrl_learner.feedback_bags import ArmDecoder, BagEpisodeSource

    source = BagEpisodeSource(bags, ArmDecoder(), cache_size=1)
    # Only complete episodes count, in order (a partial one, e.g. commands after the last
    # episode's end, holds no episode of the simulator).
    numbers = complete_episodes(bags, run)
    if len(numbers) < episodes:
        msg = f'run {run} has {len(numbers)} complete episodes, expected {episodes}'
        raise SystemExit(msg)
    from idrrl_learner.feedback import FeedbackSourceError

    inside, total = np.full(episodes, np.nan), np.full(episodes, np.nan)
    for k, number in enumerate(numbers[:episodes]):
        try:
            states = source(run, number).states
        except FeedbackSourceError as err:  # a bag the recorder left without states: NaN
            print(f'  {run} episode {number} not counted: {err}', flush=True)
            continue
        inside[k] = STEP_S * float(np.sum(states[:, BALL_Y] < REGION_Y))
        total[k] = STEP_S * (states.shape[0] - 1)
    return inside, total


def annotate_and_send(qt_app: Any, bags: Path, run: str, annotate: int, *,
                      mirror: bool = False) -> Any:
    """The user, in the reel: negative feedback on the strip; returns the window (keep it)."""
    from PySide6.QtCore import QEventLoop, QTimer

    from idrrl_learner.feedback_bags import ArmDecoder, BagEpisodeSource
    from reel_annotator.main_window import MainWindow

    window = MainWindow(autosave_debounce_s=3600.0)
    loop = QEventLoop()
    result: list[Any] = []
    window.loadFinished.connect(lambda ok, msg: (result.append((ok, msg)), loop.quit()))
    QTimer.singleShot(60_000, loop.quit)
    window.open_path(bags / run)
    loop.exec()
    if not result or not result[0][0]:
        msg = f'the reel could not open {bags / run}: {result}'
        raise SystemExit(msg)
    source = BagEpisodeSource(bags, ArmDecoder())
    for k in complete_episodes(bags, run)[:annotate]:
        states = source(run, k)
        y = states.states[:, BALL_Y]
        for i0, i1 in stretches(y > -REGION_Y if mirror else y < REGION_Y):
            window.store.add(k, int(states.stamps_ns[i0]), int(states.stamps_ns[i1]),
                             HUMAN_REWARD)
    if not window.send_to_learner():
        msg = f'Send to learner failed: {window.last_error}'
        raise SystemExit(msg)
    return window


def blocks(values: np.ndarray, size: int) -> list[float]:
    return [float(np.nanmean(values[..., i:i + size])) for i in range(0, values.shape[-1], size)]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=None,
                        help='new working directory (required unless --combine)')
    parser.add_argument('--combine', type=Path, nargs='+', default=None, metavar='JSON',
                        help='run nothing: merge the --json results of earlier runs (same '
                             'settings, other seeds) and report them')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    parser.add_argument('--episodes', type=int, default=300)
    parser.add_argument('--annotate', type=int, default=20,
                        help='recorded episodes of the baseline run the user reviews')
    parser.add_argument('--steps', type=int, default=300, help='max_episode_steps')
    parser.add_argument('--algo', choices=sorted(LEARNERS), default='idrrl',
                        help='the learner (see LEARNERS)')
    parser.add_argument('--measure-from', type=int, default=None,
                        help='first episode of the measured window (default: the second '
                             'half of the episodes)')
    parser.add_argument('--block', type=int, default=50, help='episodes per table column')
    parser.add_argument('--weight', type=float, default=FEEDBACK['feedback.shaping_weight'],
                        help='feedback.shaping_weight w of r + w H(s\')')
    parser.add_argument('--width', type=float, default=FEEDBACK['feedback.width'],
                        help='feedback.width: generalisation width of H (fraction of y range)')
    parser.add_argument('--mirror', action='store_true',
                        help='control: annotate the mirror strip y > +0.05 m instead (the '
                             'strip measured stays y < -0.05 m)')
    parser.add_argument('--figure', type=Path, default=None)
    parser.add_argument('--json', type=Path, default=None)
    args = parser.parse_args(argv)
    if args.out is None and args.combine is None:
        parser.error('--out DIR is required (or --combine JSON...)')
    return args


def run_all(args: argparse.Namespace) -> dict[str, Any]:
    """Both runs of every seed through the graph, with the user in between."""
    os.environ.setdefault('QT_QPA_PLATFORM', 'offscreen')
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication([])
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=False)
    bags = out / 'bags'
    feedback = {**FEEDBACK, 'feedback.shaping_weight': float(args.weight),
                'feedback.width': float(args.width)}
    res: dict[str, Any] = {'seeds': args.seeds, 'episodes': args.episodes,
                           'annotate': args.annotate, 'region': f'ball y < {REGION_Y} m',
                           'annotated': f'ball y > {-REGION_Y} m' if args.mirror else
                           f'ball y < {REGION_Y} m', 'algo': args.algo,
                           'learner': LEARNERS[args.algo],
                           'feedback': feedback, 'base': [], 'fb': [], 'annotations': []}
    for seed in args.seeds:
        base, fb = f'base-{seed}', f'fb-{seed}'
        run_graph(out, base, seed, args.episodes, args.steps,
                  {**LEARNERS[args.algo], 'feedback.enabled': False})
        window = annotate_and_send(app, bags, base, args.annotate, mirror=args.mirror)
        res['annotations'].append(len(window.store.snapshot()))
        try:
            run_graph(out, fb, seed, args.episodes, args.steps,
                      {**LEARNERS[args.algo], **feedback, 'feedback.runs': base,
                       'feedback.bags_root': str(bags)})
        finally:
            if window.sender is not None:  # its transient-local snapshot must not reach
                window.sender.close()      # the next seed's learner
            window.close()
            window.deleteLater()
            app.processEvents()
        for name, key in ((base, 'base'), (fb, 'fb')):
            inside, total = region_times(bags, name, args.episodes)
            res[key].append({'region_s': inside.tolist(), 'plate_s': total.tolist()})
        print(f'seed {seed}: {res["annotations"][-1]} annotations; region s base '
              f'{np.nanmean(res["base"][-1]["region_s"]):.3f} fb '
              f'{np.nanmean(res["fb"][-1]["region_s"]):.3f}; plate s base '
              f'{np.nanmean(res["base"][-1]["plate_s"]):.2f} fb '
              f'{np.nanmean(res["fb"][-1]["plate_s"]):.2f}', flush=True)
    return res


def combine(paths: list[Path]) -> dict[str, Any]:
    """Merge the results of runs with the same settings and other seeds."""
    parts = [json.loads(p.read_text(encoding='utf-8')) for p in paths]
    same = ('episodes', 'annotate', 'region', 'annotated', 'feedback', 'algo', 'learner')
    for p, part in zip(paths[1:], parts[1:], strict=True):
        diff = [k for k in same if part.get(k) != parts[0].get(k)]
        if diff:
            msg = f'{p} was run with other settings than {paths[0]}: {", ".join(diff)}'
            raise SystemExit(msg)
    res = {k: parts[0].get(k) for k in same}
    for key in ('seeds', 'base', 'fb', 'annotations'):
        res[key] = [x for part in parts for x in part[key]]
    if len(set(res['seeds'])) != len(res['seeds']):
        msg = f'the results share seeds: {sorted(res["seeds"])}'
        raise SystemExit(msg)
    return res


def report(res: dict[str, Any], args: argparse.Namespace) -> None:
    """Print the tables, draw the figure and complete ``res`` with the summary."""
    episodes, seeds = int(res['episodes']), res['seeds']
    arrays = {k: {m: np.array([r[m] for r in res[k]]) for m in ('region_s', 'plate_s')}
              for k in ('base', 'fb')}
    heads = [f'{i}-{min(i + args.block, episodes) - 1}' for i in range(0, episodes, args.block)]
    print(f'\n{len(seeds)} seeds; mean over seeds, per block of episodes ('
          + ', '.join(heads) + '), and all:')
    for metric in ('region_s', 'plate_s'):
        for key in ('base', 'fb'):
            vals = arrays[key][metric]
            cells = ' '.join(f'{v:7.3f}' for v in blocks(np.nanmean(vals, axis=0), args.block))
            print(f'  {metric:9s} {key:5s} {cells}   all {np.nanmean(vals):.3f}')
    first = episodes // 2 if args.measure_from is None else args.measure_from
    window = {key: {m: arrays[key][m][:, first:] for m in ('region_s', 'plate_s')}
              for key in ('base', 'fb')}
    # Per seed over the window: the strip's share of the time on the plate (summed times).
    share = {key: np.nansum(w['region_s'], axis=1) / np.nansum(w['plate_s'], axis=1)
             for key, w in window.items()}
    lower = int(np.sum(share['fb'] < share['base']))
    from scipy import stats

    paired = stats.wilcoxon(share['fb'], share['base']) if len(seeds) > 1 else None
    print(f'  episodes {first}-{episodes - 1}: share of the time on the plate in the strip, '
          f'mean over seeds: base {np.mean(share["base"]):.3f}, fb {np.mean(share["fb"]):.3f} '
          f'(fb lower in {lower} of {len(seeds)} seeds'
          + (f'; Wilcoxon signed-rank p = {paired.pvalue:.2g}' if paired else '') + ')')
    print(f'  time in the strip per episode: base {np.nanmean(window["base"]["region_s"]):.3f} '
          f's, fb {np.nanmean(window["fb"]["region_s"]):.3f} s; on the plate: base '
          f'{np.nanmean(window["base"]["plate_s"]):.2f} s, fb '
          f'{np.nanmean(window["fb"]["plate_s"]):.2f} s')
    res['window'] = {'first_episode': first,
                     'share': {key: v.tolist() for key, v in share.items()},
                     'fb_lower_seeds': lower,
                     'wilcoxon_p': None if paired is None else float(paired.pvalue),
                     **{f'{m}_{key}': float(np.nanmean(window[key][m]))
                        for key in ('base', 'fb') for m in ('region_s', 'plate_s')}}
    if args.figure:
        draw(arrays, res, args.figure)


def draw(arrays: dict[str, dict[str, np.ndarray]], res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    episodes, smooth = int(res['episodes']), 20
    ep = np.arange(episodes)
    kernel = np.ones(smooth) / smooth
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    share = {k: np.nansum(a['region_s'], axis=0) / np.nansum(a['plate_s'], axis=0)
             for k, a in arrays.items()}
    plate = {k: np.nanmean(a['plate_s'], axis=0) for k, a in arrays.items()}
    for ax, values, label in ((axes[0], share, 'share of plate time in the strip y < -0.05 m'),
                              (axes[1], plate, 'time on the plate (s)')):
        for key, color, name in (('base', 'tab:gray', 'no feedback'),
                                 ('fb', 'tab:blue', 'with feedback')):
            ax.plot(ep, values[key], color=color, alpha=0.25, linewidth=0.8)
            ax.plot(ep[smooth - 1:], np.convolve(values[key], kernel, mode='valid'),
                    color=color, label=f'{name} ({smooth}-episode mean)')
        ax.axvspan(-0.5, int(res['annotate']) - 0.5, color='tab:orange', alpha=0.12,
                   label='episodes annotated (of the run without feedback)')
        ax.set_xlabel('episode')
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8)
    algo = ALGO_NAMES.get(str(res.get('algo')), str(res.get('algo')))
    fig.suptitle(f'Arm, {algo} through the ROS graph, {len(res["seeds"])} seeds (same seeds '
                 'with and without feedback)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    res = combine(args.combine) if args.combine else run_all(args)
    report(res, args)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1), encoding='utf-8')
    return 0


if __name__ == '__main__':
    sys.exit(main())
