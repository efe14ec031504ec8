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

import io
import os
import struct
from dataclasses import dataclass, field
from typing import IO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Header, Message, MessageIndex, Schema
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
    """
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
