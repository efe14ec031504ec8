"""Pure physics of the ball-balancing arm (thesis Sec 3.4, Eq. 3.3-3.6); numpy only.

The arm is a Yaskawa Motoman MH5F (6 revolute joints) carrying a flat 0.5 m x 0.25 m plate on
which a ball bearing slides without friction. This module holds the arm parameters, the
vectorised one-step dynamics and the start-state sampler; the joints, link geometry and
forward kinematics it draws with are the description :mod:`idrrl_interfaces.arm_description`.
The Gymnasium-style environments built on it are in :mod:`arm_sim.env`.

Joints
------
Named as the MH5F's ROS driver and URDF name them (``JOINT_NAMES``, base to flange):

    =====  ============  =============  ======================================
    Index  Name          Thesis joint   Role here
    =====  ============  =============  ======================================
    0      ``joint_1_s``  1 (S, yaw)     held at 0 (not useful for balancing)
    1      ``joint_2_l``  2 (L)          actuated; enters ``pitch``
    2      ``joint_3_u``  3 (U)          actuated; enters ``roll``
    3      ``joint_4_r``  4 (R)          actuated; enters ``pitch``
    4      ``joint_5_b``  5 (B)          actuated; enters ``roll``
    5      ``joint_6_t``  6 (T, wrist)   held at 0 (not useful for balancing)
    =====  ============  =============  ======================================

Thesis joint ``k`` is the ``k``-th name. The thesis drops the two joints it calls yaw (1 and 6)
and actuates joints 2-5 (``USED_JOINTS``), so the 12-dim state holds 4 joint angles.

State (12 floats, in this order; ``STATE_NAMES``)
-------------------------------------------------
``0..3`` angles of ``joint_2_l, joint_3_u, joint_4_r, joint_5_b`` (rad); ``4..7`` their angular
velocities (rad/s); ``8, 9`` ball ``x, y`` (m); ``10, 11`` ball ``vx, vy`` (m/s). The ball lives
in the plate frame: origin at the plate centre, ``x`` along the 0.5 m side, ``y`` along the
0.25 m side.

Actions (8 discrete; ``ACTION_NAMES``)
--------------------------------------
Action ``2k`` applies ``+accel_rad_s2`` (0.5 rad/s^2) to used joint ``k`` (``k`` = 0..3 for
``joint_2_l .. joint_5_b``), action ``2k + 1`` applies ``-accel_rad_s2``; the other three joints
get no acceleration that step. (The thesis prints the unit as "theta/s^2"; it is rad/s^2.) There
is no neutral action, as in the thesis: some joint always accelerates.

Dynamics (one step of ``dt = step_ns * 1e-9`` s, 0.01 s by default)
-------------------------------------------------------------------
Eq. 3.3 for each used joint, with ``a`` the action's acceleration::

    w' = w + a dt
    q' = q + w dt + a dt^2 / 2

This is neither explicit nor semi-implicit Euler: the position uses the *old* velocity plus the
``a dt^2 / 2`` term, which is the exact solution for an acceleration held constant over the step
(equivalently ``q' = q + (w + w') dt / 2``). Limits, applied in this order:

* velocity limit: ``w'`` is clipped to ``+-velocity_limit_rad_s``; where it is, ``a`` is replaced
  by the acceleration actually achieved, ``(w' - w) / dt``, in the position update (so the joint
  never moves faster than its limit);
* position limit: ``q'`` is clipped to ``[position_lower_rad, position_upper_rad]``; a joint that
  hits a limit stops there (``w' = 0``), like a hard stop.

Plate angles, Eq. 3.4 (thesis numbering; the angles *after* this step's joint update)::

    pitch = q2 + q4 = joint_2_l + joint_4_r
    roll  = q3 + q5 = joint_3_u + joint_5_b

Ball on the frictionless plate, Eq. 3.5-3.6, integrated the same exact way::

    ax = g sin(roll),   vx' = vx + ax dt,   x' = x + vx dt + ax dt^2 / 2
    ay = g sin(pitch),  vy' = vy + ay dt,   y' = y + vy dt + ay dt^2 / 2

with ``g = 9.81`` m/s^2. The thesis writes ``x''_t = g sin(roll)`` next to ``theta_t``; we read
``roll`` as the angle at the same step ``t``, i.e. after this step's joint update, so an action
reaches the ball in the step it is taken. Sign convention: positive ``roll`` lowers the plate's
``+x`` edge, so it accelerates the ball towards ``+x``; positive ``pitch`` lowers the ``+y`` edge
and accelerates the ball towards ``+y``. The two axes are independent (the thesis's model; exact
when one of the angles is 0).

Note that Eq. 3.4 is the thesis's abstraction, not the MH5F's real kinematics (on the real arm L,
U and B all turn about parallel horizontal axes and R turns about the forearm). The dynamics
follow the thesis; :func:`link_points` (real geometry, for drawing the arm) and
:func:`plate_pose` (Eq. 3.4 tilt, placed at the flange) are only for views.

Ball on the plate: ``|x| <= plate_size_x_m / 2`` and ``|y| <= plate_size_y_m / 2`` (the edge
counts as on). Reward: ``+1`` for a step that ends with the ball on the plate, ``-1000`` for the
step in which it leaves (not ``+1 - 1000``).

Joint data (:data:`MH5F_POSITION_LOWER_RAD` and friends) are from the ROS-Industrial MH5 URDF
(``motoman_mh5_support/urdf/mh5_macro.xacro`` in ros-industrial/motoman), whose ``joint_u``
range was measured on an MH5F; link lengths are from the same package's OPW parameters. They are
approximate: verify them against your controller before using them on a real arm.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass
from typing import Any, NamedTuple, cast

import numpy as np

from idrrl_common.errors import ConfigError
from idrrl_common.validation import doc as _doc
from idrrl_common.validation import is_real as _is_real
from idrrl_common.validation import require as _require
from idrrl_interfaces.arm_description import (
    JOINT_NAMES,
    PITCH_JOINTS,
    ROLL_JOINTS,
    TEXT_PLATE_SIZE_M,
    USED_JOINT_INDICES,
    ArmGeometry,
    PlatePose,
    plate_angles,
)
from idrrl_interfaces.arm_description import plate_pose as _plate_pose

# Thesis joints 2..5: indices into JOINT_NAMES of the four actuated joints, in state order.
USED_JOINTS = tuple(JOINT_NAMES[i] for i in USED_JOINT_INDICES)
N_USED_JOINTS = len(USED_JOINTS)
N_STATE = 12
N_ACTIONS = 2 * N_USED_JOINTS

STATE_NAMES = (
    tuple(f'{j}_rad' for j in USED_JOINTS)
    + tuple(f'{j}_vel_rad_s' for j in USED_JOINTS)
    + ('ball_x_m', 'ball_y_m', 'ball_vx_m_s', 'ball_vy_m_s')
)
ACTION_NAMES = tuple(f'{sign}{j}' for j in USED_JOINTS for sign in ('+', '-'))

# Slices of the 12-dim state.
JOINT_POS = slice(0, 4)
JOINT_VEL = slice(4, 8)
BALL_POS = slice(8, 10)
BALL_VEL = slice(10, 12)
# Positions within the 4 used joints (state order) of the thesis's joints in Eq. 3.4.

STEP_REWARD = 1.0
FALL_REWARD = -1000.0

BALL_STARTS = ('left', 'middle', 'right', 'random')

# MH5F joint data, in JOINT_NAMES order. Source: ros-industrial/motoman,
# motoman_mh5_support/urdf/mh5_macro.xacro (S +-170 deg, L -65/+150 deg, U -58/+184.6 deg as
# measured on an MH5F there, R +-190 deg, B +-125 deg, T +-360 deg). Approximate: verify against
# your controller.
MH5F_POSITION_LOWER_RAD = (-2.9671, -1.1345, -1.0122, -3.3161, -2.1817, -6.2831)
MH5F_POSITION_UPPER_RAD = (2.9671, 2.6180, 3.2218, 3.3161, 2.1817, 6.2831)
# Same source. Lower than the datasheet speeds the same package's MH5L URDF uses (270, 280, 300,
# 450, 450, 720 deg/s), so conservative.
MH5F_VELOCITY_LIMIT_RAD_S = (2.96, 2.96, 2.96, 3.48, 3.48, 6.97)


def _positive(value: object) -> bool:
    if not _is_real(value):
        return False
    real = cast(float, value)  # a numbers.Real (numpy's included), compared as a float is
    return math.isfinite(real) and real > 0.0


def _six_floats(name: str, value: object) -> tuple[float, ...]:
    seq = value if isinstance(value, (tuple, list, np.ndarray)) else ()
    ok = (
        isinstance(value, (tuple, list, np.ndarray))
        and len(seq) == len(JOINT_NAMES)
        and all(_is_real(v) and math.isfinite(float(v)) for v in seq)
    )
    _require(ok, name, value, f'{len(JOINT_NAMES)} finite numbers, one per joint {JOINT_NAMES}')
    return tuple(float(v) for v in seq)


@dataclass(frozen=True)
class ArmParams:
    """Everything the arm's dynamics depend on; immutable and hashable."""

    step_ns: int = _doc(
        'Simulation step in integer nanoseconds (thesis: 0.01 s).', default=10_000_000
    )
    accel_rad_s2: float = _doc(
        'Magnitude of the angular acceleration one action applies (thesis: 0.5 rad/s^2).',
        default=0.5,
    )
    gravity_m_s2: float = _doc('Gravitational acceleration g.', default=9.81)
    plate_size_x_m: float = _doc('Plate side along the ball x axis (thesis: 0.5 m).',
                                 default=TEXT_PLATE_SIZE_M[0])
    plate_size_y_m: float = _doc(
        'Plate side along the ball y axis (thesis: 0.25 m).', default=TEXT_PLATE_SIZE_M[1]
    )
    position_lower_rad: tuple[float, ...] = _doc(
        'Lower position limit of each of the 6 joints (JOINT_NAMES order). Approximate MH5F '
        'values; verify against your controller.',
        default=MH5F_POSITION_LOWER_RAD,
    )
    position_upper_rad: tuple[float, ...] = _doc(
        'Upper position limit of each of the 6 joints. Approximate MH5F values; verify against '
        'your controller.',
        default=MH5F_POSITION_UPPER_RAD,
    )
    velocity_limit_rad_s: tuple[float, ...] = _doc(
        'Speed limit (symmetric) of each of the 6 joints. Approximate MH5F values; verify '
        'against your controller.',
        default=MH5F_VELOCITY_LIMIT_RAD_S,
    )
    init_joint_noise_rad: float = _doc(
        'Half-width of a uniform random offset added to each used joint angle at the start '
        '(0: the arm starts exactly level).',
        default=0.0,
    )
    geometry: ArmGeometry = _doc(
        'Link lengths for forward kinematics (drawing only).', default_factory=ArmGeometry
    )

    def __post_init__(self) -> None:
        _require(
            isinstance(self.step_ns, numbers.Integral)
            and not isinstance(self.step_ns, bool)
            and self.step_ns > 0,
            'step_ns',
            self.step_ns,
            'a positive integer (ns)',
        )
        for name in ('accel_rad_s2', 'gravity_m_s2', 'plate_size_x_m', 'plate_size_y_m'):
            value = getattr(self, name)
            _require(_positive(value), name, value, 'a finite number > 0')
        lower = _six_floats('position_lower_rad', self.position_lower_rad)
        upper = _six_floats('position_upper_rad', self.position_upper_rad)
        vel = _six_floats('velocity_limit_rad_s', self.velocity_limit_rad_s)
        # Tuples (not lists) keep the params hashable, which the limit cache relies on.
        object.__setattr__(self, 'position_lower_rad', lower)
        object.__setattr__(self, 'position_upper_rad', upper)
        object.__setattr__(self, 'velocity_limit_rad_s', vel)
        for name, lo, hi in zip(JOINT_NAMES, lower, upper, strict=True):
            # The arm starts level (all joints 0), so 0 must be a legal position.
            _require(
                lo < 0.0 < hi,
                f'position limits of {name}',
                (lo, hi),
                'lower < 0 < upper (the arm starts at 0)',
            )
        for name, v in zip(JOINT_NAMES, vel, strict=True):
            _require(v > 0.0, f'velocity_limit_rad_s of {name}', v, 'a speed > 0')
        margin = min(min(-lower[i], upper[i]) for i in USED_JOINT_INDICES)
        noise = self.init_joint_noise_rad
        _require(
            _is_real(noise) and math.isfinite(noise) and 0.0 <= noise <= margin,
            'init_joint_noise_rad',
            noise,
            f'a number in [0, {margin}] (keeps every start within the joint limits)',
        )
        _require(
            isinstance(self.geometry, ArmGeometry), 'geometry', self.geometry, 'an ArmGeometry'
        )

    @property
    def dt_s(self) -> float:
        """The step in seconds."""
        return self.step_ns / 1e9

    @property
    def plate_half_sizes_m(self) -> tuple[float, float]:
        """Half the plate's sides ``(x, y)``: the ball is on the plate while within them."""
        return 0.5 * self.plate_size_x_m, 0.5 * self.plate_size_y_m

    @property
    def ball_speed_bound_m_s(self) -> tuple[float, float]:
        """Speeds ``(|vx|, |vy|)`` that no ball still on the plate can exceed.

        Per axis the ball accelerates by at most ``g`` (``|sin| <= 1``), and since its velocity
        along that axis was last 0 (every episode starts at rest) it has moved one way, at most
        one plate side, so ``v^2 <= 2 g side`` (up to what a ball leaving and re-entering within
        one step could add). That is 3.13 m/s along x and 2.21 m/s along y for the thesis's
        plate: loose, but real states stay inside.
        """
        g = self.gravity_m_s2
        return math.sqrt(2.0 * g * self.plate_size_x_m), math.sqrt(2.0 * g * self.plate_size_y_m)


