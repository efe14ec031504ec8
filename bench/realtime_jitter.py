"""Control-period jitter of the arm_sim node in realtime mode (100 Hz, one step per 10 ms).

The real ``ArmSimNode`` runs in realtime mode in its own process, spun as its ``main`` spins it
(``--executor``, default its default: events; a subclass that only records
``time.monotonic_ns()`` at the entry of each timer tick and around each state publication); a
controller in another process subscribes to the three state topics and answers each /reward
with a valid command (as a learner would: the sim then also handles a command per period;
``--no-commands`` to leave it out). Both processes read CLOCK_MONOTONIC, so times compare.

Reported, over ``--duration-s`` (default 60 s; quick 10 s) from 1 s after the start (and 0.5 s
after the controller's first state: discovery may take a while), as the
deviation of each period from 10 ms (p50, p99, max of ``|period - 10 ms|``, in us):

* ``tick``: consecutive timer-callback entries inside the node (rclpy steady-clock timer);
* ``publish``: consecutive state publications inside the node (the control period the sim
  produces; a tick that ends an episode publishes two states, the terminal one and the next
  start state: only its first counts);
* ``received``: consecutive arrivals of /reward (the last of a state's messages) at the
  controller process: the period the learner sees, the headline;
* ``latency``: publication (start of the state's four messages) to arrival of its /reward;
* ``bare_timer``: a control run afterwards (quick 5 s, else 20 s): a node with nothing but a
  100 Hz steady-clock timer on the same executor, to separate what rclpy's timer and this
  machine give from what the simulator's work adds.

Also: ticks skipped (a late rcl timer is not caught up: sim time falls behind wall time), and
messages lost (stamp gaps at the controller). Target: p99 < 1 ms. The machine has 2 cores and
may be loaded by other work (the load average is reported): Python timers on a busy machine
are scheduled late whenever another runnable process holds the core, and the GIL serialises
the executor with the rest of the process.

DDS stays on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the caller set it)
in its own domain (``--domain-id``, default 62). Prints one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from arm_sim.node import ArmSimNode
from arm_sim.physics import N_ACTIONS
from arm_sim.sim_core import action_to_command
from idrrl_interfaces import arm as interfaces

sys.path.insert(0, str(Path(__file__).resolve().parent))
from graph_lockstep import Child, ros_environment

DEFAULT_DOMAIN_ID = 62
PERIOD_NS = 10_000_000
WARMUP_S = 1.0
TARGET_P99_US = 1000.0
# A period this much longer than 10 ms means the timer skipped at least one tick.
SKIP_THRESHOLD_NS = 15_000_000


# --------------------------------------------------------------------------------------------
# Roles (child processes)
# --------------------------------------------------------------------------------------------

class TimedSim(ArmSimNode):
    """ArmSimNode that records when its ticks run and when it publishes states (nothing else)."""

    def __init__(self, **kw: Any) -> None:
        self.tick_ns: list[int] = []
        self.publish_ns: list[tuple[int, int, int, int]] = []  # (start, end, stamp, status)
        super().__init__(**kw)

    def _on_tick(self) -> None:
        self.tick_ns.append(time.monotonic_ns())
        super()._on_tick()

    def _publish_state(self) -> None:
        t0 = time.monotonic_ns()
        super()._publish_state()
        t1 = time.monotonic_ns()
        snap = self.filled  # the state just published
        assert snap is not None
        self.publish_ns.append((t0, t1, snap.stamp_ns, snap.status))


def role_sim(args: argparse.Namespace) -> int:
    from idrrl_common.runtime import spin_node

    rclpy.init()
    node = TimedSim(parameter_overrides=[Parameter('mode', value='realtime'),
                                         Parameter('seed', value=0),
                                         Parameter('executor', value=args.executor)])
    try:
        spin_node(node, node.config.executor, node.stop_after(args.run_s))  # as its main does
        if node.context.ok():
            node.wait_acknowledged(5.0)  # as its main does: the controller has the last states
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        pub = np.array(node.publish_ns, dtype=np.int64).reshape(-1, 4)
        np.savez(args.out, tick_ns=np.array(node.tick_ns, dtype=np.int64), publish=pub,
                 publish_retries=np.array([node.publish_retries]))
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


class Controller(Node):
    """Subscribes to the state topics, stamps /reward arrivals, answers with a command."""

    def __init__(self, send_commands: bool) -> None:
        super().__init__('bench_controller')
        self.arrivals: list[tuple[int, int, int]] = []  # (arrival, stamp, status)
        qos = interfaces.qos_profile(interfaces.STATE_QOS)
        self.create_subscription(JointState, interfaces.JOINT_STATES, lambda m: None, qos)
        self.create_subscription(Odometry, interfaces.BALL_ODOM, lambda m: None, qos)
        self.create_subscription(Vector3Stamped, interfaces.REWARD, self._on_reward, qos)
        self._pub = self.create_publisher(Float64MultiArray, interfaces.COMMANDS,
                                          interfaces.qos_profile(interfaces.COMMAND_QOS))
        self._send = send_commands
        self._rng = random.Random(0)
        self._commands = [Float64MultiArray(data=action_to_command(a, 0.5))
                          for a in range(N_ACTIONS)]

    def _on_reward(self, msg: Vector3Stamped) -> None:
        now = time.monotonic_ns()
        status = int(msg.vector.y)
        self.arrivals.append((now, msg.header.stamp.sec * 1_000_000_000
                              + msg.header.stamp.nanosec, status))
        if self._send and status in (interfaces.STATUS_RUNNING, interfaces.STATUS_START):
            self._pub.publish(self._commands[self._rng.randrange(N_ACTIONS)])


def role_controller(args: argparse.Namespace) -> int:
    rclpy.init()
    node = Controller(not args.no_commands)
    print('READY', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        np.savez(args.out, arrivals=np.array(node.arrivals, dtype=np.int64).reshape(-1, 3))
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def role_bare(args: argparse.Namespace) -> int:
    rclpy.init()
    node = Node('bench_bare_timer')
    ticks: list[int] = []
    node.create_timer(PERIOD_NS / 1e9, lambda: ticks.append(time.monotonic_ns()),
                      clock=Clock(clock_type=ClockType.STEADY_TIME))
    done = Future()
    stop = node.create_timer(args.run_s, lambda: done.set_result(True),
                             clock=Clock(clock_type=ClockType.STEADY_TIME))
    try:
        from idrrl_common.runtime import spin_node

        spin_node(node, args.executor, done)  # as the sim node is spun, on the same executor
        stop.cancel()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        np.savez(args.out, tick_ns=np.array(ticks, dtype=np.int64))
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# --------------------------------------------------------------------------------------------
# Analysis
# --------------------------------------------------------------------------------------------

def period_stats(times_ns: np.ndarray, timer: bool = True) -> dict[str, Any]:
    """Deviation of consecutive periods from 10 ms, in us.

    ``timer``: the times are timer ticks, so a period over 15 ms is counted as skipped ticks;
    for arrivals it is only a long period (delivery was late, not necessarily a tick).
    """
    if len(times_ns) < 3:
        return {'error': f'only {len(times_ns)} events'}
    periods = np.diff(times_ns)
    dev_us = (periods - PERIOD_NS) / 1e3
    absdev = np.abs(dev_us)
    out: dict[str, Any] = {
        'periods': int(len(periods)),
        'p50_us': round(float(np.percentile(absdev, 50)), 1),
        'p99_us': round(float(np.percentile(absdev, 99)), 1),
        'max_us': round(float(absdev.max()), 1),
        'min_period_ms': round(float(periods.min()) / 1e6, 3),
        'max_period_ms': round(float(periods.max()) / 1e6, 3),
        'over_1ms': int((absdev > 1000.0).sum()),
    }
    long = periods[periods > SKIP_THRESHOLD_NS]
    if timer:
        out['skipped_ticks'] = int(np.maximum(np.rint(long / PERIOD_NS) - 1, 0).sum())
    else:
        out['over_15ms'] = int(len(long))
    return out


def latency_stats(lat_ns: np.ndarray) -> dict[str, Any]:
    if len(lat_ns) == 0:
        return {'error': 'no matched publications'}
    us = lat_ns / 1e3
    return {'p50_us': round(float(np.percentile(us, 50)), 1),
            'p99_us': round(float(np.percentile(us, 99)), 1),
            'max_us': round(float(us.max()), 1), 'matched': int(len(us))}


def analyse(sim: Any, ctl: Any, window: tuple[int, int]) -> dict[str, Any]:
    lo, hi = window
    ticks = sim['tick_ns']
    ticks = ticks[(ticks >= lo) & (ticks < hi)]
    pub = sim['publish']
    pub = pub[(pub[:, 0] >= lo) & (pub[:, 0] < hi)]
    # A tick that ends an episode publishes the terminal state and then the next START state:
    # the START one is the same tick's, not a period of its own.
    tick_pub = pub[pub[:, 3] != interfaces.STATUS_START]
    arr = ctl['arrivals']
    stamps_in_window = set(pub[:, 2].tolist())
    arr_w = arr[np.isin(arr[:, 1], list(stamps_in_window))] if len(arr) else arr
    tick_arr = arr_w[arr_w[:, 2] != interfaces.STATUS_START] if len(arr_w) else arr_w
    # Loss: published stamps of the window the controller never got.
    received = set(arr_w[:, 1].tolist()) if len(arr_w) else set()
    missing = sorted(stamps_in_window - received)
    lost = len(missing)
    first_arrival = {}
    for a, s, _ in arr_w.tolist():
        first_arrival.setdefault(s, a)
    lat = np.array([first_arrival[s] - t0 for t0, _, s, _ in pub.tolist() if s in first_arrival],
                   dtype=np.int64)
    span_ns = int(ticks[-1] - ticks[0]) if len(ticks) > 1 else 0
    return {
        'tick': period_stats(ticks),
        'publish': period_stats(tick_pub[:, 0]),
        'received': (period_stats(tick_arr[:, 0], timer=False) if len(tick_arr)
                     else {'error': 'nothing received'}),
        'latency': latency_stats(lat),
        'publish_cost_us_p50': round(float(np.percentile(pub[:, 1] - pub[:, 0], 50)) / 1e3, 1),
        'ticks': int(len(ticks)),
        'expected_ticks': int(round(span_ns / PERIOD_NS)) + 1,
        'states_published': int(len(pub)),
        'lost_at_controller': lost,
        # Where the missing stamps are (s of sim time): the first and the last.
        'lost_stamps_s': [missing[0] / 1e9, missing[-1] / 1e9] if missing else [],
        'window_stamps_s': ([min(stamps_in_window) / 1e9, max(stamps_in_window) / 1e9]
                            if stamps_in_window else []),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true', help='10 s instead of 60 s')
    p.add_argument('--duration-s', type=float, default=None)
    p.add_argument('--no-commands', action='store_true',
                   help='the controller only listens (default: it answers each state)')
    p.add_argument('--domain-id', type=int, default=DEFAULT_DOMAIN_ID)
    p.add_argument('--executor', choices=('events', 'single'), default='events',
                   help="the simulator node's executor (default: events, its default)")
    p.add_argument('--role', choices=('sim', 'controller', 'bare'), help=argparse.SUPPRESS)
    p.add_argument('--out', default='', help=argparse.SUPPRESS)
    p.add_argument('--run-s', type=float, default=0.0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.role is not None:
        ros_environment(int(os.environ.get('ROS_DOMAIN_ID', args.domain_id)))
        return {'sim': role_sim, 'controller': role_controller, 'bare': role_bare}[args.role](args)

    duration = args.duration_s or (10.0 if args.quick else 60.0)
    bare_s = 5.0 if args.quick else 20.0
    env = ros_environment(args.domain_id)
    me = [sys.executable, str(Path(__file__).resolve())]
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix='bench-realtime-jitter-') as tmp:
        work = Path(tmp)
        ctl_cmd = [*me, '--role', 'controller', '--out', str(work / 'ctl.npz')]
        if args.no_commands:
            ctl_cmd.append('--no-commands')
        ctl = Child('controller', ctl_cmd, env, work)
        sim = None
        try:
            if ctl.read_line('READY', 30.0) is None:
                print(f'the controller did not start: {ctl.tail()}', file=sys.stderr)
                return 1
            sim = Child('sim', [*me, '--role', 'sim', '--out', str(work / 'sim.npz'),
                                '--executor', args.executor,
                                '--run-s', str(WARMUP_S + duration)], env, work)
            sim.proc.wait(timeout=WARMUP_S + duration + 60.0)
            time.sleep(2.0)  # a controller behind (load) takes its backlog meanwhile
        finally:
            ctl.stop()
            if sim is not None:
                sim.stop()
        load_mid = os.getloadavg()
        bare = Child('bare', [*me, '--role', 'bare', '--out', str(work / 'bare.npz'),
                              '--executor', args.executor,
                              '--run-s', str(bare_s + WARMUP_S)], env, work)
        try:
            bare.proc.wait(timeout=bare_s + 60.0)
        finally:
            bare.stop()
        load_after = os.getloadavg()
        try:
            sim_data = dict(np.load(work / 'sim.npz'))
            ctl_data = dict(np.load(work / 'ctl.npz'))
            bare_ticks = np.load(work / 'bare.npz')['tick_ns']
        except OSError as err:
            print(f'a child wrote no data ({err}); sim: {sim.tail() if sim else ""}; '
                  f'controller: {ctl.tail()}; bare: {bare.tail()}', file=sys.stderr)
            return 1
    ticks = sim_data['tick_ns']
    if len(ticks) < 3:
        print(f'the simulator ticked {len(ticks)} times', file=sys.stderr)
        return 1
    # The window starts after the warm-up and once the controller receives (discovery may take
    # a second or more on a loaded machine: states published before it are not losses).
    arrivals = ctl_data['arrivals']
    first_arrival = int(arrivals[0, 0]) if len(arrivals) else int(ticks[0])
    lo = max(int(ticks[0] + WARMUP_S * 1e9), first_arrival + 500_000_000)
    hi = min(lo + int(duration * 1e9), int(ticks[-1]))
    res = analyse(sim_data, ctl_data, (lo, hi))
    res['window_s'] = round((hi - lo) / 1e9, 2)
    # Publishes that waited for a subscriber's acknowledgements (KEEP_ALL history full).
    res['sim_publish_retries'] = int(sim_data.get('publish_retries', np.array([0]))[0])
    bare_w = bare_ticks[bare_ticks >= (bare_ticks[0] + WARMUP_S * 1e9)] if len(bare_ticks) else []
    res['bare_timer'] = period_stats(np.asarray(bare_w, dtype=np.int64))

    print(f'realtime mode, {duration:g} s, sim executor {args.executor}, controller '
          f'{"listening only" if args.no_commands else "answering each state"}; load average '
          f'{load_before[0]:.2f} / {load_mid[0]:.2f} / {load_after[0]:.2f} (2 cores)')
    print(f'{"|period - 10 ms|":22s} {"p50 us":>8s} {"p99 us":>8s} {"max us":>9s} '
          f'{">1 ms":>6s} {"skipped*":>8s}')
    for key in ('tick', 'publish', 'received', 'bare_timer'):
        s = res[key]
        if 'error' in s:
            print(f'{key:22s} ERROR {s["error"]}')
            continue
        print(f'{key:22s} {s["p50_us"]:8.1f} {s["p99_us"]:8.1f} {s["max_us"]:9.1f} '
              f'{s["over_1ms"]:6d} {s.get("skipped_ticks", s.get("over_15ms", 0)):8d}')
    print('* ticks skipped (periods > 15 ms); received: periods > 15 ms')
    lat = res['latency']
    if 'error' not in lat:
        print(f'publish -> receive latency: p50 {lat["p50_us"]} us, p99 {lat["p99_us"]} us, '
              f'max {lat["max_us"]} us')
    print(f'window {res["window_s"]} s; ticks {res["ticks"]} of {res["expected_ticks"]} '
          'expected; states published '
          f'{res["states_published"]}, lost at the controller {res["lost_at_controller"]}')

    def p99(key: str) -> float:
        return float(res[key].get('p99_us', float('inf')))

    out = {'benchmark': 'realtime_jitter', 'unit': 'us', 'period_ms': 10.0,
           'duration_s': duration, 'quick': args.quick, 'commands': not args.no_commands,
           'sim_executor': args.executor,
           'deployment': 'sim and controller in separate processes',
           'load_avg_1m': [round(x[0], 2) for x in (load_before, load_mid, load_after)],
           **{f'{k}_p99_us': p99(k) for k in ('tick', 'publish', 'received', 'bare_timer')},
           'detail': res, 'target_p99_us': TARGET_P99_US,
           'meets_target_received': p99('received') < TARGET_P99_US,
           'meets_target_in_node': p99('publish') < TARGET_P99_US,
           'meets_target': p99('received') < TARGET_P99_US and p99('publish') < TARGET_P99_US}
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
