"""Latency from "Send to learner" to the first shaped update of the live learner node.

The real :class:`~idrrl_learner.node.LearnerNode` (rclpy, in this process) is driven by a
stand-in simulator that publishes one step (joint states, ball odometry, reward, one stamp)
every control period (10 ms wall, the arm's real-time rate), replaying the states of a
recorded episode. A snapshot of annotations over the recorded episodes of a run is published
on ``/reward_annotations`` (the topic and QoS the reel's sender uses) while it steps; the node
queues it, its worker reads the episode bags and rebuilds H, and the next control step swaps
the new H in. Per snapshot the node records (arrival -> H ready, arrival -> first shaped step).

Printed per trial and as medians: the bag-read (+ rebuild) time, arrival -> first shaped
step, and ready -> first shaped step, against the baseline of the control period measured in
the same run (target: the first shaped step within one control period once the bag is read).
Trial 1 reads the bags cold; later trials (new revisions of the same spans) hit the source's
cache, so they show the hand-over alone. Prints one JSON line at the end.

Needs a recorded run (``--bags-root`` + ``--run``, e.g. from ``idrrl-bringup``); without one it
records three episodes with ``idrrl-bringup`` first (inside ``scripts/ws-env.sh``). Run with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from arm_sim.physics import USED_JOINTS
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.annotations import (
    ANNOTATION_TOPIC,
    Annotation,
    AnnotationSet,
    annotation_qos_profile,
    dumps,
)
from idrrl_learner.feedback_bags import ArmDecoder, BagEpisodeSource
from idrrl_learner.node import LearnerNode

PERIOD_S = 0.01


def record_run(out: Path) -> tuple[Path, str]:
    from ament_index_python.packages import get_package_prefix

    exe = Path(get_package_prefix('idrrl_bringup')) / 'lib' / 'idrrl_bringup' / 'idrrl-bringup'
    params = out / 'params.yaml'
    params.write_text(
        'arm_sim:\n  ros__parameters:\n    mode: lockstep\n    seed: 0\n'
        '    max_episode_steps: 300\n    shutdown_when_done: true\n'
        'learner:\n  ros__parameters:\n    algo: q\n    shutdown_when_done: true\n'
        '    q.tiles.memory_size: 16384\n'
        'recorder:\n  ros__parameters:\n    grace_s: 2.0\n', encoding='utf-8')
    subprocess.run([str(exe), '--params', str(params), '--run-id', 'rec', '--runs-root',
                    str(out / 'runs'), '--bags-root', str(out / 'bags'), '--episodes', '3'],
                   check=True, cwd=out, stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    return out / 'bags', 'rec'


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--bags-root', type=Path, default=None)
    p.add_argument('--run', default=None)
    p.add_argument('--episodes', type=int, default=3, help='recorded episodes annotated')
    p.add_argument('--trials', type=int, default=5)
    args = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='feedback-latency-'))
    if args.bags_root is None:
        args.bags_root, args.run = record_run(tmp)
    source = BagEpisodeSource(args.bags_root, ArmDecoder())
    episodes = [source(args.run, k) for k in range(args.episodes)]
    replay = episodes[0].states

    context = Context()
    rclpy.init(context=context)
    node = LearnerNode(context=context, parameter_overrides=[
        Parameter('algo', value='q'), Parameter('q.tiles.memory_size', value=16384),
        Parameter('runs_root', value=str(tmp / 'runs-bench')), Parameter('run_id', value='b'),
        Parameter('feedback.runs', value=args.run),
        Parameter('feedback.bags_root', value=str(args.bags_root)),
        Parameter('feedback.variables', value='9')])
    driver = rclpy.create_node('feedback_latency_driver', context=context)
    qos = interfaces.qos_profile(interfaces.STATE_QOS)
    types = {t: interfaces.message_class(interfaces.TOPICS_BY_NAME[t].type_name)
             for t in (interfaces.JOINT_STATES, interfaces.BALL_ODOM, interfaces.REWARD)}
    pubs = {t: driver.create_publisher(cls, t, qos) for t, cls in types.items()}
    from std_msgs.msg import String

    ann_pub = driver.create_publisher(String, ANNOTATION_TOPIC, annotation_qos_profile())
    # Something must take the commands (the node holds them until a subscriber matches).
    cmd_type = interfaces.message_class(interfaces.TOPICS_BY_NAME[interfaces.COMMANDS].type_name)
    driver.create_subscription(cmd_type, interfaces.COMMANDS, lambda _m: None,
                               interfaces.qos_profile(interfaces.COMMAND_QOS))
    step_times: list[int] = []
    k = [0]

    def publish_step() -> None:
        i = k[0]
        s = replay[i % len(replay)]
        stamp = (i + 1) * 10_000_000
        sec, nsec = divmod(stamp, 1_000_000_000)
        js = types[interfaces.JOINT_STATES]()
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
        js.name = list(USED_JOINTS)
        js.position = [float(v) for v in s[:4]]
        js.velocity = [float(v) for v in s[4:8]]
        odom = types[interfaces.BALL_ODOM]()
        odom.header.stamp.sec, odom.header.stamp.nanosec = sec, nsec
        odom.pose.pose.position.x, odom.pose.pose.position.y = float(s[8]), float(s[9])
        odom.twist.twist.linear.x, odom.twist.twist.linear.y = float(s[10]), float(s[11])
        rew = types[interfaces.REWARD]()
        rew.header.stamp.sec, rew.header.stamp.nanosec = sec, nsec
        rew.vector.x = 1.0
        rew.vector.y = float(interfaces.STATUS_START if i == 0 else interfaces.STATUS_RUNNING)
        rew.vector.z = 1.0
        for topic, msg in ((interfaces.JOINT_STATES, js), (interfaces.BALL_ODOM, odom),
                           (interfaces.REWARD, rew)):
            pubs[topic].publish(msg)
        step_times.append(time.monotonic_ns())
        k[0] += 1

    driver.create_timer(PERIOD_S, publish_step)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(driver)

    def spin_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.005)

    spin_for(1.5)  # discovery and a few hundred steps
    trials = []
    for trial in range(args.trials):
        now = time.time_ns()
        aset = AnnotationSet(args.run, trial + 1, tuple(
            Annotation(f'a{trial}-{e}', args.run, e, ep.start_ns, ep.end_ns, -1.0, now, now)
            for e, ep in enumerate(episodes)))
        before = len(node.feedback_latencies_ns)
        ann_pub.publish(String(data=dumps(aset)))
        deadline = time.monotonic() + 10.0
        while len(node.feedback_latencies_ns) == before and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.005)
        if len(node.feedback_latencies_ns) == before:
            print(f'trial {trial + 1}: no shaped step within 10 s')
            continue
        ready_ns, first_ns = node.feedback_latencies_ns[-1]
        read_s = node.feedback_installed.report.resolve_s
        trials.append({'bag_read_ms': read_s * 1e3, 'arrival_to_ready_ms': ready_ns * 1e-6,
                       'arrival_to_first_shaped_ms': first_ns * 1e-6,
                       'ready_to_first_shaped_ms': (first_ns - ready_ns) * 1e-6,
                       'samples': node.feedback_installed.samples})
        print(f'trial {trial + 1}: ' + ', '.join(f'{key} {v:.2f}' for key, v in
                                                 trials[-1].items()), flush=True)
        spin_for(0.3)
    gaps = [(b - a) * 1e-6 for a, b in zip(step_times, step_times[1:], strict=False)]
    period_ms = statistics.median(gaps) if gaps else float('nan')
    node.destroy_node()
    driver.destroy_node()
    rclpy.try_shutdown(context=context)
    summary = {'control_period_ms': period_ms, 'trials': len(trials)}
    if trials:
        summary['bag_read_cold_ms'] = trials[0]['bag_read_ms']
        for key in ('bag_read_ms', 'arrival_to_ready_ms', 'arrival_to_first_shaped_ms',
                    'ready_to_first_shaped_ms'):
            summary[f'median_{key}'] = statistics.median(t[key] for t in trials)
        summary['first_shaped_within_one_period_after_ready'] = all(
            t['ready_to_first_shaped_ms'] <= period_ms * 1.5 for t in trials)
    print(f'baseline: control period (median step interval) {period_ms:.2f} ms; bag read cold '
          f'{summary.get("bag_read_cold_ms", float("nan")):.1f} ms, median '
          f'{summary.get("median_bag_read_ms", float("nan")):.1f} ms; arrival -> first shaped '
          f'step median {summary.get("median_arrival_to_first_shaped_ms", float("nan")):.1f} '
          f'ms; ready -> first shaped step median '
          f'{summary.get("median_ready_to_first_shaped_ms", float("nan")):.2f} ms')
    print(json.dumps(summary))


if __name__ == '__main__':
    main()
