"""The window's ROS side: "Send to learner" and publishing topics during playback, received
by test subscribers (a per-test rclpy context, loopback only)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip('rclpy')

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from idrrl_interfaces import arm as ifc
from idrrl_interfaces.annotations import AnnotationSet, LatestSnapshots
from reel_annotator.ros_publish import PlaybackPublisher, playback_profile
from reel_annotator.sender import AnnotationSender, create_annotation_subscription

MS = 1_000_000
SPIN_TIMEOUT_S = 10.0


@pytest.fixture
def spinner(context: Context) -> Iterator[tuple[Any, Callable[[Callable[[], bool]], bool]]]:
    node = rclpy.create_node('reel_test_listener', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def spin_until(done: Callable[[], bool], timeout_s: float = SPIN_TIMEOUT_S) -> bool:
        import time

        deadline = time.monotonic() + timeout_s
        while not done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        return done()

    yield node, spin_until
    executor.shutdown()
    node.destroy_node()


def test_send_to_learner_reaches_a_subscriber_also_a_late_one(
        open_window: Callable[..., Any], run_dir: Path, context: Context,
        spinner: tuple[Any, Callable[..., bool]]) -> None:
    node, spin_until = spinner
    window = open_window(run_dir, sender_factory=lambda: AnnotationSender(context=context))
    received = LatestSnapshots()
    got: list[AnnotationSet] = []

    def on_set(aset: AnnotationSet) -> None:
        got.append(aset)
        received.offer(aset)

    create_annotation_subscription(node, on_set)
    bag = window.bag
    first = window.store.add(0, bag.start_ns, bag.start_ns + 100 * MS, -1.0)
    window.store.add(0, bag.start_ns + 200 * MS, bag.start_ns + 300 * MS, 0.5)
    assert window.send_to_learner()  # creates the sender; transient local bridges discovery
    assert spin_until(lambda: len(got) >= 1)
    assert received.get('run') == window.store.snapshot()
    window.store.remove(first.id)  # a deletion is published as an absence
    assert window.send_to_learner()
    assert window.send_to_learner()  # idempotent: the same revision again changes nothing
    assert spin_until(lambda: len(got) >= 3)
    held = received.get('run')
    assert held is not None and [a.id for a in held.annotations] == [
        a.id for a in window.store.all()]
    assert first.id not in held.by_id()
    # A learner started later still gets the snapshots (transient local).
    late: list[AnnotationSet] = []
    create_annotation_subscription(node, late.append)
    assert spin_until(lambda: len(late) >= 3)
    assert late[-1] == held


def test_publishing_during_playback_sends_the_recorded_bytes_and_clock(
        open_window: Callable[..., Any], run_dir: Path, context: Context,
        spinner: tuple[Any, Callable[..., bool]]) -> None:
    node, spin_until = spinner

    def factory(bag: Any, topics: list[str]) -> PlaybackPublisher:
        return PlaybackPublisher(bag, topics, context=context)

    window = open_window(run_dir, publisher_factory=factory)
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    raw: list[bytes] = []
    clocks: list[int] = []
    node.create_subscription(JointState, ifc.JOINT_STATES, raw.append,
                             ifc.qos_profile(ifc.STATE_QOS), raw=True)
    node.create_subscription(
        Clock, ifc.CLOCK, lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    publisher = window.start_publishing([ifc.JOINT_STATES])
    assert publisher is not None and window.action_map['publish'].isChecked()
    js_pub = publisher._publishers[ifc.JOINT_STATES]
    assert spin_until(lambda: js_pub.get_subscription_count() >= 1
                      and publisher._clock_pub.get_subscription_count() >= 1)
    bag = window.bag
    stamps = bag.tracks[ifc.JOINT_STATES].stamps_ns
    pb = window.playback
    pb.to_end()
    pb.to_start()  # a jump: the message at the playhead
    for _ in range(5):
        pb.step(True)  # forward steps publish what the playhead passes
    assert pb.position_ns == int(stamps[5])
    expected = [bag.raw(ifc.JOINT_STATES, i)[1] for i in range(6)]
    assert spin_until(lambda: raw[-6:] == expected and clocks[-1:] == [int(stamps[5])])
    # The move to the end published every message it passed over (a jump further than
    # max_gap_ns only the one at the end); the jump back one, each step one.
    passed = stamps.shape[0] - 1 if stamps[-1] - stamps[0] <= publisher.max_gap_ns else 1
    assert publisher.published[ifc.JOINT_STATES] == 1 + passed + 1 + 5
    window.action_map['publish'].setChecked(False)
    assert window.publisher is None


def test_qos_comes_from_the_recorded_profiles_by_the_replay_rule() -> None:
    """The reel offers what idrrl-replay offers for the same recorded profiles."""
    from idrrl_interfaces.playback import playback_qos

    profile = {'history': 'keep_last', 'depth': 7, 'reliability': 'best_effort',
               'durability': 'transient_local'}
    qos = playback_profile('/x', 'std_msgs/msg/String', [profile])
    assert qos.depth == 7 and qos.reliability == ReliabilityPolicy.BEST_EFFORT
    assert qos.durability.name == 'TRANSIENT_LOCAL'
    # Two publishers: reliable only if both were, keep all if one kept all (the first
    # profile alone, as the reel used to read it, would say reliable keep_last 7).
    second = {'history': 'keep_all', 'depth': 0, 'reliability': 'best_effort',
              'durability': 'volatile'}
    reliable = dict(profile, reliability='reliable')
    both = playback_profile('/x', 'std_msgs/msg/String', [reliable, second])
    assert both.reliability == ReliabilityPolicy.BEST_EFFORT
    assert both.history.name == 'KEEP_ALL' and both.durability.name == 'VOLATILE'
    for offers in ([profile], [reliable, second], []):
        replay = ifc.qos_profile(playback_qos(ifc.JOINT_STATES, 'sensor_msgs/msg/JointState',
                                              offers))
        reel = playback_profile(ifc.JOINT_STATES, 'sensor_msgs/msg/JointState', offers)
        assert (reel.reliability, reel.durability, reel.history, reel.depth) == (
            replay.reliability, replay.durability, replay.history, replay.depth)
    # Recorded without offers: the contract's QoS for a contract topic, reliable otherwise.
    assert playback_profile(ifc.EPISODE_EVENTS, 'std_msgs/msg/String', []
                            ).durability.name == 'TRANSIENT_LOCAL'
    assert playback_profile('/x', 'std_msgs/msg/String', []).reliability == \
        ReliabilityPolicy.RELIABLE
