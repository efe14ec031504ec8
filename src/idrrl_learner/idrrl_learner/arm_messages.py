"""The learner's reading of the arm's messages, pure (attribute access only, no rclpy): the
state parts of /joint_states and /ball/odom for a task's state layout, checked against their
plausible ranges (README, "Plausible ranges"), /reward's reward, status and episode, and the
assembly of one step from the three state topics (by stamp, any arrival order).

:mod:`idrrl_learner.node` subscribes and acts on what this returns; a message that fails a check
is :class:`Rejected` with a short reason, counted and logged by the node.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from arm_sim import task_code
from arm_sim.physics import FALL_REWARD, STEP_REWARD, ArmParams
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.arm_description import JOINT_NAMES
from idrrl_learner.arm_tasks import JointStateError, StateLayout, arm_task
from idrrl_learner.validation import first_outside

# The code task's joints have no limits: from rest at 0 with 0.5 rad/s^2 a joint gets at most
# a T^2 / 2 = 2,500 rad away in the code's 100 s episode (see state_ranges).
CODE_JOINT_RAD = 0.5 * 0.5 * (task_code.DEFAULT_MAX_EPISODE_STEPS * 0.01) ** 2
MAX_CODE_JOINT_RAD = 1e6


# --- message parsing (pure: attribute access only) -------------------------------------------

# The live learning curve (module docstring, "Live learning curve").
EPISODE_TOPIC = '/learner/episode'
EPISODE_FIELDS = ('episode', 'return', 'steps', 'dim', 'epsilon', 'shaped_return',
                  'feedback_samples')


class Rejected(Exception):
    """A message failed validation; ``reason`` is the counter it is dropped under."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f'{reason}: {detail}')
        self.reason = reason
        self.detail = detail


class RewardPart(NamedTuple):
    reward: float
    status: int
    episode: int


_STATUSES = (interfaces.STATUS_RUNNING, interfaces.STATUS_TERMINATED,
             interfaces.STATUS_TRUNCATED, interfaces.STATUS_START)


def stamp_ns(header: Any) -> int:
    """``header.stamp`` as int nanoseconds; a nanosec field outside [0, 1e9) is rejected."""
    sec, nsec = int(header.stamp.sec), int(header.stamp.nanosec)
    if not 0 <= nsec < 1_000_000_000:
        raise Rejected('bad_stamp', f'stamp nanosec {nsec} is outside [0, 1e9)')
    return sec * 1_000_000_000 + nsec


def _finite(values: Sequence[float], reason: str, what: str) -> np.ndarray:
    # A Python loop over the few values: a third of np.isfinite's cost on arrays this small.
    if not all(map(math.isfinite, values)):
        raise Rejected(reason, f'{what} holds a non-finite value: {list(values)}')
    return np.array(values, dtype=np.float64)


# --- plausible ranges of the state fields (README, "Plausible ranges") ----------------------
# A value outside is not a state of the arm (a corrupt or hostile message): it is dropped and
# counted as 'out_of_range', as a NaN is as 'non_finite'. The ranges come from the physics:
# the simulator clips joints at their limits and speeds at their velocity limits (a real arm's
# encoders may read a little beyond: JOINT_MARGIN of the range); a ball still on the plate is
# within the plate's half-sizes and moves at most sqrt(2 g side) along each axis
# (ArmParams.ball_speed_bound_m_s), and the last state of a fall is off the plate by one step's
# travel (< 4 cm): BALL_POSITION_FACTOR and BALL_SPEED_FACTOR leave room for both. The code
# task's joints have no limits: from rest at 0 with accel_rad_s2 = 0.5 a joint gets at most
# a T^2 / 2 = 2,500 rad away in the code's 100 s episode (parameter bounds.code_joint_rad).
JOINT_MARGIN = 0.05
BALL_POSITION_FACTOR = 2.0
BALL_SPEED_FACTOR = 2.0
# Rewards: +1 per step on the plate, -1000 for the fall, 0 at a start (both tasks).
REWARD_RANGE = (min(FALL_REWARD, 0.0), max(STEP_REWARD, 0.0))
# Episode numbers are float64 on /reward: integers are exact up to 2^53.
MAX_EPISODE_NUMBER = 2**53


