"""The n-link swimmer of Coulom (2002) in a viscous fluid (thesis Sec 3.3), Gymnasium-style.

A chain of ``n`` rigid links (lengths ``l_i``, masses ``m_i``) joined by ``n - 1`` motorised
joints moves in a two-dimensional pool. The fluid resists each link's motion normal to it; the
swimmer has to use that resistance to swim as fast as possible to the right (+x).

Two readings share the physics: the thesis's text (the defaults; domains ``'swimmer<n>'`` and
``'swimmer<n>-body'``) and the author's code (``'swimmer<n>-code'``, ``'swimmer<n>-code-full'``),
which differ in the observation order, the reward, the actions, the state box, the start and
the episode length (see the end).

Geometry: link ``i`` (1..n) runs from end point ``A_{i-1}`` to ``A_i`` at the absolute angle
``theta_i`` (radians, counter-clockwise from +x), with mid point ``G_i`` (its centre of mass)::

    A_i = A_{i-1} + l_i (cos theta_i, sin theta_i)        G_i = (A_{i-1} + A_i) / 2

With all angles 0 the swimmer lies along +x, ``A_0`` at the left end.

Observation (``2n + 2`` floats, Sec 3.3; ``2n`` with ``center_velocity=False``):

    ============  ===================================  =====  ======  =====
    Index         Variable                             Unit   Min     Max
    ============  ===================================  =====  ======  =====
    0 .. n-1      link angles theta_1..theta_n         rad    -pi     pi
    n .. 2n-1     angular velocities of the links      rad/s  -W      W
    2n            centre of mass velocity, x           m/s    -V      V
    2n+1          centre of mass velocity, y           m/s    -V      V
    ============  ===================================  =====  ======  =====

The thesis is not consistent about the width: Sec 3.3 defines 2n + 2 variables (8 for 3 links,
as Sec 4.4.3 counts), while Sec 4.2.1.2 and the captions of Fig 4.8 and 4.10 count 6 for 3 links
and 12 for 6 links, i.e. the body alone. ``center_velocity=False`` (domains
``'swimmer<n>-body'``) gives that 2n-variable reading.

With ``layout='code'`` (the author's code) the same ``2n + 2`` values come in another order:
``[vx, vy, theta_1, omega_1, ..., theta_n, omega_n]``, the centre's velocity first, then each
link's angle and angular velocity (without the first two with ``center_velocity=False``).

Angles are wrapped to [-pi, pi) (the physics keeps them unwrapped). The box of the angles
(``angle_bound``, default pi), of the angular velocities (``W = omega_bound``, default 5 rad/s)
and of the centre's velocity (``V = velocity_bound``, default 1 m/s) bounds what the swimmer
reaches rather than limiting it; it was set from the default swimmers' motion over 10 s
episodes from the default start:

    ======================================  =====  ===========  =============  =========
    policy (50 episodes of 500 steps)       links  max |omega|  99.9% |omega|  99.9% |v|
    ======================================  =====  ===========  =============  =========
    random action every step                3      2.9          2.3            0.30
    random action held for 25 steps         3      6.2          4.8            0.97
    fastest travelling wave found (*)       3      2.5          -              0.33 max
    random action every step                6      3.7          2.2            0.21
    random action held for 25 steps         6      6.1          4.6            0.67
    fastest travelling wave found (*)       6      4.6          -              0.71 max
    ======================================  =====  ===========  =============  =========

(*) torques ``3 sign(sin(2 pi t / P + phi j))`` at joint j, the best of a sweep over period P
and phase lag phi, from the straight start. So 5 rad/s and 1 m/s cover all but the rarest states
(a learner that finds a faster stroke can be given a wider box). Observations can leave the box;
the tile coder clips them onto its edge tiles.

Actions (``3 ** (n - 1)`` discrete; 9 for 3 links, 243 for 6): one of (0, -3, +3) N m at each
joint. Action ``a`` is read in base 3, least significant digit first: digit ``j`` (joint
``j + 1``, between links ``j + 1`` and ``j + 2``) 0 -> 0 N m, 1 -> ``-torque``, 2 ->
``+torque``. So action 0 applies no torque anywhere (neutral, as in Mountain Car), and with 3
links action 5 = 2 + 1 * 3 is (+3, -3) N m. :func:`action_torques` gives the whole table. A
positive torque at joint ``j`` turns link ``j + 1`` counter-clockwise relative to link ``j``
(it acts with ``+u_j`` on link ``j + 1`` and ``-u_j`` on link ``j``).

With ``actions='small'`` (the author's code) there are ``2 (n - 1) + 1`` actions (5 for 3
links, 11 for 6): action 0 applies no torque, actions ``2 j - 1`` and ``2 j`` apply ``-torque``
and ``+torque`` at joint ``j`` alone (:func:`small_action_torques`). ``spec.action_names`` name
every action by its torques either way, e.g. ``'u=(0,+3)'``.

Dynamics (Sec 3.3, after Coulom 2002). With ``f_i`` the force link ``i + 1`` exerts on link
``i`` at ``A_i`` (``f_0 = f_n = 0``: the ends are free), ``F_i`` the fluid force on link ``i``,
``omega_i`` the fluid moment about ``G_i`` and ``u_i`` the joint torques (``u_0 = u_n = 0``)::

    f_i = f_{i-1} - F_i + m_i G_i''                                     (Newton, link i)
    m_i l_i^2 / 12 theta_i'' = det(G_i A_i, f_i + f_{i-1}) + omega_i - u_i + u_{i-1}
    F_i = -k l_i (G_i' . n_i) n_i,    n_i = (-sin theta_i, cos theta_i)
    omega_i = -k theta_i' l_i^3 / 12

(the force and moment of a normal drag ``-k v_normal`` per unit length, integrated along the
link; the thesis prints the inertia as ``m_i l_i / 12``, a typo for ``m_i l_i^2 / 12``). Every
``G_i''`` is linear in the ``n + 2`` unknowns ``(A_0'', theta_1'', ..., theta_n'')``, so
``f_n = 0`` (2 equations) and the ``n`` moment equations form ``n + 2`` linear equations, solved
at every integration sub-step. Integration as in Coulom's reference: explicit Euler with
``substeps`` (default 8) sub-steps of ``dt_s / substeps`` (0.0025 s) per control step of
``dt_s`` (default 0.02 s); the action is held during the control step.

Two implementations of the control step exist (keyword ``physics``): ``'numpy'``, the reference
(:func:`control_step_numpy`: batched array operations and LAPACK's solve, bound by numpy's
per-call overhead: ~1.2 ms per step of 20 3-link swimmers), and ``'numba'``, a compiled kernel
of the same equations that loops over the copies and the sub-steps and solves the n + 2
equations by Gaussian elimination with partial pivoting (~15-30x faster; compiled on first use,
then loaded from numba's on-disk cache). The default is ``'numba'`` when numba imports, else
``'numpy'``. They round differently, so they agree to ~1e-13 (absolute) rather than bit for bit
(test_swimmer_kernel.py holds them to 1e-9 relative, from identical states and along 500-step
trajectories); within one implementation every copy's arithmetic is independent of the batch.

Reward: the distance (m) the centre of mass moved in +x during the step (negative when it moved
left). ``spec.r_max`` (the R_max of IDRRL's optimism, Sec 4.3.3) is ``velocity_bound * dt_s``
(0.02 m by default): the largest one-step reward of a swimmer inside the state box. With
``reward='velocity'`` (the author's code) the reward is instead the x velocity (m/s) of the
centre of mass at the end of the step (observation index 0 with ``layout='code'``), and
``spec.r_max`` is ``velocity_bound``.

Start state (seeded): the swimmer at rest (all velocities 0), its centre of mass at the origin,
each link angle drawn uniformly from [-``start_angle``, ``start_angle``] (default pi/8 rad:
roughly stretched out along +x, a slightly different posture every episode). ``start_angle = 0``
starts every episode straight along +x.

Episode end: there is no terminal state. Episodes are truncated after ``max_episode_steps``
control steps (default 500, i.e. 10 s of swimming; the thesis does not give its episode
length); ``terminated`` is always False, so learners bootstrap from the last state.

Stepping an ended episode is an error (:class:`~idrrl_learner.errors.IdrrlError`): call
``reset`` (single env) or ``reset_where`` (vector env) first.

Seeding: ``reset(seed=s)`` reseeds one :class:`numpy.random.Generator`; ``reset()`` without a
seed continues the current generator (one from fresh OS entropy is made if there is none). A
generator can also be injected through the constructor's ``rng``. :class:`SwimmerEnv` and copy 0
of :class:`SwimmerVectorEnv` draw start states from the same sampler in the same order and share
the physics code, so with the same seed, actions and ``physics`` their first episodes are
bit-identical.

Parameters (both environments): ``n_links`` (>= 1), ``k`` (viscous friction, default 10),
``lengths`` and ``masses`` (one value for all links or one per link; default 1 m and 1 kg),
``dt_s``, ``substeps``, ``torque`` (default 3 N m), ``omega_bound``, ``velocity_bound``,
``start_angle``, ``max_episode_steps``, ``center_velocity`` (default True), ``layout``
(``'text'`` or ``'code'``), ``reward`` (``'displacement'`` or ``'velocity'``), ``actions``
(``'full'`` or ``'small'``), ``angle_bound`` (default pi), ``physics`` (``'numba'``,
``'numpy'`` or None for the default, see Integration above). Domain names: ``'swimmer3'``,
``'swimmer6'`` and in general ``'swimmer<n>'`` for 2 <= n <= 10, and ``'swimmer<n>-body'``
without the centre's velocity (see :func:`swimmer_domain_name`).

The author's code (curranw/Core, ``Domains/Swimmers``, Coulom's swimmer; domains
``'swimmer<n>-code'`` with the small action set and ``'swimmer<n>-code-full'`` with the
``3 ** (n - 1)`` set): ``layout='code'``, ``reward='velocity'``, ``center_velocity=True``, the
box ``angle_bound=3.2`` rad, ``omega_bound=8`` rad/s, ``velocity_bound=1`` m/s, starts with
``start_angle=1.0`` rad (at rest, each angle uniform in [-1, 1]) and 1,500-step (30 s)
episodes; the physics is this module's. docs/domains-as-coded.md compares the two readings.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from idrrl_common.validation import check_int as _check_int
from idrrl_learner.domains.base import (
    DomainSpec,
    check_actions,
    check_can_step,
    check_reset_mask,
)
from idrrl_learner.errors import ConfigError, IdrrlError

DEFAULT_K = 10.0
DEFAULT_DT_S = 0.02
DEFAULT_SUBSTEPS = 8
DEFAULT_TORQUE = 3.0
DEFAULT_OMEGA_BOUND = 5.0
DEFAULT_VELOCITY_BOUND = 1.0
DEFAULT_START_ANGLE = math.pi / 8
DEFAULT_MAX_EPISODE_STEPS = 500
MAX_LINKS = 10  # 3^9 = 19,683 actions: beyond that one weight row per state is unwieldy

LAYOUTS = ('text', 'code')
REWARDS = ('displacement', 'velocity')
ACTION_SETS = ('full', 'small')
PHYSICS = ('numba', 'numpy')  # the compiled kernel, the numpy reference
# The author's code (the '-code' domains): its state box, start and episode length.
CODE_ANGLE_BOUND = 3.2
CODE_OMEGA_BOUND = 8.0
CODE_START_ANGLE = 1.0
CODE_MAX_EPISODE_STEPS = 1500


def _check_real(name: str, value: object, *, positive: bool = True,
                allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        msg = f'{name} must be a number, got {value!r} ({type(value).__name__})'
        raise ConfigError(msg)
    v = float(value)
    ok = math.isfinite(v) and (not positive or v > 0.0 or (allow_zero and v == 0.0))
    if not ok:
        expected = 'finite' + (' and >= 0' if allow_zero else ' and > 0') if positive else 'finite'
        msg = f'{name} must be {expected}, got {value!r}'
        raise ConfigError(msg)
    return v


def _per_link(name: str, value: float | Sequence[float], n: int) -> np.ndarray:
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        out = np.full(n, _check_real(name, value))
    else:
        try:
            # A bool lands here too, on purpose: enumerate's TypeError becomes the ConfigError.
            out = np.array([_check_real(f'{name}[{i}]', v)
                            for i, v in enumerate(value)])  # type: ignore[arg-type]
        except TypeError as err:
            msg = f'{name} must be a positive number or one per link, got {value!r}'
            raise ConfigError(msg) from err
        if out.shape != (n,):
            msg = f'{name} must have one value per link ({n}), got {len(out)}'
            raise ConfigError(msg)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class SwimmerParams:
    """Physical parameters of an n-link swimmer, validated on construction.

    Attributes:
        n_links: Number of links n (>= 1); n - 1 joints.
        lengths: Link lengths l_i, m (array of n, read-only).
        masses: Link masses m_i, kg (array of n, read-only).
        k: Viscous friction coefficient, N s / m^2 (>= 0; 0 is a swimmer in vacuum).
        dt_s: Control step, s.
        substeps: Explicit-Euler sub-steps per control step.
        torque: Magnitude of the joint torques, N m.
    """

    n_links: int
    lengths: np.ndarray
    masses: np.ndarray
    k: float
    dt_s: float
    substeps: int
    torque: float

    @classmethod
    def make(cls, n_links: int = 3, *, k: float = DEFAULT_K,
             lengths: float | Sequence[float] = 1.0, masses: float | Sequence[float] = 1.0,
             dt_s: float = DEFAULT_DT_S, substeps: int = DEFAULT_SUBSTEPS,
             torque: float = DEFAULT_TORQUE) -> SwimmerParams:
        """Validate and build; ``lengths`` / ``masses`` may be one number for every link."""
        n = _check_int('n_links', n_links, 1, MAX_LINKS)
        return cls(n, _per_link('lengths', lengths, n), _per_link('masses', masses, n),
                   _check_real('k', k, allow_zero=True), _check_real('dt_s', dt_s),
                   _check_int('substeps', substeps, 1), _check_real('torque', torque))

    @property
    def n_joints(self) -> int:
        return self.n_links - 1

    @property
    def n_actions(self) -> int:
        return int(3 ** self.n_joints)

    @property
    def total_mass(self) -> float:
        return float(self.masses.sum())


class _Consts:
    """Matrices that depend only on lengths and masses (precomputed once per environment)."""

    def __init__(self, p: SwimmerParams) -> None:
        n = p.n_links
        lk, m = p.lengths, p.masses
        # W[i, j]: weight of link j's direction in the position of G_i relative to A_0.
        w = np.tril(np.broadcast_to(lk, (n, n)), -1) + np.diag(lk / 2.0)
        cum = np.tril(np.ones((n, n)))            # cum[i, k] = 1 for k <= i
        self.m = m
        self.lengths = lk
        self.l_half = lk / 2.0
        self.inertia = m * lk**2 / 12.0
        kmat = cum @ (m[:, None] * w)             # K[i, j] = sum_{k <= i} m_k W[k, j]
        shifted = np.vstack([np.zeros((1, n)), kmat[:-1]])
        self.s_mat = kmat + shifted               # coefficients of f_i + f_{i-1}
        self.k_last = kmat[-1]                    # coefficients of f_n
        mc = np.cumsum(m)
        self.m_sum = mc + np.concatenate([[0.0], mc[:-1]])
        self.m_total = float(mc[-1])
        self.drag_l = p.k * lk                    # F_i = -k l_i v_n n_i
        self.drag_rot = p.k * lk**3 / 12.0        # omega_i = -k l_i^3 / 12 theta_i'
        self.mass_frac = m / self.m_total
        self.eye_inertia = np.diag(self.inertia)
        # The arguments of the compiled kernel that follow the state and the torques.
        self.kernel_args = (self.lengths, self.m, self.inertia, self.s_mat, self.k_last,
                            self.m_sum, self.m_total, self.drag_l, self.drag_rot)

    def along(self, x: np.ndarray) -> np.ndarray:
        """``sum_j W[i, j] x_j`` for every link i, batched: the part of a quantity at ``G_i``
        summed from the links before it and half of link i itself.

        A running sum, not a matrix product: its rounding does not depend on the batch size, so
        copy 0 of a batch is bit-identical to a batch of one.
        """
        lx = self.lengths * x
        centres: np.ndarray = np.cumsum(lx, axis=1) - 0.5 * lx
        return centres


def action_torques(n_links: int, torque: float = DEFAULT_TORQUE) -> np.ndarray:
    """Joint torques (N m) of every action: shape (3 ** (n_links - 1), n_links - 1).

    Row ``a`` holds the torques of action ``a``: base-3 digits of ``a``, least significant
    first, digit 0 -> 0, 1 -> -torque, 2 -> +torque.
    """
    n = _check_int('n_links', n_links, 1, MAX_LINKS)
    j = n - 1
    a = np.arange(3**j)
    digits = (a[:, None] // (3 ** np.arange(j))[None, :]) % 3
    table: np.ndarray = np.array([0.0, -1.0, 1.0])[digits] * float(torque)
    return table


def small_action_torques(n_links: int, torque: float = DEFAULT_TORQUE) -> np.ndarray:
    """Joint torques (N m) of the small action set: shape (2 (n_links - 1) + 1, n_links - 1).

    Row 0 applies no torque; rows ``2 j - 1`` and ``2 j`` apply ``-torque`` and ``+torque`` at
    joint ``j`` (1 .. n_links - 1) and none at the other joints.
    """
    n = _check_int('n_links', n_links, 1, MAX_LINKS)
    j = n - 1
    table = np.zeros((2 * j + 1, j))
    joint = np.arange(j)
    table[2 * joint + 1, joint] = -float(torque)
    table[2 * joint + 2, joint] = float(torque)
    return table


def _check_choice(name: str, value: object, choices: tuple[str, ...]) -> str:
    if value not in choices:
        msg = f'{name} must be one of {choices}, got {value!r}'
        raise ConfigError(msg)
    return str(value)


def action_table(n_links: int, torque: float = DEFAULT_TORQUE,
                 actions: str = 'full') -> np.ndarray:
    """The torques of every action of the set ``actions``: :func:`action_torques` for
    ``'full'``, :func:`small_action_torques` for ``'small'``."""
    actions = _check_choice('actions', actions, ACTION_SETS)
    if actions == 'small':
        return small_action_torques(n_links, torque)
    return action_torques(n_links, torque)


def torques_to_action(signs: Sequence[int]) -> int:
    """Action index of per-joint torque signs (each -1, 0 or +1), the inverse of the table."""
    digit = {0: 0, -1: 1, 1: 2}
    total = 0
    for j, s in enumerate(signs):
        if s not in digit:
            msg = f'torque signs must be -1, 0 or +1, got {s!r} at joint {j + 1}'
            raise ConfigError(msg)
        total += digit[int(s)] * 3**j
    return total


def accelerations_numpy(consts: _Consts, theta: np.ndarray, omega: np.ndarray,
                        v0: np.ndarray, torques: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve the n + 2 linear equations of Sec 3.3 for a batch of swimmers (the numpy
    reference; :func:`accelerations` chooses the implementation).

    Args:
        consts: Precomputed matrices of the swimmer.
        theta: Link angles, shape (B, n).
        omega: Link angular velocities, shape (B, n).
        v0: Velocity of the end point A_0, shape (B, 2).
        torques: Joint torques u_1..u_{n-1}, shape (B, n - 1).

    Returns:
        ``(a0, alpha)``: the acceleration of A_0 (B, 2) and the angular accelerations (B, n).
    """
    b, n = theta.shape
    c, s = np.cos(theta), np.sin(theta)
    # Velocity of every G_i: A_0' + sum_j W[i, j] theta_j' n_j, n_j = (-sin, cos).
    gdx = v0[:, :1] - consts.along(omega * s)
    gdy = v0[:, 1:] + consts.along(omega * c)
    vn = c * gdy - s * gdx                        # normal velocity of G_i
    drag = consts.drag_l * vn
    fx, fy = drag * s, -drag * c                  # F_i = -k l_i vn_i n_i
    # Known part of G_i'': -sum_j W[i, j] theta_j'^2 u_j.
    w2 = omega * omega
    cx = -consts.along(w2 * c)
    cy = -consts.along(w2 * s)
    # f_i = sum_{k <= i} (m_k G_k'' - F_k): its known part q_i.
    qx = np.cumsum(consts.m * cx - fx, axis=1)
    qy = np.cumsum(consts.m * cy - fy, axis=1)
    qsx = qx.copy()
    qsy = qy.copy()
    qsx[:, 1:] += qx[:, :-1]
    qsy[:, 1:] += qy[:, :-1]
    mat = np.empty((b, n + 2, n + 2))
    rhs = np.empty((b, n + 2))
    # f_n = 0 (x and y): M a0 + sum_j K[n, j] theta_j'' n_j + q_n = 0.
    mat[:, 0, 0] = consts.m_total
    mat[:, 0, 1] = 0.0
    mat[:, 0, 2:] = -consts.k_last * s
    mat[:, 1, 0] = 0.0
    mat[:, 1, 1] = consts.m_total
    mat[:, 1, 2:] = consts.k_last * c
    rhs[:, 0] = -qx[:, -1]
    rhs[:, 1] = -qy[:, -1]
    # Moments about G_i:
    #   I_i theta_i'' - (l_i / 2) det(u_i, f_i + f_{i-1}) = omega_i - u_i + u_{i-1}.
    lh = consts.l_half
    mat[:, 2:, 0] = lh * consts.m_sum * s
    mat[:, 2:, 1] = -lh * consts.m_sum * c
    cos_diff = c[:, :, None] * c[:, None, :] + s[:, :, None] * s[:, None, :]
    mat[:, 2:, 2:] = consts.eye_inertia - (lh[:, None] * consts.s_mat) * cos_diff
    joint = np.zeros((b, n + 1))
    joint[:, 1:n] = torques
    rhs[:, 2:] = (-consts.drag_rot * omega - joint[:, 1:] + joint[:, :-1]
                  + lh * (c * qsy - s * qsx))
    x = np.linalg.solve(mat, rhs[:, :, None])[:, :, 0]
    return x[:, :2], x[:, 2:]


