"""Playback of a bag's timeline: play/pause, speed, reverse, loop, stepping (Qt-light).

The position arithmetic is pure (:func:`advance`, :func:`step_stamp`); the
:class:`PlaybackController` only adds a ``QTimer`` and signals. Its clock is injected
(``clock()`` returns monotonic nanoseconds), so tests drive playback by moving a fake clock and
calling :meth:`PlaybackController.tick` instead of waiting.

Speeds are exact fractions from 1/16x to 16x (:data:`SPEEDS`); bag time advances by
``elapsed wall time x speed`` in integer nanoseconds, so a long playback does not drift.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from fractions import Fraction
from typing import NamedTuple

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal

SPEEDS: tuple[Fraction, ...] = tuple(Fraction(2) ** k for k in range(-4, 5))  # 1/16 .. 16
DEFAULT_INTERVAL_MS = 16  # ~60 frames per second


class Advance(NamedTuple):
    position_ns: int
    stopped: bool  # reached the end of the range without looping


def advance(position_ns: int, elapsed_ns: int, speed: Fraction, reverse: bool,
            lo_ns: int, hi_ns: int, loop: bool) -> Advance:
    """The position after ``elapsed_ns`` of wall time, inside ``[lo_ns, hi_ns]``.

    Without ``loop`` playback stops at the end it runs into; with it, it wraps to the other
    end (keeping the overshoot, so the loop period is exact). A position outside the range
    first jumps to the range's start (its end when reversing).
    """
    if hi_ns <= lo_ns:
        return Advance(lo_ns, True)
    if not lo_ns <= position_ns <= hi_ns:
        position_ns = hi_ns if reverse else lo_ns
    delta = elapsed_ns * speed.numerator // speed.denominator
    span = hi_ns - lo_ns
    if not reverse:
        t = position_ns + delta
        if t <= hi_ns:
            return Advance(t, False)
        if not loop:
            return Advance(hi_ns, True)
        return Advance(lo_ns + (t - hi_ns) % span, False)
    t = position_ns - delta
    if t >= lo_ns:
        return Advance(t, False)
    if not loop:
        return Advance(lo_ns, True)
    return Advance(hi_ns - (lo_ns - t) % span, False)


def step_stamp(stamp_arrays: Iterable[np.ndarray], t_ns: int, forward: bool) -> int | None:
    """The nearest message stamp strictly after (``forward``) or before ``t_ns`` over all
    the given sorted arrays, or None if there is none."""
    best: int | None = None
    for stamps in stamp_arrays:
        if len(stamps) == 0:
            continue
        if forward:
            i = int(np.searchsorted(stamps, t_ns, side='right'))
            if i < len(stamps):
                cand = int(stamps[i])
                best = cand if best is None else min(best, cand)
        else:
            i = int(np.searchsorted(stamps, t_ns, side='left')) - 1
            if i >= 0:
                cand = int(stamps[i])
                best = cand if best is None else max(best, cand)
    return best


def speed_text(speed: Fraction, reverse: bool) -> str:
    """``'>> 4x'``, ``'<< 1/2x'``: rqt_bag's way of showing speed and direction."""
    arrow = '<<' if reverse else '>>'
    value = f'{speed.numerator}' if speed.denominator == 1 else f'1/{speed.denominator}'
    return f'{arrow} {value}x'


