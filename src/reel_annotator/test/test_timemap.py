"""The pure time <-> pixel mapping, ruler divisions, zoom, pan and clamping of the timeline."""

from __future__ import annotations

import pytest

from reel_annotator.timemap import (
    MIN_SPAN_NS,
    NS_PER_MIN,
    NS_PER_S,
    TICK_STEPS_NS,
    TimeMap,
    TimeMapError,
    ViewRange,
    choose_tick_step,
    clamp_view,
    fit_view,
    follow,
    format_offset,
    minor_step,
    pan,
    ruler_ticks,
    stamp_to_x,
    x_to_stamp,
    zoom_around,
)

MS = 1_000_000
WALL = 1_700_000_000_123_456_789  # a wall-clock bag time: floats alone would lose its ns


@pytest.mark.parametrize(('t_ns', 'x'), [
    (0, 100.0), (10 * NS_PER_S, 1100.0), (5 * NS_PER_S, 600.0), (-NS_PER_S, 0.0),
    (11 * NS_PER_S, 1200.0), (1, 100.0000001),
])
def test_stamp_to_x_is_linear_from_the_tick_area_origin(t_ns: int, x: float) -> None:
    view = ViewRange(0, 10 * NS_PER_S)
    assert stamp_to_x(t_ns, view, 1000.0, 100.0) == pytest.approx(x, abs=1e-9)


@pytest.mark.parametrize('start', [0, WALL])
@pytest.mark.parametrize(('span', 'width'), [
    (1_000, 1000.0),             # 1 ns per pixel
    (MIN_SPAN_NS, 800.0),        # the narrowest view
    (50 * MS, 1000.0),
    (60 * NS_PER_S, 1234.0),
    (3 * 3600 * NS_PER_S, 640.0),
])
def test_round_trip_keeps_the_stamp_to_within_half_a_pixel(start: int, span: int,
                                                           width: float) -> None:
    view = ViewRange(start, start + span)
    half_px_ns = span / width / 2
    for frac in (0.0, 0.123456, 0.5, 0.999, 1.0):
        t = start + round(frac * span)
        back = x_to_stamp(stamp_to_x(t, view, width, 40.0), view, width, 40.0)
        assert abs(back - t) <= max(half_px_ns, 1), (t, back)


def test_x_to_stamp_has_nanosecond_resolution_and_no_snapping() -> None:
    view = ViewRange(WALL, WALL + 1000)  # 1000 ns over 1000 px: one pixel per ns
    tmap = TimeMap(view, 1000.0, 10.0)
    assert tmap.x_to_stamp(10.0) == WALL
    assert tmap.x_to_stamp(11.0) == WALL + 1
    assert tmap.x_to_stamp(510.4) == WALL + 500
    coarse = TimeMap(ViewRange(0, 10 * NS_PER_S), 1000.0)
    # 10 ms per pixel: a click at 123.4 px is 1.234 s, not a whole second.
    assert coarse.x_to_stamp(123.4) == 1_234_000_000
    assert isinstance(coarse.x_to_stamp(123.4), int)


@pytest.mark.parametrize(('span', 'width'), [(0, 100.0), (-5, 100.0)])
def test_empty_view_is_refused(span: int, width: float) -> None:
    with pytest.raises(TimeMapError, match='must be after start_ns'):
        ViewRange(10, 10 + span)


@pytest.mark.parametrize('width', [0.0, -3.0, float('nan'), float('inf')])
def test_bad_width_is_refused(width: float) -> None:
    with pytest.raises(TimeMapError, match='width_px must be a finite number > 0'):
        TimeMap(ViewRange(0, 10), width)


def test_float_stamps_are_refused() -> None:
    with pytest.raises(TimeMapError, match='int nanoseconds'):
        ViewRange(0.5, 10)  # type: ignore[arg-type]


