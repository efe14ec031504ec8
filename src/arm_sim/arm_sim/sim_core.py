"""What the ``arm_sim`` node does, without ROS: configuration, episodes, stamps, commands.

:mod:`arm_sim.node` only turns the objects made here into messages and back. Everything that
decides *what* is published *when* lives in this module (no rclpy), so plain pytest covers it.

Configuration
-------------
:class:`SimConfig` holds every ROS parameter of the node (same names, same defaults; the
node's descriptors come from its field metadata). It validates itself and raises
:class:`~idrrl_common.errors.ConfigError` naming the parameter, the value and what was
expected.

Time
----
Integer nanoseconds. Sim time starts at 0 (the first episode's start state) and advances by one
step ``dt`` (``ArmParams.step_ns``, 0.01 s) with every step *and* with every episode change, so
the start state of the next episode has a stamp of its own: stamps strictly increase over a run
and no two states share one. ``dt`` is fixed at the thesis's 0.01 s.

Episodes
--------
Numbered from 1. :meth:`SimCore.begin` starts episode 1; :meth:`SimCore.step` advances it; when
a step ends it (the ball fell: terminated; ``max_episode_steps`` reached: truncated), or
:meth:`SimCore.reset` ends it (reason ``'reset'``), the core emits the end event and at once
the next episode's start event and start state, unless ``max_episodes`` episodes have ended:
then it emits only the end event and :attr:`SimCore.done` becomes True. Episodes ended by a
reset count towards ``max_episodes``.

Each call returns the :data:`Output` items to publish, in publication order:
:class:`Snapshot` (one state: ``/joint_states``, ``/ball/odom``, ``/reward``, ``/clock``) and
:class:`EpisodeEvent` (``/episode/events``).

The episodes are those of :class:`~arm_sim.env.ArmBalanceEnv`: for the same seed and actions
the states, rewards and episode ends are bit-identical (the first episode is
``env.reset(seed=seed)``, the later ones ``env.reset()``).

Commands
--------
:func:`command_to_action` maps the four accelerations of a command message to an action index
(see :mod:`arm_sim.physics`) or raises :class:`CommandRejected` with one of
:data:`REJECT_REASONS`. There is no neutral action (as in the thesis): an all-zero command is
refused (reason ``'neutral'``), as is anything else outside the 8 actions.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import numpy as np

from arm_sim.interfaces import (
    STATUS_RUNNING,
    STATUS_START,
    STATUS_TERMINATED,
    STATUS_TRUNCATED,
)
from arm_sim.physics import (
    BALL_POS,
    BALL_STARTS,
    BALL_VEL,
    FALL_REWARD,
    MH5F_POSITION_LOWER_RAD,
    MH5F_POSITION_UPPER_RAD,
    MH5F_VELOCITY_LIMIT_RAD_S,
    N_ACTIONS,
    N_STATE,
    N_USED_JOINTS,
    STEP_REWARD,
    ArmParams,
    full_joint_positions,
    full_joint_velocities,
    sample_start,
    step_dynamics,
    step_with_accelerations,
)
from idrrl_common.errors import ConfigError, IdrrlError

MODES = ('lockstep', 'realtime')
# Executors a node can be spun with (arm_sim.runtime): rclpy's EventsExecutor or the stock one.
EXECUTORS = ('events', 'single')
# A command entry counts as +-accel (or as 0) when it is within this of it: a learner that
# computes its command as sign * accel in float64 is exact, one that went through text is not.
COMMAND_TOLERANCE = 1e-9
REJECT_REASONS = ('wrong_length', 'non_finite', 'neutral', 'not_an_action')
# Seeds are int64 ROS parameters; -1 asks for fresh OS entropy.
SEED_ENTROPY = -1
_INT64_MAX = 2**63 - 1


def _doc(help_text: str, *, low: float | None = None, high: float | None = None,
         **kw: Any) -> Any:
    """A field with its ROS parameter description and, for numbers, the descriptor range."""
    return field(metadata={'help': help_text, 'range': (low, high)}, **kw)


def _require(ok: bool, name: str, value: object, expected: str) -> None:
    if not ok:
        msg = f'parameter {name} = {value!r} is invalid: expected {expected}'
        raise ConfigError(msg)


def _is_int(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class SimConfig:
    """The ``arm_sim`` node's parameters (ROS parameter name = field name)."""

    mode: str = _doc(
        "'lockstep': one step per valid command, then wait for the next (learning at any "
        "speed); 'realtime': a 100 Hz wall-clock timer steps the sim, holding the last valid "
        'command (zero acceleration until the first command of an episode).',
        default='lockstep',
    )
    ball_start: str = _doc(
        "Ball start position: 'left' (x = -0.125 m), 'middle', 'right' (x = +0.125 m) or "
        "'random' (uniform over the middle half of each plate side).",
        default='random',
    )
    seed: int = _doc(
        'Seed of the start-state generator (one generator for the whole run); -1: fresh OS '
        'entropy.',
        default=0, low=SEED_ENTROPY, high=_INT64_MAX,
    )
    max_episode_steps: int = _doc(
        'Steps after which an episode is truncated (6000 = 60 s, the thesis).',
        default=6000, low=1, high=_INT64_MAX,
    )
    max_episodes: int = _doc(
        'Stop after this many episodes have ended (any reason, resets included); 0: never.',
        default=0, low=0, high=_INT64_MAX,
    )
    shutdown_when_done: bool = _doc(
        'When max_episodes is reached, shut down (the process exits 0) instead of idling.',
        default=False,
    )
    accel_rad_s2: float = _doc(
        'Joint acceleration of one action, rad/s^2 (thesis: 0.5). Commands must use exactly '
        'this magnitude.',
        default=0.5, low=0.0, high=1000.0,
    )
    position_lower_rad: tuple[float, ...] = _doc(
        'Lower position limit of each of the 6 joints (joint_1_s .. joint_6_t), rad. '
        'Approximate MH5F values; verify against your controller.',
        default=MH5F_POSITION_LOWER_RAD,
    )
    position_upper_rad: tuple[float, ...] = _doc(
        'Upper position limit of each of the 6 joints, rad. Approximate MH5F values.',
        default=MH5F_POSITION_UPPER_RAD,
    )
    velocity_limit_rad_s: tuple[float, ...] = _doc(
        'Speed limit (symmetric) of each of the 6 joints, rad/s. Approximate MH5F values.',
        default=MH5F_VELOCITY_LIMIT_RAD_S,
    )
    plate_size_x_m: float = _doc(
        'Plate side along the ball x axis, m (thesis: 0.5).', default=0.5, low=0.0, high=10.0
    )
    plate_size_y_m: float = _doc(
        'Plate side along the ball y axis, m (thesis: 0.25).', default=0.25, low=0.0, high=10.0
    )
    lockstep_republish_s: float = _doc(
        'Lockstep only: re-publish the latest state (same stamp) when no command came for '
        'this long, so that a learner started late gets going; 0: never.',
        default=1.0, low=0.0, high=3600.0,
    )
    publish_clock: bool = _doc('Publish sim time on /clock.', default=True)
    start_subscribers: int = _doc(
        'Begin the first episode only once at least this many subscriptions are matched on '
        'each of /joint_states, /ball/odom, /reward and /episode/events; 0: at once. A '
        'subscriber matched later misses the start state (volatile) and gets the start event '
        '(transient local) long before it; idrrl-bringup sets 1, the recorder it started '
        'first, so that the recorder gets the first episode from its start.',
        default=0, low=0, high=_INT64_MAX,
    )
    executor: str = _doc(
        "Executor spinning the node: 'events' (rclpy's EventsExecutor: several times less CPU "
        "per callback, the lockstep loop runs faster) or 'single' (SingleThreadedExecutor).",
        default='events',
    )

    def __post_init__(self) -> None:
        _require(self.mode in MODES, 'mode', self.mode, f'one of {MODES}')
        _require(self.executor in EXECUTORS, 'executor', self.executor, f'one of {EXECUTORS}')
        _require(self.ball_start in BALL_STARTS, 'ball_start', self.ball_start,
                 f'one of {BALL_STARTS}')
        _require(_is_int(self.seed) and self.seed >= SEED_ENTROPY, 'seed', self.seed,
                 f'an integer >= 0, or {SEED_ENTROPY} for fresh OS entropy')
        _require(_is_int(self.max_episode_steps) and self.max_episode_steps >= 1,
                 'max_episode_steps', self.max_episode_steps, 'an integer >= 1')
        _require(_is_int(self.max_episodes) and self.max_episodes >= 0, 'max_episodes',
                 self.max_episodes, 'an integer >= 0 (0: unlimited)')
        for name in ('shutdown_when_done', 'publish_clock'):
            value = getattr(self, name)
            _require(isinstance(value, bool), name, value, 'true or false')
        _require(_is_int(self.start_subscribers) and self.start_subscribers >= 0,
                 'start_subscribers', self.start_subscribers, 'an integer >= 0 (0: at once)')
        _require(_is_real(self.lockstep_republish_s)
                 and math.isfinite(self.lockstep_republish_s)
                 and self.lockstep_republish_s >= 0.0,
                 'lockstep_republish_s', self.lockstep_republish_s,
                 'a finite number of seconds >= 0 (0: never)')
        # ArmParams checks the physics fields under the same names and raises ConfigError; say
        # that they are parameters, as for the fields above.
        try:
            params = ArmParams(
                accel_rad_s2=self.accel_rad_s2,
                position_lower_rad=self.position_lower_rad,
                position_upper_rad=self.position_upper_rad,
                velocity_limit_rad_s=self.velocity_limit_rad_s,
                plate_size_x_m=self.plate_size_x_m,
                plate_size_y_m=self.plate_size_y_m,
            )
        except ConfigError as err:
            msg = f'invalid parameter: {err}'
            raise ConfigError(msg) from err
        # Store the normalised tuples (lists from a caller, float tuples), like ArmParams.
        for name in ('position_lower_rad', 'position_upper_rad', 'velocity_limit_rad_s'):
            object.__setattr__(self, name, getattr(params, name))
        object.__setattr__(self, '_params', params)

    @property
    def arm_params(self) -> ArmParams:
        """The physics parameters this configuration describes."""
        return self._params  # type: ignore[attr-defined, no-any-return]

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def stamp_parts(stamp_ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a non-negative stamp, as builtin_interfaces/Time holds it."""
    if not _is_int(stamp_ns) or stamp_ns < 0:
        msg = f'stamp_ns must be an integer >= 0, got {stamp_ns!r}'
        raise IdrrlError(msg)
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return sec, nanosec


# --- Commands --------------------------------------------------------------------------------


class CommandRejected(IdrrlError, ValueError):
    """A command message is not one of the 8 actions; ``reason`` is one of REJECT_REASONS."""

    def __init__(self, reason: str, msg: str) -> None:
        super().__init__(msg)
        self.reason = reason


def command_to_action(values: Sequence[float], accel_rad_s2: float,
                      tol: float = COMMAND_TOLERANCE) -> int:
    """The action index of a command's 4 joint accelerations (``joint_2_l .. joint_5_b``).

    Action ``2k`` is ``+accel_rad_s2`` on entry ``k``, ``2k + 1`` is ``-accel_rad_s2``; the
    other entries must be 0. Every entry may be off by ``tol``.

    Raises:
        CommandRejected: ``'wrong_length'`` (not 4 entries), ``'non_finite'`` (NaN or inf),
            ``'neutral'`` (all 0: the thesis has no neutral action) or ``'not_an_action'``.
    """
    n = len(values)  # first, and O(1): a huge message is refused without reading it
    if n != N_USED_JOINTS:
        msg = f'command has {n} entries, expected {N_USED_JOINTS} (joint_2_l .. joint_5_b)'
        raise CommandRejected('wrong_length', msg)
    vals = [float(v) for v in values]
    if not all(math.isfinite(v) for v in vals):
        msg = f'command {vals} holds NaN or inf'
        raise CommandRejected('non_finite', msg)
    moving = [k for k, v in enumerate(vals) if abs(v) > tol]
    if not moving:
        msg = (f'command {vals} is all zero: there is no neutral action (exactly one entry '
               f'must be +-{accel_rad_s2:g})')
        raise CommandRejected('neutral', msg)
    if len(moving) != 1 or abs(abs(vals[moving[0]]) - accel_rad_s2) > tol:
        msg = (f'command {vals} is not an action: expected exactly one entry +-{accel_rad_s2:g} '
               'and the others 0')
        raise CommandRejected('not_an_action', msg)
    k = moving[0]
    return 2 * k + (0 if vals[k] > 0.0 else 1)


def action_to_command(action: int, accel_rad_s2: float) -> list[float]:
    """The 4 joint accelerations of an action index (the inverse of command_to_action)."""
    if not _is_int(action) or not 0 <= action < N_ACTIONS:
        msg = f'action must be an int in 0..{N_ACTIONS - 1}, got {action!r}'
        raise ConfigError(msg)
    command = [0.0] * N_USED_JOINTS
    command[action // 2] = accel_rad_s2 if action % 2 == 0 else -accel_rad_s2
    return command


class RejectCounter:
    """Rejected commands per reason, and when each reason may be logged again.

    ``record`` returns True for the first reject of a reason and then at most once per
    ``interval_s`` per reason, so a flood of one kind of bad message neither fills the log nor
    hides a different kind.
    """

    def __init__(self, interval_s: float = 5.0) -> None:
        self.interval_s = interval_s
        self.counts: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
        self._last_logged_s: dict[str, float] = {}

    def record(self, reason: str, now_s: float) -> bool:
        if reason not in self.counts:
            msg = f'unknown reject reason {reason!r}, expected one of {REJECT_REASONS}'
            raise IdrrlError(msg)
        self.counts[reason] += 1
        last = self._last_logged_s.get(reason)
        if last is None or now_s - last >= self.interval_s:
            self._last_logged_s[reason] = now_s
            return True
        return False

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        return ', '.join(f'{reason} {count}' for reason, count in self.counts.items())


# --- Episodes --------------------------------------------------------------------------------


class Snapshot(NamedTuple):
    """One simulator state, as the four state topics publish it (same stamp on all)."""

    stamp_ns: int
    episode: int
    steps: int  # steps taken in this episode so far
    status: int  # STATUS_START / RUNNING / TERMINATED / TRUNCATED (interfaces)
    reward: float  # reward of the step that led here; 0.0 at the start
    joint_positions_rad: tuple[float, ...]  # 6, JOINT_NAMES order
    joint_velocities_rad_s: tuple[float, ...]  # 6
    ball_position_m: tuple[float, float]  # plate frame
    ball_velocity_m_s: tuple[float, float]


class EpisodeEvent(NamedTuple):
    """One ``/episode/events`` message: an episode started or ended."""

    event: str  # 'start' / 'end'
    episode: int
    stamp_ns: int  # start: the start state's stamp; end: the last state's stamp
    steps: int
    return_: float  # sum of the episode's rewards
    reason: str  # start: 'running'; end: 'fell' / 'time_limit' / 'reset'

    def to_json(self) -> str:
        """The JSON text of the contract (key ``return``, not ``return_``)."""
        return json.dumps(
            {'event': self.event, 'episode': self.episode, 'stamp_ns': self.stamp_ns,
             'steps': self.steps, 'return': self.return_, 'reason': self.reason},
            allow_nan=False)


Output = Snapshot | EpisodeEvent

END_REASON_FELL = 'fell'
END_REASON_TIME_LIMIT = 'time_limit'
END_REASON_RESET = 'reset'


class SimCore:
    """Episode bookkeeping and sim time of one simulator run (see the module docstring)."""

    def __init__(self, config: SimConfig, *, rng: np.random.Generator | None = None) -> None:
        if not isinstance(config, SimConfig):
            msg = f'config must be a SimConfig, got {type(config).__name__}'
            raise ConfigError(msg)
        self.config = config
        self.params = config.arm_params
        if rng is None:
            rng = np.random.default_rng(None if config.seed == SEED_ENTROPY else config.seed)
        self._rng = rng
        self._state = np.zeros((1, N_STATE))  # a batch of one, as ArmBalanceEnv keeps it
        self.sim_time_ns = 0
        self.episode = 0  # 0 until begin()
        self.steps = 0
        self.episode_return = 0.0
        self.episodes_ended = 0
        self.done = False
        self.latest: Snapshot | None = None

    @property
    def step_ns(self) -> int:
        return self.params.step_ns

    @property
    def started(self) -> bool:
        return self.episode > 0

    @property
    def state(self) -> np.ndarray:
        """The current 12-dim state (a copy)."""
        return self._state[0].copy()

    def begin(self) -> list[Output]:
        """Start episode 1 at sim time 0: its start event and start state."""
        if self.started:
            msg = 'SimCore.begin called twice; it starts the first episode only'
            raise IdrrlError(msg)
        return self._start_episode()

    def step(self, action: int | None) -> list[Output]:
        """Advance one step with ``action`` (0..7), or with zero acceleration for ``None``.

        Returns the new state, followed, if the step ended the episode, by the end event and
        (unless ``max_episodes`` is reached) the next episode's start event and start state.
        """
        self._check_running('step')
        if action is None:
            # Realtime mode before the first command: hold the arm (not one of the 8 actions).
            result = step_with_accelerations(self._state, np.zeros((1, N_USED_JOINTS)),
                                             self.params)
        else:
            if not _is_int(action) or not 0 <= action < N_ACTIONS:
                msg = f'action must be an int in 0..{N_ACTIONS - 1} or None, got {action!r}'
                raise ConfigError(msg)
            result = step_dynamics(self._state, np.array([action], dtype=np.int64),
                                   self.params)
        self._state = result.state
        self.steps += 1
        self.sim_time_ns += self.step_ns
        terminated = bool(result.terminated[0])
        # As in ArmBalanceEnv: a fall on the last allowed step is a termination, not a
        # truncation, so that a learner never bootstraps from a fallen state.
        truncated = not terminated and self.steps >= self.config.max_episode_steps
        reward = FALL_REWARD if terminated else STEP_REWARD
        self.episode_return += reward
        status = (STATUS_TERMINATED if terminated
                  else STATUS_TRUNCATED if truncated else STATUS_RUNNING)
        out: list[Output] = [self._snapshot(status, reward)]
        if terminated or truncated:
            out += self._end_episode(END_REASON_FELL if terminated else END_REASON_TIME_LIMIT)
        return out

    def reset(self) -> list[Output]:
        """End the current episode (reason ``'reset'``) and start the next, as a step would."""
        self._check_running('reset')
        return self._end_episode(END_REASON_RESET)

    def _check_running(self, what: str) -> None:
        if not self.started:
            msg = f'SimCore.{what} called before begin()'
            raise IdrrlError(msg)
        if self.done:
            msg = (f'SimCore.{what} called after max_episodes = {self.config.max_episodes} '
                   'episodes ended')
            raise IdrrlError(msg)

    def _end_episode(self, reason: str) -> list[Output]:
        # The end event carries the stamp of the episode's last state (already published).
        out: list[Output] = [EpisodeEvent('end', self.episode, self.sim_time_ns, self.steps,
                                          self.episode_return, reason)]
        self.episodes_ended += 1
        limit = self.config.max_episodes
        if limit and self.episodes_ended >= limit:
            self.done = True
            return out
        # The next start state gets a stamp of its own (one dt later), so that stamps stay
        # unique and increasing across episodes.
        self.sim_time_ns += self.step_ns
        return out + self._start_episode()

    def _start_episode(self) -> list[Output]:
        self.episode += 1
        self.steps = 0
        self.episode_return = 0.0
        self._state = sample_start(self._rng, 1, self.params, self.config.ball_start)
        start = EpisodeEvent('start', self.episode, self.sim_time_ns, 0, 0.0, 'running')
        return [start, self._snapshot(STATUS_START, 0.0)]

    def _snapshot(self, status: int, reward: float) -> Snapshot:
        s = self._state[0]
        snap = Snapshot(
            stamp_ns=self.sim_time_ns,
            episode=self.episode,
            steps=self.steps,
            status=status,
            reward=float(reward),
            joint_positions_rad=tuple(full_joint_positions(s).tolist()),
            joint_velocities_rad_s=tuple(full_joint_velocities(s).tolist()),
            ball_position_m=(float(s[BALL_POS][0]), float(s[BALL_POS][1])),
            ball_velocity_m_s=(float(s[BALL_VEL][0]), float(s[BALL_VEL][1])),
        )
        self.latest = snap
        return snap
