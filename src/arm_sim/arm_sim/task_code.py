"""The ball-balancing task as the thesis author's code poses it ('arm-code'), beside the text's.

The thesis's text (Sec 3.4, :mod:`arm_sim.physics`) and its author's public code (GitHub
``curranw/Core``, Domains/BallBalance and src/RobotExperiments.cpp; facts in
../shared/notes/author-code-facts.md) pose two different tasks on the same arm. This module is
the second one, written from those facts; :mod:`arm_sim.env` stays the text's task.

=====================  ===========================================  ============================
item                   code ('arm-code', this module)               text ('arm')
=====================  ===========================================  ============================
controlled joints      5: ``joint_2_l .. joint_6_t`` (S held at 0)  4: ``joint_2_l .. joint_5_b``
state                  9: the 5 joint angles, ball x, y, vx, vy     12: + the 4 joint speeds
actions                11: +-0.5 rad/s^2 on one joint, and a no-op  8, no no-op
plate angles           pitch = u + b - l,  roll = r + t             pitch = l + r, roll = u + b
ball                   x'' = g sin(pitch), y'' = g sin(roll)        x'' = g sin(roll), ...
g                      9.8 m/s^2                                    9.81 m/s^2
joint limits           none (positions and speeds unbounded)        MH5F position/speed limits
plate                  0.25 m x 0.25 m                              0.5 m x 0.25 m
start                  arm at rest at 0, ball at rest,              ball left/middle/right or
                       x, y ~ U[-0.05, 0.05] m                      the plate's middle half
episode                10,000 steps of 0.01 s (100 s)               6,000 steps (60 s)
=====================  ===========================================  ============================

Reward (both): +1 for a step that ends with the ball on the plate, -1000 for the step in which it
leaves (the ball is off when ``|x| > 0.125`` or ``|y| > 0.125``; the edge counts as on).

Simulation state and observation
--------------------------------
The simulation keeps 14 numbers per copy, ``SIM_STATE_NAMES``: the five joint angles, their five
speeds, and the ball's x, y, vx, vy. The learner sees the 9 of ``STATE_NAMES`` (the code's
``get_state``: no joint speeds), i.e. ``sim_state[..., OBS_INDICES]``. The joint speeds are part
of the physics (an action changes a speed, the speed moves the joint) but not of what the
learner observes, so the task is not Markov in the observation, as in the author's code.

Dynamics (one step of ``dt = 0.01`` s), the exact solution for accelerations held over the step::

    w' = w + a dt;   q' = q + w dt + a dt^2 / 2          (a: the action's joint acceleration)
    pitch = q'[u] + q'[b] - q'[l];   roll = q'[r] + q'[t]  (angles after this step's update)
    ax = g sin(pitch), ay = g sin(roll)
    v' = v + a_ball dt;   p' = p + v dt + a_ball dt^2 / 2

Actions (``ACTION_NAMES``): ``2k`` is +0.5 rad/s^2 and ``2k + 1`` is -0.5 rad/s^2 on joint ``k`` of
``JOINTS``; ``10`` ('noop', only with ``CodeArmParams.noop``) accelerates nothing. Without the
no-op (a cross term of Fig 4.11 in docs/reproduction.md) there are 10 actions.

State box (``spec.state_low`` / ``state_high``): the code's joints have no limits, so their box
is nominal, ``+-CodeArmParams.joint_box_rad`` (1 rad); the ball's is the plate (+-0.125 m) and
``+-sqrt(2 g side)`` (2.21 m/s), which no ball still on the plate exceeds. The code's learner
tiles the state at absolute widths (``TileCodingConfig.widths``) and does not use the box; the
box serves the text's learner and the reducers.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idrrl_common.domain import DomainSpec, check_actions, check_can_step, check_reset_mask
from idrrl_common.errors import ConfigError, IdrrlError
from idrrl_common.validation import check_int as _check_int
from idrrl_interfaces.arm_description import (
    CODE_DOMAIN,
    CODE_JOINT_INDICES,
    CODE_PLATE_SIZE_M,
    JOINT_NAMES,
)
from idrrl_interfaces.arm_description import code_plate_angles as plate_angles

DOMAIN_NAME = CODE_DOMAIN
DEFAULT_MAX_EPISODE_STEPS = 10_000  # 100 s at 0.01 s per step (RobotExperiments.cpp)

# Indices into JOINT_NAMES of the five controlled joints, in state order: l, u, r, b, t.
JOINT_INDICES = CODE_JOINT_INDICES
JOINTS = tuple(JOINT_NAMES[i] for i in JOINT_INDICES)
N_JOINTS = len(JOINTS)
_L, _U, _R, _B, _T = range(N_JOINTS)

SIM_STATE_NAMES = (tuple(f'{j}_rad' for j in JOINTS) + tuple(f'{j}_vel_rad_s' for j in JOINTS)
                   + ('ball_x_m', 'ball_y_m', 'ball_vx_m_s', 'ball_vy_m_s'))
N_SIM_STATE = len(SIM_STATE_NAMES)
Q = slice(0, N_JOINTS)
W = slice(N_JOINTS, 2 * N_JOINTS)
BALL_P = slice(2 * N_JOINTS, 2 * N_JOINTS + 2)
BALL_V = slice(2 * N_JOINTS + 2, 2 * N_JOINTS + 4)
OBS_INDICES = (*range(N_JOINTS), *range(2 * N_JOINTS, 2 * N_JOINTS + 4))
STATE_NAMES = tuple(SIM_STATE_NAMES[i] for i in OBS_INDICES)
N_STATE = len(STATE_NAMES)
NOOP_NAME = 'noop'

STEP_REWARD = 1.0
FALL_REWARD = -1000.0


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class CodeArmParams:
    """Everything the coded task depends on; the defaults are the author's code."""

    step_ns: int = field(default=10_000_000, metadata={'help': 'Step in ns (code: 0.01 s).'})
    accel_rad_s2: float = field(default=0.5, metadata={
        'help': 'Joint acceleration of one action (code: 0.5, in rad/s^2: the positions go '
                'straight into sin()).'})
    gravity_m_s2: float = field(default=9.8, metadata={'help': 'g (code: 9.8).'})
    plate_size_m: float = field(default=CODE_PLATE_SIZE_M, metadata={
        'help': 'Side of the square plate (code: 0.25 m, the ball is off beyond +-0.125 m).'})
    ball_start_half_width_m: float = field(default=0.05, metadata={
        'help': 'The ball starts at rest at x, y ~ U[-w, w] (code: 0.05 m).'})
    noop: bool = field(default=True, metadata={
        'help': 'Offer the no-op action (code: yes, action 10).'})
    joint_box_rad: float = field(default=1.0, metadata={
        'help': "Half-width of the joints' nominal state box (the code has no joint limits)."})

    def __post_init__(self) -> None:
        if (isinstance(self.step_ns, bool) or not isinstance(self.step_ns, numbers.Integral)
                or self.step_ns <= 0):
            msg = f'step_ns = {self.step_ns!r} is invalid: expected a positive integer (ns)'
            raise ConfigError(msg)
        for name in ('accel_rad_s2', 'gravity_m_s2', 'plate_size_m', 'joint_box_rad'):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value) and value > 0.0):
                msg = f'{name} = {value!r} is invalid: expected a finite number > 0'
                raise ConfigError(msg)
        w = self.ball_start_half_width_m
        if not (_is_real(w) and math.isfinite(w) and 0.0 <= w < 0.5 * self.plate_size_m):
            msg = (f'ball_start_half_width_m = {w!r} is invalid: expected a number in '
                   f'[0, {0.5 * self.plate_size_m}) (the ball must start on the plate)')
            raise ConfigError(msg)
        if not isinstance(self.noop, bool | np.bool_):
            msg = f'noop = {self.noop!r} is invalid: expected true or false'
            raise ConfigError(msg)

    @property
    def dt_s(self) -> float:
        return self.step_ns / 1e9

    @property
    def half_size_m(self) -> float:
        return 0.5 * self.plate_size_m

    @property
    def n_actions(self) -> int:
        return 2 * N_JOINTS + (1 if self.noop else 0)

    @property
    def action_names(self) -> tuple[str, ...]:
        names = tuple(f'{sign}{j}' for j in JOINTS for sign in ('+', '-'))
        return (*names, NOOP_NAME) if self.noop else names

    @property
    def ball_speed_bound_m_s(self) -> float:
        """``sqrt(2 g side)``: no ball still on the plate moves faster along an axis."""
        return math.sqrt(2.0 * self.gravity_m_s2 * self.plate_size_m)


