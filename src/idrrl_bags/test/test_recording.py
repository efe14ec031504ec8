"""Episode bags, salvage, the run index and the episode splitter (pure: no rclpy)."""

from __future__ import annotations

import json
import os
import random
import select
import signal
import subprocess
import sys
import textwrap
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader as RosbagsReader

import idrrl_bags as rec
from idrrl_bags.errors import BagExistsError, RecordingError, RunIndexError
from idrrl_bags.inspector import Arrival, EpisodeEvent
from idrrl_bags.run_index import EpisodeRecord
from idrrl_bags.splitter import CloseEpisode, EpisodeSplitter, OpenEpisode, WriteMessage
from idrrl_bags.writer import (
    EpisodeBagWriter,
    FlushPolicy,
    TopicInfo,
    offered_qos_list,
    offered_qos_yaml,
)
from idrrl_common.errors import IdrrlError
from idrrl_interfaces import arm as ifc
from idrrl_interfaces import cdr
from idrrl_interfaces.qos import qos_profile_dict

TS = cdr.default_typestore()
T = TS.types
MS = 1_000_000
JS, ODOM, REWARD, EVENTS = ifc.JOINT_STATES, ifc.BALL_ODOM, ifc.REWARD, ifc.EPISODE_EVENTS
COMMANDS, CLOCK = ifc.COMMANDS, ifc.CLOCK
START, RUNNING, FELL = ifc.STATUS_START, ifc.STATUS_RUNNING, ifc.STATUS_TERMINATED


# -- message builders (rosbags typestore: exact CDR, decodable by rosbags and mcap-ros2) -------

