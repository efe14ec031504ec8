"""The episode bag writer.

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
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import threading
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import mcap
import yaml
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from idrrl_bags.errors import BagExistsError
from idrrl_bags.layout import (
    _MAX_STAMP_NS,
    LIBRARY,
    MCAP_PROFILE,
    MESSAGE_ENCODING,
    METADATA_NAME,
    ROSBAG2_VERSION,
    SCHEMA_ENCODING,
    STORAGE_IDENTIFIER,
)
from idrrl_common.atomic import atomic_write_bytes
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.arm import TopicSpec
from idrrl_interfaces.cdr import default_typestore
from idrrl_interfaces.errors import RecordingError
from idrrl_interfaces.qos import qos_profile_dict

# A Message record's opcode, length and fixed fields in one pack (the MCAP spec's layout).
_MESSAGE_HEAD = struct.Struct('<BQHIQQ')
_MESSAGE_FIELDS_LEN = 2 + 4 + 8 + 8


class _MessageAdder:
    """``mcap.Writer.add_message`` for a chunked writer, for the mcap version it was written
    against (1.6.0, pinned): the same bookkeeping of the writer's statistics and the chunk's
    message index, then the record packed in one ``struct.pack`` instead of a Message object
    and seven small writes and two seeks. Measured in the recorder's message callback (bench/
    recorder_throughput.py, the no-DDS part): the library's add_message was ~45% of it with the
    writer. The bytes written are the library's exactly (test_writer.py compares files). For
    any other mcap version, or a writer without chunks, :meth:`add` is None and the library's
    add_message is used."""

    VERSION = '1.6.0'

    def __init__(self, writer: McapWriter) -> None:
        self.add: Any = None
        if getattr(mcap, '__version__', None) != self.VERSION:
            return
        stats = getattr(writer, '_Writer__statistics', None)
        chunk = getattr(writer, '_Writer__chunk_builder', None)
        finalize = getattr(writer, '_Writer__finalize_chunk', None)
        size = getattr(writer, '_Writer__chunk_size', None)
        if stats is None or chunk is None or finalize is None or not isinstance(size, int):
            return
        buffer_of = chunk.record_writer
        indices = chunk.message_indices
        counts = stats.channel_message_counts
        pack = _MESSAGE_HEAD.pack
        opcode = int(Opcode.MESSAGE)

        def add(channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
            if stats.message_count == 0:
                stats.message_start_time = log_time
            else:
                stats.message_start_time = min(log_time, stats.message_start_time)
            stats.message_end_time = max(log_time, stats.message_end_time)
            counts[channel_id] += 1
            stats.message_count += 1
            if chunk.num_messages == 0:
                chunk.message_start_time = log_time
            else:
                chunk.message_start_time = min(chunk.message_start_time, log_time)
            chunk.message_end_time = max(chunk.message_end_time, log_time)
            index = indices.get(channel_id)
            if not index:
                index = indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
            buf = buffer_of._buffer
            index.records.append((log_time, buf.tell()))
            chunk.num_messages += 1
            buf.write(pack(opcode, _MESSAGE_FIELDS_LEN + len(data), channel_id, sequence,
                           log_time, log_time))
            buf.write(data)
            if buf.tell() > size:
                finalize()

        self.add = add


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
# libyaml's safe loader when present: a bag's metadata.yaml parses ~10x faster.
_YAML_LOADER: Any = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def yaml_load(text: str) -> Any:
    """The bags' YAML back (safe: plain data only; libyaml's parser when PyYAML has it), for
    every reader of ``metadata.yaml`` and of the offered QoS. Raises ``yaml.YAMLError``."""
    return yaml.load(text, Loader=_YAML_LOADER)


def yaml_dump(doc: Any) -> str:
    """``doc`` as the bags' YAML (block style, keys in their order; libyaml's emitter when
    PyYAML has it): ``metadata.yaml``, the MCAP's serialized metadata, the offered QoS."""
    return yaml.dump(doc, Dumper=_YAML_DUMPER, default_flow_style=False, sort_keys=False)


@lru_cache(maxsize=64)
def _qos_yaml(profiles_json: str) -> str:
    profiles = json.loads(profiles_json)
    return yaml_dump(profiles).strip() if profiles else ''


def offered_qos_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """A channel's ``offered_qos_profiles`` metadata as rosbag2's MCAP storage writes it: the
    profiles (rosbag2 metadata dicts) as a YAML list; '' for none. Cached: the same few
    profiles are written into every episode's bag."""
    return _qos_yaml(json.dumps([dict(q) for q in profiles]))


def offered_qos_list(text: str) -> list[dict[str, Any]]:
    """The profiles of a channel's ``offered_qos_profiles`` metadata (:func:`offered_qos_yaml`);
    [] for none, or for text that is not a YAML list (a damaged or foreign bag's)."""
    if not text:
        return []
    try:
        doc = yaml_load(text)
    except yaml.YAMLError:
        return []
    return [q for q in doc if isinstance(q, dict)] if isinstance(doc, list) else []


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
        self._stream: BinaryIO = open(self.mcap_path, 'xb')
        self._mcap = McapWriter(
            self._stream,
            chunk_size=self.flush_policy.max_bytes,
            compression=CompressionType.NONE,
            index_types=IndexType.ALL,
            enable_crcs=True,
        )
        self._mcap.start(profile=MCAP_PROFILE, library=LIBRARY)
        self._stream.flush()
        self._add_message = _MessageAdder(self._mcap).add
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
        qos_yaml = offered_qos_yaml(topic.offered_qos_profiles)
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
        if self._add_message is not None:
            self._add_message(channel.id, stamp_ns, payload, count & 0xFFFFFFFF)
        else:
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
            'serialized_metadata': yaml_dump(metadata['rosbag2_bagfile_information'])})
        self._mcap.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._closed = True
        text = yaml_dump(metadata)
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