def check_params(params: object) -> ArmParams:
    """``params`` if it is an :class:`ArmParams`, the defaults for ``None``, else ConfigError."""
    if params is None:
        return ArmParams()
    if not isinstance(params, ArmParams):
        msg = f'params must be an ArmParams, got {params!r} ({type(params).__name__})'
        raise ConfigError(msg)
    return params


class _Limits(NamedTuple):
    lower: np.ndarray  # (4,)
    upper: np.ndarray  # (4,)
    velocity: np.ndarray  # (4,)
    half_sizes: np.ndarray  # (2,)


@functools.lru_cache(maxsize=32)
def _limits(params: ArmParams) -> _Limits:
    idx = list(USED_JOINT_INDICES)
    arrays = (
        np.asarray(params.position_lower_rad)[idx],
        np.asarray(params.position_upper_rad)[idx],
        np.asarray(params.velocity_limit_rad_s)[idx],
        np.asarray(params.plate_half_sizes_m),
    )
    for a in arrays:
        a.flags.writeable = False  # shared by every caller through the cache
    return _Limits(*arrays)


def state_bounds(params: ArmParams) -> tuple[np.ndarray, np.ndarray]:
    """The state box ``(low, high)``, each shape (12,), read-only.

    Joint angles: position limits; joint speeds: velocity limits; ball position: plate half-sizes;
    ball velocity: :attr:`ArmParams.ball_speed_bound_m_s`. Every state with the ball on the plate
    is inside; only the last state of a fallen episode is outside (its ball is off the plate).
    """
    lim = _limits(params)
    speed = np.asarray(params.ball_speed_bound_m_s)
    low = np.concatenate([lim.lower, -lim.velocity, -lim.half_sizes, -speed])
    high = np.concatenate([lim.upper, lim.velocity, lim.half_sizes, speed])
    low.flags.writeable = False
    high.flags.writeable = False
    return low, high


