"""The learner node against a fake lockstep simulator (the arm physics behind the contract's
topics), malformed and duplicate messages (on /arm/step and on the three state topics), resume,
--help, and SIGTERM in a real process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from arm_sim.env import ArmBalanceEnv
from arm_sim.node import StateEncoder
from arm_sim.physics import JOINT_NAMES, full_joint_positions, full_joint_velocities
from arm_sim.sim_core import SimConfig, SimCore, Snapshot
from idrrl_interfaces import arm as interfaces
from idrrl_learner import arm_messages
from idrrl_learner import node as learner_node
from idrrl_learner.arm_tasks import arm_task
from idrrl_learner.checkpoint import load_agent
from idrrl_learner.demonstrations import Demonstrations
from idrrl_learner.episode_log import read_episodes
from idrrl_learner.online import OnlineLearner
from idrrl_learner.run_directory import RunDirectory

REPO = Path(__file__).resolve().parents[3]
STEP_NS = 10_000_000
# Small tables: checkpoints of a few hundred kB instead of the arm's ~150 MB.
SMALL_TILES = {'n_tilings': 4, 'intervals': 4, 'memory_size': 4096}


def learner_parameters(runs_root: Path, run_id: str, **extra: Any) -> list[Parameter]:
    values: dict[str, Any] = {'runs_root': str(runs_root), 'run_id': run_id, 'algo': 'idrrl',
                              'demo_episodes': 1, 'seed': 3, 'max_episodes': 3}
    for family in ('q', 'drrl.q', 'idrrl.q'):
        for key, value in SMALL_TILES.items():
            values[f'{family}.tiles.{key}'] = value
    values.update(extra)
    return [Parameter(k, value=v) for k, v in values.items()]


def step_message(stamp_ns: int, episode: float, status: float, reward: float,
                 positions: Any, velocities: Any, ball: Any,
                 label: str = interfaces.STEP_LABEL) -> Float64MultiArray:
    """An /arm/step message (interfaces.STEP_FIELDS order) as a message object."""
    from std_msgs.msg import MultiArrayDimension

    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    msg = Float64MultiArray(data=[float(v) for v in (
        sec, nsec, episode, status, reward, *positions, *velocities, *ball)])
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(msg.data),
                                          stride=len(msg.data))]
    return msg


class FakeArmSim(Node):
    """The contract's lockstep simulator on the arm physics, small enough to read.

    Publishes joint states (joint order shuffled: the learner must map by name), ball odometry
    and reward with one stamp per step, and the same state as one /arm/step message (as a
    message object: rclpy serializes it, not the simulator's template); steps on each command;
    after an episode's end it publishes the terminal state and at once the next episode's
    start. While no command comes it re-publishes the last state with the same stamp (the
    learner must deduplicate).
    """

    def __init__(self, context: Context, *, max_episode_steps: int = 25,
                 restart_clock: bool = False, republish_s: float = 0.4) -> None:
        super().__init__('fake_arm_sim', context=context)
        qos = interfaces.qos_profile(interfaces.STATE_QOS)
        self.pub_joints = self.create_publisher(JointState, interfaces.JOINT_STATES, qos)
        self.pub_ball = self.create_publisher(Odometry, interfaces.BALL_ODOM, qos)
        self.pub_reward = self.create_publisher(Vector3Stamped, interfaces.REWARD, qos)
        self.pub_step = self.create_publisher(Float64MultiArray, interfaces.STEP, qos)
        self.create_subscription(Float64MultiArray, interfaces.COMMANDS, self._on_command,
                                 interfaces.qos_profile(interfaces.COMMAND_QOS))
        self.env = ArmBalanceEnv(max_episode_steps=max_episode_steps)
        self.restart_clock = restart_clock
        self.republish_s = republish_s
        self.order = np.random.default_rng(0).permutation(len(JOINT_NAMES))
        self.episode = 0
        self.stamp = 0
        self.waiting = False
        self.last: tuple[np.ndarray, float, int] | None = None
        self.last_sent = 0.0
        self.started = False
        self.unexpected_commands = 0
        self.bad_commands = 0
        self.steps = 0
        self.republished = 0
        self.episode_lengths: list[int] = []
        self.sent_states: list[np.ndarray] = []  # each new state once (no re-publications)
        self.create_timer(0.05, self._tick)

    def _matched(self) -> bool:
        """The learner's source is matched: /arm/step, or the three state topics."""
        return self.pub_step.get_subscription_count() > 0 or all(
            p.get_subscription_count() > 0
            for p in (self.pub_joints, self.pub_ball, self.pub_reward))

    def _tick(self) -> None:
        if not self.started:
            if self._matched():
                self.started = True
                obs, _ = self.env.reset(seed=5)
                self._send(obs, 0.0, interfaces.STATUS_START)
            return
        if self.waiting and self.last and time.monotonic() - self.last_sent > self.republish_s:
            self.republished += 1
            self._publish(*self.last)

    def _send(self, state: np.ndarray, reward: float, status: int) -> None:
        self.last = (state, reward, status)
        self.sent_states.append(np.array(state))
        self._publish(state, reward, status)
        self.waiting = status in (interfaces.STATUS_START, interfaces.STATUS_RUNNING)

    def _publish(self, state: np.ndarray, reward: float, status: int) -> None:
        self.last_sent = time.monotonic()
        sec, nsec = divmod(self.stamp, 1_000_000_000)
        pos, vel = full_joint_positions(state), full_joint_velocities(state)
        js = JointState()
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
        js.header.frame_id = interfaces.BASE_FRAME
        js.name = [JOINT_NAMES[i] for i in self.order]
        js.position = [float(pos[i]) for i in self.order]
        js.velocity = [float(vel[i]) for i in self.order]
        od = Odometry()
        od.header.stamp = js.header.stamp
        od.header.frame_id = interfaces.PLATE_FRAME
        od.child_frame_id = interfaces.BALL_FRAME
        od.pose.pose.position.x, od.pose.pose.position.y = float(state[8]), float(state[9])
        od.twist.twist.linear.x, od.twist.twist.linear.y = float(state[10]), float(state[11])
        rw = Vector3Stamped()
        rw.header.stamp = js.header.stamp
        rw.header.frame_id = interfaces.PLATE_FRAME
        rw.vector.x, rw.vector.y, rw.vector.z = float(reward), float(status), float(self.episode)
        self.pub_step.publish(step_message(self.stamp, self.episode, status, reward, pos, vel,
                                           state[8:12]))
        self.pub_joints.publish(js)
        self.pub_ball.publish(od)
        self.pub_reward.publish(rw)

    def _on_command(self, msg: Float64MultiArray) -> None:
        if not self.waiting:
            self.unexpected_commands += 1
            return
        acc = np.asarray(msg.data)
        nonzero = np.flatnonzero(acc)
        if acc.shape != (4,) or nonzero.size != 1:
            self.bad_commands += 1
            return
        k = int(nonzero[0])
        action = 2 * k + (0 if acc[k] > 0 else 1)
        obs, reward, terminated, truncated, _ = self.env.step(action)
        self.steps += 1
        self.stamp += STEP_NS
        if not (terminated or truncated):
            self._send(obs, reward, interfaces.STATUS_RUNNING)
            return
        self.episode_lengths.append(self.env.elapsed_steps)
        status = interfaces.STATUS_TERMINATED if terminated else interfaces.STATUS_TRUNCATED
        self._send(obs, reward, status)
        self.episode += 1
        self.stamp = 0 if self.restart_clock else self.stamp + STEP_NS
        obs, _ = self.env.reset()
        self._send(obs, 0.0, interfaces.STATUS_START)


def spin_until(executor: SingleThreadedExecutor, cond: Callable[[], bool],
               timeout_s: float = 15.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        executor.spin_once(timeout_sec=0.02)
    return cond()


def spin_for(executor: SingleThreadedExecutor, duration_s: float) -> None:
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)


def run_learner_against_sim(context: Context, params: list[Parameter],
                            **sim_kw: Any) -> tuple[learner_node.LearnerNode, FakeArmSim]:
    executor = SingleThreadedExecutor(context=context)
    sim = FakeArmSim(context, **sim_kw)
    node = learner_node.LearnerNode(context=context, parameter_overrides=params)
    executor.add_node(sim)
    executor.add_node(node)
    try:
        executor.spin_until_future_complete(node.done, timeout_sec=30.0)
        assert node.done.done(), f'not done: drops {dict(node.drops)}, sim steps {sim.steps}'
    finally:
        node.destroy_node()
        sim.destroy_node()
        executor.shutdown()
    return node, sim


@pytest.mark.parametrize(('source', 'restart_clock'),
                         [('step', False), ('step', True), ('topics', False)],
                         ids=['step-continuous-clock', 'step-clock-per-episode',
                              'topics-continuous-clock'])
def test_learner_completes_episodes_against_a_lockstep_sim(context: Context, tmp_path: Path,
                                                           source: str,
                                                           restart_clock: bool) -> None:
    node, sim = run_learner_against_sim(
        context, learner_parameters(tmp_path, 'r1', state_source=source),
        restart_clock=restart_clock)
    run = RunDirectory.of(tmp_path, 'r1')
    rows = read_episodes(run.episodes_csv)
    assert [int(r['episode']) for r in rows] == [0, 1, 2]
    assert [r['phase'] for r in rows] == ['demo', 'learn', 'learn']
    assert [r['algo'] for r in rows] == ['q', 'idrrl', 'idrrl']
    assert [int(r['steps']) for r in rows] == sim.episode_lengths[:3]
    assert [int(r['source_episode']) for r in rows] == [0, 1, 2]
    for r in rows:
        assert float(r['sim_s']) == pytest.approx((int(r['steps'])) * STEP_NS * 1e-9)
    meta = json.loads(run.sidecar.read_text())
    assert meta['episodes_done'] == 3 and meta['phase'] == 'learn'
    assert load_agent(run.checkpoint).kind == 'idrrl'
    # The demonstrations are the states of episode 0 exactly as the simulator had them: the
    # joints were found by name in the shuffled JointState, the parts matched by stamp.
    demos = Demonstrations.load(run.demonstrations)
    np.testing.assert_array_equal(demos.states, np.stack(sim.sent_states[:len(demos)]))
    assert len(demos) == sim.episode_lengths[0] + 1
    # Every command answered a state the simulator was waiting on: none for terminal states.
    assert sim.unexpected_commands == 0 and sim.bad_commands == 0
    assert node.commands_sent == sim.steps
    # Re-publications only (a part can also repeat if its first copy raced discovery).
    assert set(node.drops) <= {'duplicate_stamp', 'duplicate_part'}


def test_resumed_node_continues_the_run(context: Context, tmp_path: Path) -> None:
    run_learner_against_sim(context, learner_parameters(tmp_path, 'r2', max_episodes=2))
    node, _ = run_learner_against_sim(
        context, learner_parameters(tmp_path, 'r2', max_episodes=4, resume=True))
    rows = read_episodes(RunDirectory.of(tmp_path, 'r2').episodes_csv)
    assert [(int(r['episode']), int(r['segment'])) for r in rows] == [(0, 0), (1, 0), (2, 1),
                                                                      (3, 1)]
    resumed = OnlineLearner.resume(RunDirectory.of(tmp_path, 'r2'))
    assert resumed.episodes_done == 4
    resumed.close()


def test_resume_with_contradicting_parameters_is_refused(context: Context,
                                                         tmp_path: Path) -> None:
    run_learner_against_sim(context, learner_parameters(tmp_path, 'r3', max_episodes=1))
    params = learner_parameters(tmp_path, 'r3', resume=True, **{'idrrl.q.alpha': 0.5})
    with pytest.raises(learner_node.ConfigError, match='idrrl.q.alpha'):
        learner_node.LearnerNode(context=context, parameter_overrides=params)
    with pytest.raises(learner_node.ConfigError, match='already exists'):
        learner_node.LearnerNode(context=context,
                                 parameter_overrides=learner_parameters(tmp_path, 'r3'))


class RoguePublisher(Node):
    """Publishes hand-made messages on the state topics and counts the learner's commands."""

    def __init__(self, context: Context) -> None:
        super().__init__('rogue', context=context)
        qos = interfaces.qos_profile(interfaces.STATE_QOS)
        self.pub_joints = self.create_publisher(JointState, interfaces.JOINT_STATES, qos)
        self.pub_ball = self.create_publisher(Odometry, interfaces.BALL_ODOM, qos)
        self.pub_reward = self.create_publisher(Vector3Stamped, interfaces.REWARD, qos)
        self.commands: list[list[float]] = []
        self.create_subscription(Float64MultiArray, interfaces.COMMANDS,
                                 lambda m: self.commands.append(list(m.data)),
                                 interfaces.qos_profile(interfaces.COMMAND_QOS))

    def joints(self, stamp_ns: int, *, names: list[str] | None = None,
               position: list[float] | None = None) -> None:
        js = JointState()
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        js.name = list(names or reversed(JOINT_NAMES))
        js.position = position if position is not None else [0.01] * len(js.name)
        js.velocity = [0.0] * len(js.name)
        self.pub_joints.publish(js)

    def ball(self, stamp_ns: int, x: float = 0.0) -> None:
        od = Odometry()
        od.header.stamp.sec, od.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        od.pose.pose.position.x = x
        self.pub_ball.publish(od)

    def reward(self, stamp_ns: int, status: float, reward: float = 0.0,
               episode: float = 0.0) -> None:
        rw = Vector3Stamped()
        rw.header.stamp.sec, rw.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        # float(): Jazzy does not check field types, and an int in a float64 field is sent
        # as garbage (the learner would drop it as an unknown status).
        rw.vector.x, rw.vector.y, rw.vector.z = float(reward), float(status), float(episode)
        self.pub_reward.publish(rw)

    def step(self, stamp_ns: int, status: float, reward: float = 0.0) -> None:
        self.joints(stamp_ns)
        self.ball(stamp_ns)
        self.reward(stamp_ns, status, reward)


def test_malformed_messages_are_counted_and_never_commanded(context: Context,
                                                            tmp_path: Path) -> None:
    executor = SingleThreadedExecutor(context=context)
    rogue = RoguePublisher(context)
    node = learner_node.LearnerNode(context=context, parameter_overrides=learner_parameters(
        tmp_path, 'r4', state_source='topics'))
    executor.add_node(rogue)
    executor.add_node(node)
    start, run = interfaces.STATUS_START, interfaces.STATUS_RUNNING
    try:
        assert spin_until(executor, lambda: all(
            p.get_subscription_count() > 0 for p in (rogue.pub_joints, rogue.pub_ball,
                                                     rogue.pub_reward))
            and node._cmd_pub.get_subscription_count() > 0)

        def settle(reason: str, count: int) -> None:
            assert spin_until(executor, lambda: node.drops[reason] >= count), dict(node.drops)
            spin_for(executor, 0.2)  # room for a (wrong) command to arrive

        rogue.joints(1_000, position=[0.0, float('nan'), 0.0, 0.0, 0.0, 0.0])
        rogue.ball(1_000)
        rogue.reward(1_000, start)
        settle('non_finite', 1)
        rogue.joints(2_000, names=['a', 'b', 'c', 'd', 'e', 'f'])
        settle('missing_joint', 1)
        rogue.joints(3_000, names=['joint_2_l'] * 6)
        settle('duplicate_joint', 1)
        rogue.joints(4_000, position=[0.0] * 3)
        settle('joint_lengths', 1)
        rogue.ball(5_000, x=float('inf'))
        rogue.reward(5_000, 7.0)
        rogue.reward(5_001, start, reward=float('nan'))
        rogue.reward(5_002, start, episode=1.5)
        settle('bad_episode', 1)
        assert node.drops['non_finite'] == 3 and node.drops['unknown_status'] == 1
        # Mismatched stamps: three parts that never make one step.
        rogue.joints(6_000)
        rogue.ball(6_001)
        rogue.reward(6_002, start)
        spin_for(executor, 0.3)
        assert rogue.commands == []

        rogue.step(7_000, start)  # a valid start: one command
        assert spin_until(executor, lambda: len(rogue.commands) == 1)
        assert sum(abs(a) > 0 for a in rogue.commands[0]) == 1
        # The older, never completed stamps are dropped now, counted per message: ball and
        # reward of stamp 1000 (its joint state was refused) and the three mismatched parts.
        assert node.drops['incomplete'] == 2 + 3
        rogue.step(7_000, start)  # a re-publication of the same stamp
        settle('duplicate_stamp', 3)
        rogue.step(6_500, run, reward=1.0)  # older than the last used step
        settle('stale', 3)
        rogue.joints(8_000)
        rogue.joints(8_000)
        settle('duplicate_part', 1)
        assert len(rogue.commands) == 1
        assert node.learner is not None and node.learner.total_steps == 0

        rogue.ball(8_000)
        rogue.reward(8_000, run, reward=1.0)  # completes 8000: a learning step and a command
        assert spin_until(executor, lambda: len(rogue.commands) == 2)
        assert node.learner.total_steps == 1
    finally:
        node.destroy_node()
        rogue.destroy_node()
        executor.shutdown()


def test_code_task_learner_runs_the_code_task_sim(context: Context, tmp_path: Path) -> None:
    """task 'code': 9-dim states from the 6-joint messages, 11 commands of 5 accelerations that
    the simulator node with task 'code' (the real one) accepts, the no-op all zero."""
    from arm_sim import task_code
    from arm_sim.node import ArmSimNode
    from arm_sim.sim_core import command_layout, command_to_action

    steps, seed = 20, 4
    executor = SingleThreadedExecutor(context=context)
    sim = ArmSimNode(context=context, parameter_overrides=[
        Parameter('task', value='code'), Parameter('seed', value=seed),
        Parameter('max_episode_steps', value=steps),
        Parameter('lockstep_republish_s', value=0.2)])
    node = learner_node.LearnerNode(context=context, parameter_overrides=learner_parameters(
        tmp_path, 'code1', task='code', max_episodes=3))
    executor.add_node(sim)
    executor.add_node(node)
    try:
        assert node.learner is not None
        assert node.learner.spec.name == 'arm-code' and node.learner.spec.n_states == 9
        assert node.task.layout.fields == task_code.STATE_NAMES
        layout = command_layout('code')
        # The commands are serialized once (CDR bytes): what the simulator receives.
        sent = [list(deserialize_message(raw, Float64MultiArray).data) for raw in node._commands]
        assert len(sent) == 11 and all(len(c) == 5 for c in sent)
        assert [command_to_action(c, 0.5, layout=layout) for c in sent] == list(range(11))
        assert sent[10] == [0.0] * 5  # the no-op
        executor.spin_until_future_complete(node.done, timeout_sec=30.0)
        assert node.done.done(), f'not done: drops {dict(node.drops)}, sim {sim.summary()}'
        accepted, rejects = sim.commands_accepted, sim.rejects
    finally:
        node.destroy_node()
        sim.destroy_node()
        executor.shutdown()
    assert sum(rejects.values()) == 0 and accepted == node.commands_sent > 0
    run = RunDirectory.of(tmp_path, 'code1')
    rows = read_episodes(run.episodes_csv)
    # The ball starts near the middle at rest: 20 steps never drop it (truncated episodes).
    assert [int(r['steps']) for r in rows] == [steps] * 3
    assert json.loads(run.sidecar.read_text())['domain'] == 'arm-code'
    # The demonstration states are the code's 9 observed numbers, as CodeArmEnv has them.
    demos = Demonstrations.load(run.demonstrations)
    assert demos.states.shape == (steps + 1, 9)
    start, _ = task_code.CodeArmEnv(max_episode_steps=steps).reset(seed=seed)
    np.testing.assert_array_equal(demos.states[0], start)
    np.testing.assert_array_equal(demos.states[:, :5][0], 0.0)


def test_task_parameter_is_checked(context: Context, tmp_path: Path) -> None:
    params = learner_parameters(tmp_path, 'bad', task='swimmer')
    with pytest.raises(learner_node.ConfigError,
                       match=r"task = 'swimmer' is invalid: expected one of \('text', 'code'\)"):
        learner_node.LearnerNode(context=context, parameter_overrides=params)


def test_parsers_follow_the_declared_state_fields() -> None:
    layout = arm_task('code').layout
    js = JointState(name=list(reversed(JOINT_NAMES)),
                    position=[6.0, 5.0, 4.0, 3.0, 2.0, 1.0], velocity=[9.0] * 6)
    np.testing.assert_array_equal(arm_messages.parse_joint_state(js, layout),
                                  [2.0, 3.0, 4.0, 5.0, 6.0])  # joint_2_l .. joint_6_t by name
    od = Odometry()
    od.pose.pose.position.x, od.twist.twist.linear.y = 0.1, -0.2
    np.testing.assert_array_equal(arm_messages.parse_ball(od, layout), [0.1, 0.0, 0.0, -0.2])
    np.testing.assert_array_equal(arm_messages.parse_joint_state(js),
                                  [2.0, 3.0, 4.0, 5.0] + [9.0] * 4)  # the text's default
    without_t = JointState(name=list(JOINT_NAMES[:5]), position=[0.0] * 5, velocity=[0.0] * 5)
    arm_messages.parse_joint_state(without_t)  # the text's task needs no joint_6_t
    with pytest.raises(arm_messages.Rejected, match=r"missing_joint: joints \['joint_6_t'\]"):
        arm_messages.parse_joint_state(without_t, layout)


def test_step_assembler_restart_and_buffer_limit() -> None:
    drops: list[tuple[str, int]] = []
    asm = arm_messages.StepAssembler(('a', 'b'), is_restart=lambda parts: parts['b'] == 'start',
                                     on_drop=lambda r, n, d: drops.append((r, n)), max_pending=2)
    assert asm.add('a', 10, 1) is None
    assert asm.add('b', 10, 'run') == (10, {'a': 1, 'b': 'run'})
    for stamp in (20, 30, 40):
        asm.add('a', stamp, 1)
    assert drops == [('incomplete', 1)] and sorted(asm.pending) == [30, 40]
    asm.add('a', 5, 1)
    assert asm.add('b', 5, 'run') is None  # older and not a restart
    assert drops[-2:] == [('incomplete', 1), ('stale', 2)]
    asm.add('a', 0, 1)
    assert asm.add('b', 0, 'start') == (0, {'a': 1, 'b': 'start'})  # a new timeline
    assert asm.pending == {} and asm.last_used == 0


def test_help_lists_parameters_without_initialising_ros(
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc_info:
        learner_node.main(['--help'])
    assert exc_info.value.code == 0
    out = capsys.readouterr().out
    assert 'usage: learner' in out and '--duration-s' in out
    assert 'idrrl.q.alpha (double, default 0.1)' in out
    assert 'idrrl.q.tiles.n_tilings (integer, default 64)' in out
    assert not rclpy.ok()


def test_ros_arguments_pass_through_to_rcl() -> None:
    argv = ['learner', '--duration-s', '2', '--ros-args', '-p', 'algo:=q']
    from rclpy.utilities import remove_ros_args

    args = learner_node.build_parser().parse_args(remove_ros_args(argv)[1:])
    assert args.duration_s == 2.0


def test_sigterm_exits_cleanly_with_the_completed_episodes_on_disk(context: Context,
                                                                   tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(p) for p in sorted((REPO / 'src').iterdir()) if (p / 'package.xml').is_file()]))
    cmd = [sys.executable, '-m', 'idrrl_learner.node', '--ros-args',
           '-p', f'runs_root:={tmp_path}', '-p', 'run_id:=r5', '-p', 'algo:=q', '-p', 'seed:=1']
    for key, value in SMALL_TILES.items():
        cmd += ['-p', f'q.tiles.{key}:={value}']
    executor = SingleThreadedExecutor(context=context)
    sim = FakeArmSim(context, max_episode_steps=15)
    executor.add_node(sim)
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    run = RunDirectory.of(tmp_path, 'r5')

    def two_episodes_on_disk() -> bool:
        return run.episodes_csv.exists() and len(read_episodes(run.episodes_csv)) >= 2

    try:
        assert spin_until(executor, two_episodes_on_disk, timeout_s=20.0), (proc.poll(),
                                                                           sim.steps)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        sim.destroy_node()
        executor.shutdown()
    assert proc.returncode == 0, out
    assert 'episode 0 (learn, q): return' in out
    resumed = OnlineLearner.resume(run)
    rows = read_episodes(run.episodes_csv)
    assert resumed.episodes_done == len(rows) >= 2
    resumed.close()


