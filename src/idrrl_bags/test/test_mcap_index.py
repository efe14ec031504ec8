"""The index-only MCAP reader: every message read back at the place its index gives, in chunked
and unchunked files, and clear errors where the index points at no message; the fast path
gives the mcap reader path's index, damaged chunks included, and declines what it does not
expect."""

from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import IO

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Chunk
from mcap.writer import CompressionType, IndexType, Writer

from idrrl_bags import mcap_index
from idrrl_bags.errors import ChunkReadError
from idrrl_bags.mcap_index import (
    Block,
    FileIndex,
    NeedLinearScan,
    chunk_records,
    index_by_scan,
    index_from_summary,
    message_at,
    message_in_chunk,
    read_chunk,
)

TOPICS = ('/a', '/b')


def _write(chunked: bool) -> tuple[bytes, dict[str, list[tuple[int, bytes]]]]:
    stream = io.BytesIO()
    writer = Writer(stream, chunk_size=400, compression=CompressionType.ZSTD,
                    use_chunking=chunked)
    writer.start()
    schema = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data')
    channels = {t: writer.register_channel(t, 'cdr', schema) for t in TOPICS}
    written: dict[str, list[tuple[int, bytes]]] = {t: [] for t in TOPICS}
    rng = np.random.default_rng(3)
    for k in range(120):
        topic = TOPICS[k % 3 == 0]
        data = bytes(rng.integers(0, 256, int(rng.integers(1, 60)), dtype=np.uint8))
        writer.add_message(channels[topic], log_time=1_000 + 7 * k, data=data,
                           publish_time=1_000 + 7 * k, sequence=k)
        written[topic].append((1_000 + 7 * k, data))
    writer.finish()
    return stream.getvalue(), written


def _file(tmp_path: Path, raw: bytes) -> Path:
    path = tmp_path / 'bag.mcap'
    path.write_bytes(raw)
    return path


def _read_back(handle: IO[bytes], index: FileIndex,
               blocks: list[Block]) -> dict[str, list[tuple[int, bytes]]]:
    got: dict[str, list[tuple[int, bytes]]] = {}
    for cid, parts in index.parts.items():
        topic = index.channels[cid].topic
        starts = np.concatenate([[0], np.cumsum(parts.piece_counts)])
        out = got.setdefault(topic, [])
        for piece, block_no in enumerate(parts.piece_blocks):
            block = blocks[int(block_no)]
            for i in range(int(starts[piece]), int(starts[piece + 1])):
                if block.offset >= 0:
                    data = read_chunk(handle, block.offset, block.length)
                    out.append(message_in_chunk(data, int(parts.offsets[i])))
                else:
                    out.append(message_at(handle, int(parts.offsets[i])))
    return got


def test_every_chunked_message_reads_back_where_the_summary_says(tmp_path) -> None:
    raw, written = _write(chunked=True)
    blocks: list[Block] = []
    with _file(tmp_path, raw).open('rb') as handle:
        index = index_from_summary(handle, 0, blocks, len(raw))
        assert len(blocks) > 5 and index.complete and not index.damaged
        assert _read_back(handle, index, blocks) == written


def test_every_unchunked_message_reads_back_where_the_scan_found_it(tmp_path) -> None:
    raw, written = _write(chunked=False)
    blocks: list[Block] = []
    with _file(tmp_path, raw).open('rb') as handle:
        index = index_by_scan(handle, 0, blocks, len(raw))
        assert blocks and all(b.offset == -1 for b in blocks)
        assert _read_back(handle, index, blocks) == written


