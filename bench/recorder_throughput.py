"""Recorder throughput: messages per second written into episode bags, and messages lost.

Four measurements in one run, each process on loopback-only DDS in its own domain
(``--domain-id``, default 63; ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the caller set
it), every bag in a temporary directory:

* ``graph``: the recorder (the real ``RecorderNode``, default parameters: fsync on in a
  background thread, flush every 200 messages / 0.5 s, SingleThreadedExecutor with source
  timestamps), the real ``arm_sim`` node in lockstep (its default EventsExecutor) and the
  minimal responder of ``graph_lockstep.py``, three processes, running the closed loop at full
  speed for ``--graph-s`` (default 20 s; quick 8 s), ``--graph-runs`` times (default 3; quick
  1: a loss is an occasional event, so it is reported per run and in total). The simulator is
  a subclass that counts every message it publishes per topic and holds its very first state
  until the recorder and the responder are matched (what bringup's start order achieves; a
  message published before discovery is not a recorder loss); the responder answers only once
  the recorder is matched too, and counts its commands. Then the responder stops, the
  simulator is stopped, and after 1 s the recorder closes its bags. **Lost = published -
  written**, per topic (target 0). /clock is best effort by contract (it may legitimately drop
  under load): it is reported but not counted against the target. Also checked: every
  episode's bag holds exactly one command per step (``command_misplaced``: the episodes where
  it does not; the attribution rule of :mod:`idrrl_bags`).
* ``graph_loaded``: the same while ``--load-procs`` (default 2: one per core) busy-loop
  processes compete for the CPU at the bench's own priority: the recorder falls behind, and
  its reliable publishers must wait for it instead of losing messages (KEEP_ALL).
* ``flood``: one publisher floods the six contract topics with a simulator-like stream
  (per step: command, /clock, /joint_states, /ball/odom, /reward; every 200 steps an episode
  end and start with their events) as fast as it can for ``--flood-s`` (default 10 s; quick
  4 s), contract QoS and the simulator's publishing rules (a publish waits while the recorder
  is too far behind; at most ``EVENTS_ACK_WINDOW`` events unacknowledged), then it waits for
  the acknowledgements: the recorder's ceiling. ``paced``: the same stream paced at the
  graph's target rate, 2000 steps/s (20x real time, ~10,000 msgs/s): could the recorder keep
  up with a graph that met its target?
* ``no DDS``: the same stream serialized beforehand and written by ``EpisodeBagWriter`` alone
  (default flush policy, background fsync, and without fsync), and fed to the recorder node's
  message callback directly (``RecorderNode._on_message``: inspection, episode splitting,
  writing; no DDS, no executor): where the time goes. Two rates: wall time until the last bag
  is closed (``node_callback_per_s``) and the callback thread's own CPU time
  (``node_callback_thread_cpu_per_s``, target 40,000 msgs/s: the bags are closed in the
  recorder's closing thread, off the callback).

Before the QoS change (KEEP_LAST: commands 10, states 100, the recorder's reader 1000) a
recorder that fell behind lost what its writers' histories had moved past; now a full writer
history makes the publisher wait (backpressure: the loop slows down to the recorder's pace).
``--graph-sim-depth N`` (diagnostics) sets the simulator's state writers' KEEP_LAST depth N
instead of KEEP_ALL, to show the old behaviour.

Diagnostics: with ``BENCH_RECORDER_TRACE=PATH`` every recorder writes each arrival its
episode splitter gets (JSON lines, the bytes left out) to ``PATH.<run_id>.<pid>``, to replay
the attribution offline.

"Written" is what the recorder's bags hold: the MCAP summaries of every episode bag of the run
(checked against the recorder's own ``written`` counters). Rates are messages per second of
receipt time (first to last message in the bags). Prints one JSON line at the end;
``--quick`` shortens everything (about two minutes).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import rclpy
from mcap.reader import make_reader
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, String

from arm_sim.node import EVENTS_ACK_WINDOW, ArmSimNode
from arm_sim.sim_core import EpisodeEvent
from idrrl_bags.recorder_node import RecorderNode
from idrrl_bags.run_index import read_run_index
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_common.runtime import make_executor, publish_reliably
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.cdr import header_stamp_ns

sys.path.insert(0, str(Path(__file__).resolve().parent))
from graph_lockstep import (
    Child,
    Meter,
    Responder,
    cpu_seconds,
    emit_result,
    ros_environment,
    run_metered,
    sim_messages,
    sim_parameters,
)

DEFAULT_DOMAIN_ID = 63
STEP_NS = 10_000_000
FLOOD_EPISODE_STEPS = 200
MATCH_TIMEOUT_S = 30.0
SETTLE_S = 1.0
# The paced flood offers the graph's target rate: 20x real time (graph_lockstep.py).
TARGET_STEPS_PER_S = 2000.0
# Issue 17: the recorder's message callback at >= 40,000 msgs/s (its thread's CPU time).
TARGET_CALLBACK_PER_S = 40_000.0
TYPES = {t.name: t.type_name for t in interfaces.TOPICS}
# Reliable topics: every message must reach the bag. /clock is best effort by contract.
RELIABLE = tuple(t.name for t in interfaces.TOPICS if t.qos.reliable)


# --------------------------------------------------------------------------------------------
# A simulator-like message stream
# --------------------------------------------------------------------------------------------

def sim_like_stream(episode_steps: int = FLOOD_EPISODE_STEPS) -> Iterator[tuple[str, Any]]:
    """Endless ``(topic, message)`` in the order the graph produces them.

    Episode start: start event, START state; per step: the command, then the state it causes
    (/clock, /joint_states, /ball/odom, /reward); the last step's state is terminal and is
    followed by the end event, the next start event and START state (one dt later). Messages
    are reused: use each before taking the next.
    """
    msgs = sim_messages()
    clock, js, od, rw = (msgs[t] for t in (interfaces.CLOCK, interfaces.JOINT_STATES,
                                           interfaces.BALL_ODOM, interfaces.REWARD))
    cmd = Float64MultiArray(data=[0.5, 0.0, 0.0, 0.0])
    event = String()
    t_ns, episode = 0, 1

    def state(status: int, reward: float) -> Iterator[tuple[str, Any]]:
        sec, nsec = divmod(t_ns, 1_000_000_000)
        for m in (js, od, rw):
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        clock.clock.sec, clock.clock.nanosec = sec, nsec
        rw.vector.x, rw.vector.y, rw.vector.z = reward, float(status), float(episode)
        yield interfaces.CLOCK, clock
        yield interfaces.JOINT_STATES, js
        yield interfaces.BALL_ODOM, od
        yield interfaces.REWARD, rw

    def ev(kind: str, steps: int, ret: float, reason: str) -> tuple[str, Any]:
        event.data = EpisodeEvent(kind, episode, t_ns, steps, ret, reason).to_json()
        return interfaces.EPISODE_EVENTS, event

    yield ev('start', 0, 0.0, 'running')
    yield from state(interfaces.STATUS_START, 0.0)
    while True:
        ret = 0.0
        for k in range(1, episode_steps + 1):
            yield interfaces.COMMANDS, cmd
            t_ns += STEP_NS
            last = k == episode_steps
            reward = -1000.0 if last else -1.0
            ret += reward
            yield from state(interfaces.STATUS_TERMINATED if last else interfaces.STATUS_RUNNING,
                             reward)
        yield ev('end', episode_steps, ret, 'fell')
        t_ns += STEP_NS
        episode += 1
        yield ev('start', 0, 0.0, 'running')
        yield from state(interfaces.STATUS_START, 0.0)


def serialized_stream(n: int) -> list[tuple[str, str, bytes]]:
    out = []
    for topic, msg in sim_like_stream():
        out.append((topic, TYPES[topic], serialize_message(msg)))
        if len(out) >= n:
            return out
    return out


# --------------------------------------------------------------------------------------------
# Roles (child processes)
# --------------------------------------------------------------------------------------------

class CountingPublisher:
    """A publisher that counts what it publishes (everything else is the real one's)."""

    def __init__(self, pub: Any, counts: Counter[str], topic: str) -> None:
        self._pub = pub
        self._counts = counts
        self._topic = topic

    def publish(self, msg: Any) -> None:
        self._pub.publish(msg)  # a failed publish (KEEP_ALL history full) raises: not counted
        self._counts[self._topic] += 1

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pub, name)


