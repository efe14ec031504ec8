"""The index-only reader of MCAP episode bags: what a viewer needs to seek into a bag of millions
of messages without reading them. From the summary section (chunk indexes and the message
indexes they point to; with ``verify``, each chunk's CRC) or, for a file its writer did not
close, by scanning it front to back: per channel, every message's log time and where it lives
(a chunk and an offset in it, or an offset in the file), and the chunks found damaged.

The reel's bag model (:mod:`reel_annotator.bagmodel`) is built on it; malformed input raises
:class:`NeedLinearScan` (use the scan instead), :class:`~idrrl_bags.errors.ChunkReadError` or the
mcap library's errors, which the caller maps to its own.
"""

from __future__ import annotations

import contextlib
import io
import mmap
import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    AttachmentIndex,
    Channel,
    Chunk,
    Footer,
    Header,
    Message,
    MessageIndex,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

from idrrl_bags.errors import ChunkReadError, DamagedChunkError
from idrrl_bags.layout import MCAP_MAGIC
from idrrl_bags.salvage import DamagedChunk, chunk_data

MESSAGE_HEADER = struct.Struct('<BQHIQQ')  # opcode, length, channel, sequence, log, publish
RECORD_PREFIX = struct.Struct('<BQ')
INDEX_HEADER = struct.Struct('<HI')  # channel id, byte length of the (time, offset) pairs

# --------------------------------------------------------------------------------------------
# Internal index structures
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Block:
    """Where messages live: a chunk record, or a whole file (unchunked messages)."""

    file: int
    offset: int
    """Chunk: file offset of the chunk record (its opcode byte). File block: -1."""
    length: int
    """Chunk: byte length of the whole chunk record. File block: 0."""


@dataclass
class ChannelMeta:
    topic: str
    type_name: str
    qos_yaml: str | None
    schema_encoding: str
    schema_data: bytes


@dataclass
class Parts:
    """The index of one channel in one file: stamps, offsets, and runs of blocks.

    Message ``i`` lives in block ``piece_blocks[k]`` where piece ``k`` covers messages
    ``[sum(piece_counts[:k]), sum(piece_counts[:k + 1]))`` (one piece per chunk and channel,
    so the block of every message costs no per-message memory).
    """

    stamps: np.ndarray          # int64, in file order
    offsets: np.ndarray         # uint32 (offset in its chunk) or int64 (in the file)
    piece_blocks: np.ndarray    # int32
    piece_counts: np.ndarray    # int64

    @classmethod
    def empty(cls) -> Parts:
        return cls(np.zeros(0, np.int64), np.zeros(0, np.uint32), np.zeros(0, np.int32),
                   np.zeros(0, np.int64))


@dataclass
class FileIndex:
    channels: dict[int, ChannelMeta]
    parts: dict[int, Parts]
    complete: bool
    warnings: list[str]
    stats_start_ns: int | None = None
    stats_end_ns: int | None = None
    damaged: list[DamagedChunk] = field(default_factory=list)


@dataclass(frozen=True)
class Locations:
    """Where each message of a track is: block and offset (per message or by pieces)."""

    offsets: np.ndarray
    blocks: np.ndarray | None        # int32 per message; None: look up the pieces
    piece_blocks: np.ndarray         # int32
    piece_starts: np.ndarray         # int64: index of each piece's first message

    def block(self, index: int) -> int:
        if self.blocks is not None:
            return int(self.blocks[index])
        piece = int(np.searchsorted(self.piece_starts, index, side='right')) - 1
        return int(self.piece_blocks[piece])


class NeedLinearScan(Exception):
    """The summary cannot index the file; read it front to back instead."""


# --------------------------------------------------------------------------------------------
# Indexing one MCAP file
# --------------------------------------------------------------------------------------------

def channel_meta(channel: Channel, schemas: dict[int, Schema]) -> ChannelMeta:
    schema = schemas.get(channel.schema_id) if channel.schema_id else None
    qos = channel.metadata.get('offered_qos_profiles') or None
    return ChannelMeta(channel.topic, schema.name if schema else '', qos,
                        schema.encoding if schema else '', schema.data if schema else b'')


def ends_with_magic(handle: IO[bytes], size: int) -> bool:
    if size < 2 * len(MCAP_MAGIC):
        return False
    handle.seek(size - len(MCAP_MAGIC))
    return handle.read(len(MCAP_MAGIC)) == MCAP_MAGIC


def pread(handle: IO[bytes], length: int, offset: int) -> bytes:
    if hasattr(os, 'pread'):
        return os.pread(handle.fileno(), length, offset)
    handle.seek(offset)
    return handle.read(length)