def control_step_numpy(consts: _Consts, p: SwimmerParams, pos0: np.ndarray, v0: np.ndarray,
                       theta: np.ndarray, omega: np.ndarray, torques: np.ndarray) -> None:
    """Advance a batch by one control step (``p.substeps`` explicit-Euler sub-steps), in place
    (the numpy reference; :func:`control_step` chooses the implementation)."""
    h = p.dt_s / p.substeps
    for _ in range(p.substeps):
        a0, alpha = accelerations_numpy(consts, theta, omega, v0, torques)
        pos0 += h * v0
        theta += h * omega
        v0 += h * a0
        omega += h * alpha


def _control_step_kernel(pos0: np.ndarray, v0: np.ndarray, theta: np.ndarray,
                         omega: np.ndarray, torques: np.ndarray, lengths: np.ndarray,
                         masses: np.ndarray, inertia: np.ndarray, s_mat: np.ndarray,
                         k_last: np.ndarray, m_sum: np.ndarray, m_total: float,
                         drag_l: np.ndarray, drag_rot: np.ndarray, h: float, substeps: int,
                         last: np.ndarray) -> None:
    """:func:`control_step_numpy` as loops, for numba (:func:`_numba_kernel` compiles it).

    The same equations in the same order, one copy at a time: a copy's arithmetic does not
    depend on the batch, so copy 0 of a batch is bit-identical to a batch of one. The n + 2
    equations are solved by Gaussian elimination with partial pivoting (LAPACK's LU rounds
    differently: the two implementations agree to ~1e-13, not bit for bit). ``last`` (B, n + 2)
    receives the solution ``(A_0'', theta'')`` of the last sub-step. Plain Python without
    numba (slow, but the same numbers).
    """
    b, n = theta.shape
    size = n + 2
    c = np.empty(n)
    s = np.empty(n)
    gdx = np.empty(n)
    gdy = np.empty(n)
    cx = np.empty(n)
    cy = np.empty(n)
    qx = np.empty(n)
    qy = np.empty(n)
    joint = np.zeros(n + 1)
    mat = np.empty((size, size))
    rhs = np.empty(size)
    x = np.empty(size)
    for e in range(b):
        for j in range(n - 1):
            joint[j + 1] = torques[e, j]
        for _ in range(substeps):
            for i in range(n):
                c[i] = math.cos(theta[e, i])
                s[i] = math.sin(theta[e, i])
            # The running sums of _Consts.along: sum_{j < i} l_j x_j + l_i x_i / 2.
            acc_gx = 0.0
            acc_gy = 0.0
            acc_cx = 0.0
            acc_cy = 0.0
            for i in range(n):
                w = omega[e, i]
                lx = lengths[i] * (w * s[i])
                acc_gx += lx
                gdx[i] = v0[e, 0] - (acc_gx - 0.5 * lx)
                lx = lengths[i] * (w * c[i])
                acc_gy += lx
                gdy[i] = v0[e, 1] + (acc_gy - 0.5 * lx)
                w2 = w * w
                lx = lengths[i] * (w2 * c[i])
                acc_cx += lx
                cx[i] = -(acc_cx - 0.5 * lx)
                lx = lengths[i] * (w2 * s[i])
                acc_cy += lx
                cy[i] = -(acc_cy - 0.5 * lx)
            # f_i's known part q_i = sum_{k <= i} (m_k G_k'' - F_k), F_k = -k l_k vn_k n_k.
            sum_x = 0.0
            sum_y = 0.0
            for i in range(n):
                drag = drag_l[i] * (c[i] * gdy[i] - s[i] * gdx[i])
                sum_x += masses[i] * cx[i] - drag * s[i]
                sum_y += masses[i] * cy[i] - (-drag * c[i])
                qx[i] = sum_x
                qy[i] = sum_y
            mat[0, 0] = m_total
            mat[0, 1] = 0.0
            mat[1, 0] = 0.0
            mat[1, 1] = m_total
            for j in range(n):
                mat[0, 2 + j] = -k_last[j] * s[j]
                mat[1, 2 + j] = k_last[j] * c[j]
            rhs[0] = -qx[n - 1]
            rhs[1] = -qy[n - 1]
            for i in range(n):
                lh = 0.5 * lengths[i]
                mat[2 + i, 0] = lh * m_sum[i] * s[i]
                mat[2 + i, 1] = -lh * m_sum[i] * c[i]
                for j in range(n):
                    cos_diff = c[i] * c[j] + s[i] * s[j]
                    diag = inertia[i] if i == j else 0.0
                    mat[2 + i, 2 + j] = diag - (lh * s_mat[i, j]) * cos_diff
                qsx = qx[i] + qx[i - 1] if i > 0 else qx[i]
                qsy = qy[i] + qy[i - 1] if i > 0 else qy[i]
                rhs[2 + i] = (-drag_rot[i] * omega[e, i] - joint[i + 1] + joint[i]
                              + lh * (c[i] * qsy - s[i] * qsx))
            # Gaussian elimination with partial pivoting, then back substitution.
            for k in range(size):
                p = k
                best = abs(mat[k, k])
                for r in range(k + 1, size):
                    if abs(mat[r, k]) > best:
                        best = abs(mat[r, k])
                        p = r
                if p != k:
                    for col in range(k, size):
                        tmp = mat[k, col]
                        mat[k, col] = mat[p, col]
                        mat[p, col] = tmp
                    tmp = rhs[k]
                    rhs[k] = rhs[p]
                    rhs[p] = tmp
                for r in range(k + 1, size):
                    f = mat[r, k] / mat[k, k]
                    if f != 0.0:
                        for col in range(k + 1, size):
                            mat[r, col] -= f * mat[k, col]
                        rhs[r] -= f * rhs[k]
            for k in range(size - 1, -1, -1):
                acc = rhs[k]
                for col in range(k + 1, size):
                    acc -= mat[k, col] * x[col]
                x[k] = acc / mat[k, k]
            pos0[e, 0] += h * v0[e, 0]
            pos0[e, 1] += h * v0[e, 1]
            for i in range(n):
                theta[e, i] += h * omega[e, i]
            v0[e, 0] += h * x[0]
            v0[e, 1] += h * x[1]
            for i in range(n):
                omega[e, i] += h * x[2 + i]
        for k in range(size):
            last[e, k] = x[k]


