"""The episode splitter: which episode bag each received message goes to.

Episode splitting (:class:`EpisodeSplitter`) — the rule
    Inputs are :class:`Arrival` records in arrival order. "State" messages carry a header stamp
    (``stamp_ns`` is not None; a ``visualization_msgs/msg/MarkerArray``, such as the simulator's
    /arm/markers, the stamp of its first marker); /reward is one of them and its status
    ``vector.y == STATUS_START`` marks the first state of an episode. Every wait below ends at
    the latest ``grace_ns`` after the waiting message's ``arrival_ns``, on the clock the caller
    passes (``push(arrival, now_ns)``, :meth:`EpisodeSplitter.poll`). The recorder node uses the
    publishers' time up to which every dense topic has delivered, and lets a message's waits
    start no earlier than its own publication: however far the recorder or one topic lags, a
    wait then times out only when what it waits for was really not sent (or lost).

    1. A /reward message with status START and header stamp ``t`` (later than every earlier
       START) opens a new episode at ``t``. The episode open before it is "superseded".
    2. A state message belongs to the episode whose start is the latest start ``<=`` its stamp.
       Because the four state topics of a step arrive in any order, a state message whose stamp
       is newer than the newest /reward seen waits until /reward reaches its stamp (that
       /reward says whether the stamp starts an episode), at most ``grace_ns`` of arrival time.
       (Before the first /reward every state message waits, so a graph without /reward is
       recorded ``grace_ns`` late, but completely.)
       /clock (``rosgraph_msgs/msg/Clock``) counts as a state message stamped with the time it
       carries (``Arrival.stamp_from_clock``): the /clock of an episode's START state belongs
       to that episode, though the simulator publishes it before the START /reward.
    3. Messages without a stamp (commands, anything else) are placed by the publisher's
       **source timestamp** (``Arrival.source_ns``, rmw's ``MessageInfo``): such a message
       belongs to the episode whose START /reward was *published* last before it was. The
       simulator publishes an episode's START state after the previous episode's last state, a
       learner publishes the command for a state after receiving it, and a command is published
       before the state it causes: so a command for the last state of episode k is published
       before the START of k+1, and one for the START state of k+1 after it. Arrival order
       gives no such guarantee (the command and the START come from different publishers, on
       different connections: the old arrival rule put one command per episode boundary into
       the neighbouring bag about as often as not). A message published after the newest
       /reward seen (or before any /reward was seen) waits until a /reward published after it
       arrives (the /reward writer delivers in order, so every START published before it is
       known by then), at most ``grace_ns``. **Bound**: the rule is exact when the publishers'
       clocks agree to better than the time from a START's publication to the first command
       answering it, and from a command's publication to the simulator's next state: on one
       host (one system clock, the deployment here) always; across hosts, with clocks
       synchronised (NTP, PTP) to better than one network transit. A system clock stepped
       backwards during a run breaks it for the messages around the step. Without source
       timestamps (``source_ns`` None: callers that have none, the recorder on the events
       executor) a message without a stamp goes to the newest open episode when it arrives (+-1
       command at a boundary). /episode/events go to the open episode whose number
       (``"episode"``, matched with /reward ``vector.z``) they name; an event of an episode
       newer than any /reward seen waits for its START (at most ``grace_ns``); an event of an
       episode that is not open any more (e.g. transient-local history) is placed like a
       message without a stamp and does not close anything.
    4. An "end" event (``stamp_ns`` e) closes its episode as soon as every state topic (the
       ``state_topics`` given, default the contract's three, plus any other stamped topic seen,
       /clock and a MarkerArray topic included: if /clock's last one was lost, best effort, the
       grace period closes the episode; a sparse topic without a message at ``e`` holds it until
       its next message or the grace period) has delivered a stamp ``>= e`` (per-topic delivery
       is in order, so all of the episode's states have been seen) and, with source timestamps,
       every ``source_topics`` topic (default the commands) and every other topic placed into it
       by source time (rule 3) has delivered a message published after the next START, with none
       published before it still waiting (a silent one, e.g. no learner, is covered by the grace
       period); or ``grace_ns`` after the event arrived. A superseded episode without an end
       event closes ``grace_ns`` after the next START arrived.
    5. Messages arriving while no episode is open (before the first START, or between an end
       and the next START) wait: the next START takes them (except state messages stamped
       before it: they, and then everything else waiting, go to a *partial* episode opened for
       them); after ``grace_ns`` without a START they open a partial episode. A partial episode
       has no START (the recorder joined mid-episode, or the graph has no /reward at all: then
       the whole recording is one partial episode).
    6. A state message whose episode has already closed (it arrived more than ``grace_ns``
       late) goes to the next open episode and is counted as ``late_messages`` there. Nothing
       is ever dropped.

    The simulator must stamp the first state of an episode later than the last state of the
    previous one (rule 2 uses ``>=`` the START stamp).
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import NamedTuple

from idrrl_bags.inspector import Arrival, EpisodeEvent
from idrrl_bags.layout import (
    _INF,
    DEFAULT_GRACE_NS,
    DEFAULT_SOURCE_TOPICS,
    DEFAULT_STATE_TOPICS,
    END_REASON_NO_END_EVENT,
    END_REASON_RECORDING_STOPPED,
)
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.errors import RecordingError


class OpenEpisode(NamedTuple):
    number: int
    start_ns: int | None
    sim_episode: int | None
    partial: bool


class WriteMessage(NamedTuple):
    number: int
    arrival: Arrival


@dataclass(frozen=True)
class EpisodeSummary:
    """What the splitter knows about a closed episode (see the run index fields)."""

    number: int
    sim_episode: int | None
    partial: bool
    start_ns: int | None
    end_ns: int | None
    steps: int | None
    return_: float | None
    end_reason: str
    late_messages: int


class CloseEpisode(NamedTuple):
    number: int
    summary: EpisodeSummary


Action = OpenEpisode | WriteMessage | CloseEpisode


@dataclass
class _Episode:
    number: int
    start_ns: int | None
    sim_episode: int | None
    partial: bool
    start_key: int  # start stamp; a partial episode's first stamp (-1: before everything)
    end_event: EpisodeEvent | None = None
    end_arrival_ns: int | None = None
    superseded_at_ns: int | None = None
    steps: int = 0
    return_sum: float = 0.0
    last_reward_ns: int | None = None
    first_state_ns: int | None = None
    last_state_ns: int | None = None
    late: int = 0
    written: int = 0
    start_source_ns: int | None = None  # source timestamp of the START /reward
    headerless_topics: set[str] = field(default_factory=set)  # placed by source time


class EpisodeSplitter:
    """Decide which episode each message belongs to (the rule is in the module docstring).

    :meth:`push` takes one :class:`Arrival` and returns the actions to carry out, in order:
    :class:`OpenEpisode`, :class:`WriteMessage` (to an open episode), :class:`CloseEpisode`.
    :meth:`poll` applies the grace periods at a given arrival time (call it from a timer);
    :meth:`finish` writes everything still waiting and closes all episodes. Episode numbers
    start at ``first_number`` and increase by one per opened episode. ``state_topics`` and
    ``source_topics`` are the stamped and the unstamped topics an end waits for (rule 4).
    """

    def __init__(self, *, grace_ns: int = DEFAULT_GRACE_NS, first_number: int = 0,
                 reward_topic: str = interfaces.REWARD,
                 state_topics: Iterable[str] = DEFAULT_STATE_TOPICS,
                 source_topics: Iterable[str] = DEFAULT_SOURCE_TOPICS) -> None:
        if not isinstance(grace_ns, int) or grace_ns < 0:
            msg = f'grace_ns must be an int >= 0, got {grace_ns!r}'
            raise RecordingError(msg)
        self.grace_ns = grace_ns
        self.reward_topic = reward_topic
        self.state_topics = frozenset(state_topics)
        self.source_topics = frozenset(source_topics)
        self._next_number = first_number
        self._open: list[_Episode] = []          # open episodes, oldest first
        self._starts: list[int] = []             # start keys of all episodes, ascending
        self._start_numbers: list[int] = []
        self._closed_numbers: set[int] = set()
        self._future: list[Arrival] = []         # state messages newer than the newest /reward
        # Smallest stamp / arrival in _future, and smallest source / arrival in _unordered: the
        # per-message checks stay O(1) while many messages wait (a recorder behind under load
        # holds thousands; scanning them for every message made it slower still).
        self._future_min = _INF
        self._future_first = _INF
        self._unordered_min = _INF
        self._unordered_first = _INF
        self._held: list[Arrival] = []           # 'start' events of episodes not opened yet
        self._unordered: list[Arrival] = []      # headerless, newer than the newest /reward
        self._start_sources: list[int] = []      # START /reward source timestamps, ascending
        self._start_source_numbers: list[int] = []
        self._reward_source_max: int | None = None
        self._headerless_source_max: dict[str, int] = {}
        self._gap: list[Arrival] = []            # arrivals while no episode was open
        self._topic_max: dict[str, int] = {}
        self._reward_max: int | None = None
        self._latest_start: int | None = None
        self._max_sim: int | None = None
        self._finished = False

    # -- public ------------------------------------------------------------------------------

    @property
    def open_numbers(self) -> tuple[int, ...]:
        return tuple(ep.number for ep in self._open)

    @property
    def waiting(self) -> int:
        """Messages not yet assigned (waiting for /reward, a START or a grace period)."""
        return len(self._future) + len(self._held) + len(self._gap) + len(self._unordered)

    def push(self, arrival: Arrival, now_ns: int | None = None) -> list[Action]:
        """Take one arrival. Its ``arrival_ns`` is when its own waits start; ``now_ns`` (default
        the same) is the splitter's clock for everything else (:meth:`poll`)."""
        if self._finished:
            msg = 'EpisodeSplitter.push after finish()'
            raise RecordingError(msg)
        acts: list[Action] = []
        now = arrival.arrival_ns if now_ns is None else now_ns
        stamp = arrival.stamp_ns
        if stamp is not None:
            self._topic_max[arrival.topic] = max(self._topic_max.get(arrival.topic, stamp), stamp)
        if arrival.topic == self.reward_topic and stamp is not None:
            self._reward_max = stamp if self._reward_max is None else max(self._reward_max, stamp)
            if arrival.source_ns is not None:
                self._reward_source_max = (arrival.source_ns if self._reward_source_max is None
                                           else max(self._reward_source_max, arrival.source_ns))
            if arrival.sim_episode is not None:
                self._max_sim = (arrival.sim_episode if self._max_sim is None
                                 else max(self._max_sim, arrival.sim_episode))
            if arrival.status == interfaces.STATUS_START and (
                    self._latest_start is None or stamp > self._latest_start):
                acts += self._open_started(arrival, now)
            else:
                acts += self._place_stamped(arrival, now)
            acts += self._release_future(now, expired_only=False)
            acts += self._release_held(now, expired_only=False)
            acts += self._release_unordered(now, expired_only=False)
        elif stamp is not None:
            if self._reward_max is None or stamp > self._reward_max:
                self._future.append(arrival)
                self._future_min = min(self._future_min, stamp)
                self._future_first = min(self._future_first, arrival.arrival_ns)
            else:
                acts += self._place_stamped(arrival, now)
        elif arrival.event is not None:
            acts += self._place_event(arrival, now)
        elif arrival.source_ns is not None:
            source = arrival.source_ns
            self._headerless_source_max[arrival.topic] = max(
                self._headerless_source_max.get(arrival.topic, source), source)
            if self._reward_source_max is None or source >= self._reward_source_max:
                # A START published before this message may still be on its way (another
                # publisher, another connection): wait for a /reward published after it.
                self._unordered.append(arrival)
                self._unordered_min = min(self._unordered_min, source)
                self._unordered_first = min(self._unordered_first, arrival.arrival_ns)
            else:
                acts += self._place_headerless(arrival, now)
        else:
            acts += self._place_headerless(arrival, now)
        acts += self.poll(now)
        return acts

    def poll(self, now_ns: int) -> list[Action]:
        """Apply the grace periods that have run out at arrival time ``now_ns``."""
        acts: list[Action] = []
        acts += self._release_future(now_ns, expired_only=True)
        acts += self._release_held(now_ns, expired_only=True)
        acts += self._release_unordered(now_ns, expired_only=True)
        if self._gap and not self._open and now_ns - self._gap[0].arrival_ns >= self.grace_ns:
            acts += self._open_partial_for_gap(now_ns)
        acts += self._close_ready(now_ns)
        return acts

    def finish(self) -> list[Action]:
        """Place everything still waiting, then close every open episode."""
        if self._finished:
            return []
        acts: list[Action] = []
        far = 2**63
        acts += self._release_future(far, expired_only=False, force=True)
        acts += self._release_held(far, expired_only=False, force=True)
        acts += self._release_unordered(far, expired_only=False, force=True)
        if self._gap:
            acts += self._open_partial_for_gap(far)
        for ep in list(self._open):
            reason = (ep.end_event.reason or 'unknown') if ep.end_event is not None else (
                END_REASON_RECORDING_STOPPED)
            acts.append(self._close(ep, reason))
        self._finished = True
        return acts

    # -- opening -----------------------------------------------------------------------------

    def _new_episode(self, start_ns: int | None, sim: int | None, partial: bool,
                     start_key: int) -> tuple[_Episode, OpenEpisode]:
        ep = _Episode(self._next_number, start_ns, sim, partial, start_key)
        self._next_number += 1
        pos = bisect.bisect_right(self._starts, start_key)
        self._starts.insert(pos, start_key)
        self._start_numbers.insert(pos, ep.number)
        self._open.append(ep)
        self._open.sort(key=lambda e: (e.start_key, e.number))
        return ep, OpenEpisode(ep.number, start_ns, sim, partial)

    def _open_started(self, start: Arrival, now: int) -> list[Action]:
        assert start.stamp_ns is not None  # guaranteed by push()
        t = start.stamp_ns
        acts: list[Action] = []
        gap, self._gap = self._gap, []
        # Before the first START, states stamped earlier belong to the episode the recorder
        # joined in the middle of: a partial one. Later, such states are late ones (rule 6).
        needs_partial = self._latest_start is None and any(
            a.stamp_ns is not None and a.stamp_ns < t for a in [*gap, *self._future])
        partial = None
        if needs_partial:
            # The first episode owns every stamp before the first START.
            key = -1 if not self._starts else min(
                a.stamp_ns for a in [*gap, *self._future] if a.stamp_ns is not None)
            sims = [a.sim_episode for a in gap if a.sim_episode is not None]
            partial, opened = self._new_episode(None, sims[-1] if sims else None, True, key)
            acts.append(opened)
        for ep in self._open:
            if ep.superseded_at_ns is None:
                ep.superseded_at_ns = start.arrival_ns
        self._latest_start = t
        ep, opened = self._new_episode(t, start.sim_episode, False, t)
        acts.append(opened)
        if start.source_ns is not None:
            ep.start_source_ns = start.source_ns
            pos = bisect.bisect_right(self._start_sources, start.source_ns)
            self._start_sources.insert(pos, start.source_ns)
            self._start_source_numbers.insert(pos, ep.number)
        if partial is not None:
            partial.superseded_at_ns = start.arrival_ns
        acts += self._place_stamped(start, now)
        for a in gap:
            if a.stamp_ns is not None:
                acts += self._place_stamped(a, now)
            else:
                # Arrived before this START: with a partial episode it was "the running one".
                acts.append(self._write(partial if partial is not None else ep, a))
        return acts

    def _open_partial_for_gap(self, now: int) -> list[Action]:
        gap, self._gap = self._gap, []
        stamps = [a.stamp_ns for a in gap if a.stamp_ns is not None]
        sims = [a.sim_episode for a in gap if a.sim_episode is not None]
        if not self._starts:
            key = -1  # the first episode owns every stamp before the first START
        elif stamps:
            key = min(stamps)
        else:
            key = self._starts[-1]
        ep, opened = self._new_episode(None, sims[-1] if sims else None, True, key)
        acts: list[Action] = [opened]
        for a in gap:
            acts.append(self._write(ep, a))
        return acts

    # -- placing -----------------------------------------------------------------------------

    def _write(self, ep: _Episode, a: Arrival, late: bool = False) -> WriteMessage:
        if a.stamp_ns is not None:
            ep.first_state_ns = (a.stamp_ns if ep.first_state_ns is None
                                 else min(ep.first_state_ns, a.stamp_ns))
            ep.last_state_ns = (a.stamp_ns if ep.last_state_ns is None
                                else max(ep.last_state_ns, a.stamp_ns))
        if a.topic == self.reward_topic and a.status is not None:
            if ep.sim_episode is None and a.sim_episode is not None:
                ep.sim_episode = a.sim_episode
            # In lockstep the sim re-publishes a state with the same stamp: count it once.
            fresh = a.stamp_ns is not None and (
                ep.last_reward_ns is None or a.stamp_ns > ep.last_reward_ns)
            if fresh:
                ep.last_reward_ns = a.stamp_ns
            if a.status != interfaces.STATUS_START and fresh:
                ep.steps += 1
                ep.return_sum += a.reward or 0.0
        if late:
            ep.late += 1
        ep.written += 1
        return WriteMessage(ep.number, a)

    def _place_stamped(self, a: Arrival, now: int) -> list[Action]:
        assert a.stamp_ns is not None
        if not self._open:
            self._gap.append(a)
            return []
        pos = bisect.bisect_right(self._starts, a.stamp_ns) - 1
        owner = self._start_numbers[pos] if pos >= 0 else None
        for ep in self._open:
            if ep.number == owner:
                return [self._write(ep, a)]
        # Its episode is closed (or was never opened): the next open one takes it, as late.
        later = [ep for ep in self._open if ep.start_key > a.stamp_ns]
        return [self._write(later[0] if later else self._open[-1], a, late=True)]

    def _place_headerless(self, a: Arrival, now: int) -> list[Action]:
        if a.source_ns is not None and self._start_sources:
            return self._place_by_source(a)
        if not self._open:
            self._gap.append(a)
            return []
        return [self._write(self._open[-1], a)]

    def _place_by_source(self, a: Arrival) -> list[Action]:
        """Rule 3: the episode whose START /reward was published last before ``a`` was."""
        assert a.source_ns is not None
        pos = bisect.bisect_right(self._start_sources, a.source_ns) - 1
        if pos < 0:
            # Published before the first START seen: the episode the recorder joined (a
            # partial one, if one is open), else as if no source time were known.
            first = self._start_source_numbers[0]
            partial = [ep for ep in self._open if ep.partial and ep.number < first]
            if partial:
                return [self._write(partial[-1], a)]
            if not self._open:
                self._gap.append(a)
                return []
            return [self._write(self._open[0], a)]
        owner = self._start_source_numbers[pos]
        for ep in self._open:
            if ep.number == owner:
                if a.event is None:  # an event placed here is an old one: never waited for
                    ep.headerless_topics.add(a.topic)
                return [self._write(ep, a)]
        # Its episode has closed (it came more than grace_ns late): the next one takes it.
        if not self._open:
            self._gap.append(a)
            return []
        later = [ep for ep in self._open if ep.number > owner]
        return [self._write(later[0] if later else self._open[-1], a, late=True)]

    def _find_sim(self, sim: int | None) -> _Episode | None:
        if sim is None:
            return None
        for ep in reversed(self._open):
            if ep.sim_episode == sim:
                return ep
        return None

    def _place_event(self, a: Arrival, now: int) -> list[Action]:
        ev = a.event
        assert ev is not None
        target = self._find_sim(ev.episode)
        if target is not None:
            return [self._deliver_event(target, a, now)]
        if ev.episode is not None and (self._max_sim is None or ev.episode > self._max_sim):
            # An event of an episode whose START has not arrived yet: wait for it.
            self._held.append(a)
            return []
        # An event of an episode that is not open (e.g. transient-local history): record it.
        return self._place_headerless(a, now)

    def _deliver_event(self, target: _Episode, a: Arrival, now: int) -> WriteMessage:
        assert a.event is not None
        if a.event.event == 'end':
            target.end_event = a.event
            target.end_arrival_ns = a.arrival_ns
        return self._write(target, a)

    def _release_future(self, now: int, *, expired_only: bool,
                        force: bool = False) -> list[Action]:
        if not self._future:
            return []
        reached_any = (not expired_only and self._reward_max is not None
                       and self._future_min <= self._reward_max)
        if not (force or reached_any or now - self._future_first >= self.grace_ns):
            return []  # nothing can be released: O(1)
        keep: list[Arrival] = []
        ready: list[Arrival] = []
        for a in self._future:
            assert a.stamp_ns is not None
            reached = self._reward_max is not None and a.stamp_ns <= self._reward_max
            expired = now - a.arrival_ns >= self.grace_ns
            if force or expired or (reached and not expired_only):
                ready.append(a)
            else:
                keep.append(a)
        self._future = keep
        self._future_min = min((a.stamp_ns for a in keep if a.stamp_ns is not None),
                               default=_INF)
        self._future_first = min((a.arrival_ns for a in keep), default=_INF)
        acts: list[Action] = []
        for a in ready:
            acts += self._place_stamped(a, now)
        return acts

    def _release_held(self, now: int, *, expired_only: bool,
                      force: bool = False) -> list[Action]:
        if not self._held:
            return []
        keep: list[Arrival] = []
        acts: list[Action] = []
        for a in self._held:
            ev = a.event
            assert ev is not None and ev.episode is not None
            target = self._find_sim(ev.episode)
            passed = self._max_sim is not None and ev.episode <= self._max_sim
            expired = now - a.arrival_ns >= self.grace_ns
            if target is not None:
                acts.append(self._deliver_event(target, a, now))
            elif force or expired or (passed and not expired_only):
                acts += self._place_headerless(a, now)
            else:
                keep.append(a)
        self._held = keep
        return acts

    def _release_unordered(self, now: int, *, expired_only: bool,
                           force: bool = False) -> list[Action]:
        if not self._unordered:
            return []
        newest = self._reward_source_max
        ordered_any = not expired_only and newest is not None and self._unordered_min < newest
        if not (force or ordered_any or now - self._unordered_first >= self.grace_ns):
            return []  # nothing can be released: O(1)
        keep: list[Arrival] = []
        ready: list[Arrival] = []
        for a in self._unordered:
            assert a.source_ns is not None
            ordered = newest is not None and a.source_ns < newest
            expired = now - a.arrival_ns >= self.grace_ns
            if force or expired or (ordered and not expired_only):
                ready.append(a)
            else:
                keep.append(a)
        self._unordered = keep
        self._unordered_min = min((a.source_ns for a in keep if a.source_ns is not None),
                                  default=_INF)
        self._unordered_first = min((a.arrival_ns for a in keep), default=_INF)
        acts: list[Action] = []
        for a in ready:
            acts += self._place_headerless(a, now)
        return acts

    # -- closing -----------------------------------------------------------------------------

    def _states_complete(self, end_ns: int) -> bool:
        if self._future_min <= end_ns:  # a state of the episode still waits for its /reward
            return False
        # A state topic not heard from yet is incomplete (the grace period covers a silent one).
        topics = self.state_topics | self._topic_max.keys()
        return all(self._topic_max.get(t, -1) >= end_ns for t in topics)

    def _headerless_complete(self, ep: _Episode) -> bool:
        """Rule 4: every source topic, and every topic placed into ``ep`` by source time, has
        delivered a message published after the next START (per-topic delivery is in order:
        nothing of ``ep`` is still on its way), and none published before it is waiting."""
        if ep.start_source_ns is None:
            return True  # no source timestamps: arrival order, nothing to wait for
        pos = bisect.bisect_right(self._start_sources, ep.start_source_ns)
        if pos >= len(self._start_sources):
            return False  # the next START has not arrived: more of ep's may still come
        boundary = self._start_sources[pos]
        if self._unordered_min < boundary:
            return False
        return all(self._headerless_source_max.get(t, -1) >= boundary
                   for t in self.source_topics | ep.headerless_topics)

    def _close_ready(self, now: int) -> list[Action]:
        acts: list[Action] = []
        for ep in list(self._open):
            if ep.end_event is not None:
                end = ep.end_event.stamp_ns
                assert ep.end_arrival_ns is not None
                if ((end is not None and self._states_complete(end)
                     and self._headerless_complete(ep))
                        or now - ep.end_arrival_ns >= self.grace_ns):
                    acts.append(self._close(ep, ep.end_event.reason or 'unknown'))
            elif ep.superseded_at_ns is not None and now - ep.superseded_at_ns >= self.grace_ns:
                acts.append(self._close(ep, END_REASON_NO_END_EVENT))
        return acts

    def _close(self, ep: _Episode, reason: str) -> CloseEpisode:
        self._open.remove(ep)
        self._closed_numbers.add(ep.number)
        ev = ep.end_event
        end_ns = ev.stamp_ns if ev is not None and ev.stamp_ns is not None else ep.last_state_ns
        # Without an end event, count from /reward; with no /reward either, nothing is known.
        counted = ep.last_reward_ns is not None
        steps = ev.steps if ev is not None and ev.steps is not None else (
            ep.steps if counted else None)
        ret = ev.return_ if ev is not None and ev.return_ is not None else (
            ep.return_sum if counted else None)
        start = ep.start_ns if not ep.partial else ep.first_state_ns
        summary = EpisodeSummary(ep.number, ep.sim_episode, ep.partial, start, end_ns, steps,
                                 ret, reason, ep.late)
        return CloseEpisode(ep.number, summary)