def verify_chunk(handle: IO[bytes], offset: int, length: int) -> str | None:
    """None if the chunk record at ``offset`` reads, decompresses and matches its CRC; else
    why not."""
    try:
        record = pread(handle, length, offset)
        if len(record) != length or not record or record[0] != Opcode.CHUNK:
            return 'no chunk record where the chunk index points'
        chunk = Chunk.read(ReadDataStream(io.BytesIO(record[RECORD_PREFIX.size:])))
        chunk_data(chunk.compression, chunk.data, chunk.uncompressed_size,
                   chunk.uncompressed_crc)
    except DamagedChunkError as err:
        return str(err)
    except Exception as err:  # a broken chunk header raises anything from mcap's parser
        return f'its header does not parse: {type(err).__name__}: {err}'
    return None


def index_from_summary(handle: IO[bytes], file_no: int, blocks: list[Block],
                       size: int, verify: bool = True) -> FileIndex:
    """Index a complete file from its summary and message indexes (nothing decoded).

    With ``verify`` every chunk is read and checked (CRC, decompression) first; the messages
    of a damaged chunk are left out of the index and the chunk is listed in ``damaged``.

    A well-formed file takes the fast path: the file mapped into memory, the summary's
    record boundaries found by a walk and the fields of all its ChunkIndex records, then all
    the MessageIndex records, read and checked with numpy at once (:func:`_fast_summary`,
    :func:`_index_arrays`); the CRCs of uncompressed chunks computed on the mapping, in
    threads when there is much of it (:class:`_ChunkCheck`). Anything it does not expect
    (no summary, records not where the chunk indexes say, counts that do not match the
    statistics, ...) sends the file through the ``mcap`` library's reader instead
    (:func:`_index_with_reader`, the one path before): the same index for a good file, and
    for a bad one that path's errors. A chunk that is not plainly good is always judged by
    :func:`verify_chunk`, so a damaged chunk's reason is the same on both paths.
    ``bench/reel_open.py`` times both (5,000,000 messages: 0.6-0.8 s with a second core free,
    ~1.3 s on a loaded machine, against ~2.9 s; the CRCs are most of it).
    """
    first_block = len(blocks)
    try:
        return _index_mapped(handle, file_no, blocks, size, verify)
    except _Unusual:
        del blocks[first_block:]
    return _index_with_reader(handle, file_no, blocks, size, verify)


class _Unusual(Exception):
    """The fast path met something it leaves to the ``mcap`` library's reader."""