class StateRanges(NamedTuple):
    """The plausible range of each state field of a layout: joint fields, then ball fields."""

    joint_names: tuple[str, ...]
    joint_low: tuple[float, ...]
    joint_high: tuple[float, ...]
    ball_names: tuple[str, ...]
    ball_low: tuple[float, ...]
    ball_high: tuple[float, ...]

    @property
    def low(self) -> np.ndarray:
        return np.array(self.joint_low + self.ball_low)

    @property
    def high(self) -> np.ndarray:
        return np.array(self.joint_high + self.ball_high)

    @property
    def names(self) -> tuple[str, ...]:
        return self.joint_names + self.ball_names


def state_ranges(task: str, layout: StateLayout, *,
                 code_joint_rad: float = CODE_JOINT_RAD) -> StateRanges:
    """The plausible range of each field of ``layout`` for arm task ``task`` ('text' or
    'code'); see the comment above and the README's table."""
    if task == 'text':
        arm = ArmParams()
        plate = (arm.plate_size_x_m, arm.plate_size_y_m)
        speed = arm.ball_speed_bound_m_s
    else:
        code = task_code.CodeArmParams()
        plate = (code.plate_size_m, code.plate_size_m)
        speed = (code.ball_speed_bound_m_s, code.ball_speed_bound_m_s)
    half = (0.5 * plate[0], 0.5 * plate[1])
    ball = {'ball_x_m': BALL_POSITION_FACTOR * half[0], 'ball_y_m': BALL_POSITION_FACTOR * half[1],
            'ball_vx_m_s': BALL_SPEED_FACTOR * speed[0],
            'ball_vy_m_s': BALL_SPEED_FACTOR * speed[1]}
    low: list[float] = []
    high: list[float] = []
    for name in layout.fields[:layout.n_joint_fields]:
        velocity = name.endswith('_vel_rad_s')
        joint = name[:-len('_vel_rad_s')] if velocity else name[:-len('_rad')]
        if task != 'text':
            lo, hi = -code_joint_rad, code_joint_rad
        elif velocity:
            v = ArmParams().velocity_limit_rad_s[JOINT_NAMES.index(joint)] * (1.0 + JOINT_MARGIN)
            lo, hi = -v, v
        else:
            i = JOINT_NAMES.index(joint)
            lo, hi = ArmParams().position_lower_rad[i], ArmParams().position_upper_rad[i]
            pad = JOINT_MARGIN * (hi - lo)
            lo, hi = lo - pad, hi + pad
        low.append(lo)
        high.append(hi)
    ball_names = layout.fields[layout.n_joint_fields:]
    return StateRanges(tuple(layout.fields[:layout.n_joint_fields]), tuple(low), tuple(high),
                       tuple(ball_names), tuple(-ball[n] for n in ball_names),
                       tuple(ball[n] for n in ball_names))


def _in_range(values: Sequence[float], names: Sequence[str], low: Sequence[float],
              high: Sequence[float], what: str) -> np.ndarray:
    bad = first_outside(values, low, high)
    if bad is not None:
        raise _outside(values, bad, names, low, high, what)
    return np.array(values, dtype=np.float64)


def _outside(values: Sequence[float], bad: int, names: Sequence[str], low: Sequence[float],
             high: Sequence[float], what: str) -> Rejected:
    """The rejection of ``values[bad]``, outside ``[low[bad], high[bad]]``."""
    value = values[bad]
    if not math.isfinite(value):
        return Rejected('non_finite', f'{what} holds a non-finite value: {list(values)}')
    return Rejected('out_of_range', f'{what}: {names[bad]} = {value!r} is outside its '
                    f'plausible range [{low[bad]:g}, {high[bad]:g}]')


TEXT_LAYOUT = arm_task('text').layout
TEXT_RANGES = state_ranges('text', TEXT_LAYOUT)


def parse_joint_state(msg: Any, layout: StateLayout = TEXT_LAYOUT,
                      ranges: StateRanges | None = None) -> np.ndarray:
    """The joint fields of ``layout`` (joints found by name; default the text's: angles then
    velocities of joint_2_l .. joint_5_b, shape (8,)), each within ``ranges``
    (:func:`state_ranges`; the node passes its task's; None checks finiteness only)."""
    try:
        values = layout.read_joint_state(msg.name, list(msg.position), list(msg.velocity))
    except JointStateError as err:
        raise Rejected(err.reason, err.detail) from None
    what = f'joint state of {list(layout.joints)}'
    if ranges is None:
        return _finite(values, 'non_finite', what)
    return _in_range(values, ranges.joint_names, ranges.joint_low, ranges.joint_high, what)