class CountingSim(ArmSimNode):
    """ArmSimNode that counts its publications and holds its outputs until :meth:`release`.

    The node publishes its first state from its constructor; held back, it is published once
    the subscribers are matched, so that discovery does not show as a recorder loss.
    """

    def __init__(self, **kw: Any) -> None:
        self.published: Counter[str] = Counter()
        self._holding = True
        self._held: list[Any] = []
        super().__init__(**kw)

    # Diagnostics only (--graph-sim-depth): KEEP_LAST of this depth on the state topics.
    state_depth: int | None = None

    def create_publisher(self, msg_type: Any, topic: str, qos_profile: Any,
                         **kw: Any) -> Any:
        if self.state_depth and topic in (interfaces.JOINT_STATES, interfaces.BALL_ODOM,
                                          interfaces.REWARD):
            qos_profile.history = HistoryPolicy.KEEP_LAST
            qos_profile.depth = self.state_depth
        return CountingPublisher(super().create_publisher(msg_type, topic, qos_profile, **kw),
                                 self.published, topic)

    def _publish(self, outputs: Sequence[Any]) -> None:
        if self._holding:
            self._held.append(list(outputs))
            return
        super()._publish(outputs)

    def _on_republish(self) -> None:
        if not self._holding:
            super()._on_republish()

    def release(self) -> None:
        self._holding = False
        for outputs in self._held:
            super()._publish(outputs)
        self._held = []