def check_params(params: object) -> CodeArmParams:
    if params is None:
        return CodeArmParams()
    if isinstance(params, dict):
        try:
            return CodeArmParams(**params)
        except TypeError as err:
            msg = f'params {params!r} is not a valid CodeArmParams: {err}'
            raise ConfigError(msg) from err
    if not isinstance(params, CodeArmParams):
        msg = f'params must be a CodeArmParams, got {params!r} ({type(params).__name__})'
        raise ConfigError(msg)
    return params


def state_bounds(params: CodeArmParams) -> tuple[np.ndarray, np.ndarray]:
    """The observation box (9,): nominal joints, the plate, the ball speed bound."""
    j = params.joint_box_rad
    h = params.half_size_m
    v = params.ball_speed_bound_m_s
    high = np.array([j] * N_JOINTS + [h, h, v, v])
    low = -high
    low.flags.writeable = False
    high.flags.writeable = False
    return low, high


def code_arm_spec(max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
                  params: CodeArmParams | None = None) -> DomainSpec:
    """The DomainSpec of 'arm-code'."""
    params = check_params(params)
    steps = _check_int('max_episode_steps', max_episode_steps, 1)
    low, high = state_bounds(params)
    return DomainSpec(name=DOMAIN_NAME, state_low=low, state_high=high,
                      state_names=STATE_NAMES, n_actions=params.n_actions,
                      action_names=params.action_names, max_episode_steps=steps,
                      r_max=STEP_REWARD)


