"""Mountain Car in one, two or three spatial axes (MC2D, MC3D, MC4D; thesis Sec 3.1, 4.2.1.1).

Two readings: the thesis's text (the defaults; domains ``'mc2d'``, ``'mc3d'``, ``'mc4d'``) and
the author's code (domains ``'mc2d-code'``, ``'mc3d-code'``, ``'mc4d-code'``), which differ in
the left wall, the goal, the goal reward, the start and the episode length (see below).

An under-powered car sits in a valley and must reach the top of the hill on the right. On each
axis the engine is weaker than gravity, so the car has to swing back and forth to build up
momentum. With more than one axis the valley is the sum of one 1-D valley per axis and the car
accelerates along one axis per step; it reaches the goal when every position is at the top.

Observation (all positions, then all velocities; ``n_axes`` = 1, 2 or 3):

    ====================  ============  ======  =====
    Index                 Variable      Min     Max
    ====================  ============  ======  =====
    0 .. n_axes-1         x, y, z       -1.2    0.6
    n_axes .. 2n_axes-1   vx, vy, vz    -0.07   0.07
    ====================  ============  ======  =====

Positions and velocities are dimensionless (position units per step). MC2D observes
``(x, vx)``, MC3D ``(x, y, vx, vy)``, MC4D ``(x, y, z, vx, vy, vz)``.

Actions (``2 * n_axes + 1`` discrete): ``0`` neutral, ``1`` accelerate -x, ``2`` +x, ``3`` -y,
``4`` +y, ``5`` -z, ``6`` +z. So MC2D has 3 actions, MC3D 5 and MC4D 7. (Gymnasium's 2-D
MountainCar orders its actions left/neutral/right; here neutral is always action 0 so that the
action set of a lower-dimensional variant is a prefix of the higher one.)

Dynamics, per axis ``k`` with ``a_k`` in {-1, 0, +1} (non-zero only on the actuated axis)::

    v_k <- clip(v_k + 0.001 * a_k - 0.0025 * cos(3 * x_k), -0.07, 0.07)
    x_k <- clip(x_k + v_k, -1.2, 0.6)
    if x_k == -1.2 and v_k < 0: v_k <- 0        # inelastic left wall (Taylor's MC3D)

The thesis prints the velocity bound as +-.007; that is a typo for the standard +-0.07 used by
Gymnasium's MountainCar and Taylor et al.'s Mountain Car 3D, which is what this module uses
(with +-0.007 the car could never leave the valley). Only the left wall stops the car; at the
right edge the position is clipped and the velocity kept, as in Gymnasium. With
``left_wall='keep'`` (the author's code) the left wall only clips the position: the last line
is skipped and the car keeps its negative velocity at -1.2 until gravity turns it round.

Reward: -1 on every step, except the step that reaches the goal, which gives ``goal_reward``
(default +100; not -1 + 100 = 99). ``spec.r_max`` is ``max(goal_reward, -1)``: 100 by default.

Start state (parameter ``start``):

* ``'random'`` (the thesis's "random position at a random velocity"): each position uniform in
  [-1.2, 0.5), each velocity uniform in [-0.07, 0.07]. No start is already at the goal.
* ``'valley'`` (the published MC3D variants): each position uniform in [-0.6, -0.4], velocity 0.
* ``'box'`` (the author's code): each position uniform in [-1.2, 0.6), each velocity uniform in
  [-0.07, 0.07]: the whole state box, so a start can already be at a goal of 0.5 (see below;
  never at MC2D's goal of 0.6, which a drawn position does not reach).

Episode end:

* Termination: every position is >= ``goal_position`` (default 0.5, the goal) after a step;
  ``terminated=True``.
* Truncation: ``max_episode_steps`` steps (default 1000) have passed without reaching the goal;
  ``truncated=True``, ``terminated=False``. A goal reached on the last allowed step counts as
  termination only, so that a learner never bootstraps from a goal state.
* A start already at the goal is not an ended episode (``reset`` ends nothing): the first step is
  taken as usual and the episode terminates, with ``goal_reward``, if every position is still at
  the goal after it; a car that rolls out of the goal gets -1 and drives on. This is what the
  author's loop does (it steps, then tests the goal).

The author's code (domains ``'mc2d-code'``, ``'mc3d-code'``, ``'mc4d-code'``; curranw/Core,
``Domains/MountainCar``): ``left_wall='keep'``, ``start='box'``, 2,000-step episodes, and
(:data:`CODE_VARIANTS`) goal ``x >= 0.6`` with goal reward 0 for MC2D, every position >= 0.5
with goal reward 0 for MC3D and +100 for MC4D. Actions keep this module's order (the author
numbers MC3D's and MC4D's as neutral, then + on each axis, then - on each axis).
docs/domains-as-coded.md compares the two readings item by item.

Stepping an ended episode is an error (:class:`~idrrl_learner.errors.IdrrlError`): call
``reset`` (single env) or ``reset_where`` (vector env) first.

Seeding: ``reset(seed=s)`` reseeds one :class:`numpy.random.Generator`; ``reset()`` without a seed
continues the current generator (one from fresh OS entropy is made if there is none). A generator
can also be injected through the constructor's ``rng``. :class:`MountainCarEnv` and copy 0 of
:class:`MountainCarVectorEnv` draw their start states from the same sampler in the same order,
so given the same seed and actions their first episodes are bit-identical (and all episodes are
when the vector env has one copy).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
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

POSITION_MIN = -1.2
POSITION_MAX = 0.6
VELOCITY_LIMIT = 0.07
GOAL_POSITION = 0.5
FORCE = 0.001
GRAVITY = 0.0025
GOAL_REWARD = 100.0
STEP_REWARD = -1.0

RANDOM_START_POSITION = (POSITION_MIN, GOAL_POSITION)
VALLEY_START_POSITION = (-0.6, -0.4)

START_MODES = ('random', 'valley', 'box')
LEFT_WALLS = ('stop', 'keep')
AXIS_NAMES = ('x', 'y', 'z')
MAX_AXES = len(AXIS_NAMES)

# The thesis's reading (the keyword defaults) and the author's code, per number of axes:
# (left_wall, goal_reward, goal_position). The '-code' domains use CODE_VARIANTS.
TEXT_VARIANT = ('stop', GOAL_REWARD, GOAL_POSITION)
CODE_VARIANTS = {
    1: ('keep', 0.0, 0.6),
    2: ('keep', 0.0, GOAL_POSITION),
    3: ('keep', GOAL_REWARD, GOAL_POSITION),
}
CODE_START = 'box'
CODE_MAX_EPISODE_STEPS = 2000


def n_actions_for(n_axes: int) -> int:
    """Number of discrete actions of the variant with ``n_axes`` spatial axes."""
    return 2 * n_axes + 1


def step_dynamics(
    pos: np.ndarray,
    vel: np.ndarray,
    action_idx: np.ndarray | int,
    n_axes: int,
    *,
    left_wall: str = 'stop',
    goal_position: float = GOAL_POSITION,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance Mountain Car by one step; pure and vectorised over leading batch axes.

    Args:
        pos: Positions, shape (..., n_axes).
        vel: Velocities, shape (..., n_axes).
        action_idx: Action indices, shape (...) (broadcast against the batch axes). Must be valid
            (0 .. 2*n_axes); this hot-path function does not check, the environments do.
        n_axes: Number of spatial axes.
        left_wall: ``'stop'`` (the car stops at the left wall) or ``'keep'`` (its velocity is
            kept, as in the author's code). Not checked here, the environments do.
        goal_position: Every position must be at least this for the goal (0.5; 0.6 in the
            author's MC2D).

    Returns:
        ``(pos, vel, reached)``: new arrays of the input shapes and a bool array of shape (...)
        that is True where every position is at the goal (>= ``goal_position``).
    """
    pos = np.asarray(pos, dtype=np.float64)
    vel = np.asarray(vel, dtype=np.float64)
    action = np.asarray(action_idx, dtype=np.int64)
    # Action 0 is neutral; action 2k+1 pushes axis k towards -, action 2k+2 towards +.
    axis = (action - 1) // 2
    sign = np.where((action - 1) % 2 == 0, -1.0, 1.0)
    sign = np.where(action > 0, sign, 0.0)
    push = (axis[..., None] == np.arange(n_axes)) * sign[..., None]
    vel = vel + FORCE * push - GRAVITY * np.cos(3.0 * pos)
    vel = np.clip(vel, -VELOCITY_LIMIT, VELOCITY_LIMIT)
    pos = np.clip(pos + vel, POSITION_MIN, POSITION_MAX)
    if left_wall == 'stop':
        # Inelastic left wall: the car stops there instead of pushing into the wall.
        vel = np.where((pos <= POSITION_MIN) & (vel < 0.0), 0.0, vel)
    reached = np.all(pos >= goal_position, axis=-1)
    return pos, vel, reached


