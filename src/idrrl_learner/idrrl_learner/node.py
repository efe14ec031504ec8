"""The ``learner`` ROS 2 node: the arm's topics in, IDRRL (or DRRL, Q-learning) out.

A thin adapter over :class:`~idrrl_learner.online.OnlineLearner`: it turns the simulator's
messages (contract: :mod:`idrrl_interfaces.arm`) into states and transitions of the task of
parameter ``task`` (12-dim for ``text``, 9-dim for ``code``), and the learner's actions into
acceleration commands. Everything it learns, and the run directory it
keeps (``episodes.csv``, ``checkpoint.npz``, ``learner.json``, ``demonstrations.npz``), is the
online learner's.

Topics (names, types and QoS from :mod:`idrrl_interfaces.arm`):

* in, parameter ``state_source``: ``step`` (default): ``/arm/step`` (std_msgs/Float64MultiArray,
  :data:`idrrl_interfaces.arm.STEP_FIELDS`: the state, reward, status and episode of a step in
  one message, taken as serialized bytes), QoS 'state'; ``topics``: ``/joint_states``
  (sensor_msgs/JointState), ``/ball/odom`` (nav_msgs/Odometry), ``/reward``
  (geometry_msgs/Vector3Stamped: x reward, y status, z episode), QoS 'state', assembled by
  stamp (below): for a simulator or robot that does not publish ``/arm/step``;
* out: ``/acceleration_controller/commands`` (std_msgs/Float64MultiArray, QoS 'command'):
  ``text``: 4 accelerations in rad/s^2 for joint_2_l .. joint_5_b, one of them +-0.5;
  ``code``: 5 for joint_2_l .. joint_6_t, one of them +-0.5, or all 0 for the no-op.

Assembling a step. With ``state_source`` 'step' one message is one step (its stamp deduplicated
and ordered as below, 'duplicate_stamp' and 'stale' alike). The three messages of one simulator
step carry the same ``header.stamp``;
a step is assembled only from three messages with equal stamps (:class:`StepAssembler`).
Parts wait in a buffer of a few stamps; when a stamp is complete it is used, and every older
buffered stamp is dropped (counted 'incomplete', or 'stale' if older than the last used
stamp). A message with the stamp of the last used step is a re-publication (the lockstep
simulator repeats its state while it waits for a command) and is dropped as
'duplicate_stamp', without learning or commanding again. A complete set older than the last
used stamp is dropped as 'stale' -- unless its status is START: a simulator that restarted
(or restarts its clock per episode) begins a new timeline, and the buffer starts over.

State: the declared list of state fields of the task (:class:`idrrl_learner.arm_tasks.StateLayout`,
the task spec's ``state_names``), chosen by the parameter ``task``, which must be the
simulator's: ``text`` (default; :mod:`arm_sim.physics`): the angles and velocities of
``joint_2_l .. joint_5_b``, then ball x, y, vx, vy; ``code`` (:mod:`arm_sim.task_code`, the
author's code): the angles of ``joint_2_l .. joint_6_t``, then ball x, y, vx, vy, and 11
actions (10 with ``noop:=false``). Joint values are taken by joint NAME, not by position in
the message.

Validation: every message is checked (finite values, lengths, every joint of the state present
exactly once, a known status, an integral episode number, a valid stamp); a bad one is dropped
and counted per reason (:attr:`LearnerNode.drops`), with a warning at most every few seconds per
reason. Nothing a message holds can stop the node.

Episodes: status START begins an episode (a running one is first aborted: recorded, not
tested for convergence); RUNNING is a step; TERMINATED / TRUNCATED end the episode (updated
with ``terminated`` only; a truncated state is bootstrapped from) and get no command -- the
simulator starts the next episode itself. A node started in the middle of an episode joins it
at the first state it sees. After each episode the run is checkpointed and one line is logged;
the checkpoint is a copy of the agent taken at once and written by a worker thread
(``checkpoint_background``; the commit protocol of :mod:`idrrl_learner.online` unchanged: a
crash while it is written is a crash before the commit, and that episode runs again on resume).
With ``max_episodes`` reached, the node stops acting and, if ``shutdown_when_done``, exits
with status 0.

Live learning curve: after each episode the node publishes ``/learner/episode``
(std_msgs/Float64MultiArray, reliable, depth 100) with ``data`` = [episode, return, steps,
dimension, epsilon, shaped return, feedback samples] (the order is also the layout's label),
so that PlotJuggler or Foxglove plot the run while it learns (``/learner/episode.data[1]``:
the return).

Shutdown (Ctrl-C, SIGTERM, ``--duration-s``): the node waits for the checkpoint in flight, so
that the completed episodes are on disk; the running episode is discarded, the CSV closed,
and the process exits with status 0. At a normal end (``max_episodes``, ``--duration-s``) the
node first waits, at most ``COMMAND_ACK_TIMEOUT_S``, until its last commands are acknowledged
(the commands topic is KEEP_ALL: a recorder that lags behind still gets them).

Human feedback (Sec 5.2; parameters ``feedback.*``, on by default): at start the node queues
``<feedback.bags_root>/<run>/annotations.json`` of each run of ``feedback.runs`` (default: its
own run_id) and it subscribes to ``/reward_annotations`` (std_msgs/String JSON snapshots;
reliable, transient local, depth 100). A worker thread
(:class:`~idrrl_learner.feedback_live.LiveFeedback`) parses each snapshot, reads the annotated
episodes' states from their bags and rebuilds H; the control step that follows takes the new H
in one swap, so bag reading never delays a step and the effect starts at the next step after
H is ready. With ``feedback.integration`` 'shaping' the learner learns from r + w H(s') (or
H(s, a)); with 'direct_q' the new samples' Q updates are applied at that step (during the
demonstration phase they go to the demonstration agent and are not carried over). The CSV
gets ``shaped_return`` and ``feedback_samples`` per episode; the episode log line and the
feedback lines say what is held (annotations, samples, rejections by reason), and when a new
H came into effect (bag read and arrival -> first shaped step times). Malformed snapshots,
other runs' snapshots and stale revisions are counted and warned about (throttled); rejected
annotations are logged with their reason; none of it stops the node.

Run it with ``ros2 run idrrl_learner learner --ros-args -p algo:=idrrl -p demo_episodes:=20``;
``learner --help`` lists every parameter (dotted names such as ``idrrl.q.alpha``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from idrrl_common.atomic import remove_stale_temps
from idrrl_common.cli import ArgumentParser, positive_seconds
from idrrl_common.params import DEFAULT_EXECUTOR, EXECUTOR_HELP, check_executor
from idrrl_common.readiness import STOPPING, notify
from idrrl_common.ros_params import (
    ParamSpec,
    declare_all,
    invalid_parameter,
    ros_type_name,
    specs_from_dataclass,
)
from idrrl_common.runtime import publish_reliably, run_node, spin_node, wait_for_acks
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.annotations import ANNOTATION_TOPIC, annotation_qos_profile
from idrrl_interfaces.cdr import float64_multiarray_cdr
from idrrl_interfaces.run_ids import new_run_id
from idrrl_learner.arm_messages import (
    CODE_JOINT_RAD,
    EPISODE_FIELDS,
    EPISODE_TOPIC,
    MAX_CODE_JOINT_RAD,
    Rejected,
    RewardPart,
    StepAssembler,
    StepDecoder,
    parse_ball,
    parse_joint_state,
    parse_reward,
    parse_step,
    stamp_ns,
    state_ranges,
    step_index,
)
from idrrl_learner.arm_tasks import TASKS, ArmTask, arm_task
from idrrl_learner.config import flat_fields, from_flat_dict
from idrrl_learner.demonstrations import Demonstrations
from idrrl_learner.errors import ConfigError, IdrrlError
from idrrl_learner.feedback import (
    SHAPING_INTEGRATIONS,
    FeedbackConfig,
    ShapedReward,
    apply_direct_updates,
)
from idrrl_learner.feedback_live import LiveFeedback, Ready
from idrrl_learner.online import (
    PHASE_LEARN,
    OnlineConfig,
    OnlineLearner,
    config_conflicts,
    config_from_parameters,
)
from idrrl_learner.run_directory import RunDirectory

NODE_NAME = 'learner'


# The arm's tile coding (thesis Sec 4.2.1.3: 64 tilings, 8 intervals, hashed). 2^18 rows per
# hashed level: the 9 hashed levels of IDRRL (d = 4..12) then hold 9 * 2^18 * 8 actions
# float64 weights, ~150 MB in memory and in each per-episode checkpoint (2^20: ~570 MB).
ARM_TILE_DEFAULTS: dict[str, Any] = {
    'tiles.n_tilings': 64,
    'tiles.intervals': 8,
    'tiles.memory_size': 2**18,
}


# Parameters of the node itself (not of what is learned): name -> (type, default, help).
NODE_PARAMETERS: dict[str, tuple[type, Any, str]] = {
    'task': (str, 'text', "The arm's task, as the simulator's task parameter: 'text' (the "
             "thesis's text: 12-dim state, 8 actions, commands of 4 accelerations) or 'code' "
             "(the author's code: the 5 joint angles and the ball, 9-dim, 11 actions, commands "
             'of 5 accelerations, the no-op all zero).'),
    'noop': (bool, True, "Task 'code' only: the task has the no-op action (as the simulator's "
             'noop); false: 10 actions.'),
    'runs_root': (str, 'runs', 'Directory holding one subdirectory per run.'),
    'run_id': (str, '', 'Name of the run directory; empty: a new id from the UTC time and pid.'
               ' Required with resume.'),
    'resume': (bool, False, 'Continue run_id from its last checkpoint (its saved settings win; '
               'a parameter set to another value than the run has is refused).'),
    'demo_file': (str, '', 'Demonstrations (.npz written by idrrl_learner.demonstrations) to '
                  'fit the reducer on; empty: collect them online for demo_episodes episodes.'),
    'max_episodes': (int, 0, 'Stop after this many episodes of the run (counting earlier '
                     'segments); 0: unlimited.'),
    'shutdown_when_done': (bool, True, 'Exit (status 0) when max_episodes is reached; false: '
                           'stay up without acting.'),
    'command_subscribers': (int, 1, 'Hold each command until at least this many subscriptions '
                            'to the commands topic are matched: 1 (the simulator), or 2 when a '
                            'recorder must record the first commands too (idrrl-bringup).'),
    'executor': (str, DEFAULT_EXECUTOR, EXECUTOR_HELP),
    'state_source': (str, 'step', "Where a step's state comes from: 'step' (/arm/step, one "
                     "message a step, as arm_sim publishes it by default) or 'topics' "
                     '(/joint_states, /ball/odom and /reward assembled by stamp: a simulator '
                     'or robot without /arm/step).'),
    'feedback.enabled': (bool, True, 'Fold human feedback in: load the annotation files of '
                         'feedback.runs at start and apply every /reward_annotations snapshot '
                         'of those runs (Sec 5.2).'),
    'feedback.bags_root': (str, 'bags', 'Directory holding the recorded runs whose episode bags '
                           'the annotations refer to (<bags_root>/<run_id>/).'),
    'feedback.runs': (str, '', 'Comma-separated run ids whose annotations count; empty: this '
                      "learner's own run_id (the recorder's run of idrrl-bringup)."),
    'checkpoint_background': (bool, True, 'Write each checkpoint in a worker thread from a copy '
                              "of the agent taken at the episode's end, so that the next "
                              'episode starts at once (the same files and commit protocol; a '
                              'failure is reported at the next checkpoint); false: write it '
                              'before the next state is taken.'),
    'checkpoint_min_interval_s': (float, 1.0, "With checkpoint_background: after an episode, "
                                  'copy the agent for the worker only if it is idle and this '
                                  'many seconds passed since its last commit; the episodes in '
                                  'between are saved with the next copy (a crash loses at most '
                                  'those, which run again on resume; the node commits them at '
                                  'its end); 0: whenever the worker is idle. Kept checkpoints '
                                  "(keep_checkpoints other than 'last') are each committed."),
    'checkpoint_every': (int, 1, 'Checkpoint after every N-th episode (and at the end of the '
                         'demonstrations, at each evaluation and at shutdown). With tables of '
                         "10^8 weights (the code task's learner) a checkpoint takes longer than "
                         'a short episode; a crash then repeats the episodes since the last one.'),
    'eval.every': (int, 0, 'Every N episodes of learning, run the greedy policy (epsilon 0, no '
                   "learning) in process from the task's fixed start set "
                   '(idrrl-evaluate) and append the balance time per start to '
                   '<run>/evaluations.csv; 0: never.'),
    'eval.limit_s': (float, 60.0, 'Episode limit of the evaluations, in s: the balance target.'),
    'eval.stop_when_balanced': (bool, False, 'End the run (as max_episodes does) at the first '
                                'evaluation in which every start balances eval.limit_s.'),
    'eval.give_up_after': (int, 0, 'End the run when this many evaluations in a row have not '
                           'raised the best number of starts that balance (and not every start '
                           'does): a learner locked into a push at a start does not recover '
                           '(idrrl-train then starts the next seed); 0: never.'),
    'bounds.code_joint_rad': (float, CODE_JOINT_RAD, "Task 'code' only: the plausible range "
                              '+-this of each joint angle, rad (the code has no joint limits; '
                              'default: the farthest a joint gets from rest in the code\'s '
                              '100 s episode). A state outside is dropped (out_of_range); '
                              'at most 1e6.'),
    'keep_checkpoints': (str, 'last', "Per-episode checkpoints kept as checkpoints/<k>.npz (the "
                         "agent before episode k, for offline replay: idrrl-offline): 'last' "
                         "none (only checkpoint.npz), 'all', or the N newest (a string: '3')."),
}

_UNIT_RANGE_FIELDS = ('alpha', 'gamma', 'epsilon', 'convergence_threshold')
_NON_NEGATIVE_INT_FIELDS = ('seed', 'demo_episodes', 'max_episodes')
_INT_MAX = 2**62
WARN_PERIOD_S = 5.0
COMMAND_RETRY_PERIOD_S = 0.05
# At a normal end, how long the node waits for its commands to be acknowledged (KEEP_ALL: a
# recorder that lags behind would otherwise lose the last ones).
COMMAND_ACK_TIMEOUT_S = 10.0
STATE_SOURCES = ('step', 'topics')
# How often a node that has taken no state yet checks that its state source has a publisher.
SOURCE_CHECK_S = 5.0
# Exit status of a start refused for its settings (as arm_sim's): a bad or unknown parameter.


# --- parameters ------------------------------------------------------------------------------

def _with_arm_tiles(spec: ParamSpec) -> ParamSpec:
    """``spec`` with the arm's tile coding default (:data:`ARM_TILE_DEFAULTS`) if it has one."""
    for suffix, value in ARM_TILE_DEFAULTS.items():
        if spec.name == f'q.{suffix}' or spec.name.endswith(f'.q.{suffix}'):
            spec = dataclasses.replace(spec, default=value)
    return spec


