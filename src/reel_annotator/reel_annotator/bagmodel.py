"""Read-only model of episode bags for the reel: per-topic timelines from the MCAP indexes.

Qt-free and rclpy-free (the GUI talks to it from a worker thread; every public method is
thread-safe). Nothing is ever written into a bag directory: files are opened read-only.

What can be opened (:func:`open_path`)
    * a **run directory** (``index.json`` of :class:`idrrl_bags.run_index.RunIndex`) ->
      :class:`RunSource`: the indexed episodes plus the episode directories the index does not
      list (a recorder that crashed: ``complete=False``); a directory of numbered bag
      directories without ``index.json`` is a run of unindexed episodes only;
    * an **episode bag directory** (rosbag2: ``metadata.yaml`` and ``*.mcap``; several files of
      a split bag are merged into one timeline) -> :class:`EpisodeBag`;
    * a single **.mcap file** -> :class:`EpisodeBag`;
    * a **sqlite3** rosbag2 bag (``metadata.yaml`` with storage ``sqlite3`` and ``*.db3``
      files, or a single ``.db3`` file) -> :class:`EpisodeBag` (``storage == 'sqlite3'``):
      ``rosbags`` opens it (metadata, connections, message definitions); the timeline is one
      query of log time and row id per file (no message data), a message is one query by row
      id. The database is opened read-only and immutable (no ``-shm``/``-wal`` file is made).
      Compressed sqlite3 bags are refused with a message saying so.

    Anything else (missing, empty, not a bag, corrupt) raises :class:`BagOpenError` naming the
    path and what is wrong.

How the timeline is built (no message is decoded or even read)
    :func:`idrrl_bags.mcap_index.index_from_summary` reads the summary section (schemas,
    channels, statistics and one ChunkIndex per chunk, which gives the byte range of the
    chunk's MessageIndex records). The MessageIndex records hold the log time and position
    of every message; the ``mcap`` library does not expose them through its reader API, so
    they are parsed there (record opcode ``0x07``: channel id, then ``(log_time u64, offset
    u64)`` pairs). A well-formed file is mapped into memory and all its ChunkIndex and
    MessageIndex records are read and checked with numpy at once, the chunks' CRCs computed
    on the mapping (in threads for a large file); anything unexpected takes the ``mcap``
    reader's path (one ``pread`` and one Python parse per chunk), which gives the same index
    (5,000,000 messages: 0.6-1.3 s against ~2.9 s). The result is :attr:`TopicTrack.stamps_ns`
    (int64, sorted) plus, privately, each message's offset in its chunk (uint32) and the
    chunk of each run of messages: 12 bytes per message, no message data. The statistics'
    message count is checked against the indexes (a mismatch, or a chunk without a message
    index, means a linear read instead). ``bench/reel_open.py`` measures both paths against
    the bag size.

Truncated or unindexed files (salvage)
    A file whose writer did not close it (a crash) has no footer, summary or closing magic.
    It is read front to back with ``mcap.stream_reader.StreamReader`` (records as they come;
    each chunk is checked against its CRC and its message headers are walked, without
    decoding the messages) up to the last complete chunk: ``salvaged`` is True and
    ``warnings`` says how far the read got. The same linear read serves a complete file
    without usable message indexes (``salvaged`` False, with a warning).

Damaged chunks
    Every chunk is read and checked at open (``verify_chunks=True``, the default: its CRC,
    and the decompression of a zstd/lz4 chunk, bounded in size). A damaged chunk -- one of
    our uncompressed chunks failing its CRC, a compressed one with flipped bytes -- is left
    out: the bag opens with the readable chunks, :attr:`EpisodeBag.damaged` lists each
    damaged chunk (:class:`idrrl_bags.salvage.DamagedChunk`: byte offset, log-time range,
    messages lost, why) and ``warnings`` names it. Seeking into its range shows the last
    readable message before it. The linear read (salvage) skips a damaged chunk the same way
    and goes on with the next record (counting its messages from the message indexes that
    follow it). A chunk found damaged only later (``verify_chunks=False``, or the file changed
    after the open) gives a :class:`DecodedMessage` with ``msg=None`` and ``error`` set.
    Errors: only those of :mod:`reel_annotator.errors` (``BAG_MODEL_ERRORS``).

Decoding on demand
    :meth:`EpisodeBag.message` reads one message's chunk (an LRU cache of decompressed chunks,
    bounded in bytes) and decodes its CDR with the rosbags ROS2_JAZZY typestore. A type the
    typestore lacks is registered from the bag's own ``ros2msg`` schema when possible;
    otherwise the message is still listed and returned with ``msg=None`` and its raw bytes.
    Decoded messages are kept in a small LRU cache (``message_cache`` entries).

Time
    Every time is the bag's **log time** in integer nanoseconds (what the recorder wrote as
    the MCAP log time: the recorder's clock at receipt, which is sim time when it runs with
    ``use_sim_time``). Annotation spans are in this time.

API (the contract shared with the GUI; deviations from the first draft are marked *added*)::

    class BagOpenError(ReelError)
    TopicTrack(name, type_name, qos_yaml, stamps_ns)     .count, .qos_profiles() *added*
    EpisodeBag: path, run_id, episode, start_ns, end_ns, tracks, salvaged, warnings,
                mcap_paths *added*, message_count *added*, duration_ns *added*,
                damaged *added*, storage *added* ('mcap' or 'sqlite3')
        message(topic, index) -> DecodedMessage
        latest_at(topic, t_ns) -> DecodedMessage | None   (last message with stamp <= t_ns)
        index_at(topic, t_ns) -> int   *added* (index of latest_at, -1 if none)
        messages_between(topic, t0_ns, t1_ns) -> Iterator[DecodedMessage]  (t0 <= t <= t1)
        series(topic, max_messages=...) -> dict[str, np.ndarray]
        close(); context manager
    DecodedMessage(topic, type_name, log_time_ns, index, msg, raw, fields, error *added*)
    EpisodeEntry(number, path, start_ns, end_ns, return_, steps, complete,
                 sim_episode *added*, end_reason *added*, message_count *added*)
    RunSource(path): path, run_id, episodes, warnings *added*, annotations_path *added*,
                     entry(number) *added*, open_episode(number) -> EpisodeBag
    open_path(path) -> RunSource | EpisodeBag

:meth:`EpisodeBag.series` decodes every message of one (small) topic into numeric columns:
``'stamp_ns'`` (log time), ``'header_stamp_ns'`` (if the type has a header) and one column per
numeric field, dotted like ``'vector.x'`` (fixed-length numeric arrays, e.g. JointState
``'position'``, become 2-D columns). For ``/reward`` (geometry_msgs/Vector3Stamped) it adds
the contract's names: ``'reward'`` (vector.x), ``'status'`` and ``'episode'`` (vector.y and
vector.z as int64; -1 where not a whole number) and ``'return'``: the running sum of the
rewards within each episode (reset at a START status; a state re-published with the same
header stamp counts once), as the recorder counts an episode's return.
"""

