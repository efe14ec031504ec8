"""Episode bags: one rosbag2 bag per episode, the run index, salvage, and the episode splitter.

Pure: no rclpy. The recorder node (:mod:`arm_sim.recorder_node`) only feeds this module.

Layout of a run::

    <bags_root>/<run_id>/index.json          the run index (RunIndex), rewritten atomically
    <bags_root>/<run_id>/00000/metadata.yaml  rosbag2 metadata, version 9, written atomically
    <bags_root>/<run_id>/00000/00000_0.mcap   MCAP storage (profile ros2, chunked, indexed)
    <bags_root>/<run_id>/00001/...

Bags (:class:`EpisodeBagWriter`)
    rosbag2 format version 9 with MCAP storage, as ``ros2 bag record`` on Jazzy writes it: one
    schema per type (encoding ``ros2msg``, the full concatenated message definition generated
    by the rosbags ROS2_JAZZY typestore, so mcap-ros2-support can decode), one channel per topic
    (``cdr``; channel metadata ``offered_qos_profiles``, the YAML list of the publishers' QoS,
    and ``topic_type_hash``), a ``rosbag2`` metadata record with the serialized metadata, and
    a ``metadata.yaml`` next to the file. The foxglove ``mcap`` writer is used underneath with
    chunk CRCs on, and chunk and message indexes always written (never "fastwrite"). Messages
    are the CDR bytes as received: nothing is decoded and re-encoded on the way.

Crash-loss bound
    After each write the writer checks the messages not yet flushed; as soon as ANY of
    ``FlushPolicy.max_messages`` messages (default 200), ``FlushPolicy.max_bytes`` bytes of
    message data (default 256 KiB), or a bag-time span of ``FlushPolicy.max_span_ns`` from the
    first unflushed message to the newest (default 0.5 s) is reached, it ends the chunk, hands
    it to the operating system and (default) fsyncs. So between writes the unflushed tail is
    fewer than ``max_messages`` messages, fewer than ``max_bytes`` bytes, and spans less than
    ``max_span_ns``; a crash of the writing process at any moment (SIGKILL included, also
    during a flush) loses at most that tail plus the message being written: **at most
    ``max_messages`` messages and ``max_bytes`` + one message of data, all but the last within
    ``max_span_ns`` of bag time** (defaults: 200 messages, 256 KiB, 0.5 s). The recorder node
    also flushes every ``flush_period_s`` (0.5 s) of wall time, so a slow topic is not held
    back either; in the node, messages still waiting in the splitter (rules 2/3/5 below:
    normally none for longer than one step, never longer than ``grace_s`` of the splitter's
    clock, which the recorder node runs in the publishers' time: longer in wall time while the
    recorder lags behind) are not yet written and are lost too, and so is a backlog that DDS
    delivered to the node's subscriptions but the node has not taken yet (when it falls behind
    under load: bounded by the KEEP_ALL histories' resource limits, thousands of messages per
    topic; the publishers then wait for it). With fsync on, the same bound holds for a power
    loss; with ``FlushPolicy.background_fsync`` (the recorder node's choice) a power loss may
    also take what was flushed while the last fsync ran (one fsync: ~7 ms here, ~30 ms seen).
    Everything flushed is recovered by :func:`salvage`; a bag without ``metadata.yaml`` is one
    whose writer did not close.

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

Run index (:class:`RunIndex`) — ``index.json``, format ``idrrl-run-index`` version 1::

    {"format": "idrrl-run-index", "version": 1, "run_id": "...", "created_utc": "...",
     "episodes": [{"number": 0, "path": "00000", "sim_episode": 0, "partial": false,
                   "start_ns": ..., "end_ns": ..., "steps": 12, "return": -3.5,
                   "end_reason": "fell", "late_messages": 0, "message_count": 60,
                   "message_counts": {"/joint_states": 13, ...},
                   "bag_start_ns": ..., "bag_end_ns": ...}, ...]}

    ``number`` is the recorder's episode sequence number and the directory name (5 digits);
    ``sim_episode`` the simulator's episode number (``vector.z`` / event ``"episode"``, null if
    never seen). ``start_ns``/``end_ns`` are header/event stamps (sim time): the START stamp
    (for a partial episode its first state stamp) and the end event's ``stamp_ns`` (else the
    last state stamp). ``steps``/``return``/``end_reason`` come from the end event; without one
    steps and return are counted from /reward (steps: non-START rewards with distinct stamps,
    as the sim may re-publish a state with the same stamp; null without any /reward) and the
    reason is
    ``no_end_event`` (superseded) or ``recording_stopped`` (recorder shut down).
    ``bag_start_ns``/``bag_end_ns`` are the bag's log-time range (the messages' own sim
    time: recorder_node.py, "Bag time"). The file is rewritten atomically after each episode
    closes; episodes are listed in closing order. Episode directories without an entry are
    bags of a recorder that did not close them: see :meth:`RunIndex.unindexed` and
    :func:`salvage`.
"""

from __future__ import annotations

import bisect
import contextlib
import datetime
import json
import math
import os
import re
import struct
import threading
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import yaml
from mcap.exceptions import EndOfFile
from mcap.records import Channel as McapChannel
from mcap.records import Chunk, Footer, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from arm_sim import interfaces
from arm_sim.interfaces import QosSpec, TopicSpec
from idrrl_common.atomic import atomic_write_bytes, fsync_dir
from idrrl_common.errors import IdrrlError

ROSBAG2_VERSION = 9
STORAGE_IDENTIFIER = 'mcap'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
MCAP_PROFILE = 'ros2'
LIBRARY = 'arm_sim.recording (mcap python writer)'
METADATA_NAME = 'metadata.yaml'
INDEX_NAME = 'index.json'
RUN_INDEX_FORMAT = 'idrrl-run-index'
RUN_INDEX_VERSION = 1
EPISODE_DIR_DIGITS = 5

END_REASON_NO_END_EVENT = 'no_end_event'
END_REASON_RECORDING_STOPPED = 'recording_stopped'

DEFAULT_GRACE_NS = 500_000_000
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
# Stamped, though its first field is no Header: the stamp of its first marker.
MARKER_ARRAY_TYPE = 'visualization_msgs/msg/MarkerArray'
# The contract's stamped topics of one step (/clock carries the same time but no header).
DEFAULT_STATE_TOPICS = (interfaces.JOINT_STATES, interfaces.BALL_ODOM, interfaces.REWARD)
# The contract's topic without a stamp that an episode's end waits for (rule 4).
DEFAULT_SOURCE_TOPICS = (interfaces.COMMANDS,)

_MCAP_MAGIC = b'\x89MCAP0\r\n'
# rmw's "infinite" duration, as rosbag2 writes it into offered_qos_profiles.
_INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}
_MAX_STAMP_NS = 2**64 - 1
_INF = 2**127  # larger than any stamp, source timestamp or arrival time


class RecordingError(IdrrlError):
    """Root of the recording errors: a bag, the run index or a recorded message is unusable."""


class BagExistsError(RecordingError, FileExistsError):
    """The bag directory exists already; bags are never overwritten."""


class RunIndexError(RecordingError):
    """``index.json`` is missing, malformed, of an unknown version, or inconsistent."""


# --------------------------------------------------------------------------------------------
# QoS and topics
# --------------------------------------------------------------------------------------------