class StepResult(NamedTuple):
    """One step of a batch. Shapes: ``state`` (..., 12), ``reward`` and ``terminated`` (...)."""

    state: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray


def action_accelerations(actions: np.ndarray | int, params: ArmParams) -> np.ndarray:
    """Joint accelerations (rad/s^2) of action indices, shape (..., 4) for actions of shape (...).

    Action ``2k`` is ``+accel`` on used joint ``k``, ``2k + 1`` is ``-accel``. Actions must be
    valid (0..7); this hot-path function does not check, the environments do.
    """
    act = np.asarray(actions, dtype=np.int64)
    joint = act // 2
    sign = np.where(act % 2 == 0, 1.0, -1.0)
    out: np.ndarray = ((joint[..., None] == np.arange(N_USED_JOINTS))
                       * (sign * params.accel_rad_s2)[..., None])
    return out


def ball_acceleration(pitch: np.ndarray, roll: np.ndarray, params: ArmParams) -> np.ndarray:
    """Eq. 3.5-3.6: ball acceleration ``(ax, ay)`` in m/s^2, shape (..., 2).

    ``ax = g sin(roll)`` (positive roll sends the ball to +x), ``ay = g sin(pitch)``.
    """
    out: np.ndarray = params.gravity_m_s2 * np.sin(np.stack([roll, pitch], axis=-1))
    return out