from __future__ import annotations

import contextlib
import math
import os
import sqlite3
import struct
import threading
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

from idrrl_bags.errors import ChunkReadError, RecordingError
from idrrl_bags.layout import INDEX_NAME, MCAP_MAGIC, METADATA_NAME
from idrrl_bags.mcap_index import (
    Block,
    ChannelMeta,
    FileIndex,
    Locations,
    NeedLinearScan,
    Parts,
    ends_with_magic,
    index_by_scan,
    index_from_summary,
    message_at,
    message_in_chunk,
    read_chunk,
)
from idrrl_bags.run_index import RunIndex, check_run_id
from idrrl_bags.salvage import DamagedChunk
from idrrl_bags.writer import offered_qos_list, offered_qos_yaml, yaml_load
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.cdr import default_typestore
from reel_annotator.errors import BagOpenError, BagReadError, UnknownTopicError

__all__ = [
    'BagOpenError',
    'DecodedMessage',
    'EpisodeBag',
    'EpisodeEntry',
    'RunSource',
    'TopicTrack',
    'open_path',
]

MCAP_SUFFIX = '.mcap'
SQLITE_SUFFIX = '.db3'
_SQLITE_BLOCK = -2  # Block.offset of the messages of a sqlite3 file (offsets are row ids)
DEFAULT_MESSAGE_CACHE = 256
DEFAULT_CHUNK_CACHE_BYTES = 64 * 2**20
DEFAULT_SERIES_LIMIT = 500_000
# Sequences of sub-messages longer than this are cut in DecodedMessage.fields (the inspector).
MAX_FLAT_SEQUENCE = 64

_CHUNK_FIXED = struct.Struct('<QQQII')  # start, end, uncompressed size, crc, compression len
_NUMERIC_KINDS = 'biuf'


# --------------------------------------------------------------------------------------------
# Public records
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class TopicTrack:
    """One topic of a bag: its type, recorded QoS and the log time of every message."""

    name: str
    type_name: str
    """ROS 2 type, e.g. ``sensor_msgs/msg/JointState`` (the MCAP schema name)."""
    qos_yaml: str | None
    """The publishers' offered QoS as rosbag2 stores it (a YAML list), None if not recorded."""
    stamps_ns: np.ndarray
    """int64, sorted ascending (read-only): log time of every message of the topic."""

    @property
    def count(self) -> int:
        return int(self.stamps_ns.shape[0])

    def qos_profiles(self) -> list[dict[str, Any]]:
        """The recorded QoS profiles as dicts (``[]`` if none or unparsable)."""
        return offered_qos_list(self.qos_yaml or '')


@dataclass(frozen=True, eq=False)
class DecodedMessage:
    """One message, decoded on demand."""

    topic: str
    type_name: str
    log_time_ns: int
    index: int
    """Position in :attr:`TopicTrack.stamps_ns`."""
    msg: Any | None
    """The rosbags-decoded message; None if the type is unknown or the bytes did not decode."""
    raw: bytes
    """The CDR bytes as recorded."""
    fields: dict[str, Any]
    """Flattened ``dotted.field -> value`` for a raw/inspector view (``{}`` without ``msg``)."""
    error: str | None = None
    """Why ``msg`` is None (unknown type, undecodable bytes); None when decoded."""


@dataclass(frozen=True)
class EpisodeEntry:
    """One episode of a run, as the run index lists it (or an unindexed bag directory)."""

    number: int
    """The recorder's episode number (directory name); annotations use it."""
    path: Path
    """The episode's bag directory."""
    start_ns: int | None
    """First log time in the bag (the index's ``bag_start_ns``); None if not indexed."""
    end_ns: int | None
    """Last log time in the bag (``bag_end_ns``); None if not indexed."""
    return_: float | None
    steps: int | None
    complete: bool
    """Indexed and closed by its recorder (``metadata.yaml`` present); False: salvage it."""
    sim_episode: int | None = None
    """The simulator's episode number (``/reward`` vector.z), if known."""
    end_reason: str | None = None
    message_count: int | None = None


# --------------------------------------------------------------------------------------------
# The episode bag
# --------------------------------------------------------------------------------------------

