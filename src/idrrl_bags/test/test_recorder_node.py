"""The recorder node: two published episodes become two bags and an index (in-process), and
a SIGTERM closes the open bag (subprocess)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path

import pytest
import rclpy
import yaml
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosbags.rosbag2 import Reader as RosbagsReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

import idrrl_bags as rec
from idrrl_bags import recorder_node
from idrrl_interfaces import arm as ifc
from idrrl_interfaces import cdr

STEP_NS = 10_000_000
STAMPED = (ifc.JOINT_STATES, ifc.BALL_ODOM, ifc.REWARD)


def test_help_exits_zero_without_initialising_ros(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc_info:
        recorder_node.main(['--help'])
    assert exc_info.value.code == 0
    out = capsys.readouterr().out
    assert 'usage: recorder' in out and '--duration-s' in out
    assert not rclpy.ok()


def _spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool],
                timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > deadline:
            pytest.fail(f'condition not met within {timeout_s} s')
        executor.spin_once(timeout_sec=0.01)


def _stamp(msg: object, stamp_ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)  # type: ignore


class FakeSim(Node):
    """Publishes the contract's topics with the contract's QoS, one message at a time."""

    def __init__(self, context: Context) -> None:
        super().__init__('fake_sim', context=context)
        self.pubs = {t.name: self.create_publisher(ifc.message_class(t.type_name), t.name,
                                                   ifc.qos_profile(t.qos)) for t in ifc.TOPICS}
        self.sent: dict[int, Counter[str]] = defaultdict(Counter)

    def state(self, stamp_ns: int, status: int, sim: int, reward: float) -> list[tuple]:
        js = JointState(name=['joint_1_s'], position=[stamp_ns * 1e-9], velocity=[0.0])
        _stamp(js, stamp_ns)
        odom = Odometry()
        _stamp(odom, stamp_ns)
        odom.pose.pose.position.x = 0.01
        rew = Vector3Stamped()
        _stamp(rew, stamp_ns)
        rew.vector.x, rew.vector.y, rew.vector.z = reward, float(status), float(sim)
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(stamp_ns, 10**9)
        return [(ifc.REWARD, rew), (ifc.JOINT_STATES, js), (ifc.BALL_ODOM, odom),
                (ifc.CLOCK, clock)]


def test_two_episodes_become_two_bags_with_exact_counts(context: Context,
                                                        tmp_path: Path) -> None:
    executor = SingleThreadedExecutor(context=context)
    recorder = recorder_node.RecorderNode(context=context, parameter_overrides=[
        Parameter('bags_root', value=str(tmp_path)), Parameter('run_id', value='t1'),
        Parameter('grace_s', value=0.2), Parameter('quiet_s', value=0.3),
        Parameter('domain', value='arm-code')])
    sim = FakeSim(context)
    executor.add_node(recorder)
    executor.add_node(sim)
    try:
        _spin_until(executor, lambda: all(p.get_subscription_count() >= 1
                                          for p in sim.pubs.values()))

        def send(number: int, topic: str, msg: object) -> None:
            before = recorder.received[topic]
            sim.pubs[topic].publish(msg)
            sim.sent[number][topic] += 1
            _spin_until(executor, lambda: recorder.received[topic] == before + 1)

        stamp = 0
        for number, (sim_episode, steps) in enumerate([(1, 4), (2, 3)]):
            send(number, ifc.EPISODE_EVENTS, String(data=json.dumps(
                {'event': 'start', 'episode': sim_episode, 'stamp_ns': stamp})))
            for k in range(steps + 1):
                status = (ifc.STATUS_START if k == 0 else
                          ifc.STATUS_TERMINATED if k == steps else ifc.STATUS_RUNNING)
                for topic, msg in sim.state(stamp, status, sim_episode, 0.0 if k == 0 else -1.0):
                    send(number, topic, msg)
                if k < steps:
                    cmd = Float64MultiArray(data=[0.5, 0.0, 0.0, 0.0])
                    send(number, ifc.COMMANDS, cmd)
                last = stamp
                stamp += STEP_NS
            send(number, ifc.EPISODE_EVENTS, String(data=json.dumps(
                {'event': 'end', 'episode': sim_episode, 'stamp_ns': last, 'steps': steps,
                 'return': -float(steps), 'reason': 'fell'})))
            stamp += STEP_NS  # sim time advances at an episode change
        _spin_until(executor, lambda: len(recorder.closed_episodes) == 2)
        recorder.close_recording()
        assert dict(recorder.received) == dict(recorder.written)
        assert recorder.received[ifc.REWARD] == 9 and not recorder.errors
    finally:
        executor.shutdown()
        sim.destroy_node()
        recorder.destroy_node()

    run_dir = tmp_path / 't1'
    assert sorted(p.name for p in run_dir.iterdir()) == ['00000', '00001', 'index.json']
    index = rec.read_run_index(run_dir)
    assert [e.number for e in index.episodes] == [0, 1]
    assert index.unindexed() == []
    for record, (sim_episode, steps) in zip(index.episodes, [(1, 4), (2, 3)], strict=True):
        bag = run_dir / record.path
        expected = dict(sim.sent[record.number])
        assert {k: v for k, v in record.message_counts.items() if v} == expected
        assert (record.sim_episode, record.steps, record.return_, record.end_reason) == (
            sim_episode, steps, -float(steps), 'fell')
        assert not record.partial and record.late_messages == 0
        meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
        assert meta['rosbag2_bagfile_information']['version'] == 9
        # The domain parameter marks the bags (the reel reads the task from it).
        # The recorder runs on wall time here (no use_sim_time): its clock is not compared
        # with the sim-time stamps (nothing checked, nothing counted).
        assert meta['rosbag2_bagfile_information']['custom_data'] == {
            'run_id': 't1', 'episode': str(record.number), 'sim_episode': str(sim_episode),
            'partial': 'false', 'domain': 'arm-code', 'log_time': 'stamp',
            'stamp_divergence_checked': '0', 'stamp_divergence_count': '0',
            'stamp_divergence_max_ns': '0', 'stamp_divergence_threshold_ns': '1000000000'}
        log_times: dict[str, list[int]] = defaultdict(list)
        stamps: dict[str, list[int]] = defaultdict(list)
        with RosbagsReader(bag) as reader:
            assert {c.topic: c.msgcount for c in reader.connections if c.msgcount} == expected
            qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
            for conn, log_time, raw in reader.messages():
                log_times[conn.topic].append(log_time)
                if conn.topic in STAMPED:
                    stamps[conn.topic].append(cdr.header_stamp_ns(raw))
                elif conn.topic == ifc.CLOCK:
                    stamps[conn.topic].append(cdr.clock_time_ns(raw))
        # Bag time is sim time, though the recorder's clock is wall time: each stamped
        # message at its stamp, /clock at its time, the events at the stamps they name, and
        # each command at the stamp of the state it answers (all but the last).
        state_stamps = [record.start_ns + k * STEP_NS for k in range(steps + 1)]
        for topic in (*STAMPED, ifc.CLOCK):
            assert log_times[topic] == stamps[topic] == state_stamps, topic
        assert log_times[ifc.COMMANDS] == state_stamps[:-1]
        assert log_times[ifc.EPISODE_EVENTS] == [record.start_ns, record.end_ns]
        assert (record.bag_start_ns, record.bag_end_ns) == (record.start_ns, record.end_ns)
        assert qos[ifc.EPISODE_EVENTS][0].durability.name == 'TRANSIENT_LOCAL'
        assert qos[ifc.CLOCK][0].reliability.name == 'BEST_EFFORT'
        for topic, times in log_times.items():
            assert times == sorted(times), topic
        for topic in STAMPED:
            assert stamps[topic] == sorted(set(stamps[topic])), topic  # strictly increasing
            assert stamps[topic][0] == record.start_ns and stamps[topic][-1] == record.end_ns


def test_sigterm_closes_the_open_bag_and_the_index(context: Context, tmp_path: Path) -> None:
    """The recorder alone, on one topic and without /reward: one partial episode."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen(
        [sys.executable, '-m', 'idrrl_bags.recorder_node', '--ros-args',
         '-p', f'bags_root:={tmp_path}', '-p', 'run_id:=sig',
         '-p', f"topics:=['{ifc.JOINT_STATES}']"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node = rclpy.create_node('sigterm_publisher', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        pub = node.create_publisher(JointState, ifc.JOINT_STATES, ifc.qos_profile(ifc.STATE_QOS))
        _spin_until(executor, lambda: pub.get_subscription_count() >= 1, timeout_s=25.0)
        for i in range(5):
            msg = JointState(name=['j'], position=[float(i)])
            _stamp(msg, (i + 1) * STEP_NS)
            pub.publish(msg)
        deadline = time.monotonic() + 1.5  # reliable delivery on loopback: plenty
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=25)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        executor.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, out
    assert f'{ifc.JOINT_STATES}: received 5, written 5' in out
    index = rec.read_run_index(tmp_path / 'sig')
    assert len(index.episodes) == 1
    record = index.episodes[0]
    assert record.partial and record.end_reason == rec.END_REASON_RECORDING_STOPPED
    assert record.message_counts == {ifc.JOINT_STATES: 5}
    assert (tmp_path / 'sig' / record.path / 'metadata.yaml').exists()
    assert rec.salvage(tmp_path / 'sig' / record.path).complete


BURST = 1500  # > every history the graph had before: commands 10, states 100, recorder 1000

_BURST_PUBLISHER = textwrap.dedent(f'''
    import sys, time
    import rclpy
    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from idrrl_interfaces import arm as ifc
    rclpy.init()
    node = rclpy.create_node('burst_publisher')
    cmd = node.create_publisher(Float64MultiArray, ifc.COMMANDS, ifc.qos_profile(ifc.COMMAND_QOS))
    js = node.create_publisher(JointState, ifc.JOINT_STATES, ifc.qos_profile(ifc.STATE_QOS))
    deadline = time.monotonic() + 25.0
    while min(cmd.get_subscription_count(), js.get_subscription_count()) < 1:
        if time.monotonic() > deadline:
            sys.exit('no subscriber')
        time.sleep(0.05)
    time.sleep(0.5)  # both ends of each match
    msg = JointState(name=['j'], position=[0.0])
    for i in range({BURST}):
        cmd.publish(Float64MultiArray(data=[0.5, 0.0, 0.0, float(i)]))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod((i + 1) * 10_000_000, 10**9)
        js.publish(msg)
    print('PUBLISHED', flush=True)
    acked = all(p.wait_for_all_acked(Duration(seconds=30.0)) for p in (cmd, js))
    print('ACKED' if acked else 'NOT ACKED', flush=True)
''')


def test_a_burst_while_the_recorder_is_stalled_is_recorded_completely(
        context: Context, tmp_path: Path) -> None:
    """Another process publishes BURST commands and states while the recorder's executor does
    not run at all (a recorder stalled by CPU load): KEEP_ALL publishers and subscriptions
    keep every message until it is taken, and the bag has them all, in order. Spun by the
    recorder's own (batching) executor, as its main spins it."""
    executor = recorder_node.make_recorder_executor('single', context)
    assert isinstance(executor, recorder_node.BatchingExecutor)
    recorder = recorder_node.RecorderNode(context=context, parameter_overrides=[
        Parameter('bags_root', value=str(tmp_path)), Parameter('run_id', value='burst'),
        Parameter('grace_s', value=0.2), Parameter('quiet_s', value=0.3),
        Parameter('topics', value=[ifc.JOINT_STATES, ifc.COMMANDS])])
    executor.add_node(recorder)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen([sys.executable, '-c', _BURST_PUBLISHER], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in proc.stdout:  # the executor does not spin meanwhile
            lines.append(line)
            if line.startswith('PUBLISHED'):
                break
        assert lines and lines[-1].startswith('PUBLISHED'), ''.join(lines)
        _spin_until(executor, lambda: min(recorder.received[ifc.COMMANDS],
                                          recorder.received[ifc.JOINT_STATES]) >= BURST,
                    timeout_s=60.0)
        out, _ = proc.communicate(timeout=40)
        assert 'ACKED' in out and 'NOT ACKED' not in out, out
        recorder.close_recording()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        executor.shutdown()
        recorder.destroy_node()
    assert recorder.received == recorder.written
    assert dict(recorder.written) == {ifc.COMMANDS: BURST, ifc.JOINT_STATES: BURST}
    (record,) = rec.read_run_index(tmp_path / 'burst').episodes
    commands, stamps = [], []
    with RosbagsReader(tmp_path / 'burst' / record.path) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {
            ifc.COMMANDS: BURST, ifc.JOINT_STATES: BURST}
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        for conn, _, raw in reader.messages():
            if conn.topic == ifc.COMMANDS:
                commands.append(cdr.default_typestore().deserialize_cdr(
                    raw, conn.msgtype).data[3])
            else:
                stamps.append(cdr.header_stamp_ns(raw))
    assert commands == [float(i) for i in range(BURST)]
    assert stamps == [(i + 1) * STEP_NS for i in range(BURST)]
    # The publishers' QoS as the graph reported it, with the contract's history filled in.
    assert qos[ifc.COMMANDS].history.name == 'KEEP_ALL'
    assert qos[ifc.JOINT_STATES].reliability.name == 'RELIABLE'
