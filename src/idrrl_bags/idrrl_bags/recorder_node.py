"""The ``recorder`` node: record topics into one rosbag2 (MCAP) bag per episode.

It subscribes with ``raw=True`` (serialized CDR, written as received: no decode/encode round
trip) to every topic of the contract (:data:`idrrl_interfaces.arm.TOPICS`) with the contract's
reliability and durability and a KEEP_ALL history, or to the topics of the ``topics``
parameter. A topic outside the contract is subscribed once it appears in the graph, with a
QoS adapted to its publishers (reliable / transient-local only if all of them are), as
``ros2 bag record`` does, KEEP_ALL too; its type must be one the rosbags ROS2_JAZZY typestore
knows (the bag needs its message definition).

Zero loss: a KEEP_LAST reader history overwrites what this node has not taken yet, and a
KEEP_LAST writer overwrites what this node has not acknowledged: both lost messages when the
recorder fell behind under CPU load. With KEEP_ALL on both ends (the contract's state and
command publishers are KEEP_ALL) a recorder that falls behind slows its reliable publishers
down instead (:mod:`idrrl_common.runtime`); /clock stays best effort (it may drop, by contract).
The executor thread never waits for the disk: bags are written with ``background_fsync``
(:class:`idrrl_bags.writer.FlushPolicy`).

Attribution: every callback receives the message's rmw info, and the publisher's source
timestamp goes to the splitter, which orders the messages without a header stamp (commands)
against the episode starts by it (rule 3 of :mod:`idrrl_bags`). That needs the
``single`` executor (the default here): the EventsExecutor of rclpy 7.1.6 fails on callbacks
that take the message info (``SystemError``), so with ``executor:=events`` the callbacks take
the message only and commands are attributed by arrival (+-1 command at an episode boundary).

Messages are split into episodes by :class:`idrrl_bags.splitter.EpisodeSplitter` (the rule is in
that module's docstring) and written by :class:`idrrl_bags.writer.EpisodeBagWriter` into
``<bags_root>/<run_id>/<episode:05d>/``; ``<bags_root>/<run_id>/index.json`` lists the closed
episodes (:class:`idrrl_bags.run_index.RunIndex`). An ended episode's bag is closed (last chunk,
summary, fsync, ``metadata.yaml``) and added to the index by one closing thread, in the order
the episodes ended, so that the message callback goes on meanwhile; :meth:`RecorderNode.
close_recording` waits for it. Each connection carries the publishers' offered
QoS as reported by the graph when the bag was opened (the contract's QoS if no publisher was
known).
Open bags are flushed every ``flush_period_s`` of wall time (see the crash-loss bound in
:mod:`idrrl_bags`).

Bag time (MCAP log time; parameter ``log_time``, default ``stamp``): the time the messages
carry, not the recorder's clock, so that it does not depend on how far the recorder lags (a
recorder that logged its clock at receipt put a whole lockstep episode on 2-3 distinct times
under CPU load, seconds away from the stamps). What is written for each message:

1. a message with a ``std_msgs/Header``: its header stamp; a
   ``visualization_msgs/MarkerArray`` (the simulator's /arm/markers): its first marker's;
2. ``rosgraph_msgs/Clock``: the time it carries;
3. an /episode/events message written into the bag of the episode it names: its ``stamp_ns``
   (start: the start state's stamp; end: the last state's);
4. any other message (commands, unstamped topics, an event of another episode): the header
   stamp of the newest /reward *published* before it (publisher source timestamps), i.e. the
   step a command answers; without source timestamps (``executor:=events``) or before the
   first /reward, the newest stamp received on a contract topic; before any stamp at all, the
   recorder's clock at receipt.

So in a sim-time run every state of a step, its /clock and the command answering it share the
step's sim time, and the same holds in realtime mode (the simulator stamps sim time there too)
and whether or not the recorder has ``use_sim_time``. The receipt time is not written
(``EpisodeBagWriter.write`` writes one time as both log and publish time); the splitter still
measures its waits in the publishers' time. ``log_time:=receipt`` is the former behaviour: the
node's clock at receipt (wall time, or sim time with ``use_sim_time:=true``) for every message.
Every stamped message's stamp is compared with the recorder's clock at receipt when that
clock is the stamps' time base (``use_sim_time:=true``) or the bag time (``log_time:=receipt``);
a difference beyond ``stamp_divergence_s`` (the recorder lags, or a publisher stamps in another
time base) is warned about (at most every 10 s) and counted; each bag's ``custom_data`` has
``log_time``, ``stamp_divergence_checked``, ``stamp_divergence_count``,
``stamp_divergence_max_ns`` and ``stamp_divergence_threshold_ns``, and the episode's closing
log line says them. A message placed into a later bag (late, rule 6 of
:mod:`idrrl_bags`) keeps its stamp, so it lies before that bag's first state.

Parameters (all read once at start; a bad value or an unknown name stops the node with a
one-line message naming the parameter and the form expected, exit status 2):

| name | type | default | meaning |
|---|---|---|---|
| ``bags_root`` | string | ``bags`` | directory holding the runs |
| ``run_id`` | string | UTC start time | run directory name, e.g. ``20250131T235959Z`` (1) |
| ``topics`` | string[] | the contract's topics | topics to record (5) |
| ``grace_s`` | double | 0.5 | how long the splitter waits for late messages, s |
| ``quiet_s`` | double | 5.0 | no message for this long: the splitter's waits end (3) |
| ``flush_period_s`` | double | 0.5 | flush open bags at least this often (wall and bag time) |
| ``flush_max_messages`` | integer | 200 | flush after this many unflushed messages |
| ``fsync`` | bool | true | fsync each flush (in a background thread of each bag) |
| ``executor`` | string | ``single`` | ``single`` (2) or ``events`` (attribution by arrival) |
| ``domain`` | string | empty | written into each bag's metadata (``custom_data``) (4) |
| ``log_time`` | string | ``stamp`` | bag time: ``stamp`` (above) or ``receipt`` |
| ``stamp_divergence_s`` | double | 1.0 | warn about and count stamps this far from the clock |

(1) An existing run is continued: new episodes get new numbers, no bag is overwritten.
(2) :class:`BatchingExecutor`, a SingleThreadedExecutor that takes all a ready subscription
holds per wake-up; with the message info, so attribution is exact (see above).
(3) The splitter's clock is the publishers' time (:meth:`RecorderNode._clock_now`), so its
grace periods hold however far the recorder lags; when the graph stops, nothing moves that
clock, and after ``quiet_s`` the wall clock does (the last episode closes then, or at the stop).
(4) The recorded task, under the key ``domain`` (as the maze's bags have it): ``arm-code`` for
the simulator's ``task:=code`` (the reel then draws that task's plate and tilt), ``arm`` or
empty (nothing written) for the text's task. The recorder itself is the same for every task.
(5) The contract's seven (:data:`idrrl_interfaces.arm.TOPICS`), /arm/markers included. An
episode's end waits for the stamped topics of the contract that have a header (the state
topics; rule 4 of :mod:`idrrl_bags`) and for any other stamped topic once it has been
seen, /arm/markers then too: the simulator sends the markers of every episode's last state, so
that wait ends at once; without markers (``publish_markers:=false``) nothing waits for them.

Shutdown (Ctrl-C, SIGTERM, ``--duration-s``): the node first takes what DDS has already
delivered to its subscriptions (a recorder that fell behind has a backlog there, and its
publishers, which acknowledged it, will not send it again): it spins on until no message came
for ``DRAIN_IDLE_S`` (0.3 s), at most ``DRAIN_MAX_S`` (30 s); a second Ctrl-C stops at once.
Then everything still waiting is written, every open bag is closed (summary +
``metadata.yaml``) and entered in the run index, and the counts of received vs written
messages per topic are logged (they are also the attributes ``received`` and ``written``).
The node handles SIGINT and SIGTERM itself for this (rclpy's handlers would shut the context
down at once, and the backlog with it).

Run it with ``ros2 run idrrl_bags recorder`` (or
``install/idrrl_bags/lib/idrrl_bags/recorder``), e.g.
``recorder --ros-args -p bags_root:=bags -p run_id:=demo``.
"""

