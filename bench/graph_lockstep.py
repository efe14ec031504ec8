"""Closed-loop lockstep rate through DDS: simulator steps per second, sim -> learner -> sim.

One step is one round trip on the graph: the simulator publishes a state, the other side
receives it and answers with a command, the simulator receives the command and publishes the
next state. Measured, in one run on this machine and with the contract's QoS
(:mod:`idrrl_interfaces.arm`: states and commands reliable, volatile, KEEP_ALL):

* ``raw_pingpong`` (2 processes): bare rclpy nodes on the stock ``SingleThreadedExecutor``.
  State side: ONE UInt8MultiArray as large as a serialized JointState + Odometry +
  Vector3Stamped; command side: a Float64MultiArray of 4. The floor the issue compares
  against. ``raw_pingpong_events``: the same on rclpy's ``EventsExecutor``.
* ``raw_sim_topics`` (2): a bare node publishing the sim's four messages per step (/clock,
  /joint_states, /ball/odom, /reward, filled like the sim's) without physics, against the
  responder below: the contract's three delivered messages per step (instead of one of the
  same bytes) without the simulator's work: the baseline with the same number of messages
  per round trip. ``raw_sim_topics_events``: the same on the EventsExecutor.
* ``responder`` (2): the real ``arm_sim`` node (``python -m arm_sim.node``, lockstep, its
  default executor: events) against a minimal responder (EventsExecutor) that assembles the
  three state topics by stamp and answers each new stamp with a valid command (none for a
  terminal/truncated state). Sim + DDS cost: the headline. ``responder_single``: both on the
  SingleThreadedExecutor (``executor:=single``), what the nodes ran before.
* ``responder_no_clock`` (2): ``responder`` with the sim's ``publish_clock:=false``. Nothing
  in these configs subscribes to /clock (neither the responder nor the learner node does), so
  a /clock publication is only serialized, never delivered.
* ``learner`` (2): the real ``arm_sim`` node against the real ``LearnerNode`` (IDRRL with the
  learner section of the shipped ``bringup.yaml``: 2 demonstration episodes, 2^14-row tile
  tables, a checkpoint after every episode, as a training run does), both on their default
  EventsExecutor; ``learner_single``: both on the SingleThreadedExecutor.
* ``responder_inproc`` (1): ``ArmSimNode`` and the responder in one process, one context, one
  EventsExecutor.

The rate is counted on the command side over a window that starts ``warmup`` after the first
state: steps in the window / window time. The headline is ``responder`` (separate processes,
the real deployment) against ``raw_pingpong`` (the issue's baseline) and against the baselines
on the same executor and with the same number of messages (``*_x_raw_same_executor``,
``*_x_raw_sim_topics``); ``learner`` adds the IDRRL learner's work. ``--profile DIR`` writes
a cProfile of every child process (``DIR/<config>-<round>-<side>.prof``). Also reported: the
per-step time p50/p99 and the CPU time per step of each process (``/proc/<pid>/stat``, 10 ms
ticks; less sensitive to the background load of this 2-core machine than the rates), and
``median_step_rate``, 1e6 / the median step time in us: the rate if every step took the median
time, what the loop does when a background job does not take the core away. With
``--rounds`` > 1 (default 4 rounds of 6 s) the configs are interleaved round by round;
reported are the median rate and, for the ratios to a baseline, the median over rounds of the
ratio within each round (the background load drifts between rounds more than within one).

Targets: ``responder`` >= 50 % of ``raw_pingpong``, and >= 20x real time (2000 steps/s; one
step is 10 ms of sim time) if the raw rate allows it.

DDS stays on loopback: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the caller set the
variable, and its own domain (``--domain-id``, default 61). Prints one JSON line at the end.
``--quick`` shortens the measurement (one round of 3 s per config, about two minutes);
``--only`` / ``--skip`` choose configs.

``recorder_throughput.py`` imports :class:`Responder`, :class:`Meter`, :class:`Child` and
:func:`ros_environment` from here.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import selectors
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import rclpy
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

from arm_sim.physics import JOINT_NAMES, N_ACTIONS
from arm_sim.sim_core import action_to_command
from idrrl_common.runtime import make_executor, publish_reliably
from idrrl_interfaces import arm as interfaces

DEFAULT_DOMAIN_ID = 61
DISCOVERY_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
STEP_S = 0.01  # sim time of one step: steps/s / 100 = times real time
TARGET_X_RAW = 0.5
TARGET_X_REALTIME = 20.0
RAW_STATE_TOPIC = '/bench/state'
# The raw server re-sends its latest state after this long without a command, like the sim's
# lockstep_republish_s (set to the same value for the sim): it starts the loop once the
# command side has discovered the state side, and it never fires in a running loop.
REPUBLISH_S = 0.2
FIRST_STATE_TIMEOUT_S = 30.0
RESULT_PREFIX = 'RESULT '
CONFIGS = ('raw_pingpong', 'raw_pingpong_events', 'raw_sim_topics', 'raw_sim_topics_events',
           'responder_single', 'responder', 'responder_no_clock', 'responder_step', 'learner',
           'learner_topics', 'learner_single',
           'responder_inproc')
EXECUTOR_KINDS = ('single', 'events')


def ros_environment(domain_id: int) -> dict[str, str]:
    """Loopback-only discovery (unless the caller chose) and ``domain_id``, here and for children.

    Call before ``rclpy.init``: the rmw reads both variables when a context starts.
    """
    if os.environ.get(DISCOVERY_ENV, '') == '':
        os.environ[DISCOVERY_ENV] = 'LOCALHOST'
    elif os.environ[DISCOVERY_ENV] != 'LOCALHOST':
        print(f'warning: {DISCOVERY_ENV}={os.environ[DISCOVERY_ENV]} (set by you): DDS '
              'discovery may leave loopback', file=sys.stderr)
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    env = dict(os.environ)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def cpu_seconds(pid: int | None) -> float | None:
    """User + system CPU time of process ``pid`` (Linux /proc; None if unavailable)."""
    if pid is None:
        return None
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    # The command name (field 2) may hold spaces: split after its closing parenthesis.
    fields = text[text.rindex(')') + 2:].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def percentile(values: Sequence[float], q: float) -> float:
    if not values:
        return float('nan')
    ordered = sorted(values)
    k = (len(ordered) - 1) * q / 100.0
    lo = int(k)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


# --------------------------------------------------------------------------------------------
# The command side: counting steps
# --------------------------------------------------------------------------------------------

class Meter:
    """Counts steps over ``[first + warmup_s, first + warmup_s + measure_s)`` of wall time.

    :meth:`step` is called once per new simulator step; it returns False once the window has
    ended (the caller then stops answering, which stops the loop).
    """

    def __init__(self, warmup_s: float, measure_s: float, peer_pid: int | None = None) -> None:
        self.warmup_s = warmup_s
        self.measure_s = measure_s
        self.peer_pid = peer_pid
        self.first: float | None = None
        self.t_start = self.t_end = 0.0
        self.times: list[float] = []
        self.total_steps = 0
        self.done = False
        self.finished = Future()  # completed with the window: spinning can wait for it
        self._cpu0 = self._cpu1 = 0.0
        self._peer0: float | None = None
        self._peer1: float | None = None

    def step(self) -> bool:
        if self.done:
            return False
        now = time.perf_counter()
        self.total_steps += 1
        if self.first is None:
            self.first = now
            self.t_start = now + self.warmup_s
            self.t_end = self.t_start + self.measure_s
        if now < self.t_start:
            return True
        if now >= self.t_end:
            self._finish()
            return False
        if not self.times:
            self._cpu0 = time.process_time()
            self._peer0 = cpu_seconds(self.peer_pid)
        self.times.append(now)
        return True

    def check(self) -> None:
        """End the window on time even if the loop has stalled."""
        if not self.done and self.first is not None and time.perf_counter() >= self.t_end:
            self._finish()

    def _finish(self) -> None:
        self.done = True
        self.finished.set_result(True)
        self._cpu1 = time.process_time()
        self._peer1 = cpu_seconds(self.peer_pid)

    def result(self) -> dict[str, Any]:
        n = len(self.times)
        if n < 2:
            return {'error': f'only {n} steps in the measurement window', 'steps': n}
        span = self.times[-1] - self.times[0]
        periods_us = [(b - a) * 1e6 for a, b in zip(self.times, self.times[1:], strict=False)]
        out: dict[str, Any] = {
            'steps': n, 'window_s': round(span, 3), 'steps_per_s': (n - 1) / span,
            'step_p50_us': percentile(periods_us, 50), 'step_p99_us': percentile(periods_us, 99),
            'step_max_us': max(periods_us),
            # CPU over the window (the last reading is at the window's end, close enough).
            'cpu_us_per_step': (self._cpu1 - self._cpu0) / (n - 1) * 1e6,
        }
        if self._peer0 is not None and self._peer1 is not None:
            out['peer_cpu_us_per_step'] = (self._peer1 - self._peer0) / (n - 1) * 1e6
        return out


_ALL_PARTS = 1 | 2 | 4  # /joint_states, /ball/odom, /reward


def _stamp_ns(stamp: Any) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class Responder(Node):
    """Minimal lockstep learner stand-in: assemble a step by stamp, answer with a command.

    The three state topics of a step share ``header.stamp``; when all three of a stamp newer
    than the last answered one have arrived, that is one step (re-publications of an answered
    stamp are ignored). A running or start state gets one command, a random one of the 8
    actions (seeded); a terminal/truncated state gets none (the sim starts the next episode by
    itself). ``command_subscribers``: a complete stamp that comes while fewer subscriptions to
    the commands are matched (discovery is not symmetric: the state publisher may be matched
    before the command subscriber is) is left unanswered and not counted; the simulator
    re-publishes it after ``lockstep_republish_s``. A command published before the match
    would be lost, and the loop would wait for it for ever. 2 when a recorder must get every
    command too.
    """

    def __init__(self, meter: Meter, *, seed: int = 0, command_subscribers: int = 1,
                 accel_rad_s2: float = 0.5, source: str = 'topics') -> None:
        super().__init__('bench_responder')
        self.meter = meter
        self.commands_sent = 0
        self.duplicates = 0
        self._rng = random.Random(seed)
        self._commands = [Float64MultiArray(data=action_to_command(a, accel_rad_s2))
                          for a in range(N_ACTIONS)]
        self._need = command_subscribers
        self._held: Any = None
        self._parts: dict[int, int] = {}
        self._status: dict[int, int] = {}
        self._last = -1
        self._answer = (interfaces.STATUS_RUNNING, interfaces.STATUS_START)
        state_qos = interfaces.qos_profile(interfaces.STATE_QOS)
        if source == 'step':
            # /arm/step: the whole state in one message, taken as bytes (as the learner does).
            from idrrl_learner.arm_messages import StepDecoder

            decode = StepDecoder().decode

            def on_step(raw: bytes) -> None:
                data = decode(raw)
                stamp = int(data[0]) * 1_000_000_000 + int(data[1])
                self._part(stamp, 1, int(data[3]), parts=1)

            self.create_subscription(Float64MultiArray, interfaces.STEP, on_step, state_qos,
                                     raw=True)
        else:
            self.create_subscription(
                JointState, interfaces.JOINT_STATES,
                lambda m: self._part(_stamp_ns(m.header.stamp), 1), state_qos)
            self.create_subscription(
                Odometry, interfaces.BALL_ODOM,
                lambda m: self._part(_stamp_ns(m.header.stamp), 2), state_qos)
            self.create_subscription(
                Vector3Stamped, interfaces.REWARD,
                lambda m: self._part(_stamp_ns(m.header.stamp), 4, int(m.vector.y)), state_qos)
        self.pub = self.create_publisher(Float64MultiArray, interfaces.COMMANDS,
                                         interfaces.qos_profile(interfaces.COMMAND_QOS))
        self._matched = False

    def _part(self, stamp: int, bit: int, status: int | None = None,
              parts: int = _ALL_PARTS) -> None:
        if stamp <= self._last:
            self.duplicates += 1
            return
        if status is not None:
            self._status[stamp] = status
        # By part, not by count: a re-published state repeats parts of an unanswered stamp.
        mask = self._parts.get(stamp, 0) | bit
        if mask != parts:
            self._parts[stamp] = mask
            return
        self._parts.pop(stamp, None)
        status = self._status.pop(stamp)
        if self._parts:  # older incomplete stamps can never complete now
            self._parts = {s: k for s, k in self._parts.items() if s > stamp}
            self._status = {s: k for s, k in self._status.items() if s > stamp}
        if not self._matched:
            if self.pub.get_subscription_count() < self._need:
                return  # unanswered: the re-publication of this stamp comes back here
            self._matched = True  # once matched, every command goes out at once
        self._last = stamp
        if self.meter.step() and status in self._answer:
            # KEEP_ALL: waits (never drops) while a reliable subscriber is far behind.
            publish_reliably(self.pub, self._commands[self._rng.randrange(len(self._commands))],
                             self.context)
            self.commands_sent += 1


def spin_meter(executor: Any, meter: Meter) -> str | None:
    """Spin until the window has ended; an error text if no state came in time.

    As ``idrrl_common.runtime.spin_node``: spin_until_future_complete with a timeout (the only way
    the EventsExecutor of this rclpy returns), then the window's end is checked.
    """
    t0 = time.monotonic()
    while not meter.done:
        executor.spin_until_future_complete(meter.finished, timeout_sec=0.05)
        meter.check()
        if meter.first is None and time.monotonic() - t0 > FIRST_STATE_TIMEOUT_S:
            return f'no state within {FIRST_STATE_TIMEOUT_S:g} s'
    return None


def run_metered(meter: Meter, nodes: Sequence[Any],
                extras: Callable[[], dict[str, Any]] | None = None,
                executor_kind: str = 'single') -> int:
    """Spin ``nodes`` on one executor (``'single'`` or ``'events'``) until the meter's window
    ends, emit its result (plus ``extras()``), then destroy the nodes and shut rclpy down."""
    executor = make_executor(executor_kind)
    for n in nodes:
        executor.add_node(n)
    try:
        error = spin_meter(executor, meter)
        result = {'error': error} if error else meter.result()
        if extras is not None:
            result.update(extras())
        emit_result(result)
    finally:
        executor.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return 0


def emit_result(result: dict[str, Any]) -> None:
    print(RESULT_PREFIX + json.dumps(result), flush=True)


# --------------------------------------------------------------------------------------------
# Message sizes
# --------------------------------------------------------------------------------------------

def sim_messages() -> dict[str, Any]:
    """The four messages of one sim state, filled as ``arm_sim.node`` fills them."""
    js = JointState()
    js.header.frame_id = interfaces.BASE_FRAME
    js.name = list(JOINT_NAMES)
    js.position = [0.1] * len(JOINT_NAMES)
    js.velocity = [0.01] * len(JOINT_NAMES)
    od = Odometry()
    od.header.frame_id = interfaces.PLATE_FRAME
    od.child_frame_id = interfaces.BALL_FRAME
    od.pose.pose.orientation.w = 1.0
    rw = Vector3Stamped()
    rw.header.frame_id = interfaces.PLATE_FRAME
    rw.vector.y = float(interfaces.STATUS_RUNNING)
    rw.vector.z = 1.0
    return {interfaces.CLOCK: ClockMsg(), interfaces.JOINT_STATES: js,
            interfaces.BALL_ODOM: od, interfaces.REWARD: rw}


def message_sizes() -> dict[str, int]:
    """Serialized sizes (CDR with its 4-byte header) of the sim's messages and a command."""
    sizes = {k: len(serialize_message(m)) for k, m in sim_messages().items()}
    sizes[interfaces.COMMANDS] = len(serialize_message(
        Float64MultiArray(data=[0.5, 0.0, 0.0, 0.0])))
    return sizes