@pytest.mark.parametrize(('span', 'width', 'step'), [
    (1 * MS, 1000.0, 100_000),               # 1 ms view: 0.1 ms divisions
    (10 * MS, 1000.0, 1 * MS),
    (100 * MS, 1000.0, 10 * MS),
    (NS_PER_S, 1000.0, 100 * MS),
    (10 * NS_PER_S, 1000.0, NS_PER_S),
    (60 * NS_PER_S, 1000.0, 10 * NS_PER_S),
    (10 * NS_PER_MIN, 1000.0, NS_PER_MIN),
    (60 * NS_PER_MIN, 1000.0, 10 * NS_PER_MIN),
    (100 * 3600 * NS_PER_S, 1000.0, 60 * NS_PER_MIN),  # beyond the table: the largest step
])
def test_tick_step_from_milliseconds_to_minutes(span: int, width: float, step: int) -> None:
    assert choose_tick_step(span / width, min_major_px=90.0) == step


def test_tick_steps_are_increasing_and_each_is_wide_enough() -> None:
    assert list(TICK_STEPS_NS) == sorted(set(TICK_STEPS_NS))
    for ns_per_px in (1.0, 37.0, 1e4, 3.3e6, 1e9):
        step = choose_tick_step(ns_per_px, 80.0)
        assert step / ns_per_px >= 80.0 or step == TICK_STEPS_NS[-1]
        smaller = [s for s in TICK_STEPS_NS if s < step]
        assert not smaller or smaller[-1] / ns_per_px < 80.0


@pytest.mark.parametrize('bad', [0.0, -1.0, float('nan')])
def test_tick_step_refuses_bad_scale(bad: float) -> None:
    with pytest.raises(TimeMapError, match='ns_per_px'):
        choose_tick_step(bad)


@pytest.mark.parametrize('major', TICK_STEPS_NS)
def test_minor_step_divides_the_major_step(major: int) -> None:
    minor = minor_step(major)
    assert 0 < minor < major and major % minor == 0
    assert 2 <= major // minor <= 6


# One time convention (issue 15): seconds with milliseconds, more decimals only for a finer
# step; no m:ss (these were '0 s', '1.5 s', '1:05', '1:00.5', '2:00', '3:02:00' before).
@pytest.mark.parametrize(('offset', 'step', 'text'), [
    (0, NS_PER_S, '0.000 s'),
    (1_500_000_000, 500 * MS, '1.500 s'),
    (1_230_000_000, 10 * MS, '1.230 s'),
    (150_000, 50_000, '0.00015 s'),
    (42 * NS_PER_S, 2 * NS_PER_S, '42.000 s'),
    (65 * NS_PER_S, 5 * NS_PER_S, '65.000 s'),
    (60 * NS_PER_S + 500 * MS, 500 * MS, '60.500 s'),
    (2 * NS_PER_MIN, NS_PER_MIN, '120.000 s'),
    (3 * 3600 * NS_PER_S + 2 * NS_PER_MIN, 10 * NS_PER_MIN, '10920.000 s'),
    (-2 * NS_PER_S, NS_PER_S, '-2.000 s'),
])
def test_tick_labels(offset: int, step: int, text: str) -> None:
    assert format_offset(offset, step) == text


def test_ruler_ticks_are_aligned_to_the_bag_start_and_labelled() -> None:
    origin = WALL
    tmap = TimeMap(ViewRange(origin - 50 * MS, origin + 950 * MS), 1000.0, 0.0)
    ticks = ruler_ticks(tmap, origin, min_major_px=90.0)
    majors = [t for t in ticks if t.major]
    assert [t.t_ns - origin for t in majors] == [k * 100 * MS for k in range(10)]
    assert majors[0].label == '0.000 s' and majors[3].label == '0.300 s'
    assert all(t.label == '' for t in ticks if not t.major)
    assert all(tmap.view.contains(t.t_ns) for t in ticks)
    minors = [t.t_ns for t in ticks]
    assert all(b - a == 20 * MS for a, b in zip(minors, minors[1:], strict=False))