def _with_range(spec: ParamSpec) -> ParamSpec:
    """``spec`` with the range its name's last part implies: [0, 1] for a rate (a float), >= 0
    for a count (an int)."""
    leaf = spec.name.rsplit('.', 1)[-1]
    if spec.ptype is float and leaf in _UNIT_RANGE_FIELDS:
        return dataclasses.replace(spec, range=(0.0, 1.0))
    if spec.ptype is int and leaf in _NON_NEGATIVE_INT_FIELDS:
        return dataclasses.replace(spec, range=(0, _INT_MAX))
    return spec


def parameter_specs() -> tuple[ParamSpec, ...]:
    """Every ROS parameter, read-only: the config fields first (OnlineConfig's, with the arm's
    tile coding defaults; FeedbackConfig's under ``feedback.``), then :data:`NODE_PARAMETERS`."""
    return tuple(_with_range(spec) for spec in (
        *(_with_arm_tiles(spec) for spec in specs_from_dataclass(OnlineConfig)),
        *specs_from_dataclass(FeedbackConfig, prefix='feedback.'),
        *(ParamSpec(name, ptype, default, description=help_text)
          for name, (ptype, default, help_text) in NODE_PARAMETERS.items())))


def parameter_table() -> dict[str, tuple[type, Any, str]]:
    """Every ROS parameter: dotted name -> (type, default, help); config fields first."""
    return {spec.name: (spec.ptype, spec.default, spec.description)
            for spec in parameter_specs()}


