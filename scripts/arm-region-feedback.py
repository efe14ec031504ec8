#!/usr/bin/env python3
"""Personal preference on the arm, through the running graph (issue 6, section 3b).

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
seeds, per block of episodes) and drawn to ``--figure``; ``--json`` keeps the numbers.

Run inside the workspace environment, e.g.::

    QT_QPA_PLATFORM=offscreen ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=75 \\
        scripts/ws-env.sh python scripts/arm-region-feedback.py --out /tmp/region \\
        --seeds 0 1 2 --episodes 30 --annotate 10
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


def _bringup() -> Path:
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix('idrrl_learner')) / 'lib' / 'idrrl_learner' / 'idrrl-bringup'


def _params(out: Path, name: str, seed: int, steps: int, learner: dict[str, Any]) -> Path:
    doc = {
        'arm_sim': {'ros__parameters': {
            'mode': 'lockstep', 'ball_start': 'random', 'seed': seed,
            'max_episode_steps': steps, 'shutdown_when_done': True,
            'lockstep_republish_s': 1.0}},
        'learner': {'ros__parameters': {
            'algo': 'q', 'seed': seed, 'shutdown_when_done': True,
            'q.tiles.memory_size': 16384, **learner}},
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
    from arm_sim.recording import RunIndex

    return [r.number for r in RunIndex.load(bags / run).episodes if not r.partial]


def region_times(bags: Path, run: str, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: seconds with the ball in the strip, seconds recorded (on the plate)."""
    from idrrl_learner.feedback_bags import ArmDecoder, BagEpisodeSource

    source = BagEpisodeSource(bags, ArmDecoder(), cache_size=1)
    # The recorder may open a spurious partial episode (a start event without states) at
    # the start of a run: only complete episodes count, in order.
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, required=True, help='new working directory')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    parser.add_argument('--episodes', type=int, default=30)
    parser.add_argument('--annotate', type=int, default=10,
                        help='recorded episodes of the baseline run the user reviews')
    parser.add_argument('--steps', type=int, default=300, help='max_episode_steps')
    parser.add_argument('--block', type=int, default=10, help='episodes per table column')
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
                           f'ball y < {REGION_Y} m',
                           'feedback': feedback, 'base': [], 'fb': [], 'annotations': []}
    for seed in args.seeds:
        base, fb = f'base-{seed}', f'fb-{seed}'
        run_graph(out, base, seed, args.episodes, args.steps, {'feedback.enabled': False})
        window = annotate_and_send(app, bags, base, args.annotate, mirror=args.mirror)
        res['annotations'].append(len(window.store.snapshot()))
        try:
            run_graph(out, fb, seed, args.episodes, args.steps,
                      {**feedback, 'feedback.runs': base, 'feedback.bags_root': str(bags)})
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
    arrays = {k: {m: np.array([r[m] for r in res[k]]) for m in ('region_s', 'plate_s')}
              for k in ('base', 'fb')}
    heads = [f'{i}-{min(i + args.block, args.episodes) - 1}'
             for i in range(0, args.episodes, args.block)]
    print('\nmean over seeds, per block of episodes (' + ', '.join(heads) + '), and all:')
    for metric in ('region_s', 'plate_s'):
        for key in ('base', 'fb'):
            vals = arrays[key][metric]
            cells = ' '.join(f'{v:7.3f}' for v in blocks(np.nanmean(vals, axis=0), args.block))
            print(f'  {metric:9s} {key:5s} {cells}   all {np.nanmean(vals):.3f}')
    frac = arrays['fb']['region_s'] / np.maximum(arrays['fb']['plate_s'], STEP_S)
    frac0 = arrays['base']['region_s'] / np.maximum(arrays['base']['plate_s'], STEP_S)
    print(f'  fraction of plate time in the strip: base {np.nanmean(frac0):.3f}, '
          f'fb {np.nanmean(frac):.3f}')
    res['summary'] = {key: {m: float(np.nanmean(arrays[key][m])) for m in ('region_s', 'plate_s')}
                      for key in ('base', 'fb')}
    res['summary']['region_fraction'] = {'base': float(np.nanmean(frac0)),
                                        'fb': float(np.nanmean(frac))}
    if args.json:
        args.json.write_text(json.dumps(res, indent=1), encoding='utf-8')
    if args.figure:
        import matplotlib

        matplotlib.use('Agg')
        import matplotlib.pyplot as plt

        ep = np.arange(args.episodes)
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        for ax, metric, label in ((axes[0], 'region_s', 'time in the strip y < -0.05 m (s)'),
                                  (axes[1], 'plate_s', 'time on the plate (s)')):
            for key, color, name in (('base', 'tab:gray', 'no feedback'),
                                     ('fb', 'tab:blue', 'with feedback')):
                ax.plot(ep, np.nanmean(arrays[key][metric], axis=0), color=color, label=name)
            ax.axvspan(-0.5, args.annotate - 0.5, color='tab:orange', alpha=0.12,
                       label='episodes annotated (of the run without feedback)')
            ax.set_xlabel('episode')
            ax.set_ylabel(label)
        axes[0].legend(fontsize=8)
        fig.suptitle(f'Arm, Q-learning through the ROS graph, mean of {len(args.seeds)} seeds')
        fig.tight_layout()
        fig.savefig(args.figure, dpi=110)
    return 0


if __name__ == '__main__':
    sys.exit(main())
