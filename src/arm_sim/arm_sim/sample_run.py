"""Record a short run of real arm episodes in-process, without ROS (pure: no rclpy, no Qt).

For tests, the README screenshot and demos: :class:`arm_sim.sim_core.SimCore` (the simulator
node's core, bit-identical to the node's episodes) is driven by a simple noisy balancing
controller; each step's messages (the markers too, on the node's schedule) are serialised to
CDR exactly as the node publishes them and go through the recorder's own pipeline
(:class:`idrrl_bags.inspector.MessageInspector`, :class:`~idrrl_bags.splitter.EpisodeSplitter`,
:class:`~idrrl_bags.writer.EpisodeBagWriter`, :class:`~idrrl_bags.run_index.RunIndex`). Bag (log)
time is the sim time of each step, as a recorder with ``use_sim_time`` writes it, so bag time
and header stamps agree.

``task='code'`` records the simulator's code task (:mod:`arm_sim.task_code`) instead, with
5-entry commands, and marks the bags' metadata with ``domain: arm-code`` as the recorder's
``domain`` parameter does.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from arm_sim import task_code
from arm_sim.markers import MarkerEncoder, MarkerStyle, arm_scene, markers_due
from arm_sim.physics import N_ACTIONS
from arm_sim.sim_core import (
    CommandLayout,
    EpisodeEvent,
    SimConfig,
    SimCore,
    Snapshot,
    action_to_command,
    stamp_parts,
)
from idrrl_bags.inspector import MessageInspector
from idrrl_bags.run_index import EpisodeRecord, open_run
from idrrl_bags.splitter import CloseEpisode, EpisodeSplitter, OpenEpisode, WriteMessage
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.arm_description import JOINT_NAMES, code_plate_angles
from idrrl_interfaces.cdr import default_typestore, float64_multiarray_cdr

GRAVITY_M_S2 = 9.81


class _Messages:
    """CDR bytes of the node's messages (rosbags ROS2_JAZZY typestore)."""

    def __init__(self) -> None:
        self.store = default_typestore()
        self.types = self.store.types

    def _ser(self, msg: Any, type_name: str) -> bytes:
        return bytes(self.store.serialize_cdr(msg, type_name))

    def _header(self, stamp_ns: int, frame: str) -> Any:
        sec, nanosec = stamp_parts(stamp_ns)
        t = self.types
        return t['std_msgs/msg/Header'](t['builtin_interfaces/msg/Time'](sec, nanosec), frame)

    def state(self, snap: Snapshot) -> list[tuple[str, str, bytes]]:
        """``/clock``, ``/joint_states``, ``/ball/odom``, ``/reward`` in the node's order."""
        t = self.types
        sec, nanosec = stamp_parts(snap.stamp_ns)
        clock = t['rosgraph_msgs/msg/Clock'](t['builtin_interfaces/msg/Time'](sec, nanosec))
        joints = t['sensor_msgs/msg/JointState'](
            self._header(snap.stamp_ns, ifc.BASE_FRAME), list(JOINT_NAMES),
            np.array(snap.joint_positions_rad), np.array(snap.joint_velocities_rad_s),
            np.array([], dtype=np.float64))
        vec3 = t['geometry_msgs/msg/Vector3']
        point = t['geometry_msgs/msg/Point'](snap.ball_position_m[0], snap.ball_position_m[1],
                                             0.0)
        quat = t['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0)
        pose = t['geometry_msgs/msg/PoseWithCovariance'](
            t['geometry_msgs/msg/Pose'](point, quat), np.zeros(36))
        twist = t['geometry_msgs/msg/TwistWithCovariance'](
            t['geometry_msgs/msg/Twist'](vec3(snap.ball_velocity_m_s[0],
                                              snap.ball_velocity_m_s[1], 0.0),
                                         vec3(0.0, 0.0, 0.0)), np.zeros(36))
        odom = t['nav_msgs/msg/Odometry'](self._header(snap.stamp_ns, ifc.PLATE_FRAME),
                                          ifc.BALL_FRAME, pose, twist)
        reward = t['geometry_msgs/msg/Vector3Stamped'](
            self._header(snap.stamp_ns, ifc.PLATE_FRAME),
            vec3(snap.reward, float(snap.status), float(snap.episode)))
        return [
            (ifc.CLOCK, 'rosgraph_msgs/msg/Clock', self._ser(clock, 'rosgraph_msgs/msg/Clock')),
            (ifc.JOINT_STATES, 'sensor_msgs/msg/JointState',
             self._ser(joints, 'sensor_msgs/msg/JointState')),
            (ifc.BALL_ODOM, 'nav_msgs/msg/Odometry', self._ser(odom, 'nav_msgs/msg/Odometry')),
            (ifc.REWARD, 'geometry_msgs/msg/Vector3Stamped',
             self._ser(reward, 'geometry_msgs/msg/Vector3Stamped')),
        ]

    def event(self, event: EpisodeEvent) -> tuple[str, str, bytes]:
        msg = self.types['std_msgs/msg/String'](event.to_json())
        return ifc.EPISODE_EVENTS, 'std_msgs/msg/String', self._ser(msg, 'std_msgs/msg/String')

    def command(self, action: int, accel_rad_s2: float,
                commands: CommandLayout | None = None) -> tuple[str, str, bytes]:
        values = (action_to_command(action, accel_rad_s2) if commands is None
                  else action_to_command(action, accel_rad_s2, layout=commands))
        return (ifc.COMMANDS, 'std_msgs/msg/Float64MultiArray',
                float64_multiarray_cdr(values))


def balancing_action(state: np.ndarray, rng: np.random.Generator, noise: float,
                     gain: float = 4.0) -> int:
    """A crude balancing controller with ``noise`` probability of a random action.

    It wants the ball decelerated towards the plate centre (``a = -gain^2 x - 2 gain v`` per
    axis, Eq. 3.5-3.6 inverted for the plate angle) and accelerates the joint of the axis
    whose tilt rate is furthest from what that needs. Good enough for episodes of a few
    seconds that end with a fall now and then; it is not a learner.
    """
    if rng.random() < noise:
        return int(rng.integers(N_ACTIONS))
    q, w = state[0:4], state[4:8]
    x, v = state[8:10], state[10:12]
    pitch, roll = q[0] + q[2], q[1] + q[3]
    pitch_rate, roll_rate = w[0] + w[2], w[1] + w[3]
    want = np.clip((-gain * gain * x - 2.0 * gain * v) / GRAVITY_M_S2, -0.5, 0.5)
    roll_want, pitch_want = math.asin(want[0]), math.asin(want[1])
    roll_err = 5.0 * (roll_want - roll) - roll_rate
    pitch_err = 5.0 * (pitch_want - pitch) - pitch_rate
    if abs(roll_err) >= abs(pitch_err):
        joint = 1 if rng.random() < 0.5 else 3  # joint_3_u or joint_5_b: roll
        return 2 * joint + (0 if roll_err > 0 else 1)
    joint = 0 if rng.random() < 0.5 else 2  # joint_2_l or joint_4_r: pitch
    return 2 * joint + (0 if pitch_err > 0 else 1)


def code_balancing_action(sim: np.ndarray, rng: np.random.Generator, noise: float,
                          gain: float = 4.0, noop: bool = True) -> int:
    """:func:`balancing_action` for the code task's 14 simulation numbers
    (:mod:`arm_sim.task_code`: pitch = u + b - l drives x, roll = r + t drives y, g = 9.8)."""
    n_actions = 11 if noop else 10
    if rng.random() < noise:
        return int(rng.integers(n_actions))
    q, w = sim[task_code.Q], sim[task_code.W]
    x, v = sim[task_code.BALL_P], sim[task_code.BALL_V]
    pitch, roll = code_plate_angles(q)
    pitch_rate, roll_rate = w[1] + w[3] - w[0], w[2] + w[4]
    want = np.clip((-gain * gain * x - 2.0 * gain * v) / 9.8, -0.5, 0.5)
    pitch_err = 5.0 * (math.asin(want[0]) - pitch) - pitch_rate
    roll_err = 5.0 * (math.asin(want[1]) - roll) - roll_rate
    if abs(pitch_err) >= abs(roll_err):
        joint = int(rng.choice([0, 1, 3]))  # l (pitch - l), u or b
        sign = pitch_err if joint else -pitch_err
    else:
        joint = 2 if rng.random() < 0.5 else 4  # r or t: roll
        sign = roll_err
    return 2 * joint + (0 if sign > 0 else 1)


def _simulate(config: SimConfig, noise: float, gain: float,
              seed: int) -> Iterator[tuple[int, str, str, bytes]]:
    """``(stamp_ns, topic, type, cdr)`` of every message the node would publish."""
    rng = np.random.default_rng(seed)
    core = SimCore(config)
    ser = _Messages()
    encoder = MarkerEncoder(MarkerStyle(frame_id=config.markers_frame_id))
    outputs = core.begin()
    last_stamp = 0
    last: Any = None  # the state sent last, and the stamp of the last markers
    markers_stamp: int | None = None

    def markers(snap: Any) -> tuple[int, str, str, bytes]:
        scene = arm_scene(snap.joint_positions_rad, snap.ball_position_m, task=config.task,
                          geometry=config.arm_params.geometry,
                          ball_radius_m=encoder.style.ball_radius_m,
                          plate_thickness_m=encoder.style.plate_thickness_m)
        return (snap.stamp_ns, ifc.MARKERS, 'visualization_msgs/msg/MarkerArray',
                encoder.encode(scene, snap.stamp_ns))

    while True:
        for item in outputs:
            if isinstance(item, EpisodeEvent):
                # As the node: an episode's last state gets markers before its end event.
                if (config.publish_markers and item.event == 'end' and last is not None
                        and markers_stamp != last.stamp_ns):
                    markers_stamp = last.stamp_ns
                    yield markers(last)
                yield (item.stamp_ns or last_stamp, *ser.event(item))
            else:
                last_stamp, last = item.stamp_ns, item
                for topic, type_name, raw in ser.state(item):
                    yield item.stamp_ns, topic, type_name, raw
                if config.publish_markers and markers_due(item.steps,
                                                          config.markers_every_n_steps):
                    markers_stamp = item.stamp_ns
                    yield markers(item)
        if core.done:
            return
        if config.task == 'code':
            action = code_balancing_action(core.state, rng, noise, gain, config.noop)
            yield (last_stamp, *ser.command(action, config.accel_rad_s2,
                                            config.command_layout))
        else:
            action = balancing_action(core.state, rng, noise, gain)
            yield (last_stamp, *ser.command(action, config.accel_rad_s2))
        outputs = core.step(action)


def record_arm_run(bags_root: str | os.PathLike[str], run_id: str = 'sample', *,
                   episodes: int = 3, max_episode_steps: int = 300, seed: int = 0,
                   noise: float = 0.35, gain: float = 4.0,
                   leave_last_open: bool = False, task: str = 'text') -> Path:
    """Record ``episodes`` arm episodes into ``<bags_root>/<run_id>`` and return the run dir.

    Args:
        bags_root: Directory holding runs (created if missing).
        run_id: The run directory name (must not hold episodes yet).
        episodes: Number of episodes (each ends with a fall or after ``max_episode_steps``).
        max_episode_steps: Truncation limit per episode (100 steps = 1 s of sim time).
        seed: Seeds the simulator's start states and the controller's noise.
        noise: Probability of a random action per step.
        gain: The controller's gain (1/s). The default 4 over-corrects: the ball falls
            within 1-3 s (short episodes for tests); about 1.5 with ``noise=0.5`` balances
            for several seconds before a fall.
        leave_last_open: Stop like a killed recorder: the last episode's bag is flushed but not
            closed (no summary, no ``metadata.yaml``) and not entered in the run index.
        task: The simulator's task, ``'text'`` or ``'code'`` (bags marked ``domain:
            arm-code``).
    """
    config = SimConfig(seed=seed, max_episodes=episodes, max_episode_steps=max_episode_steps,
                       ball_start='random', lockstep_republish_s=0.0, task=task)
    run = open_run(bags_root, run_id)
    inspector = MessageInspector()
    # Arrival times are sim times: no hurry. An existing run is continued with new numbers.
    splitter = EpisodeSplitter(grace_ns=10**18, first_number=run.next_number())
    writers: dict[int, EpisodeBagWriter] = {}
    topics = [TopicInfo.from_spec(t) for t in ifc.TOPICS]
    policy = FlushPolicy(fsync=False)

    # With leave_last_open, each closed episode is finished only once the next one opens, so
    # that the last one can be left as a killed recorder leaves it.
    held: list[tuple[EpisodeBagWriter, CloseEpisode]] = []

    def finish_held() -> None:
        for writer, act in held:
            info = writer.close()
            run.add(EpisodeRecord.from_close(act.summary, info, run.run_dir))
        held.clear()

    def apply(actions: list[Any]) -> None:
        for act in actions:
            if isinstance(act, OpenEpisode):
                finish_held()
                custom = {'run_id': run.run_id, 'episode': str(act.number),
                          'sim_episode': '' if act.sim_episode is None else str(act.sim_episode),
                          'partial': str(act.partial).lower()}
                if task == 'code':
                    custom['domain'] = task_code.DOMAIN_NAME
                writers[act.number] = EpisodeBagWriter(run.episode_path(act.number), topics,
                                                       flush=policy, custom_data=custom)
            elif isinstance(act, WriteMessage):
                a = act.arrival
                writers[act.number].write(a.topic, a.type_name, a.log_time_ns, a.raw)
            elif isinstance(act, CloseEpisode):
                held.append((writers.pop(act.number), act))
                if not leave_last_open:
                    finish_held()

    for stamp, topic, type_name, raw in _simulate(config, noise, gain, seed):
        arrival = inspector.arrival(topic, type_name, raw, log_time_ns=stamp, arrival_ns=stamp)
        apply(splitter.push(arrival))
    apply(splitter.finish())
    if held:
        *done, (last_writer, _) = held
        held[:] = done
        finish_held()
        last_writer.flush()
        last_writer.abort()
    return run.run_dir

