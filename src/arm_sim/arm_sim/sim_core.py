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
Numbered from 1 (from ``first_episode`` in a resumed run: the start states then continue the
sequence of the run, see :class:`SimConfig`). :meth:`SimCore.begin` starts the first episode;
:meth:`SimCore.step` advances it; when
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

Tasks
-----
Parameter ``task`` (:data:`TASKS`) selects the physics. ``'text'`` (the default) is the task of
the thesis's text, :mod:`arm_sim.physics`: 4 controlled joints (``joint_2_l .. joint_5_b``), a
12-dim state, 8 actions, the MH5F's joint limits, a 0.5 m x 0.25 m plate. ``'code'`` is the
task as the thesis author's code poses it, :mod:`arm_sim.task_code`: 5 controlled joints
(``joint_2_l .. joint_6_t``, ``joint_1_s`` held at 0), 14 simulation numbers (the learner
observes 9 of them), 11 actions (10 without the no-op, parameter ``noop``), no joint limits, a
0.25 m square plate, the ball at rest at x, y ~ U[-0.05, 0.05] m. Its episodes are those of
:class:`~arm_sim.task_code.CodeArmEnv` in the same way. Both publish the same messages (all 6
joints; the code task's ``joint_1_s`` stays at 0). The text-only parameters (``ball_start``
other than ``'random'``, the joint limits, the plate sizes) must keep their defaults with
``'code'``; ``max_episode_steps`` is the parameter's value for either task (the author's code
runs 10,000 steps: set it).

Commands
--------
:func:`command_to_action` maps the accelerations of a command message to an action index
(see :mod:`arm_sim.physics` and :mod:`arm_sim.task_code`) or raises :class:`CommandRejected`
with one of :data:`REJECT_REASONS`. A :class:`CommandLayout` says what a command holds: for
``'text'`` 4 entries (``joint_2_l .. joint_5_b``) and no neutral action (as in the thesis): an
all-zero command is refused (reason ``'neutral'``), as is anything else outside the 8 actions.
For ``'code'`` 5 entries (``joint_2_l .. joint_6_t``), and the all-zero command is the no-op
(action 10) when the task has one, refused as ``'neutral'`` when it has not.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from arm_sim import task_code
from arm_sim.markers import check_frame_id
from arm_sim.physics import (
    BALL_POS,
    BALL_STARTS,
    BALL_VEL,
    FALL_REWARD,
    JOINT_POS,
    JOINT_VEL,
    MH5F_POSITION_LOWER_RAD,
    MH5F_POSITION_UPPER_RAD,
    MH5F_VELOCITY_LIMIT_RAD_S,
    N_ACTIONS,
    N_STATE,
    N_USED_JOINTS,
    STEP_REWARD,
    USED_JOINTS,
    ArmParams,
    sample_start,
    step_dynamics,
    step_with_accelerations,
)
from arm_sim.task_code import CodeArmParams
from idrrl_common.errors import ConfigError, IdrrlError
from idrrl_common.params import EXECUTORS
from idrrl_common.validation import doc as _doc
from idrrl_common.validation import is_int as _is_int
from idrrl_common.validation import is_real as _is_real
from idrrl_interfaces.arm import (
    STATUS_RUNNING,
    STATUS_START,
    STATUS_TERMINATED,
    STATUS_TRUNCATED,
    WORLD_FRAME,
)
from idrrl_interfaces.arm_description import TASKS

MODES = ('lockstep', 'realtime')


# The code task's no-op action: action_accelerations gives it zero accelerations (it selects a
# joint that does not exist), with or without CodeArmParams.noop; realtime mode holds it.
CODE_NOOP_ACTION = 2 * task_code.N_JOINTS
# The parameters that only the text's task has: with task 'code' they must keep their defaults.
TEXT_ONLY_PARAMETERS = ('position_lower_rad', 'position_upper_rad', 'velocity_limit_rad_s',
                        'plate_size_x_m', 'plate_size_y_m')
# A command entry counts as +-accel (or as 0) when it is within this of it: a learner that
# computes its command as sign * accel in float64 is exact, one that went through text is not.
COMMAND_TOLERANCE = 1e-9
REJECT_REASONS = ('wrong_length', 'non_finite', 'neutral', 'not_an_action')
# Seeds are int64 ROS parameters; -1 asks for fresh OS entropy.
SEED_ENTROPY = -1
# Resuming draws and discards the starts of the episodes before first_episode (~1 s per 10^6
# episodes): bounded so that a wrong value cannot keep the node busy for hours.
MAX_FIRST_EPISODE = 10**8
_SKIP_CHUNK = 65536
_INT64_MAX = 2**63 - 1
# /arm/markers: every 5th state, 20 per s of sim time (bag size and step rate with and without
# markers: docs/visualization.md).
DEFAULT_MARKERS_EVERY_N_STEPS = 5