def test_each_episode_is_published_for_live_plots(context: Context, tmp_path: Path) -> None:
    from std_msgs.msg import Float64MultiArray

    got: list[list[float]] = []
    labels: list[str] = []

    def take(msg: Float64MultiArray) -> None:
        got.append(list(msg.data))
        labels.append(msg.layout.dim[0].label)

    listener = rclpy.create_node('episode_listener', context=context)
    listener.create_subscription(Float64MultiArray, arm_messages.EPISODE_TOPIC, take, 100)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(listener)
    try:
        run_learner_against_sim(context, learner_parameters(tmp_path, 'r9'))
        spin_until(executor, lambda: len(got) >= 3, timeout_s=10.0)
    finally:
        listener.destroy_node()
        executor.shutdown()
    rows = read_episodes(RunDirectory.of(tmp_path, 'r9').episodes_csv)
    assert len(got) == len(rows) == 3
    for data, row in zip(got, rows, strict=True):
        fields = dict(zip(arm_messages.EPISODE_FIELDS, data, strict=True))
        assert fields['episode'] == int(row['episode'])
        assert fields['return'] == pytest.approx(float(row['return']))
        assert fields['steps'] == int(row['steps']) and fields['dim'] == int(row['dim'])
        assert 0.0 <= fields['epsilon'] <= 1.0
    assert labels[0] == ','.join(arm_messages.EPISODE_FIELDS)


