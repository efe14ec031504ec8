"""What the episode splitter needs from a received message: :class:`Arrival` records built
by :class:`MessageInspector` from raw CDR (stamps, /reward status, /episode/events).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from idrrl_bags.layout import CLOCK_TYPE, MARKER_ARRAY_TYPE
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.cdr import (
    clock_time_ns,
    default_typestore,
    header_stamp_ns,
    marker_array_stamp_ns,
    read_string,
    read_vector3_stamped,
)
from idrrl_interfaces.errors import RecordingError


@dataclass(frozen=True)
class EpisodeEvent:
    """One /episode/events message (the JSON of the contract)."""

    event: str
    episode: int | None
    stamp_ns: int | None
    steps: int | None = None
    return_: float | None = None
    reason: str | None = None


def _optional_int(doc: Mapping[str, Any], key: str, minimum: int = 0) -> int | None:
    value = doc.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        msg = f'episode event field {key!r} must be an int >= {minimum}, got {value!r}'
        raise RecordingError(msg)
    return value


def parse_episode_event(text: str) -> EpisodeEvent:
    """Parse and check the JSON of an /episode/events message (:class:`RecordingError`)."""
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as err:
        msg = f'episode event is not JSON: {text[:80]!r}'
        raise RecordingError(msg) from err
    if not isinstance(doc, dict):
        msg = f'episode event must be a JSON object, got {type(doc).__name__}'
        raise RecordingError(msg)
    event = doc.get('event')
    if event not in ('start', 'end'):
        msg = f"episode event 'event' must be 'start' or 'end', got {event!r}"
        raise RecordingError(msg)
    ret = doc.get('return')
    if ret is not None:
        if isinstance(ret, bool) or not isinstance(ret, int | float) or not math.isfinite(ret):
            msg = f"episode event 'return' must be a finite number, got {ret!r}"
            raise RecordingError(msg)
        ret = float(ret)
    reason = doc.get('reason')
    if reason is not None and not isinstance(reason, str):
        msg = f"episode event 'reason' must be a string, got {reason!r}"
        raise RecordingError(msg)
    return EpisodeEvent(event, _optional_int(doc, 'episode'), _optional_int(doc, 'stamp_ns'),
                        _optional_int(doc, 'steps'), ret, reason)


class Arrival(NamedTuple):
    """One received message as the splitter sees it."""

    topic: str
    stamp_ns: int | None
    """Header stamp (sim time); None for a type without a header."""
    raw: bytes
    status: int | None = None
    """/reward ``vector.y`` (0..3) when valid, else None."""
    type_name: str = ''
    log_time_ns: int = 0
    """The recorder's clock at receipt; the recorder writes the message at the time its
    ``log_time`` parameter gives (recorder_node.py, "Bag time": by default the stamp)."""
    arrival_ns: int = 0
    """Monotonic arrival time; grace periods are measured in it."""
    sim_episode: int | None = None
    """/reward ``vector.z``: the simulator's episode number."""
    reward: float | None = None
    """/reward ``vector.x``."""
    event: EpisodeEvent | None = None
    """The parsed /episode/events message."""
    source_ns: int | None = None
    """The publisher's source timestamp (rmw ``MessageInfo['source_timestamp']``: the
    publishing host's system clock at publication), None if unknown. Orders messages without
    a stamp against the episode starts (rule 3)."""
    stamp_from_clock: bool = False
    """``stamp_ns`` is the time a ``rosgraph_msgs/msg/Clock`` carries, not a header stamp (the
    message is placed like a state, rule 2)."""