def wait_matched(node: Any, executor: Any, need: dict[str, int], commands: int) -> str | None:
    """Spin until each topic has ``need[topic]`` subscribers (and ``commands`` publishers)."""
    deadline = time.monotonic() + MATCH_TIMEOUT_S
    while time.monotonic() < deadline:
        if (all(node.count_subscribers(t) >= n for t, n in need.items())
                and node.count_publishers(interfaces.COMMANDS) >= commands):
            end = time.monotonic() + 0.3  # both ends of each match
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
            return None
        executor.spin_once(timeout_sec=0.05)
    have = {t: node.count_subscribers(t) for t in need}
    return f'subscribers not matched within {MATCH_TIMEOUT_S:g} s: have {have}, need {need}'


def role_sim(args: argparse.Namespace) -> int:
    """The simulator as its main runs it: on SIGINT it stops stepping and waits (at most its
    SHUTDOWN_ACK_TIMEOUT_S) until the recorder has acknowledged everything."""
    from rclpy.signals import SignalHandlerOptions

    from idrrl_common.runtime import StopSignals

    stop = StopSignals()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    CountingSim.state_depth = args.sim_depth or None
    node = CountingSim(parameter_overrides=[Parameter(n, value=v) for n, v in sim_parameters()])
    executor = make_executor(node.config.executor)
    executor.add_node(node)
    # The recorder on every topic; the responder on the three state topics and commands.
    need = {t.name: 1 for t in interfaces.TOPICS if t.name != interfaces.COMMANDS}
    for t in (interfaces.JOINT_STATES, interfaces.BALL_ODOM, interfaces.REWARD):
        need[t] = 2
    error = None
    try:
        error = wait_matched(node, executor, need, commands=1)
        node.release()
        if error is None:
            while node.context.ok() and not stop.future.done():
                executor.spin_until_future_complete(stop.future, timeout_sec=0.1)
            node.wait_acknowledged()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        result = {'published': dict(node.published), 'steps': node.commands_accepted,
                  'last_stamp_ns': node.core.sim_time_ns, 'publish_retries': node.publish_retries,
                  'republished': node.republished, 'rejects': node.rejects}
        if error:
            result['error'] = error
        emit_result(result)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def role_responder(args: argparse.Namespace) -> int:
    rclpy.init()
    meter = Meter(0.5, args.run_s)
    # Two command subscribers: the simulator and the recorder (every command is recorded).
    node = Responder(meter, command_subscribers=2)

    def extras() -> dict[str, Any]:
        # As the learner node at its end: the recorder still gets the last commands.
        acked = node.pub.wait_for_all_acked(Duration(seconds=30.0))
        return {'published': {interfaces.COMMANDS: node.commands_sent}, 'acked': acked}

    return run_metered(meter, [node], extras)