def _require(ok: bool, name: str, value: object, expected: str) -> None:
    if not ok:
        msg = f'parameter {name} = {value!r} is invalid: expected {expected}'
        raise ConfigError(msg)


@dataclass(frozen=True)
class SimConfig:
    """The ``arm_sim`` node's parameters (ROS parameter name = field name)."""

    task: str = _doc(
        "'text': the task of the thesis's text (4 joints joint_2_l .. joint_5_b, 12-dim state, "
        "8 actions, joint limits, 0.5 m x 0.25 m plate); 'code': the task as the author's code "
        'poses it (5 joints joint_2_l .. joint_6_t, commands of 5 accelerations, 11 actions '
        'with the no-op = the all-zero command, no joint limits, 0.25 m square plate, ball at '
        'x, y ~ U[-0.05, 0.05] m; arm_sim.task_code). With code, ball_start must be random and '
        'the joint limits and plate sizes keep their defaults.',
        default='text',
    )
    noop: bool = _doc(
        "Task 'code' only: offer the no-op action 10, an all-zero command (the code: true); "
        "false: 10 actions, an all-zero command is refused as 'neutral'. The text's task has "
        'no no-op whatever this says.',
        default=True,
    )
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
    first_episode: int = _doc(
        'Number of the first episode (a resumed run continues with the episode after those it '
        'has done: idrrl-bringup sets it from the run). The start states continue the run '
        "too: episode k's start is the k-th draw of the seed's generator, whatever episode "
        'the simulator started at (the starts of episodes 1 .. first_episode - 1 are drawn '
        'and discarded first), so a resumed run sees the starts an uninterrupted one would.',
        default=1, low=1, high=_INT64_MAX,
    )
    max_episode_steps: int = _doc(
        'Steps after which an episode is truncated (6000 = 60 s, the thesis; the '
        "author's code runs 10000 with task 'code': set it).",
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
    publish_step: bool = _doc(
        'Publish each state also as one /arm/step message (std_msgs/Float64MultiArray, '
        'idrrl_interfaces.arm.STEP_FIELDS), right after /reward: the control path '
        "a learner takes in one message (the learner's state_source 'step').",
        default=True,
    )
    publish_markers: bool = _doc(
        'Publish the arm, plate and ball as a visualization_msgs/MarkerArray on /arm/markers '
        '(RViz, Foxglove; arm_sim.markers); the recorder records it by default.',
        default=True,
    )
    markers_every_n_steps: int = _doc(
        'Publish the markers of every N-th state of an episode (its start state included) and '
        'of its last state; 1: every state (100 per s of sim time).',
        default=DEFAULT_MARKERS_EVERY_N_STEPS, low=1, high=_INT64_MAX,
    )
    markers_frame_id: str = _doc(
        'The fixed frame of every marker (no /tf is published: set it as the fixed frame in '
        'RViz / the display frame in Foxglove).',
        default=WORLD_FRAME,
    )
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
        _require(self.task in TASKS, 'task', self.task, f'one of {TASKS}')
        _require(self.mode in MODES, 'mode', self.mode, f'one of {MODES}')
        _require(self.executor in EXECUTORS, 'executor', self.executor, f'one of {EXECUTORS}')
        _require(self.ball_start in BALL_STARTS, 'ball_start', self.ball_start,
                 f'one of {BALL_STARTS}')
        _require(_is_int(self.seed) and self.seed >= SEED_ENTROPY, 'seed', self.seed,
                 f'an integer >= 0, or {SEED_ENTROPY} for fresh OS entropy')
        _require(_is_int(self.first_episode) and 1 <= self.first_episode <= MAX_FIRST_EPISODE,
                 'first_episode', self.first_episode,
                 f'an integer in 1..{MAX_FIRST_EPISODE} (the episode number to start at)')
        _require(_is_int(self.max_episode_steps) and self.max_episode_steps >= 1,
                 'max_episode_steps', self.max_episode_steps, 'an integer >= 1')
        _require(_is_int(self.max_episodes) and self.max_episodes >= 0, 'max_episodes',
                 self.max_episodes, 'an integer >= 0 (0: unlimited)')
        for name in ('shutdown_when_done', 'publish_clock', 'publish_step', 'noop',
                     'publish_markers'):
            value = getattr(self, name)
            _require(isinstance(value, bool), name, value, 'true or false')
        _require(_is_int(self.markers_every_n_steps) and self.markers_every_n_steps >= 1,
                 'markers_every_n_steps', self.markers_every_n_steps, 'an integer >= 1')
        try:
            check_frame_id(self.markers_frame_id)
        except ConfigError as err:
            msg = f'parameter markers_frame_id: {err}'
            raise ConfigError(msg) from err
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
        code: CodeArmParams | None = None
        if self.task == 'code':
            _require(self.ball_start == 'random', 'ball_start', self.ball_start,
                     "'random' with task 'code' (the code's ball starts at x, y ~ "
                     f'U[-{CodeArmParams().ball_start_half_width_m:g}, '
                     f'{CodeArmParams().ball_start_half_width_m:g}] m)')
            text_defaults = ArmParams()
            for name in TEXT_ONLY_PARAMETERS:
                default = getattr(text_defaults, name)
                _require(getattr(params, name) == default, name, getattr(self, name),
                         f"its default {_ros_text(default)} with task 'code' (it belongs to the "
                         "text's task; the code has no joint limits and a "
                         f'{CodeArmParams().plate_size_m:g} m square plate)')
            try:
                code = CodeArmParams(accel_rad_s2=self.accel_rad_s2, noop=self.noop)
            except ConfigError as err:
                msg = f'invalid parameter: {err}'
                raise ConfigError(msg) from err
        object.__setattr__(self, '_code_params', code)

    @property
    def arm_params(self) -> ArmParams:
        """The text task's physics parameters this configuration describes (validated for
        either task; the code task's are :attr:`code_params`)."""
        params: ArmParams = self._params  # type: ignore[attr-defined]  # set by __post_init__
        return params

    @property
    def code_params(self) -> CodeArmParams | None:
        """The code task's physics parameters; None with task 'text'."""
        params: CodeArmParams | None = self._code_params  # type: ignore[attr-defined]  # set by __post_init__
        return params

    @property
    def task_params(self) -> ArmParams | CodeArmParams:
        """The physics parameters of the selected task."""
        code = self.code_params
        return self.arm_params if code is None else code

    @property
    def command_layout(self) -> CommandLayout:
        """What a command message holds for the selected task."""
        return command_layout(self.task, noop=self.noop)

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def _ros_text(value: object) -> str:
    """A default as a parameters file writes it (a list for a tuple)."""
    return repr(list(value)) if isinstance(value, tuple) else repr(value)


def stamp_parts(stamp_ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a non-negative stamp, as builtin_interfaces/Time holds it."""
    if not _is_int(stamp_ns) or stamp_ns < 0:
        msg = f'stamp_ns must be an integer >= 0, got {stamp_ns!r}'
        raise IdrrlError(msg)
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return sec, nanosec


# --- Commands --------------------------------------------------------------------------------


class CommandRejected(IdrrlError, ValueError):
    """A command message is not one of the task's actions; ``reason`` is one of
    REJECT_REASONS."""

    def __init__(self, reason: str, msg: str) -> None:
        super().__init__(msg)
        self.reason = reason


class CommandLayout(NamedTuple):
    """What the entries of a command message are for one task.

    Entry ``k`` is the acceleration of joint ``joints[k]``; action ``2k`` is ``+accel`` on it,
    ``2k + 1`` is ``-accel``. ``noop_action`` is the action of the all-zero command, or None
    when the task has no neutral action (the all-zero command is then refused).
    """

    joints: tuple[str, ...]
    noop_action: int | None = None

    @property
    def n_actions(self) -> int:
        return 2 * len(self.joints) + (0 if self.noop_action is None else 1)

    def describe(self) -> str:
        """The joints of the entries, for messages: ``'joint_2_l .. joint_5_b'``."""
        return f'{self.joints[0]} .. {self.joints[-1]}'


# The text's commands: 4 accelerations, no neutral action.
TEXT_COMMANDS = CommandLayout(USED_JOINTS)


def command_layout(task: str, *, noop: bool = True) -> CommandLayout:
    """The command layout of a task (:data:`TASKS`); ``noop`` matters for ``'code'`` only."""
    if task == 'text':
        return TEXT_COMMANDS
    if task == 'code':
        return CommandLayout(task_code.JOINTS, CODE_NOOP_ACTION if noop else None)
    msg = f'task = {task!r} is invalid: expected one of {TASKS}'
    raise ConfigError(msg)


def command_to_action(values: Sequence[float], accel_rad_s2: float,
                      tol: float = COMMAND_TOLERANCE, *,
                      layout: CommandLayout = TEXT_COMMANDS) -> int:
    """The action index of a command's joint accelerations, one per joint of ``layout``
    (default: the text's 4, ``joint_2_l .. joint_5_b``).

    Action ``2k`` is ``+accel_rad_s2`` on entry ``k``, ``2k + 1`` is ``-accel_rad_s2``; the
    other entries must be 0. Every entry may be off by ``tol``. The all-zero command is
    ``layout.noop_action`` if the task has one.

    Raises:
        CommandRejected: ``'wrong_length'`` (not one entry per joint), ``'non_finite'`` (NaN
            or inf), ``'neutral'`` (all 0 and the task has no neutral action, as the thesis's
            text) or ``'not_an_action'``.
    """
    n = len(values)  # first, and O(1): a huge message is refused without reading it
    n_joints = len(layout.joints)
    if n != n_joints:
        msg = f'command has {n} entries, expected {n_joints} ({layout.describe()})'
        raise CommandRejected('wrong_length', msg)
    vals = [float(v) for v in values]
    if not all(math.isfinite(v) for v in vals):
        msg = f'command {vals} holds NaN or inf'
        raise CommandRejected('non_finite', msg)
    moving = [k for k, v in enumerate(vals) if abs(v) > tol]
    if not moving:
        if layout.noop_action is not None:
            return layout.noop_action
        msg = (f'command {vals} is all zero: there is no neutral action (exactly one entry '
               f'must be +-{accel_rad_s2:g})')
        raise CommandRejected('neutral', msg)
    if len(moving) != 1 or abs(abs(vals[moving[0]]) - accel_rad_s2) > tol:
        msg = (f'command {vals} is not an action: expected exactly one entry +-{accel_rad_s2:g} '
               'and the others 0')
        raise CommandRejected('not_an_action', msg)
    k = moving[0]
    return 2 * k + (0 if vals[k] > 0.0 else 1)


def action_to_command(action: int, accel_rad_s2: float, *,
                      layout: CommandLayout = TEXT_COMMANDS) -> list[float]:
    """The joint accelerations of an action index, one per joint of ``layout`` (the inverse
    of command_to_action; the no-op is all zero)."""
    n = layout.n_actions
    if not _is_int(action) or not 0 <= action < n:
        msg = f'action must be an int in 0..{n - 1}, got {action!r}'
        raise ConfigError(msg)
    command = [0.0] * len(layout.joints)
    if action != layout.noop_action:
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
        self.params: ArmParams | CodeArmParams = config.task_params
        self._code = config.code_params
        # The text task's parameters: the same object as self.params while _code is None.
        self._arm = config.arm_params
        if rng is None:
            rng = np.random.default_rng(None if config.seed == SEED_ENTROPY else config.seed)
        self._rng = rng
        # A batch of one, as ArmBalanceEnv and CodeArmVectorEnv keep it.
        self._state = np.zeros((1, N_STATE if self._code is None else task_code.N_SIM_STATE))
        self.sim_time_ns = 0
        # The episodes before first_episode were run by an earlier process of the run: their
        # starts are drawn (and discarded) so that the next draw is episode first_episode's.
        self._skip_starts(config.first_episode - 1)
        self._began = False
        self.episode = config.first_episode - 1  # the first episode's number - 1 until begin()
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
        return self._began

    def _skip_starts(self, count: int) -> None:
        """Draw the start states of ``count`` episodes and discard them.

        Each start is one fixed-size draw (``sample_start``), so drawing them in batches
        leaves the generator where ``count`` single draws would.
        """
        while count > 0:
            n = min(count, _SKIP_CHUNK)
            self._sample_starts(n)
            count -= n

    def _sample_starts(self, count: int) -> np.ndarray:
        if self._code is not None:
            return task_code.sample_start(self._rng, count, self._code)
        return sample_start(self._rng, count, self._arm, self.config.ball_start)

    @property
    def n_actions(self) -> int:
        """Actions of the selected task: 8 (text), 11 or 10 (code)."""
        return N_ACTIONS if self._code is None else self._code.n_actions

    @property
    def state(self) -> np.ndarray:
        """The current simulation state (a copy): the text's 12 numbers, or the code task's
        14 (``task_code.SIM_STATE_NAMES``; the learner observes 9 of them)."""
        state: np.ndarray = self._state[0].copy()
        return state

    def begin(self) -> list[Output]:
        """Start the first episode (``first_episode``, default 1) at sim time 0: its start
        event and start state."""
        if self.started:
            msg = 'SimCore.begin called twice; it starts the first episode only'
            raise IdrrlError(msg)
        self._began = True
        return self._start_episode()

    def step(self, action: int | None) -> list[Output]:
        """Advance one step with ``action`` (0..7; code: 0..10, or 0..9 without the no-op),
        or with zero acceleration for ``None``.

        Returns the new state, followed, if the step ended the episode, by the end event and
        (unless ``max_episodes`` is reached) the next episode's start event and start state.
        """
        self._check_running('step')
        n = self.n_actions
        if action is not None and (not _is_int(action) or not 0 <= action < n):
            msg = f'action must be an int in 0..{n - 1} or None, got {action!r}'
            raise ConfigError(msg)
        if self._code is not None:
            # None (realtime mode before the first command) holds the arm: zero acceleration.
            act = CODE_NOOP_ACTION if action is None else action
            self._state, rewards, ended = task_code.step_sim(
                self._state, np.array([act], dtype=np.int64), self._code)
            terminated = bool(ended[0])
            reward = float(rewards[0])
        else:
            if action is None:
                # Realtime mode before the first command: hold the arm (not one of the 8
                # actions).
                result = step_with_accelerations(self._state, np.zeros((1, N_USED_JOINTS)),
                                                 self._arm)
            else:
                result = step_dynamics(self._state, np.array([action], dtype=np.int64),
                                       self._arm)
            self._state = result.state
            terminated = bool(result.terminated[0])
            reward = FALL_REWARD if terminated else STEP_REWARD
        self.steps += 1
        self.sim_time_ns += self.step_ns
        # As in ArmBalanceEnv: a fall on the last allowed step is a termination, not a
        # truncation, so that a learner never bootstraps from a fallen state.
        truncated = not terminated and self.steps >= self.config.max_episode_steps
        self.episode_return += reward
        status = (STATUS_TERMINATED if terminated
                  else STATUS_TRUNCATED if truncated else STATUS_RUNNING)
        out: list[Output] = [self._snapshot(status, reward)]
        if terminated or truncated:
            out += self._end_episode(END_REASON_FELL if terminated else END_REASON_TIME_LIMIT)
        return out

    def warm_up(self) -> None:
        """Run the task's physics step once on a state of its own, changing nothing: numba
        loads the compiled step at its first call (seconds, which the first command of a run
        would otherwise wait for); the node calls this before it publishes."""
        state = np.zeros_like(self._state)
        if self._code is not None:
            task_code.step_sim(state, np.array([CODE_NOOP_ACTION], dtype=np.int64), self._code)
        else:
            step_dynamics(state, np.zeros(1, dtype=np.int64), self._arm)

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
        self._state = self._sample_starts(1)
        start = EpisodeEvent('start', self.episode, self.sim_time_ns, 0, 0.0, 'running')
        return [start, self._snapshot(STATUS_START, 0.0)]

    def _snapshot(self, status: int, reward: float) -> Snapshot:
        s = self._state[0]
        if self._code is not None:
            positions = tuple(task_code.full_joint_positions(s).tolist())
            velocities = tuple(task_code.full_joint_velocities(s).tolist())
            ball_p, ball_v = s[task_code.BALL_P].tolist(), s[task_code.BALL_V].tolist()
        else:
            # The text task's 12 numbers read once (tolist: Python floats) and placed in the
            # 6-joint order: full_joint_positions / full_joint_velocities build two arrays and
            # two index arrays a state for the same values (tested equal).
            v = s.tolist()
            positions = (0.0, *v[JOINT_POS], 0.0)
            velocities = (0.0, *v[JOINT_VEL], 0.0)
            ball_p, ball_v = v[BALL_POS], v[BALL_VEL]
        snap = Snapshot(
            stamp_ns=self.sim_time_ns,
            episode=self.episode,
            steps=self.steps,
            status=status,
            reward=float(reward),
            joint_positions_rad=positions,
            joint_velocities_rad_s=velocities,
            ball_position_m=(ball_p[0], ball_p[1]),
            ball_velocity_m_s=(ball_v[0], ball_v[1]),
        )
        self.latest = snap
        return snap