# --- /arm/step, the one-message control path ------------------------------------------------
# The simulator's step message carries exactly the numbers of its three state topics, the
# learner's decoder reads the simulator's bytes and any other serialization alike, and a
# malformed step message is counted and never commanded.

def _snapshots(task: str, n: int) -> list[Snapshot]:
    """The states of a short run of the simulator's core: a start, running states and (with a
    2-step limit) truncations and restarts."""
    core = SimCore(SimConfig(task=task, max_episode_steps=2, seed=4))
    out = [o for o in core.begin() if isinstance(o, Snapshot)]
    actions = core.config.command_layout.n_actions
    k = 0
    while len(out) < n:
        out += [o for o in core.step(k % actions) if isinstance(o, Snapshot)]
        k += 1
    return out[:n]


@pytest.mark.parametrize('task', ['text', 'code'])
def test_the_step_message_carries_the_numbers_of_the_three_state_topics(task: str) -> None:
    enc = StateEncoder()
    dec = arm_messages.StepDecoder()
    layout = arm_task(task).layout
    ranges = arm_messages.state_ranges(task, layout)
    index = arm_messages.step_index(layout)
    statuses = set()
    for snap in _snapshots(task, 8):
        js, od, rw = (deserialize_message(raw, cls) for raw, cls in zip(
            enc.encode(snap)[:3], (JointState, Odometry, Vector3Stamped), strict=True))
        want_state = np.concatenate([arm_messages.parse_joint_state(js, layout, ranges),
                                     arm_messages.parse_ball(od, layout, ranges)])
        want_part = arm_messages.parse_reward(rw)
        want_stamp = arm_messages.stamp_ns(js.header)
        raw = enc.encode_step(snap)
        stamp, state, part = arm_messages.parse_step(dec.decode(raw), layout, index, ranges)
        assert stamp == want_stamp == snap.stamp_ns
        np.testing.assert_array_equal(state, want_state)
        assert part == want_part
        statuses.add(part.status)
        # The same message serialized by rclpy (a message object) decodes to the same data.
        msg = deserialize_message(raw, Float64MultiArray)
        assert msg.layout.dim[0].label == interfaces.STEP_LABEL
        assert list(dec.decode(serialize_message(msg))) == list(dec.decode(raw))
    assert statuses >= {interfaces.STATUS_START, interfaces.STATUS_RUNNING,
                        interfaces.STATUS_TRUNCATED}