@functools.cache
def _numba_kernel() -> Callable[..., None] | None:
    """The compiled :func:`_control_step_kernel`, or None when numba does not import.

    numba is optional: imported here, on first use, not with the module. The first call of
    the kernel compiles it (a few seconds) or loads it from numba's on-disk cache.
    """
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True)(_control_step_kernel)


def default_physics() -> str:
    """``'numba'`` when numba imports, else ``'numpy'``: the default of ``physics``."""
    return 'numba' if _numba_kernel() is not None else 'numpy'


def resolve_physics(physics: str | None) -> str:
    """``physics`` checked (``'numba'`` or ``'numpy'``; None for :func:`default_physics`)."""
    if physics is None:
        return default_physics()
    physics = _check_choice('physics', physics, PHYSICS)
    if physics == 'numba' and _numba_kernel() is None:
        msg = "physics='numba' needs the numba package; install it or use physics='numpy'"
        raise ConfigError(msg)
    return physics


def control_step(consts: _Consts, p: SwimmerParams, pos0: np.ndarray, v0: np.ndarray,
                 theta: np.ndarray, omega: np.ndarray, torques: np.ndarray, *,
                 physics: str | None = None) -> None:
    """Advance a batch by one control step (``p.substeps`` explicit-Euler sub-steps), in place.

    ``physics``: ``'numba'`` (the compiled kernel), ``'numpy'`` (:func:`control_step_numpy`)
    or None for :func:`default_physics`. ``pos0``, ``v0``, ``theta``, ``omega`` are float64
    arrays (B, 2) / (B, n), ``torques`` (B, n - 1).
    """
    if resolve_physics(physics) == 'numpy':
        control_step_numpy(consts, p, pos0, v0, theta, omega, torques)
        return
    kernel = _numba_kernel()
    assert kernel is not None  # resolve_physics checked it
    last = np.empty((theta.shape[0], p.n_links + 2))
    kernel(pos0, v0, theta, omega, np.asarray(torques, dtype=np.float64), *consts.kernel_args,
           p.dt_s / p.substeps, p.substeps, last)