def parse_ball(msg: Any, layout: StateLayout = TEXT_LAYOUT,
               ranges: StateRanges | None = None) -> np.ndarray:
    """The ball fields of ``layout`` (default all four: x, y in m, plate frame, and vx, vy in
    m/s, shape (4,)), each within ``ranges`` (as for :func:`parse_joint_state`)."""
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    values = layout.ball_values(p.x, p.y, v.x, v.y)
    if ranges is None:
        return _finite(values, 'non_finite', 'ball odometry')
    return _in_range(values, ranges.ball_names, ranges.ball_low, ranges.ball_high,
                     'ball odometry')


def parse_reward(msg: Any) -> RewardPart:
    """``/reward``: x reward, y status, z episode number."""
    return reward_part(msg.vector.x, msg.vector.y, msg.vector.z)


def reward_part(r: float, status: float, episode: float) -> RewardPart:
    """The reward, status and episode number of a state (``/reward``'s vector, or the same
    fields of ``/arm/step``), checked."""
    if not math.isfinite(r):
        raise Rejected('non_finite', f'reward {r}')
    if not REWARD_RANGE[0] <= r <= REWARD_RANGE[1]:
        raise Rejected('out_of_range', f'reward = {r!r} is outside its plausible range '
                       f'[{REWARD_RANGE[0]:g}, {REWARD_RANGE[1]:g}]')
    if not math.isfinite(status) or status not in _STATUSES:
        raise Rejected('unknown_status', f'status {status}: expected one of {_STATUSES}')
    if (not math.isfinite(episode) or episode != int(episode) or episode < 0
            or episode > MAX_EPISODE_NUMBER):
        raise Rejected('bad_episode', f'episode number {episode}: expected an integer in '
                       f'[0, 2^53]')
    return RewardPart(float(r), int(status), int(episode))


# --- /arm/step: the state in one message ---------------------------------------------------

_STEP_N = len(interfaces.STEP_FIELDS)
_STEP_SEC, _STEP_NSEC, _STEP_EPISODE, _STEP_STATUS, _STEP_REWARD = range(len(
    interfaces.STEP_HEAD))


def step_index(layout: StateLayout) -> tuple[int, ...]:
    """Where each field of ``layout`` is in ``/arm/step``'s data (the names are the same)."""
    return tuple(interfaces.STEP_FIELDS.index(f) for f in layout.fields)


def parse_step(data: Sequence[float], layout: StateLayout, index: Sequence[int],
               ranges: StateRanges | None = None) -> tuple[int, np.ndarray, RewardPart]:
    """``(stamp ns, state of layout, reward part)`` of one ``/arm/step`` data array
    (:data:`idrrl_interfaces.arm.STEP_FIELDS`; ``index`` from :func:`step_index`), checked as
    the three state topics are: the stamp, then the reward part, then every state field within
    ``ranges`` (None: finite only)."""
    if len(data) != _STEP_N:
        raise Rejected('malformed', f'/arm/step holds {len(data)} values, expected {_STEP_N} '
                       f'({interfaces.STEP_LABEL})')
    sec, nsec = data[_STEP_SEC], data[_STEP_NSEC]
    if not (math.isfinite(sec) and math.isfinite(nsec) and sec == int(sec)
            and nsec == int(nsec) and -2**31 <= sec < 2**31):
        raise Rejected('bad_stamp', f'stamp ({sec}, {nsec}) is not an int32 sec and uint32 '
                       'nanosec')
    if not 0 <= nsec < 1_000_000_000:
        raise Rejected('bad_stamp', f'stamp nanosec {int(nsec)} is outside [0, 1e9)')
    part = reward_part(data[_STEP_REWARD], data[_STEP_STATUS], data[_STEP_EPISODE])
    values = [data[i] for i in index]
    if ranges is None:
        return (int(sec) * 1_000_000_000 + int(nsec),
                _finite(values, 'non_finite', '/arm/step state'), part)
    bad = first_outside(values, ranges.joint_low + ranges.ball_low,
                        ranges.joint_high + ranges.ball_high)
    if bad is not None:  # said as the three topics' parsers say it
        nj = layout.n_joint_fields
        if bad < nj:
            raise _outside(values[:nj], bad, ranges.joint_names, ranges.joint_low,
                           ranges.joint_high, f'joint state of {list(layout.joints)}')
        raise _outside(values[nj:], bad - nj, ranges.ball_names, ranges.ball_low,
                       ranges.ball_high, 'ball odometry')
    state = np.array(values, dtype=np.float64)
    return int(sec) * 1_000_000_000 + int(nsec), state, part