def test_an_index_pointing_at_no_message_is_a_chunk_read_error(tmp_path) -> None:
    raw, _ = _write(chunked=True)
    blocks: list[Block] = []
    handle = _file(tmp_path, raw).open('rb')
    index_from_summary(handle, 0, blocks, len(raw))
    with pytest.raises(ChunkReadError, match='not a chunk record any more'):
        read_chunk(handle, blocks[0].offset + 1, blocks[0].length)
    data = read_chunk(handle, blocks[0].offset, blocks[0].length)
    with pytest.raises(ChunkReadError, match=f'message offset {len(data)} is outside'):
        message_in_chunk(data, len(data))
    with pytest.raises(ChunkReadError, match='no message record at offset 1 of its chunk'):
        message_in_chunk(data, 1)
    damaged = bytearray(raw)
    damaged[blocks[0].offset + blocks[0].length - 3] ^= 0xFF   # inside the compressed records
    with pytest.raises(ChunkReadError):
        read_chunk(io.BytesIO(bytes(damaged)), blocks[0].offset, blocks[0].length)
    with pytest.raises(ChunkReadError, match='unreadable message at byte 0: opcode'):
        message_at(handle, 0)
    handle.close()


# --------------------------------------------------------------------------------------------
# The fast path (the file mapped, numpy over all chunks) against the mcap library's reader
# --------------------------------------------------------------------------------------------

def _write_multi(compression: CompressionType, *, chunk_size: int = 700,
                 messages: int = 600) -> bytes:
    """Three channels at different rates (some chunks lack some channels), a schema-less
    channel, log times out of order now and then."""
    stream = io.BytesIO()
    writer = Writer(stream, chunk_size=chunk_size, compression=compression)
    writer.start()
    schema = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data')
    fast = writer.register_channel('/fast', 'cdr', schema)
    slow = writer.register_channel('/slow', 'cdr', schema)
    rare = writer.register_channel('/rare', 'cdr', 0)
    writer.register_channel('/never', 'cdr', schema)
    rng = np.random.default_rng(11)
    for k in range(messages):
        channel = rare if k % 97 == 5 else slow if k % 4 == 0 else fast
        stamp = 5_000 + 10 * k - (25 if k % 31 == 0 else 0)
        data = bytes(rng.integers(0, 256, int(rng.integers(0, 40)), dtype=np.uint8))
        writer.add_message(channel, log_time=stamp, data=data, publish_time=stamp, sequence=k)
    writer.finish()
    return stream.getvalue()


def _both(path: Path, verify: bool = True) -> tuple[FileIndex, list[Block], FileIndex,
                                                    list[Block]]:
    """(fast index, its blocks, mcap-reader index, its blocks) of one file."""
    size = path.stat().st_size
    with path.open('rb') as handle:
        fast_blocks: list[Block] = [Block(9, -1, 0)]  # indexes continue a list
        fast = mcap_index._index_mapped(handle, 0, fast_blocks, size, verify)
        slow_blocks: list[Block] = [Block(9, -1, 0)]
        slow = mcap_index._index_with_reader(handle, 0, slow_blocks, size, verify)
    return fast, fast_blocks, slow, slow_blocks


def _assert_same(a: FileIndex, b: FileIndex) -> None:
    assert (a.complete, a.warnings, a.stats_start_ns, a.stats_end_ns) == (
        b.complete, b.warnings, b.stats_start_ns, b.stats_end_ns)
    assert a.damaged == b.damaged
    assert a.channels == b.channels
    assert a.parts.keys() == b.parts.keys()
    for cid, pa in a.parts.items():
        pb = b.parts[cid]
        for name in ('stamps', 'offsets', 'piece_blocks', 'piece_counts'):
            x, y = getattr(pa, name), getattr(pb, name)
            assert x.dtype == y.dtype, (cid, name)
            assert np.array_equal(x, y), (cid, name)


@pytest.mark.parametrize('compression', [CompressionType.NONE, CompressionType.ZSTD,
                                         CompressionType.LZ4])
@pytest.mark.parametrize('verify', [True, False])
def test_the_fast_path_gives_the_mcap_readers_index(tmp_path, compression, verify) -> None:
    path = _file(tmp_path, _write_multi(compression))
    fast, fast_blocks, slow, slow_blocks = _both(path, verify)
    _assert_same(fast, slow)
    assert fast_blocks == slow_blocks and len(fast_blocks) > 10
    counts = {fast.channels[c].topic: p.stamps.shape[0] for c, p in fast.parts.items()}
    assert counts['/never'] == 0 and counts['/rare'] == 7 and sum(counts.values()) == 600
    # read_chunk's own header parse gives what mcap's Chunk.read gives.
    with path.open('rb') as handle:
        for block in fast_blocks[1:]:
            handle.seek(block.offset)
            record = handle.read(block.length)
            expected = chunk_records(Chunk.read(ReadDataStream(io.BytesIO(record[9:]))))
            assert read_chunk(handle, block.offset, block.length) == expected