@dataclass
class _Summary:
    """A summary section as arrays: per chunk (in the order of its ChunkIndex records) and
    per MessageIndex record the chunk indexes point to (file order within a chunk)."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    statistics: Statistics | None
    start_ns: np.ndarray         # per chunk: its first and last log time
    end_ns: np.ndarray
    offset: np.ndarray           # per chunk: where its record is, and its length
    length: np.ndarray
    index_length: np.ndarray     # per chunk: bytes of its MessageIndex records
    rec_chunk: np.ndarray        # per MessageIndex record: its chunk, channel and offset
    rec_channel: np.ndarray
    rec_at: np.ndarray


FOOTER = struct.Struct('<BQQQI')  # opcode, length, summary start, summary offset start, crc
CHUNK_HEAD = struct.Struct('<QQQII')  # start, end, uncompressed size, crc, compression length
U64 = struct.Struct('<Q')
# Summary records other than chunk indexes: few, parsed by the mcap library's classes.
_SUMMARY_RECORDS: dict[int, Any] = {
    Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.STATISTICS: Statistics,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset,
}


def _fast_summary(data: Any, u8: np.ndarray, size: int) -> _Summary:
    """The summary section of a mapped MCAP file of ``size`` bytes (``data`` a memoryview
    of it, ``u8`` the same bytes as a numpy array): the record boundaries found by a walk,
    the ChunkIndex fields read with numpy for all chunks at once (the ``mcap`` reader's
    per-field reads cost ~1.1 s for the 25,000 chunk indexes of a 5,000,000-message bag).
    Raises :class:`_Unusual` for anything but a well-formed summary of indexed chunks.
    """
    magic = len(MCAP_MAGIC)
    footer_at = size - magic - FOOTER.size
    if footer_at < magic or bytes(data[:magic]) != MCAP_MAGIC:
        raise _Unusual
    opcode, length, summary_start, _, _ = FOOTER.unpack_from(data, footer_at)
    if opcode != Opcode.FOOTER or length != FOOTER.size - RECORD_PREFIX.size:
        raise _Unusual
    if not magic <= summary_start <= footer_at:  # 0: no summary (the reader says so)
        raise _Unusual
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    statistics: Statistics | None = None
    bodies: list[int] = []
    ends: list[int] = []
    unpack = RECORD_PREFIX.unpack_from
    pos = summary_start
    while pos < footer_at:
        opcode, length = unpack(data, pos)
        body = pos + RECORD_PREFIX.size
        pos = body + length
        if pos > footer_at:
            raise _Unusual
        if opcode == Opcode.CHUNK_INDEX:
            bodies.append(body)
            ends.append(pos)
            continue
        kind = _SUMMARY_RECORDS.get(opcode)
        if kind is None:
            raise _Unusual
        record = kind.read(ReadDataStream(io.BytesIO(data[body:pos])))
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Statistics):
            statistics = record
    if pos != footer_at or not bodies:
        raise _Unusual
    # ChunkIndex: start, end, chunk offset, chunk length (u64), the channel -> MessageIndex
    # offset map (u32 byte length, then u16 + u64 entries), the message index length (u64),
    # the compression name (u32 length + bytes), compressed and uncompressed size (u64).
    body = np.asarray(bodies, dtype=np.int64)
    end = np.asarray(ends, dtype=np.int64)
    if int((end - body).min()) < 36:
        raise _Unusual
    map_bytes = _le(u8, body + 32, 4).astype(np.int64)
    after_map = body + 36 + map_bytes
    if np.any(map_bytes % 10) or np.any(map_bytes == 0) or np.any(after_map + 12 > end):
        raise _Unusual
    name_length = _le(u8, after_map + 8, 4).astype(np.int64)
    if np.any(after_map + 12 + name_length + 16 > end):
        raise _Unusual
    fields = [_le(u8, body + 8 * k, 8) for k in range(4)] + [_le(u8, after_map, 8)]
    if any(int(f.max()) >= 2**62 for f in fields[2:]):
        raise _Unusual  # offsets no file has: the mcap path says what is wrong
    entries = map_bytes // 10
    rec_chunk = np.repeat(np.arange(body.shape[0]), entries)
    first = np.cumsum(entries) - entries
    at = (np.repeat(body + 36 - 10 * first, entries)
          + 10 * np.arange(int(entries.sum()), dtype=np.int64))
    rec_channel = _le(u8, at, 2).astype(np.int64)
    rec_at = _le(u8, at + 2, 8)
    if int(rec_at.max()) >= 2**62:
        raise _Unusual
    rec_at = rec_at.astype(np.int64)
    # File order within each chunk; a channel listed twice for one chunk is unusual.
    order = np.lexsort((rec_at, rec_chunk))
    rec_chunk, rec_channel, rec_at = rec_chunk[order], rec_channel[order], rec_at[order]
    key = np.sort(rec_chunk * 65536 + rec_channel)
    if np.any(key[1:] == key[:-1]):
        raise _Unusual
    return _Summary(schemas, channels, statistics, fields[0].astype(np.int64),
                    fields[1].astype(np.int64), fields[2].astype(np.int64),
                    fields[3].astype(np.int64), fields[4].astype(np.int64), rec_chunk,
                    rec_channel, rec_at)


def _le(u8: np.ndarray, at: np.ndarray, width: int) -> np.ndarray:
    """The little-endian unsigned integers of ``width`` bytes at the byte offsets ``at``."""
    out = np.zeros(at.shape, dtype=np.uint64)
    for k in range(width):
        out |= u8[at + k].astype(np.uint64) << np.uint64(8 * k)
    return out


# Uncompressed chunk bytes above which their CRCs are computed by other threads while the
# calling thread gathers the index (zlib releases the GIL while it computes a CRC: ~2 GB/s
# a core here, 0.65 s for the 1.3 GB of a 5,000,000-message bag).
PARALLEL_CRC_BYTES = 32 * 2**20
MAX_CRC_THREADS = 4


class _ChunkCheck:
    """The CRC check of the uncompressed chunks at ``offsets``, started at construction
    (in a thread pool for a large file) and judged by :meth:`bad`."""

    def __init__(self, handle: IO[bytes], data: Any, u8: np.ndarray, offsets: np.ndarray,
                 lengths: np.ndarray) -> None:
        self.handle, self.data = handle, data
        self.offsets, self.lengths = offsets, lengths
        # Plainly good if uncompressed, well framed and matching its CRC (a stored CRC of 0
        # means none): the chunk header is start, end, uncompressed size (u64), CRC (u32),
        # compression name (u32 length + bytes), records (u64 length + bytes).
        plain = lengths >= RECORD_PREFIX.size + CHUNK_HEAD.size + U64.size
        plain &= offsets + lengths <= u8.shape[0]
        head = np.where(plain, offsets, 0)
        plain &= u8[head] == Opcode.CHUNK
        plain &= _le(u8, head + 37, 4) == 0  # no compression name
        records = _le(u8, head + 41, 8)
        plain &= (records == _le(u8, head + 25, 8)) & (
            (head + 49).astype(np.uint64) + records <= (offsets + lengths).astype(np.uint64))
        self.plain = plain
        self.crc = _le(u8, head + 33, 4)
        self.check = np.flatnonzero(plain & (self.crc != 0))
        starts = (head[self.check] + 49).tolist()
        ends = (head[self.check] + 49 + records[self.check].astype(np.int64)).tolist()
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else (
            os.cpu_count() or 1)
        total = sum(ends) - sum(starts)
        threads = min(MAX_CRC_THREADS, cpus) if total >= PARALLEL_CRC_BYTES else 0
        self._pool: ThreadPoolExecutor | None = None
        self._jobs: list[Any] = []
        if threads:
            self._pool = ThreadPoolExecutor(max_workers=threads,
                                            thread_name_prefix='mcap-crc')
            bounds = np.linspace(0, len(starts), 4 * threads + 1).astype(int).tolist()
            self._jobs = [self._pool.submit(self._run, starts[lo:hi], ends[lo:hi])
                          for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]
        else:
            self._got = self._run(starts, ends)

    def _run(self, starts: list[int], ends: list[int]) -> list[int]:
        data = self.data
        return [zlib.crc32(data[a:b]) for a, b in zip(starts, ends, strict=True)]

    def close(self) -> None:
        if self._pool is not None:
            for job in self._jobs:
                job.cancel()
            self._pool.shutdown(wait=True)
            self._pool = None

    def bad(self) -> dict[int, str]:
        """``{chunk number: why}`` of the damaged chunks, in what :func:`verify_chunk` says
        (asked only about the chunks that are not plainly good)."""
        if self._pool is not None:
            self._got = [crc for job in self._jobs for crc in job.result()]
            self.close()
        plain = self.plain.copy()
        got = np.asarray(self._got, dtype=np.uint64)
        plain[self.check[got != self.crc[self.check]]] = False
        bad: dict[int, str] = {}
        for k in np.flatnonzero(~plain).tolist():
            offset, length = int(self.offsets[k]), int(self.lengths[k])
            if not _mapped_chunk_ok(self.data, offset, length):  # compressed, or damaged
                why = verify_chunk(self.handle, offset, length)
                if why is not None:
                    bad[k] = why
        return bad


def _mapped_chunk_ok(data: Any, offset: int, length: int) -> bool:
    """True if the chunk record of ``length`` bytes at ``offset`` of the mapped file is good
    (what :func:`verify_chunk` returns None for); False means: ask :func:`verify_chunk`."""
    head = offset + RECORD_PREFIX.size
    if length < RECORD_PREFIX.size + CHUNK_HEAD.size or data[offset] != Opcode.CHUNK:
        return False
    _, _, usize, crc, name_length = CHUNK_HEAD.unpack_from(data, head)
    pos = head + CHUNK_HEAD.size
    records_at = pos + name_length + U64.size
    if records_at > offset + length:
        return False
    compression = bytes(data[pos:pos + name_length])
    (records_length,) = U64.unpack_from(data, pos + name_length)
    records_end = records_at + records_length
    if records_end > offset + length:
        return False
    try:
        chunk_data(compression.decode(), data[records_at:records_end], usize, crc)
    except Exception:  # DamagedChunkError, or a name that does not decode
        return False
    return True


def _index_mapped(handle: IO[bytes], file_no: int, blocks: list[Block], size: int,
                  verify: bool) -> FileIndex:
    """:func:`index_from_summary` on the file mapped into memory, with numpy over all the
    chunks at once (:class:`_Unusual` for anything but a well-formed, indexed file)."""
    try:
        mapped = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation) as err:
        raise _Unusual from err
    try:
        if len(mapped) != size:
            raise _Unusual
        with memoryview(mapped) as data:
            u8 = np.frombuffer(mapped, dtype=np.uint8)
            try:
                summary = _fast_summary(data, u8, size)
                return _index_arrays(handle, data, u8, summary, file_no, blocks, size,
                                     verify)
            except _Unusual:
                raise
            except Exception as err:  # struct.error, a malformed schema, ...: mcap judges
                raise _Unusual from err
            finally:
                del u8
    finally:
        with contextlib.suppress(BufferError):  # a view still alive: the GC closes it
            mapped.close()


def _index_arrays(handle: IO[bytes], data: Any, u8: np.ndarray, summary: _Summary,
                  file_no: int, blocks: list[Block], size: int, verify: bool) -> FileIndex:
    """The index of a mapped file from its parsed summary: every MessageIndex record
    checked and gathered with numpy. Whatever the ``mcap`` path would treat specially (a
    chunk without message indexes, records not where the chunk index says, counts not
    matching the statistics) raises :class:`_Unusual`."""
    stats = summary.statistics
    channels = {cid: channel_meta(ch, summary.schemas) for cid, ch in summary.channels.items()}
    rec_chunk, rec_channel, rec_at = summary.rec_chunk, summary.rec_channel, summary.rec_at
    first = np.ones(rec_chunk.shape[0], dtype=bool)
    first[1:] = rec_chunk[1:] != rec_chunk[:-1]
    region_end = rec_at[first] + summary.index_length  # per chunk, in chunk order
    if int(region_end.max()) > size or int(rec_at.max()) + 15 > size:
        raise _Unusual
    if not np.all(u8[rec_at] == Opcode.MESSAGE_INDEX):
        raise _Unusual
    length = _le(u8, rec_at + 1, 8)
    if int(length.max()) >= 2**62:
        raise _Unusual
    length = length.astype(np.int64)
    pairs_len = _le(u8, rec_at + 11, 4).astype(np.int64)
    if not (np.all(_le(u8, rec_at + 9, 2).astype(np.int64) == rec_channel)
            and np.all(pairs_len % 16 == 0) and np.all(pairs_len <= length - 6)):
        raise _Unusual
    # The records of a chunk follow each other and fill its message index exactly.
    after = rec_at + RECORD_PREFIX.size + length
    last = np.ones(rec_chunk.shape[0], dtype=bool)
    last[:-1] = first[1:]
    if not (np.all(after[~last] == rec_at[1:][~last[:-1]])
            and np.all(after[last] == region_end)):
        raise _Unusual
    counts = pairs_len // 16
    present = np.zeros(65536, dtype=bool)
    present[rec_channel[counts > 0]] = True
    if int(present.sum()) != sum(1 for c in channels if 0 <= c < 65536 and present[c]):
        raise _Unusual  # a message index of a channel the summary does not list
    expected = stats.message_count if stats is not None else None
    if expected is not None and int(counts.sum()) != expected:
        raise _Unusual
    offsets, lengths = summary.offset, summary.length
    checking = _ChunkCheck(handle, data, u8, offsets, lengths) if verify else None
    try:
        # While the CRCs are computed: every channel's pairs, as if no chunk were damaged.
        gathered = _gather_pairs(data, channels, rec_channel, rec_at, counts,
                                 counts > 0)
        bad = checking.bad() if checking is not None else {}
    finally:
        if checking is not None:
            checking.close()
    good = np.ones(offsets.shape[0], dtype=bool)
    good[list(bad)] = False
    if bad:  # rare: gather again without the damaged chunks' messages
        gathered = _gather_pairs(data, channels, rec_channel, rec_at, counts,
                                 (counts > 0) & good[rec_chunk])
    block_of = np.full(offsets.shape[0], -1, dtype=np.int64)
    block_of[good] = len(blocks) + np.arange(int(good.sum()))
    blocks.extend(Block(file_no, o, n) for o, n in zip(offsets[good].tolist(),
                                                        lengths[good].tolist(), strict=True))
    damaged = [DamagedChunk(int(offsets[k]), int(summary.start_ns[k]), int(summary.end_ns[k]),
                            int(counts[rec_chunk == k].sum()), why)
               for k, why in sorted(bad.items())]
    parts: dict[int, Parts] = {}
    for cid, (mine, stamps, offs) in gathered.items():
        if mine is None:
            parts[cid] = Parts.empty()
        else:
            parts[cid] = Parts(stamps, offs, block_of[rec_chunk[mine]].astype(np.int32),
                               counts[mine].astype(np.int64))
    if damaged:
        return FileIndex(channels, parts, True, [], None, None, damaged)
    return FileIndex(channels, parts, True, [],
                     stats.message_start_time if stats and expected else None,
                     stats.message_end_time if stats and expected else None)


def _gather_pairs(data: Any, channels: dict[int, ChannelMeta],
                  rec_channel: np.ndarray, rec_at: np.ndarray, counts: np.ndarray,
                  kept: np.ndarray) -> dict[int, tuple[Any, Any, Any]]:
    """Per channel: (its kept MessageIndex records, log times int64, offsets uint32 or
    int64), or (None, None, None) for none. A record's (log time, offset) pairs are 16-byte
    u64 pairs right after its 15-byte head; a channel's are joined in one copy (faster than
    numpy's gather of 16-byte rows at odd offsets)."""
    out: dict[int, tuple[Any, Any, Any]] = {}
    for cid in channels:
        mine = np.flatnonzero(kept & (rec_channel == cid))
        if mine.size == 0:
            out[cid] = (None, None, None)
            continue
        begin = rec_at[mine] + 15
        end = begin + 16 * counts[mine]
        joined = b''.join([data[a:b] for a, b in zip(begin.tolist(), end.tolist(),
                                                     strict=True)])
        pairs = np.frombuffer(joined, dtype='<u8').reshape(-1, 2)
        stamps = pairs[:, 0].astype(np.int64)
        offs = pairs[:, 1]
        # Offsets inside a chunk fit 32 bits unless a chunk is over 4 GiB.
        offs = offs.astype(np.uint32 if int(offs.max()) < 2**32 else np.int64)
        out[cid] = (mine, stamps, offs)
    return out