def role_flood(args: argparse.Namespace) -> int:
    rclpy.init()
    node = rclpy.create_node('bench_flood')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    pubs = {t.name: node.create_publisher(interfaces.message_class(t.type_name), t.name,
                                          interfaces.qos_profile(t.qos))
            for t in interfaces.TOPICS}
    counts: Counter[str] = Counter()
    try:
        error = wait_matched(node, executor, {t: 1 for t in pubs}, commands=0)
        if error:
            emit_result({'error': error})
            return 1
        t0 = time.perf_counter()
        end = t0 + args.run_s
        n = steps = last_stamp = events = 0
        for topic, msg in sim_like_stream():
            if args.rate_steps and topic == interfaces.COMMANDS:
                # Paced: step k (its command and the state after it) not before t0 + k / rate.
                steps += 1
                delay = t0 + steps / args.rate_steps - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            if topic == interfaces.EPISODE_EVENTS:
                # As the simulator does: never more events unacknowledged than half the
                # KEEP_LAST depth of this transient-local topic (see arm_sim.node).
                events += 1
                if events % EVENTS_ACK_WINDOW == 0:
                    while not pubs[topic].wait_for_all_acked(Duration(seconds=1.0)):
                        pass
            publish_reliably(pubs[topic], msg, node.context)  # waits while the recorder lags
            counts[topic] += 1
            if topic == interfaces.REWARD:
                last_stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            n += 1
            if n % 50 == 0 and time.perf_counter() >= end:
                break
        elapsed = time.perf_counter() - t0
        acked = all(pubs[t].wait_for_all_acked(Duration(seconds=30.0)) for t in RELIABLE)
        emit_result({'published': dict(counts), 'publish_s': elapsed,
                     'steps_per_s': counts[interfaces.COMMANDS] / elapsed,
                     'last_stamp_ns': last_stamp,
                     'published_per_s': sum(counts.values()) / elapsed, 'all_acked': acked})
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def role_load(args: argparse.Namespace) -> int:
    """Burn CPU until interrupted (the loaded graph runs' competition)."""
    x = 0
    try:
        while True:
            x = (x * 1103515245 + 12345) & 0xFFFFFFFF
    except KeyboardInterrupt:
        return 0


def role_recorder(args: argparse.Namespace) -> int:
    """The recorder as its main runs it: own signal handlers, the backlog taken at the stop."""
    from rclpy.signals import SignalHandlerOptions

    from idrrl_bags.recorder_node import record_until
    from idrrl_common.runtime import StopSignals

    stop = StopSignals()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = RecorderNode(parameter_overrides=[Parameter('bags_root', value=args.bags_root),
                                             Parameter('run_id', value=args.run_id)])
    trace_path = os.environ.get('BENCH_RECORDER_TRACE')
    if trace_path:  # diagnostics: every arrival the splitter gets (JSON lines, raw left out)
        trace = open(f'{trace_path}.{args.run_id}.{os.getpid()}', 'w')
        push = node.splitter.push

        def traced(arrival: Any) -> Any:
            doc = arrival._replace(raw=b'')._asdict()
            doc['raw'] = arrival.raw[-1] if arrival.topic == interfaces.COMMANDS else None
            doc['event'] = arrival.event.__dict__ if arrival.event is not None else None
            doc['mono_ns'] = time.monotonic_ns()
            trace.write(json.dumps(doc) + '\n')
            return push(arrival)

        node.splitter.push = traced  # type: ignore[method-assign]
    print('READY', flush=True)
    try:
        record_until(node, stop.future)
    finally:
        emit_result({'received': dict(node.received), 'written': dict(node.written),
                     'errors': dict(node.errors), 'rejects': dict(node.inspector.rejects),
                     'episodes': len(node.closed_episodes)})
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# --------------------------------------------------------------------------------------------
# The orchestrator
# --------------------------------------------------------------------------------------------

def bag_contents(run_dir: Path) -> tuple[Counter[str], int | None, int | None, set[int]]:
    """Messages per topic in every MCAP of a run (from their summaries), the log-time span, and
    the header stamps of the /reward messages (to locate losses)."""
    counts: Counter[str] = Counter()
    start = end = None
    reward_stamps: set[int] = set()
    for path in sorted(run_dir.glob('*/*.mcap')):
        with open(path, 'rb') as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            for _, _, message in reader.iter_messages(topics=[interfaces.REWARD]):
                reward_stamps.add(header_stamp_ns(message.data))
        if summary is None or summary.statistics is None:
            continue
        stats = summary.statistics
        for channel_id, n in stats.channel_message_counts.items():
            counts[summary.channels[channel_id].topic] += n
        if stats.message_count:
            start = stats.message_start_time if start is None else min(
                start, stats.message_start_time)
            end = stats.message_end_time if end is None else max(end, stats.message_end_time)
    return counts, start, end, reward_stamps


