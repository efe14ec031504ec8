"""The index-only MCAP reader: every message read back at the place its index gives, in chunked
and unchunked files, and clear errors where the index points at no message."""

from __future__ import annotations

import io
from pathlib import Path
from typing import IO

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from idrrl_bags.errors import ChunkReadError
from idrrl_bags.mcap_index import (
    Block,
    FileIndex,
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