def accelerations(consts: _Consts, theta: np.ndarray, omega: np.ndarray, v0: np.ndarray,
                  torques: np.ndarray, *,
                  physics: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Solve the n + 2 linear equations of Sec 3.3 for a batch of swimmers.

    Args:
        consts: Precomputed matrices of the swimmer.
        theta: Link angles, shape (B, n).
        omega: Link angular velocities, shape (B, n).
        v0: Velocity of the end point A_0, shape (B, 2).
        torques: Joint torques u_1..u_{n-1}, shape (B, n - 1).
        physics: ``'numba'``, ``'numpy'`` or None for :func:`default_physics`, as in
            :func:`control_step`.

    Returns:
        ``(a0, alpha)``: the acceleration of A_0 (B, 2) and the angular accelerations (B, n).
    """
    if resolve_physics(physics) == 'numpy':
        return accelerations_numpy(consts, theta, omega, v0, torques)
    kernel = _numba_kernel()
    assert kernel is not None
    b, n = theta.shape
    last = np.empty((b, n + 2))
    # One sub-step of length 0 on copies: the state stays, ``last`` gets its accelerations.
    kernel(np.zeros((b, 2)), np.array(v0, dtype=np.float64), np.array(theta, dtype=np.float64),
           np.array(omega, dtype=np.float64), np.asarray(torques, dtype=np.float64),
           *consts.kernel_args, 0.0, 1, last)
    return last[:, :2], last[:, 2:]


def center_of_mass(consts: _Consts, pos0: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Centre of mass (B, 2) of swimmers with end point A_0 at ``pos0`` (B, 2)."""
    gx = consts.along(np.cos(theta))
    gy = consts.along(np.sin(theta))
    return np.stack([pos0[:, 0] + (consts.mass_frac * gx).sum(axis=1),
                     pos0[:, 1] + (consts.mass_frac * gy).sum(axis=1)], axis=1)


def center_velocity(consts: _Consts, v0: np.ndarray, theta: np.ndarray,
                    omega: np.ndarray) -> np.ndarray:
    """Velocity of the centre of mass (B, 2)."""
    gdx = consts.along(omega * np.sin(theta))
    gdy = consts.along(omega * np.cos(theta))
    return np.stack([v0[:, 0] - (consts.mass_frac * gdx).sum(axis=1),
                     v0[:, 1] + (consts.mass_frac * gdy).sum(axis=1)], axis=1)


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    wrapped: np.ndarray = (theta + math.pi) % (2.0 * math.pi) - math.pi
    return wrapped


def swimmer_domain_name(n_links: int, center_velocity: bool = True, *, layout: str = 'text',
                        reward: str = 'displacement', actions: str = 'full') -> str:
    """The registered name: ``'swimmer<n>'``, or ``'swimmer<n>-body'`` without the centre's
    velocity in the observation; ``'swimmer<n>-code'`` (small action set) and
    ``'swimmer<n>-code-full'`` for the author's code (``layout='code'``,
    ``reward='velocity'``). Another mix of the three keywords is named by the ones that
    differ from the thesis's reading, e.g. ``'swimmer3[reward=velocity]'``."""
    n = _check_int('n_links', n_links, 1, MAX_LINKS)
    variant = (_check_choice('layout', layout, LAYOUTS),
               _check_choice('reward', reward, REWARDS),
               _check_choice('actions', actions, ACTION_SETS))
    body = '' if center_velocity else '-body'
    if variant == ('text', 'displacement', 'full'):
        return f'swimmer{n}{body}'
    if variant[:2] == ('code', 'velocity'):
        return f'swimmer{n}-code{"-full" if actions == "full" else ""}{body}'
    diff = [f'{k}={v}' for k, v, t in zip(('layout', 'reward', 'actions'), variant,
                                          ('text', 'displacement', 'full'), strict=True)
            if v != t]
    return f'swimmer{n}{body}[{",".join(diff)}]'


def _action_name(row: np.ndarray) -> str:
    return 'u=(' + ','.join(f'{v:+g}' if v else '0' for v in row) + ')'


def swimmer_spec(params: SwimmerParams, max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
                 omega_bound: float = DEFAULT_OMEGA_BOUND,
                 velocity_bound: float = DEFAULT_VELOCITY_BOUND,
                 center_velocity: bool = True, *, layout: str = 'text',
                 reward: str = 'displacement', actions: str = 'full',
                 angle_bound: float = math.pi) -> DomainSpec:
    """The DomainSpec of a swimmer: the state box, the action names and r_max."""
    n = params.n_links
    if not isinstance(center_velocity, (bool, np.bool_)):
        msg = f'center_velocity must be a bool, got {center_velocity!r}'
        raise ConfigError(msg)
    name = swimmer_domain_name(n, bool(center_velocity), layout=layout, reward=reward,
                               actions=actions)
    width = 2 * n + 2 if center_velocity else 2 * n
    max_episode_steps = _check_int('max_episode_steps', max_episode_steps, 1)
    omega_bound = _check_real('omega_bound', omega_bound)
    velocity_bound = _check_real('velocity_bound', velocity_bound)
    angle_bound = _check_real('angle_bound', angle_bound)
    if layout == 'text':
        low = np.array([-angle_bound] * n + [-omega_bound] * n + [-velocity_bound] * 2)[:width]
        high = np.array([angle_bound] * n + [omega_bound] * n + [velocity_bound] * 2)[:width]
        names = (tuple(f'theta{i + 1}_rad' for i in range(n))
                 + tuple(f'omega{i + 1}_rad_s' for i in range(n))
                 + ('vx_m_s', 'vy_m_s'))[:width]
    else:
        # The author's order: the centre's velocity, then (theta_i, omega_i) link by link.
        skip = 2 * n + 2 - width
        high = np.array([velocity_bound] * 2 + [angle_bound, omega_bound] * n)[skip:]
        low = -high
        names = (('vx_m_s', 'vy_m_s')
                 + tuple(v for i in range(n) for v in (f'theta{i + 1}_rad',
                                                       f'omega{i + 1}_rad_s')))[skip:]
    low.flags.writeable = False
    high.flags.writeable = False
    table = action_table(n, params.torque, actions)
    return DomainSpec(
        name=name,
        state_low=low,
        state_high=high,
        state_names=names,
        n_actions=len(table),
        action_names=tuple(_action_name(row) for row in table),
        max_episode_steps=max_episode_steps,
        # A centre inside the speed box moves at most this far in one step, and at most this
        # fast.
        r_max=velocity_bound * params.dt_s if reward == 'displacement' else velocity_bound,
    )


def sample_start(rng: np.random.Generator, count: int, n_links: int,
                 start_angle: float) -> np.ndarray:
    """Link angles (count, n_links) of ``count`` start postures, each uniform in +-start_angle.

    Copy ``i`` draws right after copy ``i - 1``, so copy 0 of a batch gets what a batch of one
    would get.
    """
    u = rng.random((count, n_links))
    return start_angle * (2.0 * u - 1.0)


class _Batch:
    """State and stepping shared by both environments (B copies; B = 1 for SwimmerEnv)."""

    def __init__(self, num_envs: int, n_links: int, k: float,
                 lengths: float | Sequence[float], masses: float | Sequence[float], dt_s: float,
                 substeps: int, torque: float, omega_bound: float, velocity_bound: float,
                 start_angle: float, max_episode_steps: int, center_velocity: bool,
                 rng: np.random.Generator | None, *, layout: str = 'text',
                 reward: str = 'displacement', actions: str = 'full',
                 angle_bound: float = math.pi, physics: str | None = None) -> None:
        self.physics = resolve_physics(physics)
        self.params = SwimmerParams.make(n_links, k=k, lengths=lengths, masses=masses,
                                         dt_s=dt_s, substeps=substeps, torque=torque)
        self.spec = swimmer_spec(self.params, max_episode_steps, omega_bound, velocity_bound,
                                 center_velocity, layout=layout, reward=reward,
                                 actions=actions, angle_bound=angle_bound)
        self.center_velocity = bool(center_velocity)
        self.layout = layout
        self.reward = reward
        self.actions = actions
        self.start_angle = _check_real('start_angle', start_angle, allow_zero=True)
        if self.start_angle > math.pi:
            msg = f'start_angle must be in [0, pi], got {start_angle!r}'
            raise ConfigError(msg)
        self.max_episode_steps = self.spec.max_episode_steps
        self.n_links = self.params.n_links
        self._consts = _Consts(self.params)
        self._table = action_table(self.n_links, self.params.torque, actions)
        self._rng = rng
        b, n = num_envs, self.n_links
        self.pos0 = np.zeros((b, 2))
        self.v0 = np.zeros((b, 2))
        self.theta = np.zeros((b, n))
        self.omega = np.zeros((b, n))
        self.steps = np.zeros(b, dtype=np.int64)
        self.done = np.zeros(b, dtype=bool)
        self.started = False

    def seed(self, seed: int | None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()

    def restart(self, mask: np.ndarray | None) -> None:
        if self._rng is None:
            msg = 'the swimmer was restarted before reset(); call reset() first'
            raise IdrrlError(msg)
        count = self.theta.shape[0] if mask is None else int(mask.sum())
        if count == 0:
            return
        sel = slice(None) if mask is None else mask
        theta = sample_start(self._rng, count, self.n_links, self.start_angle)
        # Put the centre of mass at the origin: A_0 = -(centre of mass relative to A_0).
        self.pos0[sel] = -center_of_mass(self._consts, np.zeros((count, 2)), theta)
        self.theta[sel] = theta
        self.v0[sel] = 0.0
        self.omega[sel] = 0.0
        self.steps[sel] = 0
        self.done[sel] = False

    def obs(self) -> np.ndarray:
        if self.layout == 'code':
            b, n = self.theta.shape
            links = np.stack([wrap_angle(self.theta), self.omega], axis=2).reshape(b, 2 * n)
            if not self.center_velocity:
                return links
            vel = center_velocity(self._consts, self.v0, self.theta, self.omega)
            return np.concatenate([vel, links], axis=1)
        parts = [wrap_angle(self.theta), self.omega]
        if self.center_velocity:
            parts.append(center_velocity(self._consts, self.v0, self.theta, self.omega))
        return np.concatenate(parts, axis=1)

    def com(self) -> np.ndarray:
        return center_of_mass(self._consts, self.pos0, self.theta)

    def step(self, actions: np.ndarray) -> np.ndarray:
        """Advance every copy by one control step; returns the reward (B,)."""
        if self.reward == 'velocity':
            control_step(self._consts, self.params, self.pos0, self.v0, self.theta,
                         self.omega, self._table[actions], physics=self.physics)
            self.steps += 1
            return center_velocity(self._consts, self.v0, self.theta, self.omega)[:, 0]
        x_before = self.com()[:, 0]
        control_step(self._consts, self.params, self.pos0, self.v0, self.theta, self.omega,
                     self._table[actions], physics=self.physics)
        self.steps += 1
        dx: np.ndarray = self.com()[:, 0] - x_before
        return dx


_DEFAULTS: dict[str, Any] = {
    'k': DEFAULT_K, 'lengths': 1.0, 'masses': 1.0, 'dt_s': DEFAULT_DT_S,
    'substeps': DEFAULT_SUBSTEPS, 'torque': DEFAULT_TORQUE, 'omega_bound': DEFAULT_OMEGA_BOUND,
    'velocity_bound': DEFAULT_VELOCITY_BOUND, 'start_angle': DEFAULT_START_ANGLE,
    'max_episode_steps': DEFAULT_MAX_EPISODE_STEPS,
}


class SwimmerEnv:
    """One swimmer episode at a time, Gymnasium-style (see the module docstring).

    Keyword arguments are the parameters listed in the module docstring.
    """

    def __init__(self, n_links: int = 3, *, k: float = DEFAULT_K,
                 lengths: float | Sequence[float] = 1.0, masses: float | Sequence[float] = 1.0,
                 dt_s: float = DEFAULT_DT_S, substeps: int = DEFAULT_SUBSTEPS,
                 torque: float = DEFAULT_TORQUE, omega_bound: float = DEFAULT_OMEGA_BOUND,
                 velocity_bound: float = DEFAULT_VELOCITY_BOUND,
                 start_angle: float = DEFAULT_START_ANGLE,
                 max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
                 center_velocity: bool = True, layout: str = 'text',
                 reward: str = 'displacement', actions: str = 'full',
                 angle_bound: float = math.pi, physics: str | None = None,
                 rng: np.random.Generator | None = None) -> None:
        # A batch of one, so that the arithmetic is that of copy 0 of the vector env.
        self._b = _Batch(1, n_links, k, lengths, masses, dt_s, substeps, torque, omega_bound,
                         velocity_bound, start_angle, max_episode_steps, center_velocity, rng,
                         layout=layout, reward=reward, actions=actions, angle_bound=angle_bound,
                         physics=physics)
        self.spec = self._b.spec
        self.params = self._b.params
        self.physics = self._b.physics
        self.max_episode_steps = self._b.max_episode_steps

    @property
    def elapsed_steps(self) -> int:
        """Steps taken in the current episode."""
        return int(self._b.steps[0])

    @property
    def center_of_mass(self) -> np.ndarray:
        """Position (x, y) of the centre of mass, m (a copy)."""
        com: np.ndarray = self._b.com()[0]
        return com

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; returns ``(obs, info)``. ``seed`` reseeds the generator."""
        self._b.seed(seed)
        self._b.restart(None)
        self._b.started = True
        return self._b.obs()[0], {'elapsed_steps': 0}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action``; returns ``(obs, reward, terminated, truncated, info)``.

        ``terminated`` is always False (the swimmer has no goal); ``info`` holds
        ``elapsed_steps`` and the centre of mass ``x_m``, ``y_m``.
        """
        if not self._b.started:
            msg = 'SwimmerEnv.step called before reset(); call reset(seed=...) first'
            raise IdrrlError(msg)
        if self._b.done[0]:
            msg = (f'SwimmerEnv.step called after the episode ended (at step '
                   f'{self.elapsed_steps}); call reset() first')
            raise IdrrlError(msg)
        n_actions = self.spec.n_actions
        if (isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer))
                or not 0 <= action < n_actions):
            msg = f'action must be an int in 0..{n_actions - 1}, got {action!r}'
            raise ConfigError(msg)
        reward = float(self._b.step(np.array([action], dtype=np.int64))[0])
        truncated = self.elapsed_steps >= self.max_episode_steps
        self._b.done[0] = truncated
        com = self._b.com()[0]
        info = {'elapsed_steps': self.elapsed_steps, 'x_m': float(com[0]),
                'y_m': float(com[1])}
        return self._b.obs()[0], reward, False, truncated, info


