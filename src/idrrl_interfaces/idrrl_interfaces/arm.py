"""The graph's contract: topic names, message types, QoS, frames and units, defined once.

Every node, the recorder, the replay tool and the README table use these names; nothing else
spells a topic. This module imports no rclpy so the pure cores and docs tooling can read it;
:func:`qos_profile` builds the rclpy QoS object on demand.

Custom ``.msg`` packages cannot be built from the PyPI wheels (see docs/setup.md), so the graph
uses common_interfaces messages; where a field carries something its name does not say, the
table below says so.

| topic | type | QoS | frame | content and units |
|---|---|---|---|---|
| ``/joint_states`` | sensor_msgs/JointState | state | ``base_link`` | all 6 MH5F joints: position rad, velocity rad/s; header.stamp = sim time |
| ``/ball/odom`` | nav_msgs/Odometry | state | ``plate`` -> ``ball`` | pose.position.x/y: ball position on the plate, m (origin at the plate centre, x along the 0.5 m side); twist.linear.x/y: ball velocity, m/s |
| ``/reward`` | geometry_msgs/Vector3Stamped | state | ``plate`` | vector.x: reward of the step that led to this state; vector.y: status (0 running, 1 terminated: the ball fell, 2 truncated: 60 s limit, 3 episode start: no reward yet, vector.x 0); vector.z: episode number (1 = the first of a run) |
| ``/episode/events`` | std_msgs/String | events | - | JSON ``{"event": "start"/"end", "episode": k, "stamp_ns": t, "steps": n, "return": R, "reason": "running"/"fell"/"time_limit"/"reset"}`` |
| ``/acceleration_controller/commands`` | std_msgs/Float64MultiArray | command | - | 4 joint accelerations, rad/s^2, for joints 2-5 (joint_2_l .. joint_5_b); exactly one entry +-0.5 (the sim's accel_rad_s2; within 1e-9), the others 0 (the 8 actions); anything else, the all-zero command included (no neutral action), is dropped |
| ``/clock`` | rosgraph_msgs/Clock | clock | - | sim time |
| ``/arm/markers`` | visualization_msgs/MarkerArray | state | ``world`` (= ``base_link``) | the arm's links and joints, the plate and the ball for RViz / Foxglove (:mod:`arm_sim.markers`), m; every marker's header.stamp = the step's sim time; every ``markers_every_n_steps``-th state of an episode, its start and its last; parameter ``publish_markers`` |
| ``/arm/step`` | std_msgs/Float64MultiArray | state | - | the control path: one message per state with everything a learner needs, published right after /reward, before /clock, /joint_states and /ball/odom; ``data`` in :data:`STEP_FIELDS` order (stamp sec, stamp nanosec, episode, status, reward, the 6 joints' positions rad, their velocities rad/s, ball x y m, vx vy m/s: the numbers of the three state topics of the same stamp), the field list also the layout's label; parameter ``publish_step`` |
| ``/arm_sim/reset`` (service) | std_srvs/Trigger | - | - | end the current episode (reason "reset") and start a new one |

QoS names (:data:`STATE_QOS` ...): *state* and *command* are reliable, volatile, KEEP_ALL (no
sample a matched reliable subscriber has not acknowledged is ever overwritten: a slow
subscriber, such as the recorder under load, slows the publisher down instead of losing
messages); *events* are reliable, transient local, KEEP_LAST 100 (late joiners get the recent
events; the simulator keeps its unacknowledged events below that depth, see
:mod:`arm_sim.node`); *clock* is best effort, KEEP_LAST 1 (as rclcpp's ClockQoS: it may drop).

``/arm/step`` carries nothing the three state topics do not: it exists so that a learner in
lockstep takes one message a step instead of assembling three (each delivered message costs
both processes a wake-up and a conversion), while the three keep serving the recorder, the
reel and any other subscriber. It is not recorded by default (not in :data:`TOPICS`: the bag
has its numbers already). A learner may use either source (the learner's ``state_source``).

``/arm/markers`` is for viewing only: nothing on the graph consumes it, the recorder records
it (a bag opened in Foxglove shows the arm moving) and logs it at its markers' stamp, but an
episode's bag does not wait for it; there is no /tf (tf2_msgs is not in the PyPI wheels), so
its frame is a fixed frame of its own.

The four state topics of one step carry the same stamp (``header.stamp``; ``clock`` on
``/clock``): the learner assembles a step only from messages with equal stamps. Sim time starts
at 0 and advances by one step (0.01 s) per step and per episode change, so stamps strictly
increase over a run. In lockstep mode the sim re-publishes its latest state with the *same*
stamp when no command comes for a while (parameter ``lockstep_republish_s``): subscribers must
deduplicate states by stamp.
"""