def qos_profile_dict(spec: QosSpec) -> dict[str, Any]:
    """The rosbag2 (metadata v9) dict of a contract QoS (its history and depth; infinite
    durations)."""
    return {
        'history': 'keep_all' if spec.keep_all else 'keep_last',
        'depth': spec.depth,
        'reliability': 'reliable' if spec.reliable else 'best_effort',
        'durability': 'transient_local' if spec.transient_local else 'volatile',
        'deadline': dict(_INFINITE_DURATION),
        'lifespan': dict(_INFINITE_DURATION),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(_INFINITE_DURATION),
        'avoid_ros_namespace_conventions': False,
    }


def duration_dict(nanoseconds: int) -> dict[str, int]:
    """``{'sec', 'nsec'}`` of a duration; rmw's infinite (and beyond) maps to rosbag2's value."""
    if nanoseconds >= _INFINITE_DURATION['sec'] * 10**9 + _INFINITE_DURATION['nsec']:
        return dict(_INFINITE_DURATION)
    return {'sec': nanoseconds // 10**9, 'nsec': nanoseconds % 10**9}


@dataclass(frozen=True, eq=False)
class TopicInfo:
    """A topic to record: name, ROS 2 type (``pkg/msg/Name``) and the publishers' QoS.

    ``offered_qos_profiles`` holds one rosbag2 QoS dict per publisher (see
    :func:`qos_profile_dict`), as ``ros2 bag record`` stores them; it may be empty.
    """

    name: str
    type_name: str
    offered_qos_profiles: tuple[Mapping[str, Any], ...] = ()

    @classmethod
    def from_spec(cls, spec: TopicSpec) -> TopicInfo:
        """The contract's topic with the contract's QoS as the offered profile."""
        return cls(spec.name, spec.type_name, (qos_profile_dict(spec.qos),))


def contract_topic_info(name: str, type_name: str) -> TopicInfo:
    """``name`` with the contract's QoS when it is a contract topic, else no QoS."""
    spec = interfaces.TOPICS_BY_NAME.get(name)
    if spec is not None and spec.type_name == type_name:
        return TopicInfo.from_spec(spec)
    return TopicInfo(name, type_name)


@lru_cache(maxsize=1)
def default_typestore() -> Any:
    """The rosbags typestore of ROS 2 Jazzy (message definitions and CDR of standard types)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _message_definition(typestore: Any, type_name: str) -> tuple[str, str]:
    try:
        msgdef, _ = typestore.generate_msgdef(type_name, ros_version=2)
        rihs01 = typestore.hash_rihs01(type_name)
    except Exception as err:  # rosbags raises several types (TypesysError, KeyError)
        msg = (f'message type {type_name!r} is unknown to the rosbags typestore '
               f'(ROS2_JAZZY standard types only); register its definition first: {err}')
        raise RecordingError(msg) from err
    return msgdef, rihs01


# --------------------------------------------------------------------------------------------
# The bag writer
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FlushPolicy:
    """When :class:`EpisodeBagWriter` ends a chunk and hands it to the OS (the crash bound)."""

    max_messages: int = 200
    """Flush when this many messages are unflushed."""
    max_bytes: int = 256 * 1024
    """Flush when the unflushed message data reaches this many bytes."""
    max_span_ns: int = 500_000_000
    """Flush when the newest message is this much bag time after the first unflushed one."""
    fsync: bool = True
    """``os.fsync`` after each flush (also survive a power loss, not only a process crash)."""
    background_fsync: bool = False
    """With ``fsync``: run the fsync in a thread of the writer's own instead of in
    :meth:`EpisodeBagWriter.flush` (an fsync takes ~7 ms here, up to 30 ms: a recorder that
    fsyncs in its executor thread stops taking messages meanwhile). The data still reaches the
    OS in ``flush``, so the process-crash bound is unchanged; the power-loss bound grows by
    what was flushed while the fsync in progress runs (requests coalesce)."""

    def __post_init__(self) -> None:
        for name in ('max_messages', 'max_bytes', 'max_span_ns'):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                msg = f'FlushPolicy.{name} must be an int >= 1, got {value!r}'
                raise RecordingError(msg)


class _BackgroundSync:
    """fsyncs one open file in a daemon thread whenever asked; requests coalesce."""

    def __init__(self, fd: int, name: str) -> None:
        self._fd = fd
        self._cond = threading.Condition()
        self._requested = 0
        self._synced = 0
        self._stopping = False
        self.error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def request(self) -> None:
        with self._cond:
            self._requested += 1
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stopping and self._synced == self._requested:
                    self._cond.wait()
                if self._synced == self._requested:
                    return  # stopping, nothing left to sync
                target = self._requested
            try:
                os.fsync(self._fd)  # releases the GIL: the executor thread runs meanwhile
            except OSError as err:
                self.error = err
            with self._cond:
                self._synced = target

    def stop(self) -> None:
        """Finish the requested fsyncs and end the thread (before the file is closed: the
        descriptor must not be reused under a pending fsync)."""
        with self._cond:
            self._stopping = True
            self._cond.notify()
        self._thread.join()


@dataclass(frozen=True)
class BagInfo:
    """What a closed bag holds."""

    path: Path
    message_counts: dict[str, int]
    start_ns: int | None
    end_ns: int | None

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())


# libyaml's emitter when PyYAML has it: the pure-Python one took ~90 ms per episode bag (the
# QoS of six channels, the metadata twice), most of a recorder's CPU at a few episodes/s.
_YAML_DUMPER: Any = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


def _yaml_dump(doc: Any) -> str:
    return yaml.dump(doc, Dumper=_YAML_DUMPER, default_flow_style=False, sort_keys=False)


@lru_cache(maxsize=64)
def _qos_yaml(profiles_json: str) -> str:
    """The ``offered_qos_profiles`` channel metadata (a YAML list; '' for none), cached: the
    same few profiles are written into every episode's bag."""
    profiles = json.loads(profiles_json)
    return _yaml_dump(profiles).strip() if profiles else ''


class _Channel(NamedTuple):
    id: int
    info: TopicInfo
    rihs01: str


class EpisodeBagWriter:
    """Write one rosbag2 (v9, MCAP) bag directory; see the module docstring.

    ``path`` is the bag directory; it must not exist (:class:`BagExistsError`), its parent is
    created. ``topics`` are registered at once (a connection per topic even if it stays empty).
    Use as a context manager or call :meth:`close`; close writes the MCAP summary and then
    ``metadata.yaml`` atomically. Until then at most the unflushed tail described by
    ``flush`` (:class:`FlushPolicy`) is at risk.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        topics: Iterable[TopicInfo] = (),
        *,
        flush: FlushPolicy | None = None,
        typestore: Any = None,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.flush_policy = flush if flush is not None else FlushPolicy()
        self._typestore = typestore if typestore is not None else default_typestore()
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        if os.path.lexists(self.path):
            msg = f'bag directory {self.path} exists already; bags are never overwritten'
            raise BagExistsError(msg)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.path.mkdir()
        except FileExistsError as err:
            msg = f'bag directory {self.path} exists already; bags are never overwritten'
            raise BagExistsError(msg) from err
        self.mcap_path = self.path / f'{self.path.name}_0.mcap'
        self._stream: BinaryIO = open(self.mcap_path, 'xb')  # noqa: SIM115 (closed in close())
        self._mcap = McapWriter(
            self._stream,
            chunk_size=self.flush_policy.max_bytes,
            compression=CompressionType.NONE,
            index_types=IndexType.ALL,
            enable_crcs=True,
        )
        self._mcap.start(profile=MCAP_PROFILE, library=LIBRARY)
        self._stream.flush()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self._counts: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._unflushed_messages = 0
        self._unflushed_bytes = 0
        self._unflushed_first_ns: int | None = None
        self._flushed_count = 0
        self._closed = False
        self._info: BagInfo | None = None
        self._syncer: _BackgroundSync | None = None
        if self.flush_policy.fsync and self.flush_policy.background_fsync:
            self._syncer = _BackgroundSync(self._stream.fileno(), f'fsync {self.path.name}')
        for topic in topics:
            self.add_topic(topic)

    # -- registration ------------------------------------------------------------------------

    def has_topic(self, name: str) -> bool:
        return name in self._channels

    def add_topic(self, topic: TopicInfo) -> None:
        """Register a topic (idempotent for the same type; another type is an error)."""
        self._check_open()
        known = self._channels.get(topic.name)
        if known is not None:
            if known.info.type_name != topic.type_name:
                msg = (f'topic {topic.name!r} is registered with type {known.info.type_name!r},'
                       f' not {topic.type_name!r}')
                raise RecordingError(msg)
            return
        msgdef, rihs01 = _message_definition(self._typestore, topic.type_name)
        schema_id = self._schemas.get(topic.type_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(
                name=topic.type_name, encoding=SCHEMA_ENCODING, data=msgdef.encode())
            self._schemas[topic.type_name] = schema_id
        qos_yaml = _qos_yaml(json.dumps([dict(q) for q in topic.offered_qos_profiles]))
        channel_id = self._mcap.register_channel(
            topic=topic.name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata={'offered_qos_profiles': qos_yaml, 'topic_type_hash': rihs01})
        self._channels[topic.name] = _Channel(channel_id, topic, rihs01)
        self._counts[topic.name] = 0

    # -- writing -----------------------------------------------------------------------------

    def update_custom_data(self, items: Mapping[str, str]) -> None:
        """Add ``items`` to the custom_data written into metadata.yaml when the bag closes
        (e.g. the recorder's per-episode counts, known only at the end)."""
        if self.closed:
            msg = f'bag {self.path} is closed: its custom_data can no longer change'
            raise RecordingError(msg)
        self._custom_data.update({str(k): str(v) for k, v in items.items()})

    def write(self, topic: str, type_name: str, stamp_ns: int, data: bytes | memoryview) -> None:
        """Write one message's CDR bytes with bag (log) time ``stamp_ns``.

        An unregistered topic is registered with the contract's QoS (if it is a contract topic).
        """
        self._check_open()
        if not isinstance(stamp_ns, int) or isinstance(stamp_ns, bool) or not (
                0 <= stamp_ns <= _MAX_STAMP_NS):
            msg = f'stamp_ns must be an int in [0, 2**64), got {stamp_ns!r} on {topic!r}'
            raise RecordingError(msg)
        channel = self._channels.get(topic)
        if channel is None:
            self.add_topic(contract_topic_info(topic, type_name))
            channel = self._channels[topic]
        elif channel.info.type_name != type_name:
            msg = (f'topic {topic!r} is registered with type {channel.info.type_name!r}, '
                   f'cannot write a {type_name!r}')
            raise RecordingError(msg)
        payload = data if isinstance(data, bytes) else bytes(data)
        count = self._counts[topic]
        self._mcap.add_message(
            channel_id=channel.id, log_time=stamp_ns, publish_time=stamp_ns, data=payload,
            sequence=count & 0xFFFFFFFF)
        self._counts[topic] = count + 1
        self._start_ns = stamp_ns if self._start_ns is None else min(self._start_ns, stamp_ns)
        self._end_ns = stamp_ns if self._end_ns is None else max(self._end_ns, stamp_ns)
        self._unflushed_messages += 1
        self._unflushed_bytes += len(payload)
        if self._unflushed_first_ns is None:
            self._unflushed_first_ns = stamp_ns
        policy = self.flush_policy
        if (self._unflushed_messages >= policy.max_messages
                or self._unflushed_bytes >= policy.max_bytes
                or abs(stamp_ns - self._unflushed_first_ns) >= policy.max_span_ns):
            self.flush()

    def flush(self) -> None:
        """End the current chunk, write it out and (per policy) fsync. Cheap when idle."""
        self._check_open()
        if self._unflushed_messages == 0:
            return
        self._mcap.flush()
        if self._syncer is not None:
            self._syncer.request()
            if self._syncer.error is not None:
                err = self._syncer.error
                msg = f'fsync of bag {self.mcap_path} failed: {err}'
                raise RecordingError(msg) from err
        elif self.flush_policy.fsync:
            os.fsync(self._stream.fileno())
        self._flushed_count += self._unflushed_messages
        self._unflushed_messages = 0
        self._unflushed_bytes = 0
        self._unflushed_first_ns = None

    def close(self) -> BagInfo:
        """Finish the MCAP (summary, indexes, footer), then write ``metadata.yaml`` atomically.

        Idempotent: a second call returns the same :class:`BagInfo`.
        """
        if self._info is not None:
            return self._info
        self._check_open()
        self._stop_syncer()
        self.flush()
        metadata = self._metadata()
        self._mcap.add_metadata('rosbag2', {
            'serialized_metadata': _yaml_dump(metadata['rosbag2_bagfile_information'])})
        self._mcap.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._closed = True
        text = _yaml_dump(metadata)
        atomic_write_bytes(self.path / METADATA_NAME, text.encode())
        self._info = BagInfo(self.path, dict(self._counts), self._start_ns, self._end_ns)
        return self._info

    def abort(self) -> None:
        """Close the file without summary or metadata (what a crash leaves, but flushed)."""
        if self._closed:
            return
        with contextlib.suppress(Exception):
            self._mcap.flush()
        with contextlib.suppress(Exception):
            self._stop_syncer()
        self._stream.close()
        self._closed = True

    def _stop_syncer(self) -> None:
        """Wait for the background fsyncs; later flushes fsync in the caller's thread."""
        syncer, self._syncer = self._syncer, None
        if syncer is not None:
            syncer.stop()
            if syncer.error is not None:
                msg = f'fsync of bag {self.mcap_path} failed: {syncer.error}'
                raise RecordingError(msg) from syncer.error

    def __enter__(self) -> EpisodeBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        # Close on error too: everything written so far is valid data worth a readable bag.
        if not self._closed:
            self.close()

    # -- state -------------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_counts(self) -> dict[str, int]:
        return dict(self._counts)

    @property
    def message_count(self) -> int:
        return sum(self._counts.values())

    @property
    def flushed_message_count(self) -> int:
        """Messages already handed to the OS: what a crash now would leave recoverable."""
        return self._flushed_count

    def _check_open(self) -> None:
        if self._closed:
            msg = f'bag {self.path} is closed'
            raise RecordingError(msg)

    def _metadata(self) -> dict[str, Any]:
        topics = [{
            'name': ch.info.name,
            'type': ch.info.type_name,
            'serialization_format': MESSAGE_ENCODING,
            'offered_qos_profiles': [dict(q) for q in ch.info.offered_qos_profiles],
            'type_description_hash': ch.rihs01,
        } for ch in self._channels.values()]
        return {'rosbag2_bagfile_information': bagfile_information(
            topics, self._counts, self._start_ns, self._end_ns, self.mcap_path.name,
            self._custom_data)}


# --------------------------------------------------------------------------------------------
# Salvage of a bag whose writer did not close
# --------------------------------------------------------------------------------------------

MAX_CHUNK_BYTES = 1 << 30
"""Largest uncompressed chunk any reader here accepts (a larger claim is damage: a chunk of
the recorder is at most ~``FlushPolicy.max_bytes``; this bound keeps a corrupt size field
from allocating gigabytes)."""
_LZ4_MAX_RATIO = 256   # lz4 cannot expand data more than ~255 times
_INFLATE_PIECE = 1 << 20


class DamagedChunkError(RecordingError):
    """A chunk's data does not decompress, has the wrong size or fails its CRC."""


def chunk_data(compression: str, data: bytes | memoryview, uncompressed_size: int,
               uncompressed_crc: int) -> bytes:
    """The uncompressed records of an MCAP chunk, checked (:class:`DamagedChunkError`).

    Decompresses ``zstd``/``lz4`` with a bounded output (never more than
    ``uncompressed_size`` + 1 bytes are produced, and ``uncompressed_size`` is at most
    :data:`MAX_CHUNK_BYTES`), checks the size and, when stored (non-zero), the CRC-32. Every
    failure of the decompressors (``ZstdError``, lz4's ``RuntimeError``, ``MemoryError``...)
    becomes a :class:`DamagedChunkError`.
    """
    if not 0 <= uncompressed_size <= MAX_CHUNK_BYTES:
        msg = (f'chunk claims {uncompressed_size} uncompressed bytes (more than the '
               f'{MAX_CHUNK_BYTES} accepted)')
        raise DamagedChunkError(msg)
    limit = uncompressed_size + 1
    try:
        if compression == 'zstd':
            import zstandard

            reader = zstandard.ZstdDecompressor().stream_reader(bytes(data))
            pieces = bytearray()
            while len(pieces) < limit:
                piece = reader.read(min(_INFLATE_PIECE, limit - len(pieces)))
                if not piece:
                    break
                pieces += piece
            out = bytes(pieces)
        elif compression == 'lz4':
            import lz4.frame

            if uncompressed_size > _LZ4_MAX_RATIO * len(data) + 65536:
                msg = (f'lz4 chunk of {len(data)} bytes claims {uncompressed_size} '
                       'uncompressed bytes, more than lz4 can expand to')
                raise DamagedChunkError(msg)
            out = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=limit)
        elif compression == '':
            out = bytes(data)
        else:
            msg = f'unsupported chunk compression {compression!r}'
            raise DamagedChunkError(msg)
    except DamagedChunkError:
        raise
    except Exception as err:  # zstd, lz4 and allocation errors all mean a damaged chunk
        msg = f'{compression} data does not decompress: {type(err).__name__}: {err}'
        raise DamagedChunkError(msg) from err
    if len(out) != uncompressed_size:
        msg = (f'chunk holds {len(out)}{"+" if len(out) == limit else ""} bytes, its header '
               f'says {uncompressed_size}')
        raise DamagedChunkError(msg)
    if uncompressed_crc and zlib.crc32(out) != uncompressed_crc:
        msg = (f'chunk CRC mismatch (stored {uncompressed_crc:#010x}, computed '
               f'{zlib.crc32(out):#010x})')
        raise DamagedChunkError(msg)
    return out


@dataclass(frozen=True)
class DamagedChunk:
    """A complete chunk record whose content is unusable: its messages are lost."""

    offset: int
    """File offset of the chunk record."""
    start_ns: int
    end_ns: int
    """The log-time range the chunk header claims (``message_start_time``/``_end_time``)."""
    message_count: int | None
    """Messages it held, from the message indexes written after it (None: none written)."""
    reason: str

    def describe(self) -> str:
        count = ('an unknown number of messages' if self.message_count is None
                 else f'{self.message_count} messages')
        return (f'damaged chunk at byte {self.offset} (log time {self.start_ns} to '
                f'{self.end_ns} ns, {count} lost): {self.reason}')


@dataclass(frozen=True)
class SalvageReport:
    """What a linear read of an MCAP file recovered."""

    path: Path
    """The MCAP file read."""
    complete: bool
    """The file ends with a footer and the closing magic (its writer closed it) and no chunk
    was damaged."""
    message_count: int
    message_counts: dict[str, int]
    start_ns: int | None
    end_ns: int | None
    stopped_by: str | None
    """Why reading stopped before a footer (None when the footer was reached)."""
    damaged: tuple[DamagedChunk, ...] = ()
    """Complete chunk records whose content was unusable (skipped; reading went on)."""
    bytes_read: int = 0
    """Where the last complete record ended (the usable prefix of the file)."""
    size: int = 0
    metadata: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    """The file's Metadata records read (name -> key/value), e.g. ``rosbag2``."""

    @property
    def lost_messages(self) -> int | None:
        """Messages of the damaged chunks (None if one of them has no message index)."""
        counts = [d.message_count for d in self.damaged]
        return None if any(c is None for c in counts) else sum(c for c in counts if c)


def _mcap_file(path: Path) -> Path:
    if path.is_dir():
        files = sorted(path.glob('*.mcap'))
        if len(files) != 1:
            msg = f'expected exactly one .mcap file in {path}, found {len(files)}'
            raise RecordingError(msg)
        return files[0]
    if not path.is_file():
        msg = f'{path} does not exist' if not path.exists() else f'{path} is not a file'
        raise RecordingError(msg)
    return path


def _ends_with_magic(path: Path) -> bool:
    with path.open('rb') as handle:
        handle.seek(0, os.SEEK_END)
        size = handle.tell()
        if size < 2 * len(_MCAP_MAGIC):
            return False
        handle.seek(-len(_MCAP_MAGIC), os.SEEK_END)
        return handle.read() == _MCAP_MAGIC


class _Scan:
    """A linear read of an MCAP file that survives damage (see :func:`scan_mcap`)."""

    def __init__(self) -> None:
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.damaged: list[DamagedChunk] = []
        self.stopped_by: str | None = None
        self.footer = False
        self.bytes_read = 0
        self.size = 0
        self.metadata: dict[str, dict[str, str]] = {}


def scan_mcap(handle: BinaryIO, scan: _Scan) -> Iterator[Any]:
    """Yield the Schema, Channel and Message records of an MCAP stream in file order.

    Chunks are decompressed and checked by :func:`chunk_data`; a damaged chunk is skipped
    (recorded in ``scan.damaged`` with the message count of the indexes after it) and the
    read goes on with the next record. A record that is cut off or whose framing is broken
    ends the read (``scan.stopped_by``). Never raises for the file's content.
    """
    handle.seek(0, os.SEEK_END)
    scan.size = handle.tell()
    handle.seek(0)
    reader = StreamReader(handle, emit_chunks=True, record_size_limit=max(scan.size, 1))
    records = reader.records
    last_damaged: DamagedChunk | None = None
    while True:
        start = handle.tell()
        try:
            record = next(records)
        except StopIteration:
            return
        except EndOfFile:
            scan.stopped_by = (f'the file ends after byte {start} without a footer'
                               if start >= scan.size else
                               f'the file ends inside the record at byte {start} (of '
                               f'{scan.size})')
            return
        except Exception as err:  # a cut or broken record: the rest of the file is lost
            text = str(err)
            what = f'{type(err).__name__}: {text}' if text else type(err).__name__
            scan.stopped_by = f'unreadable record at byte {start}: {what}'
            return
        scan.bytes_read = handle.tell()
        if isinstance(record, Chunk):
            last_damaged = None
            try:
                data = chunk_data(record.compression, record.data, record.uncompressed_size,
                                  record.uncompressed_crc)
                plain = Chunk(compression='', data=data,
                              message_end_time=record.message_end_time,
                              message_start_time=record.message_start_time,
                              uncompressed_crc=0, uncompressed_size=len(data))
                inner = breakup_chunk(plain)
            except Exception as err:  # DamagedChunkError, or records broken inside the chunk
                why = str(err) if isinstance(err, DamagedChunkError) else (
                    f'its records do not parse: {type(err).__name__}: {err}')
                last_damaged = DamagedChunk(start, record.message_start_time,
                                            record.message_end_time, None, why)
                scan.damaged.append(last_damaged)
                continue
            for item in inner:
                if isinstance(item, Schema):
                    scan.schemas[item.id] = item
                elif isinstance(item, McapChannel):
                    scan.channels[item.id] = item
                yield item
        elif isinstance(record, MessageIndex):
            if last_damaged is not None:  # count what the damaged chunk held
                n = len(record.records) + (last_damaged.message_count or 0)
                last_damaged = DamagedChunk(last_damaged.offset, last_damaged.start_ns,
                                            last_damaged.end_ns, n, last_damaged.reason)
                scan.damaged[-1] = last_damaged
        else:
            last_damaged = None
            if isinstance(record, Schema):
                scan.schemas[record.id] = record
                yield record
            elif isinstance(record, McapChannel):
                scan.channels[record.id] = record
                yield record
            elif isinstance(record, Message):
                yield record
            elif isinstance(record, Metadata):
                scan.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Footer):
                scan.footer = True


