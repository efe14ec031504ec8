"""The MH5F arm as the graph describes it to whoever draws it: joints, link geometry and
forward kinematics, for both tasks; rclpy-free, numpy only.

``/joint_states`` names the 6 joints of :data:`JOINT_NAMES`; the simulator (:mod:`arm_sim`), its
/arm/markers scene and the reel's arm view all draw from :func:`link_points` and
:func:`plate_pose` with an :class:`ArmGeometry`, as RViz draws a robot from its description.
The dynamics (:mod:`arm_sim.physics`, :mod:`arm_sim.task_code`) use the plate angles of
:func:`plate_angles` (the thesis's text, Eq. 3.4) and :func:`code_plate_angles` (its author's
code); the link geometry is for drawing only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from idrrl_common.validation import doc as _doc
from idrrl_common.validation import is_real as _is_real
from idrrl_common.validation import require as _require

JOINT_NAMES = ('joint_1_s', 'joint_2_l', 'joint_3_u', 'joint_4_r', 'joint_5_b', 'joint_6_t')
"""The MH5F's joints as its ROS driver and URDF name them, base to flange."""
# The joints each task controls (indices into JOINT_NAMES): the text's 4, the code's 5.
USED_JOINT_INDICES = (1, 2, 3, 4)
CODE_JOINT_INDICES = (1, 2, 3, 4, 5)
PITCH_JOINTS = (0, 2)  # thesis q2 + q4 = joint_2_l + joint_4_r
ROLL_JOINTS = (1, 3)  # thesis q3 + q5 = joint_3_u + joint_5_b
_PITCH_JOINTS, _ROLL_JOINTS = PITCH_JOINTS, ROLL_JOINTS

TASKS = ('text', 'code')
"""The simulator's tasks: 'text' (the thesis's, :mod:`arm_sim.physics`) and 'code' (its author's
code, :mod:`arm_sim.task_code`)."""
CODE_DOMAIN = 'arm-code'
"""The ``domain`` tag of the code task's bags (the recorder's ``domain`` parameter)."""
TEXT_PLATE_SIZE_M = (0.5, 0.25)
"""The text's plate, x by y (the ball's x along the long side)."""
TEXT_PLATE_HALF_SIZES_M = (0.5 * TEXT_PLATE_SIZE_M[0], 0.5 * TEXT_PLATE_SIZE_M[1])
"""Half of :data:`TEXT_PLATE_SIZE_M` (what :func:`plate_pose` takes)."""
CODE_PLATE_SIZE_M = 0.25
"""The code's square plate."""


def task_of_domain(tag: object) -> str:
    """The arm task of a bag's ``domain`` tag: ``'code'`` for :data:`CODE_DOMAIN`, else
    ``'text'``."""
    return 'code' if tag == CODE_DOMAIN else 'text'


