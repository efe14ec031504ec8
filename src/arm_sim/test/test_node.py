"""The arm_sim node on a real (loopback-only) graph: topics, commands, reset, parameters.

The simulator and a test node live in two private contexts (two DDS participants, as two
processes would be), each with its own executor, spun in turn by :meth:`Graph.spin_until`.
Timeouts are generous and nothing asserts on wall-clock timing: the machine may be loaded.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import rclpy
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from arm_sim import node as arm_sim_node
from arm_sim.physics import JOINT_NAMES
from arm_sim.sim_core import SimConfig, action_to_command, command_layout
from idrrl_common.errors import ConfigError
from idrrl_common.runtime import EXIT_CONFIG_ERROR
from idrrl_interfaces.arm import (
    BALL_FRAME,
    BALL_ODOM,
    BASE_FRAME,
    CLOCK,
    COMMANDS,
    EPISODE_EVENTS,
    JOINT_STATES,
    PLATE_FRAME,
    RESET_SERVICE,
    REWARD,
    STATUS_RUNNING,
    STATUS_START,
    STATUS_TRUNCATED,
    TOPICS_BY_NAME,
    qos_profile,
)

DT_NS = 10_000_000
TIMEOUT_S = 20.0  # per wait; generous for a loaded 2-core machine
PACKAGE_DIR = Path(__file__).resolve().parents[1]
SHIPPED_YAML = PACKAGE_DIR / 'config' / 'arm_sim.yaml'


def stamp_ns(stamp: object) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec  # type: ignore[attr-defined]


def qos(topic: str) -> object:
    return qos_profile(TOPICS_BY_NAME[topic].qos)


class Probe(Node):
    """The test side of the graph: records every topic, sends commands, calls reset."""

    def __init__(self, context: Context, name: str = 'arm_sim_probe') -> None:
        super().__init__(name, context=context)
        self.joint: dict[int, JointState] = {}
        self.odom: dict[int, Odometry] = {}
        self.reward: dict[int, Vector3Stamped] = {}
        self.reward_arrivals: list[int] = []  # stamps in arrival order, repeats included
        self.clock: list[int] = []
        self.events: list[dict] = []
        self.create_subscription(JointState, JOINT_STATES, self._on_joint, qos(JOINT_STATES))
        self.create_subscription(Odometry, BALL_ODOM, self._on_odom, qos(BALL_ODOM))
        self.create_subscription(Vector3Stamped, REWARD, self._on_reward, qos(REWARD))
        self.create_subscription(ClockMsg, CLOCK, self._on_clock, qos(CLOCK))
        self.create_subscription(String, EPISODE_EVENTS, self._on_event, qos(EPISODE_EVENTS))
        self.commands = self.create_publisher(Float64MultiArray, COMMANDS, qos(COMMANDS))
        self.reset_client = self.create_client(Trigger, RESET_SERVICE)

    def _on_joint(self, msg: JointState) -> None:
        self.joint[stamp_ns(msg.header.stamp)] = msg

    def _on_odom(self, msg: Odometry) -> None:
        self.odom[stamp_ns(msg.header.stamp)] = msg

    def _on_reward(self, msg: Vector3Stamped) -> None:
        ns = stamp_ns(msg.header.stamp)
        self.reward[ns] = msg
        self.reward_arrivals.append(ns)

    def _on_clock(self, msg: ClockMsg) -> None:
        self.clock.append(stamp_ns(msg.clock))

    def _on_event(self, msg: String) -> None:
        self.events.append(json.loads(msg.data))

    def complete(self, ns: int) -> bool:
        """All three state topics of stamp ``ns`` have arrived."""
        return ns in self.joint and ns in self.odom and ns in self.reward

    def send(self, values: list[float]) -> None:
        self.commands.publish(Float64MultiArray(data=values))

    def latest(self) -> int:
        return max(self.reward) if self.reward else -1


class Graph:
    """A simulator node and a probe in two contexts; the test's handle on both."""

    def __init__(self) -> None:
        self.sim_ctx = Context()
        self.probe_ctx = Context()
        rclpy.init(context=self.sim_ctx)
        rclpy.init(context=self.probe_ctx)
        self.sim_exec = SingleThreadedExecutor(context=self.sim_ctx)
        self.probe_exec = SingleThreadedExecutor(context=self.probe_ctx)
        self.probe = Probe(self.probe_ctx)
        self.probe_exec.add_node(self.probe)
        self.sim: arm_sim_node.ArmSimNode | None = None

    def start(self, **params: object) -> arm_sim_node.ArmSimNode:
        overrides = [Parameter(name, value=value) for name, value in params.items()]
        self.sim = arm_sim_node.ArmSimNode(context=self.sim_ctx, parameter_overrides=overrides)
        self.sim_exec.add_node(self.sim)
        return self.sim

    def spin_once(self) -> None:
        for ctx, executor in ((self.sim_ctx, self.sim_exec), (self.probe_ctx, self.probe_exec)):
            if ctx.ok():
                try:
                    executor.spin_once(timeout_sec=0.005)
                except ExternalShutdownException:
                    pass

    def spin_until(self, done: Callable[[], bool], what: str,
                   timeout_s: float = TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                pytest.fail(f'timed out after {timeout_s} s waiting for {what}')
            self.spin_once()

    def connect(self) -> int:
        """Wait until commands can flow and the first start state has arrived; its stamp."""
        self.spin_until(lambda: self.probe.commands.get_subscription_count() > 0,
                        'the sim to subscribe to the commands')
        # The first start state may predate discovery: the lockstep republish brings it.
        self.spin_until(lambda: self.probe.complete(0), 'the first start state')
        return 0

    def command(self, action: int) -> int:
        """Send one action in lockstep and wait for the state it produces; its stamp."""
        before = self.probe.latest()
        self.probe.send(action_to_command(action, 0.5))
        self.spin_until(lambda: any(ns > before and self.probe.complete(ns)
                                    for ns in self.probe.reward),
                        f'the state after action {action}')
        return min(ns for ns in self.probe.reward if ns > before)

    def close(self) -> None:
        if self.sim is not None:
            self.sim.destroy_node()
        self.probe.destroy_node()
        self.sim_exec.shutdown()
        self.probe_exec.shutdown()
        rclpy.try_shutdown(context=self.sim_ctx)
        rclpy.try_shutdown(context=self.probe_ctx)


@pytest.fixture
def graph() -> Iterator[Graph]:
    g = Graph()
    try:
        yield g
    finally:
        g.close()


def run_main(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    """``arm_sim.node.main(args)`` in a fresh interpreter (its own global rclpy context)."""
    code = 'import sys; from arm_sim.node import main; sys.exit(main(sys.argv[1:]))'
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONPATH'] = os.pathsep.join(
        [str(PACKAGE_DIR), str(PACKAGE_DIR.parent / 'idrrl_common'), env.get('PYTHONPATH', '')])
    return subprocess.run([sys.executable, '-c', code, *args], env=env, capture_output=True,
                          text=True, timeout=timeout_s, stdin=subprocess.DEVNULL, check=False)


# --- command line ----------------------------------------------------------------------------


def test_help_exits_zero_without_initialising_ros(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc_info:
        arm_sim_node.main(['--help'])
    assert exc_info.value.code == 0
    assert 'usage: arm_sim' in capsys.readouterr().out
    assert not rclpy.ok()


@pytest.mark.parametrize('text', ['0', '-1', 'nan', 'inf', 'soon'])
def test_duration_must_be_finite_and_positive(text: str) -> None:
    with pytest.raises(SystemExit) as exc_info:
        arm_sim_node.build_parser().parse_args(['--duration-s', text])
    assert exc_info.value.code == 2


def test_ros_arguments_are_not_seen_by_argparse() -> None:
    argv = ['arm_sim', '--duration-s', '2', '--ros-args', '-r', '__node:=other']
    from rclpy.utilities import remove_ros_args

    args = arm_sim_node.build_parser().parse_args(remove_ros_args(argv)[1:])
    assert args.duration_s == 2.0


# --- topics in lockstep ----------------------------------------------------------------------


def test_lockstep_steps_once_per_command_with_equal_stamps(graph: Graph) -> None:
    sim = graph.start(ball_start='middle', max_episode_steps=4, lockstep_republish_s=0.25)
    graph.connect()
    probe = graph.probe
    start = probe.reward[0]
    assert (start.vector.x, start.vector.y, start.vector.z) == (0.0, STATUS_START, 1.0)

    stamps = [graph.command(2) for _ in range(4)]  # +accel on joint_3_u, 4 steps: truncated
    assert stamps == [DT_NS, 2 * DT_NS, 3 * DT_NS, 4 * DT_NS]
    for i, ns in enumerate(stamps, start=1):
        js, od, rw = probe.joint[ns], probe.odom[ns], probe.reward[ns]
        assert stamp_ns(js.header.stamp) == stamp_ns(od.header.stamp) == ns
        assert list(js.name) == list(JOINT_NAMES)
        assert js.header.frame_id == BASE_FRAME
        assert (od.header.frame_id, od.child_frame_id) == (PLATE_FRAME, BALL_FRAME)
        assert rw.header.frame_id == PLATE_FRAME
        assert js.velocity[2] == pytest.approx(0.005 * i)  # one dt of 0.5 rad/s^2 per command
        assert js.velocity[1] == 0.0
        assert rw.vector.x == 1.0
        assert rw.vector.y == (STATUS_TRUNCATED if i == 4 else STATUS_RUNNING)
        assert rw.vector.z == 1.0
    assert od.twist.twist.linear.x > 0.0  # positive roll rolls the ball towards +x

    # The truncation is followed at once, without a command, by episode 2's start state.
    graph.spin_until(lambda: probe.complete(5 * DT_NS), "episode 2's start state")
    first = probe.reward[5 * DT_NS]
    assert (first.vector.y, first.vector.z) == (STATUS_START, 2.0)
    assert probe.joint[5 * DT_NS].velocity[2] == 0.0
    graph.spin_until(lambda: len(probe.events) >= 3, 'the episode events')
    assert probe.events[:3] == [
        {'event': 'start', 'episode': 1, 'stamp_ns': 0, 'steps': 0, 'return': 0.0,
         'reason': 'running'},
        {'event': 'end', 'episode': 1, 'stamp_ns': 4 * DT_NS, 'steps': 4, 'return': 4.0,
         'reason': 'time_limit'},
        {'event': 'start', 'episode': 2, 'stamp_ns': 5 * DT_NS, 'steps': 0, 'return': 0.0,
         'reason': 'running'},
    ]
    # Arrivals never go back in time (a republished state repeats its stamp); /clock follows.
    arrivals = probe.reward_arrivals
    assert all(a <= b for a, b in zip(arrivals, arrivals[1:], strict=False))
    # /clock is best effort: not every tick need arrive, but those that do are state stamps.
    graph.spin_until(lambda: 5 * DT_NS in probe.clock, '/clock')
    assert all(a <= b for a, b in zip(probe.clock, probe.clock[1:], strict=False))
    assert set(probe.clock) <= set(probe.reward)
    assert sim.commands_accepted == 4 and sim.core.episode == 2


def test_lockstep_republishes_the_latest_state_with_its_stamp(graph: Graph) -> None:
    sim = graph.start(lockstep_republish_s=0.1)
    graph.connect()
    graph.spin_until(lambda: graph.probe.reward_arrivals.count(0) >= 2, 'a republished state')
    assert sim.republished >= 1
    assert set(graph.probe.reward) == {0}  # nothing advanced without a command


def test_start_subscribers_holds_the_first_episode_until_they_are_matched(
        graph: Graph) -> None:
    # The state topics are volatile and the events transient local: a subscriber matched after
    # the first publication got the start event alone, and the start state only from a
    # re-publication (a recorder, giving up on it, opened a spurious partial episode).
    sim = graph.start(start_subscribers=2, lockstep_republish_s=0.0)
    assert sim.unmatched_start_topics() == list(arm_sim_node.START_TOPICS)
    deadline = time.monotonic() + 0.5  # the probe (one subscriber) matches within ms
    while time.monotonic() < deadline:
        graph.spin_once()
    assert not sim.core.started and sim.core.latest is None
    assert graph.probe.reward == {} and graph.probe.events == []
    graph.probe.send(action_to_command(0, 0.5))  # a command before episode 1: ignored
    graph.spin_until(lambda: sim.commands_ignored == 1, 'the early command')
    client = graph.probe.reset_client
    graph.spin_until(client.service_is_ready, 'the reset service')
    future = client.call_async(Trigger.Request())
    graph.spin_until(future.done, 'the reset response')
    assert not future.result().success
    assert 'episode 1 has not started yet' in future.result().message

    late = Probe(graph.probe_ctx, 'late_probe')
    graph.probe_exec.add_node(late)
    try:
        # No re-publication (0): both get the first publication of the start state.
        for probe in (graph.probe, late):
            graph.spin_until(lambda p=probe: p.complete(0) and len(p.events) == 1,
                             'the start event and state')
            assert probe.reward[0].vector.y == STATUS_START
            assert probe.events[0]['event'] == 'start' and probe.events[0]['episode'] == 1
        assert sim.core.started and sim.republished == 0
        assert sim.unmatched_start_topics() == []
        assert graph.command(0) == DT_NS
        assert sim.commands_accepted == 1 and sim.commands_ignored == 1
    finally:
        graph.probe_exec.remove_node(late)
        late.destroy_node()


def test_malformed_commands_are_counted_and_the_node_keeps_going(graph: Graph) -> None:
    sim = graph.start(lockstep_republish_s=0.25)
    graph.connect()
    probe = graph.probe
    bad = {
        'non_finite': [float('nan'), 0.0, 0.0, 0.0],
        'wrong_length': [0.5, 0.0, 0.0],
        'not_an_action': [0.5, 0.5, 0.0, 0.0],
        'neutral': [0.0, 0.0, 0.0, 0.0],
    }
    for values in bad.values():
        probe.send(values)
    probe.send([])  # a second wrong_length
    graph.spin_until(lambda: sum(sim.rejects.values()) == 5, 'the rejects to be counted')
    assert sim.rejects == {'wrong_length': 2, 'non_finite': 1, 'neutral': 1, 'not_an_action': 1}
    assert sim.commands_accepted == 0
    assert sim.core.steps == 0
    assert graph.command(7) == DT_NS  # still answers a valid command
    assert sim.commands_accepted == 1
    assert 'wrong_length 2' in sim.summary()


def test_reset_service_starts_a_new_episode(graph: Graph) -> None:
    sim = graph.start(lockstep_republish_s=0.25)
    graph.connect()
    graph.command(0)
    graph.command(0)
    client = graph.probe.reset_client
    graph.spin_until(client.service_is_ready, 'the reset service')
    future = client.call_async(Trigger.Request())
    graph.spin_until(future.done, 'the reset response')
    response = future.result()
    assert response.success, response.message
    assert 'episode 1 ended (reset) after 2 steps; episode 2 started' == response.message
    probe = graph.probe
    graph.spin_until(lambda: len(probe.events) >= 3, 'the reset events')
    assert probe.events[1] == {'event': 'end', 'episode': 1, 'stamp_ns': 2 * DT_NS,
                               'steps': 2, 'return': 2.0, 'reason': 'reset'}
    assert probe.events[2]['event'] == 'start' and probe.events[2]['episode'] == 2
    graph.spin_until(lambda: probe.complete(3 * DT_NS), "episode 2's start state")
    assert probe.reward[3 * DT_NS].vector.y == STATUS_START
    assert sim.core.episode == 2
    assert graph.command(1) == 4 * DT_NS


def test_max_episodes_with_shutdown_when_done_shuts_the_context_down(graph: Graph) -> None:
    sim = graph.start(max_episode_steps=2, max_episodes=1, shutdown_when_done=True,
                      lockstep_republish_s=0.25)
    graph.connect()
    graph.command(3)
    graph.probe.send(action_to_command(3, 0.5))
    graph.spin_until(lambda: not graph.sim_ctx.ok(), 'the sim to shut its context down')
    assert sim.finished.done()
    graph.spin_until(lambda: any(e['event'] == 'end' for e in graph.probe.events),
                     'the end event')
    assert graph.probe.events[-1] == {'event': 'end', 'episode': 1, 'stamp_ns': 2 * DT_NS,
                                      'steps': 2, 'return': 2.0, 'reason': 'time_limit'}
    assert sim.core.done and sim.core.episode == 1


def test_realtime_steps_on_its_own_and_holds_the_last_command(graph: Graph) -> None:
    sim = graph.start(mode='realtime', ball_start='middle')
    probe = graph.probe
    graph.spin_until(lambda: probe.commands.get_subscription_count() > 0, 'discovery')
    graph.spin_until(lambda: len(probe.reward) >= 3, 'states without any command')
    # Zero acceleration until the first command: the arm stays level.
    assert all(max(map(abs, js.velocity)) == 0.0 for js in probe.joint.values())
    probe.send(action_to_command(6, 0.5))  # +accel on joint_5_b, held
    graph.spin_until(lambda: any(js.velocity[4] > 0.011 for js in probe.joint.values()),
                     'the held command to accelerate joint_5_b for a few steps')
    # Reliable state topics: every tick arrives, one dt apart, whatever the wall-clock jitter.
    stamps = sorted(probe.reward)
    assert all(b - a == DT_NS for a, b in zip(stamps, stamps[1:], strict=False))
    assert sim.commands_accepted == 1 and sim.republished == 0


def test_code_task_takes_five_accelerations_and_the_noop(graph: Graph) -> None:
    sim = graph.start(task='code', max_episode_steps=50, lockstep_republish_s=0.25)
    graph.connect()
    probe = graph.probe
    layout = command_layout('code')

    def send_and_wait(values: list[float]) -> int:
        before = probe.latest()
        probe.send(values)
        graph.spin_until(lambda: any(ns > before and probe.complete(ns) for ns in probe.reward),
                         f'the state after command {values}')
        return min(ns for ns in probe.reward if ns > before)

    probe.send(action_to_command(0, 0.5))  # a text command: 4 entries
    graph.spin_until(lambda: sim.rejects['wrong_length'] == 1, 'the 4-entry command refused')
    ns = send_and_wait(action_to_command(8, 0.5, layout=layout))  # +accel on joint_6_t
    js = probe.joint[ns]
    assert list(js.name) == list(JOINT_NAMES)
    assert list(js.velocity) == [0.0, 0.0, 0.0, 0.0, 0.0, 0.005]
    ns = send_and_wait([0.0] * 5)  # the no-op: accepted, one step, the speed kept
    assert ns == 2 * DT_NS and probe.joint[ns].velocity[5] == 0.005
    assert probe.reward[ns].vector.y == STATUS_RUNNING
    assert sim.commands_accepted == 2 and sum(sim.rejects.values()) == 1


# --- parameters ------------------------------------------------------------------------------


def test_shipped_yaml_holds_the_defaults(graph: Graph) -> None:
    sim = arm_sim_node.ArmSimNode(
        context=graph.sim_ctx, cli_args=['--ros-args', '--params-file', str(SHIPPED_YAML)])
    try:
        assert sim.config == SimConfig()
        assert sim.get_parameter('mode').value == 'lockstep'
        assert sim.describe_parameter('max_episode_steps').read_only
        assert sim.describe_parameter('accel_rad_s2').floating_point_range
    finally:
        sim.destroy_node()


def test_params_file_is_applied_by_main(tmp_path: Path) -> None:
    path = tmp_path / 'arm_sim.yaml'
    path.write_text(
        'arm_sim:\n  ros__parameters:\n    mode: realtime\n    ball_start: middle\n'
        '    max_episode_steps: 5\n    max_episodes: 2\n    shutdown_when_done: true\n'
        '    seed: 7\n')
    # Realtime steps without commands, so the run ends by itself: 2 episodes of 5 steps.
    result = run_main('--ros-args', '--params-file', str(path))
    assert result.returncode == 0, result.stderr
    assert 'realtime, ball_start middle, seed 7, max_episode_steps 5, max_episodes 2' in (
        result.stderr)
    assert '2 episodes ended' in result.stderr


@pytest.mark.parametrize(
    ('name', 'value', 'match'),
    [
        ('mode', 'fast', r"parameter mode = 'fast' is invalid"),
        ('accel_rad_s2', 1, r'invalid parameter accel_rad_s2: .*DOUBLE.*decimal point'),
        ('max_episodes', -1, r'invalid parameter max_episodes: .*out of range'),
        ('plate_size_x_m', 0.0, r'invalid parameter: plate_size_x_m'),
        ('task', 'maze', r"parameter task = 'maze' is invalid: expected one of"),
    ],
)
def test_invalid_parameter_is_a_config_error(graph: Graph, name: str, value: object,
                                             match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        graph.start(**{name: value})
    graph.sim = None


def test_invalid_parameter_exits_with_a_clear_message() -> None:
    result = run_main('--ros-args', '-p', 'mode:=fast')
    assert result.returncode == EXIT_CONFIG_ERROR
    assert "arm_sim: error: parameter mode = 'fast' is invalid" in result.stderr
    assert 'Traceback' not in result.stderr


# --- the serialized states -------------------------------------------------------------------


def test_state_bytes_are_those_of_the_filled_messages_on_the_wire() -> None:
    """The node publishes pre-serialized states (StateEncoder): the bytes must be the ones
    Fast DDS sends for the same messages filled field by field, and rosbags must read them."""
    from rclpy.serialization import deserialize_message

    from arm_sim.sim_core import SimCore
    from idrrl_interfaces.cdr import default_typestore

    core = SimCore(SimConfig(seed=5, ball_start='random'))
    outputs = core.begin()
    for action in (0, 3, 5, 6, 1, 7):
        outputs += core.step(action)
    snaps = [o for o in outputs if isinstance(o, arm_sim_node.Snapshot)]
    encoder = arm_sim_node.StateEncoder()
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('wire_probe', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    types = {JOINT_STATES: JointState, BALL_ODOM: Odometry, REWARD: Vector3Stamped,
             CLOCK: ClockMsg}
    wire: dict[str, list[bytes]] = {t: [] for t in types}
    pubs = {}
    try:
        for topic, msg_type in types.items():  # depth 100 for all: /clock's 1 would drop
            pubs[topic] = node.create_publisher(msg_type, topic, 100)
            node.create_subscription(msg_type, topic, wire[topic].append, 100, raw=True)
        for snap in snaps:
            sec, nanosec = divmod(snap.stamp_ns, 10**9)
            js = JointState(name=list(JOINT_NAMES), position=list(snap.joint_positions_rad),
                            velocity=list(snap.joint_velocities_rad_s))
            od = Odometry(child_frame_id=BALL_FRAME)
            od.pose.pose.orientation.w = 1.0
            od.pose.pose.position.x, od.pose.pose.position.y = snap.ball_position_m
            od.twist.twist.linear.x, od.twist.twist.linear.y = snap.ball_velocity_m_s
            rw = Vector3Stamped()
            rw.vector.x, rw.vector.y, rw.vector.z = (snap.reward, float(snap.status),
                                                     float(snap.episode))
            for msg, frame in ((js, BASE_FRAME), (od, PLATE_FRAME), (rw, PLATE_FRAME)):
                msg.header.frame_id = frame
                msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            clock = ClockMsg()
            clock.clock.sec, clock.clock.nanosec = sec, nanosec
            for topic, msg in zip(types, (js, od, rw, clock), strict=True):
                pubs[topic].publish(msg)
        deadline = time.monotonic() + TIMEOUT_S
        while any(len(v) < len(snaps) for v in wire.values()):
            assert time.monotonic() < deadline, {t: len(v) for t, v in wire.items()}
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    ts = default_typestore()
    for k, snap in enumerate(snaps):
        encoded = dict(zip(types, encoder.encode(snap), strict=True))
        for topic in types:
            assert encoded[topic] == wire[topic][k], (topic, k)
            ts.deserialize_cdr(encoded[topic], TOPICS_BY_NAME[topic].type_name)
        js = deserialize_message(encoded[JOINT_STATES], JointState)
        assert list(js.position) == list(snap.joint_positions_rad)
        assert stamp_ns(js.header.stamp) == snap.stamp_ns
