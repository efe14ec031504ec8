"""Reel frame-time benchmark: the real annotator window on a 1,000,000-message bag, offscreen.

One run, one generated bag (``bench/reel_open.py``'s :func:`generate_bag`: the graph's stream
at 100 Hz, ~33 min of bag time; ``--quick``: 100,000 messages), opened in
:class:`reel_annotator.main_window.MainWindow` through its worker thread, as a user would.
Then, each "frame" being one playhead move plus ``processEvents()`` (Qt paints what changed:
the timeline, the reward graph's cursor, the arm view, the status bar):

1. **scrub**: the playhead jumps to ``--frames`` random times across the whole bag (the view
   showing the whole bag; each jump decodes the state at the new time);
2. **drag**: the playhead dragged through a 20 s view, 0.2 s per frame, so that the view
   pages (rows re-decimated and re-rendered, the reward graph re-ranged) every 100 frames;
3. **play 16x**: playback at 16x driven by an injected clock advanced by 1/60 s per frame
   (0.27 s of bag time per frame) in a 20 s view, through the real PlaybackController.tick;
4. **worst case**: random jumps in a 20 s view, so that *every* frame pages the view.

Each phase reports wall time and the GUI thread's CPU time per frame (on a machine shared
with other jobs the wall time also holds what they took).

Also timed: from the open request to the timeline shown, and to the reward graph filled.

Baseline, measured in the same run: the same 1,000,000 ticks painted the naive way (one line
per message, no per-pixel decimation and no cache), as a timeline that draws every message
must; timed over ``--baseline-frames`` repaints of one row item.

Reports p50/p99 frame times (target < 16 ms, 60 fps) and the process RSS before the open,
after it and after each phase: the model keeps 16 bytes per message and a bounded LRU of
decoded messages, so scrubbing the whole bag must not grow the RSS by anything like the
bag's size. Prints one JSON line (``RESULT {...}``).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reel_open import FULL_MESSAGES, QUICK_MESSAGES, generate_bag  # noqa: E402

RESULT_PREFIX = 'RESULT '
TARGET_FRAME_MS = 16.0
FRAME_S = 1.0 / 60.0
ZOOM_SPAN_NS = 20 * 10**9
LOAD_TIMEOUT_MS = 600_000


def rss_mib() -> float:
    with open('/proc/self/status', encoding='ascii') as handle:
        for line in handle:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    return float('nan')


def percentiles(samples_ms: list[float]) -> dict[str, float]:
    arr = np.asarray(samples_ms)
    return {'p50_ms': round(float(np.percentile(arr, 50)), 3),
            'p99_ms': round(float(np.percentile(arr, 99)), 3),
            'max_ms': round(float(arr.max()), 3), 'mean_ms': round(float(arr.mean()), 3),
            'frames': int(arr.size)}


class FakeClock:
    def __init__(self) -> None:
        self.now = 10**12

    def __call__(self) -> int:
        return self.now


def timed_frames(app: Any, count: int, move: Callable[[int], None]
                 ) -> tuple[list[float], list[float]]:
    """Wall and GUI-thread CPU milliseconds of ``count`` frames (move + processEvents).

    The CPU time is what the frame cost this process; the wall time also holds whatever the
    other jobs on a shared machine took from it meanwhile.
    """
    wall, cpu = [], []
    for k in range(count):
        t0, c0 = time.perf_counter(), time.thread_time()
        move(k)
        app.processEvents()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return wall, cpu


def naive_row_paint_ms(stamps: np.ndarray, width: int, frames: int) -> float:
    """Median ms to paint every message as its own tick (no decimation, no cache)."""
    from PySide6.QtCore import QLineF
    from PySide6.QtGui import QColor, QImage, QPainter, QPen

    image = QImage(width, 20, QImage.Format.Format_ARGB32_Premultiplied)
    start, span = int(stamps[0]), int(stamps[-1] - stamps[0]) or 1
    xs = ((stamps - start) * (width / span)).tolist()
    times = []
    for _ in range(frames):
        image.fill(QColor('white'))
        painter = QPainter(image)
        painter.setPen(QPen(QColor(40, 120, 60), 0))
        t0 = time.perf_counter()
        painter.drawLines([QLineF(x, 3, x, 17) for x in xs])
        painter.end()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def run(n_messages: int, frames: int, baseline_frames: int, work: Path) -> dict[str, Any]:
    os.environ.setdefault('QT_QPA_PLATFORM', 'offscreen')
    from PySide6.QtCore import QEventLoop, QTimer
    from PySide6.QtWidgets import QApplication

    from arm_sim import interfaces as ifc
    from reel_annotator.main_window import MainWindow
    from reel_annotator.playback import SPEEDS
    from reel_annotator.timemap import ViewRange

    bag_dir = work / 'bench_bag'
    t0 = time.perf_counter()
    info = generate_bag(bag_dir, n_messages)
    gen_s = time.perf_counter() - t0
    bag_bytes = sum(p.stat().st_size for p in bag_dir.iterdir())

    app = QApplication.instance() or QApplication([sys.argv[0]])
    clock = FakeClock()
    window = MainWindow(clock=clock, autosave_debounce_s=1.0)
    window.resize(1400, 900)
    window.show()
    app.processEvents()
    gc.collect()
    rss = {'before_open': rss_mib()}
    loop = QEventLoop()
    status: dict[str, Any] = {}

    def finished(ok: bool, message: str) -> None:
        status.update(ok=ok, message=message)
        loop.quit()

    rewards_loop = QEventLoop()
    shown: dict[str, float] = {}
    window.loadFinished.connect(finished)

    def rewards_shown() -> None:
        shown.setdefault('t', time.perf_counter())
        rewards_loop.quit()

    window.rewardsShown.connect(rewards_shown)
    QTimer.singleShot(LOAD_TIMEOUT_MS, loop.quit)
    t0 = time.perf_counter()
    window.open_path(bag_dir)
    loop.exec()
    open_s = time.perf_counter() - t0
    if not status.get('ok'):
        msg = f'the window could not open the bag: {status.get("message")}'
        raise RuntimeError(msg)
    # Wait for the reward graph too: the frames below are measured with it filled.
    if 't' not in shown:
        QTimer.singleShot(LOAD_TIMEOUT_MS, rewards_loop.quit)
        rewards_loop.exec()
    rewards_s = shown.get('t', float('nan')) - t0
    app.processEvents()
    rss['after_open'] = rss_mib()
    bag = window.bag
    lo, hi = bag.start_ns, bag.end_ns
    rng = np.random.default_rng(0)
    targets = rng.integers(lo, hi + 1, frames).tolist()
    pb = window.playback

    window.timeline.zoom_fit()
    scrub = timed_frames(app, frames, lambda k: pb.set_position(targets[k]))
    rss['after_scrub'] = rss_mib()

    # Dragging the playhead through a zoomed view: 1/100 of the view per frame, so the view
    # pages every 100 frames (as when a drag runs into the edge).
    step = ZOOM_SPAN_NS // 100
    pb.set_position(lo)
    window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
    drag = timed_frames(app, frames, lambda k: pb.set_position(lo + (k + 1) * step))

    # Worst case: a jump that pages the view on every frame.
    window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
    scrub_zoomed = timed_frames(app, frames, lambda k: pb.set_position(targets[k]))
    rss['after_zoomed_scrub'] = rss_mib()

    pb.set_position(lo)
    window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
    pb.set_speed(SPEEDS[-1])
    pb.play()

    def play_frame(_: int) -> None:
        clock.now += round(FRAME_S * 1e9)
        pb.tick()

    play = timed_frames(app, frames, play_frame)
    played_ns = pb.position_ns - lo
    pb.pause()
    rss['after_play'] = rss_mib()

    full_repaint: list[float] = []
    for k in range(min(frames, 60)):
        pb.set_position(targets[k])
        t0 = time.perf_counter()
        window.repaint()
        full_repaint.append((time.perf_counter() - t0) * 1e3)

    dense = bag.tracks[ifc.JOINT_STATES].stamps_ns
    all_stamps = np.sort(np.concatenate([t.stamps_ns for t in bag.tracks.values()]))
    row_width = int(window.timeline.time_map().width_px)
    baseline_ms = naive_row_paint_ms(all_stamps, row_width, baseline_frames)
    cache = getattr(bag, '_message_cache', None)
    result = {
        'messages': info.message_count, 'bag_bytes': bag_bytes,
        'bag_duration_s': round((hi - lo) / 1e9, 1), 'generate_s': round(gen_s, 2),
        'window_open_s': round(open_s, 3), 'reward_graph_s': round(rewards_s, 3),
        'reward_note': window.reward_plot.note.toPlainText(),
        'scrub': percentiles(scrub[0]), 'scrub_cpu': percentiles(scrub[1]),
        'drag_zoomed': percentiles(drag[0]), 'drag_zoomed_cpu': percentiles(drag[1]),
        'jump_paging': percentiles(scrub_zoomed[0]),
        'jump_paging_cpu': percentiles(scrub_zoomed[1]),
        'play_16x': percentiles(play[0]), 'play_16x_cpu': percentiles(play[1]),
        'play_16x_bag_s': round(played_ns / 1e9, 2),
        'full_window_repaint': percentiles(full_repaint),
        'baseline_naive_row_paint_ms': round(baseline_ms, 2),
        'baseline_messages_painted': int(all_stamps.size),
        'joint_states_per_row': int(dense.size),
        'rss_mib': {k: round(v, 1) for k, v in rss.items()},
        'decoded_messages_cached': None if cache is None else len(cache),
        'target_frame_ms': TARGET_FRAME_MS,
    }
    result['meets_target'] = all(result[k]['p99_ms'] < TARGET_FRAME_MS
                                 for k in ('scrub', 'drag_zoomed', 'play_16x'))
    window.close()
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n', 1)[0])
    parser.add_argument('--quick', action='store_true',
                        help=f'{QUICK_MESSAGES:,} messages and fewer frames')
    parser.add_argument('--messages', type=int, default=None, help='message count (overrides)')
    parser.add_argument('--frames', type=int, default=None, help='frames per phase')
    parser.add_argument('--baseline-frames', type=int, default=None,
                        help='repaints of the naive baseline')
    parser.add_argument('--dir', type=Path, default=None,
                        help='work directory (default: a temporary one, removed afterwards)')
    args = parser.parse_args(argv)
    n = args.messages or (QUICK_MESSAGES if args.quick else FULL_MESSAGES)
    frames = args.frames or (120 if args.quick else 400)
    base = args.baseline_frames or (3 if args.quick else 5)
    if args.dir is not None:
        args.dir.mkdir(parents=True, exist_ok=True)
        result = run(n, frames, base, Path(tempfile.mkdtemp(dir=args.dir)))
    else:
        with tempfile.TemporaryDirectory(prefix='reel_frames_') as tmp:
            result = run(n, frames, base, Path(tmp))
    print(f"bag: {result['messages']:,} messages, {result['bag_bytes'] / 2**20:.1f} MiB, "
          f"{result['bag_duration_s']} s of bag time")
    print(f"window shows the timeline {result['window_open_s']:.2f} s after File > Open; the "
          f"reward graph (every /reward read) {result['reward_graph_s']:.2f} s after")
    print(f"{'frame times, wall (GUI-thread CPU)':40s} {'p50 ms':>16s} {'p99 ms':>16s}")
    for key, label in (('scrub', 'scrub: jumps, whole bag in view'),
                       ('drag_zoomed', 'drag: 20 s view, pages every 100'),
                       ('play_16x', 'play 16x: 20 s view'),
                       ('jump_paging', 'worst case: every frame pages')):
        r, c = result[key], result[key + '_cpu']
        print(f"{label:40s} {r['p50_ms']:7.2f} ({c['p50_ms']:6.2f}) "
              f"{r['p99_ms']:7.2f} ({c['p99_ms']:6.2f})   {r['frames']} frames")
    r = result['full_window_repaint']
    print(f"{'full window repaint (reference)':40s} {r['p50_ms']:7.2f}          "
          f"{r['p99_ms']:7.2f}")
    print(f"baseline, one row painting all {result['baseline_messages_painted']:,} ticks "
          f"undecimated: {result['baseline_naive_row_paint_ms']:.1f} ms per frame")
    verdict = 'met' if result['meets_target'] else 'NOT met'
    print(f'target: wall p99 < {TARGET_FRAME_MS} ms for scrub, drag and play -> {verdict}')
    rss = result['rss_mib']
    print('RSS MiB: ' + ', '.join(f'{k} {v}' for k, v in rss.items())
          + f"; decoded messages cached: {result['decoded_messages_cached']}")
    print(RESULT_PREFIX + json.dumps(result), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