def raw_state_message(state_bytes: int) -> Any:
    """A UInt8MultiArray whose serialized size is ``state_bytes`` (layout.data_offset: seq)."""
    msg = UInt8MultiArray()
    overhead = len(serialize_message(msg))
    msg.data = bytes(max(state_bytes - overhead, 0))
    return msg


# --------------------------------------------------------------------------------------------
# Roles (child processes)
# --------------------------------------------------------------------------------------------

def role_raw_server(variant: str, state_bytes: int, executor_kind: str) -> int:
    """The state side of the raw loops: publish a state per command, nothing else."""
    from idrrl_common.runtime import spin_node

    rclpy.init()
    node = Node('bench_raw_server')
    state_qos = interfaces.qos_profile(interfaces.STATE_QOS)
    seq = 0
    if variant == 'one':
        msg = raw_state_message(state_bytes)
        pub = node.create_publisher(UInt8MultiArray, RAW_STATE_TOPIC, state_qos)

        def publish() -> None:
            msg.layout.data_offset = seq & 0xFFFFFFFF
            pub.publish(msg)
    else:
        msgs = sim_messages()
        pubs = []
        for topic, m in msgs.items():
            qos = interfaces.qos_profile(interfaces.TOPICS_BY_NAME[topic].qos)
            pubs.append((node.create_publisher(type(m), topic, qos), m))
        stamped = [m for t, m in msgs.items() if t != interfaces.CLOCK]
        clock_msg = msgs[interfaces.CLOCK]

        def publish() -> None:
            sec, nsec = divmod(seq * 10_000_000, 1_000_000_000)
            for m in stamped:
                m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            clock_msg.clock.sec, clock_msg.clock.nanosec = sec, nsec
            for p, m in pubs:  # /clock first, as the sim does
                p.publish(m)

    def on_command(cmd: Float64MultiArray) -> None:
        nonlocal seq
        if len(cmd.data) != 4:
            return
        seq += 1
        publish()
        timer.reset()

    node.create_subscription(Float64MultiArray, interfaces.COMMANDS, on_command,
                             interfaces.qos_profile(interfaces.COMMAND_QOS))
    timer = node.create_timer(REPUBLISH_S, publish, clock=Clock(clock_type=ClockType.STEADY_TIME))
    publish()
    try:
        spin_node(node, executor_kind)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def role_pong(args: argparse.Namespace) -> int:
    """The command side of ``raw_pingpong``: answer each new raw state with a command."""
    rclpy.init()
    meter = Meter(args.warmup_s, args.measure_s, args.peer_pid)
    node = Node('bench_pong')
    cmd = Float64MultiArray(data=[0.5, 0.0, 0.0, 0.0])
    pub = node.create_publisher(Float64MultiArray, interfaces.COMMANDS,
                                interfaces.qos_profile(interfaces.COMMAND_QOS))
    last = -1
    matched = False

    def on_state(msg: UInt8MultiArray) -> None:
        nonlocal last, matched
        seq = msg.layout.data_offset
        if seq <= last:
            return
        if not matched:
            if pub.get_subscription_count() < 1:
                return  # not matched yet: the server re-sends this state (see Responder)
            matched = True
        last = seq
        if meter.step():
            pub.publish(cmd)

    node.create_subscription(UInt8MultiArray, RAW_STATE_TOPIC, on_state,
                             interfaces.qos_profile(interfaces.STATE_QOS))
    return run_metered(meter, [node], executor_kind=args.executor)