def _vector_step_loops(pos: np.ndarray, vel: np.ndarray, acts: np.ndarray,
                       cos3: np.ndarray, n_actions: int, stop_wall: bool,
                       goal_position: float, steps: np.ndarray, max_steps: int,
                       goal_reward: float, obs: np.ndarray, reward: np.ndarray,
                       terminated: np.ndarray, truncated: np.ndarray,
                       done: np.ndarray) -> int:
    """:func:`step_dynamics` plus :meth:`MountainCarVectorEnv.step`'s bookkeeping as loops, for
    numba, with ``cos3 = np.cos(3.0 * pos)`` computed by numpy (so that the same cosine is used
    wherever numpy's and the C library's differ): the same float operations in the same order,
    in place on ``pos``, ``vel``, ``steps``. Returns the first copy with an action outside
    0..n_actions - 1 (nothing changed then), or -1."""
    n, n_axes = pos.shape
    for i in range(n):
        if acts[i] < 0 or acts[i] >= n_actions:
            return i
    for i in range(n):
        action = acts[i]
        axis = (action - 1) // 2
        sign = 0.0
        if action > 0:
            sign = -1.0 if (action - 1) % 2 == 0 else 1.0
        at_goal = True
        for k in range(n_axes):
            push = (1.0 if axis == k else 0.0) * sign
            v = vel[i, k] + FORCE * push - GRAVITY * cos3[i, k]
            v = min(max(v, -VELOCITY_LIMIT), VELOCITY_LIMIT)
            x = min(max(pos[i, k] + v, POSITION_MIN), POSITION_MAX)
            if stop_wall and x <= POSITION_MIN and v < 0.0:
                v = 0.0
            pos[i, k] = x
            vel[i, k] = v
            obs[i, k] = x
            obs[i, n_axes + k] = v
            at_goal = at_goal and x >= goal_position
        steps[i] += 1
        terminated[i] = at_goal
        truncated[i] = (not at_goal) and steps[i] >= max_steps
        done[i] = terminated[i] or truncated[i]
        reward[i] = goal_reward if at_goal else STEP_REWARD
    return -1


