"""Mountain Car in one, two or three spatial axes (MC2D, MC3D, MC4D; thesis Sec 3.1, 4.2.1.1).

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
right edge the position is clipped and the velocity kept, as in Gymnasium.

Reward: -1 on every step, except the step that reaches the goal, which gives +100 (not
-1 + 100 = 99). ``spec.r_max`` is therefore 100.

Start state (parameter ``start``):

* ``'random'`` (the thesis's "random position at a random velocity"): each position uniform in
  [-1.2, 0.5), each velocity uniform in [-0.07, 0.07]. No start is already at the goal.
* ``'valley'`` (the published MC3D variants): each position uniform in [-0.6, -0.4], velocity 0.

Episode end:

* Termination: every position is >= 0.5 (the goal); ``terminated=True``.
* Truncation: ``max_episode_steps`` steps (default 1000) have passed without reaching the goal;
  ``truncated=True``, ``terminated=False``. A goal reached on the last allowed step counts as
  termination only, so that a learner never bootstraps from a goal state.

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

from typing import Any

import numpy as np

from idrrl_learner.domains.base import DomainSpec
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

START_MODES = ('random', 'valley')
AXIS_NAMES = ('x', 'y', 'z')
MAX_AXES = len(AXIS_NAMES)


def n_actions_for(n_axes: int) -> int:
    """Number of discrete actions of the variant with ``n_axes`` spatial axes."""
    return 2 * n_axes + 1


def step_dynamics(
    pos: np.ndarray, vel: np.ndarray, action_idx: np.ndarray | int, n_axes: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance Mountain Car by one step; pure and vectorised over leading batch axes.

    Args:
        pos: Positions, shape (..., n_axes).
        vel: Velocities, shape (..., n_axes).
        action_idx: Action indices, shape (...) (broadcast against the batch axes). Must be valid
            (0 .. 2*n_axes); this hot-path function does not check, the environments do.
        n_axes: Number of spatial axes.

    Returns:
        ``(pos, vel, reached)``: new arrays of the input shapes and a bool array of shape (...)
        that is True where every position is at the goal (>= 0.5).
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
    # Inelastic left wall: the car stops there instead of pushing into the wall.
    vel = np.where((pos <= POSITION_MIN) & (vel < 0.0), 0.0, vel)
    reached = np.all(pos >= GOAL_POSITION, axis=-1)
    return pos, vel, reached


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
    else:
        msg = f'start must be one of {START_MODES}, got {start!r}'
        raise ConfigError(msg)
    return pos, vel


def _check_int(name: str, value: object, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        msg = f'{name} must be an int, got {value!r} ({type(value).__name__})'
        raise ConfigError(msg)
    if value < low or (high is not None and value > high):
        expected = f'>= {low}' if high is None else f'in {low}..{high}'
        msg = f'{name} must be {expected}, got {value}'
        raise ConfigError(msg)
    return int(value)


def _check_start(start: object) -> str:
    if start not in START_MODES:
        msg = f'start must be one of {START_MODES}, got {start!r}'
        raise ConfigError(msg)
    return str(start)


def mountain_car_spec(n_axes: int, max_episode_steps: int = 1000) -> DomainSpec:
    """The DomainSpec of the variant with ``n_axes`` axes ('mc2d', 'mc3d' or 'mc4d')."""
    n_axes = _check_int('n_axes', n_axes, 1, MAX_AXES)
    max_episode_steps = _check_int('max_episode_steps', max_episode_steps, 1)
    low = np.array([POSITION_MIN] * n_axes + [-VELOCITY_LIMIT] * n_axes)
    high = np.array([POSITION_MAX] * n_axes + [VELOCITY_LIMIT] * n_axes)
    low.flags.writeable = False
    high.flags.writeable = False
    axes = AXIS_NAMES[:n_axes]
    action_names = ['neutral']
    for ax in axes:
        action_names += [f'-{ax}', f'+{ax}']
    return DomainSpec(
        name=f'mc{n_axes + 1}d',
        state_low=low,
        state_high=high,
        state_names=tuple(axes) + tuple(f'v{ax}' for ax in axes),
        n_actions=n_actions_for(n_axes),
        action_names=tuple(action_names),
        max_episode_steps=max_episode_steps,
        r_max=GOAL_REWARD,
    )


class MountainCarEnv:
    """One Mountain Car episode at a time, Gymnasium-style (see the module docstring)."""

    def __init__(
        self,
        n_axes: int = 2,
        start: str = 'random',
        max_episode_steps: int = 1000,
        *,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.spec = mountain_car_spec(n_axes, max_episode_steps)
        self.n_axes = self.spec.n_states // 2
        self.start = _check_start(start)
        self.max_episode_steps = self.spec.max_episode_steps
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
        pos, vel, reached = step_dynamics(
            self._pos, self._vel, np.array([action], dtype=np.int64), self.n_axes
        )
        self._pos, self._vel = pos, vel
        self._steps += 1
        terminated = bool(reached[0])
        # The time limit only truncates an episode that did not also reach the goal.
        truncated = not terminated and self._steps >= self.max_episode_steps
        self._done = terminated or truncated
        reward = GOAL_REWARD if terminated else STEP_REWARD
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
        rng: np.random.Generator | None = None,
    ) -> None:
        self.num_envs = _check_int('num_envs', num_envs, 1)
        self.spec = mountain_car_spec(n_axes, max_episode_steps)
        self.n_axes = self.spec.n_states // 2
        self.start = _check_start(start)
        self.max_episode_steps = self.spec.max_episode_steps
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
        if not self._started or self._rng is None:
            msg = 'MountainCarVectorEnv.reset_where called before reset(); call reset() first'
            raise IdrrlError(msg)
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            msg = (
                f'mask must be a bool array of shape ({self.num_envs},), '
                f'got dtype {mask.dtype} shape {mask.shape}'
            )
            raise ConfigError(msg)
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
        if not self._started:
            msg = 'MountainCarVectorEnv.step called before reset(); call reset(seed=...) first'
            raise IdrrlError(msg)
        if self._done.any():
            ended = np.flatnonzero(self._done)
            msg = (
                f'MountainCarVectorEnv.step called while copies {ended.tolist()} have ended;'
                ' call reset_where(terminated | truncated) first'
            )
            raise IdrrlError(msg)
        acts = np.asarray(actions)
        if acts.shape != (self.num_envs,) or not np.issubdtype(acts.dtype, np.integer):
            msg = (
                f'actions must be an int array of shape ({self.num_envs},), '
                f'got dtype {acts.dtype} shape {acts.shape}'
            )
            raise ConfigError(msg)
        n_actions = self.spec.n_actions
        bad = (acts < 0) | (acts >= n_actions)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            msg = f'actions must be in 0..{n_actions - 1}, got {int(acts[i])} for copy {i}'
            raise ConfigError(msg)
        self._pos, self._vel, reached = step_dynamics(self._pos, self._vel, acts, self.n_axes)
        self._steps += 1
        terminated = reached
        # The time limit only truncates copies that did not also reach the goal.
        truncated = ~terminated & (self._steps >= self.max_episode_steps)
        self._done = terminated | truncated
        reward = np.where(terminated, GOAL_REWARD, STEP_REWARD)
        return self._obs(), reward, terminated.copy(), truncated