from __future__ import annotations

import argparse
import bisect
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.exceptions import InvalidHandle, ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from rclpy.task import Future
from rclpy.validate_full_topic_name import validate_full_topic_name

from idrrl_bags.errors import RecordingError
from idrrl_bags.inspector import Arrival, MessageInspector
from idrrl_bags.layout import END_REASON_RECORDING_STOPPED
from idrrl_bags.run_index import EpisodeRecord, open_run
from idrrl_bags.splitter import (
    Action,
    CloseEpisode,
    EpisodeSplitter,
    EpisodeSummary,
    OpenEpisode,
    WriteMessage,
)
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_common.cli import ArgumentParser, positive_seconds
from idrrl_common.errors import IdrrlError
from idrrl_common.params import check_executor, check_parameter_names
from idrrl_common.readiness import RECEIVING, SUBSCRIBED, notify
from idrrl_common.ros_params import ParamSpec, declare
from idrrl_common.runtime import make_executor, run_node, spin_node
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.cdr import default_typestore
from idrrl_interfaces.qos import QosSpec, qos_profile, qos_profile_dict, qos_to_dict
from idrrl_interfaces.run_ids import is_run_id, new_run_id

NODE_NAME = 'recorder'
POLL_PERIOD_S = 0.1
DISCOVERY_PERIOD_S = 1.0
# QoS of a subscription to a topic outside the contract (adapted to the publishers, like rosbag2).
ADAPTED_DEPTH = 100
# Kept for callers of the former KEEP_LAST design: the subscriptions are KEEP_ALL now (a
# KEEP_LAST reader history of any depth overwrites what a stalled recorder has not taken).
RECORD_DEPTH = 1000
DEFAULT_EXECUTOR = 'single'
# Shutdown: take the delivered backlog until no message came for this long, at most this long.
DRAIN_IDLE_S = 0.3
DRAIN_MAX_S = 30.0
# BatchingExecutor: messages taken from one ready subscription per wake-up, at most.
TAKE_BATCH = 64
# A dense topic silent for this long (wall time) no longer holds the splitter's clock back,
# and after this long without any message the wall clock moves that clock on (_poll): well
# above a reliable repair's stall (Fast DDS writers send heartbeats every 3 s by default; under
# heavy load, repeated drops stalled a topic for several seconds).
ACTIVE_S = 10.0
QUIET_S = 5.0
# Bag time (parameter log_time; the contract is in the module docstring, "Bag time").
LOG_TIME_STAMP = 'stamp'
LOG_TIME_RECEIPT = 'receipt'
# A stamp further than this from the recorder's clock at receipt is warned about and counted.
STAMP_DIVERGENCE_S = 1.0
DIVERGENCE_WARN_PERIOD_S = 10.0
# (source timestamp, stamp) of the /reward messages kept to give a command its step's stamp:
# at least this much publisher time back (a command waits at most grace_s, <= 10 s), pruned
# once the list holds REWARD_HISTORY_PRUNE entries.
REWARD_HISTORY_NS = 30_000_000_000
REWARD_HISTORY_PRUNE = 4096
# Where a written message's log time came from (RecorderNode.log_time_sources).
FROM_HEADER, FROM_CLOCK, FROM_EVENT = 'header_stamp', 'clock_time', 'event_stamp'
FROM_STEP, FROM_NEWEST, FROM_RECEIPT = 'step_stamp', 'newest_stamp', 'receipt'


