"""The ``arm_sim`` ROS 2 node: the ball-balancing arm simulator on the graph's topics.

All decisions (episodes, stamps, command validation, event JSON) are made by the ROS-free
:class:`arm_sim.sim_core.SimCore`; this module only turns its output into messages and
messages into its input. Topic names, types, QoS and frames are those of
:mod:`arm_sim.interfaces`.

Publishes, for every state (all with the same ``header.stamp`` = sim time):

* ``/joint_states`` (sensor_msgs/JointState, frame ``base_link``): all 6 joints, name,
  position (rad) and velocity (rad/s); ``effort`` empty.
* ``/ball/odom`` (nav_msgs/Odometry, frame ``plate``, child ``ball``): ball x/y (m) in
  ``pose.pose.position``, vx/vy (m/s) in ``twist.twist.linear``; orientation identity,
  covariances 0.
* ``/reward`` (geometry_msgs/Vector3Stamped, frame ``plate``): ``vector.x`` reward of the step
  that led to the state (0 at an episode start), ``vector.y`` status (``STATUS_*``),
  ``vector.z`` episode number (from 1).
* ``/clock`` (rosgraph_msgs/Clock) with the same time, unless ``publish_clock`` is false.

and ``/episode/events`` (std_msgs/String, JSON, transient local) when an episode starts or
ends. Sim time starts at 0 and advances by 0.01 s per step and per episode change, so stamps
strictly increase over a run. After a terminal (ball fell) or truncated (time limit) state the
node publishes the end event, then at once the next episode's start event and its start state
(status START), until ``max_episodes`` episodes have ended; then it publishes the end event and
idles, or with ``shutdown_when_done`` shuts down its context (the process exits 0).

Subscribes to ``/acceleration_controller/commands`` (std_msgs/Float64MultiArray): 4 joint
accelerations that must be one of the 8 actions (exactly one entry +-``accel_rad_s2``, within
1e-9, the others 0). Everything else is dropped and counted per reason (``wrong_length``,
``non_finite``, ``neutral``, ``not_an_action``; :attr:`ArmSimNode.rejects`) with a warning at
most every 5 s per reason. The all-zero command is refused: the thesis has no neutral action.

Modes (parameter ``mode``):

* ``lockstep`` (default): every valid command advances the sim by exactly one step and the new
  state is published; between commands the sim waits. If no command comes for
  ``lockstep_republish_s`` (default 1 s), the latest state is published again *with the same
  stamp*, so that a learner that subscribed late gets going. Subscribers must therefore
  deduplicate states by stamp, and a learner must answer each stamp once. A learner must not
  send a command for a terminal or truncated state: the next episode's start state follows by
  itself, and a command would be applied to it.
* ``realtime``: a 100 Hz steady-clock timer advances the sim one step per tick, holding the last
  valid command. Until the first command of an episode it holds zero acceleration (the arm
  stays still; this is not one of the 8 actions). A late tick is not caught up: sim time then
  falls behind wall time, it never skips.

Service ``/arm_sim/reset`` (std_srvs/Trigger): ends the current episode (reason ``reset``; no
state carries a terminal status for it) and starts the next; fails (``success`` false) once
``max_episodes`` is reached.

Parameters are those of :class:`arm_sim.sim_core.SimConfig` (read-only: read at start; load
them with ``--ros-args --params-file config/arm_sim.yaml`` or ``-p name:=value``). An invalid
value stops the node at start with a message naming the parameter, exit status 2.

Run it with ``ros2 run arm_sim arm_sim`` (apt install) or through the installed script
``install/arm_sim/lib/arm_sim/arm_sim``; ROS arguments go after ``--ros-args`` as usual.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from arm_sim.interfaces import (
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
    TOPICS_BY_NAME,
    qos_profile,
)
from arm_sim.physics import JOINT_NAMES
from arm_sim.sim_core import (
    MODES,
    CommandRejected,
    EpisodeEvent,
    Output,
    RejectCounter,
    SimConfig,
    SimCore,
    Snapshot,
    command_to_action,
    stamp_parts,
)
from idrrl_common.errors import ConfigError
from idrrl_common.spin import spin_until_shutdown

NODE_NAME = 'arm_sim'
EXIT_CONFIG_ERROR = 2
REJECT_LOG_INTERVAL_S = 5.0
# How long a node that is done waits for subscribers to acknowledge its last messages before
# it shuts its context down (reliable QoS: otherwise the final end event could be lost).
SHUTDOWN_ACK_TIMEOUT_S = 2.0
_STRING_CHOICES = {'mode': MODES}


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError as err:
        msg = f'expected a number of seconds, got {text!r}'
        raise argparse.ArgumentTypeError(msg) from err
    if not math.isfinite(value) or value <= 0.0:
        msg = f'expected a finite number of seconds > 0, got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=NODE_NAME,
        description=(
            'Ball-balancing arm simulator node: publishes /joint_states, /ball/odom, /reward, '
            '/clock and /episode/events, takes /acceleration_controller/commands, serves '
            '/arm_sim/reset. Parameters (mode, ball_start, seed, max_episode_steps, '
            'max_episodes, ...) go after --ros-args, e.g. '
            '--ros-args --params-file config/arm_sim.yaml or -p mode:=realtime.'
        ),
    )
    parser.add_argument(
        '--duration-s',
        type=_positive_seconds,
        default=None,
        metavar='SECONDS',
        help='shut down after this many seconds of wall time (default: run until interrupted)',
    )
    return parser


def _ros_default(value: Any) -> Any:
    # ROS array parameters are lists; the config keeps tuples.
    return list(value) if isinstance(value, tuple) else value


def parameter_descriptor(f: dataclasses.Field[Any], default: Any) -> ParameterDescriptor:
    """The read-only descriptor of one SimConfig field: description and range."""
    descriptor = ParameterDescriptor(description=f.metadata['help'], read_only=True)
    low, high = f.metadata.get('range', (None, None))
    if low is not None and high is not None and not isinstance(default, bool):
        if isinstance(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                     step=1)]
        elif isinstance(default, float):
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    if f.name in _STRING_CHOICES:
        descriptor.additional_constraints = 'one of ' + ', '.join(_STRING_CHOICES[f.name])
    return descriptor


class ArmSimNode(Node):
    """The simulator node (see the module docstring).

    Diagnostics for tests and the shutdown log: :attr:`rejects` (count per reject reason),
    :attr:`commands_accepted`, :attr:`commands_ignored` (valid commands after the run was
    done), :attr:`republished` (lockstep re-publications), :attr:`core` (the SimCore) and
    :attr:`finished` (a future that completes when ``max_episodes`` is reached).

    Raises:
        ConfigError: a parameter has a wrong type or an invalid value (the message names it).
    """

    def __init__(self, *, context: Context | None = None,
                 parameter_overrides: list[Parameter] | None = None,
                 cli_args: list[str] | None = None) -> None:
        super().__init__(NODE_NAME, context=context, parameter_overrides=parameter_overrides,
                         cli_args=cli_args)
        try:
            self.config = self._read_config()
        except ConfigError:
            super().destroy_node()
            raise
        self.core = SimCore(self.config)
        self._rejects = RejectCounter(REJECT_LOG_INTERVAL_S)
        self.commands_accepted = 0
        self.commands_ignored = 0
        self.republished = 0
        self.finished = Future()
        self._destroyed = False
        self._held_action: int | None = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._shutdown_timer: Any = None

        def qos(topic: str) -> Any:
            return qos_profile(TOPICS_BY_NAME[topic].qos)

        self._joint_pub = self.create_publisher(JointState, JOINT_STATES, qos(JOINT_STATES))
        self._odom_pub = self.create_publisher(Odometry, BALL_ODOM, qos(BALL_ODOM))
        self._reward_pub = self.create_publisher(Vector3Stamped, REWARD, qos(REWARD))
        self._events_pub = self.create_publisher(String, EPISODE_EVENTS, qos(EPISODE_EVENTS))
        self._clock_pub = (self.create_publisher(ClockMsg, CLOCK, qos(CLOCK))
                           if self.config.publish_clock else None)
        self._command_sub = self.create_subscription(
            Float64MultiArray, COMMANDS, self._on_command, qos(COMMANDS))
        self._reset_srv = self.create_service(Trigger, RESET_SERVICE, self._on_reset)

        # The messages are reused: publish() serialises at once, and the republish timer sends
        # exactly the latest state again.
        self._joint_msg = JointState()
        self._joint_msg.header.frame_id = BASE_FRAME
        self._joint_msg.name = list(JOINT_NAMES)
        self._odom_msg = Odometry()
        self._odom_msg.header.frame_id = PLATE_FRAME
        self._odom_msg.child_frame_id = BALL_FRAME
        self._odom_msg.pose.pose.orientation.w = 1.0
        self._reward_msg = Vector3Stamped()
        self._reward_msg.header.frame_id = PLATE_FRAME
        self._clock_msg = ClockMsg()

        # Steady-clock timers: with use_sim_time a ROS-time timer would wait for the /clock
        # this node itself publishes.
        self._tick_timer = None
        self._republish_timer = None
        if self.config.mode == 'realtime':
            self._tick_timer = self.create_timer(self.core.params.dt_s, self._on_tick,
                                                 clock=self._steady)
        elif self.config.lockstep_republish_s > 0.0:
            self._republish_timer = self.create_timer(
                self.config.lockstep_republish_s, self._on_republish, clock=self._steady)

        c = self.config
        self.get_logger().info(
            f'{c.mode}, ball_start {c.ball_start}, seed {c.seed}, max_episode_steps '
            f'{c.max_episode_steps}, max_episodes {c.max_episodes or "unlimited"}; commands on '
            f'{COMMANDS}')
        self._publish(self.core.begin())

    # --- parameters ---------------------------------------------------------------------

    def _read_config(self) -> SimConfig:
        defaults = SimConfig()
        values: dict[str, Any] = {}
        for f in dataclasses.fields(SimConfig):
            default = getattr(defaults, f.name)
            try:
                param = self.declare_parameter(f.name, _ros_default(default),
                                               parameter_descriptor(f, default))
            except InvalidParameterTypeException as err:
                hint = (' (write floating-point values with a decimal point, e.g. 1.0)'
                        if isinstance(default, float | tuple) else '')
                msg = f'invalid parameter {f.name}: {err}{hint}'
                raise ConfigError(msg) from err
            except ParameterException as err:
                msg = f'invalid parameter {f.name}: {err}'
                raise ConfigError(msg) from err
            value = param.value
            values[f.name] = tuple(value) if isinstance(default, tuple) else value
        # A misspelt name in a params file would otherwise be ignored without a word. Only a
        # warning: a '/**' section may carry parameters meant for other nodes.
        known = set(SimConfig.parameter_names()) | {'use_sim_time'}
        unknown = sorted(set(getattr(self, '_parameter_overrides', {})) - known)
        if unknown:
            self.get_logger().warning(
                f'ignoring unknown parameters {unknown}; known: {sorted(known)}')
        return SimConfig(**values)

    # --- publishing -----------------------------------------------------------------------

    def _publish(self, outputs: Sequence[Output]) -> None:
        new_state = False
        for item in outputs:
            if isinstance(item, EpisodeEvent):
                self._events_pub.publish(String(data=item.to_json()))
                if item.event == 'start':
                    # A command chosen for the previous episode says nothing about this one.
                    self._held_action = None
                else:
                    self.get_logger().info(
                        f'episode {item.episode} ended ({item.reason}) after {item.steps} '
                        f'steps, return {item.return_:g}', throttle_duration_sec=1.0)
            else:
                self._fill(item)
                self._publish_state()
                new_state = True
        if new_state and self._republish_timer is not None:
            self._republish_timer.reset()  # republish only after a quiet lockstep_republish_s
        if self.core.done and not self.finished.done():
            self._on_done()

    def _fill(self, snap: Snapshot) -> None:
        sec, nanosec = stamp_parts(snap.stamp_ns)
        stamp = Time(sec=sec, nanosec=nanosec)
        js = self._joint_msg
        js.header.stamp = stamp
        js.position = list(snap.joint_positions_rad)
        js.velocity = list(snap.joint_velocities_rad_s)
        od = self._odom_msg
        od.header.stamp = stamp
        od.pose.pose.position.x, od.pose.pose.position.y = snap.ball_position_m
        od.twist.twist.linear.x, od.twist.twist.linear.y = snap.ball_velocity_m_s
        rw = self._reward_msg
        rw.header.stamp = stamp
        rw.vector.x = snap.reward
        rw.vector.y = float(snap.status)
        rw.vector.z = float(snap.episode)
        self._clock_msg.clock = stamp

    def _publish_state(self) -> None:
        # /clock first, so that a use_sim_time subscriber's clock has reached the stamp.
        if self._clock_pub is not None:
            self._clock_pub.publish(self._clock_msg)
        self._joint_pub.publish(self._joint_msg)
        self._odom_pub.publish(self._odom_msg)
        self._reward_pub.publish(self._reward_msg)

    # --- callbacks ------------------------------------------------------------------------

    def _on_command(self, msg: Float64MultiArray) -> None:
        try:
            action = command_to_action(msg.data, self.config.accel_rad_s2)
        except CommandRejected as err:
            if self._rejects.record(err.reason, time.monotonic()):
                self.get_logger().warning(
                    f'dropped a command ({err.reason}, {self._rejects.counts[err.reason]} so '
                    f'far): {err}')
            return
        if self.core.done:
            self.commands_ignored += 1
            return
        self.commands_accepted += 1
        if self.config.mode == 'lockstep':
            self._publish(self.core.step(action))
        else:
            self._held_action = action

    def _on_tick(self) -> None:
        if not self.core.done:
            self._publish(self.core.step(self._held_action))

    def _on_republish(self) -> None:
        if self.core.done or self.core.latest is None:
            return
        self.republished += 1
        self.get_logger().info(
            f'no command for {self.config.lockstep_republish_s:g} s: publishing the state of '
            f'stamp {self.core.latest.stamp_ns} ns again', throttle_duration_sec=10.0)
        self._publish_state()

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        if self.core.done:
            response.success = False
            response.message = (f'max_episodes = {self.config.max_episodes} episodes have '
                                'ended; there is no episode to reset')
            return response
        ended, steps = self.core.episode, self.core.steps
        self._publish(self.core.reset())
        response.success = True
        response.message = f'episode {ended} ended (reset) after {steps} steps; ' + (
            'max_episodes reached' if self.core.done
            else f'episode {self.core.episode} started')
        return response

    def _on_done(self) -> None:
        for timer in (self._tick_timer, self._republish_timer):
            if timer is not None:
                timer.cancel()
        self.get_logger().info(
            f'max_episodes = {self.config.max_episodes} episodes ended'
            + ('; shutting down' if self.config.shutdown_when_done else '; idling'))
        self.finished.set_result(True)
        if self.config.shutdown_when_done:
            # From a timer, not from inside the callback that published the last messages.
            self._shutdown_timer = self.create_timer(0.01, self._shutdown, clock=self._steady)

    def _shutdown(self) -> None:
        self._shutdown_timer.cancel()
        timeout = Duration(seconds=SHUTDOWN_ACK_TIMEOUT_S)
        for pub in (self._joint_pub, self._odom_pub, self._reward_pub, self._events_pub):
            pub.wait_for_all_acked(timeout)
        self.context.try_shutdown()

    # --- diagnostics ----------------------------------------------------------------------

    @property
    def rejects(self) -> dict[str, int]:
        """Dropped commands per reason (a copy), keys REJECT_REASONS."""
        return dict(self._rejects.counts)

    def summary(self) -> str:
        return (f'{self.core.episodes_ended} episodes ended; commands: {self.commands_accepted} '
                f'accepted, {self._rejects.total} rejected ({self._rejects.summary()}), '
                f'{self.commands_ignored} ignored after the end; {self.republished} '
                'republished states')

    def stop_after(self, duration_s: float) -> Future:
        """Return a future that completes after ``duration_s`` seconds of wall time.

        The timer uses the steady clock on purpose: with ``use_sim_time`` a ROS-time timer
        would wait for the /clock of a sim that may be waiting for commands.
        """
        done = Future()

        def _expire() -> None:
            timer.cancel()
            self.get_logger().info(f'--duration-s {duration_s:g} elapsed, shutting down')
            done.set_result(True)

        timer = self.create_timer(duration_s, _expire, clock=self._steady)
        return done

    def destroy_node(self) -> None:
        if not self._destroyed:
            self._destroyed = True
            self.get_logger().info(self.summary())
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; ``argv`` excludes the program name (like argparse).

    Returns 0 after a normal end (interrupt, ``--duration-s``, ``shutdown_when_done``) and
    EXIT_CONFIG_ERROR (2) when the ROS arguments or a parameter are invalid.
    """
    full_argv = [sys.argv[0], *(sys.argv[1:] if argv is None else argv)]
    # argparse must not see the ROS arguments (--ros-args -r ... -p ...): rcl parses them.
    args = build_parser().parse_args(remove_ros_args(full_argv)[1:])

    try:
        rclpy.init(args=full_argv)
    except RuntimeError as err:  # rcl's RCLError, e.g. a --params-file that is not valid YAML
        print(f'{NODE_NAME}: error: {err}', file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        node = ArmSimNode()
    except ConfigError as err:
        print(f'{NODE_NAME}: error: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_CONFIG_ERROR
    try:
        spin_until_shutdown(
            node, None if args.duration_s is None else node.stop_after(args.duration_s))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