def ball_on_plate(state: np.ndarray, params: ArmParams) -> np.ndarray:
    """True where the ball is on the plate (edges included), shape (...) for state (..., 12)."""
    s = np.asarray(state, dtype=np.float64)
    out: np.ndarray = np.all(np.abs(s[..., BALL_POS]) <= _limits(params).half_sizes, axis=-1)
    return out


def step_with_accelerations(
    state: np.ndarray, joint_accel_rad_s2: np.ndarray, params: ArmParams
) -> StepResult:
    """Advance by one step with given joint accelerations; pure and vectorised.

    Args:
        state: States, shape (..., 12) (see the module docstring for the layout).
        joint_accel_rad_s2: Acceleration of each used joint, shape (..., 4); any values (the
            actions give +-accel on one joint, tests may hold the arm still with zeros).
        params: Arm parameters.

    Returns:
        A :class:`StepResult` of new arrays: the next states, the rewards (+1 on the plate,
        -1000 off it) and ``terminated`` (the ball has left the plate).
    """
    s = np.asarray(state, dtype=np.float64)
    acc = np.asarray(joint_accel_rad_s2, dtype=np.float64)
    lim = _limits(params)
    dt = params.dt_s
    half_dt2 = 0.5 * dt * dt
    kernel = _step_kernel()
    if (kernel is not None and s.ndim == 2 and s.shape[1] == N_STATE
            and acc.shape == (s.shape[0], N_USED_JOINTS)):
        n = s.shape[0]
        new_state = np.empty((n, N_STATE))
        reward = np.empty(n)
        terminated = np.empty(n, dtype=bool)
        kernel(np.ascontiguousarray(s), np.ascontiguousarray(acc), lim.velocity, lim.lower,
               lim.upper, lim.half_sizes, dt, half_dt2, params.gravity_m_s2, new_state,
               reward, terminated)
        return StepResult(new_state, reward, terminated)

    q = s[..., JOINT_POS]
    w = s[..., JOINT_VEL]
    w_free = w + acc * dt
    too_fast = np.abs(w_free) > lim.velocity
    w_new = np.where(too_fast, np.sign(w_free) * lim.velocity, w_free)
    # A saturated joint only achieved (w_new - w) / dt; Eq. 3.3's position term must use that,
    # or the joint would travel further in the step than its speed limit allows.
    acc = np.where(too_fast, (w_new - w) / dt, acc)
    q_free = q + w * dt + acc * half_dt2
    q_new = np.clip(q_free, lim.lower, lim.upper)
    # A joint that reaches a position limit stops there: it must not keep pushing into it.
    w_new = np.where(q_new != q_free, 0.0, w_new)

    # Eq. 3.4 uses the angles of this step (after the joint update), see the module docstring.
    pitch, roll = plate_angles(q_new)
    acc_ball = ball_acceleration(pitch, roll, params)
    p = s[..., BALL_POS]
    v = s[..., BALL_VEL]
    v_new = v + acc_ball * dt
    p_new = p + v * dt + acc_ball * half_dt2

    new_state = np.concatenate([q_new, w_new, p_new, v_new], axis=-1)
    on_plate = np.all(np.abs(p_new) <= lim.half_sizes, axis=-1)
    terminated = ~on_plate
    reward = np.where(terminated, FALL_REWARD, STEP_REWARD)
    return StepResult(new_state, reward, terminated)