# A value rclpy refuses is a ConfigError naming the parameter, with the decimal-point hint for
# a double given another type or a value out of its range.
_invalid_parameter = functools.partial(invalid_parameter, hint_out_of_range=True)


# --- the node -------------------------------------------------------------------------------

class LearnerNode(Node):
    """See the module docstring. Raises IdrrlError / ParameterException on bad settings."""

    def __init__(self, *, context: Context | None = None,
                 parameter_overrides: list[Parameter] | None = None) -> None:
        super().__init__(NODE_NAME, context=context, parameter_overrides=parameter_overrides)
        self.drops: Counter[str] = Counter()
        self.commands_sent = 0
        self.publish_retries = 0
        self.done = Future()
        self._last_warn: dict[str, float] = {}
        self._drops_logged: Counter[str] = Counter()
        self._finished = False
        self._sim_episode: int | None = None
        self._pending_cmd: Any = None
        self.learner: OnlineLearner | None = None
        self.feedback: LiveFeedback | None = None
        self.feedback_installed: Ready | None = None
        # (arrival -> ready, arrival -> first shaped step) in ns, per snapshot swapped in.
        self.feedback_latencies_ns: list[tuple[int, int]] = []
        self._fb_first: Ready | None = None
        try:
            self._setup()
        except BaseException:
            if self.learner is not None:
                with contextlib.suppress(OSError, IdrrlError):
                    self.learner.close()
            if self.feedback is not None:
                self.feedback.close()
            super().destroy_node()
            raise

    # setup

    def _setup(self) -> None:
        specs = {spec.name: spec for spec in parameter_specs()}
        # A misspelt name (-p algoo:=q, a typo in a params file) is an error, not ignored.
        values = declare_all(self, specs.values(), error=_invalid_parameter)
        # The config fields as given and their defaults (the arm's tile coding), Python form.
        requested = {key: values[key] for key in flat_fields(OnlineConfig)}
        defaults = {key: specs[key].default for key in requested}
        self.max_episodes = int(values['max_episodes'])
        self.shutdown_when_done = bool(values['shutdown_when_done'])
        self.command_subscribers = int(values['command_subscribers'])
        self.executor_kind = check_executor(values['executor'])
        self.state_source = str(values['state_source'])
        if self.state_source not in STATE_SOURCES:
            msg = (f'state_source = {self.state_source!r} is invalid: expected one of '
                   f'{list(STATE_SOURCES)}')
            raise ConfigError(msg)
        if self.max_episodes < 0:
            msg = f'max_episodes = {self.max_episodes} is invalid: expected >= 0 (0: unlimited)'
            raise ConfigError(msg)
        if self.command_subscribers < 1:
            msg = (f'command_subscribers = {self.command_subscribers} is invalid: expected >= 1 '
                   '(the simulator)')
            raise ConfigError(msg)
        self.checkpoint_every = int(values['checkpoint_every'])
        self.eval_every = int(values['eval.every'])
        self.eval_limit_s = float(values['eval.limit_s'])
        self.stop_when_balanced = bool(values['eval.stop_when_balanced'])
        if self.checkpoint_every < 1:
            msg = f'checkpoint_every = {self.checkpoint_every} is invalid: expected >= 1'
            raise ConfigError(msg)
        if self.eval_every < 0:
            msg = f'eval.every = {self.eval_every} is invalid: expected >= 0 (0: never)'
            raise ConfigError(msg)
        if not (math.isfinite(self.eval_limit_s) and self.eval_limit_s > 0):
            msg = f'eval.limit_s = {self.eval_limit_s} is invalid: expected seconds > 0'
            raise ConfigError(msg)
        if self.stop_when_balanced and not self.eval_every:
            msg = 'eval.stop_when_balanced needs eval.every > 0 (evaluations to stop at)'
            raise ConfigError(msg)
        self.give_up_after = int(values['eval.give_up_after'])
        if self.give_up_after < 0:
            msg = f'eval.give_up_after = {self.give_up_after} is invalid: expected >= 0 (0: never)'
            raise ConfigError(msg)
        if self.give_up_after and not self.eval_every:
            msg = 'eval.give_up_after needs eval.every > 0 (evaluations to count)'
            raise ConfigError(msg)
        # Starts that balanced at each evaluation of this run, oldest first (a resumed run
        # reads its earlier ones from evaluations.csv once its run directory is open).
        self._balanced_counts: list[int] | None = None
        self.task = self._read_task(values)
        spec = self.task.spec
        code_joint_rad = float(values['bounds.code_joint_rad'])
        if not (math.isfinite(code_joint_rad) and 0.0 < code_joint_rad <= MAX_CODE_JOINT_RAD):
            msg = (f'bounds.code_joint_rad = {code_joint_rad!r} is invalid: expected rad in '
                   f'(0, {MAX_CODE_JOINT_RAD:g}]')
            raise ConfigError(msg)
        self.ranges = state_ranges(self.task.name, self.task.layout,
                                   code_joint_rad=code_joint_rad)
        runs_root = Path(str(values['runs_root'])).expanduser()
        run_id = str(values['run_id'])
        keep = str(values['keep_checkpoints'])
        log = self.get_logger()
        if values['resume']:
            if not run_id:
                msg = 'resume needs run_id: the name of the run directory to continue'
                raise ConfigError(msg)
            run_dir = RunDirectory.of(runs_root, run_id, keep_checkpoints=keep)
            # Checked before resuming: a refused resume changes no file of the run.
            conflicts = config_conflicts(OnlineLearner.saved_config(run_dir), requested,
                                         defaults)
            if conflicts:
                msg = f'cannot resume {run_dir.path} with other settings: ' + '; '.join(conflicts)
                raise ConfigError(msg)
            # The temporary files of saves a crash interrupted (never the committed files).
            stale = remove_stale_temps(run_dir.path) + remove_stale_temps(run_dir.checkpoints_dir)
            if stale:
                log.info(f'removed {len(stale)} stale temporary file(s) of interrupted saves: '
                         f'{", ".join(p.name for p in stale)}')
            self.learner = OnlineLearner.resume(run_dir, expected_spec=spec)
            log.info(f'resumed run {run_dir.path} at episode {self.learner.episodes_done} '
                     f'(segment {self.learner.segment}, phase {self.learner.phase}, '
                     f'd={self.learner.current_dim})')
            if self.learner.orphan_rows:
                log.warning(f'{self.learner.orphan_rows} CSV row(s) follow the last checkpoint '
                            '(a crash before their commit); those episodes run again')
        else:
            config = config_from_parameters(requested, defaults)
            run_dir = RunDirectory.of(runs_root, run_id or new_run_id(), keep_checkpoints=keep)
            demos = None
            if values['demo_file'] and config.needs_demonstrations:
                demos = Demonstrations.load(str(values['demo_file']))
                self._check_demo_ranges(demos, str(values['demo_file']))
            elif values['demo_file']:
                log.warning(f"algo 'q' needs no demonstrations: ignoring {values['demo_file']}")
            self.learner = OnlineLearner(spec, config, run_dir, demonstrations=demos)
            source = (f'demonstrations from {values["demo_file"]}' if demos is not None else
                      f'{config.demo_episodes} Q-learning demonstration episodes first'
                      if config.needs_demonstrations else 'no demonstrations')
            log.info(f'new run {run_dir.path}: task {self.task.name} ({spec.n_states} state '
                     f'variables, {spec.n_actions} actions), algo {config.algo}, reducer '
                     f'{config.reducer}, {source}, seed {config.seed}')
        self.learner.checkpoint_every = self.checkpoint_every
        self.learner.background_checkpoints = bool(values['checkpoint_background'])
        interval = float(values['checkpoint_min_interval_s'])
        if not (math.isfinite(interval) and 0.0 <= interval <= 3600.0):
            msg = (f'checkpoint_min_interval_s = {interval} is invalid: expected seconds in '
                   '[0, 3600]')
            raise ConfigError(msg)
        self.learner.background_min_interval_s = interval
        # The compiled kernels load now, not at the first state (seconds the simulator waits).
        t_warm = time.perf_counter()
        self.learner.agent.warm_up()
        log.info(f'learner kernels ready in {time.perf_counter() - t_warm:.2f} s')
        topics = interfaces.TOPICS_BY_NAME
        layout = self.task.layout
        ranges = self.ranges
        if self.state_source == 'step':
            self._assembler = StepAssembler(
                ('step',), is_restart=lambda parts: parts['step'][1].status == (
                    interfaces.STATUS_START), on_drop=self._drop)
            decoder = StepDecoder()
            index = step_index(layout)
            step_type = interfaces.message_class(interfaces.STEP_TOPIC.type_name)
            self.create_subscription(step_type, interfaces.STEP,
                                     self._step_callback(decoder, layout, index, ranges),
                                     interfaces.qos_profile(interfaces.STEP_TOPIC.qos),
                                     raw=True)
        else:
            self._subscribe_topics(layout, ranges)
        self.states_taken = 0
        self._source_timer = self.create_timer(
            SOURCE_CHECK_S, self._check_source, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._cmd_type = interfaces.message_class(topics[interfaces.COMMANDS].type_name)
        # The task's commands serialized once: a publish hands the bytes to the rmw without
        # converting a message object each step.
        self._commands = [float64_multiarray_cdr(self.task.command(action))
                          for action in range(spec.n_actions)]
        self._cmd_pub = self.create_publisher(
            self._cmd_type, interfaces.COMMANDS,
            interfaces.qos_profile(interfaces.COMMAND_QOS))
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension
        self._episode_msg = (Float64MultiArray, MultiArrayDimension)
        self._episode_pub = self.create_publisher(Float64MultiArray, EPISODE_TOPIC, 100)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(COMMAND_RETRY_PERIOD_S, self._retry_command, clock=steady)
        if values['feedback.enabled']:
            self._setup_feedback(values, spec, run_dir.run_id)
        if self.max_episodes and self.learner.episodes_done >= self.max_episodes:
            self._finish_run(self.learner)

    def _check_demo_ranges(self, demos: Demonstrations, path: str) -> None:
        """ConfigError unless every demonstration state is within the fields' plausible
        ranges (a reducer fitted on anything else would not describe the arm)."""
        states = np.asarray(demos.states)
        low, high = self.ranges.low, self.ranges.high
        if states.shape[1] != low.shape[0]:
            return  # the learner refuses the width itself, with its own message
        outside = (states < low) | (states > high)
        if outside.any():
            row, col = (int(i) for i in np.argwhere(outside)[0])
            msg = (f'demo_file {path}: state {row} has {self.ranges.names[col]} = '
                   f'{float(states[row, col])!r} outside its plausible range [{low[col]:g}, '
                   f'{high[col]:g}] ({int(outside.any(axis=1).sum())} of {len(states)} states '
                   'are outside); refusing to fit the reducer on them')
            raise ConfigError(msg)

    @staticmethod
    def _read_task(values: dict[str, Any]) -> ArmTask:
        name = str(values['task'])
        if name not in TASKS:
            msg = f'task = {name!r} is invalid: expected one of {TASKS} (the simulator\'s task)'
            raise ConfigError(msg)
        return arm_task(name, noop=bool(values['noop']))

    def _setup_feedback(self, values: dict[str, Any], spec: Any, run_id: str) -> None:
        config = from_flat_dict(FeedbackConfig, {
            key[len('feedback.'):]: values[key] for key in values
            if key.startswith('feedback.') and key[len('feedback.'):] in flat_fields(
                FeedbackConfig)})
        runs = [r.strip() for r in str(values['feedback.runs']).split(',') if r.strip()]
        runs = runs or [run_id]
        bags_root = Path(str(values['feedback.bags_root'])).expanduser()
        log = self.get_logger()

        def to_log(level: str, text: str) -> None:
            # One call site per severity: rclpy refuses a second severity at the same line.
            if level == 'warning':
                log.warning(text)
            else:
                log.info(text)

        bag_source: list[Any] = []

        def source(run: str, episode: int) -> Any:
            # Built on first use, in the worker: importing the bag readers (rosbags) costs
            # ~0.2 s that the node's start need not wait for.
            if not bag_source:
                from idrrl_learner.feedback_bags import ArmDecoder, BagEpisodeSource

                bag_source.append(BagEpisodeSource(bags_root, ArmDecoder(self.task)))
            return bag_source[0](run, episode)

        self.feedback = LiveFeedback(spec, config, source, runs=runs, log=to_log)
        def on_annotations(msg: Any) -> None:
            # Only queues the text: parsing and bag reading are the worker's.
            if self.feedback:
                self.feedback.offer(msg.data)

        self.create_subscription(interfaces.message_class('std_msgs/msg/String'),
                                 ANNOTATION_TOPIC, on_annotations, annotation_qos_profile())
        self.feedback.load_run_files(bags_root)
        log.info(f'human feedback on ({config.integration}, {config.target}, weight '
                 f'{config.shaping_weight:g}, width {config.width:g}): annotations of runs '
                 f'{runs} over the bags in {bags_root}, from {ANNOTATION_TOPIC} and '
                 'annotations.json')

    def _install_feedback(self, learner: OnlineLearner) -> None:
        """Swap in a new H made by the worker (the effect starts at this step)."""
        ready = self.feedback.take_ready() if self.feedback is not None else None
        if ready is None:
            return
        config = ready.feedback.config
        if config.integration in SHAPING_INTEGRATIONS:
            learner.shaping = ShapedReward(ready.feedback).one if ready.samples else None
        else:
            n = apply_direct_updates(learner.agent, ready.feedback)
            self.get_logger().info(f'feedback: {n} direct Q updates applied')
        learner.feedback_samples = ready.samples
        self.feedback_installed = ready
        self._fb_first = ready

    def _note_first_shaped_step(self) -> None:
        ready, self._fb_first = self._fb_first, None
        if ready is None:
            return
        now = time.monotonic_ns()
        pair = (ready.ready_ns - ready.arrival_ns, now - ready.arrival_ns)
        self.feedback_latencies_ns.append(pair)
        self.get_logger().info(
            f'feedback revision {ready.report.revision} of run {ready.report.run_id!r} in effect:'
            f' {ready.annotations} annotations, {ready.samples} samples; bags read and H '
            f'rebuilt {pair[0] * 1e-6:.1f} ms after arrival, first shaped step '
            f'{pair[1] * 1e-6:.1f} ms after arrival')

    # validation and counting

    def _drop(self, reason: str, count: int, detail: str) -> None:
        self.drops[reason] += count
        now = time.monotonic()
        if now - self._last_warn.get(reason, -math.inf) >= WARN_PERIOD_S:
            self._last_warn[reason] = now
            self.get_logger().warning(
                f'dropped {count} message(s), {reason}: {detail} ({self.drops[reason]} so far;'
                f' next warning for {reason!r} in {WARN_PERIOD_S:g} s at the earliest)')

    def _check_source(self) -> str | None:
        """Until the first state: say so when the chosen source has no publisher but the other
        has (a simulator or robot without /arm/step, or one that publishes only it); returns
        the warning."""
        if self.states_taken:
            self._source_timer.cancel()
            return None
        step = self.count_publishers(interfaces.STEP)
        topics = self.count_publishers(interfaces.JOINT_STATES)
        text = None
        if self.state_source == 'step' and not step and topics:
            text = (f'no state yet: nothing publishes {interfaces.STEP}, but {topics} node(s) '
                    f'publish {interfaces.JOINT_STATES}: set state_source:=topics to learn '
                    'from the three state topics')
        elif self.state_source == 'topics' and not topics and step:
            text = (f'no state yet: nothing publishes {interfaces.JOINT_STATES}, but {step} '
                    f'node(s) publish {interfaces.STEP}: set state_source:=step')
        if text is not None:
            self.get_logger().warning(text, throttle_duration_sec=30.0)
        return text

    def _subscribe_topics(self, layout: Any, ranges: Any) -> None:
        """state_source 'topics': the three state topics, assembled by stamp."""
        qos = interfaces.qos_profile(interfaces.STATE_QOS)
        topics = interfaces.TOPICS_BY_NAME
        self._assembler = StepAssembler(
            ('joints', 'ball', 'reward'),
            is_restart=lambda parts: parts['reward'].status == interfaces.STATUS_START,
            on_drop=self._drop)

        def joints(msg: Any) -> np.ndarray:
            return parse_joint_state(msg, layout, ranges)

        def ball(msg: Any) -> np.ndarray:
            return parse_ball(msg, layout, ranges)

        for topic, part, parse in ((interfaces.JOINT_STATES, 'joints', joints),
                                   (interfaces.BALL_ODOM, 'ball', ball),
                                   (interfaces.REWARD, 'reward', parse_reward)):
            self.create_subscription(interfaces.message_class(topics[topic].type_name), topic,
                                     self._callback(part, parse), qos)

    def _step_callback(self, decoder: StepDecoder, layout: Any, index: Sequence[int],
                       ranges: Any) -> Callable[[bytes], None]:
        def on_step(raw: bytes) -> None:
            try:
                stamp, state, part = parse_step(decoder.decode(raw), layout, index, ranges)
            except Rejected as rej:
                self._drop(rej.reason, 1, f'step: {rej.detail}')
                return
            except (TypeError, ValueError, OverflowError) as err:
                self._drop('malformed', 1, f'step: {err}')
                return
            step = self._assembler.add('step', stamp, (state, part))
            if step is not None:
                self._on_state(stamp, state, part)
        return on_step

    def _callback(self, part: str, parse: Callable[[Any], Any]) -> Callable[[Any], None]:
        def on_message(msg: Any) -> None:
            try:
                stamp = stamp_ns(msg.header)
                payload = parse(msg)
            except Rejected as rej:
                self._drop(rej.reason, 1, f'{part}: {rej.detail}')
                return
            except (AttributeError, TypeError, ValueError, OverflowError) as err:
                self._drop('malformed', 1, f'{part}: {err}')
                return
            step = self._assembler.add(part, stamp, payload)
            if step is not None:
                parts = step[1]
                self._on_state(stamp, np.concatenate([parts['joints'], parts['ball']]),
                               parts['reward'])
        return on_message

    # acting

    def _on_state(self, stamp: int, state: np.ndarray, rew: RewardPart) -> None:
        self.states_taken += 1
        learner = self.learner
        if learner is None or self._finished:
            return
        if self.feedback is not None and self.feedback.has_ready:
            self._install_feedback(learner)
        status = rew.status
        log = self.get_logger()
        try:
            if status == interfaces.STATUS_START or (
                    learner.in_episode and rew.episode != self._sim_episode):
                if learner.in_episode:
                    rec = learner.abort_episode()
                    if rec is not None:
                        log.info(f'episode {rec.episode} aborted after {rec.steps} steps: '
                                 f'the simulator started episode {rew.episode}')
                        self._after_episode(learner)
                        if self._finished:
                            return
                if status in (interfaces.STATUS_START, interfaces.STATUS_RUNNING):
                    self._start(learner, state, stamp, rew.episode,
                                joined=status != interfaces.STATUS_START)
                return
            if not learner.in_episode:
                if status == interfaces.STATUS_RUNNING:
                    self._start(learner, state, stamp, rew.episode, joined=True)
                else:
                    self._drop('no_episode', 3, f'status {status} with no episode running')
                return
            action = learner.step(rew.reward, state, status == interfaces.STATUS_TERMINATED,
                                  status == interfaces.STATUS_TRUNCATED, stamp_ns=stamp)
            if self._fb_first is not None:
                self._note_first_shaped_step()
        except IdrrlError as err:
            log.error(f'learner: {err}')
            if learner.in_episode:
                return
            action = None
        if action is None:
            self._after_episode(learner)
        else:
            self._publish(action)

    def _start(self, learner: OnlineLearner, state: np.ndarray, stamp: int, episode: int, *,
               joined: bool) -> None:
        if joined:
            self.get_logger().info(f'joining simulator episode {episode} at the first state seen')
        self._sim_episode = episode
        self._publish(learner.start_episode(state, stamp_ns=stamp, source_episode=episode))

    def _publish(self, action: int) -> None:
        msg = self._commands[action]
        if self._cmd_pub.get_subscription_count() < self.command_subscribers:
            # Not everyone listens yet (discovery): a volatile publish would be lost and the
            # lockstep simulator would wait for it forever (or a recorder miss it). Sent by
            # _retry_command once matched.
            self._pending_cmd = msg
            return
        self._pending_cmd = None
        self._send(msg)

    def _send(self, msg: Any) -> None:
        # KEEP_ALL: a subscriber far behind (a loaded recorder) makes this wait, never drop.
        self.publish_retries += publish_reliably(self._cmd_pub, msg, self.context,
                                                 self._on_blocked)
        self.commands_sent += 1

    def _publish_episode(self, learner: OnlineLearner, rec: Any) -> None:
        """The episode's numbers on /learner/episode (EPISODE_FIELDS order)."""
        array, dim = self._episode_msg
        q_cfg = getattr(learner.agent, 'q_cfg', None)
        epsilon = float(q_cfg.epsilon) if q_cfg is not None else math.nan
        shaped = rec.episode_return if rec.shaped_return is None else rec.shaped_return
        msg = array(data=[float(rec.episode), float(rec.episode_return), float(rec.steps),
                          float(rec.dim), epsilon, float(shaped), float(rec.feedback_samples)])
        msg.layout.dim = [dim(label=','.join(EPISODE_FIELDS), size=len(EPISODE_FIELDS),
                              stride=len(EPISODE_FIELDS))]
        self._episode_pub.publish(msg)

    def _on_blocked(self, attempts: int, blocked_s: float) -> None:
        self.get_logger().warning(
            f'a command subscriber is {blocked_s:.1f} s behind: the command waited for its '
            f'acknowledgements {attempts} time(s) (KEEP_ALL)', throttle_duration_sec=5.0)

    def _retry_command(self) -> None:
        if (self._pending_cmd is not None
                and self._cmd_pub.get_subscription_count() >= self.command_subscribers):
            msg, self._pending_cmd = self._pending_cmd, None
            self._send(msg)

    def _after_episode(self, learner: OnlineLearner) -> None:
        rec = learner.last_record
        if rec is None:
            return
        self._publish_episode(learner, rec)
        parts = [f'episode {rec.episode} ({rec.phase}, {rec.algo}): return '
                 f'{rec.episode_return:g}, {rec.steps} steps, d={rec.dim}, unchanged '
                 f'{rec.unchanged_fraction:.2f}, {rec.reason}']
        if rec.phase != learner.phase:
            parts.append(f'demonstrations done ({learner.demo_states} states): '
                         f'{learner.config.algo} starts in d={learner.current_dim}')
        elif learner.current_dim != rec.dim:
            parts.append(f'moving to d={learner.current_dim}')
        if self.feedback_installed is not None:
            fb = self.feedback_installed
            rej = dict(sorted(fb.rejected.items())) or 'none'
            parts.append(f'shaped return {rec.shaped_return:g}; feedback held: '
                         f'{fb.annotations} annotations, {fb.samples} samples, rejected {rej}')
        new_drops = self.drops - self._drops_logged
        if new_drops:
            parts.append(f'dropped since the last episode: {dict(sorted(new_drops.items()))}')
            self._drops_logged = self.drops.copy()
        self.get_logger().info('; '.join(parts))
        if (self.eval_every and learner.phase == PHASE_LEARN
                and learner.episodes_done % self.eval_every == 0):
            balanced = self._evaluate(learner)
            if balanced and self.stop_when_balanced:
                self._finish_run(learner, f'every start balances {self.eval_limit_s:g} s')
                return
            if not balanced and self._giving_up(learner):
                self._finish_run(learner, f'no better greedy policy in {self.give_up_after} '
                                 f'evaluations (best: {max(self._balanced_counts or [0])} '
                                 'starts balance)')
                return
        if self.max_episodes and learner.episodes_done >= self.max_episodes:
            self._finish_run(learner)

    def _evaluate(self, learner: OnlineLearner) -> bool:
        """Checkpoint, run the greedy policy from the task's fixed starts, append a row to
        evaluations.csv; True when every start balanced the limit."""
        from idrrl_learner.evaluate import append_evaluation, evaluate_agent

        log = self.get_logger()
        try:
            if learner.unsaved and learner.run_dir is not None:
                learner.checkpoint()   # the evaluated policy is the checkpoint on disk
                learner.flush()
            results = evaluate_agent(learner.agent, limit_s=self.eval_limit_s,
                                     accel_rad_s2=self.task.accel_rad_s2,
                                     seed=learner.episodes_done)
            if learner.run_dir is not None:
                append_evaluation(learner.run_dir.path / 'evaluations.csv',
                                  learner.episodes_done, learner.current_dim, results)
        except (OSError, IdrrlError) as err:
            log.error(f'evaluation after episode {learner.episodes_done} failed: {err}')
            return False
        at_limit = sum(r.reached_limit for r in results)
        self._counts_so_far(learner).append(at_limit)
        times = ', '.join(f'{r.name} {r.seconds:.2f}' for r in results)
        log.info(f'greedy evaluation after {learner.episodes_done} episodes: {times} s; '
                 f'{at_limit} of {len(results)} starts balance {self.eval_limit_s:g} s')
        return at_limit == len(results)

    def _counts_so_far(self, learner: OnlineLearner) -> list[int]:
        """The balanced-start counts of this run's evaluations before the current one."""
        if self._balanced_counts is None:
            self._balanced_counts = []
            path = None if learner.run_dir is None else learner.run_dir.path / 'evaluations.csv'
            if path is not None and path.is_file() and path.stat().st_size:
                from idrrl_learner.evaluate import read_evaluations

                past = read_evaluations(path)
                # (the row just appended for this evaluation is not in the past)
                keep = past['episode'] < learner.episodes_done
                self._balanced_counts = [int(n) for n in past['reached'][keep].sum(axis=1)]
        return self._balanced_counts

    def _giving_up(self, learner: OnlineLearner) -> bool:
        from idrrl_learner.evaluate import evaluations_without_progress

        return bool(self.give_up_after) and evaluations_without_progress(
            self._counts_so_far(learner)) >= self.give_up_after

    def _finish_run(self, learner: OnlineLearner, reason: str = '') -> None:
        self._finished = True
        what = 'shutting down' if self.shutdown_when_done else 'staying up without acting'
        why = reason or f'reached max_episodes = {self.max_episodes}'
        self.get_logger().info(f'{why} ({learner.episodes_done} episodes done): {what}')
        if self.shutdown_when_done:
            notify(STOPPING)  # to idrrl-bringup (idrrl_common.readiness): do not signal it
        if self.shutdown_when_done and not self.done.done():
            self.done.set_result(True)

    # lifecycle

    def stop_after(self, duration_s: float) -> Future:
        """Complete :attr:`done` after ``duration_s`` s of wall time (steady clock)."""
        def _expire() -> None:
            timer.cancel()
            self.get_logger().info(f'--duration-s {duration_s:g} elapsed, shutting down')
            if not self.done.done():
                self.done.set_result(True)

        timer = self.create_timer(duration_s, _expire,
                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
        return self.done

    def destroy_node(self) -> None:
        learner, self.learner = self.learner, None
        if learner is not None:
            log = self.get_logger()
            if learner.in_episode:
                log.info(f'episode {learner.episodes_done} was running: discarded (the '
                         'checkpoint holds the completed episodes)')
            if learner.unsaved:
                try:
                    learner.checkpoint()
                except (OSError, IdrrlError) as err:
                    log.error(f'final checkpoint failed: {err}')
            try:
                learner.close()  # waits for a background checkpoint in flight
            except (OSError, IdrrlError) as err:
                log.error(f'final checkpoint failed: {err}')
            if self.feedback is not None:
                self.feedback.close()
                fb_drops = dict(sorted(self.feedback.drops.items())) or 'none'
                log.info(f'feedback: {self.feedback.applied} snapshot(s) applied; dropped '
                         f'snapshots: {fb_drops}')
            summary = dict(sorted(self.drops.items())) or 'none'
            where = learner.run_dir.path if learner.run_dir is not None else '(no run directory)'
            log.info(f'{learner.episodes_done} episodes in {where}; dropped messages: {summary}')
        super().destroy_node()


# --- command line ---------------------------------------------------------------------------


def _parameters_epilog() -> str:
    lines = ['ROS parameters (set with --ros-args -p NAME:=VALUE):']
    for spec in parameter_specs():
        shown = 'NaN' if spec.default is None else repr(spec.default)
        lines.append(f'  {spec.name} ({ros_type_name(spec.ptype)}, default {shown})')
        lines.append(f'      {spec.description}')
    return '\n'.join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description=('Online IDRRL learner for the ball-balancing arm: subscribes to the '
                     "simulator's state topics, publishes acceleration commands, keeps a run "
                     'directory (episodes.csv, checkpoint.npz, learner.json). ROS arguments '
                     'go after --ros-args.'),
        epilog=_parameters_epilog())
    parser.add_argument('--duration-s', type=positive_seconds, default=None, metavar='SECONDS',
                        help='shut down after this many seconds of wall time (default: run '
                             'until interrupted or done)')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; ``argv`` excludes the program name (like argparse)."""
    def run(node: LearnerNode, _stop: Future | None) -> None:
        spin_node(node, node.executor_kind, node.done)
        if node.context.ok():  # a normal end: the recorder still gets the last commands
            wait_for_acks([node._cmd_pub], COMMAND_ACK_TIMEOUT_S)

    # rclpy's own signal handlers: an interrupted learner has nothing to drain (its last
    # checkpoint is committed per episode). A bad parameter value, or a run directory that
    # cannot be made or read (runs_root unwritable, ...): one line, no traceback.
    return run_node(NODE_NAME, argv, build_parser=build_parser, make_node=LearnerNode, run=run,
                    own_signals=False,
                    config_errors=(IdrrlError, ParameterException, OSError))


if __name__ == '__main__':
    sys.exit(main())