class SwimmerVectorEnv:
    """``num_envs`` independent swimmers stepped together (the VectorEnv protocol).

    Each copy keeps its own step counter. A copy that was truncated stays ended: ``step``
    raises :class:`~idrrl_learner.errors.IdrrlError` while any copy is ended, so the caller
    must restart ended copies with ``reset_where(truncated)`` before the next step.
    ``reset(seed=)`` seeds one generator shared by all copies and restarts them all.
    """

    def __init__(self, num_envs: int, n_links: int = 3, *, k: float = DEFAULT_K,
                 lengths: float | Sequence[float] = 1.0, masses: float | Sequence[float] = 1.0,
                 dt_s: float = DEFAULT_DT_S, substeps: int = DEFAULT_SUBSTEPS,
                 torque: float = DEFAULT_TORQUE, omega_bound: float = DEFAULT_OMEGA_BOUND,
                 velocity_bound: float = DEFAULT_VELOCITY_BOUND,
                 start_angle: float = DEFAULT_START_ANGLE,
                 max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
                 center_velocity: bool = True, layout: str = 'text',
                 reward: str = 'displacement', actions: str = 'full',
                 angle_bound: float = math.pi, physics: str | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.num_envs = _check_int('num_envs', num_envs, 1)
        self._b = _Batch(self.num_envs, n_links, k, lengths, masses, dt_s, substeps, torque,
                         omega_bound, velocity_bound, start_angle, max_episode_steps,
                         center_velocity, rng, layout=layout, reward=reward, actions=actions,
                         angle_bound=angle_bound, physics=physics)
        self.spec = self._b.spec
        self.params = self._b.params
        self.physics = self._b.physics
        self.max_episode_steps = self._b.max_episode_steps

    @property
    def elapsed_steps(self) -> np.ndarray:
        """Steps taken in each copy's current episode, shape (num_envs,) (a copy)."""
        return self._b.steps.copy()

    @property
    def ended(self) -> np.ndarray:
        """Which copies have ended and wait for ``reset_where``, shape (num_envs,) (a copy)."""
        return self._b.done.copy()

    @property
    def center_of_mass(self) -> np.ndarray:
        """Positions of the centres of mass, m, shape (num_envs, 2)."""
        return self._b.com()

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Restart every copy; returns obs (num_envs, 2n + 2). ``seed`` reseeds the generator."""
        self._b.seed(seed)
        self._b.restart(None)
        self._b.started = True
        return self._b.obs()

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        """Restart the copies where ``mask`` (bool, shape (num_envs,)) is True; returns all obs."""
        mask = check_reset_mask('SwimmerVectorEnv', self._b.started, mask, self.num_envs)
        self._b.restart(mask)
        return self._b.obs()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every copy; returns ``(obs, reward, terminated, truncated)``, batch-first."""
        check_can_step('SwimmerVectorEnv', self._b.started, self._b.done)
        acts = check_actions(actions, self.num_envs, self.spec.n_actions)
        reward = self._b.step(acts)
        truncated = self._b.steps >= self.max_episode_steps
        self._b.done = truncated.copy()
        terminated = np.zeros(self.num_envs, dtype=bool)
        return self._b.obs(), reward, terminated, truncated
