"""The recorder's bag time (module docstring of idrrl_bags.recorder_node, "Bag time"): the rule
for each kind of message, and the divergence between stamps and the recorder's clock, which
is counted, warned about and written into each bag's metadata."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import rclpy
import yaml
from geometry_msgs.msg import Vector3Stamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rosbags.rosbag2 import Reader as RosbagsReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

import idrrl_bags as rec
from idrrl_bags import recorder_node
from idrrl_interfaces import arm as ifc
from idrrl_interfaces import cdr

STEP_NS = 10_000_000
LAG_NS = 5_000_000_000  # the recorder's clock (/clock) runs this far ahead of the stamps


def _recorder(context: Context, tmp_path: Path, **params: object) -> recorder_node.RecorderNode:
    return recorder_node.RecorderNode(context=context, parameter_overrides=[
        Parameter('bags_root', value=str(tmp_path)), Parameter('run_id', value='t'),
        *(Parameter(k, value=v) for k, v in params.items())])


def _arrival(topic: str, *, stamp: int | None = None, source: int | None = None,
             receipt: int = 123, event: rec.EpisodeEvent | None = None,
             from_clock: bool = False) -> rec.Arrival:
    return rec.Arrival(topic, stamp, b'', None, '', receipt, 0, None, None, event, source,
                       from_clock)


def test_the_log_time_of_each_kind_of_message(context: Context, tmp_path: Path) -> None:
    node = _recorder(context, tmp_path)
    try:
        # Before any stamp: the receipt time.
        assert node._log_time(0, _arrival(ifc.COMMANDS, source=50)) == (123, 'receipt')
        assert node._log_time(0, _arrival(ifc.JOINT_STATES, stamp=7)) == (7, 'header_stamp')
        assert node._log_time(0, _arrival(ifc.CLOCK, stamp=8, from_clock=True)) == (
            8, 'clock_time')
        # /reward published at source 100 (stamp 1000) and 200 (stamp 1010); the second one
        # arrives first (another order of delivery is kept sorted).
        node._note_reward(200, 1010)
        node._note_reward(100, 1000)
        node._newest_stamp = 1010
        step = node._log_time
        assert step(0, _arrival(ifc.COMMANDS, source=150)) == (1000, 'step_stamp')
        assert step(0, _arrival(ifc.COMMANDS, source=200)) == (1010, 'step_stamp')
        assert step(0, _arrival(ifc.COMMANDS, source=999)) == (1010, 'step_stamp')
        # Published before every /reward known, or without a source timestamp: the newest
        # stamp received.
        assert step(0, _arrival(ifc.COMMANDS, source=99)) == (1010, 'newest_stamp')
        assert step(0, _arrival(ifc.COMMANDS)) == (1010, 'newest_stamp')
        # An event at its stamp in its own episode's bag; in another's (transient-local
        # history of an old episode) like any message without a stamp.
        node._bag_sim_episode[4] = 2
        own = rec.EpisodeEvent('start', 2, 990)
        old = rec.EpisodeEvent('end', 1, 10)
        assert step(4, _arrival(ifc.EPISODE_EVENTS, source=150, event=own)) == (
            990, 'event_stamp')
        assert step(4, _arrival(ifc.EPISODE_EVENTS, source=150, event=old)) == (
            1000, 'step_stamp')
        # log_time:=receipt: the recorder's clock at receipt, whatever the message.
        node.log_time_mode = recorder_node.LOG_TIME_RECEIPT
        assert step(0, _arrival(ifc.JOINT_STATES, stamp=7)) == (123, 'receipt')
        assert step(0, _arrival(ifc.COMMANDS, source=150)) == (123, 'receipt')
    finally:
        node.destroy_node()


def test_the_reward_history_is_pruned_but_keeps_the_window(context: Context,
                                                           tmp_path: Path) -> None:
    node = _recorder(context, tmp_path)
    try:
        gap = recorder_node.REWARD_HISTORY_NS // 100
        n = recorder_node.REWARD_HISTORY_PRUNE * 2
        for i in range(n):
            node._note_reward(i * gap, i * STEP_NS)
        assert len(node._reward_source) < recorder_node.REWARD_HISTORY_PRUNE
        newest = (n - 1) * gap
        # Everything within the window is still known, and the entry just before it.
        edge = newest - recorder_node.REWARD_HISTORY_NS
        wanted = [i * gap for i in range(n) if i * gap > edge - gap]
        assert node._reward_source[-len(wanted):] == wanted
        assert node._reward_stamp[-len(wanted):] == [t // gap * STEP_NS for t in wanted]
        first = node._reward_source[0]
        assert node._log_time(0, _arrival(ifc.COMMANDS, source=first + 1)) == (
            first // gap * STEP_NS, 'step_stamp')
    finally:
        node.destroy_node()


def _spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool],
                timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > deadline:
            pytest.fail(f'condition not met within {timeout_s} s')
        executor.spin_once(timeout_sec=0.01)


@pytest.mark.parametrize('mode', ['stamp', 'receipt'])
def test_a_lagging_sim_time_recorder_counts_and_reports_the_divergence(
        context: Context, tmp_path: Path, capfd: pytest.CaptureFixture[str], mode: str) -> None:
    """The recorder's sim clock is LAG_NS ahead of the stamps of what it receives (as when a
    backlog waits in its subscriptions): every stamped message is counted, warned about and
    the bag's metadata says so; with ``log_time:=stamp`` the bag time is still the stamps,
    with ``log_time:=receipt`` it is the recorder's clock (the former behaviour)."""
    executor = SingleThreadedExecutor(context=context)
    topics = [ifc.JOINT_STATES, ifc.REWARD, ifc.EPISODE_EVENTS]
    recorder = _recorder(context, tmp_path, topics=topics, grace_s=0.2, quiet_s=0.3,
                         use_sim_time=True, log_time=mode)
    sim = rclpy.create_node('lag_sim', context=context)
    pubs = {t: sim.create_publisher(ifc.message_class(ifc.TOPICS_BY_NAME[t].type_name), t,
                                    ifc.qos_profile(ifc.TOPICS_BY_NAME[t].qos))
            for t in (*topics, ifc.CLOCK)}
    executor.add_node(recorder)
    executor.add_node(sim)
    steps = 3
    try:
        _spin_until(executor, lambda: all(pubs[t].get_subscription_count() >= 1
                                          for t in topics))
        _spin_until(executor, lambda: pubs[ifc.CLOCK].get_subscription_count() >= 1)
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(LAG_NS + steps * STEP_NS, 10**9)
        pubs[ifc.CLOCK].publish(clock)  # the time source's subscription, not recorded
        _spin_until(executor, lambda: recorder.get_clock().now().nanoseconds >= LAG_NS)

        def send(topic: str, msg: object) -> None:
            before = recorder.received[topic]
            pubs[topic].publish(msg)
            _spin_until(executor, lambda: recorder.received[topic] == before + 1)

        send(ifc.EPISODE_EVENTS, String(data=json.dumps(
            {'event': 'start', 'episode': 1, 'stamp_ns': 0})))
        for k in range(steps + 1):
            stamp = k * STEP_NS
            js = JointState(name=['j'], position=[0.0])
            rew = Vector3Stamped()
            for msg in (js, rew):
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
            rew.vector.y = float(ifc.STATUS_START if k == 0 else ifc.STATUS_RUNNING
                                 if k < steps else ifc.STATUS_TERMINATED)
            rew.vector.z = 1.0
            send(ifc.REWARD, rew)
            send(ifc.JOINT_STATES, js)
        send(ifc.EPISODE_EVENTS, String(data=json.dumps(
            {'event': 'end', 'episode': 1, 'stamp_ns': steps * STEP_NS, 'steps': steps,
             'return': -1.0, 'reason': 'fell'})))
        _spin_until(executor, lambda: len(recorder.closed_episodes) == 1)
        recorder.close_recording()
    finally:
        executor.shutdown()
        sim.destroy_node()
        recorder.destroy_node()
    stamped = 2 * (steps + 1)
    assert recorder.diverged == stamped
    (record,) = rec.read_run_index(tmp_path / 't').episodes
    bag = tmp_path / 't' / record.path
    custom = yaml.safe_load((bag / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']['custom_data']
    assert custom['log_time'] == mode
    assert (custom['stamp_divergence_checked'], custom['stamp_divergence_count']) == (
        str(stamped), str(stamped))
    assert LAG_NS <= int(custom['stamp_divergence_max_ns']) <= LAG_NS + steps * STEP_NS
    assert custom['stamp_divergence_threshold_ns'] == '1000000000'
    with RosbagsReader(bag) as reader:
        log_times = [(c.topic, t, raw) for c, t, raw in reader.messages()]
    states = [(t, cdr.header_stamp_ns(raw)) for topic, t, raw in log_times
              if topic in (ifc.JOINT_STATES, ifc.REWARD)]
    assert len(states) == stamped
    if mode == 'stamp':
        assert all(t == s for t, s in states)
    else:
        assert all(t - s >= recorder.divergence_ns for t, s in states)
    err = capfd.readouterr().err
    assert 'beyond stamp_divergence_s 1' in err
    assert (f'{stamped} of {stamped} stamp(s) checked more than 1 s from the recorder\'s clock'
            in err)