@dataclass(frozen=True)
class ArmGeometry:
    """MH5F link lengths for forward kinematics (drawing only; the dynamics do not use them).

    From ros-industrial/motoman ``motoman_mh5_support`` (OPW parameters and URDF joint origins).
    Approximate; verify against your robot. At all-zero joints the upper arm is vertical and the
    forearm and flange point forward (+x), horizontally.
    """

    base_height_m: float = _doc('Height of the L axis above the floor (OPW c1).', default=0.330)
    shoulder_offset_m: float = _doc(
        'Forward offset of the L axis from the S axis (OPW a1).', default=0.088
    )
    upper_arm_m: float = _doc('L axis to U axis (OPW c2).', default=0.310)
    elbow_offset_m: float = _doc(
        'Height of the forearm axis above the U axis (OPW |a2|).', default=0.040
    )
    forearm_to_r_m: float = _doc(
        'U axis to the R joint along the forearm (URDF joint_r).', default=0.0715
    )
    forearm_m: float = _doc('U axis to the B axis along the forearm (OPW c3).', default=0.305)
    flange_m: float = _doc('B axis to the flange face (OPW c4).', default=0.080)
    plate_mount_m: float = _doc(
        'Flange face to the plate centre along the tool axis. '
        'PLACEHOLDER: the custom end-effector is not published.',
        default=0.05,
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            _require(
                _is_real(value) and math.isfinite(value) and value >= 0.0,
                f.name,
                value,
                'a finite length >= 0 m',
            )
        _require(
            self.forearm_to_r_m <= self.forearm_m,
            'forearm_to_r_m',
            self.forearm_to_r_m,
            f'at most forearm_m = {self.forearm_m}',
        )


def plate_angles(joint_angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3.4: ``(pitch, roll)`` in rad from the 4 used joint angles, shape (..., 4) -> (...)."""
    q = np.asarray(joint_angles, dtype=np.float64)
    pitch = q[..., _PITCH_JOINTS[0]] + q[..., _PITCH_JOINTS[1]]
    roll = q[..., _ROLL_JOINTS[0]] + q[..., _ROLL_JOINTS[1]]
    return pitch, roll


def code_plate_angles(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The code task's ``(pitch, roll)`` of its joint angles (..., 5) (l, u, r, b, t):
    ``u + b - l`` and ``r + t``."""
    return q[..., 1] + q[..., 3] - q[..., 0], q[..., 2] + q[..., 4]


# --- Forward kinematics (drawing only) -------------------------------------------------------

LINK_POINT_NAMES = (
    'base',
    'joint_2_l',
    'joint_3_u',
    'joint_4_r',
    'joint_5_b',
    'flange',
    'plate_centre',
)


def _rot(axis: str, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about a world axis, shape (..., 3, 3) for angles (...)."""
    c = np.cos(angle)
    s = np.sin(angle)
    o = np.zeros_like(c)
    i = np.ones_like(c)
    if axis == 'x':
        rows = [[i, o, o], [o, c, -s], [o, s, c]]
    elif axis == 'y':
        rows = [[c, o, s], [o, i, o], [-s, o, c]]
    else:
        rows = [[c, -s, o], [s, c, o], [o, o, i]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _apply(rot: np.ndarray, vec: tuple[float, float, float]) -> np.ndarray:
    out: np.ndarray = rot @ np.asarray(vec)
    return out


def link_points(joint_positions_rad: np.ndarray, geometry: ArmGeometry) -> np.ndarray:
    """3-D positions (m) of the points in ``LINK_POINT_NAMES``, shape (..., 7, 3).

    ``joint_positions_rad`` has shape (..., 6) in ``JOINT_NAMES`` order (e.g. from
    :func:`full_joint_positions` or a ``/joint_states`` message). World frame: origin on the floor
    under the S axis, x forward, z up. Joint axes and signs follow the MH5 URDF: S about +z,
    L about +y (positive leans the upper arm forward), U about -y (positive raises the forearm),
    R about -x, B about -y, T about -x. This is the real arm's geometry, which Eq. 3.4 does not
    model; use it to draw the arm, not to explain the ball.
    """
    q = np.asarray(joint_positions_rad, dtype=np.float64)
    g = geometry
    r_s = _rot('z', q[..., 0])
    r_l = r_s @ _rot('y', q[..., 1])
    r_u = r_l @ _rot('y', -q[..., 2])
    r_r = r_u @ _rot('x', -q[..., 3])
    r_b = r_r @ _rot('y', -q[..., 4])
    r_t = r_b @ _rot('x', -q[..., 5])
    base = np.zeros(q.shape[:-1] + (3,))
    p_l = base + _apply(r_s, (g.shoulder_offset_m, 0.0, g.base_height_m))
    p_u = p_l + _apply(r_l, (0.0, 0.0, g.upper_arm_m))
    p_r = p_u + _apply(r_u, (g.forearm_to_r_m, 0.0, g.elbow_offset_m))
    p_b = p_r + _apply(r_r, (g.forearm_m - g.forearm_to_r_m, 0.0, 0.0))
    p_f = p_b + _apply(r_b, (g.flange_m, 0.0, 0.0))
    p_c = p_f + _apply(r_t, (g.plate_mount_m, 0.0, 0.0))
    return np.stack([base, p_l, p_u, p_r, p_b, p_f, p_c], axis=-2)


def side_view_points(joint_positions_rad: np.ndarray, geometry: ArmGeometry) -> np.ndarray:
    """The points of :func:`link_points` seen from the side, ``(x forward, z up)`` in m.

    Shape (..., 7, 2). Exact for the vertical plane of the arm while ``joint_1_s`` and
    ``joint_4_r`` are 0; otherwise a projection onto that plane.
    """
    return link_points(joint_positions_rad, geometry)[..., [0, 2]]


class PlatePose(NamedTuple):
    """Where to draw the plate (shapes for one arm; batches add leading axes).

    Attributes:
        pitch_rad: Eq. 3.4 pitch, ``joint_2_l + joint_4_r``.
        roll_rad: Eq. 3.4 roll, ``joint_3_u + joint_5_b``.
        centre_m: Plate centre in the world frame of :func:`link_points`, shape (3,).
        rotation: Plate frame to world, shape (3, 3): columns are the plate's x, y and normal.
            Level (identity) at pitch = roll = 0, plate x along world x; positive roll lowers
            the +x edge, positive pitch the +y edge (the ball's sign convention).
        corners_m: The 4 corners in the world, shape (4, 3), in the order
            (+x, +y), (-x, +y), (-x, -y), (+x, -y).
    """

    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    centre_m: np.ndarray
    rotation: np.ndarray
    corners_m: np.ndarray


def plate_pose(joint_positions_rad: np.ndarray, geometry: ArmGeometry,
               plate_half_sizes_m: tuple[float, float]) -> PlatePose:
    """The plate as the simulation sees it: Eq. 3.4 tilt, centred at the arm's plate point.

    ``joint_positions_rad`` has shape (..., 6) in ``JOINT_NAMES`` order. The tilt is
    ``Ry(roll) @ Rx(-pitch)`` (the thesis's two tilts are independent; the composition order
    only matters to second order and only for drawing).
    """
    q = np.asarray(joint_positions_rad, dtype=np.float64)
    pitch, roll = plate_angles(q[..., list(USED_JOINT_INDICES)])
    rotation = _rot('y', roll) @ _rot('x', -pitch)
    centre = link_points(q, geometry)[..., -1, :]
    hx, hy = plate_half_sizes_m
    local = np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])
    corners = centre[..., None, :] + np.einsum('...ij,kj->...ki', rotation, local)
    return PlatePose(pitch, roll, centre, rotation, corners)