def test_the_fast_path_reads_back_every_message(tmp_path) -> None:
    raw, written = _write(chunked=True)
    blocks: list[Block] = []
    with _file(tmp_path, raw).open('rb') as handle:
        index = mcap_index._index_mapped(handle, 0, blocks, len(raw), True)
        assert _read_back(handle, index, blocks) == written


@pytest.mark.parametrize('compression', [CompressionType.NONE, CompressionType.ZSTD])
@pytest.mark.parametrize('threads', [False, True])
def test_damaged_chunks_are_found_and_named_as_the_mcap_path_names_them(
        tmp_path, monkeypatch, compression, threads) -> None:
    if threads:  # the CRCs of even a small file computed by the thread pool
        monkeypatch.setattr(mcap_index, 'PARALLEL_CRC_BYTES', 0)
    raw = bytearray(_write_multi(compression))
    blocks: list[Block] = []
    with _file(tmp_path, bytes(raw)).open('rb') as handle:
        mcap_index._index_with_reader(handle, 0, blocks, len(raw), True)
    for k in (1, 4, 5):  # flip a byte near the end of three chunks' records
        raw[blocks[k].offset + blocks[k].length - 2] ^= 0x5A
    (tmp_path / 'bad').mkdir()
    fast, fast_blocks, slow, slow_blocks = _both(_file(tmp_path / 'bad', bytes(raw)))
    _assert_same(fast, slow)
    assert fast_blocks == slow_blocks
    assert [d.offset for d in fast.damaged] == [blocks[k].offset for k in (1, 4, 5)]
    if compression == CompressionType.NONE:
        assert all('CRC mismatch' in d.reason for d in fast.damaged)
    lost = sum(d.message_count or 0 for d in fast.damaged)
    kept = sum(p.stamps.shape[0] for p in fast.parts.values())
    assert lost > 0 and kept + lost == 600


def test_a_file_the_fast_path_does_not_expect_goes_through_the_mcap_reader(
        tmp_path) -> None:
    raw = _write_multi(CompressionType.NONE)
    # The statistics count one message more than the indexes hold: the fast path declines,
    # and index_from_summary answers as the reader path does.
    stream = io.BytesIO(raw)
    summary = SeekingReader(stream).get_summary()
    assert summary is not None and summary.statistics is not None
    blocks: list[Block] = []
    good = index_from_summary(_file(tmp_path, raw).open('rb'), 0, blocks, len(raw))
    assert not good.damaged and blocks
    at = raw.rindex(struct.pack('<Q', summary.statistics.message_count))
    bad = bytearray(raw)
    bad[at:at + 8] = struct.pack('<Q', summary.statistics.message_count + 1)
    (tmp_path / 'bad').mkdir()
    path = _file(tmp_path / 'bad', bytes(bad))
    with path.open('rb') as handle:
        with pytest.raises(mcap_index._Unusual):
            mcap_index._index_mapped(handle, 0, [], len(bad), True)
        blocks = [Block(9, -1, 0)]
        with pytest.raises(NeedLinearScan, match='message indexes list 600 messages but its '
                                                 'statistics 601'):
            index_from_summary(handle, 0, blocks, len(bad))
    # No summary at all: the reader's answer.
    (tmp_path / 'none').mkdir()
    stream = io.BytesIO()
    writer = Writer(stream, index_types=IndexType.NONE, repeat_channels=False,
                    repeat_schemas=False, use_statistics=False, use_summary_offsets=False)
    writer.start()
    writer.finish()
    path = _file(tmp_path / 'none', stream.getvalue())
    with path.open('rb') as handle, pytest.raises(NeedLinearScan, match='no summary section'):
        index_from_summary(handle, 0, [], path.stat().st_size)
