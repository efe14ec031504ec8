"""A pyqtgraph time axis in the reel's one time convention (seconds with milliseconds).

The plots' x values are seconds from the bag start; the axis labels them as episode time
(``'12.345 s'``) or, with :meth:`TimeAxis.set_absolute`, as absolute bag time. Never an SI
prefix ("ks", "ms") and never minutes, unlike pyqtgraph's default axis.
"""

from __future__ import annotations

import math
from typing import Any

import pyqtgraph as pg

from reel_annotator.timemap import MIN_DECIMALS, format_seconds

EPISODE_LABEL = 'episode time'
ABSOLUTE_LABEL = 'bag time'


def _decimals_for(spacing_s: float) -> int:
    """Decimals that ticks ``spacing_s`` apart need: at least milliseconds, at most ns."""
    if not (math.isfinite(spacing_s) and spacing_s > 0):
        return MIN_DECIMALS
    return min(9, max(MIN_DECIMALS, math.ceil(-math.log10(spacing_s) - 1e-9)))


class TimeAxis(pg.AxisItem):
    """A bottom axis whose values are seconds from ``origin_ns`` (the bag start)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('bottom', **kwargs)
        self.enableAutoSIPrefix(False)
        self.origin_ns = 0
        self.absolute = False
        self.setLabel(EPISODE_LABEL)

    def set_origin(self, origin_ns: int) -> None:
        self.origin_ns = int(origin_ns)
        self._redraw()

    def set_absolute(self, on: bool) -> None:
        self.absolute = bool(on)
        self.setLabel(ABSOLUTE_LABEL if self.absolute else EPISODE_LABEL)
        self._redraw()

    def _redraw(self) -> None:
        self.picture = None
        self.update()

    def tickStrings(self, values: list[float], scale: float,  # pyqtgraph API
                    spacing: float) -> list[str]:
        decimals = _decimals_for(spacing * scale)
        shift = self.origin_ns if self.absolute else 0
        return [format_seconds(shift + round(v * scale * 1e9), decimals) for v in values]