def _bag_files(path: Path) -> tuple[Path, list[Path], dict[str, Any] | None, list[str]]:
    """(bag directory, storage files, rosbag2 metadata or None, warnings) of a dir or a file.

    The files are MCAP files, or the ``.db3`` files of a sqlite3 bag."""
    warnings: list[str] = []
    if path.is_file():
        if path.suffix not in (MCAP_SUFFIX, SQLITE_SUFFIX):
            msg = (f'{path} is not a bag: expected a {MCAP_SUFFIX} or {SQLITE_SUFFIX} file or '
                   'a bag directory')
            raise BagOpenError(msg)
        return path.parent, [path], None, warnings
    if not path.is_dir():
        msg = f'{path} does not exist' if not path.exists() else f'{path} is not a bag'
        raise BagOpenError(msg)
    metadata = None
    meta_path = path / METADATA_NAME
    if meta_path.is_file():
        try:
            doc = yaml_load(meta_path.read_text(encoding='utf-8'))
            metadata = doc['rosbag2_bagfile_information']
            if not isinstance(metadata, dict):
                raise TypeError('rosbag2_bagfile_information is not a mapping')
        except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as err:
            warnings.append(f'{METADATA_NAME} is unreadable and was ignored: {err}')
            metadata = None
    storage = str(metadata.get('storage_identifier') or '') if metadata is not None else ''
    if storage not in ('', 'mcap', 'sqlite3'):
        msg = (f'{path} is a rosbag2 bag of storage {storage!r}, which the reel cannot read '
               '(it reads mcap and sqlite3)')
        raise BagOpenError(msg)
    suffix = MCAP_SUFFIX
    if storage == 'sqlite3' or (not storage and not any(path.glob(f'*{MCAP_SUFFIX}'))
                                and any(path.glob(f'*{SQLITE_SUFFIX}'))):
        suffix = SQLITE_SUFFIX
    files = sorted(p for p in path.glob(f'*{suffix}') if p.is_file())
    if metadata is not None:
        listed = metadata.get('relative_file_paths') or []
        if listed and all(isinstance(p, str) for p in listed):
            ordered = [path / p for p in listed if (path / p).is_file()]
            missing = [p for p in listed if not (path / p).is_file()]
            if missing:
                warnings.append(f'files listed in {METADATA_NAME} are missing: {missing}')
            files = ordered + [p for p in files if p not in ordered]
    else:
        warnings.append(f'no usable {METADATA_NAME}: the recorder did not close this bag')
    if not files:
        what = 'an empty directory' if not any(path.iterdir()) else 'a directory'
        msg = f'{path} is not a bag: {what} without any {suffix} file'
        raise BagOpenError(msg)
    return path, files, metadata, warnings


def _metadata_topics(metadata: dict[str, Any] | None) -> dict[str, tuple[str, Any, int | None]]:
    """topic -> (type, offered_qos_profiles, message_count) from rosbag2 metadata."""
    out: dict[str, tuple[str, Any, int | None]] = {}
    if metadata is None:
        return out
    for entry in metadata.get('topics_with_message_count') or []:
        try:
            meta = entry['topic_metadata']
            out[str(meta['name'])] = (str(meta.get('type', '')),
                                      meta.get('offered_qos_profiles'),
                                      entry.get('message_count'))
        except (KeyError, TypeError):
            continue
    return out


def _qos_to_yaml(value: Any) -> str | None:
    """A topic's offered QoS in ``metadata.yaml`` (YAML text, or the list rosbag2 9 writes) as
    the channel metadata's YAML; None for none."""
    if isinstance(value, str):
        return value or None
    if isinstance(value, list) and value:
        return offered_qos_yaml([q for q in value if isinstance(q, dict)]) or None
    return None


def _identify(bag_dir: Path) -> tuple[str | None, int | None]:
    """(run_id, episode number) of a bag directory inside a run, as far as it can be told."""
    run_dir = bag_dir.parent
    if (run_dir / INDEX_NAME).is_file():
        try:
            index = RunIndex.load(run_dir)
        except RecordingError:
            index = None
        if index is not None:
            for record in index.episodes:
                if (run_dir / record.path).resolve() == bag_dir.resolve():
                    return index.run_id, record.number
            number = int(bag_dir.name) if bag_dir.name.isdigit() else None
            return index.run_id, number
    if bag_dir.name.isdigit():
        try:
            run_id: str | None = check_run_id(run_dir.name)
        except RecordingError:
            run_id = None
        return run_id, int(bag_dir.name)
    return None, None


def _flatten(obj: Any, prefix: str, out: dict[str, Any]) -> None:
    for f in fields(obj):
        name = f.name
        if name.startswith('__'):
            continue
        value = getattr(obj, name)
        key = prefix + name
        if is_dataclass(value):
            _flatten(value, key + '.', out)
        elif isinstance(value, list) and value and is_dataclass(value[0]):
            for i, item in enumerate(value[:MAX_FLAT_SEQUENCE]):
                _flatten(item, f'{key}[{i}].', out)
            if len(value) > MAX_FLAT_SEQUENCE:
                out[key + '.length'] = len(value)
        else:
            out[key] = value


def flatten_message(msg: Any) -> dict[str, Any]:
    """``dotted.field -> value`` of a rosbags message (sequences of messages as ``f[i].x``)."""
    out: dict[str, Any] = {}
    if is_dataclass(msg):
        _flatten(msg, '', out)
    return out


