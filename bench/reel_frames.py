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
4. **worst case**: random jumps in a 20 s view, so that *every* frame pages the view;
5. **click and look**: frames paced at 60 Hz (the GUI thread idles between them, as with a
   real display), a random jump every ``JUMP_REST_S`` of wall time and the playhead still
   in between, as when clicking around the timeline: with the plot visible every jump is
   decoded and shown (the plot asks for a jump's window once the playhead has rested
   80 ms; in phase 4 it never rests, so the plot decodes nothing there). Most of its
   frames are idle: its p99 is that of the jump and page frames.

Phases 1-5 run with the arm view in the State dock (the window's default tab). Then the
**State plots** tab is shown, with the default fields (the ball's x and y, the six joint
positions) and ``/reward`` ``vector.x`` ticked (9 curves from 3 topics), and three phases
run again with the plot visible (``--no-plot`` skips them):

6. **play 16x, plot visible**: as phase 3 (the plot pages every 15 s of bag time, ~56
   frames; its worker decodes the next window while the playhead crosses the current one);
7. **worst case, plot visible**: as phase 4;
8. **click and look, plot visible**: as phase 5.

Each phase starts once the window has painted what its set-up changed (a view range set
before the first frame is not charged to it). Each phase reports wall time and the GUI
thread's CPU time per frame (on a machine shared with other jobs the wall time also holds
what they took); the drag also the frames in which the view paged, on their own (1 in 100
of its frames: its p99 is about its slowest frame that did not page); the plot phases also
the decoding thread's CPU time, the messages it decoded and how many plot results were
applied or dropped as stale. The phases without the plot, in the same run, are their baseline.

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
from reel_open import FULL_MESSAGES, QUICK_MESSAGES, generate_bag

RESULT_PREFIX = 'RESULT '
TARGET_FRAME_MS = 16.0
FRAME_S = 1.0 / 60.0
ZOOM_SPAN_NS = 20 * 10**9
LOAD_TIMEOUT_MS = 600_000
PLOT_READY_TIMEOUT_S = 120.0
JUMP_REST_S = 0.2
PLOT_EXTRA_FIELDS = (('/reward', 'vector.x'),)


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


def timed_frames(app: Any, count: int, move: Callable[[int], None], pace_s: float = 0.0
                 ) -> tuple[list[float], list[float]]:
    """Wall and GUI-thread CPU milliseconds of ``count`` frames (move + processEvents).

    The CPU time is what the frame cost this process; the wall time also holds whatever the
    other jobs on a shared machine took from it meanwhile. With ``pace_s`` a frame starts
    every ``pace_s`` at the earliest (the GUI thread idles in between, untimed, as it does
    between the frames of a real 60 Hz display); else frames follow each other at once.
    """
    wall, cpu = [], []
    next_frame = time.perf_counter()
    for k in range(count):
        if pace_s > 0:
            idle = next_frame - time.perf_counter()
            if idle > 0:
                time.sleep(idle)
            next_frame = max(next_frame + pace_s, time.perf_counter())
        t0, c0 = time.perf_counter(), time.thread_time()
        move(k)
        app.processEvents()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return wall, cpu


def settle(app: Any) -> None:
    """Paint what a phase's set-up changed (a new view range re-renders every row and the
    reward graph) before its frames are timed, so that it is not charged to the first one."""
    for _ in range(3):
        app.processEvents()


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


def jump_and_rest(pb: Any, targets: list[int]) -> Callable[[int], None]:
    """A frame's move for the click-and-look phases: the next target once the playhead
    has rested ``JUMP_REST_S`` (wall time), else nothing."""
    state = {'last': -1.0, 'n': 0}

    def move(_: int) -> None:
        now = time.perf_counter()
        if now - state['last'] >= JUMP_REST_S:
            state['last'] = now
            pb.set_position(targets[state['n'] % len(targets)])
            state['n'] += 1

    return move


def thread_cpu_s(ident: int | None) -> float:
    """CPU seconds used so far by the thread ``ident`` (NaN if unknown)."""
    if ident is None:
        return float('nan')
    try:
        return time.clock_gettime(time.pthread_getcpuclockid(ident))
    except (OSError, AttributeError):
        return float('nan')