def test_the_decoder_names_what_is_wrong() -> None:
    dec = arm_messages.StepDecoder()
    layout = arm_task('text').layout
    index = arm_messages.step_index(layout)
    with pytest.raises(arm_messages.Rejected, match='malformed: /arm/step is not a '):
        dec.decode(b'\x00\x01\x00\x00\xff\xff\xff\x7f')
    other = step_message(0, 1, 3, 0.0, [0.0] * 6, [0.0] * 6, [0.0] * 4, label='xyz')
    with pytest.raises(arm_messages.Rejected, match=r"step_layout: .*\['xyz'\]"):
        dec.decode(serialize_message(other))
    short = step_message(0, 1, 3, 0.0, [0.0] * 6, [0.0] * 5, [0.0] * 4)
    with pytest.raises(arm_messages.Rejected, match='malformed: /arm/step holds 20 values'):
        arm_messages.parse_step(dec.decode(serialize_message(short)), layout, index)

    def data(**change: float) -> list[float]:
        values = dict.fromkeys(interfaces.STEP_FIELDS, 0.0)
        values.update({'episode': 1.0, 'status': float(interfaces.STATUS_RUNNING), **change})
        return list(values.values())

    ranges = arm_messages.state_ranges('text', layout)
    for change, reason in (({'stamp_nanosec': 1e9}, 'bad_stamp'),
                           ({'stamp_sec': 0.5}, 'bad_stamp'),
                           ({'stamp_sec': float('nan')}, 'bad_stamp'),
                           ({'status': 9.0}, 'unknown_status'),
                           ({'reward': float('inf')}, 'non_finite'),
                           ({'episode': -1.0}, 'bad_episode'),
                           ({'joint_3_u_rad': 1e308}, 'out_of_range'),
                           ({'ball_vy_m_s': float('nan')}, 'non_finite')):
        with pytest.raises(arm_messages.Rejected) as err:
            arm_messages.parse_step(data(**change), layout, index, ranges)
        assert err.value.reason == reason, (change, err.value)
    # Joints the layout does not read may hold anything finite or not (joint_1_s, joint_6_t).
    stamp, state, _ = arm_messages.parse_step(data(stamp_sec=2.0, stamp_nanosec=5.0,
                                                   joint_1_s_rad=1e300), layout, index, ranges)
    assert stamp == 2_000_000_005 and state.shape == (12,)


