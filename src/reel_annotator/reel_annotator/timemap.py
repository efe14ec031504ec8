"""Time <-> pixel mapping of the timeline, ruler divisions, zoom and pan (pure: no Qt).

The timeline shows the bag time range ``[ViewRange.start_ns, ViewRange.end_ns]`` across
``width_px`` pixels that begin at ``x0_px`` (the left edge of the tick area, right of the topic
names). Times are integer nanoseconds, pixel positions floats, so a mapping round trip keeps
full nanosecond resolution wherever one pixel covers less than a nanosecond, and is exact to
within half a pixel's worth of time everywhere else: :func:`x_to_stamp` never snaps to
seconds or to ruler divisions (rqt_bag #175).

Ruler divisions run from 1 microsecond to 1 hour in a 1-2-5 sequence below a second and in
clock-friendly steps (1, 2, 5, 10, 15, 30 s; 1, 2, 5, 10, 15, 30 min; 1 h) above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

NS_PER_S = 1_000_000_000
NS_PER_MIN = 60 * NS_PER_S

# The narrowest view: 1 ms across the whole timeline (a 50 ms span is then 50 widths wide).
MIN_SPAN_NS = 1_000_000
# How far past the bag's ends the view may go, as a fraction of the bag's duration.
OVERSCROLL = 0.05

_SUB_SECOND_STEPS = tuple(m * 10**e for e in range(3, 9) for m in (1, 2, 5))  # 1 us .. 500 ms
_CLOCK_STEPS = tuple(s * NS_PER_S for s in (1, 2, 5, 10, 15, 30)) + tuple(
    m * NS_PER_MIN for m in (1, 2, 5, 10, 15, 30, 60))
TICK_STEPS_NS: tuple[int, ...] = _SUB_SECOND_STEPS + _CLOCK_STEPS


class TimeMapError(ValueError):
    """A view range or mapping that cannot be built (empty span, non-positive width)."""


@dataclass(frozen=True)
class ViewRange:
    """The visible bag-time interval; ``start_ns < end_ns``, both int nanoseconds."""

    start_ns: int
    end_ns: int

    def __post_init__(self) -> None:
        if not (isinstance(self.start_ns, int) and isinstance(self.end_ns, int)):
            msg = f'ViewRange needs int nanoseconds, got {self.start_ns!r}, {self.end_ns!r}'
            raise TimeMapError(msg)
        if self.end_ns <= self.start_ns:
            msg = f'ViewRange end_ns {self.end_ns} must be after start_ns {self.start_ns}'
            raise TimeMapError(msg)

    @property
    def span_ns(self) -> int:
        return self.end_ns - self.start_ns

    def contains(self, t_ns: int) -> bool:
        return self.start_ns <= t_ns <= self.end_ns


@dataclass(frozen=True)
class TimeMap:
    """Maps bag time to x pixels for one view range and one tick-area geometry."""

    view: ViewRange
    width_px: float
    x0_px: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.width_px) and self.width_px > 0):
            msg = f'TimeMap width_px must be a finite number > 0, got {self.width_px!r}'
            raise TimeMapError(msg)

    @property
    def ns_per_px(self) -> float:
        return self.view.span_ns / self.width_px

    @property
    def x1_px(self) -> float:
        """The right edge of the tick area."""
        return self.x0_px + self.width_px

    def stamp_to_x(self, t_ns: int) -> float:
        return stamp_to_x(t_ns, self.view, self.width_px, self.x0_px)

    def x_to_stamp(self, x_px: float) -> int:
        return x_to_stamp(x_px, self.view, self.width_px, self.x0_px)

    def duration_to_px(self, duration_ns: int) -> float:
        return duration_ns * self.width_px / self.view.span_ns

    def px_to_duration(self, dx_px: float) -> int:
        return round(dx_px * self.view.span_ns / self.width_px)


def stamp_to_x(t_ns: int, view: ViewRange, width_px: float, x0_px: float = 0.0) -> float:
    """The x pixel of bag time ``t_ns`` (may lie outside the tick area)."""
    # The difference is taken in Python ints first: stamps near 1.7e18 ns (wall time) would
    # lose nanoseconds as floats.
    return x0_px + (int(t_ns) - view.start_ns) * width_px / view.span_ns


def x_to_stamp(x_px: float, view: ViewRange, width_px: float, x0_px: float = 0.0) -> int:
    """The bag time (int ns, rounded to the nearest) under pixel position ``x_px``."""
    return view.start_ns + round((x_px - x0_px) * view.span_ns / width_px)


def choose_tick_step(ns_per_px: float, min_major_px: float = 90.0) -> int:
    """The smallest ruler step of :data:`TICK_STEPS_NS` at least ``min_major_px`` pixels wide.

    Views wider than the largest step times ``min_major_px`` pixels get the largest step.
    """
    if not (math.isfinite(ns_per_px) and ns_per_px > 0):
        msg = f'ns_per_px must be a finite number > 0, got {ns_per_px!r}'
        raise TimeMapError(msg)
    for step in TICK_STEPS_NS:
        if step / ns_per_px >= min_major_px:
            return step
    return TICK_STEPS_NS[-1]


_CLOCK_MINOR_DIVISIONS = {
    1 * NS_PER_S: 5, 2 * NS_PER_S: 2, 5 * NS_PER_S: 5, 10 * NS_PER_S: 5, 15 * NS_PER_S: 3,
    30 * NS_PER_S: 3, 1 * NS_PER_MIN: 6, 2 * NS_PER_MIN: 4, 5 * NS_PER_MIN: 5,
    10 * NS_PER_MIN: 5, 15 * NS_PER_MIN: 3, 30 * NS_PER_MIN: 3, 60 * NS_PER_MIN: 6,
}


def minor_step(major_ns: int) -> int:
    """The minor division of a major ruler step (a whole fraction of it).

    Sub-second steps: a fifth of a 1 or 5 step, half of a 2 step; clock steps as a clock
    face divides them (1 min into 10 s, 15 s into 5 s, ...).
    """
    divisions = _CLOCK_MINOR_DIVISIONS.get(major_ns)
    if divisions is None:
        divisions = 2 if str(major_ns).rstrip('0') == '2' else 5
    return max(1, major_ns // divisions)


def _decimals(step_ns: int) -> int:
    """Decimals of seconds that multiples of ``step_ns`` need (500 ms: 1, 1 us: 6, 1 s: 0)."""
    frac = step_ns % NS_PER_S
    return len(f'{frac:09d}'.rstrip('0')) if frac else 0


@dataclass(frozen=True)
class Tick:
    t_ns: int
    major: bool
    label: str  # '' for minor ticks


MIN_DECIMALS = 3  # the reel's one time convention: seconds with (at least) milliseconds


def format_seconds(t_ns: int, decimals: int = MIN_DECIMALS) -> str:
    """``t_ns`` as seconds with ``decimals`` decimals, rounded to the nearest (half away from
    zero), in exact integer arithmetic (wall-clock stamps near 1.7e18 ns keep their digits):
    ``format_seconds(12_345_678_901) == '12.346 s'``."""
    if not 0 <= decimals <= 9:
        msg = f'decimals must be 0..9, got {decimals!r}'
        raise TimeMapError(msg)
    t = int(t_ns)
    unit = 10 ** (9 - decimals)
    q, r = divmod(abs(t), unit)
    if 2 * r >= unit:
        q += 1
    sign = '-' if t < 0 and q else ''
    if decimals == 0:
        return f'{sign}{q} s'
    whole, frac = divmod(q, 10**decimals)
    return f'{sign}{whole}.{frac:0{decimals}d} s'


def format_offset(offset_ns: int, step_ns: int) -> str:
    """A ruler label for ``offset_ns`` (from the bag start, or from 0 for absolute bag time):
    seconds with milliseconds, plus the decimals a finer step needs (``'1.500 s'``,
    ``'65.000 s'``, ``'0.000150 s'``); never minutes or SI prefixes."""
    return format_seconds(offset_ns, max(MIN_DECIMALS, _decimals(step_ns)))


def ruler_ticks(tmap: TimeMap, origin_ns: int, min_major_px: float = 90.0) -> list[Tick]:
    """Major and minor ticks inside the view, aligned to multiples of the step from
    ``origin_ns`` (the bag start), major ones labelled with their offset from it."""
    major = choose_tick_step(tmap.ns_per_px, min_major_px)
    minor = minor_step(major)
    view = tmap.view
    first = origin_ns + math.ceil((view.start_ns - origin_ns) / minor) * minor
    ticks: list[Tick] = []
    t = first
    while t <= view.end_ns:
        is_major = (t - origin_ns) % major == 0
        ticks.append(Tick(t, is_major, format_offset(t - origin_ns, major) if is_major else ''))
        t += minor
    return ticks


def zoom_around(view: ViewRange, anchor_ns: int, factor: float) -> ViewRange:
    """Scale the view's span by ``factor`` (< 1 zooms in) keeping ``anchor_ns`` at the same
    pixel (so Ctrl+wheel zooms around the mouse and +/- around the playhead)."""
    if not (math.isfinite(factor) and factor > 0):
        msg = f'zoom factor must be a finite number > 0, got {factor!r}'
        raise TimeMapError(msg)
    new_span = max(1, round(view.span_ns * factor))
    # The anchor keeps its fraction of the way across the view.
    frac = (anchor_ns - view.start_ns) / view.span_ns
    start = anchor_ns - round(frac * new_span)
    return ViewRange(start, start + new_span)


def pan(view: ViewRange, delta_ns: int) -> ViewRange:
    return ViewRange(view.start_ns + delta_ns, view.end_ns + delta_ns)


def clamp_view(view: ViewRange, bag_start_ns: int, bag_end_ns: int,
               min_span_ns: int = MIN_SPAN_NS, overscroll: float = OVERSCROLL) -> ViewRange:
    """Keep a view sensible for a bag: span between ``min_span_ns`` and the bag's duration
    plus the overscroll margins, and no further outside the bag than those margins.

    A narrower view is widened around its centre; a wider one is the whole bag with margins;
    one that has scrolled too far is shifted back without changing its span.
    """
    if bag_end_ns < bag_start_ns:
        msg = f'bag_end_ns {bag_end_ns} is before bag_start_ns {bag_start_ns}'
        raise TimeMapError(msg)
    duration = max(bag_end_ns - bag_start_ns, min_span_ns)
    margin = round(duration * overscroll)
    lo = bag_start_ns - margin
    hi = bag_start_ns + duration + margin
    span = min(max(view.span_ns, min_span_ns), hi - lo)
    centre = view.start_ns + view.span_ns // 2
    start = centre - span // 2 if span != view.span_ns else view.start_ns
    start = min(max(start, lo), hi - span)
    return ViewRange(start, start + span)


def fit_view(bag_start_ns: int, bag_end_ns: int, overscroll: float = OVERSCROLL,
             min_span_ns: int = MIN_SPAN_NS) -> ViewRange:
    """The whole bag with the overscroll margin on both sides (zoom-to-fit, F)."""
    duration = max(bag_end_ns - bag_start_ns, min_span_ns)
    margin = round(duration * overscroll)
    return ViewRange(bag_start_ns - margin, bag_start_ns + duration + margin)


def follow(view: ViewRange, t_ns: int, lead: float = 0.05) -> ViewRange:
    """The view after the playhead moved to ``t_ns``: unchanged while it is visible, else
    paged so that it sits ``lead`` of the span in from the edge it entered by."""
    if view.contains(t_ns):
        return view
    offset = round(view.span_ns * lead)
    if t_ns > view.end_ns:
        start = t_ns - offset
    else:
        start = t_ns - view.span_ns + offset
    return ViewRange(start, start + view.span_ns)
