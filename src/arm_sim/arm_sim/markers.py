"""The arm, its plate and the ball as a ``visualization_msgs/msg/MarkerArray``, for RViz and
Foxglove; pure (no rclpy).

The simulator node publishes this on ``/arm/markers`` (:data:`idrrl_interfaces.arm.MARKERS`) and
the recorder keeps it, so that a bag opened in Foxglove shows the arm moving. There is no /tf
(tf2_msgs is not among the PyPI wheels): every marker is in one fixed frame, ``world`` by
default (the node's parameter ``markers_frame_id``), which is the frame of
:func:`arm_description.link_points`: origin on the floor under the S axis, x forward, z up,
metres. It coincides with ``base_link`` of ``/joint_states``.

Markers (:func:`marker_array`), always the same four, so that each message replaces the
previous one (no DELETEALL needed, also across episodes and tasks); action ADD, lifetime 0
(until replaced), ``frame_locked`` false, every header stamped with the state's sim time (the
stamp of the ``/joint_states`` of the same step):

=========  ==  ===========  ===============================================================
ns         id  type         what
=========  ==  ===========  ===============================================================
``arm``    0   LINE_STRIP   the links: base, L, U, R, B axes, flange, plate centre
                            (:data:`arm_description.LINK_POINT_NAMES`), width 0.03 m
``arm``    1   SPHERE_LIST  the joints L, U, R, B and the flange, 0.05 m spheres
``plate``  0   CUBE         the plate: its sides (0.5 m x 0.25 m, or the code task's 0.25 m
                            square) x 0.01 m, its top face in the ball's plane
``ball``   0   SPHERE       the ball, radius :data:`BALL_RADIUS_M`, resting on that face
=========  ==  ===========  ===============================================================

Geometry (:func:`arm_scene`) is the simulator's, as the reel draws it
(``reel_annotator.arm_view.ArmState``): the link points are :func:`arm_description.link_points`
(the MH5F's real forward kinematics, all 6 joints); the plate is centred at the last of them
(the plate point) and tilted as the task's dynamics tilt it, not as the real wrist would:

* task ``text`` (:func:`arm_sim.physics.plate_pose`, Eq. 3.4): roll = joint_3_u + joint_5_b
  lowers the +x edge, pitch = joint_2_l + joint_4_r the +y edge; rotation
  ``Ry(roll) @ Rx(-pitch)``;
* task ``code`` (:func:`arm_sim.task_code.plate_angles`): pitch = u + b - l lowers the +x edge,
  roll = r + t the +y edge; rotation ``Ry(pitch) @ Rx(-roll)``.

The plate frame has its origin at the plate point, x along the ``plate_size_x`` side, z the
plate normal; the ball at plate coordinates ``(x, y)`` (``/ball/odom``) is drawn at
``centre + R @ (x, y, r)`` (its centre one radius above the plate, so it sits on it) and the
plate cube at ``centre + R @ (0, 0, -t/2)``. At all-zero joints the plate is level at
0.68 m (``base_height_m + upper_arm_m + elbow_offset_m``), its centre 0.523 m forward.

The simulator's ball is a point (the thesis's model has no radius): :data:`BALL_RADIUS_M`
(0.02 m, the height at which the reel draws the ball above the plate) is for drawing only, as
are the plate thickness and the link widths.

Speed: :func:`arm_scene` computes the kinematics with scalar floats (``link_points`` and
``plate_pose`` are vectorised numpy, ~0.8 ms for one arm on this machine: as much as a
lockstep step); the tests check that both agree to 1e-12. :class:`MarkerEncoder` turns a scene
into CDR bytes from a template serialized once, as the node's ``StateEncoder`` does for the
state topics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from idrrl_common.errors import ConfigError
from idrrl_interfaces.arm import WORLD_FRAME
from idrrl_interfaces.arm_description import ArmGeometry
from idrrl_interfaces.cdr import CdrTemplate

MARKER_ARRAY_TYPE = 'visualization_msgs/msg/MarkerArray'
DEFAULT_FRAME_ID = WORLD_FRAME
BALL_RADIUS_M = 0.02
PLATE_THICKNESS_M = 0.01
LINK_WIDTH_M = 0.03
JOINT_DIAMETER_M = 0.05

# visualization_msgs/Marker constants.
LINE_STRIP, SPHERE_LIST, CUBE, SPHERE = 4, 7, 1, 2
ADD = 0
# (ns, id) of the four markers, in array order.
LINKS_ID = ('arm', 0)
JOINTS_ID = ('arm', 1)
PLATE_ID = ('plate', 0)
BALL_ID = ('ball', 0)
# RGBA, 0..1.
LINK_COLOR = (0.55, 0.58, 0.62, 1.0)
JOINT_COLOR = (0.95, 0.55, 0.10, 1.0)
PLATE_COLOR = (0.20, 0.45, 0.80, 0.85)
BALL_COLOR = (0.85, 0.15, 0.15, 1.0)
# Indices into the link points (arm_description.LINK_POINT_NAMES) drawn as joint spheres.
JOINT_POINTS = slice(1, 6)
N_LINK_POINTS = 7
TASKS = ('text', 'code')

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]  # rows


class ArmScene(NamedTuple):
    """What the markers draw, in the world frame (m) of :func:`arm_description.link_points`."""

    link_points_m: tuple[Vec3, ...]
    """The 7 points of ``LINK_POINT_NAMES``: base, L, U, R, B, flange, plate centre."""
    plate_position_m: Vec3
    """Centre of the plate cube (half its thickness below the plate point)."""
    plate_orientation: tuple[float, float, float, float]
    """Plate frame to world as a unit quaternion ``(x, y, z, w)``."""
    ball_position_m: Vec3
    """Centre of the ball sphere."""


# --- kinematics --------------------------------------------------------------------------------


def _rx(a: float) -> Mat3:
    c, s = math.cos(a), math.sin(a)
    return ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))


def _ry(a: float) -> Mat3:
    c, s = math.cos(a), math.sin(a)
    return ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))


def _rz(a: float) -> Mat3:
    c, s = math.cos(a), math.sin(a)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def _mul(a: Mat3, b: Mat3) -> Mat3:
    b0, b1, b2 = b
    return tuple(  # type: ignore[return-value]
        (r[0] * b0[0] + r[1] * b1[0] + r[2] * b2[0],
         r[0] * b0[1] + r[1] * b1[1] + r[2] * b2[1],
         r[0] * b0[2] + r[1] * b1[2] + r[2] * b2[2]) for r in a)


def _apply(m: Mat3, v: Vec3) -> Vec3:
    return (m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2])


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def link_points(q: Sequence[float], geometry: ArmGeometry) -> tuple[Vec3, ...]:
    """:func:`arm_description.link_points` of one arm (6 joint angles, rad), in plain floats.

    The same chain, axes and signs (S about +z, L about +y, U about -y, R about -x, B about -y,
    T about -x); the tests hold the two to 1e-12.
    """
    g = geometry
    r_s = _rz(q[0])
    r_l = _mul(r_s, _ry(q[1]))
    r_u = _mul(r_l, _ry(-q[2]))
    r_r = _mul(r_u, _rx(-q[3]))
    r_b = _mul(r_r, _ry(-q[4]))
    r_t = _mul(r_b, _rx(-q[5]))
    base = (0.0, 0.0, 0.0)
    p_l = _apply(r_s, (g.shoulder_offset_m, 0.0, g.base_height_m))
    p_u = _add(p_l, _apply(r_l, (0.0, 0.0, g.upper_arm_m)))
    p_r = _add(p_u, _apply(r_u, (g.forearm_to_r_m, 0.0, g.elbow_offset_m)))
    p_b = _add(p_r, _apply(r_r, (g.forearm_m - g.forearm_to_r_m, 0.0, 0.0)))
    p_f = _add(p_b, _apply(r_b, (g.flange_m, 0.0, 0.0)))
    p_c = _add(p_f, _apply(r_t, (g.plate_mount_m, 0.0, 0.0)))
    return (base, p_l, p_u, p_r, p_b, p_f, p_c)


def plate_tilts(q: Sequence[float], task: str) -> tuple[float, float]:
    """``(x_tilt, y_tilt)`` in rad: the angles that lower the plate's +x and +y edges (and
    send the ball that way), from the 6 joint angles of ``task`` (module docstring)."""
    if task == 'text':
        pitch, roll = q[1] + q[3], q[2] + q[4]  # arm_description.plate_angles, Eq. 3.4
        return roll, pitch
    if task == 'code':
        pitch, roll = q[2] + q[4] - q[1], q[3] + q[5]  # arm_description.code_plate_angles
        return pitch, roll
    msg = f'task = {task!r} is invalid: expected one of {TASKS}'
    raise ConfigError(msg)


def plate_rotation(x_tilt: float, y_tilt: float) -> Mat3:
    """Plate frame to world, ``Ry(x_tilt) @ Rx(-y_tilt)`` (physics.plate_pose's convention)."""
    return _mul(_ry(x_tilt), _rx(-y_tilt))


def plate_quaternion(x_tilt: float, y_tilt: float) -> tuple[float, float, float, float]:
    """The unit quaternion ``(x, y, z, w)`` of :func:`plate_rotation`.

    The product of ``(0, sin(x_tilt/2), 0, cos(x_tilt/2))`` (about y) and
    ``(-sin(y_tilt/2), 0, 0, cos(y_tilt/2))`` (about x, negative), in that order.
    """
    cy, sy = math.cos(0.5 * x_tilt), math.sin(0.5 * x_tilt)
    cx, sx = math.cos(0.5 * y_tilt), math.sin(0.5 * y_tilt)
    return (-cy * sx, cx * sy, sy * sx, cy * cx)


def _finite(name: str, values: Sequence[float], n: int) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as err:
        msg = f'{name} = {values!r} is invalid: expected {n} numbers'
        raise ConfigError(msg) from err
    if len(out) != n or not all(math.isfinite(v) for v in out):
        msg = f'{name} = {values!r} is invalid: expected {n} finite numbers'
        raise ConfigError(msg)
    return out


def arm_scene(joint_positions_rad: Sequence[float], ball_position_m: Sequence[float], *,
              task: str = 'text', geometry: ArmGeometry | None = None,
              ball_radius_m: float = BALL_RADIUS_M,
              plate_thickness_m: float = PLATE_THICKNESS_M) -> ArmScene:
    """The scene of one state: 6 joint angles (rad, ``JOINT_NAMES`` order) and the ball's
    ``(x, y)`` on the plate (m, plate frame, as ``/ball/odom`` carries it).

    Raises:
        ConfigError: not 6 joint angles and 2 ball coordinates, all finite, or an unknown task.
    """
    q = _finite('joint_positions_rad', joint_positions_rad, 6)
    bx, by = _finite('ball_position_m', ball_position_m, 2)
    points = link_points(q, geometry if geometry is not None else ArmGeometry())
    x_tilt, y_tilt = plate_tilts(q, task)
    rot = plate_rotation(x_tilt, y_tilt)
    centre = points[-1]
    return ArmScene(
        link_points_m=points,
        plate_position_m=_add(centre, _apply(rot, (0.0, 0.0, -0.5 * plate_thickness_m))),
        plate_orientation=plate_quaternion(x_tilt, y_tilt),
        ball_position_m=_add(centre, _apply(rot, (bx, by, ball_radius_m))))


# --- the message -------------------------------------------------------------------------------


def _typestore() -> Any:
    # On use: sim_core imports this module for check_frame_id, and should not load the bag
    # machinery (mcap, the typestore) with it.
    from idrrl_interfaces.cdr import default_typestore

    return default_typestore()


class MarkerStyle(NamedTuple):
    """What stays the same in every message of a run: frame, plate size, drawing sizes."""

    frame_id: str = DEFAULT_FRAME_ID
    plate_size_m: tuple[float, float] = (0.5, 0.25)
    ball_radius_m: float = BALL_RADIUS_M
    plate_thickness_m: float = PLATE_THICKNESS_M


def check_frame_id(frame_id: object) -> str:
    """A frame id as tf2 accepts it: non-empty, printable, no spaces, no leading ``/``."""
    ok = (isinstance(frame_id, str) and bool(frame_id) and frame_id.isprintable()
          and not any(c.isspace() for c in frame_id) and not frame_id.startswith('/'))
    if not ok:
        msg = (f'frame id {frame_id!r} is invalid: expected a non-empty name without spaces '
               "and without a leading '/', e.g. 'world'")
        raise ConfigError(msg)
    return str(frame_id)


def marker_array(scene: ArmScene, stamp_ns: int, style: MarkerStyle | None = None) -> Any:
    """The ``visualization_msgs/msg/MarkerArray`` of ``scene`` (a rosbags message object; the
    typestore's ``serialize_cdr`` gives its CDR bytes), every header stamped ``stamp_ns``."""
    st = style if style is not None else MarkerStyle()
    check_frame_id(st.frame_id)
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int) or stamp_ns < 0:
        msg = f'stamp_ns = {stamp_ns!r} is invalid: expected an integer >= 0 (ns)'
        raise ConfigError(msg)
    t = _typestore().types
    geo = 'geometry_msgs/msg/'
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    empty = np.zeros(0, dtype=np.uint8)

    def point(p: Sequence[float]) -> Any:
        return t[geo + 'Point'](float(p[0]), float(p[1]), float(p[2]))

    def marker(ns_id: tuple[str, int], kind: int, position: Sequence[float],
               orientation: Sequence[float], scale: Sequence[float],
               color: Sequence[float], points: Sequence[Sequence[float]] = ()) -> Any:
        return t['visualization_msgs/msg/Marker'](
            t['std_msgs/msg/Header'](t['builtin_interfaces/msg/Time'](sec, nanosec),
                                     st.frame_id),
            ns_id[0], ns_id[1], kind, ADD,
            t[geo + 'Pose'](point(position), t[geo + 'Quaternion'](*map(float, orientation))),
            t[geo + 'Vector3'](*map(float, scale)),
            t['std_msgs/msg/ColorRGBA'](*map(float, color)),
            t['builtin_interfaces/msg/Duration'](0, 0),  # lifetime 0: until replaced
            False, [point(p) for p in points], [], '',
            t['sensor_msgs/msg/CompressedImage'](
                t['std_msgs/msg/Header'](t['builtin_interfaces/msg/Time'](0, 0), ''), '', empty),
            [], '', '', t['visualization_msgs/msg/MeshFile']('', empty), False)

    origin, identity = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    d = 2.0 * st.ball_radius_m
    return t[MARKER_ARRAY_TYPE]([
        marker(LINKS_ID, LINE_STRIP, origin, identity, (LINK_WIDTH_M, 0.0, 0.0), LINK_COLOR,
               scene.link_points_m),
        marker(JOINTS_ID, SPHERE_LIST, origin, identity, (JOINT_DIAMETER_M,) * 3, JOINT_COLOR,
               scene.link_points_m[JOINT_POINTS]),
        marker(PLATE_ID, CUBE, scene.plate_position_m, scene.plate_orientation,
               (*st.plate_size_m, st.plate_thickness_m), PLATE_COLOR),
        marker(BALL_ID, SPHERE, scene.ball_position_m, identity, (d, d, d), BALL_COLOR),
    ])


