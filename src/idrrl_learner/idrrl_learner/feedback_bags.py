"""Episode bags for human feedback: recording maze episodes, reading any episode's states.

Pure (no rclpy, no Qt): bags are written with :class:`idrrl_bags.writer.EpisodeBagWriter`
(rosbag2 v9 + MCAP, one bag per episode, ``index.json`` run index) and read front to back with
:func:`idrrl_bags.salvage.salvage`, which also reads a bag whose writer did not close it (what
was flushed), then decoded with the rosbags ROS2_JAZZY typestore.

Maze topics (documented in :mod:`idrrl_learner.domains.maze`; QoS: the contract's ``state``)

    ==================  ==============================  =========================================
    topic               type                            content
    ==================  ==============================  =========================================
    ``/maze/pose``      geometry_msgs/msg/PoseStamped   frame ``maze``; position x, y (m), z 0;
                                                        orientation: yaw ``theta`` about z
    ``/maze/cmd_vel``   geometry_msgs/msg/TwistStamped  the action taken in the state of the same
                                                        stamp: linear.x (m/s), angular.z (rad/s)
    ``/reward``         geometry_msgs/msg/Vector3Stamped  as on the arm: vector.x reward of the
                                                        step into this state, vector.y status
                                                        (0 running, 1 goal, 2 time limit, 3
                                                        start), vector.z episode (1 = first)
    ``/episode/events`` std_msgs/msg/String             JSON start / end events as on the arm
                                                        (end reasons ``goal``, ``time_limit``)
    ==================  ==============================  =========================================

    Bag (log) time is the sim time of each state (``header.stamp``), as a recorder with
    ``use_sim_time`` writes it: state ``k`` of an episode is stamped ``t0 + k * dt``.

    The same topics serve both mazes: the text's ('maze', 9 actions, 1 m/s) and the author's
    code's ('maze-code', :mod:`idrrl_learner.domains.maze_code`: 3 actions, all at 0.5 m/s
    with 0 or +-1 rad/s). The metadata's ``custom_data`` ``domain`` names the maze
    (:func:`maze_domain_of` reads it; bags written before 'maze-code' existed say 'maze'),
    and :class:`MazeDecoder` takes the domain to map the velocities back to actions.

Reading states (:class:`StateDecoder`)
    A decoder names the topics it needs and turns their decoded messages into
    :class:`~idrrl_learner.feedback.EpisodeStates` (log time and state per step, the action
    taken in it, and the bag's time range). :class:`MazeDecoder` reads ``/maze/pose`` (+ the
    actions from ``/maze/cmd_vel``); :class:`ArmDecoder` joins ``/joint_states`` and
    ``/ball/odom`` by header stamp into the state of an arm task
    (:mod:`idrrl_learner.arm_tasks`: the text's 12 variables or the code's 9), + the actions
    from the acceleration commands. :func:`bag_decoder` builds the decoder of a domain by name
    (:data:`BAG_DECODERS`: 'maze', 'maze-code', 'arm', 'arm-code', 'mario' (in
    :mod:`idrrl_learner.domains.mario.bags`); a package registers its own by entry point).
    :class:`BagEpisodeSource` is the feedback source over a bags root: ``source(run_id,
    episode)`` finds ``<bags_root>/<run_id>/<episode:05d>``
    through the run index (or the directory of an unindexed episode) and reads it, with an
    LRU cache.
"""

from __future__ import annotations

import json
import math
import struct
from collections import OrderedDict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple, Protocol, cast

import numpy as np

from idrrl_bags.errors import RecordingError, RunIndexError
from idrrl_bags.run_index import EpisodeRecord, RunIndex, episode_dir_name
from idrrl_bags.salvage import salvage
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_common.errors import ConfigError
from idrrl_common.registry import Registry
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.arm_description import CODE_DOMAIN
from idrrl_interfaces.cdr import default_typestore
from idrrl_interfaces.maze import MAZE_CMD, MAZE_FRAME, MAZE_POSE, POSE_TYPE, TWIST_TYPE
from idrrl_interfaces.qos import qos_profile_dict
from idrrl_learner.arm_tasks import ArmTask, JointStateError, arm_task
from idrrl_learner.domains import maze as _maze
from idrrl_learner.domains import maze_code as _maze_code
from idrrl_learner.domains.maze import wrap_angle
from idrrl_learner.feedback import EpisodeStates, FeedbackSourceError