@functools.cache
def _vector_step_kernel() -> Callable[..., int] | None:
    """The compiled :func:`_vector_step_loops`, or None when numba does not import (then the
    vector env steps through :func:`step_dynamics`). At B = 1 the numpy step cost ~90 us, a
    dozen calls on 2-element arrays; the kernel ~5 us."""
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True)(_vector_step_loops)


def sample_start(
    rng: np.random.Generator, count: int, n_axes: int, start: str
) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``count`` start states; returns ``(pos, vel)``, each of shape (count, n_axes).

    The random numbers of copy ``i`` are drawn right after those of copy ``i - 1`` (one block of
    shape (count, 2, n_axes)), so copy 0 of a batch gets exactly what a batch of one would get.
    """
    if start == 'random':
        u = rng.random((count, 2, n_axes))
        lo, hi = RANDOM_START_POSITION
        pos = lo + (hi - lo) * u[:, 0]
        vel = -VELOCITY_LIMIT + 2.0 * VELOCITY_LIMIT * u[:, 1]
    elif start == 'valley':
        u = rng.random((count, n_axes))
        lo, hi = VALLEY_START_POSITION
        pos = lo + (hi - lo) * u
        vel = np.zeros((count, n_axes))
    elif start == 'box':
        u = rng.random((count, 2, n_axes))
        pos = POSITION_MIN + (POSITION_MAX - POSITION_MIN) * u[:, 0]
        vel = -VELOCITY_LIMIT + 2.0 * VELOCITY_LIMIT * u[:, 1]
    else:
        msg = f'start must be one of {START_MODES}, got {start!r}'
        raise ConfigError(msg)
    return pos, vel


def _check_start(start: object) -> str:
    if start not in START_MODES:
        msg = f'start must be one of {START_MODES}, got {start!r}'
        raise ConfigError(msg)
    return str(start)


def _check_left_wall(left_wall: object) -> str:
    if left_wall not in LEFT_WALLS:
        msg = f'left_wall must be one of {LEFT_WALLS}, got {left_wall!r}'
        raise ConfigError(msg)
    return str(left_wall)


def _check_real(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        msg = f'{name} must be a number, got {value!r} ({type(value).__name__})'
        raise ConfigError(msg)
    if not np.isfinite(value):
        msg = f'{name} must be finite, got {value!r}'
        raise ConfigError(msg)
    return float(value)


def _check_goal_position(goal_position: object) -> float:
    goal = _check_real('goal_position', goal_position)
    if not POSITION_MIN < goal <= POSITION_MAX:
        msg = f'goal_position must be in ({POSITION_MIN}, {POSITION_MAX}], got {goal_position!r}'
        raise ConfigError(msg)
    return goal


def variant_name(
    n_axes: int,
    left_wall: str = 'stop',
    goal_reward: float = GOAL_REWARD,
    goal_position: float = GOAL_POSITION,
) -> str:
    """The domain name of a variant: ``'mc<n_axes + 1>d'`` for the thesis's reading,
    ``'mc<n_axes + 1>d-code'`` for the author's code (:data:`CODE_VARIANTS`), otherwise the
    base name with the keywords that differ from the thesis's, e.g. ``'mc2d[left_wall=keep]'``.
    The start mode and the episode length are not part of the name (as for ``'valley'``)."""
    n_axes = _check_int('n_axes', n_axes, 1, MAX_AXES)
    base = f'mc{n_axes + 1}d'
    variant = (left_wall, float(goal_reward), float(goal_position))
    if variant == TEXT_VARIANT:
        return base
    if variant == CODE_VARIANTS[n_axes]:
        return f'{base}-code'
    keys = ('left_wall', 'goal_reward', 'goal_position')
    diff = [
        f'{k}={v:g}' if isinstance(v, float) else f'{k}={v}'
        for k, v, t in zip(keys, variant, TEXT_VARIANT, strict=True)
        if v != t
    ]
    return f'{base}[{",".join(diff)}]'


def mountain_car_spec(
    n_axes: int,
    max_episode_steps: int = 1000,
    *,
    left_wall: str = 'stop',
    goal_reward: float = GOAL_REWARD,
    goal_position: float = GOAL_POSITION,
) -> DomainSpec:
    """The DomainSpec of the variant with ``n_axes`` axes ('mc2d', 'mc3d' or 'mc4d'; the name
    follows :func:`variant_name`); ``r_max`` is the larger of ``goal_reward`` and -1."""
    n_axes = _check_int('n_axes', n_axes, 1, MAX_AXES)
    max_episode_steps = _check_int('max_episode_steps', max_episode_steps, 1)
    left_wall = _check_left_wall(left_wall)
    goal_reward = _check_real('goal_reward', goal_reward)
    goal_position = _check_goal_position(goal_position)
    low = np.array([POSITION_MIN] * n_axes + [-VELOCITY_LIMIT] * n_axes)
    high = np.array([POSITION_MAX] * n_axes + [VELOCITY_LIMIT] * n_axes)
    low.flags.writeable = False
    high.flags.writeable = False
    axes = AXIS_NAMES[:n_axes]
    action_names = ['neutral']
    for ax in axes:
        action_names += [f'-{ax}', f'+{ax}']
    return DomainSpec(
        name=variant_name(n_axes, left_wall, goal_reward, goal_position),
        state_low=low,
        state_high=high,
        state_names=tuple(axes) + tuple(f'v{ax}' for ax in axes),
        n_actions=n_actions_for(n_axes),
        action_names=tuple(action_names),
        max_episode_steps=max_episode_steps,
        r_max=max(goal_reward, STEP_REWARD),
    )


class MountainCarEnv:
    """One Mountain Car episode at a time, Gymnasium-style (see the module docstring).

    ``left_wall``, ``goal_reward`` and ``goal_position`` select the thesis's reading (the
    defaults) or the author's code (see the module docstring).
    """

    def __init__(
        self,
        n_axes: int = 2,
        start: str = 'random',
        max_episode_steps: int = 1000,
        *,
        left_wall: str = 'stop',
        goal_reward: float = GOAL_REWARD,
        goal_position: float = GOAL_POSITION,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.spec = mountain_car_spec(
            n_axes,
            max_episode_steps,
            left_wall=left_wall,
            goal_reward=goal_reward,
            goal_position=goal_position,
        )
        self.n_axes = self.spec.n_states // 2
        self.start = _check_start(start)
        self.max_episode_steps = self.spec.max_episode_steps
        self.left_wall = str(left_wall)
        self.goal_reward = float(goal_reward)
        self.goal_position = float(goal_position)
        self._rng = rng
        # Batch of one, so that the arithmetic is that of copy 0 of the vector env.
        self._pos = np.zeros((1, self.n_axes))
        self._vel = np.zeros((1, self.n_axes))
        self._steps = 0
        self._started = False
        self._done = False

    @property
    def elapsed_steps(self) -> int:
        """Steps taken in the current episode."""
        return self._steps

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._pos[0], self._vel[0]])

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; returns ``(obs, info)``. ``seed`` reseeds the generator."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self._pos, self._vel = sample_start(self._rng, 1, self.n_axes, self.start)
        self._steps = 0
        self._started = True
        self._done = False
        return self._obs(), {'elapsed_steps': 0}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action``; returns ``(obs, reward, terminated, truncated, info)``.

        ``info`` holds ``elapsed_steps`` and ``reached_goal`` (the same as ``terminated`` here).
        """
        if not self._started:
            msg = 'MountainCarEnv.step called before reset(); call reset(seed=...) first'
            raise IdrrlError(msg)
        if self._done:
            msg = (
                f'MountainCarEnv.step called after the episode ended (at step {self._steps});'
                ' call reset() first'
            )
            raise IdrrlError(msg)
        n_actions = self.spec.n_actions
        if (
            isinstance(action, (bool, np.bool_))
            or not isinstance(action, (int, np.integer))
            or not 0 <= action < n_actions
        ):
            msg = f'action must be an int in 0..{n_actions - 1}, got {action!r}'
            raise ConfigError(msg)
        kernel = _vector_step_kernel()
        if kernel is not None:
            # The vector env's compiled step on this one copy (same numbers: tested).
            obs = np.empty((1, 2 * self.n_axes))
            flags = np.empty((3, 1), dtype=bool)
            kernel(self._pos, self._vel, np.array([action], dtype=np.int64),
                   np.cos(3.0 * self._pos), n_actions, self.left_wall == 'stop',
                   self.goal_position, np.zeros(1, dtype=np.int64), 1, 0.0, obs,
                   np.empty(1), flags[0], flags[1], flags[2])
            reached = flags[0]
        else:
            pos, vel, reached = step_dynamics(
                self._pos,
                self._vel,
                np.array([action], dtype=np.int64),
                self.n_axes,
                left_wall=self.left_wall,
                goal_position=self.goal_position,
            )
            self._pos, self._vel = pos, vel
        self._steps += 1
        terminated = bool(reached[0])
        # The time limit only truncates an episode that did not also reach the goal.
        truncated = not terminated and self._steps >= self.max_episode_steps
        self._done = terminated or truncated
        reward = self.goal_reward if terminated else STEP_REWARD
        info = {'elapsed_steps': self._steps, 'reached_goal': terminated}
        return self._obs(), reward, terminated, truncated, info