def _index_with_reader(handle: IO[bytes], file_no: int, blocks: list[Block], size: int,
                       verify: bool) -> FileIndex:
    """:func:`index_from_summary` through the ``mcap`` library's reader (any file)."""
    try:
        handle.seek(0)  # SeekingReader checks the leading magic where the handle stands
        summary = SeekingReader(handle).get_summary()
    except Exception as err:  # a corrupt summary raises anything (KeyError, struct, MemoryError)
        why = f'its summary is unreadable ({type(err).__name__}: {err})'
        raise NeedLinearScan(why) from err
    if summary is None:
        raise NeedLinearScan('it has no summary section')
    channels = {cid: channel_meta(ch, summary.schemas) for cid, ch in summary.channels.items()}
    stats = summary.statistics
    expected = stats.message_count if stats is not None else None
    if not summary.chunk_indexes and expected:
        raise NeedLinearScan('it has no chunk index')
    pieces: dict[int, _Pieces] = {cid: _Pieces() for cid in channels}
    total = 0
    damaged: list[DamagedChunk] = []
    for ci in summary.chunk_indexes:
        if not ci.message_index_offsets:
            if expected is None:
                raise NeedLinearScan('a chunk has no message index')
            continue  # a chunk without messages (checked against the statistics below)
        # The chunk's MessageIndex records are contiguous, message_index_length bytes from
        # the first one.
        start = min(ci.message_index_offsets.values())
        if start + ci.message_index_length > size:
            raise NeedLinearScan(f'the message index of the chunk at {ci.chunk_start_offset} '
                                 'lies past the end of the file')
        buf = pread(handle, ci.message_index_length, start)
        bad = verify_chunk(handle, ci.chunk_start_offset, ci.chunk_length) if verify else None
        if bad is not None:
            lost = _parse_message_indexes(buf, -1, {cid: _Pieces() for cid in channels})
            total += lost
            damaged.append(DamagedChunk(ci.chunk_start_offset, ci.message_start_time,
                                        ci.message_end_time, lost, bad))
            continue
        block = len(blocks)
        blocks.append(Block(file_no, ci.chunk_start_offset, ci.chunk_length))
        total += _parse_message_indexes(buf, block, pieces)
    if expected is not None and total != expected:
        raise NeedLinearScan(f'its message indexes list {total} messages but its statistics '
                             f'{expected}')
    parts = {cid: p.finish() for cid, p in pieces.items()}
    if damaged:  # the statistics' range includes what was lost: the tracks give the range
        return FileIndex(channels, parts, True, [], None, None, damaged)
    return FileIndex(channels, parts, True, [],
                     stats.message_start_time if stats and expected else None,
                     stats.message_end_time if stats and expected else None)