def role_responder(args: argparse.Namespace) -> int:
    rclpy.init()
    meter = Meter(args.warmup_s, args.measure_s, args.peer_pid)
    node = Responder(meter, seed=args.seed, source=args.state_source)
    return run_metered(meter, [node], lambda: {'duplicates_ignored': node.duplicates},
                       executor_kind=args.executor)


def sim_parameters() -> list[tuple[str, Any]]:
    """The simulator's settings in every config: lockstep, defaults otherwise."""
    return [('mode', 'lockstep'), ('lockstep_republish_s', REPUBLISH_S), ('seed', 0)]


def sim_command(profile: str | None = None, **extra: Any) -> list[str]:
    """``python -m arm_sim.node`` with the bench's parameters; with ``profile`` (an output
    file) the same node main under this script's CPU-time cProfile (role ``sim``)."""
    if profile:
        cmd = [sys.executable, str(Path(__file__).resolve()), '--profile', profile,
               '--role', 'sim', '--ros-args']
    else:
        cmd = [sys.executable, '-m', 'arm_sim.node', '--ros-args']
    for name, value in [*sim_parameters(), *extra.items()]:
        cmd += ['-p', f'{name}:={value}']
    return cmd


def role_inproc(args: argparse.Namespace) -> int:
    """``ArmSimNode`` and the responder in one process on one executor."""
    from arm_sim.node import ArmSimNode

    rclpy.init()
    meter = Meter(args.warmup_s, args.measure_s)
    sim = ArmSimNode(parameter_overrides=[Parameter(n, value=v) for n, v in sim_parameters()])
    node = Responder(meter, seed=args.seed)
    return run_metered(meter, [sim, node], executor_kind=args.executor)


