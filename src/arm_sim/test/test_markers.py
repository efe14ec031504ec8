"""The arm as a MarkerArray (arm_sim.markers): geometry, the message, its fast encoding, and how
the recorder stamps and waits for it. Plain pytest: no graph (test_markers_graph.py has one)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arm_sim import markers as mk
from arm_sim import physics, task_code
from arm_sim.sim_core import SimConfig
from idrrl_bags.errors import RecordingError
from idrrl_bags.inspector import Arrival, EpisodeEvent, MessageInspector
from idrrl_bags.splitter import CloseEpisode, EpisodeSplitter
from idrrl_common.errors import ConfigError
from idrrl_interfaces import arm as ifc
from idrrl_interfaces import arm_description
from idrrl_interfaces.cdr import default_typestore, marker_array_stamp_ns

PARAMS = physics.ArmParams()
GEOMETRY = PARAMS.geometry
MS = 1_000_000


def quat_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def random_joints(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-2.0, 2.0, 6)


# --- geometry ----------------------------------------------------------------------------------


def test_zero_joints_put_the_plate_level_at_its_known_height() -> None:
    scene = mk.arm_scene([0.0] * 6, (0.0, 0.0))
    g = GEOMETRY
    height = g.base_height_m + g.upper_arm_m + g.elbow_offset_m  # 0.68 m: upper arm vertical
    forward = g.shoulder_offset_m + g.forearm_m + g.flange_m + g.plate_mount_m  # 0.523 m
    assert scene.link_points_m[-1] == pytest.approx((forward, 0.0, height), abs=1e-12)
    assert height == pytest.approx(0.68) and forward == pytest.approx(0.523)
    assert scene.plate_orientation == pytest.approx((0.0, 0.0, 0.0, 1.0), abs=1e-15)
    assert scene.plate_position_m == pytest.approx(
        (forward, 0.0, height - 0.5 * mk.PLATE_THICKNESS_M), abs=1e-12)
    assert scene.ball_position_m == pytest.approx(
        (forward, 0.0, height + mk.BALL_RADIUS_M), abs=1e-12)


@pytest.mark.parametrize(('joints', 'expected'), [
    # text task: roll = joint_3_u + joint_5_b turns the plate about +y (lowers +x) ...
    ((0.0, 0.0, 0.1, 0.0, 0.0, 0.0), (0.0, math.sin(0.05), 0.0, math.cos(0.05))),
    ((0.0, 0.0, 0.04, 0.0, 0.06, 0.0), (0.0, math.sin(0.05), 0.0, math.cos(0.05))),
    # ... pitch = joint_2_l + joint_4_r about -x (lowers +y).
    ((0.0, 0.2, 0.0, 0.0, 0.0, 0.0), (-math.sin(0.1), 0.0, 0.0, math.cos(0.1))),
    ((0.0, 0.0, 0.0, -0.3, 0.0, 0.0), (math.sin(0.15), 0.0, 0.0, math.cos(0.15))),
])
def test_a_known_tilt_gives_the_expected_quaternion(joints: tuple[float, ...],
                                                    expected: tuple[float, ...]) -> None:
    scene = mk.arm_scene(joints, (0.0, 0.0))
    assert scene.plate_orientation == pytest.approx(expected, abs=1e-15)


def test_the_tilt_lowers_the_edge_the_ball_rolls_to() -> None:
    # Positive roll accelerates the ball towards +x (physics): the +x edge must be lower.
    scene = mk.arm_scene((0.0, 0.0, 0.1, 0.0, 0.0, 0.0), (0.0, 0.0))
    rot = quat_matrix(scene.plate_orientation)
    assert (rot @ np.array([1.0, 0.0, 0.0]))[2] < 0.0
    scene = mk.arm_scene((0.0, 0.1, 0.0, 0.0, 0.0, 0.0), (0.0, 0.0))
    assert (quat_matrix(scene.plate_orientation) @ np.array([0.0, 1.0, 0.0]))[2] < 0.0


@pytest.mark.parametrize('seed', range(5))
def test_link_points_and_plate_rotation_are_those_of_physics(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(40):
        q = random_joints(rng)
        assert np.abs(np.array(mk.link_points(q, GEOMETRY))
                      - arm_description.link_points(q, GEOMETRY)).max() < 1e-12
        pose = physics.plate_pose(q, PARAMS)
        scene = mk.arm_scene(q, (0.0, 0.0))
        assert math.isclose(float(np.linalg.norm(scene.plate_orientation)), 1.0, abs_tol=1e-12)
        assert np.abs(quat_matrix(scene.plate_orientation) - pose.rotation).max() < 1e-12
        assert np.abs(np.array(mk.plate_rotation(*mk.plate_tilts(q, 'text')))
                      - pose.rotation).max() < 1e-12


@pytest.mark.parametrize('seed', range(3))
def test_the_code_task_tilts_by_its_own_plate_angles(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(20):
        q = random_joints(rng)
        pitch, roll = task_code.plate_angles(q[list(task_code.JOINT_INDICES)])
        # The code's pitch sends the ball along x, its roll along y (task_code).
        rot = arm_description._rot
        expected = rot('y', np.float64(pitch)) @ rot('x', np.float64(-roll))
        scene = mk.arm_scene(q, (0.0, 0.0), task='code')
        assert np.abs(quat_matrix(scene.plate_orientation) - expected).max() < 1e-12


@pytest.mark.parametrize('task', mk.TASKS)
def test_the_ball_sits_on_the_plate_at_its_plate_coordinates(task: str) -> None:
    rng = np.random.default_rng(7)
    for _ in range(30):
        q = random_joints(rng)
        xy = rng.uniform(-0.3, 0.3, 2)
        scene = mk.arm_scene(q, xy, task=task)
        rot = quat_matrix(scene.plate_orientation)
        centre = np.array(scene.link_points_m[-1])
        local = rot.T @ (np.array(scene.ball_position_m) - centre)
        assert local == pytest.approx([xy[0], xy[1], mk.BALL_RADIUS_M], abs=1e-12)
        plate = rot.T @ (np.array(scene.plate_position_m) - centre)
        assert plate == pytest.approx([0.0, 0.0, -0.5 * mk.PLATE_THICKNESS_M], abs=1e-12)


# --- the message -------------------------------------------------------------------------------


def _floats(msg: object) -> list[float]:
    """Every float of a rosbags message, recursively."""
    out: list[float] = []
    if isinstance(msg, float):
        return [msg]
    if isinstance(msg, (list, tuple)):
        for m in msg:
            out += _floats(m)
        return out
    if isinstance(msg, np.ndarray):
        return [float(v) for v in msg.ravel()] if msg.dtype.kind == 'f' else []
    fields = getattr(msg, '__dataclass_fields__', None)
    if fields:
        for name in fields:
            out += _floats(getattr(msg, name))
    return out


@pytest.mark.parametrize('task', mk.TASKS)
def test_the_array_has_four_stable_markers_stamped_alike(task: str) -> None:
    plate = (0.5, 0.25) if task == 'text' else (0.25, 0.25)
    style = mk.MarkerStyle(plate_size_m=plate)
    stamp = 12_340_000_000 + 5
    msg = mk.arm_markers((0.0, 0.1, -0.2, 0.3, 0.1, 0.2), (0.05, -0.02), stamp, task=task,
                         style=style)
    assert msg.__msgtype__ == mk.MARKER_ARRAY_TYPE
    ids = [(m.ns, m.id, m.type) for m in msg.markers]
    assert ids == [('arm', 0, mk.LINE_STRIP), ('arm', 1, mk.SPHERE_LIST),
                   ('plate', 0, mk.CUBE), ('ball', 0, mk.SPHERE)]
    for m in msg.markers:
        assert m.header.frame_id == 'world' == ifc.WORLD_FRAME
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (12, 340_000_005)
        assert m.action == mk.ADD and (m.lifetime.sec, m.lifetime.nanosec) == (0, 0)
        assert not m.frame_locked
    links, joints, cube, ball = msg.markers
    assert len(links.points) == 7 and len(joints.points) == 5
    assert (cube.scale.x, cube.scale.y, cube.scale.z) == (*plate, mk.PLATE_THICKNESS_M)
    assert ball.scale.x == ball.scale.y == ball.scale.z == 2 * mk.BALL_RADIUS_M
    values = _floats(msg)
    assert len(values) > 60 and all(math.isfinite(v) for v in values)


@pytest.mark.parametrize('frame_id', ['world', 'w', 'base_link', 'a_rather_long_frame_name'])
def test_the_encoder_writes_the_bytes_of_the_message(frame_id: str) -> None:
    # The frame id's length moves every later field's alignment: each style has its template.
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    style = mk.MarkerStyle(frame_id=frame_id)
    encoder = mk.MarkerEncoder(style)
    ts = default_typestore()
    rng = np.random.default_rng(len(frame_id))
    for _ in range(25):
        scene = mk.arm_scene(random_joints(rng), rng.uniform(-0.3, 0.3, 2))
        stamp = int(rng.integers(0, 10**13))
        raw = encoder.encode(scene, stamp)
        assert raw == bytes(ts.serialize_cdr(mk.marker_array(scene, stamp, style),
                                             mk.MARKER_ARRAY_TYPE))
    # The wheel's own type support reads it (what RViz and the recorder's peers decode).
    msg = deserialize_message(raw, MarkerArray)
    ball = msg.markers[3].pose.position
    assert (ball.x, ball.y, ball.z) == scene.ball_position_m
    assert msg.markers[0].header.frame_id == frame_id
    assert msg.markers[2].pose.orientation.w == scene.plate_orientation[3]


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'joint_positions_rad': [0.0] * 5}, 'expected 6 finite numbers'),
    ({'joint_positions_rad': [0.0] * 5 + [math.nan]}, 'expected 6 finite numbers'),
    ({'ball_position_m': (0.0, math.inf)}, 'expected 2 finite numbers'),
    ({'ball_position_m': 'xy'}, 'expected 2 numbers'),
    ({'task': 'maze'}, "task = 'maze' is invalid"),
])
def test_bad_states_are_refused(kwargs: dict, match: str) -> None:
    args = {'joint_positions_rad': [0.0] * 6, 'ball_position_m': (0.0, 0.0)} | kwargs
    with pytest.raises(ConfigError, match=match):
        mk.arm_scene(args.pop('joint_positions_rad'), args.pop('ball_position_m'), **args)


@pytest.mark.parametrize('frame_id', ['', '/world', 'my frame', 'tab\tframe', 3])
def test_bad_frame_ids_are_refused(frame_id: object) -> None:
    with pytest.raises(ConfigError, match='frame id'):
        mk.check_frame_id(frame_id)
    with pytest.raises(ConfigError, match='markers_frame_id'):
        SimConfig(markers_frame_id=frame_id)  # type: ignore[arg-type]


@pytest.mark.parametrize('value', [0, -1, 1.5, True])
def test_markers_every_n_steps_must_be_a_positive_integer(value: object) -> None:
    with pytest.raises(ConfigError, match='markers_every_n_steps'):
        SimConfig(markers_every_n_steps=value)  # type: ignore[arg-type]


def test_negative_stamps_are_refused() -> None:
    with pytest.raises(ConfigError, match='stamp_ns'):
        mk.marker_array(mk.arm_scene([0.0] * 6, (0.0, 0.0)), -1)


@pytest.mark.parametrize(('steps', 'n', 'due', 'count'), [
    (0, 5, [0], 1),              # an episode reset at its start: its start state only
    (1, 5, [0, 1], 2),
    (10, 5, [0, 5, 10], 3),
    (12, 5, [0, 5, 10, 12], 4),
    (7, 1, list(range(8)), 8),
    (6000, 5, None, 1201),       # the thesis's 60 s: 20 per s of sim time
])
def test_which_states_get_markers(steps: int, n: int, due: list[int] | None,
                                  count: int) -> None:
    got = [k for k in range(steps + 1) if mk.markers_due(k, n) or k == steps]
    if due is not None:
        assert got == due
    assert len(got) == count == mk.expected_marker_count(steps, n)


# --- the recorder's view -----------------------------------------------------------------------


def _markers_cdr(stamp_ns: int) -> bytes:
    return mk.MarkerEncoder().encode(mk.arm_scene([0.0] * 6, (0.0, 0.0)), stamp_ns)


def test_the_recorder_reads_the_first_markers_stamp() -> None:
    raw = _markers_cdr(3 * 10**9 + 7)
    assert marker_array_stamp_ns(raw) == 3 * 10**9 + 7
    ts = default_typestore()
    empty = bytes(ts.serialize_cdr(ts.types[mk.MARKER_ARRAY_TYPE]([]), mk.MARKER_ARRAY_TYPE))
    assert marker_array_stamp_ns(empty) is None
    with pytest.raises(RecordingError, match='too short'):
        marker_array_stamp_ns(raw[:10])
    inspector = MessageInspector()
    assert inspector.is_stamped(mk.MARKER_ARRAY_TYPE)
    assert not inspector.has_header(mk.MARKER_ARRAY_TYPE)  # not a state topic to wait for
    arrival = inspector.arrival(ifc.MARKERS, mk.MARKER_ARRAY_TYPE, raw, log_time_ns=1,
                                arrival_ns=2)
    assert arrival.stamp_ns == 3 * 10**9 + 7 and not arrival.stamp_from_clock
    assert inspector.arrival(ifc.MARKERS, mk.MARKER_ARRAY_TYPE, empty, log_time_ns=1,
                             arrival_ns=2).stamp_ns is None
    inspector.arrival(ifc.MARKERS, mk.MARKER_ARRAY_TYPE, raw[:10], log_time_ns=1, arrival_ns=2)
    assert inspector.rejects['bad_marker_stamp'] == 1


def _state(topic: str, stamp_ms: int, status: int | None = None) -> Arrival:
    reward = None if status is None else (0.0 if status == ifc.STATUS_START else 1.0)
    return Arrival(topic, stamp_ms * MS, b'', status, '', 0, 0, 1 if status is not None else None,
                   reward)


def _event(kind: str, stamp_ms: int, steps: int = 0) -> Arrival:
    event = EpisodeEvent(kind, 1, stamp_ms * MS, steps, float(steps), 'time_limit')
    return Arrival(ifc.EPISODE_EVENTS, None, b'', None, '', 0, 0, event=event)


@pytest.mark.parametrize(('marker_stamps', 'closes_at_end'), [
    ([0, 20, 30], True),   # the node's rule: the last state (30) has markers
    ([0, 20], False),      # a sparse topic without the last state holds the end
])
def test_an_end_waits_for_markers_only_up_to_their_last_state(marker_stamps: list[int],
                                                             closes_at_end: bool) -> None:
    # A long grace period: a close can only come from the markers having reached the end.
    splitter = EpisodeSplitter(grace_ns=10**12)
    actions = []
    for k, stamp in enumerate(range(0, 40, 10)):
        status = ifc.STATUS_START if k == 0 else (
            ifc.STATUS_TRUNCATED if stamp == 30 else ifc.STATUS_RUNNING)
        for topic in (ifc.REWARD, ifc.JOINT_STATES, ifc.BALL_ODOM):
            actions += splitter.push(_state(topic, stamp, status if topic == ifc.REWARD
                                            else None), 0)
        if stamp in marker_stamps:
            actions += splitter.push(_state(ifc.MARKERS, stamp), 0)
    actions += splitter.push(_event('end', 30, steps=3), 0)
    closed = [a for a in actions if isinstance(a, CloseEpisode)]
    assert len(closed) == (1 if closes_at_end else 0)
    if not closes_at_end:
        # The next episode's start state (which always has markers) releases it.
        later = splitter.push(_state(ifc.MARKERS, 40), 0)
        assert [a for a in later if isinstance(a, CloseEpisode)]


def test_the_contract_holds_the_markers_topic() -> None:
    spec = ifc.TOPICS_BY_NAME[ifc.MARKERS]
    assert spec.type_name == mk.MARKER_ARRAY_TYPE and spec.qos == ifc.STATE_QOS
    assert ifc.message_class(spec.type_name).__name__ == 'MarkerArray'
