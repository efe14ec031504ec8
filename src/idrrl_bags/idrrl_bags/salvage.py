"""Salvage and recovery of a bag whose writer did not close it (``idrrl-bag recover``)."""

from __future__ import annotations

import contextlib
import math
import os
import zlib
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import yaml
from mcap.exceptions import EndOfFile
from mcap.records import Channel as McapChannel
from mcap.records import Chunk, Footer, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from idrrl_bags.errors import DamagedChunkError
from idrrl_bags.layout import (
    INDEX_NAME,
    LIBRARY,
    MCAP_MAGIC,
    MCAP_PROFILE,
    METADATA_NAME,
)
from idrrl_bags.run_index import EpisodeRecord, RunIndex
from idrrl_bags.writer import (
    FlushPolicy,
    bagfile_information,
    offered_qos_list,
    read_bag_info,
    yaml_dump,
)
from idrrl_common.atomic import atomic_write_bytes, fsync_dir
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.cdr import read_vector3_stamped
from idrrl_interfaces.errors import RecordingError

MAX_CHUNK_BYTES = 1 << 30
"""Largest uncompressed chunk any reader here accepts (a larger claim is damage: a chunk of
the recorder is at most ~``FlushPolicy.max_bytes``; this bound keeps a corrupt size field
from allocating gigabytes)."""
_LZ4_MAX_RATIO = 256   # lz4 cannot expand data more than ~255 times
_INFLATE_PIECE = 1 << 20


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
        if size < 2 * len(MCAP_MAGIC):
            return False
        handle.seek(-len(MCAP_MAGIC), os.SEEK_END)
        return handle.read() == MCAP_MAGIC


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
        if handle.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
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
            atomic_write_bytes(out_dir / METADATA_NAME, yaml_dump(info).encode())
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
                    'offered_qos_profiles': offered_qos_list(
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
        writer.add_metadata('rosbag2', {'serialized_metadata': yaml_dump(info)})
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