def _step_loops(s: np.ndarray, acc: np.ndarray, vmax: np.ndarray, lower: np.ndarray,
                upper: np.ndarray, half_sizes: np.ndarray, dt: float, half_dt2: float,
                g: float, out: np.ndarray, reward: np.ndarray,
                terminated: np.ndarray) -> None:
    """:func:`step_with_accelerations` for a batch (B, 12) as loops, for numba: the same float
    operations in the same order (the C library's sine, which numpy's equals where it does
    not use SIMD sines; tested), so the same numbers. At B = 1 the numpy step cost ~160 us,
    about thirty calls on arrays of a few elements."""
    n = s.shape[0]
    p0, p1 = PITCH_JOINTS
    r0, r1 = ROLL_JOINTS
    for i in range(n):
        for j in range(4):
            q = s[i, j]
            w = s[i, 4 + j]
            a = acc[i, j]
            w_free = w + a * dt
            w_new = w_free
            if abs(w_free) > vmax[j]:
                w_new = (1.0 if w_free > 0.0 else -1.0) * vmax[j]
                a = (w_new - w) / dt
            q_free = q + w * dt + a * half_dt2
            q_new = min(max(q_free, lower[j]), upper[j])
            if q_new != q_free:
                w_new = 0.0
            out[i, j] = q_new
            out[i, 4 + j] = w_new
        pitch = out[i, p0] + out[i, p1]
        roll = out[i, r0] + out[i, r1]
        on_plate = True
        for k in range(2):
            a_ball = g * math.sin(roll if k == 0 else pitch)
            p = s[i, 8 + k]
            v = s[i, 10 + k]
            out[i, 10 + k] = v + a_ball * dt
            p_new = p + v * dt + a_ball * half_dt2
            out[i, 8 + k] = p_new
            if not abs(p_new) <= half_sizes[k]:
                on_plate = False
        terminated[i] = not on_plate
        reward[i] = STEP_REWARD if on_plate else FALL_REWARD