def role_learner(args: argparse.Namespace) -> int:
    """The real ``LearnerNode`` with the shipped bringup.yaml learner section, metered."""
    from idrrl_bringup.params_check import default_params_path
    from idrrl_learner.node import LearnerNode

    meter = Meter(args.warmup_s, args.measure_s, args.peer_pid)

    class MeteredLearner(LearnerNode):
        # The step assembler calls _on_state once per new complete stamp (duplicates are
        # dropped before): one call = one simulator step. Past the window it stops acting.
        def _on_state(self, stamp: int, state: Any, rew: Any) -> None:
            if meter.step():
                super()._on_state(stamp, state, rew)

    rclpy.init(args=['learner', '--ros-args', '--params-file', str(default_params_path())])
    node = MeteredLearner(parameter_overrides=[
        Parameter('runs_root', value=args.runs_root), Parameter('run_id', value=args.run_id),
        Parameter('max_episodes', value=0), Parameter('shutdown_when_done', value=False),
        Parameter('state_source', value=args.state_source)])

    def extras() -> dict[str, Any]:
        learner = node.learner
        found = {} if learner is None else {'episodes': learner.episodes_done,
                                             'phase': learner.phase}
        return {**found, 'drops': dict(node.drops)}

    return run_metered(meter, [node], extras, executor_kind=args.executor)


