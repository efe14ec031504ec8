"""The reel's bag model on bags it did not write: rosbag2 sqlite3 storage (written by
rosbags), third-party compressed MCAP with a damaged chunk, our own bag with a CRC-damaged
chunk, and the ``reel`` command line on them (no traceback, no refusal)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import StoragePlugin, Writer

from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.cdr import default_typestore
from reel_annotator.bagmodel import EpisodeBag, open_path
from reel_annotator.errors import BagOpenError
from reel_annotator.loader import load, reward_series

TS = default_typestore()
T = TS.types
STRING = 'std_msgs/msg/String'
V3S = 'geometry_msgs/msg/Vector3Stamped'


def string_cdr(text: str) -> bytes:
    return bytes(TS.serialize_cdr(T[STRING](text), STRING))


def reward_cdr(stamp_ns: int, reward: float, status: float, episode: float) -> bytes:
    header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](
        stamp_ns // 10**9, stamp_ns % 10**9), 'plate')
    msg = T[V3S](header, T['geometry_msgs/msg/Vector3'](reward, status, episode))
    return bytes(TS.serialize_cdr(msg, V3S))


def tree(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob('*'))
            if p.is_file()}


# -- sqlite3 --------------------------------------------------------------------------------

def write_sqlite_bag(path: Path, steps: int = 40) -> dict[str, list[tuple[int, bytes]]]:
    written: dict[str, list[tuple[int, bytes]]] = {'/chatter': [], ifc.REWARD: []}
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        chatter = writer.add_connection('/chatter', STRING, typestore=TS)
        reward = writer.add_connection(ifc.REWARD, V3S, typestore=TS)
        for i in range(steps):
            t = 5 * 10**9 + 10**7 * i
            raw = string_cdr(f'm{i}')
            writer.write(chatter, t, raw)
            written['/chatter'].append((t, raw))
            raw = reward_cdr(t + 1, -0.5, ifc.STATUS_START if i == 0 else 0.0, 1.0)
            writer.write(reward, t + 1, raw)
            written[ifc.REWARD].append((t + 1, raw))
    return written


def test_a_sqlite3_bag_opens_with_its_timeline_messages_and_rewards(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'sq'
    written = write_sqlite_bag(bag_dir)
    assert any(bag_dir.glob('*.db3'))
    before = tree(bag_dir)
    opened = open_path(bag_dir)
    assert isinstance(opened, EpisodeBag)
    with opened as bag:
        assert bag.storage == 'sqlite3' and not bag.salvaged and bag.warnings == ()
        for topic, items in written.items():
            np.testing.assert_array_equal(bag.tracks[topic].stamps_ns, [t for t, _ in items])
            assert [bag.raw(topic, i)[1] for i in range(len(items))] == [r for _, r in items]
        assert bag.tracks[ifc.REWARD].type_name == V3S
        assert bag.message('/chatter', 7).msg.data == 'm7'
        assert bag.latest_at('/chatter', written['/chatter'][3][0] + 5).msg.data == 'm3'
        assert (bag.start_ns, bag.end_ns) == (written['/chatter'][0][0],
                                              written[ifc.REWARD][-1][0])
        assert bag.series(ifc.REWARD)['return'][-1] == pytest.approx(-0.5 * 39)
    result = load(bag_dir, None, None)  # what the reel's worker does
    with result.bag:
        assert result.wants_rewards and result.warnings == []
    series, note = reward_series(bag_dir)
    assert series is not None and note == '' and series['return'][-1] == pytest.approx(-19.5)
    single = open_path(next(bag_dir.glob('*.db3')))  # a lone .db3 file too
    with single:
        assert single.tracks['/chatter'].count == 40
    assert tree(bag_dir) == before  # read-only: no -shm/-wal, nothing changed


def test_a_sqlite3_database_that_is_not_a_bag_is_a_bag_open_error(tmp_path: Path) -> None:
    junk = tmp_path / 'junk.db3'
    junk.write_bytes(b'SQLite format 3\x00' + b'\x00' * 200)
    with pytest.raises(BagOpenError, match='junk.db3'):
        open_path(junk)


# -- damaged chunks -------------------------------------------------------------------------

def write_compressed_mcap(path: Path, compression: str, count: int = 300) -> None:
    msgdef, _ = TS.generate_msgdef(STRING, ros_version=2)
    with path.open('wb') as f:
        w = McapWriter(f, chunk_size=2000, compression=CompressionType[compression.upper()])
        w.start(profile='ros2', library='third party')
        sid = w.register_schema(STRING, 'ros2msg', msgdef.encode())
        cid = w.register_channel('/chatter', 'cdr', sid)
        for i in range(count):
            w.add_message(cid, log_time=1000 + 10 * i, publish_time=1000 + 10 * i,
                          data=string_cdr(f'hello {i} ' * 5), sequence=i)
        w.finish()


def flip_chunk(path: Path, which: int) -> tuple[int, int]:
    data = bytearray(path.read_bytes())
    with path.open('rb') as f:
        chunk = make_reader(f).get_summary().chunk_indexes[which]
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    for k in range(6):
        data[mid + k] ^= 0xA5
    path.write_bytes(bytes(data))
    return chunk.message_start_time, chunk.message_end_time


def damaged_bag(tmp_path: Path, kind: str, which: int = 3) -> tuple[Path, int, int]:
    path = tmp_path / f'{kind}.mcap'
    if kind == 'own':
        with EpisodeBagWriter(tmp_path / 'own', flush=FlushPolicy(max_messages=24,
                                                                  fsync=False)) as writer:
            for i in range(300):
                writer.write('/chatter', STRING, 1000 + 10 * i, string_cdr(f'hello {i} ' * 5))
        os.replace(tmp_path / 'own' / 'own_0.mcap', path)
    else:
        write_compressed_mcap(path, kind)
    start, end = flip_chunk(path, which)
    return path, start, end


@pytest.mark.parametrize('kind', ['own', 'zstd', 'lz4'])
@pytest.mark.parametrize('truncate', [False, True])
def test_a_damaged_chunk_opens_without_it_and_names_the_range(tmp_path: Path, kind: str,
                                                             truncate: bool) -> None:
    path, start, end = damaged_bag(tmp_path, kind)
    if truncate:  # no summary either: the linear read (salvage) must skip it too
        path.write_bytes(path.read_bytes()[:-200])
    lost = (end - start) // 10 + 1
    with EpisodeBag(path) as bag:
        assert bag.salvaged is truncate
        track = bag.tracks['/chatter']
        kept = [i for i in range(300) if not start <= 1000 + 10 * i <= end]
        assert track.count <= len(kept) and track.count >= len(kept) - 30 * truncate
        np.testing.assert_array_equal(track.stamps_ns, [1000 + 10 * i for i in kept][
            :track.count])
        assert [(d.start_ns, d.end_ns, d.message_count) for d in bag.damaged] == [
            (start, end, lost)]
        text = f'log time {start} to {end} ns, {lost} messages lost'
        assert any(text in w for w in bag.warnings), bag.warnings
        # Every readable message decodes; seeking into the damaged range gives the last
        # message before it, never an exception.
        assert [bag.message('/chatter', i).msg.data for i in range(track.count)] == [
            f'hello {i} ' * 5 for i in kept[:track.count]]
        inside = bag.latest_at('/chatter', (start + end) // 2)
        assert inside is not None and inside.log_time_ns == start - 10
        assert list(bag.messages_between('/chatter', start, end)) == []


@pytest.mark.gui   # the reel program's window (Qt, offscreen) in a child process
@pytest.mark.parametrize('kind', ['own', 'lz4'])
def test_the_reel_command_opens_a_damaged_bag_without_a_traceback(tmp_path: Path,
                                                                  kind: str) -> None:
    # The first chunk is damaged: the views decode at the playhead (the bag's start) at once.
    path, _, _ = damaged_bag(tmp_path, kind, which=0)
    env = dict(os.environ, QT_QPA_PLATFORM='offscreen',
               PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.run(
        [sys.executable, '-m', 'reel_annotator.app', str(path), '--quit-after-ms', '1500'],
        capture_output=True, text=True, env=env, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr, proc.stderr