class MessageInspector:
    """Builds :class:`Arrival` records from raw CDR, reading only stamps, status and events.

    The written bytes stay the received ones; this reads a copy. Invalid content (non-finite
    reward, bad status, malformed event JSON, bad stamp) does not stop recording: the message
    is still recorded, only not used for splitting, and ``rejects[reason]`` counts it.
    """

    def __init__(self, typestore: Any = None, *, reward_topic: str = interfaces.REWARD,
                 events_topic: str = interfaces.EPISODE_EVENTS) -> None:
        self._typestore = typestore if typestore is not None else default_typestore()
        self.reward_topic = reward_topic
        self.events_topic = events_topic
        self._has_header: dict[str, bool] = {}
        self.rejects: Counter[str] = Counter()

    def is_stamped(self, type_name: str) -> bool:
        """Whether the messages of the type carry a stamp the splitter places them by: a
        header (:meth:`has_header`) or a MarkerArray's first marker header."""
        return type_name == MARKER_ARRAY_TYPE or self.has_header(type_name)

    def has_header(self, type_name: str) -> bool:
        """Whether the type's first field is a ``std_msgs/msg/Header`` (false if unknown)."""
        known = self._has_header.get(type_name)
        if known is None:
            try:
                fields = self._typestore.fielddefs[type_name][1]
            except KeyError:
                fields = []
            known = bool(fields) and fields[0][0] == 'header' and fields[0][1][1] == (
                'std_msgs/msg/Header')
            self._has_header[type_name] = known
        return known

    def arrival(self, topic: str, type_name: str, raw: bytes, *, log_time_ns: int,
                arrival_ns: int, source_ns: int | None = None) -> Arrival:
        stamp: int | None = None
        from_clock = False
        if self.has_header(type_name):
            try:
                stamp = header_stamp_ns(raw)
            except RecordingError:
                self.rejects['bad_header_stamp'] += 1
        elif type_name == CLOCK_TYPE:
            try:
                stamp = clock_time_ns(raw)  # builtin_interfaces/Time first, like a header
                from_clock = True
            except RecordingError:
                self.rejects['bad_clock_time'] += 1
        elif type_name == MARKER_ARRAY_TYPE:
            try:
                stamp = marker_array_stamp_ns(raw)  # None for an empty array: headerless
            except RecordingError:
                self.rejects['bad_marker_stamp'] += 1
        status = sim_episode = None
        reward = None
        event = None
        if (topic == self.reward_topic and stamp is not None
                and type_name == 'geometry_msgs/msg/Vector3Stamped'):
            status, sim_episode, reward = self._reward(raw)
        elif topic == self.events_topic and type_name == 'std_msgs/msg/String':
            event = self._event(raw)
        if source_ns is not None and (isinstance(source_ns, bool) or not isinstance(
                source_ns, int) or source_ns <= 0):
            self.rejects['bad_source_timestamp'] += 1
            source_ns = None  # rmw reports 0 when it has none: order by arrival then
        return Arrival(topic, stamp, raw, status, type_name, log_time_ns, arrival_ns,
                       sim_episode, reward, event, source_ns, from_clock)

    def _reward(self, raw: bytes) -> tuple[int | None, int | None, float | None]:
        try:
            _, x, y, z = read_vector3_stamped(raw)
        except RecordingError:
            self.rejects['undecodable_reward'] += 1
            return None, None, None
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            self.rejects['non_finite_reward'] += 1
            return None, None, None
        status = int(y) if y == int(y) and int(y) in (
            interfaces.STATUS_RUNNING, interfaces.STATUS_TERMINATED,
            interfaces.STATUS_TRUNCATED, interfaces.STATUS_START) else None
        if status is None:
            self.rejects['bad_reward_status'] += 1
        episode = int(z) if z == int(z) and z >= 0 else None
        if episode is None:
            self.rejects['bad_episode_number'] += 1
        return status, episode, x

    def _event(self, raw: bytes) -> EpisodeEvent | None:
        try:
            text = read_string(raw)
        except RecordingError:
            self.rejects['undecodable_episode_event'] += 1
            return None
        try:
            return parse_episode_event(text)
        except RecordingError:
            self.rejects['bad_episode_event'] += 1
        return None
