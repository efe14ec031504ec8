"""Ball balancing on a Yaskawa Motoman MH5F arm (thesis Sec 3.4), Gymnasium-style.

A plate on the arm's flange carries a ball bearing that slides without friction. The agent
accelerates one of four joints per step and must keep the ball on the 0.5 m x 0.25 m plate for as
long as it can, at most 60 s. The physics (and the choices made where the thesis is terse) are in
:mod:`arm_sim.physics`; this module wraps them as an :class:`~idrrl_common.domain.Env` and
a :class:`~idrrl_common.domain.VectorEnv`.

Observation (12 floats; the ranges are ``spec.state_low`` / ``spec.state_high`` with the default
:class:`~arm_sim.physics.ArmParams`):

    =====  ======================  =====  ========  ========
    Index  Variable                Unit   Min       Max
    =====  ======================  =====  ========  ========
    0      ``joint_2_l`` angle     rad    -1.1345   2.6180
    1      ``joint_3_u`` angle     rad    -1.0122   3.2218
    2      ``joint_4_r`` angle     rad    -3.3161   3.3161
    3      ``joint_5_b`` angle     rad    -2.1817   2.1817
    4      ``joint_2_l`` velocity  rad/s  -2.96     2.96
    5      ``joint_3_u`` velocity  rad/s  -2.96     2.96
    6      ``joint_4_r`` velocity  rad/s  -3.48     3.48
    7      ``joint_5_b`` velocity  rad/s  -3.48     3.48
    8      ball x (plate frame)    m      -0.25     0.25
    9      ball y (plate frame)    m      -0.125    0.125
    10     ball vx                 m/s    -3.13     3.13
    11     ball vy                 m/s    -2.21     2.21
    =====  ======================  =====  ========  ========

Joint angles stay within the joint limits and speeds within the velocity limits (approximate
MH5F values; verify against your controller). The ball bounds are the plate's half-sizes and
``sqrt(2 g side)``, a speed no ball still on the plate can exceed; the observation after the ball
fell lies outside the box (a tile coder clips it). Joints ``joint_1_s`` and ``joint_6_t`` (the
thesis's yaw joints) are held at 0 and not observed; ``info`` reports all six for publishing.

Actions (8 discrete): ``2k`` is +0.5 rad/s^2 and ``2k + 1`` is -0.5 rad/s^2 on joint ``k`` of
(``joint_2_l``, ``joint_3_u``, ``joint_4_r``, ``joint_5_b``); e.g. action 2 accelerates
``joint_3_u`` positively. There is no neutral action.

Dynamics, per step of 0.01 s (Eq. 3.3-3.6; details in :mod:`arm_sim.physics`)::

    w' = clip(w + a dt, +-w_max);   q' = q + w dt + a dt^2 / 2    (a: the achieved acceleration)
    at a position limit: q' = limit, w' = 0
    pitch = q[joint_2_l] + q[joint_4_r];   roll = q[joint_3_u] + q[joint_5_b]    (angles after q')
    ax = g sin(roll), ay = g sin(pitch)    (positive roll sends the ball towards +x)
    v' = v + a_ball dt;   p' = p + v dt + a_ball dt^2 / 2

Reward: +1 for each step that ends with the ball on the plate (``|x| <= 0.25``,
``|y| <= 0.125``); -1000 for the step in which the ball leaves it. ``spec.r_max`` is 1.

Start state (parameter ``ball_start``): the arm level and at rest (all joints 0; plus a uniform
offset of up to ``params.init_joint_noise_rad`` on each of the four joints, default 0), the ball
at rest at x = -0.125 m ('left'), 0 ('middle') or +0.125 m ('right') with y = 0, or ('random',
the default) uniform over the middle half of each plate side (``|x| <= 0.125``,
``|y| <= 0.0625``).

Episode end:

* Termination: the ball has left the plate; ``terminated=True`` (reward -1000).
* Truncation: ``max_episode_steps`` steps (default 6000, i.e. 60 s) with the ball on the plate;
  ``truncated=True``, ``terminated=False``. A fall on the last allowed step is termination only,
  so that a learner never bootstraps from a fallen state.

Stepping an ended episode is an error (:class:`~idrrl_common.errors.IdrrlError`): call
``reset`` (single env) or ``reset_where`` (vector env) first.

Seeding: ``reset(seed=s)`` reseeds one :class:`numpy.random.Generator`; ``reset()`` without a seed
continues the current one (one from fresh OS entropy is made if there is none); a generator can
also be injected through ``rng``. :class:`ArmBalanceEnv` and copy 0 of
:class:`ArmBalanceVectorEnv` draw their start states the same way, so for the same seed and
actions their first episodes are bit-identical (all episodes are when the vector env has one
copy).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from arm_sim.physics import (
    ACTION_NAMES,
    BALL_STARTS,
    FALL_REWARD,
    N_ACTIONS,
    STATE_NAMES,
    STEP_REWARD,
    ArmParams,
    check_params,
    full_joint_positions,
    full_joint_velocities,
    sample_start,
    state_bounds,
    step_dynamics,
)
from idrrl_common.domain import DomainSpec, check_actions, check_can_step, check_reset_mask
from idrrl_common.errors import ConfigError, IdrrlError
from idrrl_common.validation import check_int as _check_int
from idrrl_interfaces.arm_description import JOINT_NAMES

DOMAIN_NAME = 'arm'
DEFAULT_MAX_EPISODE_STEPS = 6000  # 60 s at 0.01 s per step


def _check_ball_start(ball_start: object) -> str:
    if ball_start not in BALL_STARTS:
        msg = f'ball_start must be one of {BALL_STARTS}, got {ball_start!r}'
        raise ConfigError(msg)
    return str(ball_start)


def arm_spec(
    max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS, params: ArmParams | None = None
) -> DomainSpec:
    """The DomainSpec of the ball-balancing arm ('arm'); the state box comes from ``params``."""
    params = check_params(params)
    max_episode_steps = _check_int('max_episode_steps', max_episode_steps, 1)
    low, high = state_bounds(params)
    return DomainSpec(
        name=DOMAIN_NAME,
        state_low=low,
        state_high=high,
        state_names=STATE_NAMES,
        n_actions=N_ACTIONS,
        action_names=ACTION_NAMES,
        max_episode_steps=max_episode_steps,
        r_max=STEP_REWARD,
    )


def _joint_info(state: np.ndarray) -> dict[str, Any]:
    return {
        'joint_names': JOINT_NAMES,
        'joint_positions_rad': full_joint_positions(state),
        'joint_velocities_rad_s': full_joint_velocities(state),
    }


def eval_starts(params: ArmParams | None = None) -> np.ndarray:
    """The thesis's three starts (ball at rest left, middle, right; the arm level), (3, 12):
    the fixed start set for evaluating greedy policies."""
    params = check_params(params)
    rng = np.random.default_rng(0)  # unused by the fixed starts
    return np.concatenate([sample_start(rng, 1, params, start)
                           for start in ('left', 'middle', 'right')])


class ArmBalanceEnv:
    """One ball-balancing episode at a time, Gymnasium-style (see the module docstring)."""

    def __init__(
        self,
        params: ArmParams | None = None,
        ball_start: str = 'random',
        max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
        *,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.params = check_params(params)
        self.spec = arm_spec(max_episode_steps, self.params)
        self.ball_start = _check_ball_start(ball_start)
        self.max_episode_steps = self.spec.max_episode_steps
        self._rng = rng
        # Batch of one, so that the arithmetic is that of copy 0 of the vector env.
        self._state = np.zeros((1, len(STATE_NAMES)))
        self._steps = 0
        self._started = False
        self._done = False

    @property
    def elapsed_steps(self) -> int:
        """Steps taken in the current episode."""
        return self._steps

    @property
    def state(self) -> np.ndarray:
        """The current 12-dim state (a copy)."""
        state: np.ndarray = self._state[0].copy()
        return state

    def _info(self) -> dict[str, Any]:
        info = {
            'elapsed_steps': self._steps,
            'sim_time_ns': self._steps * self.params.step_ns,
        }
        info.update(_joint_info(self._state[0]))
        return info

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; returns ``(obs, info)``. ``seed`` reseeds the generator.

        ``info`` holds ``elapsed_steps`` (0), ``sim_time_ns`` (0), ``joint_names`` (the six
        MH5F joints) and ``joint_positions_rad`` / ``joint_velocities_rad_s`` (shape (6,), in
        ``joint_names`` order).
        """
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self._state = sample_start(self._rng, 1, self.params, self.ball_start)
        self._steps = 0
        self._started = True
        self._done = False
        return self.state, self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action``; returns ``(obs, reward, terminated, truncated, info)``.

        ``info`` holds what :meth:`reset` gives (after this step) plus ``ball_on_plate``
        (``not terminated``).
        """
        if not self._started:
            msg = 'ArmBalanceEnv.step called before reset(); call reset(seed=...) first'
            raise IdrrlError(msg)
        if self._done:
            msg = (
                f'ArmBalanceEnv.step called after the episode ended (at step {self._steps});'
                ' call reset() first'
            )
            raise IdrrlError(msg)
        if (
            isinstance(action, (bool, np.bool_))
            or not isinstance(action, (int, np.integer))
            or not 0 <= action < N_ACTIONS
        ):
            msg = f'action must be an int in 0..{N_ACTIONS - 1}, got {action!r}'
            raise ConfigError(msg)
        result = step_dynamics(self._state, np.array([action], dtype=np.int64), self.params)
        self._state = result.state
        self._steps += 1
        terminated = bool(result.terminated[0])
        # The time limit only truncates an episode in which the ball did not also fall.
        truncated = not terminated and self._steps >= self.max_episode_steps
        self._done = terminated or truncated
        reward = FALL_REWARD if terminated else STEP_REWARD
        info = self._info()
        info['ball_on_plate'] = not terminated
        return self.state, reward, terminated, truncated, info


class ArmBalanceVectorEnv:
    """``num_envs`` independent ball-balancing copies stepped together (the VectorEnv protocol).

    Each copy keeps its own step counter. A copy that terminated or was truncated stays ended:
    ``step`` raises :class:`~idrrl_common.errors.IdrrlError` while any copy is ended, so the
    caller must restart ended copies with ``reset_where(terminated | truncated)`` before the
    next step. ``reset(seed=)`` seeds one generator shared by all copies and restarts them all.
    """

    def __init__(
        self,
        num_envs: int,
        params: ArmParams | None = None,
        ball_start: str = 'random',
        max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
        *,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.num_envs = _check_int('num_envs', num_envs, 1)
        self.params = check_params(params)
        self.spec = arm_spec(max_episode_steps, self.params)
        self.ball_start = _check_ball_start(ball_start)
        self.max_episode_steps = self.spec.max_episode_steps
        self._rng = rng
        self._state = np.zeros((self.num_envs, len(STATE_NAMES)))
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

    @property
    def joint_positions_rad(self) -> np.ndarray:
        """All six joint angles of every copy, shape (num_envs, 6), ``JOINT_NAMES`` order."""
        return full_joint_positions(self._state)

    def _obs(self) -> np.ndarray:
        return self._state.copy()

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Restart every copy; returns obs (num_envs, 12). ``seed`` reseeds the generator."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self._state = sample_start(self._rng, self.num_envs, self.params, self.ball_start)
        self._steps[:] = 0
        self._done[:] = False
        self._started = True
        return self._obs()

    def reset_to(self, states: np.ndarray) -> np.ndarray:
        """Restart every copy at the given states (num_envs, 12) (e.g. :func:`eval_starts`);
        returns the obs. Later ``reset_where`` calls draw starts as ``ball_start`` says."""
        st = np.asarray(states, dtype=np.float64)
        if st.shape != (self.num_envs, len(STATE_NAMES)) or not np.all(np.isfinite(st)):
            msg = (f'states must be finite of shape ({self.num_envs}, {len(STATE_NAMES)}), '
                   f'got shape {st.shape}')
            raise ConfigError(msg)
        if self._rng is None:
            self._rng = np.random.default_rng()
        self._state = st.copy()
        self._steps[:] = 0
        self._done[:] = False
        self._started = True
        return self._obs()

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        """Restart the copies where ``mask`` (bool, shape (num_envs,)) is True; returns all obs."""
        started = self._started and self._rng is not None
        mask = check_reset_mask('ArmBalanceVectorEnv', started, mask, self.num_envs)
        assert self._rng is not None  # check_reset_mask raised unless started
        count = int(mask.sum())
        if count:
            self._state[mask] = sample_start(self._rng, count, self.params, self.ball_start)
            self._steps[mask] = 0
            self._done[mask] = False
        return self._obs()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every copy; returns ``(obs, reward, terminated, truncated)``, batch-first."""
        check_can_step('ArmBalanceVectorEnv', self._started, self._done)
        acts = check_actions(actions, self.num_envs, N_ACTIONS)
        result = step_dynamics(self._state, acts, self.params)
        self._state = result.state
        self._steps += 1
        terminated = result.terminated
        # The time limit only truncates copies in which the ball did not also fall.
        truncated = ~terminated & (self._steps >= self.max_episode_steps)
        self._done = terminated | truncated
        return self._obs(), result.reward, terminated.copy(), truncated