class StepDecoder:
    """The data of serialized ``/arm/step`` messages (CDR bytes, as a raw subscription takes
    them): a message laid out as the simulator's (the same bytes up to the data: one
    dimension labelled :data:`~idrrl_interfaces.arm.STEP_LABEL`) is unpacked at its known
    offset; any other is deserialized (rosbags) and its layout checked. Raw bytes skip rclpy's
    conversion to a message object, a list of dimension objects and a label string per step.
    """

    def __init__(self) -> None:
        import struct

        from idrrl_interfaces.cdr import default_typestore, float64_multiarray_cdr

        raw = float64_multiarray_cdr([0.0] * _STEP_N, interfaces.STEP_LABEL)
        self._typestore = default_typestore()
        self._prefix = raw[:-8 * _STEP_N]
        self._size = len(raw)
        self._unpack = struct.Struct(f'<{_STEP_N}d').unpack_from

    def decode(self, raw: bytes) -> Sequence[float]:
        """The message's data. Raises :class:`Rejected` ('malformed': not a
        Float64MultiArray; 'step_layout': another layout than /arm/step's)."""
        if len(raw) == self._size and raw.startswith(self._prefix):
            return self._unpack(raw, len(self._prefix))
        try:
            msg = self._typestore.deserialize_cdr(bytes(raw), 'std_msgs/msg/Float64MultiArray')
        except Exception as err:  # rosbags raises several kinds on truncated or bad bytes
            raise Rejected('malformed', f'/arm/step is not a Float64MultiArray: {err}') from None
        dims = msg.layout.dim
        if len(dims) != 1 or dims[0].label != interfaces.STEP_LABEL:
            labels = [d.label for d in dims]
            raise Rejected('step_layout', f'/arm/step layout labels {labels}: expected one '
                           f'dimension labelled {interfaces.STEP_LABEL!r}')
        return [float(v) for v in msg.data]


class StepAssembler:
    """Collects the parts of one step by stamp; see the module docstring.

    Args:
        parts: Names of the parts a step needs.
        is_restart: ``is_restart(parts) -> bool`` for a complete set older than the last used
            stamp: True accepts it as the start of a new timeline.
        on_drop: ``on_drop(reason, count, detail)`` for every dropped message.
        max_pending: Stamps kept waiting at most; the one waiting longest is dropped beyond.
    """

    def __init__(self, parts: Sequence[str], is_restart: Callable[[dict[str, Any]], bool],
                 on_drop: Callable[[str, int, str], None], max_pending: int = 8) -> None:
        self.parts = tuple(parts)
        self._is_restart = is_restart
        self._on_drop = on_drop
        self.max_pending = max_pending
        self.pending: dict[int, dict[str, Any]] = {}
        self.last_used: int | None = None

    def _evict(self, stamp: int) -> None:
        entry = self.pending.pop(stamp)
        old = self.last_used is not None and stamp < self.last_used
        self._on_drop('stale' if old else 'incomplete', len(entry),
                      f'stamp {stamp} ns had only {sorted(entry)}')

    def add(self, part: str, stamp: int, payload: Any) -> tuple[int, dict[str, Any]] | None:
        """Offer one part; returns ``(stamp, parts)`` when it completes a usable step."""
        if stamp == self.last_used:
            self._on_drop('duplicate_stamp', 1, f'{part} of the already used stamp {stamp} ns')
            return None
        entry = self.pending.setdefault(stamp, {})
        if part in entry:
            self._on_drop('duplicate_part', 1, f'a second {part} for stamp {stamp} ns')
            return None
        entry[part] = payload
        if len(entry) < len(self.parts):
            while len(self.pending) > self.max_pending:
                # The stamp that has waited longest (insertion order): after a restart of the
                # simulator's clock that is the old timeline's, whatever the stamp values.
                self._evict(next(iter(self.pending)))
            return None
        del self.pending[stamp]
        older = self.last_used is not None and stamp < self.last_used
        if older and not self._is_restart(entry):
            self._on_drop('stale', len(entry),
                          f'stamp {stamp} ns is older than the last used {self.last_used} ns')
            return None
        for other in [s for s in self.pending if older or s < stamp]:
            self._evict(other)
        self.last_used = stamp
        return stamp, entry