def wait_until(app: Any, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            msg = f'timed out after {timeout_s} s waiting for {what}'
            raise RuntimeError(msg)
        app.processEvents()
        time.sleep(0.002)


def show_state_plots(app: Any, window: Any) -> Any:
    """Show the State plots tab, wait for its fields and first plot, tick the extra fields;
    returns the view."""
    from reel_annotator.state_plot import StatePlotView

    view = next(v for v in window.views if isinstance(v, StatePlotView))
    window.view_tabs.setCurrentWidget(view.widget())
    app.processEvents()
    wait_until(app, lambda: view.catalog is not None, PLOT_READY_TIMEOUT_S, 'the plot fields')
    view.picker.set_checked([f for f in PLOT_EXTRA_FIELDS if view.picker.leaf(*f)])
    wait_until(app, lambda: view.shown is not None and view.shown.generation == view.generation
               and len(view.curves) == len(view.drawn()), PLOT_READY_TIMEOUT_S,
               'the first plot')
    return view


class PlotCounters:
    """What the plot's worker did during one phase."""

    def __init__(self, view: Any) -> None:
        self.view = view
        worker = view.worker
        self.ident = worker.thread_ident if worker is not None else None
        self.cpu0 = thread_cpu_s(self.ident)
        self.decoded0 = view._decoder.decoded_total
        self.stale0 = view.stale_dropped
        self.gen0 = view.generation
        self.applied: set[int] = set()
        self.shown_id = id(view.shown)

    def frame(self) -> None:
        shown = self.view.shown
        if shown is not None and id(shown) != self.shown_id:
            self.shown_id = id(shown)
            self.applied.add(shown.generation)

    def result(self, frames: int) -> dict[str, Any]:
        view = self.view
        cpu = thread_cpu_s(self.ident) - self.cpu0
        return {'worker_cpu_s': round(cpu, 3),
                'worker_cpu_ms_per_frame': round(cpu * 1e3 / max(frames, 1), 3),
                'messages_decoded': view._decoder.decoded_total - self.decoded0,
                'windows_requested': view.generation - self.gen0,
                'windows_applied': len(self.applied),
                'stale_dropped': view.stale_dropped - self.stale0,
                'curves': len(view.curves),
                'topics': len({t for t, _ in view.curves})}


def run(n_messages: int, frames: int, baseline_frames: int, work: Path,
        plot_phases: bool = True, bag: Path | None = None) -> dict[str, Any]:
    os.environ.setdefault('QT_QPA_PLATFORM', 'offscreen')
    from PySide6.QtCore import QEventLoop, QTimer
    from PySide6.QtWidgets import QApplication

    from idrrl_interfaces import arm as ifc
    from reel_annotator.main_window import MainWindow
    from reel_annotator.playback import SPEEDS
    from reel_annotator.timemap import ViewRange

    t0 = time.perf_counter()
    if bag is None:
        bag_dir = work / 'bench_bag'
        message_count = generate_bag(bag_dir, n_messages).message_count
    else:  # one generated earlier (A/B runs of two trees on the same bag)
        bag_dir = bag
        message_count = -1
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
    settle(app)
    scrub = timed_frames(app, frames, lambda k: pb.set_position(targets[k]))
    rss['after_scrub'] = rss_mib()

    # Dragging the playhead through a zoomed view: 1/100 of the view per frame, so the view
    # pages every 100 frames (as when a drag runs into the edge).
    step = ZOOM_SPAN_NS // 100
    pb.set_position(lo)
    window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
    settle(app)
    paged: list[int] = []

    def drag_frame(k: int) -> None:
        view = window.timeline.view_range()
        pb.set_position(lo + (k + 1) * step)
        if window.timeline.view_range() != view:
            paged.append(k)

    drag = timed_frames(app, frames, drag_frame)

    # Worst case: a jump that pages the view on every frame.
    window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
    settle(app)
    scrub_zoomed = timed_frames(app, frames, lambda k: pb.set_position(targets[k]))
    rss['after_zoomed_scrub'] = rss_mib()
    window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
    settle(app)
    click = timed_frames(app, frames, jump_and_rest(pb, targets), FRAME_S)

    pb.set_position(lo)
    window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
    settle(app)
    pb.set_speed(SPEEDS[-1])
    pb.play()

    def play_frame(_: int) -> None:
        clock.now += round(FRAME_S * 1e9)
        pb.tick()

    play = timed_frames(app, frames, play_frame)
    played_ns = pb.position_ns - lo
    pb.pause()
    rss['after_play'] = rss_mib()

    plot: dict[str, Any] = {}
    if plot_phases:
        view = show_state_plots(app, window)
        pb.set_position(lo)
        window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
        wait_until(app, lambda: view.shown is not None and view.shown.generation ==
                   view.generation, PLOT_READY_TIMEOUT_S, 'the plot at the start')
        counters = PlotCounters(view)

        def play_plot_frame(_: int) -> None:
            clock.now += round(FRAME_S * 1e9)
            pb.tick()
            counters.frame()

        pb.play()
        play_plot = timed_frames(app, frames, play_plot_frame)
        pb.pause()
        plot['play_16x_plot'] = percentiles(play_plot[0])
        plot['play_16x_plot_cpu'] = percentiles(play_plot[1])
        plot['play_16x_plot_worker'] = counters.result(frames)
        # Did the plot keep up? The window on screen at the end holds the playhead.
        wait_until(app, lambda: not view.worker.busy, PLOT_READY_TIMEOUT_S, 'the last page')
        app.processEvents()
        shown = view.shown
        plot['play_16x_plot_worker']['playhead_in_last_window'] = bool(
            shown is not None and shown.t0_ns <= pb.position_ns <= shown.t1_ns)

        window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
        counters = PlotCounters(view)

        def jump_plot_frame(k: int) -> None:
            pb.set_position(targets[k])
            counters.frame()

        jump_plot = timed_frames(app, frames, jump_plot_frame)
        plot['jump_paging_plot'] = percentiles(jump_plot[0])
        plot['jump_paging_plot_cpu'] = percentiles(jump_plot[1])
        plot['jump_paging_plot_worker'] = counters.result(frames)

        window.timeline.set_view_range(ViewRange(lo, lo + ZOOM_SPAN_NS))
        counters = PlotCounters(view)
        move = jump_and_rest(pb, targets)

        def click_plot_frame(k: int) -> None:
            move(k)
            counters.frame()

        click_plot = timed_frames(app, frames, click_plot_frame, FRAME_S)
        plot['click_look_plot'] = percentiles(click_plot[0])
        plot['click_look_plot_cpu'] = percentiles(click_plot[1])
        plot['click_look_plot_worker'] = counters.result(frames)
        rss['after_plot_phases'] = rss_mib()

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
        'messages': message_count if message_count >= 0 else bag.message_count,
        'bag_bytes': bag_bytes,
        'bag_duration_s': round((hi - lo) / 1e9, 1), 'generate_s': round(gen_s, 2),
        'window_open_s': round(open_s, 3), 'reward_graph_s': round(rewards_s, 3),
        'reward_note': window.reward_plot.note.toPlainText(),
        'scrub': percentiles(scrub[0]), 'scrub_cpu': percentiles(scrub[1]),
        'drag_zoomed': percentiles(drag[0]), 'drag_zoomed_cpu': percentiles(drag[1]),
        # The frames in which the view paged (1 in 100 by construction), on their own.
        'drag_zoomed_page_frames': percentiles([drag[0][k] for k in paged] or [0.0]),
        'drag_zoomed_page_frames_cpu': percentiles([drag[1][k] for k in paged] or [0.0]),
        'jump_paging': percentiles(scrub_zoomed[0]),
        'jump_paging_cpu': percentiles(scrub_zoomed[1]),
        'click_look': percentiles(click[0]), 'click_look_cpu': percentiles(click[1]),
        'play_16x': percentiles(play[0]), 'play_16x_cpu': percentiles(play[1]),
        'play_16x_bag_s': round(played_ns / 1e9, 2),
        'full_window_repaint': percentiles(full_repaint),
        'baseline_naive_row_paint_ms': round(baseline_ms, 2),
        'baseline_messages_painted': int(all_stamps.size),
        'joint_states_per_row': int(dense.size),
        'rss_mib': {k: round(v, 1) for k, v in rss.items()},
        'decoded_messages_cached': None if cache is None else len(cache),
        'target_frame_ms': TARGET_FRAME_MS,
        'load_average': [round(x, 2) for x in os.getloadavg()],
        'cpus': os.cpu_count(),
    }
    result.update(plot)
    result['meets_target'] = all(result[k]['p99_ms'] < TARGET_FRAME_MS
                                 for k in ('scrub', 'drag_zoomed', 'play_16x'))
    if plot:
        result['plot_meets_cpu_target'] = result['play_16x_plot_cpu']['p99_ms'] < TARGET_FRAME_MS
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
    parser.add_argument('--no-plot', action='store_true',
                        help='skip the phases with the state plots visible')
    parser.add_argument('--dir', type=Path, default=None,
                        help='work directory (default: a temporary one, removed afterwards)')
    parser.add_argument('--bag', type=Path, default=None,
                        help='use this bag (a generate_bag bag directory) instead of '
                             'generating one')
    args = parser.parse_args(argv)
    n = args.messages or (QUICK_MESSAGES if args.quick else FULL_MESSAGES)
    frames = args.frames or (120 if args.quick else 400)
    base = args.baseline_frames or (3 if args.quick else 5)
    if args.dir is not None:
        args.dir.mkdir(parents=True, exist_ok=True)
        result = run(n, frames, base, Path(tempfile.mkdtemp(dir=args.dir)), not args.no_plot,
                     args.bag)
    else:
        with tempfile.TemporaryDirectory(prefix='reel_frames_') as tmp:
            result = run(n, frames, base, Path(tmp), not args.no_plot, args.bag)
    print(f"bag: {result['messages']:,} messages, {result['bag_bytes'] / 2**20:.1f} MiB, "
          f"{result['bag_duration_s']} s of bag time")
    print(f"window shows the timeline {result['window_open_s']:.2f} s after File > Open; the "
          f"reward graph (every /reward read) {result['reward_graph_s']:.2f} s after")
    print(f"{'frame times, wall (GUI-thread CPU)':40s} {'p50 ms':>16s} {'p99 ms':>16s}")
    phases = [('scrub', 'scrub: jumps, whole bag in view'),
              ('drag_zoomed', 'drag: 20 s view, pages every 100'),
              ('play_16x', 'play 16x: 20 s view'),
              ('jump_paging', 'worst case: every frame pages'),
              ('click_look', f'click and look: a jump per {JUMP_REST_S} s')]
    if 'play_16x_plot' in result:
        phases += [('play_16x_plot', 'play 16x, state plots visible'),
                   ('jump_paging_plot', 'worst case, state plots visible'),
                   ('click_look_plot', 'click and look, state plots visible')]
    phases.insert(2, ('drag_zoomed_page_frames', '  drag: the frames that paged'))
    for key, label in phases:
        r, c = result[key], result[key + '_cpu']
        print(f"{label:40s} {r['p50_ms']:7.2f} ({c['p50_ms']:6.2f}) "
              f"{r['p99_ms']:7.2f} ({c['p99_ms']:6.2f})   {r['frames']} frames")
    for key in ('play_16x_plot', 'jump_paging_plot', 'click_look_plot'):
        w = result.get(key + '_worker')
        if w is not None:
            print(f"  {key}: {w['curves']} curves of {w['topics']} topics; decoding thread "
                  f"{w['worker_cpu_ms_per_frame']:.2f} ms CPU per frame, "
                  f"{w['messages_decoded']} messages decoded, {w['windows_requested']} "
                  f"windows requested, {w['windows_applied']} applied, "
                  f"{w['stale_dropped']} stale dropped")
    r = result['full_window_repaint']
    print(f"{'full window repaint (reference)':40s} {r['p50_ms']:7.2f}          "
          f"{r['p99_ms']:7.2f}")
    print(f"baseline, one row painting all {result['baseline_messages_painted']:,} ticks "
          f"undecimated: {result['baseline_naive_row_paint_ms']:.1f} ms per frame")
    verdict = 'met' if result['meets_target'] else 'NOT met'
    print(f'target: wall p99 < {TARGET_FRAME_MS} ms for scrub, drag and play -> {verdict}')
    if 'plot_meets_cpu_target' in result:
        verdict = 'met' if result['plot_meets_cpu_target'] else 'NOT met'
        print(f'target: GUI-thread CPU p99 < {TARGET_FRAME_MS} ms playing 16x with the state '
              f'plots visible -> {verdict}')
        for key in ('play_16x', 'jump_paging', 'click_look'):
            with_plot, without = result[key + '_plot_cpu'], result[key + '_cpu']
            print(f"  {key}: GUI-thread CPU p99 {with_plot['p99_ms']:.2f} ms with the plot, "
                  f"{without['p99_ms']:.2f} ms with the arm view (baseline)")
    print(f"load average {result['load_average']} on {result['cpus']} CPUs")
    rss = result['rss_mib']
    print('RSS MiB: ' + ', '.join(f'{k} {v}' for k, v in rss.items())
          + f"; decoded messages cached: {result['decoded_messages_cached']}")
    print(RESULT_PREFIX + json.dumps(result), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
