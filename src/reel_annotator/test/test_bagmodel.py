"""The reel's bag model: timelines from MCAP indexes, decode on demand, salvage, runs, errors.

Fixture runs are recorded in ``tmp_path`` from in-process episodes of the arm simulator core
(:class:`arm_sim.sim_core.SimCore`, seeded random actions), serialized with the rosbags
typestore and written by the project's writer (:class:`idrrl_bags.writer.EpisodeBagWriter`)
with log time = sim time, one bag per episode plus the run index, as the recorder lays a run
out.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from arm_sim.physics import JOINT_NAMES
from arm_sim.sim_core import EpisodeEvent, SimConfig, SimCore, Snapshot, action_to_command
from idrrl_bags.run_index import EpisodeRecord, RunIndex, episode_dir_name
from idrrl_bags.splitter import EpisodeSummary
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.cdr import default_typestore
from reel_annotator import bagmodel
from reel_annotator.bagmodel import (
    BagOpenError,
    EpisodeBag,
    RunSource,
    open_path,
)
from reel_annotator.errors import BagReadError, UnknownTopicError

TS = default_typestore()
T = TS.types
TYPES = {t.name: t.type_name for t in ifc.TOPICS}
JS, ODOM, REWARD, EVENTS = ifc.JOINT_STATES, ifc.BALL_ODOM, ifc.REWARD, ifc.EPISODE_EVENTS
COMMANDS, CLOCK = ifc.COMMANDS, ifc.CLOCK


# -- recording in-process episodes -----------------------------------------------------------

def _stamp(ns: int) -> Any:
    return T['builtin_interfaces/msg/Time'](ns // 10**9, ns % 10**9)


def _cdr(msg: Any, type_name: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, type_name))


def snapshot_messages(snap: Snapshot) -> list[tuple[str, bytes]]:
    """The four state messages of a snapshot, filled as arm_sim.node fills them."""
    header = T['std_msgs/msg/Header']
    vec3 = T['geometry_msgs/msg/Vector3']
    js = T['sensor_msgs/msg/JointState'](
        header(_stamp(snap.stamp_ns), ifc.BASE_FRAME), list(JOINT_NAMES),
        np.array(snap.joint_positions_rad), np.array(snap.joint_velocities_rad_s),
        np.array([], dtype=np.float64))
    odom = T['nav_msgs/msg/Odometry'](
        header(_stamp(snap.stamp_ns), ifc.PLATE_FRAME), ifc.BALL_FRAME,
        T['geometry_msgs/msg/PoseWithCovariance'](
            T['geometry_msgs/msg/Pose'](
                T['geometry_msgs/msg/Point'](*snap.ball_position_m, 0.0),
                T['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0)), np.zeros(36)),
        T['geometry_msgs/msg/TwistWithCovariance'](
            T['geometry_msgs/msg/Twist'](vec3(*snap.ball_velocity_m_s, 0.0),
                                         vec3(0.0, 0.0, 0.0)), np.zeros(36)))
    reward = T['geometry_msgs/msg/Vector3Stamped'](
        header(_stamp(snap.stamp_ns), ifc.PLATE_FRAME),
        vec3(snap.reward, float(snap.status), float(snap.episode)))
    clock = T['rosgraph_msgs/msg/Clock'](_stamp(snap.stamp_ns))
    return [(CLOCK, _cdr(clock, TYPES[CLOCK])), (JS, _cdr(js, TYPES[JS])),
            (ODOM, _cdr(odom, TYPES[ODOM])), (REWARD, _cdr(reward, TYPES[REWARD]))]


def command_cdr(action: int) -> bytes:
    msg = T['std_msgs/msg/Float64MultiArray'](
        T['std_msgs/msg/MultiArrayLayout']([], 0), np.array(action_to_command(action, 0.5)))
    return _cdr(msg, TYPES[COMMANDS])


def string_cdr(text: str) -> bytes:
    return _cdr(T['std_msgs/msg/String'](text), 'std_msgs/msg/String')


@dataclass
class RecordedEpisode:
    number: int
    path: Path
    written: dict[str, list[tuple[int, bytes]]] = field(default_factory=lambda: defaultdict(list))
    snapshots: list[Snapshot] = field(default_factory=list)
    ret: float = 0.0


@dataclass
class RecordedRun:
    path: Path
    run_id: str
    episodes: list[RecordedEpisode]


def record_run(root: Path, run_id: str = 'testrun', episodes: int = 3, steps: int = 30,
               seed: int = 7, crash_last: bool = False) -> RecordedRun:
    """Run ``episodes`` arm episodes of at most ``steps`` steps and record them as a run.

    ``crash_last``: the last episode's writer is aborted (flushed chunks, no summary, no
    metadata.yaml, no index entry), as a killed recorder leaves it.
    """
    run_dir = root / run_id
    index = RunIndex(run_dir, run_id)
    run_dir.mkdir(parents=True)
    index.save()
    core = SimCore(SimConfig(seed=seed, max_episode_steps=steps, max_episodes=episodes))
    rng = np.random.default_rng(seed)
    topics = [TopicInfo.from_spec(t) for t in ifc.TOPICS]
    recorded: list[RecordedEpisode] = []
    writer: EpisodeBagWriter | None = None
    current: RecordedEpisode | None = None
    last_stamp = 0

    def write(topic: str, stamp: int, raw: bytes) -> None:
        assert writer is not None and current is not None
        writer.write(topic, TYPES[topic], stamp, raw)
        current.written[topic].append((stamp, raw))

    outputs = core.begin()
    while True:
        for item in outputs:
            if isinstance(item, EpisodeEvent) and item.event == 'start':
                number = len(recorded)
                current = RecordedEpisode(number, run_dir / episode_dir_name(number))
                writer = EpisodeBagWriter(current.path, topics,
                                          flush=FlushPolicy(max_messages=16, fsync=False))
                recorded.append(current)
                write(EVENTS, item.stamp_ns, string_cdr(item.to_json()))
            elif isinstance(item, EpisodeEvent):
                assert writer is not None and current is not None
                write(EVENTS, item.stamp_ns, string_cdr(item.to_json()))
                current.ret = item.return_
                if crash_last and core.done:
                    writer.abort()
                else:
                    info = writer.close()
                    summary = EpisodeSummary(current.number, item.episode, False,
                                             current.snapshots[0].stamp_ns, item.stamp_ns,
                                             item.steps, item.return_, item.reason, 0)
                    index.add(EpisodeRecord.from_close(summary, info, run_dir))
            else:
                assert current is not None
                current.snapshots.append(item)
                last_stamp = item.stamp_ns
                for topic, raw in snapshot_messages(item):
                    write(topic, item.stamp_ns, raw)
        if core.done:
            break
        action = int(rng.integers(0, 8))
        write(COMMANDS, last_stamp, command_cdr(action))
        outputs = core.step(action)
    return RecordedRun(run_dir, run_id, recorded)


@pytest.fixture(scope='module')
def run(tmp_path_factory: pytest.TempPathFactory) -> RecordedRun:
    return record_run(tmp_path_factory.mktemp('bags'))


@pytest.fixture(scope='module')
def crashed_run(tmp_path_factory: pytest.TempPathFactory) -> RecordedRun:
    return record_run(tmp_path_factory.mktemp('crashed'), run_id='crashed', episodes=2,
                      steps=60, crash_last=True)


def tree_state(path: Path) -> dict[str, tuple[str, int]]:
    """Every file under ``path`` with its SHA-256 and mtime: proof nothing was written."""
    return {str(p.relative_to(path)): (hashlib.sha256(p.read_bytes()).hexdigest(),
                                       p.stat().st_mtime_ns)
            for p in sorted(path.rglob('*')) if p.is_file()}


# -- the timeline --------------------------------------------------------------------------

def test_timeline_equals_what_was_written(run: RecordedRun) -> None:
    ep = run.episodes[1]
    with EpisodeBag(ep.path) as bag:
        assert not bag.salvaged and bag.warnings == ()
        assert list(bag.tracks) == [t.name for t in ifc.TOPICS]  # registration order
        for topic, items in ep.written.items():
            track = bag.tracks[topic]
            assert track.type_name == TYPES[topic]
            assert track.count == len(items)
            assert track.stamps_ns.dtype == np.int64
            np.testing.assert_array_equal(track.stamps_ns, sorted(s for s, _ in items))
        assert bag.message_count == sum(len(v) for v in ep.written.values())
        all_stamps = [s for v in ep.written.values() for s, _ in v]
        assert (bag.start_ns, bag.end_ns) == (min(all_stamps), max(all_stamps))
        assert bag.run_id == run.run_id and bag.episode == 1


def test_timeline_matches_the_rosbags_reader(run: RecordedRun) -> None:
    ep = run.episodes[0]
    counts: dict[str, list[int]] = defaultdict(list)
    with RosbagsReader(ep.path) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        for conn, stamp, _ in reader.messages():
            counts[conn.topic].append(stamp)
    with EpisodeBag(ep.path) as bag:
        for topic, stamps in counts.items():
            np.testing.assert_array_equal(bag.tracks[topic].stamps_ns, stamps)
        events_qos = bag.tracks[EVENTS].qos_profiles()
        assert events_qos[0]['durability'] == 'transient_local'
        assert qos[EVENTS][0].depth == events_qos[0]['depth'] == 100
        assert bag.tracks[CLOCK].qos_profiles()[0]['reliability'] == 'best_effort'


def test_stamps_are_read_only_and_the_track_api(run: RecordedRun) -> None:
    with EpisodeBag(run.episodes[0].path) as bag:
        with pytest.raises(ValueError, match='read-only'):
            bag.tracks[JS].stamps_ns[0] = 0
        with pytest.raises(UnknownTopicError, match="no topic '/nope'"):
            bag.message('/nope', 0)
        with pytest.raises(IndexError, match='out of range'):
            bag.message(JS, bag.tracks[JS].count)


# -- decoding on demand ------------------------------------------------------------------

def test_message_decodes_on_demand_with_raw_and_fields(run: RecordedRun) -> None:
    ep = run.episodes[2]
    with EpisodeBag(ep.path) as bag:
        for i in (0, 7, bag.tracks[JS].count - 1):
            m = bag.message(JS, i)
            snap = ep.snapshots[i]
            assert m.log_time_ns == snap.stamp_ns and m.index == i and m.error is None
            assert m.raw == ep.written[JS][i][1]
            np.testing.assert_allclose(m.msg.position, snap.joint_positions_rad)
            assert m.fields['header.stamp.sec'] == snap.stamp_ns // 10**9
            assert m.fields['header.frame_id'] == ifc.BASE_FRAME
            assert list(m.fields['name']) == list(JOINT_NAMES)
        odom = bag.message(ODOM, 3)
        assert odom.fields['pose.pose.position.x'] == pytest.approx(ep.snapshots[3]
                                                                   .ball_position_m[0])
        ev = bag.message(EVENTS, 0)
        assert json.loads(ev.msg.data)['event'] == 'start'
        assert bag.message(JS, 7) is bag.message(JS, 7)  # LRU cache


def test_latest_at_and_messages_between(run: RecordedRun) -> None:
    ep = run.episodes[0]
    with EpisodeBag(ep.path) as bag:
        stamps = bag.tracks[REWARD].stamps_ns
        assert bag.latest_at(REWARD, int(stamps[0]) - 1) is None
        assert bag.index_at(REWARD, int(stamps[0]) - 1) == -1
        assert bag.latest_at(REWARD, int(stamps[4])).index == 4       # exactly on a stamp
        assert bag.latest_at(REWARD, int(stamps[4]) + 1).index == 4   # between stamps
        assert bag.latest_at(REWARD, int(stamps[5]) - 1).index == 4
        assert bag.latest_at(REWARD, 2**62).index == len(stamps) - 1
        got = list(bag.messages_between(REWARD, int(stamps[2]), int(stamps[5])))
        assert [m.index for m in got] == [2, 3, 4, 5]                 # both ends inclusive
        assert [m.log_time_ns for m in got] == [int(s) for s in stamps[2:6]]
        assert list(bag.messages_between(REWARD, int(stamps[5]), int(stamps[2]))) == []


def test_series_of_reward(run: RecordedRun) -> None:
    ep = run.episodes[1]
    with EpisodeBag(ep.path) as bag:
        s = bag.series(REWARD)
        snaps = ep.snapshots
        np.testing.assert_array_equal(s['stamp_ns'], [p.stamp_ns for p in snaps])
        np.testing.assert_array_equal(s['header_stamp_ns'], [p.stamp_ns for p in snaps])
        np.testing.assert_allclose(s['reward'], [p.reward for p in snaps])
        np.testing.assert_array_equal(s['status'], [p.status for p in snaps])
        np.testing.assert_array_equal(s['episode'], [p.episode for p in snaps])
        assert s['status'][0] == ifc.STATUS_START and s['status'].dtype == np.int64
        assert s['return'][-1] == pytest.approx(ep.ret)
        np.testing.assert_allclose(s['return'], np.cumsum([p.reward for p in snaps]))
        js = bag.series(JS)
        assert js['position'].shape == (len(snaps), 6)
        np.testing.assert_allclose(js['velocity'][5], snaps[5].joint_velocities_rad_s)
        with pytest.raises(BagReadError, match='more than max_messages=3'):
            bag.series(ODOM, max_messages=3)


def test_return_counts_a_republished_state_once(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'b'
    vec = T['geometry_msgs/msg/Vector3']
    with EpisodeBagWriter(bag_dir) as writer:
        for i, (stamp, r, status) in enumerate([(10, 0.0, 3), (20, -1.0, 0), (20, -1.0, 0),
                                                (30, -2.0, 1), (40, 0.0, 3), (50, -1.0, 0)]):
            msg = T['geometry_msgs/msg/Vector3Stamped'](
                T['std_msgs/msg/Header'](_stamp(stamp), 'plate'), vec(r, float(status), 1.0))
            writer.write(REWARD, TYPES[REWARD], 100 + i, _cdr(msg, TYPES[REWARD]))
    with EpisodeBag(bag_dir) as bag:
        np.testing.assert_allclose(bag.series(REWARD)['return'], [0, -1, -1, -3, 0, -1])


def test_out_of_order_log_times_are_sorted_with_their_messages(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'b'
    with EpisodeBagWriter(bag_dir, flush=FlushPolicy(max_messages=2, fsync=False)) as writer:
        for stamp in (50, 10, 40, 20, 30):
            writer.write(EVENTS, TYPES[EVENTS], stamp, string_cdr(f'at {stamp}'))
    with EpisodeBag(bag_dir) as bag:
        np.testing.assert_array_equal(bag.tracks[EVENTS].stamps_ns, [10, 20, 30, 40, 50])
        assert [bag.message(EVENTS, i).msg.data for i in range(5)] == [
            f'at {s}' for s in (10, 20, 30, 40, 50)]


# -- unknown types -----------------------------------------------------------------------

def test_type_missing_from_the_typestore_decodes_from_the_bag_schema(tmp_path: Path) -> None:
    custom = get_typestore(Stores.ROS2_JAZZY)
    custom.register(get_types_from_msg('float64 a\nint32 b\nstring note', 'lab_msgs/msg/Pair'))
    pair = custom.types['lab_msgs/msg/Pair'](1.5, -3, 'hi')
    with EpisodeBagWriter(tmp_path / 'b', typestore=custom) as writer:
        writer.write('/pair', 'lab_msgs/msg/Pair', 5, bytes(custom.serialize_cdr(
            pair, 'lab_msgs/msg/Pair')))
    assert 'lab_msgs/msg/Pair' not in TS.fielddefs
    with EpisodeBag(tmp_path / 'b') as bag:
        m = bag.message('/pair', 0)
        assert m.error is None
        assert (m.msg.a, m.msg.b, m.msg.note) == (1.5, -3, 'hi')
        assert m.fields == {'a': 1.5, 'b': -3, 'note': 'hi'}
        assert bag.series('/pair')['b'].tolist() == [-3]
    assert 'lab_msgs/msg/Pair' not in TS.fielddefs  # the shared typestore is untouched


def write_mcap_with_unknown_type(path: Path) -> bytes:
    raw = b'\x00\x01\x00\x00' + bytes(range(16))
    with path.open('wb') as handle:
        writer = McapWriter(handle)
        writer.start(profile='ros2', library='test')
        schema = writer.register_schema('lab_msgs/msg/Mystery', 'ros2msg', b'')
        channel = writer.register_channel('/mystery', 'cdr', schema)
        plain = writer.register_channel('/chatter', 'cdr', writer.register_schema(
            'std_msgs/msg/String', 'ros2msg', b'string data'))
        for i in range(3):
            writer.add_message(channel, log_time=100 + i, data=raw, publish_time=100 + i)
        writer.add_message(plain, log_time=150, data=string_cdr('hello'), publish_time=150)
        writer.finish()
    return raw


def test_unknown_type_is_still_listed_with_raw_bytes(tmp_path: Path) -> None:
    raw = write_mcap_with_unknown_type(tmp_path / 'mystery.mcap')
    bag = open_path(tmp_path / 'mystery.mcap')
    assert isinstance(bag, EpisodeBag)
    with bag:
        track = bag.tracks['/mystery']
        assert track.type_name == 'lab_msgs/msg/Mystery' and track.count == 3
        np.testing.assert_array_equal(track.stamps_ns, [100, 101, 102])
        m = bag.message('/mystery', 1)
        assert m.msg is None and m.fields == {} and m.raw == raw
        assert m.log_time_ns == 101 and 'unknown' in (m.error or '')
        assert bag.latest_at('/mystery', 101).index == 1
        assert list(bag.series('/mystery')) == ['stamp_ns']
        assert bag.message('/chatter', 0).msg.data == 'hello'
        assert bag.run_id is None and bag.episode is None
        assert any('metadata.yaml' in w for w in bag.warnings) is False  # a plain .mcap


# -- truncated bags: salvage, read-only ---------------------------------------------------

def test_truncated_episode_of_a_run_is_salvaged_read_only(crashed_run: RecordedRun) -> None:
    before = tree_state(crashed_run.path)
    ep = crashed_run.episodes[-1]
    assert not (ep.path / 'metadata.yaml').exists()
    source = open_path(crashed_run.path)
    assert isinstance(source, RunSource)
    entry = source.entry(ep.number)
    assert not entry.complete and entry.start_ns is None
    assert source.entry(0).complete
    assert any('not in the run index' in w for w in source.warnings)
    with source.open_episode(ep.number) as bag:
        assert bag.salvaged
        assert bag.warnings[0].startswith('truncated')
        assert any('metadata.yaml' in w for w in bag.warnings)
        assert bag.run_id == 'crashed' and bag.episode == ep.number
        for topic, items in ep.written.items():
            got = bag.tracks[topic].stamps_ns
            # What was flushed is recovered: a prefix of what was written, in order.
            np.testing.assert_array_equal(got, [s for s, _ in items][:got.shape[0]])
        assert bag.tracks[JS].count > 0
        m = bag.message(JS, 2)
        assert m.raw == ep.written[JS][2][1] and m.msg is not None
    assert tree_state(crashed_run.path) == before  # nothing written, nothing touched


def test_every_truncation_point_opens_or_fails_cleanly(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'b'
    with EpisodeBagWriter(bag_dir, flush=FlushPolicy(max_messages=3, fsync=False)) as writer:
        for i in range(20):
            writer.write(EVENTS, TYPES[EVENTS], 1000 + i, string_cdr(f'm{i}'))
    data = (bag_dir / 'b_0.mcap').read_bytes()
    cut = tmp_path / 'cut.mcap'
    previous = 0
    for n in range(0, len(data), 97):
        cut.write_bytes(data[:n])
        try:
            bag = EpisodeBag(cut)
        except BagOpenError as err:
            assert str(cut) in str(err)
            assert previous == 0  # failing only before the first complete chunk
            continue
        with bag:
            count = bag.tracks[EVENTS].count
            # Whole chunks of 3 (the flush policy), all 20 once the cut is past the data.
            assert bag.salvaged and (count % 3 == 0 or count == 20) and previous <= count <= 20
            assert [bag.message(EVENTS, i).msg.data for i in range(count)] == [
                f'm{i}' for i in range(count)]
            previous = count
    assert previous >= 15
    cut.write_bytes(data[:-1])  # only the closing magic missing: every chunk is there
    with EpisodeBag(cut) as bag:
        assert bag.salvaged and bag.tracks[EVENTS].count == 20


def test_linear_scan_gives_the_same_timeline_as_the_indexes(run: RecordedRun,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    ep = run.episodes[0]
    with EpisodeBag(ep.path) as indexed:
        expected = {k: t.stamps_ns.copy() for k, t in indexed.tracks.items()}
        decoded = [indexed.message(ODOM, i).raw for i in range(indexed.tracks[ODOM].count)]

    def no_summary(*args: Any) -> Any:
        raise bagmodel.NeedLinearScan('the test removed it')

    monkeypatch.setattr(bagmodel, 'index_from_summary', no_summary)
    with EpisodeBag(ep.path) as scanned:
        assert not scanned.salvaged
        assert any('read front to back because the test removed it' in w
                   for w in scanned.warnings)
        assert {k: t.stamps_ns.tolist() for k, t in scanned.tracks.items()} == {
            k: v.tolist() for k, v in expected.items()}
        assert [scanned.message(ODOM, i).raw for i in range(len(decoded))] == decoded


def test_a_crc_damaged_chunk_is_left_out_with_a_warning_naming_its_range(tmp_path: Path
                                                                          ) -> None:
    bag_dir = tmp_path / 'b'
    with EpisodeBagWriter(bag_dir, flush=FlushPolicy(max_messages=2, fsync=False)) as writer:
        for i in range(6):
            writer.write(EVENTS, TYPES[EVENTS], 10 + i, string_cdr(f'payload-{i}'))
    mcap = bag_dir / 'b_0.mcap'
    data = bytearray(mcap.read_bytes())
    at = data.find(b'payload-3')
    data[at] ^= 0xFF
    mcap.write_bytes(bytes(data))
    with EpisodeBag(bag_dir) as bag:  # the chunk of messages 2 and 3 fails its CRC
        assert not bag.salvaged
        np.testing.assert_array_equal(bag.tracks[EVENTS].stamps_ns, [10, 11, 14, 15])
        assert [(d.start_ns, d.end_ns, d.message_count) for d in bag.damaged] == [(12, 13, 2)]
        assert any('log time 12 to 13 ns, 2 messages lost' in w and 'CRC mismatch' in w
                   for w in bag.warnings)
        # Seeking into the damaged range shows the last readable message before it.
        assert bag.latest_at(EVENTS, 13).msg.data == 'payload-1'
        assert [m.msg.data for m in bag.messages_between(EVENTS, 0, 99)] == [
            'payload-0', 'payload-1', 'payload-4', 'payload-5']
    with EpisodeBag(bag_dir, verify_chunks=False) as bag:  # not checked at open:
        assert bag.tracks[EVENTS].count == 6 and bag.damaged == ()
        assert bag.message(EVENTS, 0).msg.data == 'payload-0'
        broken = bag.message(EVENTS, 3)  # an error result, not an exception
        assert broken.msg is None and broken.raw == b'' and 'CRC mismatch' in broken.error
        assert broken.log_time_ns == 13
        with pytest.raises(BagReadError, match='CRC mismatch'):
            bag.raw(EVENTS, 3)


# -- runs ------------------------------------------------------------------------------------

def test_run_directory_lists_its_episodes_from_the_index(run: RecordedRun) -> None:
    source = open_path(run.path)
    assert isinstance(source, RunSource)
    assert source.run_id == run.run_id and source.warnings == ()
    assert [e.number for e in source.episodes] == [0, 1, 2]
    assert source.annotations_path == run.path / 'annotations.json'
    for entry, ep in zip(source.episodes, run.episodes, strict=True):
        assert entry.complete and entry.path == ep.path
        assert entry.return_ == pytest.approx(ep.ret)
        assert entry.steps == len(ep.snapshots) - 1
        stamps = [s for v in ep.written.values() for s, _ in v]
        assert (entry.start_ns, entry.end_ns) == (min(stamps), max(stamps))
        assert entry.sim_episode == ep.number + 1
        assert entry.message_count == sum(len(v) for v in ep.written.values())
    with source.open_episode(2) as bag:
        assert (bag.run_id, bag.episode) == (run.run_id, 2)
        assert bag.tracks[JS].count == len(run.episodes[2].snapshots)
    with pytest.raises(BagOpenError, match='has no episode 9'):
        source.open_episode(9)


def test_open_path_accepts_a_bag_directory_and_its_mcap_file(run: RecordedRun) -> None:
    ep = run.episodes[1]
    by_dir = open_path(ep.path)
    by_file = open_path(next(ep.path.glob('*.mcap')))
    assert isinstance(by_dir, EpisodeBag) and isinstance(by_file, EpisodeBag)
    with by_dir, by_file:
        assert by_file.episode == by_dir.episode == 1 and by_file.run_id == run.run_id
        assert {k: t.count for k, t in by_dir.tracks.items()} == {
            k: t.count for k, t in by_file.tracks.items()}


def test_split_bag_files_are_merged_into_one_timeline(tmp_path: Path) -> None:
    for name, stamps in (('a', (10, 30)), ('b', (20, 40))):
        with EpisodeBagWriter(tmp_path / name) as writer:
            for s in stamps:
                writer.write(EVENTS, TYPES[EVENTS], s, string_cdr(f'{name}{s}'))
    os.replace(tmp_path / 'b' / 'b_0.mcap', tmp_path / 'a' / 'a_1.mcap')
    with EpisodeBag(tmp_path / 'a') as bag:
        assert len(bag.mcap_paths) == 2
        np.testing.assert_array_equal(bag.tracks[EVENTS].stamps_ns, [10, 20, 30, 40])
        assert [bag.message(EVENTS, i).msg.data for i in range(4)] == ['a10', 'b20', 'a30',
                                                                       'b40']
        assert any('counts 2 messages' in w for w in bag.warnings)


# -- bad paths -------------------------------------------------------------------------------

def _write(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(('make', 'match'), [
    (lambda d: d / 'missing', 'does not exist'),
    (lambda d: (d / 'empty').mkdir() or d / 'empty', 'empty directory'),
    (lambda d: _write(d / 'x' / 'notes.txt', b'hello') and d / 'x', 'is not a bag or a run'),
    (lambda d: _write(d / 'notes.txt', b'hello'),
     r'is not a bag: expected a \.mcap or \.db3 file'),
    (lambda d: _write(d / 'zero.mcap', b''), r'is empty \(0 bytes\)'),
    (lambda d: _write(d / 'junk.mcap', bytes(range(256)) * 4), 'is not an MCAP file'),
    (lambda d: _write(d / 'bag' / 'bag_0.mcap', b''), r'is empty \(0 bytes\)'),
    (lambda d: _write(d / 'head.mcap', b'\x89MCAP0\r\n' + b'\x01' * 40),
     'truncated bag with nothing recoverable'),
    (lambda d: _write(d / 'run' / 'index.json', b'{"format": "other"}') and d / 'run',
     'unusable run index'),
])
def test_bad_paths_raise_bag_open_error_naming_the_path(tmp_path: Path, make: Any,
                                                        match: str) -> None:
    path = make(tmp_path)
    with pytest.raises(BagOpenError, match=match) as info:
        open_path(path)
    assert str(path) in str(info.value) or str(path.parent) in str(info.value)


def test_a_closed_bag_refuses_reads(run: RecordedRun) -> None:
    bag = EpisodeBag(run.episodes[0].path)
    bag.close()
    bag.close()
    with pytest.raises(BagReadError, match='is closed'):
        bag.message(REWARD, 0)
