"""Playback arithmetic (pure) and the controller driven by an injected clock (no waiting)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from reel_annotator.playback import (
    SPEEDS,
    PlaybackController,
    advance,
    speed_text,
    step_stamp,
)

MS = 1_000_000
S = 1_000_000_000


class FakeClock:
    def __init__(self) -> None:
        self.now = 10**12

    def __call__(self) -> int:
        return self.now

    def wait(self, ns: int) -> None:
        self.now += ns


def test_speeds_run_from_a_sixteenth_to_sixteen() -> None:
    assert SPEEDS[0] == Fraction(1, 16) and SPEEDS[-1] == 16
    assert all(b == 2 * a for a, b in zip(SPEEDS, SPEEDS[1:], strict=False))


@pytest.mark.parametrize(('pos', 'elapsed', 'speed', 'reverse', 'loop', 'expected'), [
    (0, 100 * MS, Fraction(1), False, False, (100 * MS, False)),
    (0, 100 * MS, Fraction(16), False, False, (1600 * MS, False)),
    (0, 160 * MS, Fraction(1, 16), False, False, (10 * MS, False)),
    (0, 3, Fraction(1, 16), False, False, (0, False)),  # integer ns, no float drift
    (9 * S, 2 * S, Fraction(1), False, False, (10 * S, True)),  # runs into the end: stops
    (9 * S, 2 * S, Fraction(1), False, True, (1 * S, False)),  # loops, keeping the overshoot
    (5 * S, 1 * S, Fraction(2), True, False, (3 * S, False)),  # reverse
    (1 * S, 2 * S, Fraction(1), True, False, (0, True)),  # reverse into the start: stops
    (1 * S, 2 * S, Fraction(1), True, True, (9 * S, False)),  # reverse loop wraps to the end
    (20 * S, 1 * S, Fraction(1), False, False, (1 * S, False)),  # outside: from the start
])
def test_advance(pos: int, elapsed: int, speed: Fraction, reverse: bool, loop: bool,
                 expected: tuple[int, bool]) -> None:
    assert tuple(advance(pos, elapsed, speed, reverse, 0, 10 * S, loop)) == expected


def test_advance_of_an_empty_range_stops() -> None:
    assert advance(5, 10, Fraction(1), False, 5, 5, True) == (5, True)


def test_step_stamp_over_several_topics() -> None:
    a = np.array([10, 20, 30], dtype=np.int64)
    b = np.array([15, 25], dtype=np.int64)
    empty = np.array([], dtype=np.int64)
    assert step_stamp([a, b, empty], 10, True) == 15
    assert step_stamp([a, b], 15, True) == 20
    assert step_stamp([a, b], 30, True) is None
    assert step_stamp([a, b], 25, False) == 20
    assert step_stamp([a, b], 10, False) is None
    assert step_stamp([a, b], 12, False) == 10


@pytest.mark.parametrize(('speed', 'reverse', 'text'), [
    (Fraction(1), False, '>> 1x'), (Fraction(4), True, '<< 4x'),
    (Fraction(1, 16), False, '>> 1/16x'),
])
def test_speed_text(speed: Fraction, reverse: bool, text: str) -> None:
    assert speed_text(speed, reverse) == text


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def controller(qtbot: object, clock: FakeClock) -> PlaybackController:
    ctl = PlaybackController(clock=clock, interval_ms=10_000)  # the timer never fires itself
    stamps = np.arange(0, 10 * S + 1, 100 * MS, dtype=np.int64)
    ctl.set_bounds(0, 10 * S, [stamps])
    return ctl


def test_play_follows_the_injected_clock(controller: PlaybackController,
                                         clock: FakeClock) -> None:
    moves: list[int] = []
    controller.positionChanged.connect(moves.append)
    controller.play()
    assert controller.playing
    clock.wait(250 * MS)
    controller.tick()
    assert controller.position_ns == 250 * MS
    controller.faster()
    controller.faster()  # 4x
    clock.wait(250 * MS)
    controller.tick()
    assert controller.position_ns == 1250 * MS
    controller.pause()
    clock.wait(S)
    controller.tick()  # paused: nothing moves
    assert controller.position_ns == 1250 * MS
    assert moves == [250 * MS, 1250 * MS]


def test_playback_stops_at_the_end_and_play_restarts(controller: PlaybackController,
                                                     clock: FakeClock) -> None:
    controller.set_position(9900 * MS)
    controller.play()
    clock.wait(S)
    controller.tick()
    assert controller.position_ns == 10 * S and not controller.playing
    controller.play()  # at the end: starts over
    assert controller.position_ns == 0 and controller.playing


def test_loop_inside_the_selection(controller: PlaybackController, clock: FakeClock) -> None:
    controller.set_loop(True)
    controller.set_loop_range((2 * S, 3 * S))
    controller.set_position(0)
    controller.play()
    clock.wait(100 * MS)
    controller.tick()  # outside the loop range: jumps in at its start, then advances
    assert controller.position_ns == 2100 * MS
    clock.wait(1000 * MS)
    controller.tick()
    assert controller.position_ns == 2100 * MS  # one whole loop later
    assert controller.playing


def test_reverse_and_speed_limits(controller: PlaybackController, clock: FakeClock) -> None:
    for _ in range(20):
        controller.faster()
    assert controller.speed == 16
    for _ in range(20):
        controller.slower()
    assert controller.speed == Fraction(1, 16)
    controller.set_speed(Fraction(2))
    controller.set_reverse(True)
    controller.set_position(5 * S)
    controller.play()
    clock.wait(S)
    controller.tick()
    assert controller.position_ns == 3 * S
    assert controller.status_text() == '<< 2x'
    with pytest.raises(ValueError, match='speed must be one of'):
        controller.set_speed(Fraction(3))


def test_step_start_end_and_clamping(controller: PlaybackController) -> None:
    controller.set_position(1234 * MS)  # full ns resolution, no snapping
    assert controller.position_ns == 1234 * MS
    controller.step(True)
    assert controller.position_ns == 1300 * MS
    controller.step(False)
    controller.step(False)
    assert controller.position_ns == 1100 * MS
    controller.to_end()
    assert controller.position_ns == 10 * S
    controller.to_start()
    assert controller.position_ns == 0
    controller.set_position(-5)
    assert controller.position_ns == 0
    controller.set_position(99 * S)
    assert controller.position_ns == 10 * S


def test_the_qtimer_drives_playback(qtbot: object) -> None:
    """With the real clock and timer the position does move (no timing asserted)."""
    ctl = PlaybackController(interval_ms=5)
    ctl.set_bounds(0, 100 * S)
    ctl.play()
    qtbot.waitUntil(lambda: ctl.position_ns > 0, timeout=5000)  # type: ignore[attr-defined]
    ctl.pause()