class MountainCarVectorEnv:
    """``num_envs`` independent Mountain Car copies stepped together (the VectorEnv protocol).

    Each copy keeps its own step counter. A copy that terminated or was truncated stays ended:
    ``step`` raises :class:`~idrrl_learner.errors.IdrrlError` while any copy is ended, so the
    caller must restart ended copies with ``reset_where(terminated | truncated)`` before the
    next step. ``reset(seed=)`` seeds one generator shared by all copies and restarts them all.
    """

    def __init__(
        self,
        num_envs: int,
        n_axes: int = 2,
        start: str = 'random',
        max_episode_steps: int = 1000,
        *,
        left_wall: str = 'stop',
        goal_reward: float = GOAL_REWARD,
        goal_position: float = GOAL_POSITION,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.num_envs = _check_int('num_envs', num_envs, 1)
        self.spec = mountain_car_spec(
            n_axes,
            max_episode_steps,
            left_wall=left_wall,
            goal_reward=goal_reward,
            goal_position=goal_position,
        )
        self.n_axes = self.spec.n_states // 2
        self.start = _check_start(start)
        self.max_episode_steps = self.spec.max_episode_steps
        self.left_wall = str(left_wall)
        self.goal_reward = float(goal_reward)
        self.goal_position = float(goal_position)
        self._rng = rng
        self._pos = np.zeros((self.num_envs, self.n_axes))
        self._vel = np.zeros((self.num_envs, self.n_axes))
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._done = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    @property
    def elapsed_steps(self) -> np.ndarray:
        """Steps taken in each copy's current episode, shape (num_envs,) (a copy)."""
        return self._steps.copy()

    @property
    def ended(self) -> np.ndarray:
        """Which copies have ended and wait for ``reset_where``, shape (num_envs,) (a copy)."""
        return self._done.copy()

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._pos, self._vel], axis=1)

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Restart every copy; returns obs (num_envs, 2*n_axes). ``seed`` reseeds the generator."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self._pos, self._vel = sample_start(self._rng, self.num_envs, self.n_axes, self.start)
        self._steps[:] = 0
        self._done[:] = False
        self._started = True
        return self._obs()

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        """Restart the copies where ``mask`` (bool, shape (num_envs,)) is True; returns all obs."""
        started = self._started and self._rng is not None
        mask = check_reset_mask('MountainCarVectorEnv', started, mask, self.num_envs)
        assert self._rng is not None  # check_reset_mask raised unless started
        count = int(mask.sum())
        if count:
            pos, vel = sample_start(self._rng, count, self.n_axes, self.start)
            self._pos[mask] = pos
            self._vel[mask] = vel
            self._steps[mask] = 0
            self._done[mask] = False
        return self._obs()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every copy; returns ``(obs, reward, terminated, truncated)``, batch-first."""
        check_can_step('MountainCarVectorEnv', self._started, self._done)
        kernel = _vector_step_kernel()
        if (kernel is not None and isinstance(actions, np.ndarray)
                and actions.dtype == np.int64 and actions.shape == (self.num_envs,)):
            n = self.num_envs
            obs = np.empty((n, 2 * self.n_axes))
            reward = np.empty(n)
            terminated = np.empty(n, dtype=bool)
            truncated = np.empty(n, dtype=bool)
            done = np.empty(n, dtype=bool)
            bad = kernel(self._pos, self._vel, actions, np.cos(3.0 * self._pos),
                         self.spec.n_actions, self.left_wall == 'stop', self.goal_position,
                         self._steps, self.max_episode_steps, self.goal_reward, obs, reward,
                         terminated, truncated, done)
            if bad < 0:
                self._done = done
                return obs, reward, terminated, truncated
        acts = check_actions(actions, self.num_envs, self.spec.n_actions)
        self._pos, self._vel, reached = step_dynamics(
            self._pos,
            self._vel,
            acts,
            self.n_axes,
            left_wall=self.left_wall,
            goal_position=self.goal_position,
        )
        self._steps += 1
        terminated = reached
        # The time limit only truncates copies that did not also reach the goal.
        truncated = ~terminated & (self._steps >= self.max_episode_steps)
        self._done = terminated | truncated
        reward = np.where(terminated, self.goal_reward, STEP_REWARD)
        return self._obs(), reward, terminated.copy(), truncated