class _Pieces:
    """The raw (log_time, offset) pairs of one channel, appended to one buffer."""

    def __init__(self) -> None:
        self.pairs = bytearray()
        self.blocks: list[int] = []
        self.counts: list[int] = []

    def finish(self) -> Parts:
        if not self.counts:
            return Parts.empty()
        pairs = np.frombuffer(self.pairs, dtype='<u8').reshape(-1, 2)
        stamps = pairs[:, 0].astype(np.int64)
        offsets = pairs[:, 1]
        # Offsets inside a chunk fit 32 bits unless a chunk is over 4 GiB.
        offsets = offsets.astype(np.uint32 if int(offsets.max()) < 2**32 else np.int64)
        del pairs
        self.pairs = bytearray()
        return Parts(stamps, offsets, np.asarray(self.blocks, dtype=np.int32),
                      np.asarray(self.counts, dtype=np.int64))


def _parse_message_indexes(buf: bytes, block: int, pieces: dict[int, _Pieces]) -> int:
    """Collect the MessageIndex records of one chunk; returns the number of messages listed."""
    pos, n, count = 0, len(buf), 0
    view = memoryview(buf)
    while pos + RECORD_PREFIX.size <= n:
        opcode, length = RECORD_PREFIX.unpack_from(buf, pos)
        body = pos + RECORD_PREFIX.size
        if body + length > n:
            raise NeedLinearScan(f'a message index record overruns its block ({length} bytes)')
        if opcode == Opcode.MESSAGE_INDEX:
            channel_id, pairs_len = INDEX_HEADER.unpack_from(buf, body)
            pairs = pairs_len // 16
            if pairs:
                if pairs_len > length - INDEX_HEADER.size:
                    raise NeedLinearScan('a message index record is longer than its record')
                target = pieces.get(channel_id)
                if target is None:
                    raise NeedLinearScan(f'a message index names unknown channel {channel_id}')
                first = body + INDEX_HEADER.size
                target.pairs += view[first:first + 16 * pairs]
                target.blocks.append(block)
                target.counts.append(pairs)
                count += pairs
        pos = body + length
    return count