REWARD_TYPE = 'geometry_msgs/msg/Vector3Stamped'
STRING_TYPE = 'std_msgs/msg/String'

END_REASON_GOAL = 'goal'
END_REASON_TIME_LIMIT = 'time_limit'

# The mazes these bags record: domain -> (number of actions, default speed m/s, default turn
# rate rad/s, action_velocities).
MAZE_DOMAINS = {
    'maze': (_maze.N_ACTIONS, 1.0, 1.0, _maze.action_velocities),
    _maze_code.DOMAIN_NAME: (_maze_code.N_ACTIONS, _maze_code.SPEED_M_S,
                             _maze_code.TURN_RATE_RAD_S, _maze_code.action_velocities),
}


def _maze_entry(domain: str) -> tuple[Any, ...]:
    entry = MAZE_DOMAINS.get(domain)
    if entry is None:
        msg = f'maze domain {domain!r} is unknown: expected one of {sorted(MAZE_DOMAINS)}'
        raise RecordingError(msg)
    return entry


def maze_velocities(domain: str, actions: np.ndarray, speed_m_s: float | None = None,
                    turn_rate_rad_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(v m/s, omega rad/s)`` of the actions of maze ``domain`` ('maze' or 'maze-code');
    ``None`` speeds are the domain's defaults. RecordingError for another domain or an action
    out of range."""
    n, speed, turn, velocities = _maze_entry(domain)
    acts = np.asarray(actions, dtype=np.int64)
    bad = (acts < 0) | (acts >= n)
    if bad.any():
        msg = (f'{domain} actions must be in 0..{n - 1}, got {int(acts[bad][0])} at index '
               f'{int(np.flatnonzero(bad)[0])}')
        raise RecordingError(msg)
    return velocities(acts, speed if speed_m_s is None else speed_m_s,
                      turn if turn_rate_rad_s is None else turn_rate_rad_s)


def _state_topic(name: str, type_name: str) -> TopicInfo:
    return TopicInfo(name, type_name, (qos_profile_dict(ifc.STATE_QOS),))


MAZE_TOPICS = (
    _state_topic(MAZE_POSE, POSE_TYPE),
    _state_topic(MAZE_CMD, TWIST_TYPE),
    _state_topic(ifc.REWARD, REWARD_TYPE),
    TopicInfo(ifc.EPISODE_EVENTS, STRING_TYPE, (qos_profile_dict(ifc.EVENTS_QOS),)),
)


class Message(NamedTuple):
    """One decoded bag message."""

    log_time_ns: int
    msg: Any


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class _Serializer:
    """CDR bytes of the maze's messages.

    The three stamped types have a fixed layout for the ``maze`` frame (header, then doubles
    aligned to 8), so they are packed with :mod:`struct`; :meth:`check` compares each with
    the rosbags typestore's encoding once, and the typestore is used if they ever differ.
    """

    _CDR_LE = b'\x00\x01\x00\x00'

    def __init__(self, frame_id: str = MAZE_FRAME) -> None:
        self.store = default_typestore()
        t = self.store.types
        self.t = t
        self.frame_id = frame_id
        frame = frame_id.encode() + b'\x00'
        # Header: sec (int32), nanosec (uint32), frame_id (uint32 length incl. NUL, bytes);
        # then padding so that the doubles start at a multiple of 8 of the body.
        head = 12 + len(frame)
        self._pad = b'\x00' * ((-head) % 8)
        self._frame = struct.pack('<I', len(frame)) + frame
        self.fast = True
        self.fast = self.check()

    def _header_bytes(self, stamp_ns: int) -> bytes:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return self._CDR_LE + struct.pack('<iI', sec, nanosec) + self._frame + self._pad

    def _header(self, stamp_ns: int) -> Any:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return self.t['std_msgs/msg/Header'](self.t['builtin_interfaces/msg/Time'](sec, nanosec),
                                             self.frame_id)

    def pose(self, stamp_ns: int, x: float, y: float, theta: float) -> bytes:
        qz, qw = math.sin(theta / 2.0), math.cos(theta / 2.0)
        if self.fast:
            return self._header_bytes(stamp_ns) + struct.pack('<7d', x, y, 0.0, 0.0, 0.0, qz, qw)
        t = self.t
        msg = t[POSE_TYPE](self._header(stamp_ns), t['geometry_msgs/msg/Pose'](
            t['geometry_msgs/msg/Point'](float(x), float(y), 0.0),
            t['geometry_msgs/msg/Quaternion'](0.0, 0.0, qz, qw)))
        return bytes(self.store.serialize_cdr(msg, POSE_TYPE))

    def twist(self, stamp_ns: int, v: float, omega: float) -> bytes:
        if self.fast:
            return self._header_bytes(stamp_ns) + struct.pack('<6d', v, 0.0, 0.0, 0.0, 0.0,
                                                              omega)
        t = self.t
        vec = t['geometry_msgs/msg/Vector3']
        msg = t[TWIST_TYPE](self._header(stamp_ns), t['geometry_msgs/msg/Twist'](
            vec(float(v), 0.0, 0.0), vec(0.0, 0.0, float(omega))))
        return bytes(self.store.serialize_cdr(msg, TWIST_TYPE))

    def reward(self, stamp_ns: int, reward: float, status: int, episode: int) -> bytes:
        if self.fast:
            return self._header_bytes(stamp_ns) + struct.pack('<3d', reward, status, episode)
        msg = self.t[REWARD_TYPE](self._header(stamp_ns), self.t['geometry_msgs/msg/Vector3'](
            float(reward), float(status), float(episode)))
        return bytes(self.store.serialize_cdr(msg, REWARD_TYPE))

    def string(self, text: str) -> bytes:
        return bytes(self.store.serialize_cdr(self.t[STRING_TYPE](text), STRING_TYPE))

    def check(self) -> bool:
        """Whether the packed encodings equal the typestore's (for one message of each type)."""
        stamp = 12_345_678_901
        fast = (self.pose(stamp, 1.5, -2.25, 0.7), self.twist(stamp, -1.0, 1.0),
                self.reward(stamp, -0.125, 3, 7))
        self.fast = False
        slow = (self.pose(stamp, 1.5, -2.25, 0.7), self.twist(stamp, -1.0, 1.0),
                self.reward(stamp, -0.125, 3, 7))
        return fast == slow


_SERIALIZERS: dict[str, _Serializer] = {}


def _serializer(frame_id: str = MAZE_FRAME) -> _Serializer:
    ser = _SERIALIZERS.get(frame_id)
    if ser is None:
        ser = _SERIALIZERS[frame_id] = _Serializer(frame_id)
    return ser


# Bags written whole (not recorded live): no fsync per chunk, one chunk for most episodes.
WHOLE_BAG_FLUSH = FlushPolicy(fsync=False, max_messages=5000, max_bytes=1 << 20,
                              max_span_ns=10**12)


def step_reward(i: int, k: int, rewards: Sequence[float], final_status: int
                ) -> tuple[float, int]:
    """The /reward of state ``i`` of ``k + 1``: START with 0 first, then the step's reward,
    RUNNING until the last, which gets ``final_status``."""
    if i == 0:
        return 0.0, ifc.STATUS_START
    return rewards[i - 1], final_status if i == k else ifc.STATUS_RUNNING


def write_whole_episode(run: RunIndex, number: int, *, topics: Sequence[TopicInfo],
                        custom: dict[str, str], flush: FlushPolicy | None,
                        stamps: Sequence[int], sim_episode: int, string: Callable[[str], bytes],
                        body: Callable[[EpisodeBagWriter], None], event_return: float,
                        record_return: float | None, reason: str) -> EpisodeRecord:
    """Episode bag ``<run>/<number:05d>`` from a whole episode: its start event at
    ``stamps[0]``, what ``body(writer)`` writes, its end event at ``stamps[-1]`` (``steps``
    ``len(stamps) - 1``, ``event_return``, ``reason``); closed, then indexed with
    ``record_return``. The maze's, Mario's and the traversals' writers share it."""
    steps = len(stamps) - 1
    with EpisodeBagWriter(run.episode_path(number), topics,
                          flush=flush if flush is not None else WHOLE_BAG_FLUSH,
                          custom_data=custom) as writer:
        writer.write(ifc.EPISODE_EVENTS, STRING_TYPE, stamps[0], string(json.dumps(
            {'event': 'start', 'episode': sim_episode, 'stamp_ns': stamps[0], 'steps': 0,
             'return': 0.0, 'reason': 'running'})))
        body(writer)
        writer.write(ifc.EPISODE_EVENTS, STRING_TYPE, stamps[-1], string(json.dumps(
            {'event': 'end', 'episode': sim_episode, 'stamp_ns': stamps[-1], 'steps': steps,
             'return': event_return, 'reason': reason}, allow_nan=False)))
        info = writer.close()
    record = EpisodeRecord(number, episode_dir_name(number), sim_episode, False, stamps[0],
                           stamps[-1], steps, record_return, reason, 0,
                           dict(info.message_counts), info.start_ns, info.end_ns)
    run.add(record)
    return record


def write_maze_episode(run: RunIndex, number: int, *, stamps_ns: Sequence[int] | np.ndarray,
                       states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                       terminated: bool, sim_episode: int, speed_m_s: float | None = None,
                       turn_rate_rad_s: float | None = None, domain: str = 'maze',
                       flush: FlushPolicy | None = None) -> EpisodeRecord:
    """Write one maze episode as bag ``<run>/<number:05d>`` and add it to the run index.

    Args:
        run: The run (``idrrl_bags.run_index.open_run``).
        number: Episode number (the bag directory's; annotations name it).
        stamps_ns: (K + 1,) sim time of states 0..K, increasing.
        states: (K + 1, 3) states ``s_0 .. s_K``.
        actions: (K,) action taken in ``s_k``.
        rewards: (K,) reward of the step from ``s_k`` to ``s_{k+1}``.
        terminated: The episode ended at the goal (else by the time limit).
        sim_episode: The simulator's episode number (``/reward`` vector.z; 1 = first).
        speed_m_s: The maze's speed (to record actions as velocities); default the
            domain's (1 m/s for 'maze', 0.5 m/s for 'maze-code').
        turn_rate_rad_s: The maze's turn rate; default the domain's (1 rad/s for both).
        domain: 'maze' (the text's, 9 actions) or 'maze-code' (the author's code's, 3
            actions); written to the bag's metadata (``custom_data`` ``domain``).
        flush: Flush policy of the writer (default: no fsync; these are experiment bags).
    """
    stamps = [int(t) for t in stamps_ns]
    states = np.asarray(states, dtype=np.float64)
    actions = np.asarray(actions, dtype=np.int64)
    rewards = np.asarray(rewards, dtype=np.float64)
    k = len(actions)
    if states.shape != (k + 1, 3) or len(stamps) != k + 1 or rewards.shape != (k,):
        msg = (f'episode {number}: expected K + 1 stamps and states and K actions and rewards, '
               f'got {len(stamps)} stamps, states {states.shape}, {k} actions, rewards '
               f'{rewards.shape}')
        raise RecordingError(msg)
    v, omega = maze_velocities(domain, actions, speed_m_s, turn_rate_rad_s)
    ser = _serializer()
    ret = float(rewards.sum())
    # Python floats: struct packs them faster than numpy scalars.
    states_l, rewards_l = states.tolist(), rewards.tolist()
    v_l, w_l = v.tolist(), omega.tolist()
    reason = END_REASON_GOAL if terminated else END_REASON_TIME_LIMIT
    final_status = ifc.STATUS_TERMINATED if terminated else ifc.STATUS_TRUNCATED
    custom = {'run_id': run.run_id, 'episode': str(number), 'sim_episode': str(sim_episode),
              'partial': 'false', 'domain': domain}

    def body(writer: EpisodeBagWriter) -> None:
        for i in range(k + 1):
            t = stamps[i]
            r, status = step_reward(i, k, rewards_l, final_status)
            writer.write(ifc.REWARD, REWARD_TYPE, t, ser.reward(t, r, status, sim_episode))
            writer.write(MAZE_POSE, POSE_TYPE, t, ser.pose(t, *states_l[i]))
            if i < k:
                writer.write(MAZE_CMD, TWIST_TYPE, t, ser.twist(t, v_l[i], w_l[i]))

    return write_whole_episode(run, number, topics=MAZE_TOPICS, custom=custom, flush=flush,
                               stamps=stamps, sim_episode=sim_episode, string=ser.string,
                               body=body, event_return=ret, record_return=ret, reason=reason)


def write_pose_episode(run: RunIndex, number: int, *, stamps_ns: Sequence[int] | np.ndarray,
                       states: np.ndarray, pose_topic: str, frame_id: str,
                       flush: FlushPolicy | None = None) -> EpisodeRecord:
    """Write a recorded traversal (poses only) as bag ``<run>/<number:05d>``; index it.

    ``states`` (K, 3) are ``(x, y, theta)`` at ``stamps_ns`` (K,); they go to ``pose_topic``
    as geometry_msgs/PoseStamped in ``frame_id``, between a start and an end
    ``/episode/events`` message. :class:`MazeDecoder` with that ``pose_topic`` reads it back.
    """
    stamps = [int(t) for t in stamps_ns]
    poses = np.asarray(states, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3 or len(stamps) != len(poses) or not stamps:
        msg = (f'traversal {number}: expected (K, 3) states and K stamps, got states '
               f'{poses.shape} and {len(stamps)} stamps')
        raise RecordingError(msg)
    ser = _serializer(frame_id)
    topics = (_state_topic(pose_topic, POSE_TYPE),
              TopicInfo(ifc.EPISODE_EVENTS, STRING_TYPE, (qos_profile_dict(ifc.EVENTS_QOS),)))
    custom = {'run_id': run.run_id, 'episode': str(number), 'partial': 'false'}

    def body(writer: EpisodeBagWriter) -> None:
        for t, (x, y, th) in zip(stamps, poses.tolist(), strict=True):
            writer.write(pose_topic, POSE_TYPE, t, ser.pose(t, x, y, th))

    return write_whole_episode(run, number, topics=topics, custom=custom, flush=flush,
                               stamps=stamps, sim_episode=number + 1, string=ser.string,
                               body=body, event_return=0.0, record_return=None,
                               reason='arrived')


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------

class StateDecoder(Protocol):
    """Turns an episode bag's messages into its states (see the module docstring)."""

    topics: tuple[str, ...]
    n_states: int

    def decode(self, messages: dict[str, list[Message]], start_ns: int,
               end_ns: int) -> EpisodeStates: ...


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _latest_index(stamps: np.ndarray, t: int) -> int:
    return int(np.searchsorted(stamps, t, side='right')) - 1


class MazeDecoder:
    """``/maze/pose`` -> (x, y, theta) per state; actions from ``/maze/cmd_vel``.

    ``domain`` ('maze' or 'maze-code') and the speeds (default: the domain's) say which
    velocities are which action; a velocity pair of no action reads as action -1.
    """

    n_states = 3

    def __init__(self, *, pose_topic: str = MAZE_POSE, cmd_topic: str = MAZE_CMD,
                 speed_m_s: float | None = None, turn_rate_rad_s: float | None = None,
                 domain: str = 'maze') -> None:
        self.pose_topic = pose_topic
        self.cmd_topic = cmd_topic
        self.topics: tuple[str, ...] = (pose_topic, cmd_topic)
        self.domain = domain
        v, w = maze_velocities(domain, np.arange(_maze_entry(domain)[0]), speed_m_s,
                               turn_rate_rad_s)
        # Velocities recorded for each action, rounded to 1e-9 (they are written exactly).
        self._actions = {(round(float(vi), 9), round(float(wi), 9)): a
                         for a, (vi, wi) in enumerate(zip(v, w, strict=True))}

    def decode(self, messages: dict[str, list[Message]], start_ns: int,
               end_ns: int) -> EpisodeStates:
        poses = sorted(messages.get(self.pose_topic, []), key=lambda m: m.log_time_ns)
        stamps = np.array([m.log_time_ns for m in poses], dtype=np.int64)
        yaws = wrap_angle(np.array([_yaw(m.msg.pose.orientation) for m in poses]))
        states = np.array([[m.msg.pose.position.x, m.msg.pose.position.y, float(yaw)]
                           for m, yaw in zip(poses, yaws, strict=True)],
                          dtype=np.float64).reshape(-1, 3)
        actions = np.full(len(poses), -1, dtype=np.int64)
        for m in messages.get(self.cmd_topic, []):
            i = _latest_index(stamps, m.log_time_ns)
            if i < 0:
                continue
            key = (round(m.msg.twist.linear.x, 9), round(m.msg.twist.angular.z, 9))
            actions[i] = self._actions.get(key, -1)
        return EpisodeStates(stamps, states, actions, start_ns, end_ns)


class ArmDecoder:
    """``/joint_states`` + ``/ball/odom`` (equal header stamps) -> the state of an arm task.

    The state is the task's declared list of fields (``task.layout``,
    :class:`idrrl_learner.arm_tasks.StateLayout`; default the text's task, 12 variables as
    ``arm_sim.physics.STATE_NAMES``: the angles of joints 2-5, their velocities, the ball's x,
    y and vx, vy; the code's task: the angles of joints 2-6 and the ball, 9). Joints are found
    by name in the JointState; a message without all of them is skipped. A state's log time is
    the later of its two messages'. The action of a state is read from the acceleration
    command following it (entry ``k`` = +a: action ``2k``; -a: ``2k + 1``; all zero: the code
    task's no-op, none in the text's).
    """

    def __init__(self, task: ArmTask | None = None) -> None:
        self.task = task if task is not None else arm_task('text')
        self.layout = self.task.layout
        self.n_states = self.task.n_states
        self.joints = self.layout.joints
        self.topics: tuple[str, ...] = (ifc.JOINT_STATES, ifc.BALL_ODOM, ifc.COMMANDS)

    def decode(self, messages: dict[str, list[Message]], start_ns: int,
               end_ns: int) -> EpisodeStates:
        layout = self.layout
        joints: dict[int, tuple[int, list[float]]] = {}
        for m in messages.get(ifc.JOINT_STATES, []):
            try:
                values = layout.read_joint_state(
                    m.msg.name, np.asarray(m.msg.position, dtype=np.float64),
                    np.asarray(m.msg.velocity, dtype=np.float64))
            except JointStateError:
                continue  # a JointState without the task's joints: no state
            joints[_stamp_ns(m.msg.header)] = (m.log_time_ns, values)
        rows: list[tuple[int, list[float]]] = []
        for m in messages.get(ifc.BALL_ODOM, []):
            stamp = _stamp_ns(m.msg.header)
            got = joints.get(stamp)
            if got is None:
                continue
            p, t = m.msg.pose.pose.position, m.msg.twist.twist.linear
            rows.append((max(got[0], m.log_time_ns),
                         got[1] + layout.ball_values(p.x, p.y, t.x, t.y)))
        rows.sort(key=lambda r: r[0])
        stamps = np.array([r[0] for r in rows], dtype=np.int64)
        states = np.array([r[1] for r in rows], dtype=np.float64).reshape(-1, self.n_states)
        actions = np.full(len(rows), -1, dtype=np.int64)
        for m in messages.get(ifc.COMMANDS, []):
            i = _latest_index(stamps, m.log_time_ns)
            action = self.task.action_of_command(m.msg.data) if i >= 0 else None
            if action is not None:
                actions[i] = action
        return EpisodeStates(stamps, states, actions, start_ns, end_ns)



def _maze_decoder(**options: Any) -> MazeDecoder:
    return MazeDecoder(domain='maze', **options)


def _maze_code_decoder(**options: Any) -> MazeDecoder:
    return MazeDecoder(domain=_maze_code.DOMAIN_NAME, **options)


def _arm_decoder(**options: Any) -> ArmDecoder:
    return ArmDecoder(arm_task('text', **options))


def _arm_code_decoder(**options: Any) -> ArmDecoder:
    return ArmDecoder(arm_task('code', **options))


def _decoder_factory(name: str, obj: object) -> Callable[..., StateDecoder]:
    if not callable(obj):
        msg = f'bag decoder {name!r} is {obj!r}, not a callable that builds a decoder'
        raise RecordingError(msg)
    return cast('Callable[..., StateDecoder]', obj)


BAG_DECODERS: Registry[Callable[..., StateDecoder]] = Registry(
    'bag decoder', _decoder_factory, RecordingError)
"""Domain name -> a callable that builds the :class:`StateDecoder` of its bags (keyword
options: the decoder's, e.g. ``pose_topic`` for a maze, the task's for an arm). A package adds
its own with ``BAG_DECODERS.register('my-domain', 'my_pkg.bags:make_decoder')``."""
BAG_DECODERS.register('maze', _maze_decoder)
BAG_DECODERS.register(_maze_code.DOMAIN_NAME, _maze_code_decoder)
BAG_DECODERS.register('arm', _arm_decoder)
BAG_DECODERS.register(CODE_DOMAIN, _arm_code_decoder)
BAG_DECODERS.register('mario', 'idrrl_learner.domains.mario.bags:MarioDecoder')


def bag_decoder(domain: str, /, **options: Any) -> StateDecoder:
    """The decoder of the bags of ``domain`` (:data:`BAG_DECODERS`).

    Raises:
        RecordingError: No decoder is registered for ``domain`` (the message lists those that
            are), or its entry point names nothing.
    """
    if domain not in BAG_DECODERS:
        msg = (f'no bag decoder for domain {domain!r}: the registered ones are '
               f'{sorted(BAG_DECODERS)}')
        raise RecordingError(msg)
    try:
        factory = BAG_DECODERS[domain]
    except ConfigError as err:
        raise RecordingError(str(err)) from err
    return factory(**options)


def read_episode_states(bag: str | Path, decoder: StateDecoder) -> EpisodeStates:
    """Read an episode bag (directory or ``.mcap``) into states with ``decoder``.

    Raises:
        FeedbackSourceError: ``unreadable_bag`` -- the bag is missing, corrupt (before any
            complete chunk), holds none of the decoder's state topics, or cannot be decoded.
    """
    path = Path(bag)
    wanted = set(decoder.topics)
    raw: dict[str, list[tuple[int, str, bytes]]] = {t: [] for t in wanted}

    def on_message(topic: str, type_name: str, log_time_ns: int, data: bytes) -> None:
        if topic in wanted:
            raw[topic].append((log_time_ns, type_name, data))

    try:
        report = salvage(path, on_message)
    except (OSError, RecordingError) as err:
        msg = f'cannot read the episode bag {path}: {err}'
        raise FeedbackSourceError('unreadable_bag', msg) from err
    if report.start_ns is None or report.end_ns is None:
        msg = f'the episode bag {path} holds no readable message ({report.stopped_by})'
        raise FeedbackSourceError('unreadable_bag', msg)
    store = default_typestore()
    messages: dict[str, list[Message]] = {}
    try:
        for topic, items in raw.items():
            messages[topic] = [Message(t, store.deserialize_cdr(data, type_name))
                               for t, type_name, data in items]
        states = decoder.decode(messages, int(report.start_ns), int(report.end_ns))
    except Exception as err:  # rosbags raises several types for undecodable CDR
        msg = f'cannot decode the episode bag {path}: {type(err).__name__}: {err}'
        raise FeedbackSourceError('unreadable_bag', msg) from err
    if states.states.shape[0] == 0:
        msg = (f'the episode bag {path} holds no state on {", ".join(sorted(wanted))} '
               f'(topics: {", ".join(sorted(report.message_counts)) or "none"})')
        raise FeedbackSourceError('unreadable_bag', msg)
    return states


class BagEpisodeSource:
    """The feedback source over ``<bags_root>/<run_id>/`` run directories (LRU-cached).

    Args:
        bags_root: Directory holding run directories (those of ``idrrl_bags``).
        decoder: How to read a state from the bags (:class:`MazeDecoder`, :class:`ArmDecoder`).
        cache_size: Episodes kept decoded.
    """

    def __init__(self, bags_root: str | Path, decoder: StateDecoder, *,
                 cache_size: int = 16) -> None:
        self.bags_root = Path(bags_root)
        self.decoder = decoder
        self.cache_size = int(cache_size)
        self._cache: OrderedDict[tuple[str, int], EpisodeStates] = OrderedDict()
        self.reads = 0

    def episode_path(self, run_id: str, episode: int) -> Path:
        """The bag directory of an episode; FeedbackSourceError ``unknown_episode`` if none."""
        run_dir = self.bags_root / run_id
        if not run_dir.is_dir() or Path(run_id).name != run_id:
            msg = f'unknown run {run_id!r}: no run directory {run_dir}'
            raise FeedbackSourceError('unknown_episode', msg)
        try:
            index = RunIndex.load(run_dir)
        except RunIndexError:
            index = None
        if index is not None:
            for record in index.episodes:
                if record.number == episode:
                    return run_dir / record.path
        unindexed = run_dir / episode_dir_name(episode)
        if unindexed.is_dir():
            return unindexed
        msg = f'unknown episode {episode} of run {run_id!r}: no bag in {run_dir}'
        raise FeedbackSourceError('unknown_episode', msg)

    def __call__(self, run_id: str, episode: int) -> EpisodeStates:
        key = (run_id, int(episode))
        got = self._cache.get(key)
        if got is not None:
            self._cache.move_to_end(key)
            return got
        got = read_episode_states(self.episode_path(run_id, episode), self.decoder)
        self.reads += 1
        self._cache[key] = got
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return got