def salvage(
    path: str | os.PathLike[str],
    on_message: Callable[[str, str, int, bytes], None] | None = None,
) -> SalvageReport:
    """Read an MCAP file (or the one in a bag directory) front to back, without its summary.

    Works on a truncated file (a crashed writer: no summary, footer or closing magic): every
    complete chunk is recovered, a partly written one is not. CRCs are checked; a complete
    chunk that is damaged (CRC, decompression) is skipped and reported in
    :attr:`SalvageReport.damaged`, and the read goes on. ``on_message(topic, type_name,
    log_time_ns, data)`` receives each recovered message in file order. Raises only
    :class:`RecordingError` (the path is not a file, or cannot be read).
    """
    mcap_path = _mcap_file(Path(path))
    counts: Counter[str] = Counter()
    start: int | None = None
    end: int | None = None
    scan = _Scan()
    try:
        with mcap_path.open('rb') as handle:
            for record in scan_mcap(handle, scan):
                if not isinstance(record, Message):
                    continue
                channel = scan.channels.get(record.channel_id)
                if channel is None:
                    continue
                schema = scan.schemas.get(channel.schema_id)
                counts[channel.topic] += 1
                start = record.log_time if start is None else min(start, record.log_time)
                end = record.log_time if end is None else max(end, record.log_time)
                if on_message is not None:
                    on_message(channel.topic, schema.name if schema else '', record.log_time,
                               record.data)
    except OSError as err:
        msg = f'{mcap_path} cannot be read: {err}'
        raise RecordingError(msg) from err
    stopped_by = scan.stopped_by
    if stopped_by is None and not scan.footer:
        stopped_by = 'the file ends without a footer'
    complete = stopped_by is None and not scan.damaged and _ends_with_magic(mcap_path)
    return SalvageReport(mcap_path, complete, sum(counts.values()), dict(counts), start, end,
                         stopped_by, tuple(scan.damaged), scan.bytes_read, scan.size,
                         dict(scan.metadata))