def _accelerations_of(act: np.ndarray, params: CodeArmParams) -> np.ndarray:
    sign = np.where(act % 2 == 0, params.accel_rad_s2, -params.accel_rad_s2)
    # The no-op (index 10) selects joint 5, which does not exist: a row of zeros.
    out: np.ndarray = (act[..., None] // 2 == np.arange(N_JOINTS)) * sign[..., None]
    return out


@functools.lru_cache(maxsize=16)
def _acceleration_table(params: CodeArmParams) -> np.ndarray:
    """Row k: the accelerations of action k (the formula's values, signed zeros included).
    Index 10, the no-op's, is there with or without ``params.noop``: the simulator holds
    the arm with it before a first command."""
    table = _accelerations_of(np.arange(2 * N_JOINTS + 1, dtype=np.int64), params)
    table.setflags(write=False)
    return table


def action_accelerations(actions: np.ndarray, params: CodeArmParams) -> np.ndarray:
    """Joint accelerations (..., 5) of valid action indices (...); the no-op gives zeros."""
    act = np.asarray(actions, dtype=np.int64)
    # A row lookup: the same numbers as the formula, without its five array operations
    # per step (a third of the step's time for a batch of 10).
    return _acceleration_table(params)[act]


def step_sim(sim: np.ndarray, actions: np.ndarray,
             params: CodeArmParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of simulation states (..., 14) under valid actions (...).

    Returns ``(next_sim, reward, terminated)`` as new arrays.
    """
    return _step(sim, actions, params)[:3]


def _step(sim: np.ndarray, actions: np.ndarray,
          params: CodeArmParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`step_sim` and the observation of the next states, ``(next_sim, reward,
    terminated, obs)``: a batch (B, 14) of float64 goes through the compiled loop when numba
    imports (:func:`_step_kernel`), anything else through the numpy expressions."""
    dt = params.dt_s
    half_dt2 = 0.5 * dt * dt
    kernel = _step_kernel()
    if (kernel is not None and sim.ndim == 2 and sim.dtype == np.float64
            and sim.shape[1] == N_SIM_STATE):
        n = sim.shape[0]
        nxt = np.empty((n, N_SIM_STATE))
        obs = np.empty((n, len(OBS_INDICES)))
        reward = np.empty(n)
        terminated = np.empty(n, dtype=bool)
        kernel(np.ascontiguousarray(sim), np.ascontiguousarray(actions, dtype=np.int64),
               _acceleration_table(params), dt, half_dt2, params.gravity_m_s2,
               params.half_size_m, nxt, reward, terminated, obs)
        return nxt, reward, terminated, obs
    acc = action_accelerations(actions, params)
    q, w = sim[..., Q], sim[..., W]
    q_new = q + w * dt + acc * half_dt2
    w_new = w + acc * dt
    pitch, roll = plate_angles(q_new)
    g = params.gravity_m_s2
    a_ball = np.stack([g * np.sin(pitch), g * np.sin(roll)], axis=-1)
    p, v = sim[..., BALL_P], sim[..., BALL_V]
    p_new = p + v * dt + a_ball * half_dt2
    v_new = v + a_ball * dt
    nxt = np.concatenate([q_new, w_new, p_new, v_new], axis=-1)
    terminated = np.any(np.abs(p_new) > params.half_size_m, axis=-1)
    reward = np.where(terminated, FALL_REWARD, STEP_REWARD)
    return nxt, reward, terminated, observe(nxt)


def _step_loops(sim: np.ndarray, actions: np.ndarray, table: np.ndarray, dt: float,
                half_dt2: float, g: float, half_size: float, nxt: np.ndarray,
                reward: np.ndarray, terminated: np.ndarray, obs: np.ndarray) -> None:
    """The numpy step of :func:`_step` as loops, for numba: the same float operations in the
    same order (``q + w dt + a dt^2/2`` left to right), so the same numbers bit for bit
    (test_task_code). A batch of 10 costs ~25 numpy calls in the numpy path, a third of a
    learning step of Fig 4.11's code reading (bench/arm_code_speed.py)."""
    n = sim.shape[0]
    for i in range(n):
        a = actions[i]
        for j in range(N_JOINTS):
            acc = table[a, j]
            w = sim[i, N_JOINTS + j]
            nxt[i, j] = sim[i, j] + w * dt + acc * half_dt2
            nxt[i, N_JOINTS + j] = w + acc * dt
        pitch = nxt[i, _U] + nxt[i, _B] - nxt[i, _L]
        roll = nxt[i, _R] + nxt[i, _T]
        off = False
        for k in range(2):
            a_ball = g * math.sin(pitch if k == 0 else roll)
            p = sim[i, 2 * N_JOINTS + k]
            v = sim[i, 2 * N_JOINTS + 2 + k]
            p_new = p + v * dt + a_ball * half_dt2
            nxt[i, 2 * N_JOINTS + k] = p_new
            nxt[i, 2 * N_JOINTS + 2 + k] = v + a_ball * dt
            if abs(p_new) > half_size:
                off = True
        terminated[i] = off
        reward[i] = FALL_REWARD if off else STEP_REWARD
        for j in range(N_JOINTS):
            obs[i, j] = nxt[i, j]
        for k in range(4):
            obs[i, N_JOINTS + k] = nxt[i, 2 * N_JOINTS + k]


@functools.cache
def _step_kernel() -> Any:
    """The compiled :func:`_step_loops`, or None when numba does not import (numba is optional,
    as for the swimmer's physics)."""
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True)(_step_loops)


def sample_start(rng: np.random.Generator, count: int, params: CodeArmParams) -> np.ndarray:
    """``count`` start simulation states (count, 14): arm at rest at 0, ball at rest at
    x, y ~ U[-w, w]."""
    sim = np.zeros((count, N_SIM_STATE))
    w = params.ball_start_half_width_m
    sim[:, BALL_P] = w * (2.0 * rng.random((count, 2)) - 1.0)
    return sim


# A fixed start set for evaluating greedy policies: the ball at rest at the centre and at the
# four corners (+-0.04 m, +-0.04 m) of the start box, the arm level and at rest. Note that every
# start of the code's task is an equilibrium: a level plate leaves a ball at rest at rest, so
# the no-op alone balances for ever; what a learner must learn is to return to it.
EVAL_BALL_STARTS_M = ((0.0, 0.0), (-0.04, -0.04), (-0.04, 0.04), (0.04, -0.04), (0.04, 0.04))


def eval_starts() -> np.ndarray:
    """The simulation states (5, 14) of :data:`EVAL_BALL_STARTS_M`."""
    sim = np.zeros((len(EVAL_BALL_STARTS_M), N_SIM_STATE))
    sim[:, BALL_P] = EVAL_BALL_STARTS_M
    return sim


def observe(sim: np.ndarray) -> np.ndarray:
    """The learner's 9 numbers of simulation states (..., 14) (a new array)."""
    return sim[..., list(OBS_INDICES)]


def full_joint_positions(sim: np.ndarray) -> np.ndarray:
    """All six joint angles (..., 6) in ``JOINT_NAMES`` order (``joint_1_s`` held at 0)."""
    out = np.zeros(sim.shape[:-1] + (len(JOINT_NAMES),))
    out[..., list(JOINT_INDICES)] = sim[..., Q]
    return out


def full_joint_velocities(sim: np.ndarray) -> np.ndarray:
    out = np.zeros(sim.shape[:-1] + (len(JOINT_NAMES),))
    out[..., list(JOINT_INDICES)] = sim[..., W]
    return out


class CodeArmVectorEnv:
    """``num_envs`` copies of the coded task stepped together (the VectorEnv protocol of
    :class:`arm_sim.env.ArmBalanceVectorEnv`: ended copies wait for ``reset_where``)."""

    def __init__(self, num_envs: int, params: CodeArmParams | dict[str, Any] | None = None,
                 max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS, *,
                 rng: np.random.Generator | None = None) -> None:
        self.num_envs = _check_int('num_envs', num_envs, 1)
        self.params = check_params(params)
        self.spec = code_arm_spec(max_episode_steps, self.params)
        self.max_episode_steps = self.spec.max_episode_steps
        self._rng = rng
        self._sim = np.zeros((self.num_envs, N_SIM_STATE))
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._done = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    @property
    def sim_state(self) -> np.ndarray:
        """The 14 simulation numbers of every copy (a copy)."""
        return self._sim.copy()

    @property
    def elapsed_steps(self) -> np.ndarray:
        return self._steps.copy()

    @property
    def ended(self) -> np.ndarray:
        return self._done.copy()

    @property
    def joint_positions_rad(self) -> np.ndarray:
        return full_joint_positions(self._sim)

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self._sim = sample_start(self._rng, self.num_envs, self.params)
        self._steps[:] = 0
        self._done[:] = False
        self._started = True
        return observe(self._sim)

    def reset_to(self, sim_states: np.ndarray) -> np.ndarray:
        """Restart every copy at the given simulation states (num_envs, 14) (e.g. from
        :func:`eval_starts`); returns the observations. Later ``reset_where`` calls draw
        random starts as usual."""
        sim = np.asarray(sim_states, dtype=np.float64)
        if sim.shape != (self.num_envs, N_SIM_STATE) or not np.all(np.isfinite(sim)):
            msg = (f'sim_states must be finite of shape ({self.num_envs}, {N_SIM_STATE}), got '
                   f'shape {sim.shape}')
            raise ConfigError(msg)
        if self._rng is None:
            self._rng = np.random.default_rng()
        self._sim = sim.copy()
        self._steps[:] = 0
        self._done[:] = False
        self._started = True
        return observe(self._sim)

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        started = self._started and self._rng is not None
        mask = check_reset_mask('CodeArmVectorEnv', started, mask, self.num_envs)
        assert self._rng is not None  # check_reset_mask raised unless started
        count = int(mask.sum())
        if count:
            self._sim[mask] = sample_start(self._rng, count, self.params)
            self._steps[mask] = 0
            self._done[mask] = False
        return observe(self._sim)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        check_can_step('CodeArmVectorEnv', self._started, self._done)
        acts = check_actions(actions, self.num_envs, self.params.n_actions)
        self._sim, reward, terminated, obs = _step(self._sim, acts, self.params)
        self._steps += 1
        truncated = ~terminated & (self._steps >= self.max_episode_steps)
        self._done = terminated | truncated
        return obs, reward, terminated, truncated


class CodeArmEnv:
    """One episode at a time (copy 0 of :class:`CodeArmVectorEnv`: for the same seed and
    actions the two are bit-identical)."""

    def __init__(self, params: CodeArmParams | dict[str, Any] | None = None,
                 max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS, *,
                 rng: np.random.Generator | None = None) -> None:
        self._vec = CodeArmVectorEnv(1, params, max_episode_steps, rng=rng)
        self.params = self._vec.params
        self.spec = self._vec.spec
        self.max_episode_steps = self._vec.max_episode_steps

    @property
    def sim_state(self) -> np.ndarray:
        state: np.ndarray = self._vec.sim_state[0]
        return state

    def _info(self) -> dict[str, Any]:
        steps = int(self._vec.elapsed_steps[0])
        sim = self._vec.sim_state
        return {'elapsed_steps': steps, 'sim_time_ns': steps * self.params.step_ns,
                'joint_names': JOINT_NAMES,
                'joint_positions_rad': full_joint_positions(sim)[0],
                'joint_velocities_rad_s': full_joint_velocities(sim)[0]}

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs = self._vec.reset(seed=seed)
        return obs[0], self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if isinstance(action, bool | np.bool_) or not isinstance(action, int | np.integer):
            msg = f'action must be an int in 0..{self.params.n_actions - 1}, got {action!r}'
            raise ConfigError(msg)
        if not self._vec._started:
            msg = 'CodeArmEnv.step called before reset(); call reset(seed=...) first'
            raise IdrrlError(msg)
        if self._vec.ended[0]:
            msg = 'CodeArmEnv.step called after the episode ended; call reset() first'
            raise IdrrlError(msg)
        obs, reward, term, trunc = self._vec.step(np.array([action], dtype=np.int64))
        info = self._info()
        info['ball_on_plate'] = not bool(term[0])
        return obs[0], float(reward[0]), bool(term[0]), bool(trunc[0]), info