def missing_ranges(stamps: set[int], last_ns: int, limit: int = 5) -> list[list[float]]:
    """Ranges ``[first, last]`` (s of sim time) of the step stamps 0..last_ns not in ``stamps``."""
    ranges: list[list[float]] = []
    run_start = None
    for k in range(last_ns // STEP_NS + 2):
        t = k * STEP_NS
        missing = t <= last_ns and t not in stamps
        if missing and run_start is None:
            run_start = t
        elif not missing and run_start is not None:
            ranges.append([run_start / 1e9, (t - STEP_NS) / 1e9])
            run_start = None
    return ranges[:limit] + ([[-1.0, float(len(ranges) - limit)]] if len(ranges) > limit
                             else [])


def command_misplaced(run_dir: Path) -> list[dict[str, Any]]:
    """Episodes (ended by the simulator) whose bag does not hold one command per step.

    Every step is caused by one command, and no command answers a terminal state, so a bag
    holds exactly ``steps`` commands unless one was attributed to a neighbouring episode.
    """
    bad = []
    for e in read_run_index(run_dir).episodes:
        if e.end_reason in ('fell', 'time_limit') and not e.partial:
            got = e.message_counts.get(interfaces.COMMANDS, 0)
            if got != e.steps:
                bad.append({'episode': e.number, 'steps': e.steps, 'commands': got})
    return bad


def loss_report(published: Counter[str], rec: dict[str, Any], run_dir: Path,
                last_stamp_ns: int, recorder_cpu_s: float | None) -> dict[str, Any]:
    in_bags, start, end, reward_stamps = bag_contents(run_dir)
    received = sum(rec.get('received', {}).values())
    total = sum(in_bags.values())
    span_s = (end - start) / 1e9 if start is not None and end is not None and end > start else 0
    # Only the contract topics (a node also publishes /parameter_events, not recorded).
    lost = {t: published[t] - in_bags.get(t, 0) for t in TYPES}
    return {
        'published': sum(published[t] for t in TYPES),
        'received': received,
        # The recorder process's CPU time from its start-up's end to the end of the stream, per
        # message received: 1e6 / this is about what it could take with a core of its own.
        'recorder_cpu_us_per_msg': (round(recorder_cpu_s / received * 1e6, 1)
                                    if recorder_cpu_s and received else None),
        'written': total, 'span_s': round(span_s, 3),
        'written_per_s': round(total / span_s, 1) if span_s else None,
        'lost_reliable': sum(lost[t] for t in RELIABLE),
        'lost_clock': lost[interfaces.CLOCK],
        'lost_per_topic': lost,
        # Where /reward losses are, in sim time: [[from_s, to_s], ...] (a last [-1, n]: n more).
        'missing_reward_s': missing_ranges(reward_stamps, last_stamp_ns),
        'last_stamp_s': last_stamp_ns / 1e9,
        'command_misplaced': command_misplaced(run_dir),
        'recorder_written_matches_bags': all(
            rec.get('written', {}).get(t, 0) == in_bags.get(t, 0) for t in TYPES),
        'recorder_errors': rec.get('errors', {}), 'episodes': rec.get('episodes'),
    }


def _cpu_since(cpu0: float | None, pid: int) -> float | None:
    cpu1 = cpu_seconds(pid)
    return None if cpu0 is None or cpu1 is None else cpu1 - cpu0


def run_graph(args: argparse.Namespace, env: dict[str, str], work: Path,
              load_procs: int = 0) -> dict[str, Any]:
    me = [sys.executable, str(Path(__file__).resolve())]
    bags = work / 'bags'
    recorder = Child('graph-recorder', [*me, '--role', 'recorder', '--bags-root', str(bags),
                                        '--run-id', 'graph'], env, work)
    children = [recorder]
    # CPU hogs at this process's priority, for the whole run (the recorder's start included).
    children += [Child(f'load-{i}', [*me, '--role', 'load'], env, work)
                 for i in range(load_procs)]
    try:
        if recorder.read_line('READY', 30.0) is None:
            return {'error': f'the recorder did not start: {recorder.tail()}'}
        rec_cpu0 = cpu_seconds(recorder.pid)
        responder = Child('graph-responder', [*me, '--role', 'responder', '--run-s',
                                              str(args.graph_s)], env, work)
        sim = Child('graph-sim', [*me, '--role', 'sim', '--sim-depth',
                                  str(args.graph_sim_depth)], env, work)
        children += [responder, sim]
        resp = responder.wait_result(MATCH_TIMEOUT_S + args.graph_s + 60.0)
        time.sleep(0.3)
        sim_res = sim.finish()
        time.sleep(SETTLE_S)
        rec_cpu = _cpu_since(rec_cpu0, recorder.pid)
        rec = recorder.finish(60.0)
    finally:
        for c in reversed(children):
            c.stop()
    for name, r in (('responder', resp), ('sim', sim_res), ('recorder', rec)):
        if 'error' in r:
            return {'error': f'{name}: {r["error"]}'}
    published = Counter(sim_res['published']) + Counter(resp['published'])
    out = loss_report(published, rec, bags / 'graph', sim_res['last_stamp_ns'], rec_cpu)
    out['lockstep_steps_per_s'] = round(resp['steps_per_s'], 1)
    out['sim_rejects'] = sum(sim_res['rejects'].values())
    out['sim_publish_retries'] = sim_res.get('publish_retries')
    out['load_procs'] = load_procs
    return out


def summarize_graph(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Totals of the loss over the graph runs, medians of the rates."""
    good = [r for r in runs if 'error' not in r]
    if not good:
        return {'error': runs[0]['error'] if runs else 'no run'}
    return {
        'runs': len(runs), 'failed_runs': len(runs) - len(good),
        'runs_with_loss': sum(1 for r in good if r['lost_reliable']),
        'lost_reliable': sum(r['lost_reliable'] for r in good),
        'lost_clock': sum(r['lost_clock'] for r in good),
        'episodes_command_misplaced': sum(len(r['command_misplaced']) for r in good),
        'sim_publish_retries': sum(r.get('sim_publish_retries') or 0 for r in good),
        'written': sum(r['written'] for r in good),
        'written_per_s': statistics.median(r['written_per_s'] for r in good),
        'lockstep_steps_per_s': statistics.median(r['lockstep_steps_per_s'] for r in good),
    }


def run_flood(args: argparse.Namespace, env: dict[str, str], work: Path,
              rate_steps: float = 0.0) -> dict[str, Any]:
    me = [sys.executable, str(Path(__file__).resolve())]
    bags = work / 'bags'
    run_id = f'flood-{rate_steps:g}'
    recorder = Child(f'{run_id}-recorder', [*me, '--role', 'recorder', '--bags-root', str(bags),
                                            '--run-id', run_id], env, work)
    children = [recorder]
    try:
        if recorder.read_line('READY', 30.0) is None:
            return {'error': f'the recorder did not start: {recorder.tail()}'}
        rec_cpu0 = cpu_seconds(recorder.pid)
        flood = Child(f'{run_id}-publisher', [*me, '--role', 'flood', '--run-s',
                                              str(args.flood_s), '--rate-steps',
                                              str(rate_steps)], env, work)
        children.append(flood)
        pub = flood.wait_result(MATCH_TIMEOUT_S + args.flood_s + 60.0)
        time.sleep(SETTLE_S)
        rec_cpu = _cpu_since(rec_cpu0, recorder.pid)
        rec = recorder.finish(120.0)
    finally:
        for c in reversed(children):
            c.stop()
    for name, r in (('publisher', pub), ('recorder', rec)):
        if 'error' in r:
            return {'error': f'{name}: {r["error"]}'}
    out = loss_report(Counter(pub['published']), rec, bags / run_id, pub['last_stamp_ns'],
                      rec_cpu)
    out['published_per_s'] = round(pub['published_per_s'], 1)
    out['offered_steps_per_s'] = round(pub['steps_per_s'], 1)
    out['publisher_all_acked'] = pub['all_acked']
    return out


def run_no_dds(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    n_writer = 50_000 if args.quick else 200_000
    n_node = 20_000 if args.quick else 60_000
    stream = serialized_stream(max(n_writer, n_node))
    topics = [TopicInfo.from_spec(t) for t in interfaces.TOPICS]
    out: dict[str, Any] = {'messages': n_writer}
    for key, policy in (('bag_writer_per_s', FlushPolicy()),
                        ('bag_writer_background_fsync_per_s', FlushPolicy(background_fsync=True)),
                        ('bag_writer_no_fsync_per_s', FlushPolicy(fsync=False))):
        path = work / 'raw' / key
        t0 = time.perf_counter()
        with EpisodeBagWriter(path, topics, flush=policy) as writer:
            for i, (topic, type_name, raw) in enumerate(stream[:n_writer]):
                writer.write(topic, type_name, i * 1000, raw)
        out[key] = round(n_writer / (time.perf_counter() - t0), 1)
    # The node's whole per-message path without DDS: its subscription callback, called directly.
    rclpy.init()
    try:
        node = RecorderNode(parameter_overrides=[
            Parameter('bags_root', value=str(work / 'bags')), Parameter('run_id', value='node')])
        t0 = time.perf_counter()
        c0 = time.thread_time()
        for topic, type_name, raw in stream[:n_node]:
            node._on_message(topic, type_name, raw)
        # The callback thread's CPU (the episodes' closing runs in the recorder's own thread).
        callback_cpu = time.thread_time() - c0
        node.close_recording()
        elapsed = time.perf_counter() - t0
        out['node_callback_per_s'] = round(n_node / elapsed, 1)
        out['node_callback_thread_cpu_per_s'] = round(n_node / callback_cpu, 1)
        out['node_callback_messages'] = n_node
        out['node_callback_written'] = sum(node.written.values())
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true')
    p.add_argument('--graph-s', type=float, default=None, help='default 20 (quick 8)')
    p.add_argument('--graph-runs', type=int, default=None,
                   help='repetitions of "graph" and of "graph_loaded" (default 3; quick 1)')
    p.add_argument('--load-procs', type=int, default=2,
                   help='busy-loop processes during "graph_loaded" (default 2; 0: skip it)')
    p.add_argument('--flood-s', type=float, default=None, help='default 10 (quick 4)')
    p.add_argument('--skip-flood', action='store_true', help='leave out flood and paced')
    p.add_argument('--domain-id', type=int, default=DEFAULT_DOMAIN_ID)
    p.add_argument('--graph-sim-depth', type=int, default=0,
                   help='diagnostics: KEEP_LAST with this depth on the simulator\'s state '
                        'publishers in "graph" (default: the contract\'s KEEP_ALL)')
    p.add_argument('--keep', default=None, help='keep the bags and logs in this (new) directory')
    p.add_argument('--role', choices=('recorder', 'sim', 'responder', 'flood', 'load'),
                   help=argparse.SUPPRESS)
    p.add_argument('--run-s', type=float, default=0.0, help=argparse.SUPPRESS)
    p.add_argument('--sim-depth', type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument('--rate-steps', type=float, default=0.0, help=argparse.SUPPRESS)
    p.add_argument('--bags-root', default='', help=argparse.SUPPRESS)
    p.add_argument('--run-id', default='', help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.role is not None:
        ros_environment(int(os.environ.get('ROS_DOMAIN_ID', args.domain_id)))
        return {'recorder': role_recorder, 'sim': role_sim, 'responder': role_responder,
                'flood': role_flood, 'load': role_load}[args.role](args)
    args.graph_s = args.graph_s or (8.0 if args.quick else 20.0)
    args.graph_runs = args.graph_runs or (1 if args.quick else 3)
    args.flood_s = args.flood_s or (4.0 if args.quick else 10.0)
    env = ros_environment(args.domain_id)
    load_before = os.getloadavg()
    skipped = {'error': 'skipped'}
    with tempfile.TemporaryDirectory(prefix='bench-recorder-') as tmp:
        work = Path(args.keep or tmp)
        work.mkdir(parents=True, exist_ok=True)
        runs: list[dict[str, Any]] = []
        loaded: list[dict[str, Any]] = []
        for i in range(args.graph_runs):  # interleaved: the background load drifts
            (work / f'graph{i}').mkdir()
            runs.append(run_graph(args, env, work / f'graph{i}'))
            if args.load_procs > 0:
                (work / f'loaded{i}').mkdir()
                loaded.append(run_graph(args, env, work / f'loaded{i}', args.load_procs))
        flood = skipped if args.skip_flood else run_flood(args, env, work)
        paced = skipped if args.skip_flood else run_flood(args, env, work, TARGET_STEPS_PER_S)
        raw = run_no_dds(args, work)
    load_after = os.getloadavg()

    graph = summarize_graph(runs)
    graph_loaded = summarize_graph(loaded) if loaded else skipped
    print(f'load average {load_before[0]:.2f} -> {load_after[0]:.2f} (2 cores)')
    named = ([(f'graph{i}', r) for i, r in enumerate(runs)]
             + [(f'loaded{i}', r) for i, r in enumerate(loaded)]
             + [('flood', flood), ('paced', paced)])
    for name, r in named:
        if 'error' in r:
            print(f'{name}: ERROR {r["error"]}')
            continue
        extra = (f'lockstep {r["lockstep_steps_per_s"]:,.0f} steps/s, '
                 f'{r["sim_publish_retries"]} sim publishes waited, '
                 f'{len(r["command_misplaced"])} episodes with a misplaced command'
                 if 'lockstep_steps_per_s' in r
                 else f'offered {r["offered_steps_per_s"]:,.0f} steps/s = '
                      f'{r["published_per_s"]:,.0f} msgs/s')
        print(f'{name:7s} {extra}: published {r["published"]}, written {r["written"]} '
              f'({r["written_per_s"]} msgs/s over {r["span_s"]} s), lost {r["lost_reliable"]} '
              f'reliable + {r["lost_clock"]} /clock (best effort); per topic '
              f'{r["lost_per_topic"]}; /reward missing at sim time {r["missing_reward_s"]} '
              f'(last stamp {r["last_stamp_s"]:g} s); recorder CPU '
              f'{r["recorder_cpu_us_per_msg"]} us/msg')
    print(f'no DDS: EpisodeBagWriter {raw["bag_writer_per_s"]:,.0f} msgs/s (fsync every 200 '
          f'in the writing thread), {raw["bag_writer_background_fsync_per_s"]:,.0f} msgs/s '
          f'(background fsync), {raw["bag_writer_no_fsync_per_s"]:,.0f} msgs/s (no fsync); '
          f'recorder callback {raw["node_callback_per_s"]:,.0f} msgs/s (wall, the bags closed '
          f'included), {raw["node_callback_thread_cpu_per_s"]:,.0f} msgs/s of its thread\'s CPU '
          f'(target {TARGET_CALLBACK_PER_S:,.0f})')

    def lost(summary: dict[str, Any]) -> Any:
        return summary.get('lost_reliable')

    out = {'benchmark': 'recorder_throughput', 'unit': 'msgs/s', 'quick': args.quick,
           'graph_s': args.graph_s, 'graph_runs': args.graph_runs, 'flood_s': args.flood_s,
           'load_procs': args.load_procs,
           'load_avg_1m': [round(load_before[0], 2), round(load_after[0], 2)],
           'graph_written_per_s': graph.get('written_per_s'),
           'graph_lost': lost(graph),
           'graph_lost_clock': graph.get('lost_clock'),
           'graph_runs_with_loss': graph.get('runs_with_loss'),
           'graph_steps_per_s': graph.get('lockstep_steps_per_s'),
           'graph_episodes_command_misplaced': graph.get('episodes_command_misplaced'),
           'loaded_written_per_s': graph_loaded.get('written_per_s'),
           'loaded_lost': lost(graph_loaded),
           'loaded_lost_clock': graph_loaded.get('lost_clock'),
           'loaded_steps_per_s': graph_loaded.get('lockstep_steps_per_s'),
           'loaded_sim_publish_retries': graph_loaded.get('sim_publish_retries'),
           'loaded_episodes_command_misplaced': graph_loaded.get('episodes_command_misplaced'),
           'flood_offered_per_s': flood.get('published_per_s'),
           'flood_written_per_s': flood.get('written_per_s'),
           'flood_lost': lost(flood),
           'paced_offered_steps_per_s': paced.get('offered_steps_per_s'),
           'paced_offered_per_s': paced.get('published_per_s'),
           'paced_written_per_s': paced.get('written_per_s'),
           'paced_lost': lost(paced),
           'bag_writer_per_s': raw['bag_writer_per_s'],
           'bag_writer_background_fsync_per_s': raw['bag_writer_background_fsync_per_s'],
           'bag_writer_no_fsync_per_s': raw['bag_writer_no_fsync_per_s'],
           'node_callback_per_s': raw['node_callback_per_s'],
           'node_callback_thread_cpu_per_s': raw['node_callback_thread_cpu_per_s'],
           'target_callback_per_s': TARGET_CALLBACK_PER_S,
           'callback_meets_target': raw['node_callback_thread_cpu_per_s'] >= TARGET_CALLBACK_PER_S,
           'graph': graph, 'graph_loaded': graph_loaded, 'graph_per_run': runs,
           'loaded_per_run': loaded, 'flood': flood, 'paced': paced, 'no_dds': raw,
           'target_lost': 0,
           'meets_target': lost(graph) == 0 and (not loaded or lost(graph_loaded) == 0),
           'flood_meets_target': lost(flood) == 0,
           'paced_meets_target': lost(paced) == 0}
    print(json.dumps(out))
    failed = [r for r in (*runs, *loaded) if 'error' in r]
    if not args.skip_flood:
        failed += [r for r in (flood, paced) if 'error' in r]
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
