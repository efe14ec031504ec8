#!/usr/bin/env python3
"""Render the reel annotator on a real recorded arm episode to docs/figures/reel.png.

Records a short run of arm episodes in-process (the simulator's core driven by a noisy
balancing controller, written by the recorder's own pipeline: see
``arm_sim.sample_run``), or uses ``--run DIR`` (copied to a temporary directory first,
so its annotation file is never touched), opens it offscreen, adds a few annotations (a
coarse -1 over the fall, a +1 over good balancing, a fine -0.1 on a 50 ms wobble), selects a
range, puts the playhead mid-episode and saves ``window.grab()``.

Run from the repository root (``make``'s PYTHONPATH or the venv with the workspace on it)::

    QT_QPA_PLATFORM=offscreen .venv/bin/python scripts/reel-screenshot.py
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / 'docs' / 'figures' / 'reel.png'
MS = 1_000_000


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--run', type=Path, default=None,
                        help='an existing run directory to show (default: record one)')
    parser.add_argument('--out', type=Path, default=DEFAULT_OUT, help='the PNG to write')
    parser.add_argument('--seed', type=int, default=7, help='seed of the recorded run')
    parser.add_argument('--size', default='1500x950', help='window size WxH in pixels')
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    os.environ.setdefault('QT_QPA_PLATFORM', 'offscreen')
    for sub in ('idrrl_common', 'idrrl_learner', 'arm_sim', 'reel_annotator'):
        sys.path.insert(0, str(ROOT / 'src' / sub))
    from PySide6.QtCore import QEventLoop, QTimer
    from PySide6.QtWidgets import QApplication

    from arm_sim.sample_run import record_arm_run
    from reel_annotator.main_window import MainWindow
    from reel_annotator.timemap import ViewRange

    width, height = (int(v) for v in args.size.lower().split('x'))
    with tempfile.TemporaryDirectory(prefix='reel-shot-') as tmp:
        if args.run is None:
            run_dir = record_arm_run(tmp, 'arm-demo', episodes=3, max_episode_steps=1500,
                                     seed=args.seed, noise=0.6, gain=1.5)
        else:
            run_dir = Path(shutil.copytree(args.run, Path(tmp) / args.run.name))
        app = QApplication.instance() or QApplication([sys.argv[0]])
        window = MainWindow(autosave_debounce_s=0.0)
        window.resize(width, height)
        window.show()
        loop = QEventLoop()
        result: dict[str, object] = {}

        def finished(ok: bool, message: str) -> None:
            result.update(ok=ok, message=message)
            loop.quit()

        window.loadFinished.connect(finished)
        QTimer.singleShot(60_000, loop.quit)
        window.open_path(run_dir)
        loop.exec()
        if not result.get('ok'):
            print(f'reel-screenshot: cannot open {run_dir}: {result.get("message")}',
                  file=sys.stderr)
            return 1
        bag = window.bag
        start, end = bag.start_ns, bag.end_ns
        duration = end - start
        store = window.store
        store.add(window.episode, start + duration // 10, start + duration // 2, 1.0)
        store.add(window.episode, end - min(duration // 4, 600 * MS), end, -1.0)
        wobble = start + int(duration * 0.62)
        store.add(window.episode, wobble, wobble + 50 * MS, -0.1)
        window.timeline.set_selection((start + int(duration * 0.55), start + int(duration * 0.6)))
        window.timeline.set_view_range(ViewRange(start - duration // 50, end + duration // 50))
        window.playback.set_position(start + int(duration * 0.58))
        for _ in range(5):
            app.processEvents()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        if not window.grab().save(str(args.out)):
            print(f'reel-screenshot: could not write {args.out}', file=sys.stderr)
            return 1
        window.close()
    origin = 'a fresh recording' if args.run is None else args.run
    print(f'wrote {args.out} ({width}x{height}) from {origin}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
