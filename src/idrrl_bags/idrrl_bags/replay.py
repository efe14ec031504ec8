"""Offline replay of recorded bags, the pure part of ``idrrl-replay``: inputs, plan, timing.

Pure: no rclpy. :mod:`idrrl_bags.replay_node` publishes what :class:`Player` hands it; tests drive
the player with a fake clock.

Timeline (:func:`make_plan`)
    The bags play one after another on one timeline: bag ``i`` occupies the positions
    ``[p_i, p_i + d_i]``, where ``d_i`` is the span of its log times (first to last message)
    and ``p_{i+1} = p_i + d_i`` -- the time between two bags is not waited (episodes of a run
    follow each other within milliseconds anyway), and a bag without messages takes no time.
    A message at log time ``t`` of bag ``i`` sits at position ``p_i + (t - first_i)``. (Jazzy's
    ``ros2 bag play`` with several ``-i`` bags merges them by time instead; for the episodes of
    one run, which follow each other, the two agree up to the dropped gaps.)
    ``start_offset`` and ``duration`` cut the window ``[offset, offset + duration]`` (both ends
    included) out of this timeline; a message exactly at the window's end is played. Within a
    bag messages play in log-time order (ties in file order).

Timing (:class:`Player`)
    Wall time comes from a monotonic clock (injected; ``time.monotonic_ns`` by default). The
    playback position advances ``rate`` times as fast as the wall clock; a message at window
    position ``q`` is published once the position reaches ``q``, never earlier (it may be a
    little later: the waiting is a condition-variable timeout). Position 0 of a pass is the
    moment its first message has been read (so the time to open a bag is not taken from the
    first messages' spacing); a pass that begins paused stays at 0. Pausing freezes the position;
    resuming continues from it, so the spacing of the messages is kept across a pause. With
    ``loop`` the window plays again from its start, immediately after its last message.
    With ``clock_hz > 0`` the player also publishes the bag time of the current position
    (``/clock``, sim time for nodes with ``use_sim_time``) every ``1 / clock_hz`` s of wall
    time, also while paused (frozen), starting before the first message; the bags' own
    ``/clock`` topic, if recorded, is a topic like any other (filter it out with ``topics``).
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

from idrrl_bags.errors import ReplayError
from idrrl_bags.reader import BagSource, BagTopic, messages
from idrrl_interfaces.qos import ReplayQos

DEFAULT_CLOCK_HZ = 40.0
# Longest single wait: a paused player without /clock still re-checks its control this often.
MAX_WAIT_S = 0.5


# --------------------------------------------------------------------------------------------
# The plan
# --------------------------------------------------------------------------------------------

def _check_int(name: str, value: object, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        msg = f'{name} must be an int >= {minimum} (nanoseconds), got {value!r}'
        raise ReplayError(msg)


@dataclass(frozen=True)
class ReplayOptions:
    """How to play; the command-line options of ``idrrl-replay`` (times in nanoseconds)."""

    rate: float = 1.0
    """Playback speed: 2.0 plays twice as fast."""
    loop: bool = False
    """Play the window again and again until stopped."""
    topics: tuple[str, ...] = ()
    """Play only these topics; empty: all. A name no bag has is an error."""
    start_offset_ns: int = 0
    """Start this far into the timeline."""
    duration_ns: int | None = None
    """Play this much of the timeline from the offset; None: to the end."""
    start_paused: bool = False
    """Start paused (resume through the player's control). Applied where the control is
    made: a :class:`Player` given a control uses it as it is (so that a resume that comes
    before the player runs is not undone)."""
    clock_hz: float = 0.0
    """Publish the bag time at this rate (wall time); 0: no clock."""
    delay_ns: int = 0
    """Wait this long (wall time) before playing."""

    def __post_init__(self) -> None:
        if (isinstance(self.rate, bool) or not isinstance(self.rate, int | float)
                or not math.isfinite(self.rate) or self.rate <= 0):
            msg = f'rate must be a finite number > 0, got {self.rate!r}'
            raise ReplayError(msg)
        if (isinstance(self.clock_hz, bool) or not isinstance(self.clock_hz, int | float)
                or not math.isfinite(self.clock_hz) or self.clock_hz < 0):
            msg = f'clock rate must be a finite number >= 0 Hz (0: off), got {self.clock_hz!r}'
            raise ReplayError(msg)
        _check_int('start_offset_ns', self.start_offset_ns, 0)
        _check_int('delay_ns', self.delay_ns, 0)
        if self.duration_ns is not None:
            _check_int('duration_ns', self.duration_ns, 1)
        if not all(isinstance(t, str) and t for t in self.topics):
            msg = f'topics must be topic names, got {self.topics!r}'
            raise ReplayError(msg)


class Segment(NamedTuple):
    """The part ``[begin_ns, end_ns]`` (log times, inclusive) of one bag to play, starting at
    window position ``position_ns``."""

    source: BagSource
    begin_ns: int
    end_ns: int
    position_ns: int


@dataclass(frozen=True)
class ReplayPlan:
    """What to play: the bag segments of the window, the topics, the window's length."""

    segments: tuple[Segment, ...]
    topics: Mapping[str, BagTopic]
    duration_ns: int

    def bag_time(self, position_ns: int) -> int:
        """The bag (log) time at a window position: what ``/clock`` publishes."""
        if not self.segments:
            return 0
        current = self.segments[0]
        for seg in self.segments:
            if seg.position_ns <= position_ns:
                current = seg
        offset = min(max(position_ns - current.position_ns, 0),
                     current.end_ns - current.begin_ns)
        return current.begin_ns + offset


def make_plan(sources: Sequence[BagSource], options: ReplayOptions) -> ReplayPlan:
    """The window of the bags' timeline to play (rules in the module docstring).

    Raises:
        ReplayError: No messages, an unknown topic in ``options.topics``, a type conflict
            between bags, or a start offset past the end.
    """
    topics: dict[str, BagTopic] = {}
    for src in sources:
        for t in src.topics.values():
            known = topics.get(t.name)
            if known is None:
                topics[t.name] = t
                continue
            if known.type_name != t.type_name:
                msg = (f'topic {t.name!r} is {known.type_name!r} in one bag and '
                       f'{t.type_name!r} in {src.path}')
                raise ReplayError(msg)
            # One publisher for all bags: the weaker guarantees of the two.
            qos = ReplayQos(known.qos.reliable and t.qos.reliable,
                            known.qos.transient_local and t.qos.transient_local,
                            max(known.qos.depth, t.qos.depth),
                            known.qos.keep_all or t.qos.keep_all)
            topics[t.name] = BagTopic(t.name, t.type_name, qos,
                                      known.message_count + t.message_count)
    if options.topics:
        unknown = sorted(set(options.topics) - set(topics))
        if unknown:
            msg = (f'topic(s) {", ".join(unknown)} are in none of the bags; the bags have '
                   f'{", ".join(sorted(topics)) or "no topics"}')
            raise ReplayError(msg)
        topics = {name: topics[name] for name in sorted(set(options.topics))}
    filled = [s for s in sources if s.message_count > 0]
    if not filled:
        msg = f'nothing to play: the bag(s) {", ".join(str(s.path) for s in sources)} are empty'
        raise ReplayError(msg)
    total = sum(s.duration_ns for s in filled)
    begin = options.start_offset_ns
    if begin > total:
        msg = (f'start offset {begin / 1e9:g} s is past the end of the bags '
               f'({total / 1e9:g} s of log time)')
        raise ReplayError(msg)
    end = total if options.duration_ns is None else min(total, begin + options.duration_ns)
    segments: list[Segment] = []
    position = 0
    for src in filled:
        lo, hi = max(begin, position), min(end, position + src.duration_ns)
        if lo <= hi:
            segments.append(Segment(src, src.start_ns + lo - position,
                                    src.start_ns + hi - position, lo - begin))
        position += src.duration_ns
    return ReplayPlan(tuple(segments), topics, end - begin)


class Played(NamedTuple):
    """One message to publish: window position, bag (log) time, topic, CDR bytes."""

    position_ns: int
    bag_time_ns: int
    topic: str
    data: bytes


def iter_plan(plan: ReplayPlan) -> Iterator[Played]:
    """The plan's messages in play order, read lazily bag by bag (:class:`ReplayError`)."""
    for seg in plan.segments:
        yield from _iter_segment(plan, seg)


def _iter_segment(plan: ReplayPlan, seg: Segment) -> Iterator[Played]:
    for m in messages(seg.source, plan.topics, seg.begin_ns, seg.end_ns):
        yield Played(seg.position_ns + m.log_time_ns - seg.begin_ns, m.log_time_ns, m.topic,
                     m.data)


# --------------------------------------------------------------------------------------------
# Control and playing
# --------------------------------------------------------------------------------------------

class PlaybackControl:
    """Pause, resume and stop, from any thread (services, stdin); the player waits on it."""

    def __init__(self, *, paused: bool = False) -> None:
        self._cond = threading.Condition()
        self._paused = paused
        self._stopped = False
        self._version = 0

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def stopped(self) -> bool:
        return self._stopped

    def _set(self, *, paused: bool | None = None, stopped: bool | None = None) -> None:
        with self._cond:
            if paused is not None:
                self._paused = paused
            if stopped is not None:
                self._stopped = stopped
            self._version += 1
            self._cond.notify_all()

    def pause(self) -> None:
        self._set(paused=True)

    def resume(self) -> None:
        self._set(paused=False)

    def toggle(self) -> bool:
        """Pause if playing, resume if paused; returns whether it is paused now."""
        with self._cond:
            self._paused = not self._paused
            self._version += 1
            self._cond.notify_all()
            return self._paused

    def stop(self) -> None:
        self._set(stopped=True)

    def wait(self, timeout_s: float) -> None:
        """Block up to ``timeout_s`` seconds, or until pause/resume/stop is called."""
        with self._cond:
            version = self._version
            self._cond.wait_for(lambda: self._version != version, timeout=max(timeout_s, 0.0))

    def command(self, text: str) -> str:
        """Apply a text command (stdin): '' or 'toggle', 'pause'/'p', 'resume'/'r',
        'stop'/'quit'/'q'; returns what happened."""
        word = text.strip().lower()
        if word in ('', 'toggle', 't', ' '):
            return 'paused' if self.toggle() else 'playing'
        if word in ('pause', 'p'):
            self.pause()
            return 'paused'
        if word in ('resume', 'r', 'play'):
            self.resume()
            return 'playing'
        if word in ('stop', 'quit', 'q'):
            self.stop()
            return 'stopping'
        return (f'unknown command {word!r}: Enter or "toggle", "pause", "resume", "quit"')


@dataclass
class PlaybackStats:
    """What a :meth:`Player.run` published."""

    published: Counter[str] = field(default_factory=Counter)
    clock_ticks: int = 0
    loops: int = 0
    """Complete passes over the window."""
    interrupted: bool = False
    """Stopped through the control before the end."""
    start_ns: int | None = None
    """Monotonic time at which the first pass was at position 0: a message at position q
    is released at ``start_ns + q / rate`` or later (plus pauses, and loops' durations)."""
    first_publish_ns: int | None = None
    last_publish_ns: int | None = None
    """Monotonic times at which the first and the last message were released (just before
    the publish call)."""

    @property
    def messages(self) -> int:
        return sum(self.published.values())


class Player:
    """Publishes a plan's messages on time (rules in the module docstring).

    Args:
        plan: What to play.
        options: How (rate, loop, start paused, clock rate, delay).
        publish: ``publish(topic, cdr_bytes)``.
        publish_clock: ``publish_clock(bag_time_ns)``; needed when ``options.clock_hz > 0``.
        control: Pause/resume/stop; None: a new one, paused if ``options.start_paused``.
        clock: Monotonic wall time in ns.
        wait: ``wait(timeout_s)`` blocks up to that long (or until the control changes); by
            default ``control.wait``. A test passes a fake that advances ``clock``.
        on_publish: Called as ``on_publish(played, wall_ns)`` after each message, with the
            monotonic time at which it was released (just before the publish call).
        messages: The message source (default :func:`iter_plan`).
    """

    def __init__(self, plan: ReplayPlan, options: ReplayOptions,
                 publish: Callable[[str, bytes], None], *,
                 publish_clock: Callable[[int], None] | None = None,
                 control: PlaybackControl | None = None,
                 clock: Callable[[], int] = time.monotonic_ns,
                 wait: Callable[[float], None] | None = None,
                 on_publish: Callable[[Played, int], None] | None = None,
                 messages: Callable[[ReplayPlan], Iterable[Played]] = iter_plan) -> None:
        if options.clock_hz > 0 and publish_clock is None:
            msg = 'options.clock_hz > 0 needs a publish_clock callback'
            raise ReplayError(msg)
        self.plan = plan
        self.options = options
        self.control = (control if control is not None
                        else PlaybackControl(paused=options.start_paused))
        self._publish = publish
        self._publish_clock = publish_clock
        self._clock = clock
        self._wait = wait if wait is not None else self.control.wait
        self._on_publish = on_publish
        self._messages = messages
        self._period_ns = (round(1e9 / options.clock_hz) if options.clock_hz > 0 else 0)
        self._next_tick_ns = 0
        self._base_wall = 0
        self._base_pos = 0
        self._frozen: int | None = None
        self._holding = False
        self.stats = PlaybackStats()

    # -- the position --------------------------------------------------------------------------

    def position_ns(self, now_ns: int) -> int:
        """The window position at wall time ``now_ns`` (frozen while paused)."""
        if self._frozen is not None:
            return self._frozen
        if self._holding:
            return self._base_pos
        return self._base_pos + int((now_ns - self._base_wall) * self.options.rate)

    def _anchor(self, now_ns: int, position_ns: int) -> None:
        self._base_wall, self._base_pos = now_ns, position_ns

    def _tick(self, now_ns: int) -> int | None:
        """Publish /clock if due; returns ns until the next tick (None without a clock)."""
        if not self._period_ns or self._publish_clock is None:
            return None
        if now_ns >= self._next_tick_ns:
            self._publish_clock(self.plan.bag_time(self.position_ns(now_ns)))
            self.stats.clock_ticks += 1
            # On the tick grid, but never a burst of ticks after a stall.
            self._next_tick_ns = max(self._next_tick_ns + self._period_ns,
                                     now_ns + self._period_ns // 2)
        return self._next_tick_ns - now_ns

    def _sleep(self, timeout_ns: int | None) -> None:
        limit = MAX_WAIT_S * 1e9
        self._wait(min(timeout_ns, limit) / 1e9 if timeout_ns is not None else MAX_WAIT_S)

    def _wait_until(self, target_pos: int) -> bool:
        """Wait until the position reaches ``target_pos``; False if stopped first. Handles
        pausing, resuming and the clock meanwhile."""
        control = self.control
        while True:
            if control.stopped:
                return False
            now = self._clock()
            if control.paused and self._frozen is None:
                self._frozen = self.position_ns(now)
            elif not control.paused and self._frozen is not None:
                self._anchor(now, self._frozen)
                self._frozen = None
            to_tick = self._tick(now)
            due: int | None = None
            if self._frozen is None:
                pos = self.position_ns(now)
                if pos >= target_pos:
                    return True
                due = max(1, math.ceil((target_pos - pos) / self.options.rate))
            waits = [t for t in (due, to_tick) if t is not None]
            self._sleep(min(waits) if waits else None)

    def _delay(self, delay_ns: int) -> bool:
        """Wait ``delay_ns`` of wall time at position 0 (the clock ticks); False if stopped."""
        self._holding = True
        try:
            deadline = self._clock() + delay_ns
            while not self.control.stopped:
                now = self._clock()
                if now >= deadline:
                    return True
                to_tick = self._tick(now)
                left = deadline - now
                self._sleep(min(left, to_tick) if to_tick is not None else left)
            return False
        finally:
            self._holding = False

    # -- playing -------------------------------------------------------------------------------

    def run(self, max_loops: int | None = None) -> PlaybackStats:
        """Play the plan (once, or ``max_loops`` / endlessly with ``loop``); returns the stats.

        ``max_loops`` bounds a looping run (None: until stopped); without ``loop`` it is 1.
        """
        stats = self.stats
        start = self._clock()
        self._anchor(start, 0)
        self._next_tick_ns = start
        if self.options.delay_ns and not self._delay(self.options.delay_ns):
            stats.interrupted = True
            return stats
        limit = max_loops if self.options.loop else 1
        while limit is None or stats.loops < limit:
            messages = iter(self._messages(self.plan))
            # Read the first message before the window's clock starts: opening a bag takes
            # time that must not be taken from the first messages' spacing.
            first = next(messages, None)
            now = self._clock()
            self._anchor(now, 0)
            if stats.start_ns is None:
                stats.start_ns = now
            # Paused at the start of a pass (start_paused, or paused at the end of the last):
            # frozen at the window's start, not wherever the position got to meanwhile.
            self._frozen = 0 if self.control.paused else None
            for played in itertools.chain([first] if first is not None else [], messages):
                if not self._wait_until(played.position_ns):
                    stats.interrupted = True
                    return stats
                wall = self._clock()
                self._publish(played.topic, played.data)
                stats.published[played.topic] += 1
                if stats.first_publish_ns is None:
                    stats.first_publish_ns = wall
                stats.last_publish_ns = wall
                if self._on_publish is not None:
                    self._on_publish(played, wall)
            # The window may end after its last message of the topics played.
            if not self._wait_until(self.plan.duration_ns):
                stats.interrupted = True
                return stats
            stats.loops += 1
        return stats