def chunk_records(chunk: Chunk) -> bytes:
    """The uncompressed records of a chunk, CRC-checked (ChunkReadError if not usable)."""
    try:
        return chunk_data(chunk.compression, chunk.data, chunk.uncompressed_size,
                          chunk.uncompressed_crc)
    except DamagedChunkError as err:
        raise ChunkReadError(str(err)) from err



# --------------------------------------------------------------------------------------------
# Random access: one message where the index says it is
# --------------------------------------------------------------------------------------------

def read_chunk(handle: IO[bytes], offset: int, length: int) -> bytes:
    """The uncompressed, CRC-checked records of the chunk record of ``length`` bytes at byte
    ``offset`` of the file (a :class:`Block`'s place).

    Raises:
        ChunkReadError: No chunk record is there any more (the file changed), or the chunk is
            damaged; the mcap library's and OSError for what they raise.
    """
    handle.seek(offset)
    record = handle.read(length)
    if len(record) != length or not record or record[0] != Opcode.CHUNK:
        msg = 'not a chunk record any more: the file changed?'
        raise ChunkReadError(msg)
    # The header by struct (mcap's Chunk.read, a read call per field, cost half of a random
    # message read); anything unexpected takes the mcap parse and its errors.
    head = RECORD_PREFIX.size
    if length >= head + CHUNK_HEAD.size + U64.size:
        _, _, usize, crc, name_length = CHUNK_HEAD.unpack_from(record, head)
        at = head + CHUNK_HEAD.size + name_length
        if at + U64.size <= length:
            (records_length,) = U64.unpack_from(record, at)
            start = at + U64.size
            name = record[head + CHUNK_HEAD.size:at]
            if start + records_length <= length and name.isascii():
                try:
                    return chunk_data(name.decode(), memoryview(record)[start:start +
                                                                        records_length],
                                      usize, crc)
                except DamagedChunkError as err:
                    raise ChunkReadError(str(err)) from err
    return chunk_records(Chunk.read(ReadDataStream(io.BytesIO(record[RECORD_PREFIX.size:]))))


