"""What /arm/markers costs: lockstep step rate and bag bytes, without markers and with them every
1, 5 and 10 steps (the simulator's ``markers_every_n_steps``; docs/visualization.md).

Per config, three processes on loopback-only DDS in their own domain (``--domain-id``, default
64): the recorder (``python -m idrrl_bags.recorder_node``, default parameters), the real
``arm_sim`` node in lockstep (``start_subscribers`` 1: it begins once the recorder is matched;
``max_episode_steps`` 500, as bringup's demonstration) and the minimal responder of
``graph_lockstep.py`` (random actions: the ball falls within a few hundred steps). The
responder measures the step rate over ``--measure-s`` after ``--warmup-s``; then the simulator
and the recorder are stopped with SIGINT (their clean shutdown) and the bags are read:

* ``bag_bytes_per_step``: every MCAP file of the run (on disk) / the steps recorded;
* ``episode_fixed_bytes`` and ``episode_bytes_per_step``: a least-squares line through the
  complete episodes' file sizes against their steps (a bag's fixed part is its schemas,
  metadata and index; the slope is what each step adds), and from them the size of a 500-step
  and of a 6000-step (60 s, the thesis's limit) episode;
* ``message_bytes_per_step`` per topic: the CDR bytes of the messages alone.

Configs are interleaved round by round (``--rounds``, default 2), and the medians are
reported: the machine is shared, rates move with its load (printed before and after).

``publish_cost`` (in one process, ``--cost-steps`` steps): the simulator's CPU time (its thread
only, ``time.thread_time``) per step for the physics and the four state messages, and per
marker message (scene, encoding, publish), with a raw subscriber to every topic matched in a
second context: the median per call, which a loaded machine moves much less than the
closed-loop rate; from them the cost per step of each ``N``.

Prints one JSON line at the end. About 15 s per config and round, plus ~20 s.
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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

sys.path.insert(0, str(Path(__file__).resolve().parent))
from graph_lockstep import Child, ros_environment

from idrrl_bags.run_index import read_run_index
from idrrl_interfaces import arm as interfaces

DEFAULT_DOMAIN_ID = 64
EPISODE_STEPS = 500
# name -> the simulator's marker parameters
CONFIGS: dict[str, dict[str, Any]] = {
    'no_markers': {'publish_markers': 'false'},
    'every_1': {'markers_every_n_steps': 1},
    'every_5': {'markers_every_n_steps': 5},
    'every_10': {'markers_every_n_steps': 10},
}


def fit_line(xs: Sequence[float], ys: Sequence[float]) -> tuple[float, float] | None:
    """Least squares ``y = a + b x``: ``(a, b)``, or None with fewer than 2 distinct x."""
    if len(set(xs)) < 2:
        return None
    mx, my = statistics.fmean(xs), statistics.fmean(ys)
    b = (sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True))
         / sum((x - mx) ** 2 for x in xs))
    return my - b * mx, b


def bag_report(run_dir: Path) -> dict[str, Any]:
    index = read_run_index(run_dir)
    total_bytes = 0
    total_steps = 0
    sizes: list[float] = []
    steps: list[float] = []
    data: Counter[str] = Counter()
    counts: Counter[str] = Counter()
    for record in index.episodes:
        files = sorted((run_dir / record.path).glob('*.mcap'))
        size = sum(f.stat().st_size for f in files)
        total_bytes += size
        total_steps += record.steps or 0
        for f in files:
            with f.open('rb') as handle:
                for _, channel, message in make_reader(handle).iter_messages():
                    data[channel.topic] += len(message.data)
                    counts[channel.topic] += 1
        if record.end_reason in ('fell', 'time_limit') and record.steps:
            sizes.append(size)
            steps.append(record.steps)
    out: dict[str, Any] = {
        'episodes': len(index.episodes), 'steps': total_steps,
        'bag_bytes_per_step': round(total_bytes / total_steps, 1) if total_steps else None,
        'mean_steps_per_episode': round(statistics.fmean(steps), 1) if steps else None,
        'message_bytes_per_step': {t: round(n / total_steps, 1) for t, n in sorted(data.items())}
        if total_steps else {},
        'marker_messages': counts[interfaces.MARKERS],
        'marker_bytes_per_message': (round(data[interfaces.MARKERS] / counts[interfaces.MARKERS])
                                     if counts[interfaces.MARKERS] else 0),
    }
    line = fit_line(steps, sizes)
    if line is not None:
        a, b = line
        out.update({'episode_fixed_bytes': round(a), 'episode_bytes_per_step': round(b, 1),
                    'episode_500_steps_bytes': round(a + 500 * b),
                    'episode_6000_steps_bytes': round(a + 6000 * b)})
    return out


def run_config(name: str, round_no: int, args: argparse.Namespace, env: dict[str, str],
               work: Path) -> dict[str, Any]:
    run_id = f'{name}-{round_no}'
    recorder = Child(f'{run_id}-recorder', [
        sys.executable, '-m', 'idrrl_bags.recorder_node', '--ros-args',
        '-p', f'bags_root:={work / "bags"}', '-p', f'run_id:={run_id}'], env, work)
    sim_cmd = [sys.executable, '-m', 'arm_sim.node', '--ros-args']
    for key, value in {'mode': 'lockstep', 'seed': round_no, 'start_subscribers': 1,
                       'max_episode_steps': EPISODE_STEPS, 'lockstep_republish_s': 0.2,
                       **CONFIGS[name]}.items():
        sim_cmd += ['-p', f'{key}:={value}']
    sim = Child(f'{run_id}-sim', sim_cmd, env, work)
    responder = Child(f'{run_id}-responder', [
        sys.executable, str(Path(__file__).resolve().parent / 'graph_lockstep.py'),
        '--executor', 'events', '--role', 'responder', '--warmup-s', str(args.warmup_s),
        '--measure-s', str(args.measure_s), '--seed', str(round_no), '--peer-pid',
        str(sim.pid)], env, work)
    try:
        result = responder.wait_result(60.0 + args.warmup_s + args.measure_s)
    finally:
        responder.stop()
        sim.stop(20.0)
        recorder.stop(40.0)  # SIGINT: it takes the backlog, then closes every bag
    if 'error' in result:
        return {'error': result['error']}
    out = {'steps_per_s': round(result['steps_per_s'], 1),
           'sim_cpu_us_per_step': round(result.get('peer_cpu_us_per_step', float('nan')), 1)}
    out.update(bag_report(work / 'bags' / run_id))
    return out


def publish_cost(steps: int) -> dict[str, Any]:
    """Median thread CPU (us) of a step's publish work and of one marker message."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from arm_sim.node import ArmSimNode

    sim_ctx, sink_ctx = Context(), Context()
    rclpy.init(context=sim_ctx)
    rclpy.init(context=sink_ctx)
    sink = rclpy.create_node('bench_markers_sink', context=sink_ctx)
    for t in interfaces.TOPICS:
        if t.name != interfaces.COMMANDS:
            sink.create_subscription(interfaces.message_class(t.type_name), t.name,
                                     lambda _: None, interfaces.qos_profile(t.qos), raw=True)
    # Markers on but never due by themselves: the loop publishes them explicitly.
    sim = ArmSimNode(context=sim_ctx, parameter_overrides=[Parameter(k, value=v) for k, v in {
        'markers_every_n_steps': 10**9, 'start_subscribers': 1, 'lockstep_republish_s': 0.0,
        'max_episode_steps': 10**6, 'ball_start': 'middle'}.items()])
    sim_exec, sink_exec = SingleThreadedExecutor(context=sim_ctx), SingleThreadedExecutor(
        context=sink_ctx)
    sim_exec.add_node(sim)
    sink_exec.add_node(sink)
    step_ns: list[int] = []
    marker_ns: list[int] = []
    try:
        deadline = time.monotonic() + 30.0
        while not sim.core.started or sim._markers_pub.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                return {'error': 'the sink did not match within 30 s'}
            sim_exec.spin_once(timeout_sec=0.01)
            sink_exec.spin_once(timeout_sec=0.001)
        for i in range(steps):
            t0 = time.thread_time_ns()
            sim._publish(sim.core.step(i % 2))  # physics and the state messages
            t1 = time.thread_time_ns()
            sim._publish_markers(sim.filled)   # scene, encoding, publish
            marker_ns.append(time.thread_time_ns() - t1)
            step_ns.append(t1 - t0)
            for _ in range(8):  # the sink takes what came (KEEP_ALL: it must keep up)
                sink_exec.spin_once(timeout_sec=0)
    finally:
        sim_exec.shutdown()
        sink_exec.shutdown()
        sim.destroy_node()
        sink.destroy_node()
        rclpy.try_shutdown(context=sim_ctx)
        rclpy.try_shutdown(context=sink_ctx)
    step_us = statistics.median(step_ns) / 1000
    marker_us = statistics.median(marker_ns) / 1000
    return {'steps': steps, 'step_publish_us': round(step_us, 1),
            'marker_message_us': round(marker_us, 1),
            'per_step_us': {f'every_{n}': round(marker_us / n, 1) for n in (1, 5, 10)},
            'per_step_x_step': {f'every_{n}': round(marker_us / n / step_us, 3)
                                for n in (1, 5, 10)}}


