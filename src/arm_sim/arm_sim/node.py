"""The ``arm_sim`` ROS 2 node: the ball-balancing arm simulator on the graph's topics.

All decisions (episodes, stamps, command validation, event JSON) are made by the ROS-free
:class:`arm_sim.sim_core.SimCore`; this module only turns its output into messages and
messages into its input. Topic names, types, QoS and frames are those of
:mod:`idrrl_interfaces.arm`.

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
* ``/arm/step`` (std_msgs/Float64MultiArray, :data:`idrrl_interfaces.arm.STEP_FIELDS`): the same
  state in one message, published right after /reward and before /clock, /joint_states and
  /ball/odom (a learner in lockstep answers it while the node publishes those), unless
  ``publish_step`` is false.
* ``/arm/markers`` (visualization_msgs/MarkerArray, frame ``markers_frame_id``, default
  ``world``), unless ``publish_markers`` is false: the arm's links and joints, the plate and
  the ball (:mod:`arm_sim.markers`), for RViz and Foxglove, every marker stamped like the
  state. Only for every ``markers_every_n_steps``-th state of an episode (default 5: 20 per s of
  sim time), its start state included, and for its last state whatever its step (sent before
  the end event, also after a reset), so that every bag shows how its episode ended and a
  recorder's end-of-episode wait (which waits for each stamped topic to reach the end stamp)
  never waits for a state that gets no markers. A lockstep re-publication repeats them when
  the state had them.

and ``/episode/events`` (std_msgs/String, JSON, transient local) when an episode starts or
ends. Sim time starts at 0 and advances by 0.01 s per step and per episode change, so stamps
strictly increase over a run. After a terminal (ball fell) or truncated (time limit) state the
node publishes the end event, then at once the next episode's start event and its start state
(status START), until ``max_episodes`` episodes have ended; then it publishes the end event and
idles, or with ``shutdown_when_done`` shuts down its context (the process exits 0).

The first episode starts when the node is up, or, with ``start_subscribers`` N > 0, once at
least N subscriptions are matched on each of /joint_states, /ball/odom, /reward and
/episode/events (:data:`START_TOPICS`; the node logs that it waits, and warns every
``START_WAIT_LOG_S``), and then, while markers are published, at most ``MARKERS_START_WAIT_S``
(2 s) more until as many are matched on /arm/markers (a recorder's subscription there matches
within milliseconds of its others; one that does not record the markers does not hold the start
for longer). The state topics are volatile: a subscriber matched after the first publication
misses the start state and gets it only from a lockstep re-publication (or never, in realtime),
while the transient-local start event reaches it at once: a recorder then waits for a start
state that comes seconds later, if at all, and once its wait runs out opens a spurious partial
episode for the event.
idrrl-bringup starts the recorder first and sets ``start_subscribers`` 1, so that the recorder
gets the first episode's start event and start state as they are published.

Subscribes to ``/acceleration_controller/commands`` (std_msgs/Float64MultiArray): 4 joint
accelerations (``joint_2_l .. joint_5_b``) that must be one of the 8 actions (exactly one entry
+-``accel_rad_s2``, within 1e-9, the others 0). Everything else is dropped and counted per
reason (``wrong_length``, ``non_finite``, ``neutral``, ``not_an_action``;
:attr:`ArmSimNode.rejects`) with a warning at most every 5 s per reason. The all-zero command
is refused: the thesis has no neutral action. A valid command before the first episode started
or after the last one ended is ignored (counted).

Parameter ``task`` selects the physics (:mod:`arm_sim.sim_core`, section Tasks): ``text`` (the
default, above) or ``code``, the task as the thesis author's code poses it
(:mod:`arm_sim.task_code`). With ``code`` the node publishes the same messages (``joint_1_s``
stays at 0), and a command holds 5 accelerations (``joint_2_l .. joint_6_t``): one entry
+-``accel_rad_s2`` is one of the 10 joint actions, and the all-zero command is the no-op (action
10), accepted; with ``noop:=false`` it is refused as ``neutral``. Commands of 4 entries are then
``wrong_length``.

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
``max_episodes`` is reached, and before the first episode started.

Parameters are those of :class:`arm_sim.sim_core.SimConfig` (read-only: read at start; load
them with ``--ros-args --params-file config/arm_sim.yaml`` or ``-p name:=value``). Those of the
markers:

=========================  ======  =========  ================================================
name                       type    default    meaning
=========================  ======  =========  ================================================
``publish_markers``        bool    true       publish ``/arm/markers``
``markers_every_n_steps``  int     5          every N-th state of an episode (and its last)
``markers_frame_id``       string  ``world``  the markers' fixed frame (no /tf is published)
=========================  ======  =========  ================================================
 An invalid
value stops the node at start with a message naming the parameter, exit status 2; so does a
parameter name the node does not declare (a typo: the message says what it may have meant).
A resumed run starts at ``first_episode`` and continues the run's sequence of start states
(:class:`arm_sim.sim_core.SimConfig`).

Speed and loss (docs/performance.md). The node is spun by rclpy's EventsExecutor (parameter
``executor``, :mod:`idrrl_common.runtime`), and each state is serialized once into ready CDR bytes
(:class:`StateEncoder`) instead of filling four message objects that rclpy converts per
publish. The state topics are KEEP_ALL: when a reliable subscriber (the recorder under load)
is so far behind that a writer's history is full, the publish waits for it
(:func:`idrrl_common.runtime.publish_reliably`; counted in :attr:`ArmSimNode.publish_retries`), so
the lockstep loop slows down instead of the subscriber losing messages. /episode/events is
KEEP_LAST 100 (transient local): after every ``EVENTS_ACK_WINDOW`` (50) events the node waits
until all of them are acknowledged, so none is ever overwritten unacknowledged.

Shutdown. SIGINT and SIGTERM are handled by :func:`main` itself
(:class:`idrrl_common.runtime.StopSignals`): the node stops stepping, waits (at most
``SHUTDOWN_ACK_TIMEOUT_S``, 10 s) until every reliable subscriber has acknowledged what it
published, then exits 0; a second signal exits at once. ``shutdown_when_done`` and
``--duration-s`` wait the same way.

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

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from arm_sim.markers import MarkerEncoder, MarkerStyle, arm_scene, markers_due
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
from idrrl_common.cli import ArgumentParser, positive_seconds
from idrrl_common.errors import ConfigError
from idrrl_common.params import EXECUTORS
from idrrl_common.readiness import PUBLISHING, STOPPING, notify
from idrrl_common.ros_params import ParamSpec, declare_all, specs_from_dataclass
from idrrl_common.runtime import publish_reliably, run_node, spin_node, wait_for_acks
from idrrl_interfaces.arm import (
    BALL_FRAME,
    BALL_ODOM,
    BASE_FRAME,
    CLOCK,
    COMMANDS,
    EPISODE_EVENTS,
    EVENTS_QOS,
    JOINT_STATES,
    MARKERS,
    PLATE_FRAME,
    RESET_SERVICE,
    REWARD,
    STEP,
    STEP_FIELDS,
    STEP_LABEL,
    STEP_TOPIC,
    TOPICS_BY_NAME,
    qos_profile,
)
from idrrl_interfaces.arm_description import JOINT_NAMES, TASKS
from idrrl_interfaces.cdr import CdrTemplate, default_typestore, float64_multiarray_cdr

NODE_NAME = 'arm_sim'
REJECT_LOG_INTERVAL_S = 5.0
# How long a node that is done waits for subscribers to acknowledge its last messages before
# it shuts its context down (reliable QoS: otherwise the final end event could be lost, and a
# recorder that lags behind would lose the tail the writers still hold). Below bringup's
# patience with a node that announced its end (FINISH_TIMEOUT_S, 15 s).
SHUTDOWN_ACK_TIMEOUT_S = 10.0
# /episode/events is KEEP_LAST (transient local: a KEEP_ALL history would hand every event of
# the run to a late joiner), so a writer that got more than its depth ahead of a slow reader
# would overwrite events not yet acknowledged. After this many events the node waits until
# every reliable subscriber has acknowledged all of them: at most this many are ever unacked.
EVENTS_ACK_WINDOW = EVENTS_QOS.depth // 2
EVENTS_ACK_POLL_S = 1.0
BLOCKED_LOG_INTERVAL_S = 5.0
# start_subscribers: the topics whose matched subscriptions are counted (the reliable ones of a
# state and its events; /clock is best effort and may drop anyway), how often, and how often
# the node says that it still waits.
START_TOPICS = (JOINT_STATES, BALL_ODOM, REWARD, EPISODE_EVENTS)
START_POLL_S = 0.02
START_WAIT_LOG_S = 5.0
# After START_TOPICS are matched: how long the first episode waits for /arm/markers too.
MARKERS_START_WAIT_S = 2.0
_STRING_CHOICES = {'task': TASKS, 'mode': MODES, 'executor': EXECUTORS}


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=NODE_NAME,
        description=(
            'Ball-balancing arm simulator node: publishes /joint_states, /ball/odom, /reward, '
            '/clock, /episode/events and /arm/markers (the arm for RViz and Foxglove), takes '
            '/acceleration_controller/commands, serves '
            '/arm_sim/reset. Parameters (task, mode, ball_start, seed, max_episode_steps, '
            'max_episodes, ...) go after --ros-args, e.g. '
            '--ros-args --params-file config/arm_sim.yaml or -p mode:=realtime.'
        ),
    )
    parser.add_argument(
        '--duration-s',
        type=positive_seconds,
        default=None,
        metavar='SECONDS',
        help='shut down after this many seconds of wall time (default: run until interrupted)',
    )
    return parser


def parameter_specs() -> tuple[ParamSpec, ...]:
    """SimConfig's fields as read-only parameters (descriptions and ranges from the fields'
    metadata); ``task``, ``mode`` and ``executor`` name their choices."""
    return tuple(
        dataclasses.replace(spec, constraints='one of ' + ', '.join(_STRING_CHOICES[spec.name]))
        if spec.name in _STRING_CHOICES else spec for spec in specs_from_dataclass(SimConfig))


# Marker values that the serialized template messages contain exactly once (checked).
_SEC_MARK, _NSEC_MARK = 0x5A5A5A5A, 0x2B2B2B2B
_DOUBLE_MARKS = tuple(-1.2345678901234567e-299 * (k + 2) for k in range(24))


class _StateTemplate:
    """One state message serialized once with the stamp ``(_SEC_MARK, _NSEC_MARK)`` and, for
    each run of contiguous doubles that changes, the marker values of ``runs``
    (:class:`~idrrl_interfaces.cdr.CdrTemplate` finds where they are)."""

    def __init__(self, raw: bytes, runs: Sequence[Sequence[float]]) -> None:
        cdr = CdrTemplate(raw, 'state message')
        self._raw = cdr.raw
        stamp = cdr.slot('iI', (_SEC_MARK, _NSEC_MARK))
        self._stamp = (stamp.packer.pack_into, stamp.offsets[0])
        self._runs = [(slot.packer.pack_into, slot.offsets[0])
                      for slot in (cdr.slot(f'{len(values)}d', values) for values in runs)]

    def render(self, sec: int, nanosec: int, *runs: Sequence[float]) -> bytes:
        """The serialized message with this stamp and these doubles (one sequence per run).

        Packs directly rather than through ``CdrTemplate.fill``: on the lockstep path that
        cost 24 us per state instead of 17 (four messages a step; measured side by side).
        """
        buf = bytearray(self._raw)
        pack_stamp, stamp_at = self._stamp
        pack_stamp(buf, stamp_at, sec, nanosec)
        for (pack_into, at), values in zip(self._runs, runs, strict=True):
            pack_into(buf, at, *values)
        return bytes(buf)


class StateEncoder:
    """The serialized /joint_states, /ball/odom, /reward and /clock messages of a Snapshot,
    filled as the module docstring says (frames, names, identity orientation, zero
    covariances, empty effort).

    Publishing a message object converts it to C and serializes it on every call, field by
    field; publishing bytes hands them to the rmw as they are (``Publisher.publish`` takes
    ``bytes``). The state messages only change in their stamp and a few doubles, so each is
    serialized once (by the rosbags typestore: canonical CDR, padding zeroed, exact length,
    the bytes Fast DDS puts on the wire for the same message; rclpy's ``serialize_message``
    leaves the padding uninitialised and appends 4 bytes to a JointState, which rosbags then
    refuses) with marker values in the fields that change, and filled in per state.
    """

    def __init__(self) -> None:
        ts = default_typestore()
        t = ts.types
        marks = iter(_DOUBLE_MARKS)

        def take(n: int) -> tuple[float, ...]:
            return tuple(next(marks) for _ in range(n))

        def header(frame: str) -> Any:
            return t['std_msgs/msg/Header'](
                t['builtin_interfaces/msg/Time'](_SEC_MARK, _NSEC_MARK), frame)

        def cdr(msg: Any) -> bytes:
            return bytes(ts.serialize_cdr(msg, msg.__msgtype__))

        n = len(JOINT_NAMES)
        pos, vel = take(n), take(n)
        js = t['sensor_msgs/msg/JointState'](header(BASE_FRAME), list(JOINT_NAMES),
                                              np.array(pos), np.array(vel),
                                              np.array([], dtype=np.float64))
        self.joint_states = _StateTemplate(cdr(js), [pos, vel])
        xy, vxy = take(2), take(2)
        geo = 'geometry_msgs/msg/'
        od = t['nav_msgs/msg/Odometry'](
            header(PLATE_FRAME), BALL_FRAME,
            t[geo + 'PoseWithCovariance'](
                t[geo + 'Pose'](t[geo + 'Point'](*xy, 0.0),
                                t[geo + 'Quaternion'](0.0, 0.0, 0.0, 1.0)),
                np.zeros(36)),
            t[geo + 'TwistWithCovariance'](
                t[geo + 'Twist'](t[geo + 'Vector3'](*vxy, 0.0), t[geo + 'Vector3'](0.0, 0.0, 0.0)),
                np.zeros(36)))
        self.odom = _StateTemplate(cdr(od), [xy, vxy])
        vec = take(3)
        rw = t[geo + 'Vector3Stamped'](header(PLATE_FRAME), t[geo + 'Vector3'](*vec))
        self.reward = _StateTemplate(cdr(rw), [vec])
        clock = t['rosgraph_msgs/msg/Clock'](
            t['builtin_interfaces/msg/Time'](_SEC_MARK, _NSEC_MARK))
        self.clock = _StateTemplate(cdr(clock), [])
        # /arm/step: the data is the message's last field, one run of doubles after a layout
        # that never changes; the stamp travels in it as two doubles (exact: int32 / uint32).
        step_marks = _DOUBLE_MARKS[:len(STEP_FIELDS)]
        template = CdrTemplate(float64_multiarray_cdr(step_marks, STEP_LABEL),
                               '/arm/step message')
        slot = template.slot(f'{len(STEP_FIELDS)}d', step_marks)
        self._step_raw = template.raw
        self._step_at = (slot.packer.pack_into, slot.offsets[0])

    def encode_step(self, snap: Snapshot) -> bytes:
        """The /arm/step CDR bytes of one state (:data:`~idrrl_interfaces.arm.STEP_FIELDS`)."""
        sec, nanosec = stamp_parts(snap.stamp_ns)
        buf = bytearray(self._step_raw)
        pack_into, at = self._step_at
        pack_into(buf, at, sec, nanosec, snap.episode, snap.status, snap.reward,
                  *snap.joint_positions_rad, *snap.joint_velocities_rad_s,
                  *snap.ball_position_m, *snap.ball_velocity_m_s)
        return bytes(buf)

    def encode(self, snap: Snapshot) -> tuple[bytes, bytes, bytes, bytes]:
        """``(joint_states, odom, reward, clock)`` CDR bytes of one state."""
        sec, nanosec = stamp_parts(snap.stamp_ns)
        return (
            self.joint_states.render(sec, nanosec, snap.joint_positions_rad,
                                     snap.joint_velocities_rad_s),
            self.odom.render(sec, nanosec, snap.ball_position_m, snap.ball_velocity_m_s),
            self.reward.render(sec, nanosec, (snap.reward, float(snap.status),
                                              float(snap.episode))),
            self.clock.render(sec, nanosec),
        )


class ArmSimNode(Node):
    """The simulator node (see the module docstring).

    Diagnostics for tests and the shutdown log: :attr:`rejects` (count per reject reason),
    :attr:`commands_accepted`, :attr:`commands_ignored` (valid commands before the first
    episode or after the run was done), :attr:`republished` (lockstep re-publications),
    :attr:`core` (the SimCore) and :attr:`finished` (a future that completes when
    ``max_episodes`` is reached).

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
        self.core.warm_up()  # the compiled physics loads now, not at the first command
        self._command_layout = self.config.command_layout
        self._rejects = RejectCounter(REJECT_LOG_INTERVAL_S)
        self.commands_accepted = 0
        self.commands_ignored = 0
        self.republished = 0
        self.finished = Future()
        self._destroyed = False
        self._held_action: int | None = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._shutdown_timer: Any = None
        self._events_unconfirmed = 0
        self.publish_retries = 0
        self._last_blocked_log = -math.inf

        def qos(topic: str) -> Any:
            return qos_profile(TOPICS_BY_NAME[topic].qos)

        self._joint_pub = self.create_publisher(JointState, JOINT_STATES, qos(JOINT_STATES))
        self._odom_pub = self.create_publisher(Odometry, BALL_ODOM, qos(BALL_ODOM))
        self._reward_pub = self.create_publisher(Vector3Stamped, REWARD, qos(REWARD))
        self._events_pub = self.create_publisher(String, EPISODE_EVENTS, qos(EPISODE_EVENTS))
        self._clock_pub = (self.create_publisher(ClockMsg, CLOCK, qos(CLOCK))
                           if self.config.publish_clock else None)
        self._step_pub = (self.create_publisher(Float64MultiArray, STEP,
                                                qos_profile(STEP_TOPIC.qos))
                          if self.config.publish_step else None)
        self._step_cdr = b''
        self._markers_pub = (self.create_publisher(MarkerArray, MARKERS, qos(MARKERS))
                             if self.config.publish_markers else None)
        self._command_sub = self.create_subscription(
            Float64MultiArray, COMMANDS, self._on_command, qos(COMMANDS))
        self._reset_srv = self.create_service(Trigger, RESET_SERVICE, self._on_reset)

        # Each state is serialized once (StateEncoder: no message objects filled per step); the
        # republish timer sends exactly the latest bytes again.
        self._encoder = StateEncoder()
        self.filled: Snapshot | None = None  # the state _fill encoded last
        self._state_cdr: tuple[bytes, bytes, bytes, bytes] = (b'', b'', b'', b'')
        c = self.config
        code = c.code_params
        self._markers_style = MarkerStyle(
            frame_id=c.markers_frame_id,
            plate_size_m=((c.plate_size_x_m, c.plate_size_y_m) if code is None
                          else (code.plate_size_m, code.plate_size_m)))
        self._marker_encoder = (MarkerEncoder(self._markers_style)
                                if self._markers_pub is not None else None)
        self._markers_cdr = b''
        self._markers_stamp: int | None = None  # stamp of the markers published last
        self._markers_wait_since: float | None = None
        self.markers_published = 0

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
        layout = c.command_layout
        self.get_logger().info(
            f'task {c.task}, {c.mode}, ball_start {c.ball_start}, seed {c.seed}, '
            f'max_episode_steps {c.max_episode_steps}, max_episodes '
            f'{c.max_episodes or "unlimited"}; commands on {COMMANDS}: {len(layout.joints)} '
            f'accelerations ({layout.describe()}), {layout.n_actions} actions; '
            + (f'markers on {MARKERS} every {c.markers_every_n_steps} step(s), frame '
               f'{c.markers_frame_id}' if c.publish_markers else 'no markers'))
        notify(PUBLISHING)  # to idrrl-bringup (idrrl_common.readiness): its publishers exist
        self._start_timer: Any = None
        self._start_wait_since = time.monotonic()
        self._start_wait_logged = self._start_wait_since
        if self.unmatched_start_topics():
            self.get_logger().info(
                f'waiting for {c.start_subscribers} subscriber(s) on each of '
                f'{", ".join(START_TOPICS)} before episode {c.first_episode} '
                '(start_subscribers)')
            self._start_timer = self.create_timer(START_POLL_S, self._on_start_poll,
                                                  clock=self._steady)
        else:
            self._publish(self.core.begin())

    # --- parameters ---------------------------------------------------------------------

    def _read_config(self) -> SimConfig:
        # A value rclpy refuses is a ConfigError naming the parameter. A misspelt name (-p
        # sede:=1, a typo in a params file) would otherwise be ignored without a word: an error
        # too (naming it and what it may have meant). A '/**' section reaches every node, so
        # what it holds must be known to each.
        return SimConfig(**declare_all(self, parameter_specs()))

    # --- the first episode ----------------------------------------------------------------

    def unmatched_start_topics(self) -> list[str]:
        """The START_TOPICS with fewer than ``start_subscribers`` matched subscriptions."""
        pubs = {JOINT_STATES: self._joint_pub, BALL_ODOM: self._odom_pub,
                REWARD: self._reward_pub, EPISODE_EVENTS: self._events_pub}
        return [t for t in START_TOPICS
                if pubs[t].get_subscription_count() < self.config.start_subscribers]

    def _markers_unmatched(self) -> bool:
        """Markers are published and fewer than ``start_subscribers`` are matched on them."""
        return (self._markers_pub is not None
                and self._markers_pub.get_subscription_count() < self.config.start_subscribers)

    def _on_start_poll(self) -> None:
        missing = self.unmatched_start_topics()
        if not missing and self._markers_unmatched():
            # Give /arm/markers a moment to match too (the recorder records it), not longer:
            # a subscriber that does not take the markers must not hold the start.
            now = time.monotonic()
            if self._markers_wait_since is None:
                self._markers_wait_since = now
            if now - self._markers_wait_since < MARKERS_START_WAIT_S:
                return
            self.get_logger().info(
                f'{MARKERS}: not {self.config.start_subscribers} subscriber(s) after '
                f'{MARKERS_START_WAIT_S:g} s; starting without waiting for them')
        if not missing:
            self._start_timer.cancel()
            waited = time.monotonic() - self._start_wait_since
            self.get_logger().info(
                f'{self.config.start_subscribers} subscriber(s) matched after {waited:.1f} s: '
                f'starting episode {self.config.first_episode}')
            self._publish(self.core.begin())
            return
        now = time.monotonic()
        if now - self._start_wait_logged >= START_WAIT_LOG_S:
            self._start_wait_logged = now
            self.get_logger().warning(
                f'still waiting after {now - self._start_wait_since:.0f} s for '
                f'{self.config.start_subscribers} subscriber(s) on {", ".join(missing)} before '
                f'episode {self.config.first_episode}')

    # --- publishing -----------------------------------------------------------------------

    def _publish(self, outputs: Sequence[Output]) -> None:
        new_state = False
        for item in outputs:
            if isinstance(item, EpisodeEvent):
                if item.event == 'end':
                    # The episode's last state gets markers whatever its step, before its end
                    # event: a recorder closes the episode once each stamped topic has reached
                    # the end stamp (and the bag then shows how the episode ended).
                    self._publish_last_markers()
                self._publish_event(String(data=item.to_json()))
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
                if self._markers_pub is not None and markers_due(
                        item.steps, self.config.markers_every_n_steps):
                    self._publish_markers(item)
                new_state = True
        if new_state and self._republish_timer is not None:
            self._republish_timer.reset()  # republish only after a quiet lockstep_republish_s
        if self.core.done and not self.finished.done():
            self._on_done()

    def _fill(self, snap: Snapshot) -> None:
        self.filled = snap
        if self._step_pub is not None:
            self._step_cdr = self._encoder.encode_step(snap)
        self._state_cdr = self._encoder.encode(snap)

    def _publish_state(self) -> None:
        js, od, rw, clock = self._state_cdr
        # /reward first: a command answering this state is then published after it, which is
        # how the recorder places a command at its state's stamp (source timestamps); then
        # /arm/step, which the learner answers while the rest goes out; then /clock before the
        # two it stamps for use_sim_time subscribers.
        self.publish_retries += publish_reliably(self._reward_pub, rw, self.context,
                                                 self._on_blocked)
        if self._step_pub is not None:
            self.publish_retries += publish_reliably(self._step_pub, self._step_cdr,
                                                     self.context, self._on_blocked)
        if self._clock_pub is not None:
            self._clock_pub.publish(clock)  # best effort: never blocks
        for pub, raw in ((self._joint_pub, js), (self._odom_pub, od)):
            self.publish_retries += publish_reliably(pub, raw, self.context, self._on_blocked)

    def _publish_markers(self, snap: Snapshot) -> None:
        if self._marker_encoder is None or self._markers_pub is None:
            return
        style = self._markers_style
        scene = arm_scene(snap.joint_positions_rad, snap.ball_position_m,
                          task=self.config.task, geometry=self.config.arm_params.geometry,
                          ball_radius_m=style.ball_radius_m,
                          plate_thickness_m=style.plate_thickness_m)
        self._markers_cdr = self._marker_encoder.encode(scene, snap.stamp_ns)
        self._markers_stamp = snap.stamp_ns
        self.publish_retries += publish_reliably(self._markers_pub, self._markers_cdr,
                                                 self.context, self._on_blocked)
        self.markers_published += 1

    def _publish_last_markers(self) -> None:
        """The markers of the state published last, unless they went out already."""
        snap = self.filled
        if (self._markers_pub is not None and snap is not None
                and self._markers_stamp != snap.stamp_ns):
            self._publish_markers(snap)

    def _publish_event(self, msg: String) -> None:
        if self._events_unconfirmed >= EVENTS_ACK_WINDOW:
            timeout = Duration(seconds=EVENTS_ACK_POLL_S)
            waited = 0
            while not self._events_pub.wait_for_all_acked(timeout) and self.context.ok():
                waited += 1
                self.get_logger().warning(
                    f'{EPISODE_EVENTS}: a subscriber has not acknowledged the last '
                    f'{self._events_unconfirmed} events for {waited * EVENTS_ACK_POLL_S:g} s; '
                    'waiting (its history would overwrite them)', throttle_duration_sec=5.0)
            self._events_unconfirmed = 0
        self.publish_retries += publish_reliably(self._events_pub, msg, self.context,
                                                 self._on_blocked)
        self._events_unconfirmed += 1

    def _on_blocked(self, attempts: int, blocked_s: float) -> None:
        now = time.monotonic()
        if now - self._last_blocked_log >= BLOCKED_LOG_INTERVAL_S:
            self._last_blocked_log = now
            self.get_logger().warning(
                f'a reliable subscriber is {blocked_s:.1f} s behind: a publish waited for its '
                f'acknowledgements {attempts} time(s); the simulator waits for it (KEEP_ALL)')

    # --- callbacks ------------------------------------------------------------------------

    def _on_command(self, msg: Float64MultiArray) -> None:
        try:
            action = command_to_action(msg.data, self.config.accel_rad_s2,
                                       layout=self._command_layout)
        except CommandRejected as err:
            if self._rejects.record(err.reason, time.monotonic()):
                self.get_logger().warning(
                    f'dropped a command ({err.reason}, {self._rejects.counts[err.reason]} so '
                    f'far): {err}')
            return
        if self.core.done or not self.core.started:
            self.commands_ignored += 1
            return
        self.commands_accepted += 1
        if self.config.mode == 'lockstep':
            self._publish(self.core.step(action))
        else:
            self._held_action = action

    def _on_tick(self) -> None:
        if self.core.started and not self.core.done:
            self._publish(self.core.step(self._held_action))

    def _on_republish(self) -> None:
        if self.core.done or self.core.latest is None:
            return
        self.republished += 1
        self.get_logger().info(
            f'no command for {self.config.lockstep_republish_s:g} s: publishing the state of '
            f'stamp {self.core.latest.stamp_ns} ns again', throttle_duration_sec=10.0)
        self._publish_state()
        if (self._markers_pub is not None and self.filled is not None
                and self._markers_stamp == self.filled.stamp_ns):
            self.publish_retries += publish_reliably(self._markers_pub, self._markers_cdr,
                                                     self.context, self._on_blocked)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        if self.core.done:
            response.success = False
            response.message = (f'max_episodes = {self.config.max_episodes} episodes have '
                                'ended; there is no episode to reset')
            return response
        if not self.core.started:
            response.success = False
            response.message = (f'episode {self.config.first_episode} has not started yet: '
                                'waiting for '
                                f'{self.config.start_subscribers} subscriber(s) on '
                                f'{", ".join(self.unmatched_start_topics())}')
            return response
        ended, steps = self.core.episode, self.core.steps
        self._publish(self.core.reset())
        response.success = True
        response.message = f'episode {ended} ended (reset) after {steps} steps; ' + (
            'max_episodes reached' if self.core.done
            else f'episode {self.core.episode} started')
        return response

    def _on_done(self) -> None:
        for timer in (self._tick_timer, self._republish_timer, self._start_timer):
            if timer is not None:
                timer.cancel()
        self.get_logger().info(
            f'max_episodes = {self.config.max_episodes} episodes ended'
            + ('; shutting down' if self.config.shutdown_when_done else '; idling'))
        if self.config.shutdown_when_done:
            notify(STOPPING)  # to idrrl-bringup: it ends by itself, do not signal it
        self.finished.set_result(True)
        if self.config.shutdown_when_done:
            # From a timer, not from inside the callback that published the last messages.
            self._shutdown_timer = self.create_timer(0.01, self._shutdown, clock=self._steady)

    def _shutdown(self) -> None:
        self._shutdown_timer.cancel()
        self.wait_acknowledged()
        self.context.try_shutdown()

    def wait_acknowledged(self, timeout_s: float = SHUTDOWN_ACK_TIMEOUT_S) -> bool:
        """Wait until every reliable subscriber has acknowledged all this node published (a
        recorder behind under load still gets the tail), at most ``timeout_s``."""
        pubs = [self._joint_pub, self._odom_pub, self._reward_pub, self._events_pub]
        if self._markers_pub is not None:
            pubs.append(self._markers_pub)
        pending = wait_for_acks(pubs, timeout_s)
        if pending:
            self.get_logger().warning(
                f'{", ".join(pending)}: not every subscriber acknowledged the last messages '
                f'within {timeout_s:g} s; shutting down anyway')
        return not pending

    # --- diagnostics ----------------------------------------------------------------------

    @property
    def rejects(self) -> dict[str, int]:
        """Dropped commands per reason (a copy), keys REJECT_REASONS."""
        return dict(self._rejects.counts)

    def summary(self) -> str:
        return (f'{self.core.episodes_ended} episodes ended; commands: {self.commands_accepted} '
                f'accepted, {self._rejects.total} rejected ({self._rejects.summary()}), '
                f'{self.commands_ignored} ignored after the end; {self.republished} '
                f'republished states; {self.markers_published} marker arrays; '
                f'{self.publish_retries} publishes waited for a slow subscriber')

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
    2 (idrrl_common.runtime.EXIT_CONFIG_ERROR) when the ROS arguments or a parameter are
    invalid.
    """
    def run(node: ArmSimNode, stop: Future | None) -> None:
        # Ctrl-C / SIGTERM stop stepping, then wait for the subscribers' acknowledgements
        # (rclpy's own handlers would invalidate the context first, and a lagging recorder
        # would lose what the KEEP_ALL writers still hold); a second signal stops at once.
        spin_node(node, node.config.executor, stop)
        if node.context.ok():  # not after shutdown_when_done: that waited already
            node.wait_acknowledged()

    return run_node(NODE_NAME, argv, build_parser=build_parser, make_node=ArmSimNode, run=run,
                    config_errors=(ConfigError,))


if __name__ == '__main__':
    sys.exit(main())