def _header(stamp_ns: int, frame: str = 'plate') -> Any:
    return T['std_msgs/msg/Header'](
        T['builtin_interfaces/msg/Time'](stamp_ns // 10**9, stamp_ns % 10**9), frame)


def joint_state_cdr(stamp_ns: int, position: float) -> bytes:
    msg = T['sensor_msgs/msg/JointState'](
        _header(stamp_ns, 'base_link'), ['joint_1_s'], np.array([position]),
        np.array([0.0]), np.array([], dtype=np.float64))
    return bytes(TS.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


def reward_cdr(stamp_ns: int, reward: float, status: int, episode: int) -> bytes:
    msg = T['geometry_msgs/msg/Vector3Stamped'](
        _header(stamp_ns), T['geometry_msgs/msg/Vector3'](reward, float(status), float(episode)))
    return bytes(TS.serialize_cdr(msg, 'geometry_msgs/msg/Vector3Stamped'))


def string_cdr(text: str) -> bytes:
    return bytes(TS.serialize_cdr(T['std_msgs/msg/String'](text), 'std_msgs/msg/String'))


def contract_topics() -> list[TopicInfo]:
    return [TopicInfo.from_spec(t) for t in ifc.TOPICS]


# -- writer round trip -----------------------------------------------------------------------

def write_sample_bag(path: Path, steps: int = 5) -> EpisodeBagWriter:
    writer = EpisodeBagWriter(path, contract_topics())
    for i in range(steps):
        stamp = 1_000 * MS + i * 10 * MS
        writer.write(JS, 'sensor_msgs/msg/JointState', stamp, joint_state_cdr(stamp, 0.1 * i))
        writer.write(REWARD, 'geometry_msgs/msg/Vector3Stamped', stamp,
                     reward_cdr(stamp, -1.0 * i, START if i == 0 else RUNNING, 1))
    writer.write(EVENTS, 'std_msgs/msg/String', 1_100 * MS,
                 string_cdr(json.dumps({'event': 'end', 'episode': 1})))
    return writer


def test_round_trip_rosbags_reads_values_and_qos(tmp_path: Path) -> None:
    bag = tmp_path / 'run' / '00000'
    info = write_sample_bag(bag).close()
    assert info.message_counts[JS] == 5 and info.message_counts[EVENTS] == 1
    assert info.message_counts[CLOCK] == 0  # every registered topic has a connection
    with RosbagsReader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == {t.name for t in ifc.TOPICS}
        assert conns[JS].msgcount == 5
        qos = conns[EVENTS].ext.offered_qos_profiles[0]
        assert qos.durability.name == 'TRANSIENT_LOCAL' and qos.depth == 100
        assert conns[CLOCK].ext.offered_qos_profiles[0].reliability.name == 'BEST_EFFORT'
        got = defaultdict(list)
        for conn, stamp, raw in reader.messages():
            got[conn.topic].append((stamp, TS.deserialize_cdr(raw, conn.msgtype)))
    positions = [m.position[0] for _, m in got[JS]]
    assert positions == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert [s for s, _ in got[REWARD]] == [1_000 * MS + i * 10 * MS for i in range(5)]
    assert got[REWARD][0][1].vector.y == START
    assert json.loads(got[EVENTS][0][1].data) == {'event': 'end', 'episode': 1}


def test_round_trip_mcap_ros2_decodes_with_the_stored_definitions(tmp_path: Path) -> None:
    bag = tmp_path / '00003'
    write_sample_bag(bag).close()
    with (bag / '00003_0.mcap').open('rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        decoded = [(ch.topic, sc.encoding, msg.log_time, dec)
                   for sc, ch, msg, dec in reader.iter_decoded_messages()]
        summary = reader.get_summary()
    assert header.profile == 'ros2'
    assert {enc for _, enc, _, _ in decoded} == {'ros2msg'}
    js = [d for topic, _, _, d in decoded if topic == JS]
    assert [round(d.position[0], 9) for d in js] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert js[2].header.stamp.nanosec == 20 * MS and js[0].name == ['joint_1_s']
    rewards = [d.vector for topic, _, _, d in decoded if topic == REWARD]
    assert [(v.x, v.y, v.z) for v in rewards][:2] == [(0.0, 3.0, 1.0), (-1.0, 0.0, 1.0)]
    # Always indexed (no fastwrite), CRC-checked chunks, rosbag2 channel metadata.
    assert summary is not None and summary.chunk_indexes
    assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
    channel = next(c for c in summary.channels.values() if c.topic == JS)
    qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
    # The contract's publishers: reliable, KEEP_ALL.
    assert qos[0]['reliability'] == 'reliable' and qos[0]['history'] == 'keep_all'
    assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
    assert any(m.name == 'rosbag2' for m in make_reader(
        (bag / '00003_0.mcap').open('rb')).iter_metadata())


def test_metadata_yaml_is_version_9_with_counts(tmp_path: Path) -> None:
    bag = tmp_path / '00000'
    write_sample_bag(bag).close()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == 11
    assert meta['relative_file_paths'] == ['00000_0.mcap']
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    assert counts[JS] == 5 and counts[REWARD] == 5 and counts[EVENTS] == 1
    topic = next(t['topic_metadata'] for t in meta['topics_with_message_count']
                 if t['topic_metadata']['name'] == JS)
    assert isinstance(topic['offered_qos_profiles'], list)  # v9: a YAML list, not a string
    assert topic['offered_qos_profiles'][0]['depth'] == 100
    assert meta['starting_time']['nanoseconds_since_epoch'] == 1_000 * MS
    assert meta['duration']['nanoseconds'] == 100 * MS
    assert not list(bag.glob('.*.tmp'))


def test_bytes_are_written_as_received(tmp_path: Path) -> None:
    # Trailing padding bytes (as DDS may deliver) survive: no decode/encode round trip.
    raw = joint_state_cdr(5, 1.0) + b'\x00\x00\x00'
    with EpisodeBagWriter(tmp_path / 'b', contract_topics()) as writer:
        writer.write(JS, 'sensor_msgs/msg/JointState', 5, raw)
    got: list[bytes] = []
    rec.salvage(tmp_path / 'b', on_message=lambda t, ty, s, d: got.append(d))
    assert got == [raw]


def test_existing_bag_is_never_overwritten(tmp_path: Path) -> None:
    bag = tmp_path / '00000'
    write_sample_bag(bag).close()
    before = (bag / '00000_0.mcap').read_bytes()
    with pytest.raises(BagExistsError, match='exists already; bags are never overwritten'):
        EpisodeBagWriter(bag)
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagExistsError, match='empty exists already'):
        EpisodeBagWriter(tmp_path / 'empty')
    assert (bag / '00000_0.mcap').read_bytes() == before
    assert issubclass(BagExistsError, IdrrlError)


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    writer = EpisodeBagWriter(tmp_path / 'b', contract_topics())
    with pytest.raises(RecordingError, match="registered with type 'sensor_msgs/msg/JointSt"):
        writer.write(JS, 'std_msgs/msg/String', 0, string_cdr('x'))
    with pytest.raises(RecordingError, match='stamp_ns must be an int'):
        writer.write(JS, 'sensor_msgs/msg/JointState', -1, joint_state_cdr(0, 0.0))
    with pytest.raises(RecordingError, match="'nope/msg/Nothing' is unknown to the rosbags"):
        writer.write('/x', 'nope/msg/Nothing', 0, b'\x00\x01\x00\x00')
    writer.close()
    with pytest.raises(RecordingError, match='is closed'):
        writer.write(JS, 'sensor_msgs/msg/JointState', 0, joint_state_cdr(0, 0.0))
    with pytest.raises(RecordingError, match='max_messages must be an int >= 1'):
        FlushPolicy(max_messages=0)


def test_unregistered_topic_gets_the_contract_qos(tmp_path: Path) -> None:
    with EpisodeBagWriter(tmp_path / 'b') as writer:
        writer.write(EVENTS, 'std_msgs/msg/String', 1, string_cdr('{}'))
        writer.write('/other', 'std_msgs/msg/String', 2, string_cdr('x'))
    with RosbagsReader(tmp_path / 'b') as reader:
        conns = {c.topic: c for c in reader.connections}
    assert conns[EVENTS].ext.offered_qos_profiles[0].durability.name == 'TRANSIENT_LOCAL'
    assert conns['/other'].ext.offered_qos_profiles == []


# -- crash bound and salvage -----------------------------------------------------------------

_CHILD = textwrap.dedent('''
    import sys, time
    import idrrl_bags as rec
    from idrrl_interfaces import cdr
    path, count, max_messages, span_ns, step_ns = sys.argv[1], *map(int, sys.argv[2:6])
    ts = cdr.default_typestore()
    writer = rec.EpisodeBagWriter(path, flush=rec.FlushPolicy(
        max_messages=max_messages, max_bytes=1 << 20, max_span_ns=span_ns, fsync=False))
    for i in range(count):
        raw = bytes(ts.serialize_cdr(ts.types['std_msgs/msg/String'](str(i)),
                                     'std_msgs/msg/String'))
        writer.write('/counter', 'std_msgs/msg/String', 10**9 + i * step_ns, raw)
    print(writer.message_count, writer.flushed_message_count, flush=True)
    time.sleep(120)
''')


@pytest.mark.parametrize(('max_messages', 'span_ns', 'step_ns'), [
    (50, 10**12, MS),            # the message bound triggers: lose < 50 messages
    (10**6, 100 * MS, 7 * MS),   # the time bound triggers: lose < 100 ms of bag time
])
def test_sigkill_mid_episode_loses_at_most_the_unflushed_tail(
        tmp_path: Path, max_messages: int, span_ns: int, step_ns: int) -> None:
    bag = tmp_path / '00000'
    count = 173
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen(
        [sys.executable, '-c', _CHILD, str(bag), str(count), str(max_messages), str(span_ns),
         str(step_ns)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 25.0)
        assert ready, 'the writer process did not report'
        written, flushed = map(int, proc.stdout.readline().split())
        os.kill(proc.pid, signal.SIGKILL)  # mid-episode: no close(), no metadata
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert written == count and 0 < flushed < count
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(Exception, match='magic|footer|metadata'):
        RosbagsReader(bag).open()

    got: list[tuple[int, str]] = []
    report = rec.salvage(bag, on_message=lambda t, ty, stamp, data: got.append(
        (stamp, TS.deserialize_cdr(data, ty).data)))
    assert not report.complete and report.stopped_by is not None
    assert report.message_count == flushed == len(got)
    assert [text for _, text in got] == [str(i) for i in range(flushed)]
    lost = count - flushed
    assert lost < max_messages
    # The lost tail spans less than the time bound.
    first_lost_ns = 10**9 + flushed * step_ns
    last_ns = 10**9 + (count - 1) * step_ns
    assert last_ns - first_lost_ns < span_ns


def test_salvage_of_every_truncation_point_never_fails(tmp_path: Path) -> None:
    writer = EpisodeBagWriter(tmp_path / 'b', contract_topics(),
                              flush=FlushPolicy(max_messages=3, fsync=False))
    for i in range(20):
        writer.write(JS, 'sensor_msgs/msg/JointState', i, joint_state_cdr(i, float(i)))
    writer.close()
    data = (tmp_path / 'b' / 'b_0.mcap').read_bytes()
    full = rec.salvage(tmp_path / 'b')
    assert full.complete and full.message_count == 20 and full.stopped_by is None
    previous = 0
    cut_file = tmp_path / 'cut.mcap'
    for cut in range(0, len(data), 89):
        cut_file.write_bytes(data[:cut])
        report = rec.salvage(cut_file)
        assert not report.complete
        assert previous <= report.message_count <= 20
        assert report.message_count % 3 == 0 or report.message_count == 20
        previous = report.message_count
    cut_file.write_bytes(data[:-1])
    assert rec.salvage(cut_file).message_count == 20


# -- CDR reads ---------------------------------------------------------------------------------

def test_inspector_reads_stamp_status_and_events() -> None:
    inspector = rec.MessageInspector()
    a = inspector.arrival(REWARD, 'geometry_msgs/msg/Vector3Stamped',
                          reward_cdr(12 * 10**9 + 5, -0.5, START, 4), log_time_ns=1, arrival_ns=2)
    assert (a.stamp_ns, a.status, a.sim_episode, a.reward) == (12 * 10**9 + 5, START, 4, -0.5)
    ev_text = json.dumps({'event': 'end', 'episode': 4, 'stamp_ns': 99, 'steps': 3,
                          'return': -1.5, 'reason': 'fell'})
    e = inspector.arrival(EVENTS, 'std_msgs/msg/String', string_cdr(ev_text), log_time_ns=0,
                          arrival_ns=0)
    assert e.stamp_ns is None
    assert e.event == EpisodeEvent('end', 4, 99, 3, -1.5, 'fell')
    clock = b'\x00\x01\x00\x00' + (3).to_bytes(4, 'little') + (40 * MS).to_bytes(4, 'little')
    c = inspector.arrival(CLOCK, 'rosgraph_msgs/msg/Clock', clock, log_time_ns=0, arrival_ns=0,
                          source_ns=123)
    # /clock has no header but carries sim time: it is placed by that time, as a state.
    assert (c.stamp_ns, c.stamp_from_clock, c.source_ns) == (3 * 10**9 + 40 * MS, True, 123)
    cmd = inspector.arrival(COMMANDS, 'std_msgs/msg/Float64MultiArray', b'\x00\x01\x00\x00',
                            log_time_ns=0, arrival_ns=0, source_ns=0)
    assert cmd.stamp_ns is None and cmd.source_ns is None  # rmw's 0: no source timestamp
    assert inspector.rejects['bad_source_timestamp'] == 1
    assert inspector.arrival(JS, 'sensor_msgs/msg/JointState', joint_state_cdr(7, 0.0),
                             log_time_ns=0, arrival_ns=0).stamp_ns == 7


@pytest.mark.parametrize(('raw', 'reason'), [
    (reward_cdr(1, float('nan'), RUNNING, 1), 'non_finite_reward'),
    (reward_cdr(1, 0.0, 7, 1), 'bad_reward_status'),
    (reward_cdr(1, 0.0, RUNNING, 1)[:30], 'undecodable_reward'),
])
def test_inspector_counts_bad_rewards_and_still_records(raw: bytes, reason: str) -> None:
    inspector = rec.MessageInspector()
    a = inspector.arrival(REWARD, 'geometry_msgs/msg/Vector3Stamped', raw, log_time_ns=0,
                          arrival_ns=0)
    assert a.status is None and a.raw == raw
    assert inspector.rejects[reason] == 1


@pytest.mark.parametrize(('text', 'match'), [
    ('not json', 'is not JSON'),
    ('[1]', 'must be a JSON object'),
    ('{"event": "pause"}', "'start' or 'end'"),
    ('{"event": "end", "stamp_ns": -4}', "'stamp_ns' must be an int >= 0"),
    ('{"event": "end", "return": "lots"}', "'return' must be a finite number"),
])
def test_parse_episode_event_rejects(text: str, match: str) -> None:
    with pytest.raises(RecordingError, match=match):
        rec.parse_episode_event(text)


def test_header_stamp_of_big_endian_cdr() -> None:
    raw = b'\x00\x00\x00\x00' + (3).to_bytes(4, 'big') + (9).to_bytes(4, 'big')
    assert cdr.header_stamp_ns(raw) == 3 * 10**9 + 9
    with pytest.raises(RecordingError, match='unsupported CDR encapsulation'):
        cdr.header_stamp_ns(b'\x01\x00' + bytes(10))


# -- run index ---------------------------------------------------------------------------------

def _record(number: int, **kw: Any) -> EpisodeRecord:
    base = dict(number=number, path=rec.episode_dir_name(number), sim_episode=number + 1,
                partial=False, start_ns=10 * number, end_ns=10 * number + 9, steps=9,
                return_=-2.5, end_reason='fell', late_messages=0,
                message_counts={JS: 10, REWARD: 10}, bag_start_ns=1, bag_end_ns=2)
    base.update(kw)
    return EpisodeRecord(**base)


def test_run_index_round_trip_and_format(tmp_path: Path) -> None:
    index = rec.open_run(tmp_path, 'run-1')
    assert index.path == tmp_path / 'run-1' / 'index.json' and index.path.exists()
    index.add(_record(0))
    index.add(_record(1, return_=None, steps=None, partial=True))
    doc = json.loads(index.path.read_text())
    assert doc['format'] == 'idrrl-run-index' and doc['version'] == 1
    assert doc['run_id'] == 'run-1'
    first = doc['episodes'][0]
    assert first == {
        'number': 0, 'path': '00000', 'sim_episode': 1, 'partial': False, 'start_ns': 0,
        'end_ns': 9, 'steps': 9, 'return': -2.5, 'end_reason': 'fell', 'late_messages': 0,
        'message_count': 20, 'message_counts': {JS: 10, REWARD: 10}, 'bag_start_ns': 1,
        'bag_end_ns': 2}
    loaded = rec.read_run_index(tmp_path / 'run-1')
    assert loaded.episodes == index.episodes
    assert rec.open_run(tmp_path, 'run-1').episodes == index.episodes  # continued, not reset
    with pytest.raises(RunIndexError, match='episode 1 is already in the run index'):
        index.add(_record(1))


def test_run_index_write_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    index = rec.open_run(tmp_path, 'r')
    index.add(_record(0))
    before = index.path.read_bytes()

    def broken_replace(src: Any, dst: Any) -> None:
        raise OSError('disk on fire')

    monkeypatch.setattr(os, 'replace', broken_replace)
    with pytest.raises(OSError, match='disk on fire'):
        index.add(_record(1))
    monkeypatch.undo()
    assert index.path.read_bytes() == before  # the old index, complete
    assert [e.number for e in index.episodes] == [0]  # and the same in memory
    assert [p.name for p in index.run_dir.iterdir()] == ['index.json']  # no temp file left
    index.add(_record(1))  # a retry works
    assert [e.number for e in rec.read_run_index(index.run_dir).episodes] == [0, 1]


@pytest.mark.parametrize(('content', 'match'), [
    ('{"format": "idrrl-run-index", "version": 2, "run_id": "r", "episodes": []}',
     'has version 2; this reader knows version 1'),
    ('{"format": "other", "version": 1}', "is not a run index: format 'other'"),
    ('{"format": "idrrl-run-index", "version": 1, "run_id": "r", "episodes": [{}]}',
     "lacks the field 'message_counts'"),
    ('{"format": "idrrl-run-index", "ver', 'unreadable or not JSON'),
])
def test_run_index_refuses_bad_files(tmp_path: Path, content: str, match: str) -> None:
    (tmp_path / 'index.json').write_text(content)
    with pytest.raises(RunIndexError, match=match):
        rec.read_run_index(tmp_path)


def test_run_index_missing_and_bad_run_id(tmp_path: Path) -> None:
    with pytest.raises(RunIndexError, match='no run index at'):
        rec.read_run_index(tmp_path)
    with pytest.raises(RecordingError, match='run_id must be'):
        rec.open_run(tmp_path, '../escape')


def test_next_number_skips_unindexed_bags(tmp_path: Path) -> None:
    index = rec.open_run(tmp_path, 'r')
    index.add(_record(0))
    (index.run_dir / '00004').mkdir()  # a crashed recorder's bag
    assert index.next_number() == 5
    assert index.unindexed() == [index.run_dir / '00004']


# -- the splitter ------------------------------------------------------------------------------

def st(topic: str, stamp_ms: int, at_ms: int, status: int | None = None,
       sim: int | None = None, reward: float | None = None) -> Arrival:
    """A state arrival; ``status``/``sim``/``reward`` default for /reward to a running step."""
    if topic == REWARD and status is None:
        status = RUNNING
    if topic == REWARD and reward is None:
        reward = -1.0
    return Arrival(topic, stamp_ms * MS, b'', status, '', 0, at_ms * MS, sim, reward)


def ev(kind: str, episode: int, stamp_ms: int, at_ms: int, **kw: Any) -> Arrival:
    event = EpisodeEvent(kind, episode, stamp_ms * MS, kw.get('steps'), kw.get('ret'),
                         kw.get('reason'))
    return Arrival(EVENTS, None, b'', None, '', 0, at_ms * MS, event=event)


def hl(topic: str, at_ms: int) -> Arrival:
    return Arrival(topic, None, b'', None, '', 0, at_ms * MS)


class Run:
    """Feeds a splitter and collects what it decides."""

    def __init__(self, grace_ms: int = 100, first_number: int = 0) -> None:
        self.splitter = EpisodeSplitter(grace_ns=grace_ms * MS, first_number=first_number)
        self.opened: list[OpenEpisode] = []
        self.written: dict[int, list[Arrival]] = defaultdict(list)
        self.closed: dict[int, rec.EpisodeSummary] = {}
        self.order: list[str] = []

    def apply(self, actions: list[rec.Action]) -> None:
        for act in actions:
            if isinstance(act, OpenEpisode):
                assert act.number not in {o.number for o in self.opened}
                self.opened.append(act)
                self.order.append(f'open {act.number}')
            elif isinstance(act, WriteMessage):
                assert act.number in {o.number for o in self.opened}
                assert act.number not in self.closed
                self.written[act.number].append(act.arrival)
            elif isinstance(act, CloseEpisode):
                self.closed[act.number] = act.summary
                self.order.append(f'close {act.number}')

    def feed(self, *arrivals: Arrival) -> Run:
        for a in arrivals:
            self.apply(self.splitter.push(a))
        return self

    def poll(self, at_ms: int) -> Run:
        self.apply(self.splitter.poll(at_ms * MS))
        return self

    def finish(self) -> Run:
        self.apply(self.splitter.finish())
        return self

    def stamps(self, number: int, topic: str) -> list[int]:
        return [a.stamp_ns // MS for a in self.written[number] if a.topic == topic]

    def topics(self, number: int) -> list[str]:
        return [a.topic for a in self.written[number]]


def step(stamp_ms: int, at_ms: int, status: int = RUNNING, sim: int = 1) -> list[Arrival]:
    return [st(REWARD, stamp_ms, at_ms, status, sim), st(JS, stamp_ms, at_ms),
            st(ODOM, stamp_ms, at_ms)]


def test_two_episodes_in_order() -> None:
    run = Run()
    run.feed(ev('start', 1, 0, 0), *step(0, 0, START, 1), hl(CLOCK, 1), hl(COMMANDS, 1),
             *step(10, 2), hl(CLOCK, 3),
             *step(20, 4, FELL), ev('end', 1, 20, 5, steps=2, ret=-2.0, reason='fell'))
    assert run.closed[0].end_reason == 'fell' and run.order == ['open 0', 'close 0']
    run.feed(hl(CLOCK, 6),  # between episodes: goes to the next one
             ev('start', 2, 30, 7), *step(30, 7, START, 2), *step(40, 8, sim=2))
    run.finish()
    assert run.order == ['open 0', 'close 0', 'open 1', 'close 1']
    assert run.stamps(0, JS) == [0, 10, 20] and run.stamps(1, JS) == [30, 40]
    assert run.topics(0).count(EVENTS) == 2 and run.topics(0).count(CLOCK) == 2
    assert run.topics(1).count(CLOCK) == 1 and run.topics(1).count(EVENTS) == 1
    s0, s1 = run.closed[0], run.closed[1]
    assert (s0.start_ns, s0.end_ns, s0.steps, s0.return_, s0.sim_episode) == (
        0, 20 * MS, 2, -2.0, 1)
    assert (s1.start_ns, s1.end_ns, s1.steps, s1.return_, s1.end_reason) == (
        30 * MS, 40 * MS, 1, -1.0, rec.END_REASON_RECORDING_STOPPED)
    assert run.splitter.waiting == 0


def test_state_of_the_new_episode_arriving_before_its_start_waits_for_reward() -> None:
    run = Run(grace_ms=1000)
    run.feed(*step(0, 0, START, 1), st(REWARD, 10, 1, sim=1), st(JS, 10, 1))
    # /joint_states of stamp 20 (the START of episode 2) arrives before /reward of stamp 20,
    # and the last odom of episode 1 arrives after it.
    run.feed(st(JS, 20, 2), st(REWARD, 20, 3, START, 2), st(ODOM, 10, 4))
    assert run.stamps(1, JS) == [20] and run.stamps(0, ODOM) == [0, 10]
    assert run.stamps(0, JS) == [0, 10]
    run.feed(st(ODOM, 20, 5)).finish()
    assert all(s.late_messages == 0 for s in run.closed.values())


def test_end_waits_for_the_last_states_of_the_episode() -> None:
    run = Run(grace_ms=1000)
    run.feed(*step(0, 0, START, 1), st(REWARD, 10, 1, FELL, 1),
             ev('end', 1, 10, 2, reason='fell'))
    assert 0 not in run.closed  # /joint_states and /ball/odom of stamp 10 not seen yet
    run.feed(st(JS, 10, 3))
    assert 0 not in run.closed
    run.feed(st(ODOM, 10, 4))
    assert run.closed[0].end_reason == 'fell'
    assert run.stamps(0, ODOM) == [0, 10]


def test_end_closes_after_the_grace_period_if_a_topic_stays_silent() -> None:
    run = Run(grace_ms=100)
    run.feed(*step(0, 0, START, 1), st(REWARD, 10, 1, FELL, 1), st(JS, 10, 1),
             ev('end', 1, 10, 2, reason='fell'))
    run.poll(50)
    assert 0 not in run.closed
    run.poll(102)
    assert run.closed[0].end_reason == 'fell'
    run.feed(st(ODOM, 10, 200))  # too late: kept, counted, never dropped
    run.finish()
    assert len(run.closed) == 2 and run.closed[1].partial
    assert run.stamps(1, ODOM) == [10]


def test_late_state_goes_to_the_next_open_episode_and_is_counted() -> None:
    run = Run(grace_ms=100)
    run.feed(*step(0, 0, START, 1), ev('end', 1, 0, 1))  # ODOM... all seen at stamp 0
    assert 0 in run.closed
    run.feed(*step(10, 2, START, 2), st(JS, 0, 3))  # a duplicate/late state of episode 1
    run.finish()
    assert run.closed[1].late_messages == 1 and run.stamps(1, JS) == [10, 0]


def test_start_event_before_its_start_reward_lands_in_its_episode() -> None:
    run = Run()
    run.feed(ev('start', 1, 0, 0))
    assert run.opened == [] and run.splitter.waiting == 1
    run.feed(*step(0, 1, START, 1)).finish()
    assert len(run.opened) == 1 and run.topics(0).count(EVENTS) == 1
    assert run.splitter.waiting == 0


def test_superseded_episode_without_end_event_closes_after_grace() -> None:
    run = Run(grace_ms=100)
    run.feed(*step(0, 0, START, 1), *step(10, 1, START, 2))
    assert 0 not in run.closed
    run.poll(101)
    assert run.closed[0].end_reason == rec.END_REASON_NO_END_EVENT
    assert run.closed[0].steps == 0 and 1 not in run.closed


def test_no_reward_topic_at_all_is_one_partial_episode() -> None:
    run = Run(grace_ms=100)
    run.feed(hl(CLOCK, 0), hl('/anything', 10))
    assert run.opened == []
    run.poll(100)
    assert run.opened == [OpenEpisode(0, None, None, True)]
    run.feed(hl(CLOCK, 200)).finish()
    assert run.topics(0) == [CLOCK, '/anything', CLOCK]
    assert run.closed[0].partial and run.closed[0].end_reason == 'recording_stopped'


def test_joining_mid_episode_makes_a_partial_episode_first() -> None:
    run = Run(grace_ms=100, first_number=7)
    run.feed(*step(500, 0, RUNNING, 4), *step(510, 1, RUNNING, 4), hl(CLOCK, 1),
             *step(520, 2, START, 5))
    assert [o.number for o in run.opened] == [7, 8]
    assert run.opened[0].partial and not run.opened[1].partial
    assert run.stamps(7, JS) == [500, 510] and run.stamps(8, JS) == [520]
    run.feed(ev('end', 4, 510, 3, steps=99, reason='fell'))  # its end event still arrives
    assert run.closed[7].end_reason == 'fell' and run.closed[7].sim_episode == 4
    assert run.closed[7].start_ns == 500 * MS and run.closed[7].steps == 99
    run.finish()


def test_transient_local_history_of_old_events_does_not_close_anything() -> None:
    run = Run(grace_ms=100)
    history = [ev('start', 1, 0, 0), ev('end', 1, 50, 0), ev('start', 2, 60, 0)]
    run.feed(*history, *step(100, 1, RUNNING, 2))
    run.poll(150)
    assert len(run.opened) == 1 and run.opened[0].partial
    assert run.topics(0).count(EVENTS) == 3 and 0 not in run.closed
    run.finish()


def test_republished_state_with_the_same_stamp_counts_one_step() -> None:
    run = Run()
    run.feed(*step(0, 0, START, 1), *step(10, 1), *step(10, 2), *step(20, 3)).finish()
    assert run.closed[0].steps == 2 and run.stamps(0, JS) == [0, 10, 10, 20]


@pytest.mark.parametrize('seed', range(40))
def test_any_interleaving_across_topics_assigns_by_stamp(seed: int) -> None:
    """Per-topic order kept, topics interleaved at random: states go to their episode."""
    rng = random.Random(seed)
    streams: dict[str, list[tuple[str, Any]]] = defaultdict(list)
    truth: dict[tuple[str, int], int] = {}
    stamp = 0
    for episode in range(3):
        sim = episode + 1
        streams[EVENTS].append(('start', (sim, stamp)))
        for k in range(4):
            status = START if k == 0 else (FELL if k == 3 else RUNNING)
            for topic in (REWARD, JS, ODOM):
                streams[topic].append((topic, (stamp, status, sim)))
                truth[(topic, stamp)] = episode
            streams[CLOCK].append((CLOCK, stamp))
            last = stamp
            stamp += 10
        streams[EVENTS].append(('end', (sim, last)))
    queues = {k: list(v) for k, v in streams.items()}
    run = Run(grace_ms=10**6)
    at = 0
    while any(queues.values()):
        topic = rng.choice([k for k, v in queues.items() if v])
        kind, payload = queues[topic].pop(0)
        at += 1
        if topic == EVENTS:
            sim, when = payload
            run.feed(ev(kind, sim, when, at, reason='fell'))
        elif topic == CLOCK:
            run.feed(hl(CLOCK, at))
        else:
            when, status, sim = payload
            run.feed(st(topic, when, at, status, sim))
    run.finish()
    assert [o.partial for o in run.opened[:3]] == [False, False, False]
    # /clock ticks arriving after the last episode closed form a trailing partial episode.
    assert len(run.opened) <= 4
    if len(run.opened) == 4:
        assert run.opened[3].partial and set(run.topics(3)) == {CLOCK}
    for number, arrivals in run.written.items():
        for a in arrivals:
            if a.stamp_ns is not None:
                assert truth[(a.topic, a.stamp_ns // MS)] == number
            if a.event is not None:
                assert a.event.episode == number + 1
    assert sum(len(v) for v in run.written.values()) == sum(len(v) for v in streams.values())
    assert [run.closed[n].end_reason for n in range(3)] == ['fell'] * 3
    assert all(s.late_messages == 0 for s in run.closed.values())


def test_stamped_topic_without_reward_is_recorded_a_grace_period_late() -> None:
    run = Run(grace_ms=100)
    run.feed(st(JS, 0, 0), st(JS, 10, 50))
    assert run.splitter.waiting == 2 and run.opened == []
    run.poll(100)  # the first waited its grace: no episode open, so it waits for a START...
    run.poll(200)  # ...and after another grace opens a partial episode
    assert run.opened == [OpenEpisode(0, None, None, True)]
    run.finish()
    assert run.stamps(0, JS) == [0, 10]
    assert run.closed[0].steps is None and run.closed[0].return_ is None


# -- the splitter: messages without a stamp, ordered by source timestamps (rule 3) -----------

def sst(topic: str, stamp_ms: int, at_ms: int, src: int, status: int | None = None,
        sim: int | None = None) -> Arrival:
    """A state arrival with the publisher's source timestamp ``src`` (ms, any origin)."""
    return st(topic, stamp_ms, at_ms, status, sim)._replace(source_ns=src * MS)


def sstep(stamp_ms: int, at_ms: int, src: int, status: int = RUNNING,
          sim: int = 1) -> list[Arrival]:
    """The three state messages of one step, published at ``src`` .. ``src + 2``."""
    return [sst(JS, stamp_ms, at_ms, src, status, sim), sst(ODOM, stamp_ms, at_ms, src + 1),
            sst(REWARD, stamp_ms, at_ms, src + 2, status, sim)]


def cmd(at_ms: int, src: int | None, tag: int) -> Arrival:
    """A command (no stamp); ``tag`` (in ``raw``) identifies it in the bags."""
    return Arrival(COMMANDS, None, bytes([tag]), None, '', 0, at_ms * MS,
                   source_ns=None if src is None else src * MS)


def commands_of(run: Run, number: int) -> list[int]:
    return [a.raw[0] for a in run.written[number] if a.topic == COMMANDS]


def boundary_stream(c1_at: int, c2_at: int, sources: bool) -> list[Arrival]:
    """Episode 1: START (stamp 0), a step, the terminal step; episode 2: START (stamp 30).

    Publication (source) order, as the lockstep graph produces it: state 0, command 0 (for
    it), state 10, command 1, terminal state 20, end and start events, START 30, command 2.
    Commands 1 and 2 arrive at ``c1_at`` / ``c2_at`` (ms) instead of in publication order.
    """
    def c(at: int, src: int, tag: int) -> Arrival:
        return cmd(at, src if sources else None, tag)

    def strip(items: list[Arrival]) -> list[Arrival]:
        return items if sources else [a._replace(source_ns=None) for a in items]

    timeline: list[tuple[int, Arrival]] = [
        (0, ev('start', 1, 0, 0)), *[(1, a) for a in strip(sstep(0, 1, 1, START, 1))],
        (2, c(2, 10, 0)), *[(3, a) for a in strip(sstep(10, 3, 20))],
        (c1_at, c(c1_at, 30, 1)), *[(5, a) for a in strip(sstep(20, 5, 40, FELL, 1))],
        (6, ev('end', 1, 20, 6, steps=2, ret=-1001.0, reason='fell')),
        (6, ev('start', 2, 30, 6)), *[(7, a) for a in strip(sstep(30, 7, 60, START, 2))],
        (c2_at, c(c2_at, 70, 2)), *[(10, a) for a in strip(sstep(40, 10, 80, RUNNING, 2))],
    ]
    return [a for _, a in sorted(timeline, key=lambda item: item[0])]


def test_command_arriving_after_the_next_start_stays_in_its_episode() -> None:
    """Command 1 (for the last running state of episode 1) arrives after episode 2's START."""
    run = Run(grace_ms=10**6).feed(*boundary_stream(c1_at=8, c2_at=9, sources=True))
    assert 0 in run.closed  # closed once command 2 (published after START 2) arrived
    run.finish()
    assert commands_of(run, 0) == [0, 1] and commands_of(run, 1) == [2]
    assert all(s.late_messages == 0 for s in run.closed.values())


def test_command_for_a_start_state_arriving_before_the_start_goes_to_the_new_episode() -> None:
    """Command 2 (for episode 2's START state) overtakes that START on its way."""
    run = Run(grace_ms=10**6).feed(*boundary_stream(c1_at=4, c2_at=5, sources=True))
    run.finish()
    assert commands_of(run, 0) == [0, 1] and commands_of(run, 1) == [2]


def test_without_source_timestamps_commands_fall_back_to_arrival_order() -> None:
    """The documented fallback (and the race the source timestamps remove): +-1 command."""
    late = Run(grace_ms=10**6).feed(*boundary_stream(8, 9, sources=False)).finish()
    assert commands_of(late, 0) == [0] and commands_of(late, 1) == [1, 2]
    early = Run(grace_ms=10**6).feed(*boundary_stream(4, 5, sources=False)).finish()
    assert commands_of(early, 0) == [0, 1, 2] and commands_of(early, 1) == []


def test_end_waits_for_the_commands_published_before_the_next_start() -> None:
    run = Run(grace_ms=100)
    # Everything of episode 1 and the START of episode 2 has arrived, command 1 has not.
    items = [a for a in boundary_stream(c1_at=8, c2_at=9, sources=True)
             if not (a.topic == COMMANDS and a.raw[0] in (1, 2))]
    run.feed(*items)
    assert 0 not in run.closed
    run.feed(cmd(8, 30, 1))
    assert 0 not in run.closed  # a command published before START 2 might still come
    run.feed(cmd(9, 70, 2))
    assert run.closed[0].end_reason == 'fell' and commands_of(run, 0) == [0, 1]


def test_a_command_waits_at_most_the_grace_period_for_a_newer_reward() -> None:
    run = Run(grace_ms=100)
    run.feed(*sstep(0, 0, 1, START, 1), cmd(1, 10, 0))
    assert run.splitter.waiting == 1 and commands_of(run, 0) == []
    run.poll(101)
    assert run.splitter.waiting == 0 and commands_of(run, 0) == [0]


@pytest.mark.parametrize('seed', range(30))
def test_any_interleaving_of_sim_and_learner_puts_each_command_in_its_episode(
        seed: int) -> None:
    """A lockstep run: per-publisher order kept, publishers interleaved at random; every
    command lands in the episode of the state it answers, /clock by its time."""
    rng = random.Random(seed)
    sim: list[tuple[str, Arrival]] = []        # one connection: the simulator's writers
    learner: list[Arrival] = []
    truth: dict[int, int] = {}                 # command tag -> episode number
    src = stamp = tag = 0
    for episode in range(3):
        sim.append(('e', ev('start', episode + 1, stamp, 0)))
        for k in range(4):
            status = START if k == 0 else (FELL if k == 3 else RUNNING)
            src += 1
            sim.append(('c', Arrival(CLOCK, stamp * MS, b'', None, '', 0, 0, source_ns=src * MS,
                                     stamp_from_clock=True)))
            for topic in (JS, ODOM, REWARD):
                src += 1
                sim.append(('s', sst(topic, stamp, 0, src, status, episode + 1)))
            if status != FELL:  # the learner answers every non-terminal state
                src += 1
                learner.append(cmd(0, src, tag))
                truth[tag] = episode
                tag += 1
            last = stamp
            stamp += 10
        sim.append(('e', ev('end', episode + 1, last, 0, reason='fell')))
        stamp += 10
    # The recorder takes the two publishers' messages in a random interleaving (each
    # publisher's topics may overtake each other too, but per topic the order is kept).
    queues: dict[str, list[Arrival]] = defaultdict(list)
    for _, a in sim:
        queues[a.topic].append(a)
    queues[COMMANDS] = learner
    run = Run(grace_ms=10**6)
    at = 0
    while any(queues.values()):
        topic = rng.choice([k for k, v in queues.items() if v])
        at += 1
        run.feed(queues[topic].pop(0)._replace(arrival_ns=at * MS))
    run.finish()
    assert [o.partial for o in run.opened] == [False, False, False]
    for number in range(3):
        assert [truth[t] for t in commands_of(run, number)] == [number] * 3
        clocks = [a.stamp_ns // MS for a in run.written[number] if a.topic == CLOCK]
        assert sorted(clocks) == [number * 50 + 10 * k for k in range(4)]
    assert all(s.late_messages == 0 for s in run.closed.values())
    assert [run.closed[n].end_reason for n in range(3)] == ['fell'] * 3


def test_clock_is_placed_by_its_time_and_ends_wait_for_it() -> None:
    run = Run(grace_ms=100)

    def clock(stamp_ms: int, at_ms: int) -> Arrival:
        return Arrival(CLOCK, stamp_ms * MS, b'', None, '', 0, at_ms * MS, stamp_from_clock=True)

    run.feed(clock(0, 0), *step(0, 1, START, 1), *step(10, 3, FELL, 1),
             ev('end', 1, 10, 4, reason='fell'))
    assert 0 not in run.closed  # the /clock of stamp 10 has not come
    run.feed(clock(10, 5))
    assert 0 in run.closed
    run.feed(clock(20, 6), ev('start', 2, 20, 7), *step(20, 8, START, 2), *step(30, 9, FELL, 2),
             ev('end', 2, 30, 10, reason='fell'))
    run.poll(111)  # the /clock of stamp 30 was lost (best effort): the grace period closes
    assert 1 in run.closed
    assert [a.stamp_ns // MS for a in run.written[0] if a.topic == CLOCK] == [0, 10]
    assert [a.stamp_ns // MS for a in run.written[1] if a.topic == CLOCK] == [20]


class SourceClock:
    """The recorder node's splitter clock (RecorderNode._clock_now, without the wall-time
    parts): the smallest newest source timestamp of the dense topics seen."""

    DENSE = (JS, ODOM, REWARD, COMMANDS)

    def __init__(self) -> None:
        self.newest: dict[str, int] = {}
        self.now = 0

    def stamp(self, a: Arrival) -> tuple[Arrival, int]:
        """``a`` with the node's ``arrival_ns`` (when its waits start), and the clock."""
        if a.source_ns is not None and a.topic in self.DENSE:
            self.newest[a.topic] = max(self.newest.get(a.topic, 0), a.source_ns)
        if self.newest:
            self.now = max(self.now, min(self.newest.values()))
        return a._replace(arrival_ns=max(self.now, a.source_ns or 0)), self.now


@pytest.mark.parametrize('seed', range(20))
def test_a_topic_lagging_far_beyond_the_grace_period_is_still_attributed_exactly(
        seed: int) -> None:
    """The commands reach the recorder seconds after the states (a stalled topic under load);
    the grace period is 20 ms of the publishers' time: nothing times out early."""
    rng = random.Random(seed)
    sim: list[Arrival] = []
    learner: list[Arrival] = []
    truth: dict[int, int] = {}
    src = stamp = tag = 0
    for episode in range(3):
        sim.append(ev('start', episode + 1, stamp, 0)._replace(source_ns=(src + 1) * MS))
        for k in range(6):
            status = START if k == 0 else (FELL if k == 5 else RUNNING)
            for topic in (JS, ODOM, REWARD):
                src += 1
                sim.append(sst(topic, stamp, 0, src, status, episode + 1))
            if status != FELL:
                src += 1
                learner.append(cmd(0, src, tag))
                truth[tag] = episode
                tag += 1
            last = stamp
            stamp += 10
        src += 1
        sim.append(ev('end', episode + 1, last, 0, reason='fell')._replace(source_ns=src * MS))
        stamp += 10
    # The simulator's topics in a random interleaving; the commands come far behind.
    queues: dict[str, list[Arrival]] = defaultdict(list)
    for a in sim:
        queues[a.topic].append(a)
    order: list[Arrival] = []
    while any(queues.values()):
        topic = rng.choice([k for k, v in queues.items() if v])
        order.append(queues[topic].pop(0))
        if learner and rng.random() < 0.15:  # a command now and then: they fall behind
            order.append(learner.pop(0))
    order += learner
    run = Run(grace_ms=20)
    clock = SourceClock()
    for k, a in enumerate(order):
        stamped, now = clock.stamp(a)
        run.apply(run.splitter.push(stamped, now))
        if k % 7 == 0:
            run.poll(now // MS)
    run.finish()
    for number in range(3):
        assert [truth[t] for t in commands_of(run, number)] == [number] * 5
    assert all(s.late_messages == 0 for s in run.closed.values())
    assert [run.closed[n].end_reason for n in range(3)] == ['fell'] * 3


# -- recovery of a bag killed mid-episode (idrrl-bag recover) ---------------------------------

def _kill_writer_mid_episode(bag: Path, count: int = 173, max_messages: int = 50) -> int:
    """Run the writer child until it reports, SIGKILL it; returns the flushed count."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen(
        [sys.executable, '-c', _CHILD, str(bag), str(count), str(max_messages), str(10**12),
         str(MS)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 25.0)
        assert ready, 'the writer process did not report'
        written, flushed = map(int, proc.stdout.readline().split())
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL and written == count and 0 < flushed < count
    return flushed


def test_recover_after_sigkill_gives_a_closed_bag_every_reader_reads(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mcap.reader import NonSeekingReader
    from rosbags.highlevel import AnyReader

    from idrrl_bags import bag_tool

    index = rec.open_run(tmp_path, 'killed')
    bag = index.run_dir / '00000'
    flushed = _kill_writer_mid_episode(bag)
    original = (bag / '00000_0.mcap').read_bytes()
    with pytest.raises(Exception, match='magic|footer|metadata'):
        RosbagsReader(bag).open()  # what kill -9 leaves: unreadable to rosbags

    assert bag_tool.main(['recover', str(bag), '--min-age', '0']) == 0
    out = capsys.readouterr().out
    assert f'{flushed} message(s) recovered' in out and '00000.damaged' in out
    # The damaged original is kept, byte for byte, beside the recovered bag.
    assert (index.run_dir / '00000.damaged' / '00000_0.mcap').read_bytes() == original
    with AnyReader([bag]) as reader:
        texts = [reader.deserialize(raw, conn.msgtype).data
                 for conn, _, raw in reader.messages()]
    assert texts == [str(i) for i in range(flushed)]
    with (bag / '00000_0.mcap').open('rb') as f:
        seeking = make_reader(f)
        summary = seeking.get_summary()
        assert summary is not None and summary.statistics.message_count == flushed
        assert len(list(seeking.iter_messages())) == flushed
    with (bag / '00000_0.mcap').open('rb') as f:
        assert len(list(NonSeekingReader(f, validate_crcs=True).iter_messages())) == flushed
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == flushed and meta['version'] == 9
    assert meta['custom_data']['recovered_from'] == '00000.damaged'
    assert meta['topics_with_message_count'][0]['message_count'] == flushed
    # The run index now lists it as a recovered episode; the next episode number moves on.
    again = rec.RunIndex.load(index.run_dir)
    assert [(e.number, e.end_reason, e.message_count) for e in again.episodes] == [
        (0, rec.END_REASON_RECOVERED, flushed)]
    assert again.next_number() == 1
    # A second recover finds nothing to do.
    assert bag_tool.main(['recover', str(bag), '--min-age', '0']) == 0
    assert 'nothing to recover' in capsys.readouterr().out


def test_recover_refuses_to_overwrite_and_a_fresh_bag(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    from idrrl_bags import bag_tool

    bag = tmp_path / 'b'
    writer = write_sample_bag(bag, steps=30)
    writer.abort()
    before = (bag / 'b_0.mcap').read_bytes()
    assert bag_tool.main(['recover', str(bag)]) == 2  # just written: a live recorder?
    assert 'still writing' in capsys.readouterr().err
    (tmp_path / 'b.damaged').mkdir()
    assert bag_tool.main(['recover', str(bag), '--min-age', '0']) == 2
    err = capsys.readouterr().err
    assert 'b.damaged exists already' in err and len(err.strip().splitlines()) == 1
    assert (bag / 'b_0.mcap').read_bytes() == before and not (bag / 'metadata.yaml').exists()
    out = tmp_path / 'out'
    assert bag_tool.main(['recover', str(bag), '--output', str(out), '--min-age', '0']) == 0
    assert (bag / 'b_0.mcap').read_bytes() == before  # --output leaves the original alone
    with RosbagsReader(out) as reader:
        assert reader.message_count == writer.message_count


def _flip_chunk(path: Path, which: int) -> tuple[int, int]:
    """Flip bytes in the middle of chunk ``which``; returns its (start, end) log time."""
    data = bytearray(path.read_bytes())
    with path.open('rb') as f:
        chunk = make_reader(f).get_summary().chunk_indexes[which]
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    for k in range(6):
        data[mid + k] ^= 0xA5
    path.write_bytes(bytes(data))
    return chunk.message_start_time, chunk.message_end_time


def write_compressed_mcap(path: Path, compression: str, count: int = 300) -> None:
    """A third-party style MCAP (foxglove writer, compressed chunks, no rosbag2 extras)."""
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    msgdef, _ = TS.generate_msgdef('std_msgs/msg/String', ros_version=2)
    with path.open('wb') as f:
        w = McapWriter(f, chunk_size=2000, compression=CompressionType[compression.upper()])
        w.start(profile='ros2', library='third party')
        sid = w.register_schema('std_msgs/msg/String', 'ros2msg', msgdef.encode())
        cid = w.register_channel('/chatter', 'cdr', sid)
        for i in range(count):
            w.add_message(cid, log_time=1000 + 10 * i, publish_time=1000 + 10 * i,
                          data=string_cdr(f'hello {i} ' * 5), sequence=i)
        w.finish()


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_salvage_and_recover_skip_a_damaged_chunk_and_count_what_it_lost(
        tmp_path: Path, compression: str, capsys: pytest.CaptureFixture[str]) -> None:
    from idrrl_bags import bag_tool

    path = tmp_path / 'x.mcap'
    if compression == 'none':  # our own writer: uncompressed chunks with CRCs
        with EpisodeBagWriter(tmp_path / 'own', flush=FlushPolicy(max_messages=20,
                                                                  fsync=False)) as writer:
            for i in range(300):
                writer.write('/chatter', 'std_msgs/msg/String', 1000 + 10 * i,
                             string_cdr(f'hello {i} ' * 5))
        os.replace(tmp_path / 'own' / 'own_0.mcap', path)
    else:
        write_compressed_mcap(path, compression)
    start, end = _flip_chunk(path, 2)
    lost = (end - start) // 10 + 1
    seen: list[str] = []
    report = rec.salvage(path, on_message=lambda t, ty, s, d: seen.append(
        TS.deserialize_cdr(d, ty).data))
    assert not report.complete and report.stopped_by is None  # read to the footer
    assert [(d.start_ns, d.end_ns, d.message_count) for d in report.damaged] == [
        (start, end, lost)]
    assert report.message_count == 300 - lost == len(seen)
    assert seen == [f'hello {i} ' * 5 for i in range(300) if not start <= 1000 + 10 * i <= end]
    out = tmp_path / 'fixed.mcap'
    assert bag_tool.main(['recover', str(path), '-o', str(out), '--min-age', '0']) == 0
    assert f'{lost} message(s) lost' in capsys.readouterr().out
    again = rec.salvage(out)
    assert again.complete and again.message_count == 300 - lost


def test_chunk_data_bounds_what_a_corrupt_size_can_allocate() -> None:
    import zstandard

    payload = b'x' * 10_000
    assert rec.chunk_data('zstd', zstandard.compress(payload), len(payload), 0) == payload
    with pytest.raises(rec.DamagedChunkError, match='claims'):
        rec.chunk_data('', payload, 2**62, 0)
    with pytest.raises(rec.DamagedChunkError, match='header says'):  # more than claimed
        rec.chunk_data('zstd', zstandard.compress(payload), 100, 0)
    with pytest.raises(rec.DamagedChunkError, match='more than lz4 can expand'):
        rec.chunk_data('lz4', b'\x04"M\x18' + b'\x00' * 20, 10**8, 0)
    with pytest.raises(rec.DamagedChunkError, match='does not decompress'):
        rec.chunk_data('lz4', b'\x04"M\x18' + b'\xff' * 20, 100, 0)
    with pytest.raises(rec.DamagedChunkError, match='unsupported chunk compression'):
        rec.chunk_data('brotli', payload, len(payload), 0)


def test_custom_data_added_before_closing_is_in_the_metadata(tmp_path: Path) -> None:
    from idrrl_bags.errors import RecordingError
    from idrrl_bags.writer import EpisodeBagWriter

    bag = tmp_path / 'ep'
    writer = EpisodeBagWriter(bag, custom_data={'domain': 'arm'})
    writer.update_custom_data({'stamp_divergence_count': 3})
    writer.close()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    custom = meta['rosbag2_bagfile_information']['custom_data']
    assert custom == {'domain': 'arm', 'stamp_divergence_count': '3'}
    with pytest.raises(RecordingError, match='closed'):
        writer.update_custom_data({'x': 'y'})


def test_offered_qos_metadata_round_trips_and_tolerates_damage() -> None:
    # The channel metadata the writer stores, read back by salvage and the reel: the same dicts.
    profiles = [qos_profile_dict(ifc.STATE_QOS), qos_profile_dict(ifc.EVENTS_QOS)]
    text = offered_qos_yaml(profiles)
    assert text.startswith('- history: keep_all\n') and 'transient_local' in text
    assert offered_qos_list(text) == profiles
    assert offered_qos_yaml([]) == '' and offered_qos_list('') == []
    # A foreign or damaged bag's text: no profiles rather than an error.
    assert offered_qos_list('- [unclosed') == []
    assert offered_qos_list('depth: 5') == []
    assert offered_qos_list('- 7\n- {depth: 5}') == [{'depth': 5}]


def test_the_writers_own_message_packing_writes_the_librarys_bytes(tmp_path: Path) -> None:
    """EpisodeBagWriter packs each Message record itself (writer._MessageAdder, for the pinned
    mcap version): the .mcap file must be byte for byte what mcap's add_message writes, over
    several chunks (a small chunk size), out-of-order stamps, empty and large payloads, and a
    topic registered mid-way."""
    rng = random.Random(5)
    stream = []
    for i in range(3000):
        stamp = 1_000 * MS + i * MS + rng.randint(-3, 3) * MS   # not monotone
        if i % 3 == 0:
            stream.append((JS, 'sensor_msgs/msg/JointState', stamp,
                           joint_state_cdr(stamp, 0.01 * i)))
        elif i % 3 == 1:
            stream.append((REWARD, 'geometry_msgs/msg/Vector3Stamped', stamp,
                           reward_cdr(stamp, -1.0, RUNNING, 1)))
        else:
            stream.append((EVENTS, 'std_msgs/msg/String', stamp,
                           string_cdr('x' * rng.choice([0, 1, 70, 5000]))))
    policy = FlushPolicy(max_messages=10**9, max_bytes=20_000, fsync=False)

    def write(path: Path, own: bool) -> bytes:
        writer = EpisodeBagWriter(path, contract_topics()[:2], flush=policy)
        assert writer._add_message is not None   # the pinned mcap: the own packing is on
        if not own:
            writer._add_message = None
        for k, (topic, type_name, stamp, data) in enumerate(stream):
            if k == 1500:
                writer.add_topic(TopicInfo.from_spec(ifc.TOPICS_BY_NAME[CLOCK]))
            writer.write(topic, type_name, stamp, data)
        writer.close()
        return writer.mcap_path.read_bytes()

    # the same bag name: the rosbag2 metadata record at the end names the file
    own = write(tmp_path / 'own' / 'bag', True)
    library = write(tmp_path / 'library' / 'bag', False)
    assert own == library
    # several chunks were written, and the file reads back
    with open(tmp_path / 'own' / 'bag' / 'bag_0.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 5
    assert summary.statistics.message_count == len(stream)


def test_the_run_index_text_is_json_dumps_of_the_whole_run(tmp_path: Path) -> None:
    """RunIndex saves from each record's cached text (a long run no longer re-encodes every
    episode at each end): the file must be json.dumps(doc, indent=1) exactly, after every
    add, for empty and nested counts, and a non-finite value still refuses to save."""
    index = rec.RunIndex(tmp_path / 'run', 'r1')
    index.run_dir.mkdir()
    index.save()
    assert index.path.read_text() == json.dumps(index.to_json(), indent=1) + '\n'
    rng = random.Random(3)
    for n in range(40):
        counts = {f'/t{k}': rng.randint(0, 9) for k in range(rng.randint(0, 3))}
        index.add(_record(n, message_counts=counts, return_=rng.uniform(-5, 5),
                          path=f'{n:05d}', sim_episode=None if n % 7 == 0 else n + 1))
        want = json.dumps(index.to_json(), indent=1, allow_nan=False) + '\n'
        assert index.path.read_text() == want, n
    assert rec.RunIndex.load(index.run_dir).episodes == index.episodes
    with pytest.raises(ValueError):
        index.add(_record(40, return_=float('nan'), path='00040'))
    assert len(rec.RunIndex.load(index.run_dir).episodes) == 40   # the file kept the 40