def arm_markers(joint_positions_rad: Sequence[float], ball_position_m: Sequence[float],
                stamp_ns: int, *, task: str = 'text', style: MarkerStyle | None = None,
                geometry: ArmGeometry | None = None) -> Any:
    """The MarkerArray of one state (:func:`arm_scene`, then :func:`marker_array`)."""
    st = style if style is not None else MarkerStyle()
    scene = arm_scene(joint_positions_rad, ball_position_m, task=task, geometry=geometry,
                      ball_radius_m=st.ball_radius_m, plate_thickness_m=st.plate_thickness_m)
    return marker_array(scene, stamp_ns, st)


def markers_due(steps: int, every_n_steps: int) -> bool:
    """Whether the state after ``steps`` steps of its episode gets markers: every
    ``every_n_steps``-th, the start state (0) included. The node also sends those of an
    episode's last state, whatever its step (:mod:`arm_sim.node`)."""
    return steps % every_n_steps == 0


def expected_marker_count(steps: int, every_n_steps: int) -> int:
    """Marker messages of an episode of ``steps`` steps (without re-publications): states
    ``0, N, 2N, ...`` and the last one, i.e. ``ceil(steps / N) + 1``."""
    return -(-steps // every_n_steps) + 1


# --- fast encoding -----------------------------------------------------------------------------

# Values that occur in the template exactly where the scene's numbers go (checked).
_SEC_MARK, _NSEC_MARK = 0x5A5A5A5A, 0x2B2B2B2B
_N_MARKS = 3 * N_LINK_POINTS + 3 + 4 + 3


class MarkerEncoder:
    """CDR bytes of :func:`marker_array` for many scenes of one :class:`MarkerStyle`.

    The array's layout is fixed (four markers, fixed sequence lengths and strings), so it is
    serialized once with marker values in the stamps and in the scene's numbers
    (:class:`idrrl_interfaces.cdr.CdrTemplate`); where they land are the offsets
    :meth:`encode` packs new values into (a few microseconds instead of ~0.1 ms for building
    and serializing the message). ``encode(scene, t)`` is byte for byte
    ``serialize_cdr(marker_array(scene, t, style))`` (tested).
    """

    def __init__(self, style: MarkerStyle | None = None) -> None:
        self.style = style if style is not None else MarkerStyle()
        marks = [-1.2345678901234567e-299 * (k + 2) for k in range(_N_MARKS)]
        pts = tuple(tuple(marks[3 * k:3 * k + 3]) for k in range(N_LINK_POINTS))
        rest = marks[3 * N_LINK_POINTS:]
        scene = ArmScene(pts, tuple(rest[0:3]), tuple(rest[3:7]),  # type: ignore[arg-type]
                         tuple(rest[7:10]))  # type: ignore[arg-type]
        msg = marker_array(scene, _SEC_MARK * 1_000_000_000 + _NSEC_MARK, self.style)
        template = CdrTemplate(bytes(_typestore().serialize_cdr(msg, MARKER_ARRAY_TYPE)),
                               'MarkerArray')
        self._stamp = template.slot('iI', (_SEC_MARK, _NSEC_MARK), 4)  # every marker's
        self._points = template.slot(f'{3 * N_LINK_POINTS}d', marks[:3 * N_LINK_POINTS])
        n_joint = 3 * (JOINT_POINTS.stop - JOINT_POINTS.start)
        joint_marks = marks[3 * JOINT_POINTS.start:3 * JOINT_POINTS.stop]
        # The joint points repeat a run of the link points: the second occurrence is theirs.
        joints = template.slot(f'{n_joint}d', joint_marks, 2)
        self._joints = joints._replace(offsets=joints.offsets[1:])
        self._plate = template.slot('7d', rest[0:7])
        self._ball = template.slot('3d', rest[7:10])
        self._template = template

    def encode(self, scene: ArmScene, stamp_ns: int) -> bytes:
        """The CDR bytes of the scene's MarkerArray stamped ``stamp_ns`` (>= 0)."""
        pts = scene.link_points_m
        return self._template.fill(
            (self._stamp, divmod(stamp_ns, 1_000_000_000)),
            (self._points, [c for p in pts for c in p]),
            (self._joints, [c for p in pts[JOINT_POINTS] for c in p]),
            (self._plate, (*scene.plate_position_m, *scene.plate_orientation)),
            (self._ball, scene.ball_position_m))