def message_in_chunk(data: bytes, offset: int) -> tuple[int, bytes]:
    """``(log time, CDR bytes)`` of the message record at ``offset`` of a chunk's records
    (:func:`read_chunk`).

    Raises:
        ChunkReadError: No message record is there (the index points elsewhere).
    """
    if not 0 <= offset <= len(data) - MESSAGE_HEADER.size:
        msg = f'message offset {offset} is outside its chunk'
        raise ChunkReadError(msg)
    opcode, length, _, _, log_time, _ = MESSAGE_HEADER.unpack_from(data, offset)
    end = offset + RECORD_PREFIX.size + length
    if opcode != Opcode.MESSAGE or end > len(data):
        msg = f'no message record at offset {offset} of its chunk'
        raise ChunkReadError(msg)
    return log_time, bytes(data[offset + MESSAGE_HEADER.size:end])


def message_at(handle: IO[bytes], offset: int) -> tuple[int, bytes]:
    """``(log time, CDR bytes)`` of the message record at byte ``offset`` of an unchunked file.

    Raises:
        ChunkReadError: No readable message record is there (its header, or a length that
            does not fit the file).
    """
    try:
        handle.seek(offset)
        head = handle.read(MESSAGE_HEADER.size)
        opcode, length, _, _, log_time, _ = MESSAGE_HEADER.unpack(head)
        if opcode != Opcode.MESSAGE:
            msg = f'opcode {opcode:#04x} instead of a message'
            raise ValueError(msg)
        want = length - (MESSAGE_HEADER.size - RECORD_PREFIX.size)
        if not 0 <= want <= os.fstat(handle.fileno()).st_size:
            msg = f'message length {length} does not fit the file'
            raise ValueError(msg)
        payload = handle.read(want)
    except Exception as err:  # OSError, struct.error, ValueError, MemoryError...
        msg = f'unreadable message at byte {offset}: {err}'
        raise ChunkReadError(msg) from err
    return log_time, payload