@pytest.mark.parametrize('anchor_frac', [0.0, 0.25, 0.5, 0.9, 1.0])
@pytest.mark.parametrize('factor', [0.5, 2.0, 0.1])
def test_zoom_keeps_the_anchor_at_its_pixel(anchor_frac: float, factor: float) -> None:
    view = ViewRange(WALL, WALL + 10 * NS_PER_S)
    anchor = WALL + round(anchor_frac * view.span_ns)
    zoomed = zoom_around(view, anchor, factor)
    assert zoomed.span_ns == round(view.span_ns * factor)
    before = stamp_to_x(anchor, view, 1000.0)
    after = stamp_to_x(anchor, zoomed, 1000.0)
    assert after == pytest.approx(before, abs=1e-6)


@pytest.mark.parametrize('factor', [0.0, -2.0, float('inf')])
def test_zoom_refuses_bad_factors(factor: float) -> None:
    with pytest.raises(TimeMapError, match='zoom factor'):
        zoom_around(ViewRange(0, 100), 50, factor)


def test_pan_moves_both_ends() -> None:
    assert pan(ViewRange(10, 20), 5) == ViewRange(15, 25)
    assert pan(ViewRange(10, 20), -15) == ViewRange(-5, 5)


@pytest.mark.parametrize(('view', 'expected'), [
    # inside: unchanged
    (ViewRange(2 * NS_PER_S, 4 * NS_PER_S), ViewRange(2 * NS_PER_S, 4 * NS_PER_S)),
    # scrolled past the end: shifted back, span kept (10 s bag, 0.5 s margin)
    (ViewRange(9 * NS_PER_S, 12 * NS_PER_S), ViewRange(7_500_000_000, 10_500_000_000)),
    # before the start
    (ViewRange(-5 * NS_PER_S, -4 * NS_PER_S), ViewRange(-500 * MS, 500 * MS)),
    # too wide: the whole bag with its margins
    (ViewRange(-100 * NS_PER_S, 100 * NS_PER_S), ViewRange(-500 * MS, 10_500 * MS)),
    # too narrow: widened around its centre to 1 ms
    (ViewRange(5 * NS_PER_S, 5 * NS_PER_S + 10), ViewRange(5 * NS_PER_S + 5 - MIN_SPAN_NS // 2,
                                                           5 * NS_PER_S + 5 + MIN_SPAN_NS // 2)),
])
def test_clamp_view(view: ViewRange, expected: ViewRange) -> None:
    assert clamp_view(view, 0, 10 * NS_PER_S) == expected


def test_clamp_of_an_empty_bag_still_gives_a_view() -> None:
    view = clamp_view(ViewRange(0, 10 * NS_PER_S), WALL, WALL)
    assert view.span_ns >= MIN_SPAN_NS and view.contains(WALL)


def test_clamp_refuses_reversed_bag() -> None:
    with pytest.raises(TimeMapError, match='before bag_start_ns'):
        clamp_view(ViewRange(0, 10), 10, 5)


def test_fit_view_shows_the_whole_bag() -> None:
    view = fit_view(WALL, WALL + 60 * NS_PER_S)
    assert view.start_ns < WALL and view.end_ns > WALL + 60 * NS_PER_S
    assert view.span_ns == pytest.approx(66 * NS_PER_S, rel=1e-9)


@pytest.mark.parametrize(('t', 'expected'), [
    (5 * NS_PER_S, ViewRange(0, 10 * NS_PER_S)),                       # visible: unchanged
    (12 * NS_PER_S, ViewRange(11_500 * MS, 21_500 * MS)),              # forward: page on
    (-3 * NS_PER_S, ViewRange(-12_500 * MS, -2_500 * MS)),             # reverse: page back
])
def test_follow_pages_the_view(t: int, expected: ViewRange) -> None:
    assert follow(ViewRange(0, 10 * NS_PER_S), t) == expected
