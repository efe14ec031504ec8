"""Reward-graph annotation bands: one item for all spans vs one pair of items per span.

The reel's reward graph shades every annotation span of the episode. Measured here, offscreen,
on a 30 s episode of 100 Hz rewards with N spans (N = 100, 1,000, 10,000: the run's limit):

* **set**: the time to (re)shade all spans, which the reel does after every annotation change;
* **frame**: one playhead move plus a repaint, the whole episode in view (the playback case);
* **pan**: one view change (a 5 s window moved by 1 s) plus a repaint.

Baseline, in the same run: what the reel did before, one ``pg.LinearRegionItem`` and one
``pg.TextItem`` per span (the reel refused to shade more than 100 spans because of it; the
baseline runs N = 100 and 1,000 only, 10,000 would take minutes). Prints one JSON line
(``RESULT {...}``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import types
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / 'reel_annotator'))

RESULT_PREFIX = 'RESULT '


def _spans(n: int, duration_s: float) -> list[Any]:
    width = duration_s / n / 2
    return [types.SimpleNamespace(start_ns=int(i * 2 * width * 1e9),
                                  end_ns=int((i * 2 + 1) * width * 1e9),
                                  reward=-1.0 if i % 2 else 0.5) for i in range(n)]


def _per_span_items(plot: Any, spans: list[Any], old: list[Any]) -> list[Any]:
    """The replaced implementation: two pyqtgraph items per span."""
    import pyqtgraph as pg

    from reel_annotator.timeline_items import reward_colour
    for band, label in old:
        plot.reward_plot.removeItem(band)
        plot.reward_plot.removeItem(label)
    items = []
    for span in spans:
        x0, x1 = span.start_ns / 1e9, span.end_ns / 1e9
        band = pg.LinearRegionItem((x0, x1), movable=False,
                                   brush=reward_colour(span.reward, 60),
                                   pen=pg.mkPen(reward_colour(span.reward, 160)))
        band.setZValue(-10)
        label = pg.TextItem(f'{span.reward:+g}', color=reward_colour(span.reward),
                            anchor=(0.5, 0))
        label.setPos((x0 + x1) / 2, 0)
        plot.reward_plot.addItem(band, ignoreBounds=True)
        plot.reward_plot.addItem(label, ignoreBounds=True)
        items.append((band, label))
    return items


def measure(app: Any, n: int, baseline: bool, frames: int) -> dict[str, float]:
    from reel_annotator.reward_plot import RewardPlot
    from reel_annotator.timemap import ViewRange

    duration = 30.0
    plot = RewardPlot()
    plot.resize(1200, 220)
    plot.show()
    x = np.arange(0, int(duration * 1e9), 10_000_000, dtype=np.int64)
    plot.set_series(0, {'stamp_ns': x, 'reward': np.ones(x.size),
                        'return': np.cumsum(np.ones(x.size))})
    plot.set_view_range(ViewRange(0, int(duration * 1e9)))
    app.processEvents()
    spans = _spans(n, duration)
    t0 = time.perf_counter()
    if baseline:
        _per_span_items(plot, spans, [])
    else:
        plot.set_annotations(spans)
    plot.repaint()
    app.processEvents()
    set_ms = (time.perf_counter() - t0) * 1e3
    frame_ms = []
    for k in range(frames):
        t0 = time.perf_counter()
        plot.set_playhead(int((k + 0.5) * duration * 1e9 / frames))
        plot.repaint()
        app.processEvents()
        frame_ms.append((time.perf_counter() - t0) * 1e3)
    pan_ms = []
    for k in range(max(5, frames // 4)):
        t0 = time.perf_counter()
        start = int((k % 25) * 1e9)
        plot.set_view_range(ViewRange(start, start + 5 * 10**9))
        plot.repaint()
        app.processEvents()
        pan_ms.append((time.perf_counter() - t0) * 1e3)
    plot.close()
    plot.deleteLater()
    app.processEvents()
    return {'set_ms': round(set_ms, 1),
            'frame_p50_ms': round(statistics.median(frame_ms), 2),
            'frame_p99_ms': round(float(np.percentile(frame_ms, 99)), 2),
            'pan_p50_ms': round(statistics.median(pan_ms), 2)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=60)
    parser.add_argument('--quick', action='store_true', help='N = 100 and 1,000 only')
    args = parser.parse_args(argv)
    from PySide6.QtWidgets import QApplication
    app = QApplication.instance() or QApplication(sys.argv[:1])
    sizes = (100, 1000) if args.quick else (100, 1000, 10000)
    result: dict[str, Any] = {'frames': args.frames, 'one_item': {}, 'per_span_baseline': {}}
    for n in sizes:
        result['one_item'][n] = measure(app, n, baseline=False, frames=args.frames)
        print(f'one item,  {n:>6} spans: {result["one_item"][n]}', flush=True)
        if n <= 1000:
            result['per_span_baseline'][n] = measure(app, n, baseline=True,
                                                     frames=args.frames)
            print(f'per span,  {n:>6} spans: {result["per_span_baseline"][n]}', flush=True)
    print(RESULT_PREFIX + json.dumps(result))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
