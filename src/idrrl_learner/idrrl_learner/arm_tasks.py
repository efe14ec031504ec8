"""The arm's two tasks as a learner sees them on the graph: state fields, spec and commands.

The simulator (``arm_sim`` node, parameter ``task``; :mod:`arm_sim.sim_core`) publishes the
same messages for both tasks: ``/joint_states`` with all 6 joints by name and ``/ball/odom``.
What a learner makes of them is a *declared list of state fields*, :class:`StateLayout`, named
as in the task's :class:`~idrrl_common.domain.DomainSpec` ``state_names``:

* ``<joint>_rad``: the position of joint ``<joint>`` (found by NAME in the JointState),
* ``<joint>_vel_rad_s``: its velocity,
* ``ball_x_m``, ``ball_y_m``, ``ball_vx_m_s``, ``ball_vy_m_s``: the ball's odometry (plate
  frame: ``pose.pose.position`` x, y and ``twist.twist.linear`` x, y).

The joint fields come first, then the ball's (in any order within each part).

=======  ===============================================================  =======  =========
task     state (``spec.state_names``)                                     actions  command
=======  ===============================================================  =======  =========
text     angles and velocities of joint_2_l .. joint_5_b; ball x y vx vy  8        4 entries
code     angles of joint_2_l .. joint_6_t; ball x y vx vy                 11 (10)  5 entries
=======  ===============================================================  =======  =========

:func:`arm_task` builds an :class:`ArmTask` by name; its :meth:`~ArmTask.command` is the
acceleration command of an action, which the simulator's
:func:`arm_sim.sim_core.command_to_action` maps back to the same action (the code task's no-op
is the all-zero command). Pure: no rclpy, no rosbags.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from arm_sim import task_code
from arm_sim.env import arm_spec
from arm_sim.physics import ArmParams, action_accelerations
from arm_sim.sim_core import (
    CommandLayout,
    CommandRejected,
    command_layout,
    command_to_action,
)
from idrrl_common.domain import DomainSpec
from idrrl_interfaces.arm_description import JOINT_NAMES, TASKS
from idrrl_learner.errors import ConfigError

__all__ = ['BALL_FIELDS', 'TASKS', 'ArmTask', 'JointStateError', 'StateLayout', 'arm_task']

# Ball fields -> index into (x, y, vx, vy) of the odometry.
BALL_FIELDS = {'ball_x_m': 0, 'ball_y_m': 1, 'ball_vx_m_s': 2, 'ball_vy_m_s': 3}
_POSITION_SUFFIX = '_rad'
_VELOCITY_SUFFIX = '_vel_rad_s'


class JointStateError(ValueError):
    """A JointState that does not give a layout's joint fields; ``reason`` is a short tag."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


class StateLayout:
    """A declared list of state fields and where each comes from (see the module docstring).

    Attributes:
        fields: The field names, in state order.
        joints: The joints the fields read, each once, in order of first use: a JointState
            must name all of them.
        ball_indices: Index into the odometry's ``(x, y, vx, vy)`` of each ball field.
        n_joint_fields: How many of the fields are joint fields (they come first).

    Raises:
        ConfigError: a field name is unknown, repeats, or a joint field follows a ball field.
    """

    def __init__(self, fields: Sequence[str]) -> None:
        names = tuple(str(f) for f in fields)
        if not names:
            msg = 'state fields = () is invalid: expected at least one field'
            raise ConfigError(msg)
        repeated = sorted({f for f in names if names.count(f) > 1})
        if repeated:
            msg = f'state fields {list(names)} are invalid: {repeated} repeat'
            raise ConfigError(msg)
        joints: list[str] = []
        picks: list[tuple[int, int]] = []  # (0 position | 1 velocity, index into joints)
        ball: list[int] = []
        for name in names:
            if name in BALL_FIELDS:
                ball.append(BALL_FIELDS[name])
                continue
            if ball:
                msg = (f'state field {name!r} is invalid where it is: the joint fields must '
                       f'come before the ball fields, got {list(names)}')
                raise ConfigError(msg)
            if name.endswith(_VELOCITY_SUFFIX):
                kind, joint = 1, name[:-len(_VELOCITY_SUFFIX)]
            elif name.endswith(_POSITION_SUFFIX):
                kind, joint = 0, name[:-len(_POSITION_SUFFIX)]
            else:
                kind, joint = -1, ''
            if kind < 0 or joint not in JOINT_NAMES:
                msg = (f'state field {name!r} is invalid: expected <joint>{_POSITION_SUFFIX} or '
                       f'<joint>{_VELOCITY_SUFFIX} for a joint of {list(JOINT_NAMES)}, or one '
                       f'of {list(BALL_FIELDS)}')
                raise ConfigError(msg)
            if joint not in joints:
                joints.append(joint)
            picks.append((kind, joints.index(joint)))
        self.fields = names
        self.joints = tuple(joints)
        self.ball_indices = tuple(ball)
        self.n_joint_fields = len(picks)
        self._picks = tuple(picks)

    def __len__(self) -> int:
        return len(self.fields)

    def __repr__(self) -> str:
        return f'StateLayout({list(self.fields)})'

    def read_joint_state(self, names: Sequence[str], positions: Sequence[float] | np.ndarray,
                         velocities: Sequence[float] | np.ndarray) -> list[float]:
        """The joint fields of one JointState message (its ``name``, ``position`` and
        ``velocity``), the joints found by name: the one reading of ``/joint_states`` for the
        learner node, the offline check and feedback from bags.

        Raises:
            JointStateError: ``'joint_lengths'`` (the three lists differ in length),
                ``'duplicate_joint'`` (a name repeats) or ``'missing_joint'`` (a joint of
                :attr:`joints` is not named).
        """
        names = list(names)
        if len(positions) != len(names) or len(velocities) != len(names):
            raise JointStateError('joint_lengths', f'{len(names)} names, {len(positions)} '
                                  f'positions, {len(velocities)} velocities: expected equal '
                                  'lengths')
        if len(set(names)) != len(names):
            raise JointStateError('duplicate_joint', f'joint names repeat: {names}')
        index = {n: i for i, n in enumerate(names)}
        missing = [j for j in self.joints if j not in index]
        if missing:
            raise JointStateError('missing_joint', f'joints {missing} missing from {names}')
        return self.joint_values(index, positions, velocities)

    def joint_values(self, index: Mapping[str, int], positions: Sequence[float] | np.ndarray,
                     velocities: Sequence[float] | np.ndarray) -> list[float]:
        """The joint fields of one JointState, given ``index`` (joint name -> row).

        Raises:
            KeyError: a joint of :attr:`joints` is not in ``index`` (the caller checks
                :attr:`joints` first to say which).
        """
        rows = [index[j] for j in self.joints]
        columns = (positions, velocities)
        return [columns[kind][rows[j]] for kind, j in self._picks]

    def ball_values(self, x: float, y: float, vx: float, vy: float) -> list[float]:
        """The ball fields of one odometry."""
        values = (x, y, vx, vy)
        return [values[i] for i in self.ball_indices]