# --------------------------------------------------------------------------------------------
# Recovery: a closed, valid bag from a truncated or damaged one (``idrrl-bag recover``)
# --------------------------------------------------------------------------------------------

DAMAGED_SUFFIX = '.damaged'
RECOVERING_SUFFIX = '.recovering'
END_REASON_RECOVERED = 'recovered'
RECOVERED_FROM_KEY = 'recovered_from'


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_bag` did."""

    source: Path
    """The damaged bag as it was named (a bag directory or a .mcap file)."""
    output: Path
    """The recovered bag (the same path when recovered in place)."""
    kept_original: Path
    """Where the damaged original is now (``<source>.damaged`` in place, else unchanged)."""
    salvage: SalvageReport
    indexed: bool = False
    """The episode was added to its run's ``index.json``."""


def _qos_list(text: str) -> list[Any]:
    if not text:
        return []
    try:
        doc = yaml.load(text, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))
    except yaml.YAMLError:
        return []
    return [q for q in doc if isinstance(q, dict)] if isinstance(doc, list) else []


def bagfile_information(topics: Sequence[Mapping[str, Any]], counts: Mapping[str, int],
                        start_ns: int | None, end_ns: int | None, file_name: str,
                        custom_data: Mapping[str, str]) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` (metadata version 9) of a single-file MCAP bag.

    ``topics``: dicts with ``name``, ``type``, ``serialization_format``,
    ``offered_qos_profiles`` (list of rosbag2 QoS dicts) and ``type_description_hash``.
    """
    count = sum(counts.values())
    start = start_ns if start_ns is not None else 0
    duration = (end_ns - start) if end_ns is not None else 0
    return {
        'version': ROSBAG2_VERSION,
        'storage_identifier': STORAGE_IDENTIFIER,
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': dict(t), 'message_count': counts.get(t['name'], 0)}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': dict(custom_data),
        'ros_distro': 'jazzy',
    }


def read_bag_info(bag_dir: Path) -> dict[str, Any] | None:
    """The ``rosbag2_bagfile_information`` mapping of a bag directory's ``metadata.yaml``;
    None without the file; :class:`RecordingError` naming the file when it is not one."""
    path = bag_dir / METADATA_NAME
    if not path.is_file():
        return None
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
        info = doc['rosbag2_bagfile_information']
    except Exception as err:  # any malformed file: say so, naming it
        msg = f'{path} is not a rosbag2 metadata file: {type(err).__name__}: {err}'
        raise RecordingError(msg) from err
    if not isinstance(info, dict):
        msg = f'{path}: rosbag2_bagfile_information is not a mapping'
        raise RecordingError(msg)
    return info


def _old_custom_data(bag_dir: Path | None) -> dict[str, str]:
    if bag_dir is None:
        return {}
    try:
        info = read_bag_info(bag_dir)
        custom = (info or {}).get('custom_data') or {}
        return {str(k): str(v) for k, v in custom.items()}
    except (RecordingError, AttributeError):  # an unreadable metadata.yaml is being replaced
        return {}


class _EpisodeFigures:
    """Steps, return and stamps of an episode counted from its /reward, as the splitter does
    without an end event."""

    def __init__(self) -> None:
        self.start_ns: int | None = None
        self.first_state_ns: int | None = None
        self.last_state_ns: int | None = None
        self.sim_episode: int | None = None
        self.steps = 0
        self.return_ = 0.0
        self.rewards = 0
        self._last_stamp: int | None = None

    def add(self, topic: str, type_name: str, data: bytes) -> None:
        if topic != interfaces.REWARD or type_name != 'geometry_msgs/msg/Vector3Stamped':
            return
        try:
            stamp, x, y, z = read_vector3_stamped(data)
        except RecordingError:
            return
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return
        self.rewards += 1
        self.first_state_ns = stamp if self.first_state_ns is None else self.first_state_ns
        self.last_state_ns = stamp
        if y == interfaces.STATUS_START:
            self.start_ns = stamp if self.start_ns is None else self.start_ns
            if self.sim_episode is None and z == int(z) and z >= 0:
                self.sim_episode = int(z)
        elif stamp != self._last_stamp:
            self.steps += 1
            self.return_ += x
        self._last_stamp = stamp


def recover_bag(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None,
                *, update_index: bool = True) -> RecoveryReport:
    """Write a closed, valid bag with everything :func:`salvage` can read from ``path``.

    ``path`` is a bag directory holding one ``.mcap`` file (with or without
    ``metadata.yaml``) or a ``.mcap`` file. The recovered file has the original schemas,
    channels (QoS, type hash) and messages (log/publish time, sequence, bytes) in file order,
    chunked with CRCs and all indexes, a summary, and the ``rosbag2`` metadata record; a
    directory also gets ``metadata.yaml`` (custom_data keeps the old one's and adds
    ``recovered_from``, ``recovered_messages``, ``recovery_stopped_by``, ``damaged_chunks``).

    Without ``output`` the bag is recovered **in place**: it is written beside the original
    as ``<path>.recovering``, then the original is renamed to ``<path>.damaged`` (kept, never
    overwritten: an existing ``.damaged`` is an error) and the recovered bag takes its name.
    With ``output`` (which must not exist) the original is left untouched. A recovered
    episode directory of a run (its parent has ``index.json`` that does not list it) is added
    to the run index with ``end_reason`` ``recovered`` (steps and return counted from
    /reward) unless ``update_index`` is False or ``output`` is given.

    Raises :class:`RecordingError` when nothing can be recovered (not MCAP, no complete
    chunk) or a target exists, :class:`OSError` when writing fails.
    """
    src = Path(path)
    is_dir = src.is_dir()
    mcap_path = _mcap_file(src)
    with mcap_path.open('rb') as handle:
        if handle.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            msg = f'{mcap_path} is not an MCAP file (no MCAP magic): nothing to recover'
            raise RecordingError(msg)
    in_place = output is None
    target = src if in_place else Path(output)  # type: ignore[arg-type]
    kept = src.with_name(src.name + DAMAGED_SUFFIX) if in_place else src
    work = src.with_name(src.name + RECOVERING_SUFFIX) if in_place else target
    for p in ((kept, work) if in_place else (target,)):
        if os.path.lexists(p):
            msg = f'{p} exists already; move it away first (nothing was changed)'
            raise RecordingError(msg)
    out_dir = work if is_dir else None
    out_file = (work / mcap_path.name) if is_dir else work
    if out_dir is not None:
        out_dir.mkdir(parents=True)
    try:
        report, info, figures = _write_recovered(mcap_path, out_file,
                                                 src if is_dir else None, kept.name)
        if out_dir is not None:
            atomic_write_bytes(out_dir / METADATA_NAME, _yaml_dump(info).encode())
    except BaseException:
        with contextlib.suppress(OSError):
            out_file.unlink()
        if out_dir is not None:
            with contextlib.suppress(OSError):
                (out_dir / METADATA_NAME).unlink()
            with contextlib.suppress(OSError):
                out_dir.rmdir()
        raise
    if in_place:
        os.rename(src, kept)
        os.rename(work, src)
        fsync_dir(src.parent)
    indexed = False
    if in_place and is_dir and update_index:
        indexed = _index_recovered(src, report, figures)
    return RecoveryReport(src, target, kept, report, indexed)


def _write_recovered(mcap_path: Path, out_file: Path, bag_dir: Path | None,
                     recovered_from: str
                     ) -> tuple[SalvageReport, dict[str, Any], _EpisodeFigures]:
    scan = _Scan()
    counts: Counter[str] = Counter()
    start: int | None = None
    end: int | None = None
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    topics: dict[str, dict[str, Any]] = {}
    figures = _EpisodeFigures()
    with mcap_path.open('rb') as handle, open(out_file, 'xb') as stream:
        writer = McapWriter(stream, chunk_size=FlushPolicy().max_bytes,
                            compression=CompressionType.NONE, index_types=IndexType.ALL,
                            enable_crcs=True)
        writer.start(profile=MCAP_PROFILE, library=LIBRARY + ', recovered')
        for record in scan_mcap(handle, scan):
            if isinstance(record, Schema):
                if record.id not in schema_ids and record.id != 0:
                    schema_ids[record.id] = writer.register_schema(
                        name=record.name, encoding=record.encoding, data=record.data)
            elif isinstance(record, McapChannel):
                if record.id in channel_ids:
                    continue
                schema = scan.schemas.get(record.schema_id)
                if record.schema_id and record.schema_id not in schema_ids and schema:
                    schema_ids[schema.id] = writer.register_schema(
                        name=schema.name, encoding=schema.encoding, data=schema.data)
                channel_ids[record.id] = writer.register_channel(
                    topic=record.topic, message_encoding=record.message_encoding,
                    schema_id=schema_ids.get(record.schema_id, 0),
                    metadata=dict(record.metadata))
                topics.setdefault(record.topic, {
                    'name': record.topic,
                    'type': schema.name if schema else '',
                    'serialization_format': record.message_encoding,
                    'offered_qos_profiles': _qos_list(
                        record.metadata.get('offered_qos_profiles', '')),
                    'type_description_hash': record.metadata.get('topic_type_hash', ''),
                })
            elif isinstance(record, Message):
                new_id = channel_ids.get(record.channel_id)
                if new_id is None:
                    continue  # a message of a channel never seen (its record was lost)
                channel = scan.channels[record.channel_id]
                writer.add_message(channel_id=new_id, log_time=record.log_time,
                                   publish_time=record.publish_time, data=record.data,
                                   sequence=record.sequence)
                counts[channel.topic] += 1
                start = record.log_time if start is None else min(start, record.log_time)
                end = record.log_time if end is None else max(end, record.log_time)
                figures.add(channel.topic, topics[channel.topic]['type'], record.data)
        if not counts and not scan.channels:
            why = scan.stopped_by or 'no channel or message in it'
            msg = (f'{mcap_path} holds nothing recoverable (no complete chunk): {why}')
            raise RecordingError(msg)
        stopped_by = scan.stopped_by
        if stopped_by is None and not scan.footer:
            stopped_by = 'the file ends without a footer'
        report = SalvageReport(mcap_path, False, sum(counts.values()), dict(counts), start, end,
                               stopped_by, tuple(scan.damaged), scan.bytes_read, scan.size)
        custom = _old_custom_data(bag_dir)
        old_record = scan.metadata.get('rosbag2', {})
        if not custom and old_record.get('serialized_metadata'):
            with contextlib.suppress(Exception):
                old = yaml.safe_load(old_record['serialized_metadata'])
                custom = {str(k): str(v) for k, v in (old.get('custom_data') or {}).items()}
        custom.update({
            RECOVERED_FROM_KEY: recovered_from,
            'recovered_messages': str(report.message_count),
            'recovery_stopped_by': stopped_by or '',
            'damaged_chunks': '; '.join(d.describe() for d in scan.damaged),
        })
        info = bagfile_information(list(topics.values()), counts, start, end, out_file.name,
                                   custom)
        writer.add_metadata('rosbag2', {'serialized_metadata': _yaml_dump(info)})
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    return report, {'rosbag2_bagfile_information': info}, figures


def _index_recovered(bag_dir: Path, report: SalvageReport, figures: _EpisodeFigures) -> bool:
    """Add a recovered episode directory to its run index (if it has one that lacks it)."""
    run_dir = bag_dir.parent
    if not bag_dir.name.isdigit() or not (run_dir / INDEX_NAME).is_file():
        return False
    index = RunIndex.load(run_dir)
    number = int(bag_dir.name)
    if any(e.number == number or e.path == bag_dir.name for e in index.episodes):
        return False
    counted = figures.rewards > 0
    partial = figures.start_ns is None
    record = EpisodeRecord(
        number, bag_dir.name, figures.sim_episode, partial,
        figures.first_state_ns if partial else figures.start_ns, figures.last_state_ns,
        figures.steps if counted else None, figures.return_ if counted else None,
        END_REASON_RECOVERED, 0, dict(report.message_counts), report.start_ns, report.end_ns)
    index.add(record)
    return True


# --------------------------------------------------------------------------------------------
# Reading what the splitter needs from raw CDR
# --------------------------------------------------------------------------------------------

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


def _cdr_body(raw: bytes) -> tuple[memoryview, str]:
    """The CDR body after the 4-byte encapsulation, and the struct byte-order prefix."""
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        msg = f'unsupported CDR encapsulation {bytes(raw[:2]).hex()} (expected 0000 or 0001)'
        raise RecordingError(msg)
    return memoryview(raw)[4:], '<' if raw[1] == 1 else '>'


def _cdr_string(body: memoryview, order: str, pos: int) -> tuple[str, int]:
    pos = (pos + 3) & ~3
    try:
        (length,) = struct.unpack_from(order + 'I', body, pos)
    except struct.error as err:
        msg = f'CDR string length at offset {pos} is past the end ({len(body)} bytes)'
        raise RecordingError(msg) from err
    pos += 4
    if length < 1 or pos + length > len(body):
        msg = f'CDR string of length {length} at offset {pos} does not fit {len(body)} bytes'
        raise RecordingError(msg)
    try:
        text = bytes(body[pos:pos + length - 1]).decode('utf-8')  # the length counts the NUL
    except UnicodeDecodeError as err:
        msg = f'CDR string at offset {pos} is not UTF-8'
        raise RecordingError(msg) from err
    return text, pos + length


def _time_at(raw: bytes, offset: int, what: str) -> int:
    """A ``builtin_interfaces/Time`` (int32 sec, uint32 nanosec) at ``offset`` of the CDR body
    of ``raw``, in ns; ``what`` names it in the errors."""
    body, order = _cdr_body(raw)
    if len(body) < offset + 8:
        msg = f'CDR message too short for {what}: {len(raw)} bytes'
        raise RecordingError(msg)
    sec, nanosec = struct.unpack_from(order + 'iI', body, offset)
    if sec < 0 or nanosec >= 10**9:
        msg = f'{what} out of range: sec={sec}, nanosec={nanosec}'
        raise RecordingError(msg)
    return sec * 10**9 + nanosec


def header_stamp_ns(raw: bytes) -> int:
    """Header stamp of CDR bytes of a message whose first field is ``std_msgs/Header``.

    Reads the encapsulation (little or big endian CDR) and ``stamp.sec``/``stamp.nanosec``
    directly, without decoding the rest.
    """
    return _time_at(raw, 0, 'a header stamp')


def clock_time_ns(raw: bytes) -> int:
    """The time of CDR ``rosgraph_msgs/msg/Clock`` bytes (``clock.sec``/``clock.nanosec``)."""
    return _time_at(raw, 0, 'a Clock time')


def marker_array_stamp_ns(raw: bytes) -> int | None:
    """The header stamp of the first marker of CDR ``visualization_msgs/msg/MarkerArray``
    bytes; None for an empty array.

    The array is a sequence (uint32 length) of Markers, each starting with its
    ``std_msgs/Header``: the first stamp follows the length. The simulator stamps every marker
    of an array alike (:mod:`arm_sim.markers`).
    """
    body, order = _cdr_body(raw)
    if len(body) < 4:
        msg = f'CDR message too short for a MarkerArray: {len(raw)} bytes'
        raise RecordingError(msg)
    (count,) = struct.unpack_from(order + 'I', body, 0)
    if count == 0:
        return None
    return _time_at(raw, 4, "a MarkerArray's first marker stamp")


def read_vector3_stamped(raw: bytes) -> tuple[int, float, float, float]:
    """``(stamp_ns, x, y, z)`` of a CDR ``geometry_msgs/msg/Vector3Stamped``.

    A direct read (trailing bytes after the last field are tolerated, as DDS may pad).
    """
    stamp = header_stamp_ns(raw)
    body, order = _cdr_body(raw)
    _, pos = _cdr_string(body, order, 8)  # header.frame_id
    pos = (pos + 7) & ~7
    try:
        x, y, z = struct.unpack_from(order + 'ddd', body, pos)
    except struct.error as err:
        msg = f'Vector3Stamped CDR of {len(raw)} bytes is too short for its vector'
        raise RecordingError(msg) from err
    return stamp, x, y, z


def read_string(raw: bytes) -> str:
    """``data`` of a CDR ``std_msgs/msg/String``."""
    body, order = _cdr_body(raw)
    text, _ = _cdr_string(body, order, 0)
    return text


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


# --------------------------------------------------------------------------------------------
# The splitter
# --------------------------------------------------------------------------------------------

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
        assert start.stamp_ns is not None  # guaranteed by push()  # noqa: S101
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
        assert a.stamp_ns is not None  # noqa: S101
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
        assert a.source_ns is not None  # noqa: S101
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
        assert ev is not None  # noqa: S101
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
        assert a.event is not None  # noqa: S101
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
            assert a.stamp_ns is not None  # noqa: S101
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
            assert ev is not None and ev.episode is not None  # noqa: S101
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
            assert a.source_ns is not None  # noqa: S101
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
                assert ep.end_arrival_ns is not None  # noqa: S101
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


# --------------------------------------------------------------------------------------------
# The run index
# --------------------------------------------------------------------------------------------

_RUN_ID = re.compile(r'[A-Za-z0-9][A-Za-z0-9._-]{0,127}')


def check_run_id(run_id: str) -> str:
    """A run id is a plain directory name: letters, digits, ``._-``, at most 128 characters."""
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        msg = (f'run_id must be 1-128 characters of letters, digits, ".", "_" or "-" and start '
               f'with a letter or digit, got {run_id!r}')
        raise RecordingError(msg)
    return run_id


def utc_run_id(now: datetime.datetime | None = None) -> str:
    """The default run id: the UTC time, e.g. ``20250131T235959Z``."""
    now = now or datetime.datetime.now(datetime.UTC)
    return now.astimezone(datetime.UTC).strftime('%Y%m%dT%H%M%SZ')


def episode_dir_name(number: int) -> str:
    return f'{number:0{EPISODE_DIR_DIGITS}d}'


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode of the run index (the fields are documented in the module docstring)."""

    number: int
    path: str
    sim_episode: int | None
    partial: bool
    start_ns: int | None
    end_ns: int | None
    steps: int | None
    return_: float | None
    end_reason: str
    late_messages: int
    message_counts: dict[str, int] = field(default_factory=dict)
    bag_start_ns: int | None = None
    bag_end_ns: int | None = None

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())

    @classmethod
    def from_close(cls, summary: EpisodeSummary, bag: BagInfo, run_dir: Path) -> EpisodeRecord:
        ret = summary.return_
        return cls(summary.number, bag.path.relative_to(run_dir).as_posix(),
                   summary.sim_episode, summary.partial, summary.start_ns, summary.end_ns,
                   summary.steps, ret if ret is None or math.isfinite(ret) else None,
                   summary.end_reason, summary.late_messages, dict(bag.message_counts),
                   bag.start_ns, bag.end_ns)

    def to_json(self) -> dict[str, Any]:
        return {
            'number': self.number, 'path': self.path, 'sim_episode': self.sim_episode,
            'partial': self.partial, 'start_ns': self.start_ns, 'end_ns': self.end_ns,
            'steps': self.steps, 'return': self.return_, 'end_reason': self.end_reason,
            'late_messages': self.late_messages, 'message_count': self.message_count,
            'message_counts': dict(self.message_counts), 'bag_start_ns': self.bag_start_ns,
            'bag_end_ns': self.bag_end_ns,
        }

    @classmethod
    def from_json(cls, doc: Any) -> EpisodeRecord:
        if not isinstance(doc, dict):
            msg = f'run index episode must be an object, got {type(doc).__name__}'
            raise RunIndexError(msg)
        try:
            counts = doc['message_counts']
            if not isinstance(counts, dict) or not all(
                    isinstance(k, str) and isinstance(v, int) for k, v in counts.items()):
                msg = f'message_counts must map topics to ints, got {counts!r}'
                raise RunIndexError(msg)
            record = cls(
                number=_int_field(doc, 'number'), path=_str_field(doc, 'path'),
                sim_episode=_int_field(doc, 'sim_episode', optional=True),
                partial=bool(doc['partial']),
                start_ns=_int_field(doc, 'start_ns', optional=True),
                end_ns=_int_field(doc, 'end_ns', optional=True),
                steps=_int_field(doc, 'steps', optional=True),
                return_=None if doc['return'] is None else float(doc['return']),
                end_reason=_str_field(doc, 'end_reason'),
                late_messages=_int_field(doc, 'late_messages'),
                message_counts=dict(counts),
                bag_start_ns=_int_field(doc, 'bag_start_ns', optional=True),
                bag_end_ns=_int_field(doc, 'bag_end_ns', optional=True))
        except KeyError as err:
            msg = f'run index episode lacks the field {err.args[0]!r}: {doc!r}'
            raise RunIndexError(msg) from err
        except (TypeError, ValueError) as err:
            msg = f'run index episode has a malformed field: {err}'
            raise RunIndexError(msg) from err
        if Path(record.path).is_absolute() or '..' in Path(record.path).parts:
            msg = f'run index episode path must be relative inside the run, got {record.path!r}'
            raise RunIndexError(msg)
        return record