class PlaybackController(QObject):
    """Owns the playhead time and plays it forward or backward with a QTimer.

    ``positionChanged(int ns)`` fires on every move (user or playback); ``stateChanged()``
    when playing, speed, direction or looping change.
    """

    positionChanged = Signal(object)
    stateChanged = Signal()

    def __init__(self, *, clock: Callable[[], int] = time.monotonic_ns,
                 interval_ms: int = DEFAULT_INTERVAL_MS, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self._clock = clock
        self._timer = QTimer(self)
        self._timer.setInterval(interval_ms)
        self._timer.timeout.connect(self.tick)
        self._bounds = (0, 0)
        self._position = 0
        self._speed_index = SPEEDS.index(Fraction(1))
        self._reverse = False
        self._loop = False
        self._loop_range: tuple[int, int] | None = None
        self._last_tick: int | None = None
        self._stamps: list[np.ndarray] = []

    # -- configuration ---------------------------------------------------------------------

    def set_bounds(self, start_ns: int, end_ns: int,
                   stamp_arrays: Iterable[np.ndarray] = ()) -> None:
        """A new bag: pause, move to its start; ``stamp_arrays`` are used for stepping."""
        self.pause()
        self._bounds = (int(start_ns), int(max(end_ns, start_ns)))
        self._stamps = list(stamp_arrays)
        self._loop_range = None
        self.set_position(self._bounds[0])

    @property
    def bounds(self) -> tuple[int, int]:
        return self._bounds

    @property
    def position_ns(self) -> int:
        return self._position

    @property
    def playing(self) -> bool:
        return self._timer.isActive()

    @property
    def speed(self) -> Fraction:
        return SPEEDS[self._speed_index]

    @property
    def reverse(self) -> bool:
        return self._reverse

    @property
    def loop(self) -> bool:
        return self._loop

    @property
    def loop_range(self) -> tuple[int, int] | None:
        return self._loop_range

    def status_text(self) -> str:
        return speed_text(self.speed, self._reverse) + (' (loop)' if self._loop else '')

    # -- user commands -----------------------------------------------------------------------

    def set_position(self, t_ns: int) -> None:
        t = min(max(int(t_ns), self._bounds[0]), self._bounds[1])
        if t != self._position:
            self._position = t
            self.positionChanged.emit(t)
        self._last_tick = self._clock() if self.playing else None

    def play(self) -> None:
        if self.playing:
            return
        lo, hi = self._active_range()
        at_end = self._position >= hi if not self._reverse else self._position <= lo
        if at_end and not self._loop:
            # Like a media player: play at the end starts over.
            self.set_position(hi if self._reverse else lo)
        self._last_tick = self._clock()
        self._timer.start()
        self.stateChanged.emit()

    def pause(self) -> None:
        if not self.playing:
            return
        self._timer.stop()
        self._last_tick = None
        self.stateChanged.emit()

    def toggle_play(self) -> None:
        self.pause() if self.playing else self.play()

    def set_speed(self, speed: Fraction) -> None:
        if speed not in SPEEDS:
            msg = f'speed must be one of {[str(s) for s in SPEEDS]}, got {speed}'
            raise ValueError(msg)
        self._speed_index = SPEEDS.index(speed)
        self.stateChanged.emit()

    def faster(self) -> None:
        self._speed_index = min(self._speed_index + 1, len(SPEEDS) - 1)
        self.stateChanged.emit()

    def slower(self) -> None:
        self._speed_index = max(self._speed_index - 1, 0)
        self.stateChanged.emit()

    def set_reverse(self, reverse: bool) -> None:
        self._reverse = bool(reverse)
        self.stateChanged.emit()

    def toggle_reverse(self) -> None:
        self.set_reverse(not self._reverse)

    def set_loop(self, loop: bool) -> None:
        self._loop = bool(loop)
        self.stateChanged.emit()

    def set_loop_range(self, span: tuple[int, int] | None) -> None:
        """Loop inside this range (the timeline's selection) instead of the whole bag."""
        self._loop_range = None if span is None or span[1] <= span[0] else (
            int(span[0]), int(span[1]))

    def to_start(self) -> None:
        self.set_position(self._bounds[0])

    def to_end(self) -> None:
        self.set_position(self._bounds[1])

    def step(self, forward: bool) -> None:
        """Jump to the next (previous) message of any topic; pauses playback."""
        self.pause()
        t = step_stamp(self._stamps, self._position, forward)
        if t is not None:
            self.set_position(t)

    # -- the timer ---------------------------------------------------------------------------

    def _active_range(self) -> tuple[int, int]:
        if self._loop and self._loop_range is not None:
            return self._loop_range
        return self._bounds

    def tick(self) -> None:
        """Advance by the wall time since the last tick (the QTimer calls this)."""
        if not self.playing:
            return
        if self._last_tick is None:
            self._last_tick = self._clock()
            return
        now = self._clock()
        elapsed, self._last_tick = now - self._last_tick, now
        lo, hi = self._active_range()
        result = advance(self._position, max(0, elapsed), self.speed, self._reverse, lo, hi,
                         self._loop)
        if result.position_ns != self._position:
            self._position = result.position_ns
            self.positionChanged.emit(result.position_ns)
        if result.stopped:
            self.pause()