@dataclass(frozen=True)
class ArmTask:
    """One task of the arm for a learner on the graph.

    Attributes:
        name: ``'text'`` or ``'code'`` (:data:`TASKS`), as the simulator's ``task``.
        spec: The task's domain (state box, names, actions).
        layout: The state fields (``spec.state_names``).
        commands: What a command message holds (:class:`arm_sim.sim_core.CommandLayout`).
        accel_rad_s2: The acceleration of one action (the simulator's ``accel_rad_s2``).
    """

    name: str
    spec: DomainSpec
    commands: CommandLayout
    accel_rad_s2: float = 0.5
    layout: StateLayout = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'layout', StateLayout(self.spec.state_names))
        if self.commands.n_actions != self.spec.n_actions:
            msg = (f'task {self.name!r}: the command layout has {self.commands.n_actions} '
                   f'actions, the spec {self.spec.n_actions}')
            raise ConfigError(msg)

    @property
    def n_states(self) -> int:
        return self.spec.n_states

    def command(self, action: int) -> list[float]:
        """The accelerations (rad/s^2) of an action's command, one per command joint."""
        if self.name == 'text':
            return [float(a) for a in action_accelerations(action, ArmParams(
                accel_rad_s2=self.accel_rad_s2))]
        params = task_code.CodeArmParams(accel_rad_s2=self.accel_rad_s2,
                                         noop=self.commands.noop_action is not None)
        return [float(a) for a in task_code.action_accelerations(np.asarray(action), params)]

    def action_of_command(self, values: Sequence[float]) -> int | None:
        """The action of a recorded command, or None if it is none of the task's.

        The simulator's rule (:func:`arm_sim.sim_core.command_to_action`, with the task's
        acceleration and command layout), so that every reader of a bag (the offline check,
        feedback from bags) takes a command for the action the simulator executed: exactly one
        entry ``+-accel`` (``+``: action ``2k``, ``-``: ``2k + 1``), the others 0; the all-zero
        command is the no-op where the task has one. Anything else (a wrong length, NaN, two
        entries, another magnitude), which the simulator drops, is None.
        """
        try:
            return command_to_action(values, self.accel_rad_s2, layout=self.commands)
        except CommandRejected:
            return None


def arm_task(name: str = 'text', *, noop: bool = True, accel_rad_s2: float = 0.5,
             max_episode_steps: int | None = None) -> ArmTask:
    """The arm task ``name`` (:data:`TASKS`); ``noop`` matters for ``'code'`` only.

    ``max_episode_steps`` is the spec's (default: the task's own, 6000 or 10,000); the
    simulator ends the episodes on the graph whatever it says.

    Raises:
        ConfigError: ``name`` is not a task or ``noop`` not a bool (the message names the
            parameter).
    """
    if name not in TASKS:
        msg = f'task = {name!r} is invalid: expected one of {TASKS}'
        raise ConfigError(msg)
    if not isinstance(noop, bool):
        msg = f'noop = {noop!r} is invalid: expected true or false'
        raise ConfigError(msg)
    if name == 'text':
        spec = arm_spec() if max_episode_steps is None else arm_spec(max_episode_steps)
    else:
        params = task_code.CodeArmParams(accel_rad_s2=accel_rad_s2, noop=noop)
        spec = (task_code.code_arm_spec(params=params) if max_episode_steps is None
                else task_code.code_arm_spec(max_episode_steps, params))
    return ArmTask(name, spec, command_layout(name, noop=noop), accel_rad_s2)