def _int_field(doc: Mapping[str, Any], key: str, optional: bool = False) -> Any:
    value = doc[key]
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        msg = f'run index field {key!r} must be an int{" or null" if optional else ""}, ' \
              f'got {value!r}'
        raise RunIndexError(msg)
    return value


def _str_field(doc: Mapping[str, Any], key: str) -> str:
    value = doc[key]
    if not isinstance(value, str):
        msg = f'run index field {key!r} must be a string, got {value!r}'
        raise RunIndexError(msg)
    return value


class RunIndex:
    """``<bags_root>/<run_id>/index.json``: the episodes of a run (format in the module doc).

    :meth:`add` appends an episode and rewrites the file atomically (temp file, fsync,
    rename, directory fsync), so a reader sees the previous or the new list, never a part.
    """

    def __init__(self, run_dir: str | os.PathLike[str], run_id: str,
                 episodes: Sequence[EpisodeRecord] = (), created_utc: str | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.run_id = check_run_id(run_id)
        self._episodes: list[EpisodeRecord] = list(episodes)
        self.created_utc = created_utc or datetime.datetime.now(datetime.UTC).isoformat(
            timespec='seconds')

    @property
    def path(self) -> Path:
        return self.run_dir / INDEX_NAME

    @property
    def episodes(self) -> tuple[EpisodeRecord, ...]:
        return tuple(self._episodes)

    def episode_path(self, number: int) -> Path:
        return self.run_dir / episode_dir_name(number)

    def next_number(self) -> int:
        """One more than any indexed episode or existing episode directory (never reuse)."""
        numbers = [e.number for e in self._episodes]
        if self.run_dir.is_dir():
            numbers += [int(p.name) for p in self.run_dir.iterdir()
                        if p.name.isdigit() and p.is_dir()]
        return max(numbers) + 1 if numbers else 0

    def unindexed(self) -> list[Path]:
        """Episode directories without an index entry (a recorder crashed or is still open)."""
        indexed = {e.path for e in self._episodes}
        if not self.run_dir.is_dir():
            return []
        return sorted(p for p in self.run_dir.iterdir()
                      if p.is_dir() and p.name.isdigit() and p.name not in indexed)

    def add(self, record: EpisodeRecord) -> None:
        if any(e.number == record.number for e in self._episodes):
            msg = f'episode {record.number} is already in the run index {self.path}'
            raise RunIndexError(msg)
        # Only a saved entry counts: if the write fails, memory and file both stay as they were.
        self._save([*self._episodes, record])
        self._episodes.append(record)

    def to_json(self) -> dict[str, Any]:
        return self._doc(self._episodes)

    def save(self) -> None:
        self._save(self._episodes)

    def _doc(self, episodes: Sequence[EpisodeRecord]) -> dict[str, Any]:
        return {'format': RUN_INDEX_FORMAT, 'version': RUN_INDEX_VERSION,
                'run_id': self.run_id, 'created_utc': self.created_utc,
                'episodes': [e.to_json() for e in episodes]}

    def _save(self, episodes: Sequence[EpisodeRecord]) -> None:
        text = json.dumps(self._doc(episodes), indent=1, allow_nan=False) + '\n'
        atomic_write_bytes(self.path, text.encode(), overwrite=True)

    @classmethod
    def load(cls, run_dir: str | os.PathLike[str]) -> RunIndex:
        path = Path(run_dir) / INDEX_NAME
        try:
            doc = json.loads(path.read_text(encoding='utf-8'))
        except FileNotFoundError as err:
            msg = f'no run index at {path}'
            raise RunIndexError(msg) from err
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            msg = f'run index {path} is unreadable or not JSON: {err}'
            raise RunIndexError(msg) from err
        if not isinstance(doc, dict) or doc.get('format') != RUN_INDEX_FORMAT:
            got = doc.get('format') if isinstance(doc, dict) else type(doc).__name__
            msg = f'{path} is not a run index: format {got!r}, expected {RUN_INDEX_FORMAT!r}'
            raise RunIndexError(msg)
        if doc.get('version') != RUN_INDEX_VERSION:
            msg = (f'run index {path} has version {doc.get("version")!r}; this reader knows '
                   f'version {RUN_INDEX_VERSION}')
            raise RunIndexError(msg)
        episodes = doc.get('episodes')
        if not isinstance(episodes, list):
            msg = f'run index {path}: "episodes" must be a list, got {episodes!r}'
            raise RunIndexError(msg)
        try:
            run_id = check_run_id(doc.get('run_id'))
        except RecordingError as err:
            raise RunIndexError(f'run index {path}: {err}') from err
        return cls(run_dir, run_id, [EpisodeRecord.from_json(e) for e in episodes],
                   created_utc=str(doc.get('created_utc', '')) or None)


def open_run(bags_root: str | os.PathLike[str], run_id: str) -> RunIndex:
    """Open ``<bags_root>/<run_id>`` for recording: load its index, or create an empty one.

    Recording into an existing run continues the episode numbering; no bag is overwritten.
    """
    run_dir = Path(bags_root) / check_run_id(run_id)
    run_dir.mkdir(parents=True, exist_ok=True)
    if (run_dir / INDEX_NAME).exists():
        index = RunIndex.load(run_dir)
        if index.run_id != run_id:
            msg = f'run index {index.path} is of run {index.run_id!r}, not {run_id!r}'
            raise RunIndexError(msg)
        return index
    index = RunIndex(run_dir, run_id)
    index.save()
    return index


def read_run_index(run_dir: str | os.PathLike[str]) -> RunIndex:
    """Load ``<run_dir>/index.json`` (:class:`RunIndexError` if missing, corrupt or unknown)."""
    return RunIndex.load(run_dir)


def iter_episode_bags(run_dir: str | os.PathLike[str]) -> Iterator[tuple[EpisodeRecord, Path]]:
    """The indexed episodes of a run with their bag directories, in index order."""
    index = RunIndex.load(run_dir)
    for record in index.episodes:
        yield record, index.run_dir / record.path