from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from idrrl_interfaces.arm_description import JOINT_NAMES
from idrrl_interfaces.qos import QosSpec, qos_profile

__all__ = ['QosSpec', 'qos_profile']  # re-exported: the arm's topics use them

JOINT_STATES = '/joint_states'
BALL_ODOM = '/ball/odom'
REWARD = '/reward'
EPISODE_EVENTS = '/episode/events'
COMMANDS = '/acceleration_controller/commands'
CLOCK = '/clock'
MARKERS = '/arm/markers'
RESET_SERVICE = '/arm_sim/reset'
STEP = '/arm/step'

# /arm/step's data, in order (also its layout's one dimension's label, comma-separated). The
# joint and ball names are the learner's state field names (idrrl_learner.arm_tasks).
STEP_HEAD = ('stamp_sec', 'stamp_nanosec', 'episode', 'status', 'reward')
STEP_FIELDS = (STEP_HEAD + tuple(f'{j}_rad' for j in JOINT_NAMES)
               + tuple(f'{j}_vel_rad_s' for j in JOINT_NAMES)
               + ('ball_x_m', 'ball_y_m', 'ball_vx_m_s', 'ball_vy_m_s'))
STEP_LABEL = ','.join(STEP_FIELDS)

BASE_FRAME = 'base_link'
PLATE_FRAME = 'plate'
BALL_FRAME = 'ball'
# The markers' fixed frame (node parameter markers_frame_id): physics.link_points' world, which
# coincides with base_link (no /tf says so: tf2_msgs is not in the wheels).
WORLD_FRAME = 'world'

# vector.y of /reward
STATUS_RUNNING = 0
STATUS_TERMINATED = 1
STATUS_TRUNCATED = 2
STATUS_START = 3

# Lockstep learning and loss-free recording need reliable delivery of every state message, and
# a reliable KEEP_LAST writer overwrites samples that a slow reader has not acknowledged yet
# (measured: a recorder stalled by CPU load lost messages with depths 100 and 10). KEEP_ALL
# makes the writer wait instead (rmw_fastrtps: up to 100 ms per publish, then the publish fails
# and is retried, see idrrl_common.runtime.publish_reliably): backpressure, never loss.
STATE_QOS = QosSpec('state', reliable=True, transient_local=False, depth=100, keep_all=True)
COMMAND_QOS = QosSpec('command', reliable=True, transient_local=False, depth=100, keep_all=True)
# Late joiners (a recorder started after the simulator) still learn which episode is running.
EVENTS_QOS = QosSpec('events', reliable=True, transient_local=True, depth=100)
CLOCK_QOS = QosSpec('clock', reliable=False, transient_local=False, depth=1)


@dataclass(frozen=True)
class TopicSpec:
    name: str
    type_name: str   # ROS 2 type name, e.g. 'sensor_msgs/msg/JointState'
    qos: QosSpec


TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(JOINT_STATES, 'sensor_msgs/msg/JointState', STATE_QOS),
    TopicSpec(BALL_ODOM, 'nav_msgs/msg/Odometry', STATE_QOS),
    TopicSpec(REWARD, 'geometry_msgs/msg/Vector3Stamped', STATE_QOS),
    TopicSpec(EPISODE_EVENTS, 'std_msgs/msg/String', EVENTS_QOS),
    TopicSpec(COMMANDS, 'std_msgs/msg/Float64MultiArray', COMMAND_QOS),
    TopicSpec(CLOCK, 'rosgraph_msgs/msg/Clock', CLOCK_QOS),
    # Reliable KEEP_ALL like the states, so that the recorder never loses one (a reliable
    # viewer that falls behind slows the simulator down like a slow recorder would).
    TopicSpec(MARKERS, 'visualization_msgs/msg/MarkerArray', STATE_QOS),
)
TOPICS_BY_NAME = {t.name: t for t in TOPICS}
# The control path (see the module docstring): reliable KEEP_ALL like the states it repeats.
STEP_TOPIC = TopicSpec(STEP, 'std_msgs/msg/Float64MultiArray', STATE_QOS)


def message_class(type_name: str) -> Any:
    """Import the rclpy message class of ``'pkg/msg/Name'``."""
    import importlib

    pkg, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)