# --------------------------------------------------------------------------------------------
# The orchestrator
# --------------------------------------------------------------------------------------------

class Child:
    """A child process in its own session (a terminal Ctrl-C reaches only the orchestrator);
    stdout is captured for its RESULT line, stderr goes to a log file."""

    def __init__(self, name: str, cmd: list[str], env: dict[str, str], log_dir: Path) -> None:
        self.name = name
        self.log_path = log_dir / f'{name}.log'
        self._log = open(self.log_path, 'w')
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=self._log,
                                     text=True, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_result(self, timeout_s: float) -> dict[str, Any]:
        """Wait for the child to exit by itself; its RESULT (or an error)."""
        try:
            out, _ = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.stop()
            return {'error': f'{self.name} did not finish within {timeout_s:g} s'}
        finally:
            self._log.close()
        for line in reversed(out.splitlines()):
            if line.startswith(RESULT_PREFIX):
                return json.loads(line[len(RESULT_PREFIX):])
        return {'error': f'{self.name} exited {self.proc.returncode} without a result; see '
                         f'{self.log_path}: {self.tail()}'}

    def finish(self, timeout_s: float = 30.0) -> dict[str, Any]:
        """SIGINT (a node's clean shutdown), then its RESULT as :meth:`wait_result`."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.wait_result(timeout_s)

    def read_line(self, prefix: str, timeout_s: float) -> str | None:
        """Read stdout up to a line starting with ``prefix`` (None on EOF or timeout)."""
        assert self.proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + timeout_s
        try:
            while time.monotonic() < deadline:
                if not sel.select(timeout=max(deadline - time.monotonic(), 0.0)):
                    break
                line = self.proc.stdout.readline()
                if not line:
                    return None
                if line.startswith(prefix):
                    return line.rstrip('\n')
        finally:
            sel.close()
        return None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT (the nodes' clean shutdown), then SIGTERM, then SIGKILL; the exit code."""
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 5.0),
                            (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        if not self._log.closed:
            self._log.close()
        return self.proc.poll()

    def tail(self, n: int = 5) -> str:
        try:
            return ' | '.join(self.log_path.read_text().splitlines()[-n:])
        except OSError:
            return ''


def config_executor(name: str) -> str:
    """The executor both sides of a config spin: 'single' (the stock one) or 'events'."""
    return ('single' if name in ('raw_pingpong', 'raw_sim_topics', 'responder_single',
                                 'learner_single') else 'events')


def config_source(name: str) -> str:
    """Where the command side of a config takes its states: 'step' (/arm/step) or 'topics'."""
    return 'step' if name in ('responder_step', 'learner', 'learner_single') else 'topics'


def run_config(name: str, args: argparse.Namespace, env: dict[str, str], work: Path,
               state_bytes: int, round_no: int) -> dict[str, Any]:
    kind = config_executor(name)
    tag = f'{name}-{round_no}'
    prof_dir = Path(args.profile).resolve() if args.profile else None

    def me(side: str) -> list[str]:
        prof = ['--profile', str(prof_dir / f'{tag}-{side}.prof')] if prof_dir else []
        return [sys.executable, str(Path(__file__).resolve()), '--executor', kind, *prof]

    def sim(**extra: Any) -> list[str]:
        return sim_command(str(prof_dir / f'{tag}-sim.prof') if prof_dir else None,
                           executor=kind, **extra)

    timing = ['--warmup-s', str(args.warmup_s), '--measure-s', str(args.measure_s),
              '--seed', str(round_no)]
    raw_one = [*me('server'), '--role', 'raw-server', '--variant', 'one',
               '--state-bytes', str(state_bytes)]
    raw_sim = [*me('server'), '--role', 'raw-server', '--variant', 'sim']
    server_cmd: list[str] | None = {
        'raw_pingpong': raw_one, 'raw_pingpong_events': raw_one,
        'raw_sim_topics': raw_sim, 'raw_sim_topics_events': raw_sim,
        'responder': sim(), 'responder_single': sim(),
        'responder_no_clock': sim(publish_clock='false'), 'responder_step': sim(),
        'learner': sim(), 'learner_topics': sim(), 'learner_single': sim(),
        'responder_inproc': None,
    }[name]
    server = Child(f'{tag}-server', server_cmd, env, work) if server_cmd else None
    peer = ['--peer-pid', str(server.pid)] if server else []
    pong = [*me('client'), '--role', 'pong', *timing, *peer]
    source = ['--state-source', config_source(name)]
    responder = [*me('client'), '--role', 'responder', *timing, *peer, *source]
    learner = [*me('client'), '--role', 'learner', *timing, *peer, *source, '--runs-root',
               str(work / 'runs'), '--run-id', f'bench-{tag}']
    client_cmd = {
        'raw_pingpong': pong, 'raw_pingpong_events': pong,
        'raw_sim_topics': responder, 'raw_sim_topics_events': responder,
        'responder': responder, 'responder_single': responder,
        'responder_no_clock': responder, 'responder_step': responder,
        'learner': learner, 'learner_topics': learner, 'learner_single': learner,
        'responder_inproc': [*me('client'), '--role', 'inproc', *timing],
    }[name]
    client = Child(f'{name}-{round_no}-client', client_cmd, env, work)
    try:
        result = client.wait_result(FIRST_STATE_TIMEOUT_S + args.warmup_s + args.measure_s
                                    + 60.0)
    finally:
        client.stop()
        if server is not None:
            code = server.stop()
            if code not in (0, None) and 'error' not in result:
                result['server_exit'] = code
    if 'error' in result:
        result['log'] = client.tail()
    return result


def summarize(per_round: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name, results in per_round.items():
        good = [r for r in results if 'error' not in r]
        if not good:
            out[name] = {'error': results[-1].get('error', 'no result') if results else 'skipped'}
            continue
        rates = [r['steps_per_s'] for r in good]
        best = sorted(good, key=lambda r: r['steps_per_s'])[len(good) // 2]  # the median run
        entry = {'steps_per_s': statistics.median(rates), 'rounds': [round(x, 1) for x in rates],
                 'median_step_rate': 1e6 / statistics.median(r['step_p50_us'] for r in good),
                 'step_p50_us': best['step_p50_us'], 'step_p99_us': best['step_p99_us'],
                 'cpu_us_per_step': statistics.median(r['cpu_us_per_step'] for r in good)}
        peers = [r['peer_cpu_us_per_step'] for r in good if 'peer_cpu_us_per_step' in r]
        if peers:
            entry['peer_cpu_us_per_step'] = statistics.median(peers)
        for key in ('episodes', 'phase', 'drops'):
            if key in best:
                entry[key] = best[key]
        out[name] = entry
    return out


# The baselines each config is compared with: the (raw_pingpong), the ping-pong on the
# config's own executor, and the raw loop with the contract's messages on that executor.
BASELINES = {'single': ('raw_pingpong', 'raw_sim_topics'),
             'events': ('raw_pingpong_events', 'raw_sim_topics_events')}


def orchestrate(args: argparse.Namespace) -> int:
    env = ros_environment(args.domain_id)
    sizes = message_sizes()
    state_bytes = sum(sizes[t] for t in (interfaces.JOINT_STATES, interfaces.BALL_ODOM,
                                         interfaces.REWARD))
    configs = [c for c in CONFIGS if c not in args.skip]
    if args.profile:
        Path(args.profile).mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    per_round: dict[str, list[dict[str, Any]]] = {c: [] for c in configs}
    with tempfile.TemporaryDirectory(prefix='bench-graph-lockstep-') as tmp:
        work = Path(args.log_dir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        for round_no in range(args.rounds):
            for name in configs:
                result = run_config(name, args, env, work, state_bytes, round_no)
                per_round[name].append(result)
                if 'error' in result:
                    print(f'round {round_no} {name:21s} ERROR {result["error"]} '
                          f'{result.get("log", "")}', file=sys.stderr)
                else:
                    print(f'round {round_no} {name:21s} {result["steps_per_s"]:8,.0f} steps/s',
                          flush=True)
    load_after = os.getloadavg()
    summary = summarize(per_round)

    def rate(name: str) -> float | None:
        return summary.get(name, {}).get('steps_per_s')

    def ratio(name: str, base: str) -> float | None:
        """Median over rounds of this config's rate / ``base``'s rate in the same round."""
        pairs = [r['steps_per_s'] / q['steps_per_s'] for r, q in
                 zip(per_round.get(name, []), per_round.get(base, []), strict=False)
                 if 'error' not in r and 'error' not in q]
        return statistics.median(pairs) if pairs else None

    def fmt(x: float | None) -> str:
        return f'{x:6.2f}' if x is not None else '     -'

    print(f'\nmessage sizes (serialized, bytes): {sizes}; raw state message {state_bytes} B')
    print(f'load average {load_before[0]:.2f} -> {load_after[0]:.2f} (2 cores)')
    print('x raw: / raw_pingpong (stock executor); x pp: / the ping-pong on the same executor; '
          'x 4msg: / raw_sim_topics on the same executor (medians of per-round ratios)')
    print(f'{"config":21s} {"exec":6s} {"steps/s":>9s} {"x raw":>6s} {"x pp":>6s} '
          f'{"x 4msg":>6s} {"x RT":>6s} {"p50 us":>8s} {"p99 us":>8s} {"1e6/p50":>8s}  '
          'cpu us/step (cmd side, state side)')
    for name in configs:
        st = summary[name]
        if 'error' in st:
            print(f'{name:21s} ERROR {st["error"]}')
            continue
        kind = config_executor(name)
        pp, four = BASELINES[kind]
        r = st['steps_per_s']
        peer = st.get('peer_cpu_us_per_step')
        print(f'{name:21s} {kind:6s} {r:9,.0f} {fmt(ratio(name, "raw_pingpong"))} '
              f'{fmt(ratio(name, pp))} {fmt(ratio(name, four))} {r * STEP_S:6.1f} '
              f'{st["step_p50_us"]:8.0f} {st["step_p99_us"]:8.0f} '
              f'{st["median_step_rate"]:8,.0f}  {st["cpu_us_per_step"]:5.0f}, '
              + (f'{peer:.0f}' if peer is not None else '(same process)'))

    out: dict[str, Any] = {
        'benchmark': 'graph_lockstep', 'unit': 'steps/s',
        'deployment': 'separate processes (state side, command side); responder_inproc: one '
                      'process, one executor',
        'executors': {c: config_executor(c) for c in configs},
        'quick': args.quick, 'rounds': args.rounds, 'measure_s': args.measure_s,
        'state_bytes': state_bytes, 'clock_bytes': sizes[interfaces.CLOCK],
        'command_bytes': sizes[interfaces.COMMANDS],
        'load_avg_1m': [round(load_before[0], 2), round(load_after[0], 2)],
    }
    for name in configs:
        st = summary[name]
        out[name] = round(st['steps_per_s'], 1) if 'steps_per_s' in st else None
    for name in configs:
        pp, four = BASELINES[config_executor(name)]
        for suffix, base in (('x_raw', 'raw_pingpong'), ('x_raw_same_executor', pp),
                             ('x_raw_sim_topics', four)):
            x = ratio(name, base)
            if x is not None and name != base:
                out[f'{name}_{suffix}'] = round(x, 3)
    for name in (c for c in configs if not c.startswith('raw_')):
        r = rate(name)
        if r:
            out[f'{name}_x_realtime'] = round(r * STEP_S, 2)
    out['detail'] = {k: {kk: (round(vv, 1) if isinstance(vv, float) else vv)
                         for kk, vv in v.items()} for k, v in summary.items()}
    out['target_x_raw'] = TARGET_X_RAW
    out['target_x_realtime'] = TARGET_X_REALTIME
    headline, raw = rate('responder'), rate('raw_pingpong')
    headline_x = ratio('responder', 'raw_pingpong')
    same_x = ratio('responder', 'raw_pingpong_events')
    out['meets_target_x_raw'] = bool(headline_x is not None and headline_x >= TARGET_X_RAW)
    out['meets_target_x_raw_same_executor'] = bool(same_x is not None and same_x >= TARGET_X_RAW)
    out['meets_target_x_realtime'] = bool(headline and headline * STEP_S >= TARGET_X_REALTIME)
    for base in ('raw_pingpong', 'raw_pingpong_events'):
        r = rate(base)
        out[f'{base}_allows_x_realtime_target'] = bool(
            r and r * TARGET_X_RAW * STEP_S >= TARGET_X_REALTIME)
    learner = rate('learner')
    out['learner_meets_target_x_realtime'] = bool(learner
                                                  and learner * STEP_S >= TARGET_X_REALTIME)
    # Issue 17's target for the real learner: >= 2,000 steps/s and >= 0.5x the events
    # ping-pong of the same run.
    learner_x = ratio('learner', 'raw_pingpong_events')
    out['learner_x_raw_pingpong_events'] = None if learner_x is None else round(learner_x, 3)
    out['meets_target'] = bool(learner and learner * STEP_S >= TARGET_X_REALTIME
                               and learner_x is not None and learner_x >= TARGET_X_RAW)
    del raw
    print(json.dumps(out))
    errors = [n for n in configs if 'error' in summary[n]]
    return 1 if errors else 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true', help='one round, 3 s per config')
    p.add_argument('--rounds', type=int, default=None, help='rounds (default 4; quick 1)')
    p.add_argument('--measure-s', type=float, default=None,
                   help='measurement window per config (default 6; quick 3)')
    p.add_argument('--warmup-s', type=float, default=1.0)
    p.add_argument('--domain-id', type=int, default=DEFAULT_DOMAIN_ID)
    p.add_argument('--skip', nargs='*', default=[], choices=CONFIGS, help='configs to leave out')
    p.add_argument('--only', nargs='*', default=None, choices=CONFIGS,
                   help='run only these configs')
    p.add_argument('--log-dir', default=None,
                   help='keep the child processes\' logs (and the learner runs) here')
    p.add_argument('--profile', default=None, metavar='DIR',
                   help='write a cProfile of every child process into DIR (slows them down)')
    # Internal: the child processes.
    p.add_argument('--role', choices=('raw-server', 'pong', 'responder', 'inproc', 'learner',
                                      'sim'),
                   help=argparse.SUPPRESS)
    p.add_argument('--executor', choices=EXECUTOR_KINDS, default='single',
                   help=argparse.SUPPRESS)
    p.add_argument('--variant', choices=('one', 'sim'), help=argparse.SUPPRESS)
    p.add_argument('--state-source', choices=('step', 'topics'), default='topics',
                   help=argparse.SUPPRESS)
    p.add_argument('--state-bytes', type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument('--peer-pid', type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument('--seed', type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument('--runs-root', default='', help=argparse.SUPPRESS)
    p.add_argument('--run-id', default='', help=argparse.SUPPRESS)
    args, ros_args = p.parse_known_args(argv)
    if ros_args and args.role != 'sim':
        p.error(f'unrecognized arguments: {" ".join(ros_args)}')
    args.rounds = args.rounds or (1 if args.quick else 4)
    args.measure_s = args.measure_s or (3.0 if args.quick else 6.0)
    if args.only is not None:
        args.skip = [c for c in CONFIGS if c not in args.only]
    if args.role is None:
        return orchestrate(args)
    # A child: the orchestrator passed the environment; still never leave loopback by default.
    ros_environment(int(os.environ.get('ROS_DOMAIN_ID', args.domain_id)))

    def run_role() -> int:
        if args.role == 'sim':
            from arm_sim.node import main as sim_main

            return sim_main(ros_args)
        if args.role == 'raw-server':
            return role_raw_server(args.variant, args.state_bytes, args.executor)
        return {'pong': role_pong, 'responder': role_responder, 'inproc': role_inproc,
                'learner': role_learner}[args.role](args)

    if not args.profile:
        return run_role()
    import cProfile

    # CPU time, not wall time: a process that waits (or is preempted) is not charged for it.
    profiler = cProfile.Profile(time.process_time)
    try:
        return profiler.runcall(run_role)
    finally:
        profiler.dump_stats(args.profile)


if __name__ == '__main__':
    sys.exit(main())
