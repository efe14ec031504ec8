"""/arm/markers through the real graph: the arm_sim node publishes it, the recorder node records
it, and the bags read back (rosbags, and mcap + mcap_ros2 as Foxglove reads them) hold the
markers of exactly the states the node promises, each matching the ball of its own step.

Three private contexts (simulator, recorder, a driver that sends the commands), each with its
executor, spun in turn as in test_node.py. Two lockstep episodes: one truncated after 12 steps,
one ended by the reset service after 7. Timeouts are generous (the machine may be loaded).
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Vector3Stamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosbags.rosbag2 import Reader as RosbagsReader
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

import idrrl_bags as rec
from arm_sim import markers as mk
from arm_sim import node as arm_sim_node
from arm_sim import physics
from arm_sim.sim_core import action_to_command
from idrrl_bags import recorder_node
from idrrl_interfaces import arm as ifc
from idrrl_interfaces import arm_description, cdr

DT_NS = 10_000_000
TIMEOUT_S = 30.0
EVERY = 5
STEPS = (12, 7)  # episode 1: truncated at max_episode_steps; episode 2: reset after 7 steps
ACTIONS = (2, 0, 5, 6, 3, 1, 7, 4)  # cycled: every joint, both signs


class Driver(Node):
    """Sends one command per new state and keeps what it receives (markers raw)."""

    def __init__(self, context: Context) -> None:
        super().__init__('markers_driver', context=context)
        qos = ifc.qos_profile(ifc.STATE_QOS)
        self.rewards: dict[int, Vector3Stamped] = {}
        self.markers: list[bytes] = []
        self.create_subscription(Vector3Stamped, ifc.REWARD, self._on_reward, qos)
        self.create_subscription(MarkerArray, ifc.MARKERS, self.markers.append, qos, raw=True)
        # Counted by the simulator's start_subscribers (START_TOPICS): subscribe to them all.
        for topic in (ifc.JOINT_STATES, ifc.BALL_ODOM, ifc.EPISODE_EVENTS):
            spec = ifc.TOPICS_BY_NAME[topic]
            self.create_subscription(ifc.message_class(spec.type_name), topic, lambda _: None,
                                     ifc.qos_profile(spec.qos))
        self.commands = self.create_publisher(Float64MultiArray, ifc.COMMANDS,
                                              ifc.qos_profile(ifc.COMMAND_QOS))
        self.reset = self.create_client(Trigger, ifc.RESET_SERVICE)

    def _on_reward(self, msg: Vector3Stamped) -> None:
        self.rewards[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg


class Graph:
    def __init__(self, tmp_path: Path) -> None:
        self.contexts = [Context() for _ in range(3)]
        for ctx in self.contexts:
            rclpy.init(context=ctx)
        sim_ctx, rec_ctx, drv_ctx = self.contexts
        self.recorder = recorder_node.RecorderNode(context=rec_ctx, parameter_overrides=[
            Parameter('bags_root', value=str(tmp_path)), Parameter('run_id', value='viz'),
            Parameter('grace_s', value=0.5), Parameter('quiet_s', value=0.5)])
        self.driver = Driver(drv_ctx)
        # Begins only once the recorder and the driver are matched: both get the first state.
        self.sim = arm_sim_node.ArmSimNode(context=sim_ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in {
                'ball_start': 'middle', 'max_episode_steps': STEPS[0], 'max_episodes': 2,
                'markers_every_n_steps': EVERY, 'start_subscribers': 2,
                'lockstep_republish_s': 0.0}.items()])
        self.executors = [SingleThreadedExecutor(context=sim_ctx),
                          recorder_node.make_recorder_executor('single', rec_ctx),
                          SingleThreadedExecutor(context=drv_ctx)]
        for executor, node in zip(self.executors, (self.sim, self.recorder, self.driver),
                                  strict=True):
            executor.add_node(node)

    def spin_until(self, done: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + TIMEOUT_S
        while not done():
            if time.monotonic() > deadline:
                pytest.fail(f'timed out after {TIMEOUT_S} s waiting for {what}')
            for ctx, executor in zip(self.contexts, self.executors, strict=True):
                if ctx.ok():
                    try:
                        executor.spin_once(timeout_sec=0.002)
                    except ExternalShutdownException:
                        pass

    def step(self, action: int) -> None:
        before = max(self.driver.rewards)
        self.driver.commands.publish(Float64MultiArray(data=action_to_command(action, 0.5)))
        self.spin_until(lambda: max(self.driver.rewards) > before, f'the state after {action}')

    def close(self) -> None:
        for executor in self.executors:
            executor.shutdown()
        for node in (self.sim, self.driver, self.recorder):
            node.destroy_node()
        for ctx in self.contexts:
            rclpy.try_shutdown(context=ctx)


@pytest.fixture
def recorded(tmp_path: Path) -> Iterator[tuple[Graph, Path]]:
    """Two episodes recorded; the graph (closed) and the run directory."""
    g = Graph(tmp_path)
    try:
        g.spin_until(lambda: 0 in g.driver.rewards, 'the first start state')
        g.spin_until(lambda: g.driver.commands.get_subscription_count() >= 2,
                     'the simulator and the recorder to take the commands')
        for k in range(STEPS[0]):
            g.step(ACTIONS[k % len(ACTIONS)])
        start2 = (STEPS[0] + 1) * DT_NS
        g.spin_until(lambda: start2 in g.driver.rewards, "episode 2's start state")
        for k in range(STEPS[1]):
            g.step(ACTIONS[(k + 3) % len(ACTIONS)])
        g.spin_until(g.driver.reset.service_is_ready, 'the reset service')
        future = g.driver.reset.call_async(Trigger.Request())
        g.spin_until(future.done, 'the reset')
        assert future.result().success, future.result().message
        g.spin_until(lambda: len(g.recorder.closed_episodes) == 2, 'both bags to close')
        g.recorder.close_recording()
        assert not g.recorder.errors and not g.recorder.inspector.rejects
        assert g.recorder.received[ifc.MARKERS] == g.recorder.written[ifc.MARKERS]
        assert g.sim.markers_published == sum(mk.expected_marker_count(s, EVERY) for s in STEPS)
        yield g, tmp_path / 'viz'
    finally:
        g.close()


def _stamp(header: Any) -> int:
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def _read(bag: Path) -> tuple[dict[str, str], dict[str, list[tuple[int, bytes, Any]]]]:
    ts = cdr.default_typestore()
    got: dict[str, list[tuple[int, bytes, Any]]] = defaultdict(list)
    with RosbagsReader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, log_time, raw in reader.messages():
            got[conn.topic].append((log_time, bytes(raw), ts.deserialize_cdr(raw, conn.msgtype)))
    return types, got


def test_the_bags_hold_the_markers_of_the_promised_states(
        recorded: tuple[Graph, Path]) -> None:
    graph, run_dir = recorded
    index = rec.read_run_index(run_dir)
    assert [(e.steps, e.end_reason, e.partial) for e in index.episodes] == [
        (STEPS[0], 'time_limit', False), (STEPS[1], 'reset', False)]
    params = physics.ArmParams()
    recorded_raw: list[bytes] = []
    for record, steps in zip(index.episodes, STEPS, strict=True):
        types, got = _read(run_dir / record.path)
        assert types[ifc.MARKERS] == 'visualization_msgs/msg/MarkerArray'
        markers = got[ifc.MARKERS]
        recorded_raw += [raw for _, raw, _ in markers]
        # Every N-th state from the start, and the last one: ceil(steps / N) + 1 of them.
        expected = [record.start_ns + k * DT_NS for k in range(steps + 1)
                    if k % EVERY == 0 or k == steps]
        assert len(markers) == mk.expected_marker_count(steps, EVERY) == len(expected)
        assert record.message_counts[ifc.MARKERS] == len(markers)
        joints = {_stamp(m.header): m for _, _, m in got[ifc.JOINT_STATES]}
        odom = {_stamp(m.header): m for _, _, m in got[ifc.BALL_ODOM]}
        stamps = []
        for log_time, _, msg in markers:
            stamp = _stamp(msg.markers[0].header)
            stamps.append(stamp)
            assert log_time == stamp  # bag time = the markers' header stamp
            assert [_stamp(m.header) for m in msg.markers] == [stamp] * 4
            assert {m.header.frame_id for m in msg.markers} == {'world'}
            # The ball marker is the ball of the same step: /ball/odom's plate coordinates
            # on the plate of /joint_states (physics.plate_pose, numpy: independent of the
            # node's scalar kinematics), one radius above it.
            q = np.array(joints[stamp].position)
            pos = odom[stamp].pose.pose.position
            pose = physics.plate_pose(q, params)
            ball = pose.centre_m + pose.rotation @ np.array([pos.x, pos.y, mk.BALL_RADIUS_M])
            p = msg.markers[3].pose.position
            assert np.abs(np.array([p.x, p.y, p.z]) - ball).max() < 1e-9
            links = np.array([[pt.x, pt.y, pt.z] for pt in msg.markers[0].points])
            assert np.abs(links - arm_description.link_points(q, params.geometry)).max() < 1e-9
        assert stamps == expected
    # The recorder wrote the bytes the driver received, one for one.
    assert Counter(recorded_raw) == Counter(graph.driver.markers)


def test_the_mcap_schema_carries_the_full_definition_for_foxglove(
        recorded: tuple[Graph, Path]) -> None:
    _, run_dir = recorded
    record = rec.read_run_index(run_dir).episodes[0]
    mcap_file = next((run_dir / record.path).glob('*.mcap'))
    with mcap_file.open('rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schema = next(s for s in summary.schemas.values()
                      if s.name == 'visualization_msgs/msg/MarkerArray')
        decoded = [(msg.log_time, dec) for _, ch, msg, dec in reader.iter_decoded_messages(
            topics=[ifc.MARKERS])]
    text = schema.data.decode('utf-8')
    assert schema.encoding == 'ros2msg'
    assert text.startswith('visualization_msgs/Marker[] markers')
    for section in ('visualization_msgs/Marker', 'std_msgs/Header', 'geometry_msgs/Pose',
                    'geometry_msgs/Point', 'geometry_msgs/Quaternion', 'std_msgs/ColorRGBA',
                    'builtin_interfaces/Duration'):
        assert f'\nMSG: {section}\n' in text, section
    # mcap_ros2 decodes from that text alone, as Foxglove does.
    assert len(decoded) == mk.expected_marker_count(STEPS[0], EVERY)
    for log_time, msg in decoded:
        assert [(m.ns, m.id) for m in msg.markers] == [('arm', 0), ('arm', 1), ('plate', 0),
                                                       ('ball', 0)]
        assert _stamp(msg.markers[3].header) == log_time