def summarize(results: list[dict[str, Any]]) -> dict[str, Any]:
    good = [r for r in results if 'error' not in r]
    if not good:
        return {'error': results[-1]['error'] if results else 'no result'}
    out: dict[str, Any] = {'rounds': [r['steps_per_s'] for r in good]}
    for key in ('steps_per_s', 'sim_cpu_us_per_step', 'bag_bytes_per_step',
                'episode_fixed_bytes', 'episode_bytes_per_step', 'episode_500_steps_bytes',
                'episode_6000_steps_bytes', 'marker_bytes_per_message'):
        values = [r[key] for r in good if r.get(key) is not None]
        if values:
            out[key] = round(statistics.median(values), 1)
    out['message_bytes_per_step'] = good[len(good) // 2]['message_bytes_per_step']
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--rounds', type=int, default=2)
    p.add_argument('--warmup-s', type=float, default=1.0)
    p.add_argument('--measure-s', type=float, default=4.0)
    p.add_argument('--domain-id', type=int, default=DEFAULT_DOMAIN_ID)
    p.add_argument('--only', nargs='*', default=None, choices=list(CONFIGS))
    p.add_argument('--keep', default=None, help='keep the bags and logs in this directory')
    p.add_argument('--cost-steps', type=int, default=3000,
                   help='steps of the in-process publish_cost measurement (0: skip it)')
    args = p.parse_args(argv)
    env = ros_environment(args.domain_id)
    names = args.only or list(CONFIGS)
    load_before = os.getloadavg()[0]
    per: dict[str, list[dict[str, Any]]] = {n: [] for n in names}
    with tempfile.TemporaryDirectory(prefix='bench-arm-markers-') as tmp:
        work = Path(args.keep or tmp)
        work.mkdir(parents=True, exist_ok=True)
        for round_no in range(args.rounds):
            for name in names:
                t0 = time.monotonic()
                result = run_config(name, round_no, args, env, work)
                per[name].append(result)
                what = (f'ERROR {result["error"]}' if 'error' in result else
                        f'{result["steps_per_s"]:7,.0f} steps/s, '
                        f'{result.get("bag_bytes_per_step")} bag bytes/step')
                print(f'round {round_no} {name:10s} {what} ({time.monotonic() - t0:.0f} s)',
                      flush=True)
    out: dict[str, Any] = {'benchmark': 'arm_markers', 'episode_steps': EPISODE_STEPS,
                           'measure_s': args.measure_s, 'rounds': args.rounds,
                           'load_avg_1m': [round(load_before, 2),
                                           round(os.getloadavg()[0], 2)]}
    for name in names:
        out[name] = summarize(per[name])
    if args.cost_steps > 0:
        out['publish_cost'] = publish_cost(args.cost_steps)
        print(f'publish_cost: {out["publish_cost"]}', flush=True)
    base = out.get('no_markers', {})
    for name in names:
        entry = out[name]
        if name != 'no_markers' and 'steps_per_s' in entry and 'steps_per_s' in base:
            entry['rate_x_no_markers'] = round(entry['steps_per_s'] / base['steps_per_s'], 3)
            if base.get('bag_bytes_per_step'):
                entry['bag_bytes_x_no_markers'] = round(
                    entry['bag_bytes_per_step'] / base['bag_bytes_per_step'], 3)
    print(json.dumps(out))
    return 1 if any('error' in out[n] for n in [*names, 'publish_cost'] if n in out) else 0


if __name__ == '__main__':
    sys.exit(main())