class BatchingExecutor(SingleThreadedExecutor):
    """A SingleThreadedExecutor that takes every message a ready subscription holds (up to
    TAKE_BATCH) per wake-up, instead of one.

    The stock executor builds a wait set, a task and two guard-condition triggers for every
    single message: ~100 us of CPU per message here, which capped the recorder at a few
    thousand messages per second and made it fall behind a fast lockstep loop. Callbacks (plain
    functions, with or without the message info) are called in order; if one raises, the rest
    of its batch is still delivered and the first error is raised after. This overrides
    ``Executor._take_subscription`` of rclpy 7.1 (Jazzy), an internal method: on an rclpy
    without it, :func:`make_recorder_executor` returns the stock executor.
    """

    def _take_subscription(self, sub: Subscription) -> Any:
        batch: list[Any] = []
        try:
            with sub.handle:
                while len(batch) < TAKE_BATCH:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                    if taken is None:
                        break
                    batch.append(taken)
        except InvalidHandle:  # destroyed meanwhile: nothing to do
            pass
        if not batch:
            return None
        callback = sub.callback
        with_info = sub._callback_type is Subscription.CallbackType.WithMessageInfo

        async def _execute() -> None:
            error: BaseException | None = None
            for msg, info in batch:
                try:
                    if with_info:
                        callback(msg, info)
                    else:
                        callback(msg)
                except Exception as err:
                    error = error or err
            if error is not None:
                raise error

        return _execute


def make_recorder_executor(kind: str, context: Context) -> Any:
    """The recorder's executor: ``'single'`` is the batching one (when this rclpy allows)."""
    if kind == 'single' and callable(getattr(SingleThreadedExecutor, '_take_subscription',
                                             None)):
        return BatchingExecutor(context=context)
    return make_executor(kind, context)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=NODE_NAME,
        description=(
            'Record topics (by default the arm_sim contract topics) into one rosbag2/MCAP bag '
            'per episode under <bags_root>/<run_id>/, with an index.json. Parameters '
            '(bags_root, run_id, topics, grace_s, quiet_s, flush_period_s, flush_max_messages, '
            'fsync, executor, domain, log_time, stamp_divergence_s) '
            'are ROS parameters: pass them after --ros-args, e.g. '
            '--ros-args -p bags_root:=bags -p run_id:=demo.'
        ),
    )
    parser.add_argument(
        '--duration-s', type=positive_seconds, default=None, metavar='SECONDS',
        help='stop recording after this many seconds of wall time (default: until Ctrl-C or '
             'SIGTERM); the open bag is closed either way')
    return parser


def _with_contract_history(profile: dict[str, Any],
                           spec: interfaces.TopicSpec | None) -> dict[str, Any]:
    """``profile`` (from discovery) with the contract's history, if it is the contract's QoS."""
    if spec is None or profile['history'] not in ('unknown', 'system_default'):
        return profile
    contract = qos_profile_dict(spec.qos)
    if (profile['reliability'], profile['durability']) != (contract['reliability'],
                                                          contract['durability']):
        return profile
    return {**profile, 'history': contract['history'], 'depth': contract['depth']}


def _finite_in(lo: float, hi: float) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, float) and math.isfinite(v) and lo <= v <= hi