def _walk_chunk(data: bytes, block: int, channels: dict[int, ChannelMeta],
                schemas: dict[int, Schema], found: dict[int, list[tuple[int, int]]],
                blocks_of: dict[int, list[int]]) -> None:
    """Collect (log_time, offset) of each message in a chunk; learn its schemas and channels."""
    pos, n = 0, len(data)
    while pos + RECORD_PREFIX.size <= n:
        opcode, length = RECORD_PREFIX.unpack_from(data, pos)
        body = pos + RECORD_PREFIX.size
        if body + length > n:
            msg = f'a record inside a chunk overruns it ({length} bytes at {pos})'
            raise ChunkReadError(msg)
        if opcode == Opcode.MESSAGE:
            _, _, channel_id, _, log_time, _ = MESSAGE_HEADER.unpack_from(data, pos)
            found.setdefault(channel_id, []).append((log_time, pos))
            blocks_of.setdefault(channel_id, []).append(block)
        elif opcode == Opcode.SCHEMA:
            schema = Schema.read(ReadDataStream(io.BytesIO(data[body:body + length])))
            schemas[schema.id] = schema
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(ReadDataStream(io.BytesIO(data[body:body + length])))
            channels[channel.id] = channel_meta(channel, schemas)
        pos = body + length


def index_by_scan(handle: IO[bytes], file_no: int, blocks: list[Block],
                   size: int) -> FileIndex:
    """Index a file front to back (truncated, or without message indexes)."""
    handle.seek(0)
    reader = StreamReader(handle, emit_chunks=True, record_size_limit=size)
    schemas: dict[int, Schema] = {}
    channels: dict[int, ChannelMeta] = {}
    found: dict[int, list[tuple[int, int]]] = {}
    blocks_of: dict[int, list[int]] = {}
    file_block: int | None = None
    complete = footer_seen = False
    stopped: str | None = None
    chunks = 0
    good_end = 0
    records = reader.records
    position = handle.tell()
    damaged: list[DamagedChunk] = []
    last_damaged = False
    while True:
        try:
            record = next(records)
        except StopIteration:
            complete = footer_seen
            break
        except Exception as err:  # a cut or broken record ends the read (McapError, ...)
            stopped = f'{type(err).__name__}: {err}' if str(err) else type(err).__name__
            break
        start, position = position, handle.tell()
        if isinstance(record, MessageIndex):
            if last_damaged:  # the index of a damaged chunk: count what it held
                old = damaged[-1]
                damaged[-1] = DamagedChunk(old.offset, old.start_ns, old.end_ns,
                                           (old.message_count or 0) + len(record.records),
                                           old.reason)
            good_end = position
            continue
        last_damaged = False
        if isinstance(record, Header):
            pass
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = channel_meta(record, schemas)
        elif isinstance(record, Chunk):
            # Messages of a chunk are kept only if the whole chunk parses; a damaged chunk
            # is skipped (its record framing is intact: the next record is where it says).
            chunk_found: dict[int, list[tuple[int, int]]] = {}
            chunk_blocks: dict[int, list[int]] = {}
            block = len(blocks)
            blocks.append(Block(file_no, start, position - start))
            try:
                data = chunk_records(record)
                _walk_chunk(data, block, channels, schemas, chunk_found, chunk_blocks)
            except Exception as err:  # ChunkReadError, or anything from a broken inner record
                blocks.pop()
                why = str(err) if isinstance(err, ChunkReadError) else (
                    f'its records do not parse: {type(err).__name__}: {err}')
                damaged.append(DamagedChunk(start, record.message_start_time,
                                            record.message_end_time, None, why))
                last_damaged = True
                good_end = position
                continue
            for cid, entries in chunk_found.items():
                found.setdefault(cid, []).extend(entries)
                blocks_of.setdefault(cid, []).extend(chunk_blocks[cid])
            chunks += 1
        elif isinstance(record, Message):
            if file_block is None:
                file_block = len(blocks)
                blocks.append(Block(file_no, -1, 0))
            found.setdefault(record.channel_id, []).append((record.log_time, start))
            blocks_of.setdefault(record.channel_id, []).append(file_block)
        elif isinstance(record, Footer):
            footer_seen = True  # complete only if the closing magic follows (StopIteration)
        good_end = position
    parts: dict[int, Parts] = {cid: Parts.empty() for cid in channels}
    warnings: list[str] = []
    for cid, entries in found.items():
        if cid not in channels:
            warnings.append(f'{len(entries)} messages of unknown channel {cid} skipped')
            continue
        arr = np.asarray(entries, dtype=np.int64).reshape(-1, 2)
        blocks_arr = np.asarray(blocks_of[cid], dtype=np.int32)
        # Runs of equal blocks become pieces.
        starts = np.flatnonzero(np.r_[True, blocks_arr[1:] != blocks_arr[:-1]])
        counts = np.diff(np.r_[starts, blocks_arr.shape[0]])
        parts[cid] = Parts(arr[:, 0].copy(), arr[:, 1].copy(), blocks_arr[starts],
                            counts.astype(np.int64))
    if not complete:
        why = f' ({stopped})' if stopped else ''
        warnings.insert(0, f'truncated: its writer did not finish it; read {chunks} complete '
                        f'chunks, up to byte {good_end} of {size}{why}')
    return FileIndex(channels, parts, complete, warnings, damaged=damaged)