class RogueStep(Node):
    """Publishes hand-made /arm/step messages and counts the learner's commands."""

    def __init__(self, context: Context) -> None:
        super().__init__('rogue_step', context=context)
        self.pub = self.create_publisher(Float64MultiArray, interfaces.STEP,
                                         interfaces.qos_profile(interfaces.STEP_TOPIC.qos))
        self.commands: list[list[float]] = []
        self.create_subscription(Float64MultiArray, interfaces.COMMANDS,
                                 lambda m: self.commands.append(list(m.data)),
                                 interfaces.qos_profile(interfaces.COMMAND_QOS))

    def step(self, stamp_ns: int, status: float, reward: float = 0.0, **kw: Any) -> None:
        values = {'positions': [0.01] * 6, 'velocities': [0.0] * 6, 'ball': [0.0] * 4}
        label = kw.pop('label', interfaces.STEP_LABEL)
        values.update(kw)
        self.pub.publish(step_message(stamp_ns, 0.0, status, reward, label=label,
                                            **values))


def test_malformed_step_messages_are_counted_and_never_commanded(context: Context,
                                                                 tmp_path: Path) -> None:
    executor = SingleThreadedExecutor(context=context)
    rogue = RogueStep(context)
    node = learner_node.LearnerNode(
        context=context, parameter_overrides=learner_parameters(tmp_path, 's1'))
    executor.add_node(rogue)
    executor.add_node(node)
    start, run = interfaces.STATUS_START, interfaces.STATUS_RUNNING
    try:
        assert spin_until(executor, lambda: rogue.pub.get_subscription_count() > 0
                                and node._cmd_pub.get_subscription_count() > 0)

        def settle(reason: str, count: int) -> None:
            assert spin_until(executor, lambda: node.drops[reason] >= count), dict(
                node.drops)
            spin_for(executor, 0.2)  # room for a (wrong) command to arrive

        rogue.step(1_000, start, positions=[0.0, float('nan')] + [0.0] * 4)
        settle('non_finite', 1)
        rogue.step(2_000, start, positions=[0.0, 1e308] + [0.0] * 4)
        settle('out_of_range', 1)
        rogue.step(3_000, 7.0)
        settle('unknown_status', 1)
        rogue.step(4_000, start, velocities=[0.0] * 5)
        settle('malformed', 1)
        rogue.step(5_000, start, label='joint_states')
        settle('step_layout', 1)
        assert rogue.commands == [] and node.states_taken == 0

        rogue.step(7_000, start)  # a valid start: one command
        assert spin_until(executor, lambda: len(rogue.commands) == 1)
        assert sum(abs(a) > 0 for a in rogue.commands[0]) == 1
        rogue.step(7_000, start)  # the lockstep re-publication of the same stamp
        settle('duplicate_stamp', 1)
        rogue.step(6_500, run, reward=1.0)  # older than the last used step
        settle('stale', 1)
        assert len(rogue.commands) == 1
        assert node.learner is not None and node.learner.total_steps == 0
        rogue.step(8_000, run, reward=1.0)  # a learning step and a command
        assert spin_until(executor, lambda: len(rogue.commands) == 2)
        assert node.learner.total_steps == 1 and node.states_taken == 2
    finally:
        node.destroy_node()
        rogue.destroy_node()
        executor.shutdown()


def test_a_learner_without_its_source_says_which_parameter_to_set(context: Context,
                                                                  tmp_path: Path) -> None:
    executor = SingleThreadedExecutor(context=context)
    topics_only = RoguePublisher(context)
    node = learner_node.LearnerNode(
        context=context, parameter_overrides=learner_parameters(tmp_path, 's2'))
    executor.add_node(topics_only)
    executor.add_node(node)
    try:
        assert spin_until(
            executor, lambda: node.count_publishers(interfaces.JOINT_STATES) > 0)
        text = node._check_source()
        assert text is not None and 'set state_source:=topics' in text
        topics_only.step(1_000, interfaces.STATUS_START)
        spin_for(executor, 0.3)
        assert node.states_taken == 0 and topics_only.commands == []  # nothing taken
    finally:
        node.destroy_node()
        topics_only.destroy_node()
        executor.shutdown()