def _int_in(lo: int, hi: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi


def _is_run_id(value: Any) -> bool:
    return value == '' or is_run_id(value)  # empty: the default, the UTC start time


def _is_topic_list(value: Any) -> bool:
    if not isinstance(value, (list, tuple)) or not value or len(set(value)) != len(value):
        return False
    for name in value:
        if not isinstance(name, str) or not name.startswith('/'):
            return False
        try:
            validate_full_topic_name(name)
        except Exception:
            return False
    return True


def _printable(value: Any) -> bool:
    return isinstance(value, str) and value.isprintable()


@dataclass(frozen=True, kw_only=True)
class RecorderParameter(ParamSpec):
    """One parameter of the recorder (:class:`idrrl_common.ros_params.ParamSpec`: its name, type,
    default, meaning and range), and the form it must have."""

    expected: str
    """The valid form, as the error message says it ("a number of seconds in [0.0, 10.0]")."""
    check: Callable[[Any], bool]


_SECONDS = 'a floating-point number of seconds (with a decimal point, e.g. 0.5)'

PARAMETERS: tuple[RecorderParameter, ...] = (
    RecorderParameter('bags_root', str, 'bags', description='directory holding the runs',
                      expected='a non-empty directory path',
                      check=lambda v: isinstance(v, str) and bool(v.strip())),
    RecorderParameter('run_id', str, '',
                      description='run directory name (default: the UTC start time)',
                      expected='1-128 characters of letters, digits, ".", "_" or "-", starting '
                               'with a letter or digit (or empty: the UTC start time)',
                      check=_is_run_id),
    RecorderParameter('topics', list[str], [t.name for t in interfaces.TOPICS],
                      description='topics to record (default: the contract topics)',
                      expected="a non-empty list of distinct absolute topic names, e.g. "
                               "['/joint_states', '/reward']",
                      check=_is_topic_list),
    RecorderParameter('grace_s', float, 0.5,
                      description='how long the episode splitter waits for late messages, s',
                      expected=f'{_SECONDS} in [0.0, 10.0]', check=_finite_in(0.0, 10.0),
                      range=(0.0, 10.0)),
    RecorderParameter('flush_period_s', float, 0.5,
                      description='flush open bags at least this often (wall time, and bag '
                                  'time), s',
                      expected=f'{_SECONDS} in [0.01, 10.0]', check=_finite_in(0.01, 10.0),
                      range=(0.01, 10.0)),
    RecorderParameter('quiet_s', float, QUIET_S,
                      description="with source timestamps: after this long without any "
                                  "message, the wall clock ends the splitter's waits (e.g. the "
                                  "last episode of a run), s",
                      expected=f'{_SECONDS} in [0.05, 600.0]', check=_finite_in(0.05, 600.0),
                      range=(0.05, 600.0)),
    RecorderParameter('flush_max_messages', int, 200,
                      description='flush open bags after this many unflushed messages',
                      expected='an integer in [1, 100000] (no decimal point)',
                      check=_int_in(1, 100_000), range=(1, 100_000)),
    RecorderParameter('fsync', bool, True,
                      description='fsync each flush (survive a power loss too), in a '
                                  'background thread',
                      expected='true or false', check=lambda v: isinstance(v, bool)),
    RecorderParameter('executor', str, DEFAULT_EXECUTOR,
                      description="'single' (SingleThreadedExecutor: commands attributed by "
                                  "source timestamp) or 'events' (EventsExecutor: cheaper, "
                                  "commands attributed by arrival)",
                      expected="'single' or 'events'", check=lambda v: v in ('single', 'events')),
    RecorderParameter('domain', str, '',
                      description="the recorded task, written into each bag's custom_data as "
                                  "'domain' (e.g. 'arm-code' for the simulator's task:=code); "
                                  "empty: not written",
                      expected="a string of printable characters, e.g. 'arm-code' (or empty)",
                      check=_printable),
    RecorderParameter('log_time', str, LOG_TIME_STAMP,
                      description="bag (MCAP log) time: 'stamp' (the messages' own sim time: "
                                  "header stamp, /clock time, event stamp, or the stamp of the "
                                  "step a command answers) or 'receipt' (the recorder's clock "
                                  "when the message arrived)",
                      expected=f"'{LOG_TIME_STAMP}' or '{LOG_TIME_RECEIPT}'",
                      check=lambda v: v in (LOG_TIME_STAMP, LOG_TIME_RECEIPT)),
    RecorderParameter('stamp_divergence_s', float, STAMP_DIVERGENCE_S,
                      description="warn about and count stamped messages whose stamp is "
                                  "further than this from the recorder's clock at receipt, s",
                      expected=f'{_SECONDS} in [0.001, 86400.0]',
                      check=_finite_in(0.001, 86_400.0), range=(0.001, 86_400.0)),
)
# Literal, for idrrl-bringup's check of a parameters file (it reads this without importing).
PARAMETER_NAMES = ('bags_root', 'run_id', 'topics', 'grace_s', 'flush_period_s', 'quiet_s',
                   'flush_max_messages', 'fsync', 'executor', 'domain', 'log_time',
                   'stamp_divergence_s')

_TYPE_WORDS = {
    ParameterType.PARAMETER_NOT_SET: 'no value (an empty list has no type)',
    ParameterType.PARAMETER_BOOL: 'a bool', ParameterType.PARAMETER_INTEGER: 'an integer',
    ParameterType.PARAMETER_DOUBLE: 'a double', ParameterType.PARAMETER_STRING: 'a string',
    ParameterType.PARAMETER_BYTE_ARRAY: 'a byte array',
    ParameterType.PARAMETER_BOOL_ARRAY: 'a bool array',
    ParameterType.PARAMETER_INTEGER_ARRAY: 'an integer array',
    ParameterType.PARAMETER_DOUBLE_ARRAY: 'a double array',
    ParameterType.PARAMETER_STRING_ARRAY: 'a string array',
}


def describe_bad_parameter(spec: RecorderParameter, given: Parameter | None,
                           value: Any) -> str:
    """``parameter NAME must be FORM, got VALUE (TYPE)``: one line."""
    if given is not None:
        kind = given.type_.value
        shown = given.value
    else:
        kind, shown = None, value
    if isinstance(shown, (list, tuple)):
        shown = list(shown)
    what = _TYPE_WORDS.get(kind, '') if kind is not None else ''
    got = 'an empty list' if kind == ParameterType.PARAMETER_NOT_SET else (
        f'{shown!r}' + (f' ({what})' if what else ''))
    return f'parameter {spec.name!r} must be {spec.expected}, got {got}'


class RecorderNode(Node):
    """Records topics into episode bags (see the module docstring)."""

    def __init__(self, *, context: Context | None = None,
                 parameter_overrides: list[Parameter] | None = None) -> None:
        super().__init__(NODE_NAME, context=context, parameter_overrides=parameter_overrides)
        values = self._declare_parameters()
        check_parameter_names(self)  # an unknown name is an error too (ConfigError)
        bags_root, topics = values['bags_root'], list(values['topics'])
        run_id = values['run_id'] or new_run_id()
        grace_s, flush_period_s = values['grace_s'], values['flush_period_s']
        flush_max_messages, fsync = values['flush_max_messages'], values['fsync']
        self.quiet_s = float(values['quiet_s'])
        self.domain = str(values['domain'])
        self.log_time_mode = str(values['log_time'])
        self.divergence_ns = int(round(values['stamp_divergence_s'] * 1e9))
        self.executor_kind = check_executor(values['executor'])
        # rclpy 7.1.6's EventsExecutor cannot call callbacks that take the message info.
        self._with_info = self.executor_kind == 'single'
        self._source_now = 0
        self._taken_at_poll = 0
        self._last_take_s = time.monotonic()
        self.flush_policy = FlushPolicy(max_messages=int(flush_max_messages),
                                        max_span_ns=int(flush_period_s * 1e9), fsync=bool(fsync),
                                        background_fsync=True)
        self.run = open_run(Path(bags_root), run_id)
        self.inspector = MessageInspector()
        # The stamped topics recorded: an end event waits for each of them (or the grace).
        # Not /arm/markers (no header): it is sparse (every N-th step) and may not be published
        # at all; the splitter waits for it only once seen, and it then has every end stamp.
        state_topics = [t for t in topics if t in interfaces.TOPICS_BY_NAME
                        and self.inspector.has_header(interfaces.TOPICS_BY_NAME[t].type_name)]
        source_topics = [t for t in topics if t == interfaces.COMMANDS]
        self.splitter = EpisodeSplitter(grace_ns=int(grace_s * 1e9),
                                        first_number=self.run.next_number(),
                                        state_topics=state_topics, source_topics=source_topics)
        # The dense topics whose progress is the splitter's clock (see _clock_now).
        self._paced_topics = frozenset(
            [*state_topics, *source_topics, self.splitter.reward_topic]) & set(topics)
        self._topic_source: dict[str, int] = {}
        self._topic_taken_at: dict[str, float] = {}
        self.received: Counter[str] = Counter({t: 0 for t in topics})
        self.written: Counter[str] = Counter({t: 0 for t in topics})
        self.errors: Counter[str] = Counter()
        self.closed_episodes: list[EpisodeRecord] = []  # appended by the closing thread
        self._closer: Any = None  # concurrent.futures.ThreadPoolExecutor, made at the 1st close
        self._writers: dict[int, EpisodeBagWriter] = {}
        self._types: dict[str, str] = {}
        self._last_qos: dict[str, tuple[dict[str, Any], ...]] = {}
        self._raw_subscriptions: dict[str, Any] = {}
        self._waiting_topics: list[str] = []
        self._closed = False
        # Bag time (see the module docstring): the /reward messages' (source timestamp, stamp)
        # in source order, the newest stamp of the contract's stamped topics, the simulator's
        # episode of each open bag, and per bag [stamps checked, diverged, max |divergence|].
        self._reward_source: list[int] = []
        self._reward_stamp: list[int] = []
        self._newest_stamp: int | None = None
        self._bag_sim_episode: dict[int, int | None] = {}
        self._divergence: dict[int, list[int]] = {}
        self.log_time_sources: Counter[str] = Counter()
        self.diverged = 0
        self.max_divergence_ns = 0
        self._uses_sim_time = bool(self.get_parameter('use_sim_time').value)
        # The recorder's clock at receipt, read per message: through rclpy only under sim time
        # (the graph's /clock); without it the node's ROS clock is the system clock, which
        # time.time_ns reads directly (rclpy's Clock.now builds a Time object per call).
        clock = self.get_clock()
        self._receipt_ns: Callable[[], int] = (
            (lambda: clock.now().nanoseconds) if self._uses_sim_time else time.time_ns)
        # Stamps are compared with the recorder's clock at receipt when that clock is the
        # stamps' time base (use_sim_time: the graph's /clock), or when it is the bag time
        # (log_time:=receipt). A recorder on wall time writing sim-time stamps does not compare
        # (every stamp would be decades away).
        self._checks_divergence = (self._uses_sim_time
                                   or self.log_time_mode == LOG_TIME_RECEIPT)
        # Subscription order: the SingleThreadedExecutor takes one message from each ready
        # subscription per wait, in creation order. With source timestamps (rule 3 of the
        # splitter) the order of headerless messages does not matter; without them (the
        # events executor) they are placed by arrival, so they are taken before the states and
        # events of the same wait, which the simulator published after them (a command
        # precedes the state it causes); the events go last, so that an end event closes its
        # episode only after the episode's last messages.
        def take_order(name: str) -> int:
            spec = interfaces.TOPICS_BY_NAME[name]
            if name == interfaces.EPISODE_EVENTS:
                return 2
            return 1 if self.inspector.is_stamped(spec.type_name) else 0

        contract = sorted((t for t in topics if t in interfaces.TOPICS_BY_NAME), key=take_order)
        for name in contract:
            spec = interfaces.TOPICS_BY_NAME[name]
            qos = interfaces.qos_profile(spec.qos)
            qos.history = HistoryPolicy.KEEP_ALL
            self._subscribe(name, spec.type_name, qos)
        # The bags list their topics in the order given, whatever the subscription order.
        self._types = {t: self._types[t] for t in topics if t in self._types}
        self._waiting_topics = [t for t in topics if t not in interfaces.TOPICS_BY_NAME]

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(POLL_PERIOD_S, self._poll, clock=steady)
        self.create_timer(flush_period_s, self._flush, clock=steady)
        if self._waiting_topics:
            self._discovery_timer = self.create_timer(DISCOVERY_PERIOD_S, self._discover,
                                                      clock=steady)
            self._discover()
        self.get_logger().info(
            f'recording {len(topics)} topic(s) into {self.run.run_dir}'
            + (f'; waiting for {self._waiting_topics} to appear' if self._waiting_topics
               else ''))
        notify(SUBSCRIBED)  # to idrrl-bringup (idrrl_common.readiness): the sim may start

    def _declare_parameters(self) -> dict[str, Any]:
        """Declare every parameter of :data:`PARAMETERS`; a bad value is a RecordingError of
        one line naming the parameter and the form it must have (main: exit status 2). Each
        value is checked before the next parameter is declared."""
        values: dict[str, Any] = {}
        for spec in PARAMETERS:
            given = self._parameter_overrides.get(spec.name)
            try:
                value = declare(self, spec)  # no value at all (NOT_SET) is refused too
            except (ParameterException, TypeError, ValueError) as err:
                raise RecordingError(describe_bad_parameter(spec, given, None)) from err
            if not spec.check(value):
                raise RecordingError(describe_bad_parameter(spec, given, value))
            values[spec.name] = value
        return values

    # -- subscriptions -----------------------------------------------------------------------

    def _subscribe(self, name: str, type_name: str, qos: QoSProfile) -> None:
        try:
            msg_type = interfaces.message_class(type_name)
        except (ImportError, AttributeError, ValueError) as err:
            self.get_logger().error(f'cannot record {name}: no Python message type '
                                    f'{type_name!r} ({err})')
            self.errors['unknown_type'] += 1
            return
        try:
            default_typestore().generate_msgdef(type_name, ros_version=2)
        except Exception as err:
            self.get_logger().error(f'cannot record {name}: the rosbags typestore has no '
                                    f'definition of {type_name!r} ({err})')
            self.errors['unknown_type'] += 1
            return
        self._types[name] = type_name
        # rclpy picks the callback's form by its signature: exactly (raw, info) gets the info.
        callback: Any
        if self._with_info:
            def callback(raw: bytes, info: dict[str, Any]) -> None:
                self._on_message(name, type_name, raw, info.get('source_timestamp'))
        else:
            def callback(raw: bytes) -> None:
                self._on_message(name, type_name, raw)

        self._raw_subscriptions[name] = self.create_subscription(
            msg_type, name, callback, qos, raw=True)
        self.get_logger().debug(f'subscribed to {name} [{type_name}]')

    def _discover(self) -> None:
        if not self._waiting_topics:
            self._discovery_timer.cancel()
            return
        graph = dict(self.get_topic_names_and_types())
        for name in list(self._waiting_topics):
            types = graph.get(name)
            if not types:
                continue
            self._waiting_topics.remove(name)
            if len(types) != 1:
                self.get_logger().error(f'cannot record {name}: it has several types {types}')
                self.errors['ambiguous_type'] += 1
                continue
            self._subscribe(name, types[0], self._adapted_qos(name))

    def _adapted_qos(self, name: str) -> QoSProfile:
        infos = self.get_publishers_info_by_topic(name)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        return qos_profile(QosSpec('adapted', reliable=reliable, transient_local=latched,
                                   depth=ADAPTED_DEPTH, keep_all=True))

    def _topic_info(self, name: str) -> TopicInfo:
        """The topic with its publishers' offered QoS (as rosbag2 records them).

        DDS discovery carries no history: the graph reports it as ``unknown`` with depth 0. For
        a contract topic whose publisher offers the contract's reliability and durability, the
        contract's history and depth are recorded instead (what the graph's nodes use).
        """
        profiles: tuple[dict[str, Any], ...] = ()
        spec = interfaces.TOPICS_BY_NAME.get(name)
        try:
            profiles = tuple(_with_contract_history(qos_to_dict(i.qos_profile), spec)
                             for i in self.get_publishers_info_by_topic(name))
        except Exception:
            profiles = self._last_qos.get(name, ())
        if not profiles:
            profiles = self._last_qos.get(name, ()) or (
                (qos_profile_dict(spec.qos),) if spec is not None else ())
        self._last_qos[name] = profiles
        return TopicInfo(name, self._types[name], profiles)

    # -- messages ----------------------------------------------------------------------------

    def _on_message(self, topic: str, type_name: str, raw: bytes,
                    source_ns: int | None = None) -> None:
        self.received[topic] += 1
        if self._closed:
            self.errors['after_close'] += 1
            return
        if self._with_info:
            now = self._clock_now(topic, source_ns)
            # The message's own waits start when it was published (if the clock is behind):
            # they end by grace only once every dense topic has delivered grace beyond it.
            waits_from = max(now, source_ns or 0)
        else:
            now = waits_from = time.monotonic_ns()
        # Arrival.log_time_ns is the recorder's clock at receipt; the time written is chosen
        # by _log_time when the message is written.
        arrival = self.inspector.arrival(
            topic, type_name, raw, log_time_ns=self._receipt_ns(),
            arrival_ns=waits_from, source_ns=source_ns)
        if arrival.stamp_ns is not None and topic in interfaces.TOPICS_BY_NAME:
            if self._newest_stamp is None or arrival.stamp_ns > self._newest_stamp:
                self._newest_stamp = arrival.stamp_ns
            if topic == self.splitter.reward_topic and arrival.source_ns is not None:
                self._note_reward(arrival.source_ns, arrival.stamp_ns)
        self._apply(self.splitter.push(arrival, now))

    def _note_reward(self, source_ns: int, stamp_ns: int) -> None:
        """Keep the /reward's (source timestamp, stamp): a command's log time (_log_time)."""
        sources = self._reward_source
        if sources and source_ns < sources[-1]:
            i = bisect.bisect_right(sources, source_ns)
        else:
            i = len(sources)
        sources.insert(i, source_ns)
        self._reward_stamp.insert(i, stamp_ns)
        if len(sources) >= REWARD_HISTORY_PRUNE:
            # Keep everything published within REWARD_HISTORY_NS of the newest, and the entry
            # before that (the step of a command published just after it).
            cut = bisect.bisect_left(sources, sources[-1] - REWARD_HISTORY_NS) - 1
            if cut > 0:
                del sources[:cut]
                del self._reward_stamp[:cut]

    def _log_time(self, number: int, a: Arrival) -> tuple[int, str]:
        """The bag (log) time of a message written into bag ``number``, and its source.

        The contract of the module docstring ("Bag time"): with ``log_time:=receipt`` the
        recorder's clock at receipt; otherwise the header stamp, /clock's time, an episode
        event's stamp, else the stamp of the newest /reward published before the message
        (the step a command answers), else the newest stamp received, else the receipt time.
        """
        if self.log_time_mode == LOG_TIME_RECEIPT:
            return a.log_time_ns, FROM_RECEIPT
        if a.stamp_ns is not None:
            return a.stamp_ns, FROM_CLOCK if a.stamp_from_clock else FROM_HEADER
        event = a.event
        if (event is not None and event.stamp_ns is not None and event.episode is not None
                and event.episode == self._bag_sim_episode.get(number)):
            return event.stamp_ns, FROM_EVENT
        if a.source_ns is not None:
            i = bisect.bisect_right(self._reward_source, a.source_ns) - 1
            if i >= 0:
                return self._reward_stamp[i], FROM_STEP
        if self._newest_stamp is not None:
            return self._newest_stamp, FROM_NEWEST
        return a.log_time_ns, FROM_RECEIPT

    def _check_divergence(self, number: int, a: Arrival) -> None:
        """Count (per bag) and warn about a stamp far from the recorder's clock at receipt."""
        if a.stamp_ns is None or not self._checks_divergence:
            return
        stats = self._divergence.setdefault(number, [0, 0, 0])
        gap = a.log_time_ns - a.stamp_ns  # > 0: received after its stamp (the recorder lags)
        stats[0] += 1
        stats[2] = max(stats[2], abs(gap))
        self.max_divergence_ns = max(self.max_divergence_ns, abs(gap))
        if abs(gap) <= self.divergence_ns:
            return
        stats[1] += 1
        self.diverged += 1
        clock = 'sim time, /clock' if self._uses_sim_time else 'wall time'
        written = ('written at its stamp' if self.log_time_mode == LOG_TIME_STAMP
                   else 'written at the receipt time (log_time:=receipt)')
        self.get_logger().warning(
            f'{a.topic}: received {gap / 1e9:+.3f} s from its stamp {a.stamp_ns} ns on the '
            f"recorder's clock ({clock}), beyond stamp_divergence_s "
            f'{self.divergence_ns / 1e9:g}: the recorder lags the graph, or the publisher '
            f'stamps in another time base; {written}; {self.diverged} such message(s) so far',
            throttle_duration_sec=DIVERGENCE_WARN_PERIOD_S)

    def _apply(self, actions: Sequence[Action]) -> None:
        for action in actions:
            if isinstance(action, WriteMessage):
                self._write(action)
            elif isinstance(action, OpenEpisode):
                self._open(action)
            elif isinstance(action, CloseEpisode):
                self._close(action)

    def _open(self, action: OpenEpisode) -> None:
        path = self.run.episode_path(action.number)
        custom = {'run_id': self.run.run_id, 'episode': str(action.number),
                  'sim_episode': '' if action.sim_episode is None else str(action.sim_episode),
                  'partial': str(action.partial).lower()}
        if self.domain:
            custom['domain'] = self.domain
        custom['log_time'] = self.log_time_mode
        self._bag_sim_episode[action.number] = action.sim_episode
        try:
            self._writers[action.number] = EpisodeBagWriter(
                path, [self._topic_info(t) for t in self._types], flush=self.flush_policy,
                custom_data=custom)
        except (RecordingError, OSError) as err:
            self.errors['open_failed'] += 1
            self.get_logger().error(f'cannot open the bag of episode {action.number}: {err}')
            return
        kind = 'partial episode' if action.partial else 'episode'
        self.get_logger().info(f'{kind} {action.number} (sim episode {action.sim_episode}) '
                               f'-> {path}')
        notify(RECEIVING)  # to idrrl-bringup: it has the simulator's states; the learner may start

    def _write(self, action: WriteMessage) -> None:
        arrival = action.arrival
        writer = self._writers.get(action.number)
        if writer is None:
            self.errors['no_open_bag'] += 1
            self.get_logger().error(f'no open bag for episode {action.number}: dropped a '
                                    f'{arrival.topic} message', throttle_duration_sec=5.0)
            return
        log_time_ns, source = self._log_time(action.number, arrival)
        try:
            if not writer.has_topic(arrival.topic):
                writer.add_topic(self._topic_info(arrival.topic))
            writer.write(arrival.topic, arrival.type_name, log_time_ns, arrival.raw)
        except (RecordingError, OSError) as err:
            self.errors['write_failed'] += 1
            self.get_logger().error(f'writing {arrival.topic} to episode {action.number} '
                                    f'failed: {err}', throttle_duration_sec=5.0)
            return
        self.written[arrival.topic] += 1
        self.log_time_sources[source] += 1
        self._check_divergence(action.number, arrival)

    def _close(self, action: CloseEpisode) -> None:
        """Hand the episode's bag to the closing thread: its last chunk, summary and fsync,
        its metadata.yaml and the run's index.json (~6 ms of CPU and the fsyncs' waits per
        episode) no longer stop the message callback. One thread, in order: the index gets
        the episodes in the order they closed, as before."""
        writer = self._writers.pop(action.number, None)
        self._bag_sim_episode.pop(action.number, None)
        checked, diverged, worst = self._divergence.pop(action.number, (0, 0, 0))
        if writer is None:
            return
        writer.update_custom_data({
            'stamp_divergence_checked': str(checked),
            'stamp_divergence_count': str(diverged),
            'stamp_divergence_max_ns': str(worst),
            'stamp_divergence_threshold_ns': str(self.divergence_ns)})
        if self._closer is None:
            from concurrent.futures import ThreadPoolExecutor

            self._closer = ThreadPoolExecutor(max_workers=1, thread_name_prefix='bag-close')
        self._closer.submit(self._finish_close, action, writer, (checked, diverged, worst))

    def _finish_close(self, action: CloseEpisode, writer: EpisodeBagWriter,
                      divergence: tuple[int, int, int]) -> None:
        checked, diverged, worst = divergence
        try:
            info = writer.close()
            record = EpisodeRecord.from_close(action.summary, info, self.run.run_dir)
            self.run.add(record)
        except (RecordingError, OSError) as err:
            self.errors['close_failed'] += 1
            self._closing_logger().error(
                f'closing the bag of episode {action.number} failed: {err}')
            return
        except Exception as err:  # a bug: said, not lost in the thread's future
            self.errors['close_failed'] += 1
            self._closing_logger().error(
                f'closing the bag of episode {action.number} failed: '
                f'{type(err).__name__}: {err}')
            raise
        self.closed_episodes.append(record)
        s = action.summary
        self._closing_logger().info(
            f'episode {s.number} closed: {record.message_count} messages, steps {s.steps}, '
            f'return {s.return_}, end {s.end_reason}'
            + (f', {s.late_messages} late' if s.late_messages else '')
            + f'; bag time {self.log_time_mode}: {diverged} of {checked} stamp(s) checked '
            f"more than {self.divergence_ns / 1e9:g} s from the recorder's clock at receipt "
            f'(max {worst / 1e9:.3f} s)')

    def wait_closed(self) -> None:
        """Wait until every bag handed to the closing thread is closed and indexed."""
        if self._closer is not None:
            self._closer.shutdown(wait=True)
            self._closer = None

    def _clock_now(self, topic: str, source_ns: int | None) -> int:
        """The splitter's clock with source timestamps: how far every dense topic has come.

        A message that waits in the splitter (a command for a newer /reward, a state for its
        /reward, an end for its episode's last states and commands) waits for another topic.
        Measured in the recorder's receipt time, a recorder that lags (a backlog in its
        subscriptions under CPU load), or one topic stalled while DDS repairs a lost sample
        (reliable repair waits for the writer's next heartbeat: up to seconds), timed such a
        wait out while the awaited message was on its way, and misplaced messages. So the
        clock is the publishers' time up to which *every* dense topic (states, /reward,
        commands: :attr:`_paced_topics`) has delivered: the smallest of their newest source
        timestamps; a topic silent for ``ACTIVE_S`` of wall time (its publisher stopped) no
        longer holds it back; until the first /reward it stands still (the quiet fallback of
        :meth:`_poll` still moves it). Other recordings use the newest source timestamp of any
        topic.
        """
        mono = time.monotonic()
        if source_ns is not None:
            if source_ns > self._topic_source.get(topic, 0):
                self._topic_source[topic] = source_ns
            self._topic_taken_at[topic] = mono
        reward = self.splitter.reward_topic
        active = [self._topic_source[t] for t in self._paced_topics
                  if t in self._topic_source and mono - self._topic_taken_at[t] < ACTIVE_S]
        if reward in self._paced_topics and reward not in self._topic_source:
            # Nothing waits for less than the first /reward: the START state published before
            # the recorder matched comes again (the simulator's lockstep re-publication), and
            # the clock must not run out the waits of the states and events ahead of it.
            value = self._source_now
        elif active:
            value = min(active)
        elif self._topic_source:
            value = max(self._topic_source.values())
        else:
            value = 0
        self._source_now = max(self._source_now, value)
        return self._source_now

    def _poll(self) -> None:
        """Apply the splitter's grace periods.

        With source timestamps, in the clock of :meth:`_clock_now`; only after ``quiet_s`` of
        wall time without any message (the graph stopped, e.g. after its last episode; not a
        stall of DDS delivery under load, which was seen to last seconds) does the wall clock
        (the system clock, the source timestamps' clock) move it on.
        """
        if self._closed:
            return
        if not self._with_info:
            self._apply(self.splitter.poll(time.monotonic_ns()))
            return
        mono = time.monotonic()
        taken = sum(self.received.values())
        if taken != self._taken_at_poll:
            self._taken_at_poll, self._last_take_s = taken, mono
        now = self._clock_now('', None)
        if mono - self._last_take_s >= self.quiet_s:
            now = self._source_now = max(now, time.time_ns())
        self._apply(self.splitter.poll(now))

    def _flush(self) -> None:
        for number, writer in list(self._writers.items()):
            try:
                writer.flush()
            except (RecordingError, OSError) as err:
                self.errors['flush_failed'] += 1
                self.get_logger().error(f'flushing episode {number} failed: {err}',
                                        throttle_duration_sec=5.0)

    # -- shutdown ----------------------------------------------------------------------------

    def close_recording(self) -> None:
        """Write what waits, close every open bag, update the index, log the counts.

        Idempotent; messages arriving later are counted as received but not written.
        """
        if self._closed:
            return
        self._apply(self.splitter.finish())
        self._closed = True
        for number in list(self._writers):
            # Only if the splitter failed to close a bag it opened (a bug): keep the data.
            self._close(CloseEpisode(number, EpisodeSummary(
                number, None, True, None, None, None, None, END_REASON_RECORDING_STOPPED, 0)))
        self.wait_closed()
        log = self._closing_logger()
        for topic in sorted(self.received):
            log.info(f'{topic}: received {self.received[topic]}, '
                     f'written {self.written[topic]}')
        log.info(f'bag time ({self.log_time_mode}) from: {dict(self.log_time_sources)}; '
                 f'{self.diverged} stamp(s) more than {self.divergence_ns / 1e9:g} s from the '
                 f"recorder's clock at receipt (max {self.max_divergence_ns / 1e9:.3f} s"
                 + ('' if self._checks_divergence else '; not compared: wall clock') + ')')
        rejects = dict(self.inspector.rejects)
        if rejects or self.errors:
            log.warning(f'rejected for splitting: {rejects}; errors: {dict(self.errors)}')
        log.info(f'{len(self.closed_episodes)} episode(s) closed, index {self.run.path}')

    def _closing_logger(self) -> Any:
        """The node's logger, or a plain stderr one once Ctrl-C has shut the context down.

        After the shutdown every line through the node's logger would also try /rosout through
        an invalid publisher, and rcl prints an error per line.
        """
        if self.context.ok():
            return self.get_logger()
        return _StderrLogger(self.get_name())

    def drained(self, idle_s: float = DRAIN_IDLE_S, max_s: float = DRAIN_MAX_S) -> Future:
        """A future completed once no message came for ``idle_s``, or after ``max_s``."""
        done = Future()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        t0 = last_change = time.monotonic()
        seen = sum(self.received.values())

        def _check() -> None:
            nonlocal seen, last_change
            now = time.monotonic()
            total = sum(self.received.values())
            if total != seen:
                seen, last_change = total, now
            if now - last_change >= idle_s or now - t0 >= max_s:
                timer.cancel()
                done.set_result(now - t0)

        timer = self.create_timer(min(idle_s / 3, 0.05), _check, clock=steady)
        return done

    def stop_after(self, duration_s: float) -> Future:
        """A future completed after ``duration_s`` of wall (steady) time."""
        done = Future()

        def _expire() -> None:
            timer.cancel()
            self.get_logger().info(f'--duration-s {duration_s:g} elapsed, stopping')
            done.set_result(True)

        timer = self.create_timer(duration_s, _expire,
                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
        return done


class _StderrLogger:
    """The subset of rclpy's logger used at shutdown, written to stderr in the same format."""

    def __init__(self, name: str) -> None:
        self.name = name

    def _write(self, level: str, text: str) -> None:
        print(f'[{level}] [{time.time():.9f}] [{self.name}]: {text}', file=sys.stderr,
              flush=True)

    def info(self, text: str) -> None:
        self._write('INFO', text)

    def warning(self, text: str) -> None:
        self._write('WARN', text)


def record_until(node: RecorderNode, stop: Future | None) -> None:
    """Spin ``node`` until ``stop`` completes (None: until shutdown), take the delivered
    backlog, close the bags."""
    stop = Future() if stop is None else stop
    kind = node.executor_kind
    try:
        spin_node(node, kind, stop, make_recorder_executor(kind, node.context))
        if node.context.ok():
            node.get_logger().info('stopping: taking the messages already delivered')
            spin_node(node, kind, node.drained(), make_recorder_executor(kind, node.context))
    except KeyboardInterrupt:
        pass  # a second signal: close what was taken
    finally:
        node.close_recording()


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; ``argv`` excludes the program name (like argparse)."""
    # Our own SIGINT/SIGTERM handlers (run_node): rclpy's would invalidate the context before
    # the drain. RecordingError and ConfigError (unknown parameter names) are one line, exit 2.
    return run_node(NODE_NAME, argv, build_parser=build_parser, make_node=RecorderNode,
                    run=record_until, config_errors=(IdrrlError,))


if __name__ == '__main__':
    sys.exit(main())