class EpisodeBag:
    """One episode bag (a rosbag2 directory or a single .mcap file), opened read-only.

    ``path`` is what was opened; ``mcap_paths`` the files read. ``run_id`` and ``episode``
    come from the caller (:meth:`RunSource.open_episode`) or, for a bag opened on its own,
    from the run index of the parent directory (else a numeric directory name), else None.
    ``start_ns``/``end_ns`` are the first and last log time (both 0 for a bag without
    messages). ``tracks`` has one :class:`TopicTrack` per topic, in the order the bag
    registered them. ``custom_data`` is the ``custom_data`` of its ``metadata.yaml`` (the
    recorder's ``run_id``, ``episode``, ``domain``, ...; empty without one). See the module
    docstring for how the index is built and what ``salvaged`` means.
    """

    def __init__(self, path: str | os.PathLike[str], *, run_id: str | None = None,
                 episode: int | None = None, typestore: Any = None,
                 message_cache: int = DEFAULT_MESSAGE_CACHE,
                 chunk_cache_bytes: int = DEFAULT_CHUNK_CACHE_BYTES,
                 verify_chunks: bool = True) -> None:
        self.path = Path(path)
        self._lock = threading.RLock()
        self._verify = bool(verify_chunks)
        self.damaged: tuple[DamagedChunk, ...] = ()
        self.storage = 'mcap'
        self._handles: list[IO[bytes]] = []
        self._sqlite: dict[int, sqlite3.Connection] = {}
        self._blocks: list[Block] = []
        self._locations: dict[str, Locations] = {}
        self._message_cache: OrderedDict[tuple[str, int], DecodedMessage] = OrderedDict()
        self._message_cache_size = max(0, int(message_cache))
        self._chunk_cache: OrderedDict[int, bytes] = OrderedDict()
        self._chunk_cache_bytes = 0
        self._chunk_cache_limit = max(0, int(chunk_cache_bytes))
        self._series_cache: dict[str, dict[str, np.ndarray]] = {}
        # Typestores are resolved on the first decode: building one is not part of the open.
        self._typestore_arg = typestore
        self._private_typestore: Any = None   # a fresh store for types learnt from schemas
        self._stores: dict[str, Any] = {}     # type -> the typestore that decodes it
        self._decodable: dict[str, str | None] = {}  # type -> None (ok) or why not
        self._schemas: dict[str, tuple[str, bytes]] = {}
        self._closed = False
        try:
            self._open(run_id, episode)
        except BagOpenError:
            self._close_handles()
            raise
        except Exception as err:  # anything unexpected is still "this path cannot be opened"
            self._close_handles()
            msg = f'{self.path} cannot be opened as a bag: {type(err).__name__}: {err}'
            raise BagOpenError(msg) from err

    # -- opening -----------------------------------------------------------------------------

    def _open(self, run_id: str | None, episode: int | None) -> None:
        bag_dir, files, metadata, dir_warnings = _bag_files(self.path)
        warnings: list[str] = []  # the files' own first (truncation), then the directory's
        self.mcap_paths = tuple(files)
        if run_id is None and episode is None:
            run_id, episode = _identify(bag_dir)
        self.run_id = run_id
        self.episode = episode
        salvaged = False
        merged: dict[str, tuple[ChannelMeta, list[Parts]]] = {}
        starts: list[int] = []
        ends: list[int] = []
        damaged: list[DamagedChunk] = []
        sqlite = bool(files) and files[0].suffix == SQLITE_SUFFIX
        indexes: Iterable[FileIndex]
        if sqlite:
            self.storage = 'sqlite3'
            indexes = self._index_sqlite(bag_dir, files, metadata)
        else:
            indexes = (self._index_file(i, f, warnings, multi=len(files) > 1)
                       for i, f in enumerate(files))
        for file_no, index in enumerate(indexes):
            salvaged = salvaged or not index.complete
            label = f'{files[file_no].name}: ' if len(files) > 1 else ''
            for d in index.damaged:
                damaged.append(d)
                warnings.append(f'{label}{d.describe()}; its messages are left out')
            if index.stats_start_ns is not None and index.stats_end_ns is not None:
                starts.append(index.stats_start_ns)
                ends.append(index.stats_end_ns)
            for cid in sorted(index.channels):
                meta = index.channels[cid]
                known = merged.get(meta.topic)
                if known is None:
                    merged[meta.topic] = (meta, [index.parts[cid]])
                elif known[0].type_name != meta.type_name:
                    warnings.append(f'topic {meta.topic!r} appears with type {meta.type_name!r}'
                                    f' besides {known[0].type_name!r}; those messages are '
                                    'not shown')
                else:
                    known[1].append(index.parts[cid])
        meta_topics = _metadata_topics(metadata)
        tracks: dict[str, TopicTrack] = {}
        for topic, (meta, parts_list) in merged.items():
            stamps, locations = _merge_parts(parts_list)
            qos = meta.qos_yaml
            listed = meta_topics.get(topic)
            if qos is None and listed is not None:
                qos = _qos_to_yaml(listed[1])
            type_name = meta.type_name or (listed[0] if listed else '')
            stamps.setflags(write=False)
            tracks[topic] = TopicTrack(topic, type_name, qos, stamps)
            self._locations[topic] = locations
            self._schemas[type_name] = (meta.schema_encoding, meta.schema_data)
            if listed is not None and listed[2] is not None and listed[2] != stamps.shape[0] \
                    and not salvaged:
                warnings.append(f'{topic}: {METADATA_NAME} counts {listed[2]} messages, the '
                                f'MCAP index {stamps.shape[0]}')
        warnings.extend(dir_warnings)
        if salvaged and not tracks:
            msg = (f'{self.path} is a truncated bag with nothing recoverable: '
                   f'{"; ".join(warnings)}')
            raise BagOpenError(msg)
        self.tracks = tracks
        # What the writer noted about the episode (the recorder's run_id, episode, domain, ...);
        # empty for a bag without metadata.yaml (salvaged).
        custom = metadata.get('custom_data') if metadata is not None else None
        self.custom_data: dict[str, str] = (
            {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {})
        nonempty = [t.stamps_ns for t in tracks.values() if t.count]
        if nonempty:
            starts.append(min(int(s[0]) for s in nonempty))
            ends.append(max(int(s[-1]) for s in nonempty))
        self.start_ns = min(starts) if starts else 0
        self.end_ns = max(ends) if ends else 0
        if not nonempty:
            warnings.append('the bag holds no messages')
        self.salvaged = salvaged
        self.damaged = tuple(damaged)
        self.warnings = tuple(warnings)

    def _index_sqlite(self, bag_dir: Path, files: list[Path],
                      metadata: dict[str, Any] | None) -> list[FileIndex]:
        """Index a sqlite3 bag: rosbags opens it (metadata, connections, message
        definitions); the timeline is one query per file (log time and row id of every
        message, no data), a message one query by row id."""
        from rosbags.rosbag2 import Reader
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

        reader: Any = Reader(bag_dir) if metadata is not None else Sqlite3Reader(files[0])
        try:
            reader.open()
        except Exception as err:  # rosbags raises ReaderError, apsw errors, KeyError...
            msg = (f'{self.path} is not a readable sqlite3 bag: {type(err).__name__}: {err}')
            raise BagOpenError(msg) from err
        try:
            compression = getattr(reader, 'compression_format', None)
            if compression:
                msg = (f'{self.path} is a compressed sqlite3 bag ({compression}, '
                       f'{getattr(reader, "compression_mode", "")} mode): the reel reads '
                       'uncompressed sqlite3 bags; decompress or convert it to MCAP first')
                raise BagOpenError(msg)
            formats = {'MSG': 'ros2msg', 'IDL': 'ros2idl'}
            defs = {c.topic: (formats.get(c.msgdef.format.name, ''), c.msgdef.data.encode())
                    for c in reader.connections}
        finally:
            reader.close()
        out: list[FileIndex] = []
        for file_no, path in enumerate(files):
            try:
                db = sqlite3.connect(f'{path.resolve().as_uri()}?mode=ro&immutable=1',
                                     uri=True, check_same_thread=False)
                self._sqlite[file_no] = db
                columns = {row[1] for row in db.execute('PRAGMA table_info(topics)')}
                qos = 'offered_qos_profiles' if 'offered_qos_profiles' in columns else "''"
                topics = db.execute(f'SELECT id, name, type, {qos} FROM topics').fetchall()
                rows = np.asarray(db.execute(
                    'SELECT topic_id, timestamp, id FROM messages ORDER BY timestamp, id'
                ).fetchall(), dtype=np.int64).reshape(-1, 3)
            except (sqlite3.Error, ValueError, OverflowError) as err:
                msg = f'{path} is not a readable sqlite3 bag: {type(err).__name__}: {err}'
                raise BagOpenError(msg) from err
            block = len(self._blocks)
            self._blocks.append(Block(file_no, _SQLITE_BLOCK, 0))
            channels: dict[int, ChannelMeta] = {}
            parts: dict[int, Parts] = {}
            for tid, name, type_name, qos_yaml in topics:
                encoding, data = defs.get(name, ('', b''))
                channels[tid] = ChannelMeta(str(name), str(type_name), qos_yaml or None,
                                             encoding, data)
                mine = rows[rows[:, 0] == tid]
                n = int(mine.shape[0])
                parts[tid] = Parts(mine[:, 1].copy(), mine[:, 2].copy(),
                                    np.asarray([block] if n else [], dtype=np.int32),
                                    np.asarray([n] if n else [], dtype=np.int64))
            out.append(FileIndex(channels, parts, True, []))
        return out

    def _index_file(self, file_no: int, mcap_path: Path, warnings: list[str],
                    multi: bool) -> FileIndex:
        label = f'{mcap_path.name}: ' if multi else ''
        try:
            handle = mcap_path.open('rb')
        except OSError as err:
            msg = f'{mcap_path} cannot be read: {err}'
            raise BagOpenError(msg) from err
        self._handles.append(handle)
        size = os.fstat(handle.fileno()).st_size
        if size == 0:
            msg = f'{mcap_path} is empty (0 bytes): not a bag'
            raise BagOpenError(msg)
        head = handle.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            msg = (f'{mcap_path} is not an MCAP file (it starts with {head[:8]!r}, not the '
                   f'MCAP magic): corrupt or not a bag')
            raise BagOpenError(msg)
        n_blocks = len(self._blocks)
        if ends_with_magic(handle, size):
            try:
                return index_from_summary(handle, file_no, self._blocks, size, self._verify)
            except NeedLinearScan as why:
                del self._blocks[n_blocks:]
                index = index_by_scan(handle, file_no, self._blocks, size)
                note = (f'{label}read front to back because {why}'
                        if index.complete else f'{label}{why}; salvaged')
                warnings.append(note)
                warnings.extend(label + w for w in index.warnings)
                return index
        index = index_by_scan(handle, file_no, self._blocks, size)
        warnings.extend(label + w for w in index.warnings)
        return index

    # -- properties --------------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.tracks.values())

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns

    @property
    def closed(self) -> bool:
        return self._closed

    def track(self, topic: str) -> TopicTrack:
        try:
            return self.tracks[topic]
        except KeyError:
            msg = f'bag {self.path} has no topic {topic!r}; it has {list(self.tracks)}'
            raise UnknownTopicError(msg) from None

    # -- reading -----------------------------------------------------------------------------

    def message(self, topic: str, index: int) -> DecodedMessage:
        """Message ``index`` (0-based, in log-time order) of ``topic``, decoded on demand."""
        track = self.track(topic)
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            msg = f'message index must be an int, got {index!r}'
            raise TypeError(msg)
        index = int(index)
        if not 0 <= index < track.count:
            msg = f'{topic} has {track.count} messages; index {index} is out of range'
            raise IndexError(msg)
        key = (topic, index)
        with self._lock:
            cached = self._message_cache.get(key)
            if cached is not None:
                self._message_cache.move_to_end(key)
                return cached
            self._check_open()
            try:
                decoded = self._decode(track, index)
            except BagReadError as err:  # found damaged now (unverified, or the file changed)
                decoded = DecodedMessage(topic, track.type_name, int(track.stamps_ns[index]),
                                         index, None, b'', {}, f'unreadable: {err}')
            if self._message_cache_size:
                self._message_cache[key] = decoded
                if len(self._message_cache) > self._message_cache_size:
                    self._message_cache.popitem(last=False)
            return decoded

    def index_at(self, topic: str, t_ns: int) -> int:
        """Index of the last message of ``topic`` with log time ``<= t_ns``; -1 if none."""
        stamps = self.track(topic).stamps_ns
        return int(np.searchsorted(stamps, int(t_ns), side='right')) - 1

    def latest_at(self, topic: str, t_ns: int) -> DecodedMessage | None:
        """The last message of ``topic`` with log time ``<= t_ns`` (None before the first)."""
        i = self.index_at(topic, t_ns)
        return None if i < 0 else self.message(topic, i)

    def messages_between(self, topic: str, t0_ns: int, t1_ns: int) -> Iterator[DecodedMessage]:
        """The messages of ``topic`` with ``t0_ns <= log time <= t1_ns``, in order."""
        stamps = self.track(topic).stamps_ns
        lo = int(np.searchsorted(stamps, int(t0_ns), side='left'))
        hi = int(np.searchsorted(stamps, int(t1_ns), side='right'))
        for i in range(lo, hi):
            yield self.message(topic, i)

    def raw(self, topic: str, index: int) -> tuple[int, bytes]:
        """``(log_time_ns, CDR bytes)`` of one message, without decoding it."""
        track = self.track(topic)
        if not 0 <= int(index) < track.count:
            msg = f'{topic} has {track.count} messages; index {index} is out of range'
            raise IndexError(msg)
        with self._lock:
            return self._read_raw(topic, int(index))

    def series(self, topic: str, max_messages: int = DEFAULT_SERIES_LIMIT
               ) -> dict[str, np.ndarray]:
        """Numeric columns of every message of a small topic (see the module docstring).

        Decodes each message once (the result is cached; arrays are read-only). A topic of
        more than ``max_messages`` messages raises :class:`BagReadError` (use
        :meth:`messages_between` on a window instead); one of an unknown type gives only
        ``'stamp_ns'``.
        """
        track = self.track(topic)
        with self._lock:
            cached = self._series_cache.get(topic)
            if cached is not None:
                return dict(cached)
            if track.count > max_messages:
                msg = (f'{topic} has {track.count} messages, more than max_messages='
                       f'{max_messages} for a series')
                raise BagReadError(msg)
            columns = self._build_series(track)
            for arr in columns.values():
                arr.setflags(write=False)
            self._series_cache[topic] = columns
            return dict(columns)

    def close(self) -> None:
        """Close the files and drop the caches (idempotent)."""
        with self._lock:
            self._closed = True
            self._close_handles()
            self._message_cache.clear()
            self._chunk_cache.clear()
            self._chunk_cache_bytes = 0
            self._series_cache.clear()

    def __enter__(self) -> EpisodeBag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        flag = ', salvaged' if getattr(self, 'salvaged', False) else ''
        return (f'EpisodeBag({str(self.path)!r}, {len(getattr(self, "tracks", {}))} topics, '
                f'{self.message_count if hasattr(self, "tracks") else 0} messages{flag})')

    # -- internals ---------------------------------------------------------------------------

    def _close_handles(self) -> None:
        for handle in self._handles:
            with contextlib.suppress(OSError):
                handle.close()
        self._handles = []
        for db in self._sqlite.values():
            with contextlib.suppress(sqlite3.Error):
                db.close()
        self._sqlite = {}

    def _check_open(self) -> None:
        if self._closed:
            msg = f'bag {self.path} is closed'
            raise BagReadError(msg)

    def _chunk_data(self, block_no: int) -> bytes:
        data = self._chunk_cache.get(block_no)
        if data is not None:
            self._chunk_cache.move_to_end(block_no)
            return data
        block = self._blocks[block_no]
        handle = self._handles[block.file]
        where = f'{self.mcap_paths[block.file]} (chunk at byte {block.offset})'
        try:
            data = read_chunk(handle, block.offset, block.length)
        except ChunkReadError as err:
            raise BagReadError(f'{where}: {err}') from err
        except Exception as err:  # OSError, McapError, struct.error, MemoryError, ...
            msg = f'{where} cannot be read: {type(err).__name__}: {err}'
            raise BagReadError(msg) from err
        if self._chunk_cache_limit:
            self._chunk_cache[block_no] = data
            self._chunk_cache_bytes += len(data)
            while self._chunk_cache_bytes > self._chunk_cache_limit and \
                    len(self._chunk_cache) > 1:
                _, old = self._chunk_cache.popitem(last=False)
                self._chunk_cache_bytes -= len(old)
        return data

    def _read_raw(self, topic: str, index: int) -> tuple[int, bytes]:
        """``(log time, bytes)`` of one message; :class:`BagReadError` whatever goes wrong
        (the indexes of a damaged file can point anywhere)."""
        self._check_open()
        try:
            return self._read_raw_unchecked(topic, index)
        except BagReadError:
            raise
        except Exception as err:  # struct.error, OverflowError, MemoryError, ...
            msg = f'{topic}[{index}] cannot be read: {type(err).__name__}: {err}'
            raise BagReadError(msg) from err

    def _read_raw_unchecked(self, topic: str, index: int) -> tuple[int, bytes]:
        loc = self._locations[topic]
        block_no = loc.block(index)
        offset = int(loc.offsets[index])
        block = self._blocks[block_no]
        if block.offset >= 0:
            data = self._chunk_data(block_no)
            try:
                return message_in_chunk(data, offset)
            except ChunkReadError as err:
                raise BagReadError(f'{topic}[{index}]: {err}') from err
        if block.offset == _SQLITE_BLOCK:
            try:
                row = self._sqlite[block.file].execute(
                    'SELECT timestamp, data FROM messages WHERE id = ?', (offset,)).fetchone()
            except (sqlite3.Error, KeyError) as err:
                msg = f'{topic}[{index}]: row {offset} of {self.mcap_paths[block.file]}: {err}'
                raise BagReadError(msg) from err
            if row is None:
                msg = f'{topic}[{index}]: row {offset} is gone from {self.mcap_paths[block.file]}'
                raise BagReadError(msg)
            return int(row[0]), bytes(row[1])
        try:
            return message_at(self._handles[block.file], offset)
        except ChunkReadError as err:
            raise BagReadError(f'{topic}[{index}]: {err}') from err

    def _why_undecodable(self, type_name: str) -> str | None:
        """None if ``type_name`` can be decoded (registering it from the bag's schema)."""
        if type_name in self._decodable:
            return self._decodable[type_name]
        why: str | None = None
        base = self._typestore_arg if self._typestore_arg is not None else default_typestore()
        if not type_name:
            why = 'the bag records no type for this topic'
        elif type_name in base.fielddefs:
            self._stores[type_name] = base
        else:
            encoding, data = self._schemas.get(type_name, ('', b''))
            why = self._register_from_schema(type_name, encoding, data)
        self._decodable[type_name] = why
        return why

    def _register_from_schema(self, type_name: str, encoding: str, data: bytes) -> str | None:
        """Learn ``type_name`` from the bag's ros2msg schema into a bag-private typestore."""
        if encoding != 'ros2msg' or not data:
            return (f'type {type_name!r} is unknown to the ROS2_JAZZY typestore and the bag '
                    f'has no ros2msg definition of it (schema encoding {encoding!r})')
        try:
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore

            if self._private_typestore is None:
                self._private_typestore = get_typestore(Stores.ROS2_JAZZY)
            store = self._private_typestore
            # Only the missing types: a standard type is never redefined by a bag.
            types = {k: v for k, v in get_types_from_msg(data.decode(), type_name).items()
                     if k not in store.fielddefs}
            store.register(types)
        except Exception as err:  # rosbags raises several types on a bad definition
            return (f'type {type_name!r} is unknown and its recorded definition does not '
                    f'parse: {type(err).__name__}: {err}')
        self._stores[type_name] = store
        return None

    def _decode(self, track: TopicTrack, index: int) -> DecodedMessage:
        log_time, raw = self._read_raw(track.name, index)
        why = self._why_undecodable(track.type_name)
        msg: Any = None
        flat: dict[str, Any] = {}
        if why is None:
            try:
                msg = self._stores[track.type_name].deserialize_cdr(raw, track.type_name)
                flat = flatten_message(msg)
            except Exception as err:  # corrupt CDR raises anything from struct to IndexError
                msg = None
                why = f'CDR bytes do not decode as {track.type_name}: {type(err).__name__}: {err}'
        return DecodedMessage(track.name, track.type_name, log_time, index, msg, raw, flat, why)

    def _build_series(self, track: TopicTrack) -> dict[str, np.ndarray]:
        columns: dict[str, np.ndarray] = {'stamp_ns': np.array(track.stamps_ns, dtype=np.int64)}
        if track.count == 0 or self._why_undecodable(track.type_name) is not None:
            return columns
        store = self._stores[track.type_name]
        values: dict[str, list[Any]] = {}
        keys: list[str] | None = None
        header_ns: list[int] = []
        has_header = False
        for i in range(track.count):
            _, raw = self._read_raw(track.name, i)
            try:
                msg = store.deserialize_cdr(raw, track.type_name)
            except Exception as err:  # corrupt CDR
                text = f'{track.name}[{i}] does not decode: {type(err).__name__}: {err}'
                raise BagReadError(text) from err
            flat = flatten_message(msg)
            if keys is None:
                keys = [k for k, v in flat.items() if _is_numeric(v)]
                has_header = 'header.stamp.sec' in flat and 'header.stamp.nanosec' in flat
                values = {k: [] for k in keys}
            for k in keys:
                values[k].append(flat.get(k))
            if has_header:
                header_ns.append(int(flat['header.stamp.sec']) * 10**9
                                 + int(flat['header.stamp.nanosec']))
        if has_header:
            columns['header_stamp_ns'] = np.asarray(header_ns, dtype=np.int64)
        for k, vals in values.items():
            col = _column(vals)
            if col is not None:
                columns[k] = col
        if (track.name == interfaces.REWARD
                and track.type_name == 'geometry_msgs/msg/Vector3Stamped'):
            _add_reward_columns(columns)
        return columns


def _is_numeric(value: Any) -> bool:
    if isinstance(value, bool | int | float | np.number):
        return True
    return isinstance(value, np.ndarray) and value.dtype.kind in _NUMERIC_KINDS + 'b'


def _column(vals: list[Any]) -> np.ndarray | None:
    first = vals[0]
    if isinstance(first, np.ndarray):
        if any(not isinstance(v, np.ndarray) or v.shape != first.shape for v in vals):
            return None  # variable length: not a column
        return np.stack(vals) if vals else None
    try:
        return np.asarray(vals)
    except (TypeError, ValueError):
        return None


def _whole_or_minus_one(values: np.ndarray) -> np.ndarray:
    out = np.full(values.shape, -1, dtype=np.int64)
    ok = np.isfinite(values) & (values == np.round(values)) & (np.abs(values) < 2**62)
    out[ok] = values[ok].astype(np.int64)
    return out


def _add_reward_columns(columns: dict[str, np.ndarray]) -> None:
    reward = np.asarray(columns.get('vector.x', np.zeros(0)), dtype=np.float64)
    status = _whole_or_minus_one(np.asarray(columns.get('vector.y', np.zeros(0)), np.float64))
    columns['reward'] = reward
    columns['status'] = status
    columns['episode'] = _whole_or_minus_one(np.asarray(columns.get('vector.z', np.zeros(0)),
                                                        np.float64))
    stamps = columns.get('header_stamp_ns', columns['stamp_ns'])
    returns = np.zeros(reward.shape, dtype=np.float64)
    total = 0.0
    last: int | None = None
    for i in range(reward.shape[0]):
        if status[i] == interfaces.STATUS_START:
            total = 0.0
        elif int(stamps[i]) != last and math.isfinite(reward[i]):
            total += float(reward[i])  # a re-published state (same stamp) counts once
        last = int(stamps[i])
        returns[i] = total
    columns['return'] = returns


def _merge_parts(parts_list: list[Parts]) -> tuple[np.ndarray, Locations]:
    """One track from its channels' parts (several files, or several channels of a topic)."""
    parts_list = [p for p in parts_list if p.stamps.shape[0]] or [Parts.empty()]
    if len(parts_list) == 1:
        only = parts_list[0]
        stamps, offsets = only.stamps, only.offsets
        piece_blocks, piece_counts = only.piece_blocks, only.piece_counts
    else:
        stamps = np.concatenate([p.stamps for p in parts_list])
        offsets = np.concatenate([p.offsets for p in parts_list])
        piece_blocks = np.concatenate([p.piece_blocks for p in parts_list])
        piece_counts = np.concatenate([p.piece_counts for p in parts_list])
    if stamps.shape[0] > 1 and bool(np.any(stamps[1:] < stamps[:-1])):
        # Out-of-order log times (several publishers, split files): order by time, stably;
        # the pieces no longer describe the order, so each message gets its block.
        order = np.argsort(stamps, kind='stable')
        blocks = np.repeat(piece_blocks, piece_counts)[order]
        return stamps[order], Locations(offsets[order], blocks, piece_blocks,
                                         np.zeros(0, np.int64))
    starts = np.concatenate([[0], np.cumsum(piece_counts)[:-1]]).astype(np.int64)
    return stamps, Locations(offsets, None, piece_blocks, starts)


# --------------------------------------------------------------------------------------------
# Runs
# --------------------------------------------------------------------------------------------

class RunSource:
    """A run directory: its episodes (indexed ones, then any the index lacks), read-only.

    ``episodes`` is sorted by episode number. An episode directory without an index entry
    (the recorder crashed before closing it) is listed with ``complete=False`` and no
    figures; :meth:`open_episode` salvages it. Without ``index.json`` the directory name is
    the run id and every numbered bag directory is such an episode.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        warnings: list[str] = []
        if not self.path.is_dir():
            msg = f'{self.path} is not a run directory (it does not exist or is a file)'
            raise BagOpenError(msg)
        entries: list[EpisodeEntry] = []
        if (self.path / INDEX_NAME).is_file():
            try:
                index = RunIndex.load(self.path)
            except RecordingError as err:
                msg = f'{self.path} has an unusable run index: {err}'
                raise BagOpenError(msg) from err
            self.run_id = index.run_id
            for record in index.episodes:
                bag = self.path / record.path
                entries.append(EpisodeEntry(
                    record.number, bag, record.bag_start_ns, record.bag_end_ns,
                    record.return_, record.steps, (bag / METADATA_NAME).is_file(),
                    record.sim_episode, record.end_reason, record.message_count))
                if not bag.is_dir():
                    warnings.append(f'episode {record.number}: its bag {bag} is missing')
            unindexed = index.unindexed()
        else:
            try:
                self.run_id = check_run_id(self.path.name)
            except RecordingError as err:
                msg = f'{self.path} is not a run directory: no {INDEX_NAME}'
                raise BagOpenError(msg) from err
            unindexed = sorted(p for p in self.path.iterdir() if p.is_dir() and p.name.isdigit()
                               and any(p.glob(f'*{MCAP_SUFFIX}')))
            if not unindexed:
                msg = (f'{self.path} is not a run directory: no {INDEX_NAME} and no episode '
                       'bag directories')
                raise BagOpenError(msg)
            warnings.append(f'no {INDEX_NAME}: episodes found by directory name only')
        known = {e.number for e in entries}
        for bag in unindexed:
            number = int(bag.name)
            if number in known:
                continue
            entries.append(EpisodeEntry(number, bag, None, None, None, None, False))
            warnings.append(f'episode {number} ({bag.name}) is not in the run index: its '
                            'recorder did not close it; it will be salvaged')
        self.episodes: tuple[EpisodeEntry, ...] = tuple(sorted(entries, key=lambda e: e.number))
        self.warnings: tuple[str, ...] = tuple(warnings)

    @property
    def annotations_path(self) -> Path:
        """Where the run's annotations are saved (``<run_dir>/annotations.json``)."""
        from idrrl_interfaces.annotations import ANNOTATIONS_FILE

        return self.path / ANNOTATIONS_FILE

    def entry(self, number: int) -> EpisodeEntry:
        for e in self.episodes:
            if e.number == number:
                return e
        msg = (f'run {self.run_id} has no episode {number}; it has '
               f'{[e.number for e in self.episodes]}')
        raise BagOpenError(msg)

    def open_episode(self, number: int, **kwargs: Any) -> EpisodeBag:
        """Open episode ``number`` (keyword arguments go to :class:`EpisodeBag`)."""
        entry = self.entry(number)
        return EpisodeBag(entry.path, run_id=self.run_id, episode=entry.number, **kwargs)

    def __repr__(self) -> str:
        return f'RunSource({str(self.path)!r}, run {self.run_id!r}, {len(self.episodes)} episodes)'


def open_path(path: str | os.PathLike[str], **kwargs: Any) -> RunSource | EpisodeBag:
    """Open a run directory, an episode bag directory or a single .mcap file (read-only).

    Raises :class:`BagOpenError` naming the path and the problem. Keyword arguments go to
    :class:`EpisodeBag` when ``path`` is a bag.
    """
    p = Path(path)
    if not p.exists():
        msg = f'{p} does not exist'
        raise BagOpenError(msg)
    if p.is_dir():
        if (p / INDEX_NAME).is_file():
            return RunSource(p)
        if (p / METADATA_NAME).is_file() or any(p.glob(f'*{MCAP_SUFFIX}')) or any(
                p.glob(f'*{SQLITE_SUFFIX}')):
            return EpisodeBag(p, **kwargs)
        if any(c.is_dir() and c.name.isdigit() for c in p.iterdir()):
            return RunSource(p)
        what = 'an empty directory' if not any(p.iterdir()) else 'a directory'
        msg = (f'{p} is not a bag or a run: {what} without {INDEX_NAME}, {METADATA_NAME} or '
               f'{MCAP_SUFFIX} files')
        raise BagOpenError(msg)
    if p.is_file():
        return EpisodeBag(p, **kwargs)
    msg = f'{p} is neither a file nor a directory'
    raise BagOpenError(msg)