@functools.cache
def _step_kernel() -> Any:
    """The compiled :func:`_step_loops`, or None when numba does not import (numba is optional:
    the numpy expressions then step every batch)."""
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True)(_step_loops)


def step_dynamics(state: np.ndarray, actions: np.ndarray | int, params: ArmParams) -> StepResult:
    """Advance by one step under discrete actions, shape (...); not checked (0..7 expected).

    The same as :func:`step_with_accelerations` with :func:`action_accelerations`.
    """
    act = np.asarray(actions)
    if act.dtype == np.int64 and act.ndim == 1:
        # The rows of action_accelerations(0..7) (signed zeros and all): one lookup instead of
        # its half-dozen numpy calls.
        return step_with_accelerations(state, _acceleration_table(params)[act], params)
    return step_with_accelerations(state, action_accelerations(actions, params), params)


@functools.lru_cache(maxsize=32)
def _acceleration_table(params: ArmParams) -> np.ndarray:
    """:func:`action_accelerations` of every action, shape (8, 4), read-only."""
    table = action_accelerations(np.arange(2 * N_USED_JOINTS), params)
    table.flags.writeable = False
    return table


def sample_start(
    rng: np.random.Generator, count: int, params: ArmParams, ball_start: str
) -> np.ndarray:
    """Draw ``count`` start states, shape (count, 12).

    The arm is level (all joints 0, plus a uniform offset in ``+-init_joint_noise_rad`` on each
    used joint when that is > 0) and at rest. The ball is at rest at ``x = -side_x / 4`` ('left'),
    ``0`` ('middle') or ``+side_x / 4`` ('right', i.e. +-0.125 m on the thesis's plate) with
    ``y = 0``, or ('random') uniform over the middle half of each side,
    ``|x| <= side_x / 4``, ``|y| <= side_y / 4``.

    One block of shape (count, 6) is drawn whatever the mode (4 joint offsets, then ball x, y),
    so copy 0 of a batch gets exactly what a batch of one would get.
    """
    if ball_start not in BALL_STARTS:
        msg = f'ball_start must be one of {BALL_STARTS}, got {ball_start!r}'
        raise ConfigError(msg)
    u = rng.random((count, N_USED_JOINTS + 2))
    state = np.zeros((count, N_STATE))
    noise = params.init_joint_noise_rad
    if noise > 0.0:
        state[:, JOINT_POS] = noise * (2.0 * u[:, :N_USED_JOINTS] - 1.0)
    quarter_x = 0.25 * params.plate_size_x_m
    quarter_y = 0.25 * params.plate_size_y_m
    if ball_start == 'left':
        state[:, 8] = -quarter_x
    elif ball_start == 'right':
        state[:, 8] = quarter_x
    elif ball_start == 'random':
        state[:, 8] = quarter_x * (2.0 * u[:, N_USED_JOINTS] - 1.0)
        state[:, 9] = quarter_y * (2.0 * u[:, N_USED_JOINTS + 1] - 1.0)
    return state


def full_joint_positions(state: np.ndarray) -> np.ndarray:
    """All 6 joint angles (rad, ``JOINT_NAMES`` order) of states (..., 12), shape (..., 6).

    ``joint_1_s`` and ``joint_6_t`` are held at 0.
    """
    s = np.asarray(state, dtype=np.float64)
    out = np.zeros(s.shape[:-1] + (len(JOINT_NAMES),))
    out[..., list(USED_JOINT_INDICES)] = s[..., JOINT_POS]
    return out


def full_joint_velocities(state: np.ndarray) -> np.ndarray:
    """All 6 joint speeds (rad/s, ``JOINT_NAMES`` order) of states (..., 12), shape (..., 6)."""
    s = np.asarray(state, dtype=np.float64)
    out = np.zeros(s.shape[:-1] + (len(JOINT_NAMES),))
    out[..., list(USED_JOINT_INDICES)] = s[..., JOINT_VEL]
    return out


def plate_pose(joint_positions_rad: np.ndarray, params: ArmParams) -> PlatePose:
    """The plate as the simulation sees it (:func:`idrrl_interfaces.arm_description.plate_pose`
    with ``params``' geometry and plate size)."""
    return _plate_pose(joint_positions_rad, params.geometry, params.plate_half_sizes_m)
