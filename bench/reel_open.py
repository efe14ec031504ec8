"""Reel open benchmark: time to a full timeline from the MCAP indexes vs decoding every message.

One run, one generated bag (in a temporary directory, removed afterwards):

1. :func:`generate_bag` writes an episode bag of ``--messages`` messages (default 1,000,000;
   ``--quick`` 100,000) with the project's writer (:class:`idrrl_bags.writer.EpisodeBagWriter`,
   default chunking: a chunk per 200 messages / 256 KiB / 0.5 s of bag time, as the recorder
   writes; fsync off, it is a temp file). The stream is the graph's at 100 Hz, per step: the
   command, ``/clock``, ``/joint_states`` (6 joints), ``/ball/odom``, ``/reward``, plus
   ``/episode/events`` at each episode start and end (an episode per 60 s); sizes are the
   real messages' (serialized with the rosbags typestore), log time = the header stamp.
2. **index**: ``reel_annotator.bagmodel.EpisodeBag(path)`` — summary + message indexes, the
   whole per-topic timeline (``stamps_ns`` of every message), nothing decoded.
3. **full decode** (rqt_bag's approach): read every message with the rosbags reader and
   deserialize it with the typestore, collecting per-topic stamps to build the same timeline.

Both timelines are checked to be equal (per-topic counts and stamps). Prints the two times,
the ratio and the peak RSS growth of the index open (VmHWM reset through
``/proc/self/clear_refs`` before the open; falls back to ``ru_maxrss`` growth) and one JSON line
(``RESULT {...}``). Targets: index open < 1 s and >= 20x faster than the full decode.

``generate_bag`` is importable (``bench/reel_frames.py`` reuses it).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import resource
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from arm_sim.physics import JOINT_NAMES
from idrrl_bags.writer import BagInfo, EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.cdr import CdrTemplate, default_typestore

RESULT_PREFIX = 'RESULT '
FULL_MESSAGES = 1_000_000
QUICK_MESSAGES = 100_000
STEP_NS = 10_000_000
EPISODE_STEPS = 6000  # the arm's 60 s limit at 100 Hz
TARGET_OPEN_S = 1.0
TARGET_RATIO = 20.0
_STAMP_MARK = (0x5EC5, 0x0A05)


# --------------------------------------------------------------------------------------------
# The bag
# --------------------------------------------------------------------------------------------

class _Template:
    """A serialized message (:class:`~idrrl_interfaces.cdr.CdrTemplate`) with the slots of its
    stamp and of a few float64 fields, found by their marks."""

    def __init__(self, raw: bytes, stamped: bool, floats: dict[str, float]) -> None:
        self.cdr = CdrTemplate(raw)
        self.stamp = self.cdr.slot('iI', _STAMP_MARK) if stamped else None
        self.floats = {name: self.cdr.slot('d', (mark,)) for name, mark in floats.items()}

    def fill(self, stamp_ns: int, **values: float) -> bytes:
        slots = [(self.floats[name], (value,)) for name, value in values.items()]
        if self.stamp is not None:
            slots.append((self.stamp, divmod(stamp_ns, 10**9)))
        return self.cdr.fill(*slots)


def _templates() -> dict[str, _Template]:
    """One template per topic of the graph, with markers to find the fields to vary."""
    ts = default_typestore()
    t = ts.types

    def header(frame: str) -> Any:
        # A distinctive stamp so that its offset can be found (then overwritten per message).
        return t['std_msgs/msg/Header'](t['builtin_interfaces/msg/Time'](*_STAMP_MARK), frame)

    def ser(msg: Any, type_name: str) -> bytes:
        return bytes(ts.serialize_cdr(msg, type_name))

    markers = [1000.0 + i for i in range(6)]
    js = t['sensor_msgs/msg/JointState'](
        header(ifc.BASE_FRAME), list(JOINT_NAMES), np.array(markers), np.full(6, 0.01),
        np.array([], dtype=np.float64))
    js_raw = ser(js, 'sensor_msgs/msg/JointState')
    g = t
    odom = g['nav_msgs/msg/Odometry'](
        header(ifc.PLATE_FRAME), ifc.BALL_FRAME,
        g['geometry_msgs/msg/PoseWithCovariance'](
            g['geometry_msgs/msg/Pose'](g['geometry_msgs/msg/Point'](2001.0, 2002.0, 0.0),
                                        g['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0)),
            np.zeros(36)),
        g['geometry_msgs/msg/TwistWithCovariance'](
            g['geometry_msgs/msg/Twist'](g['geometry_msgs/msg/Vector3'](2003.0, 2004.0, 0.0),
                                         g['geometry_msgs/msg/Vector3'](0.0, 0.0, 0.0)),
            np.zeros(36)))
    odom_raw = ser(odom, 'nav_msgs/msg/Odometry')
    reward = g['geometry_msgs/msg/Vector3Stamped'](
        header(ifc.PLATE_FRAME), g['geometry_msgs/msg/Vector3'](3001.0, 3002.0, 3003.0))
    reward_raw = ser(reward, 'geometry_msgs/msg/Vector3Stamped')
    clock_raw = ser(g['rosgraph_msgs/msg/Clock'](g['builtin_interfaces/msg/Time'](*_STAMP_MARK)),
                    'rosgraph_msgs/msg/Clock')
    command = g['std_msgs/msg/Float64MultiArray'](
        g['std_msgs/msg/MultiArrayLayout']([], 0), np.array([4001.0, 0.0, 0.0, 0.0]))
    command_raw = ser(command, 'std_msgs/msg/Float64MultiArray')
    return {
        ifc.JOINT_STATES: _Template(js_raw, True, {f'q{i}': m for i, m in enumerate(markers)}),
        ifc.BALL_ODOM: _Template(odom_raw, True, {'x': 2001.0, 'y': 2002.0, 'vx': 2003.0,
                                                  'vy': 2004.0}),
        ifc.REWARD: _Template(reward_raw, True, {'reward': 3001.0, 'status': 3002.0,
                                                 'episode': 3003.0}),
        ifc.CLOCK: _Template(clock_raw, True, {}),
        ifc.COMMANDS: _Template(command_raw, False, {'a0': 4001.0}),
    }


def _event_cdr(doc: dict[str, Any]) -> bytes:
    ts = default_typestore()
    return bytes(ts.serialize_cdr(ts.types['std_msgs/msg/String'](json.dumps(doc)),
                                  'std_msgs/msg/String'))


def generate_bag(path: str | os.PathLike[str], n_messages: int = FULL_MESSAGES, *,
                 seed: int = 0, episode_steps: int = EPISODE_STEPS,
                 flush: FlushPolicy | None = None) -> BagInfo:
    """Write an episode bag of exactly ``n_messages`` messages at ``path`` (a new directory).

    The graph's stream at 100 Hz (see the module docstring), values from a seeded random
    walk (``np.random.default_rng(seed)``); log time = header stamp, starting at 1 s.
    """
    if n_messages < 1:
        msg = f'n_messages must be >= 1, got {n_messages}'
        raise ValueError(msg)
    rng = np.random.default_rng(seed)
    tpl = _templates()
    policy = flush if flush is not None else FlushPolicy(fsync=False)
    types = {t.name: t.type_name for t in ifc.TOPICS}
    writer = EpisodeBagWriter(path, [TopicInfo.from_spec(t) for t in ifc.TOPICS], flush=policy)
    written = 0

    def put(topic: str, stamp: int, raw: bytes) -> bool:
        nonlocal written
        if written >= n_messages:
            return False
        writer.write(topic, types[topic], stamp, raw)
        written += 1
        return True

    try:
        stamp = 1_000_000_000
        episode, step, ret = 1, 0, 0.0
        q = np.zeros(6)
        ball = np.zeros(2)
        walk = rng.normal(0.0, 1e-3, size=(65536, 8))
        k = 0
        put(ifc.EPISODE_EVENTS, stamp, _event_cdr(
            {'event': 'start', 'episode': episode, 'stamp_ns': stamp, 'steps': 0, 'return': 0.0,
             'reason': 'running'}))
        while written < n_messages:
            d = walk[k % walk.shape[0]]
            k += 1
            q[1:5] += d[:4]
            ball += d[4:6]
            start = step == 0
            r = 0.0 if start else -float(np.hypot(ball[0], ball[1]))
            status = ifc.STATUS_START if start else ifc.STATUS_RUNNING
            if not start:
                put(ifc.COMMANDS, stamp, tpl[ifc.COMMANDS].fill(stamp, a0=0.5))
            put(ifc.CLOCK, stamp, tpl[ifc.CLOCK].fill(stamp))
            put(ifc.JOINT_STATES, stamp, tpl[ifc.JOINT_STATES].fill(
                stamp, **{f'q{i}': float(q[i]) for i in range(6)}))
            put(ifc.BALL_ODOM, stamp, tpl[ifc.BALL_ODOM].fill(
                stamp, x=float(ball[0]), y=float(ball[1]), vx=float(d[6]), vy=float(d[7])))
            put(ifc.REWARD, stamp, tpl[ifc.REWARD].fill(
                stamp, reward=r, status=float(status), episode=float(episode)))
            ret += r
            step += 1
            if step > episode_steps:
                put(ifc.EPISODE_EVENTS, stamp, _event_cdr(
                    {'event': 'end', 'episode': episode, 'stamp_ns': stamp, 'steps': step - 1,
                     'return': ret, 'reason': 'time_limit'}))
                episode, step, ret = episode + 1, 0, 0.0
                stamp += STEP_NS
                put(ifc.EPISODE_EVENTS, stamp, _event_cdr(
                    {'event': 'start', 'episode': episode, 'stamp_ns': stamp, 'steps': 0,
                     'return': 0.0, 'reason': 'running'}))
                ball[:] = 0.0
                continue
            stamp += STEP_NS
    finally:
        info = writer.close()
    return info


# --------------------------------------------------------------------------------------------
# Measurements
# --------------------------------------------------------------------------------------------

def _status_kib(field: str) -> int | None:
    try:
        with open('/proc/self/status', encoding='ascii') as handle:
            for line in handle:
                if line.startswith(field + ':'):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False if not possible."""
    try:
        with open('/proc/self/clear_refs', 'w', encoding='ascii') as handle:
            handle.write('5')
    except OSError:
        return False
    return True


def time_index_open(bag: Path) -> tuple[float, dict[str, np.ndarray], dict[str, Any]]:
    """Open with the bag model; returns (seconds, per-topic stamps, memory figures)."""
    from reel_annotator.bagmodel import EpisodeBag

    gc.collect()
    can_reset = _reset_peak()
    rss0 = _status_kib('VmRSS')
    maxrss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    model = EpisodeBag(bag)
    stamps = {name: track.stamps_ns for name, track in model.tracks.items()}
    elapsed = time.perf_counter() - t0
    if can_reset and rss0 is not None:
        peak = _status_kib('VmHWM')
        growth_kib = (peak - rss0) if peak is not None else None
        method = 'VmHWM after clear_refs'
    else:
        growth_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - maxrss0
        method = 'ru_maxrss growth (a lower bound if an earlier peak was higher)'
    held_kib = (_status_kib('VmRSS') or 0) - (rss0 or 0)
    memory = {'peak_rss_growth_mib': None if growth_kib is None else growth_kib / 1024,
              'rss_held_mib': held_kib / 1024, 'method': method,
              'index_bytes_per_message': 12, 'salvaged': model.salvaged,
              'warnings': list(model.warnings)}
    model.close()
    return elapsed, stamps, memory


def time_full_decode(bag: Path) -> tuple[float, dict[str, np.ndarray]]:
    """rqt_bag's approach: read and deserialize every message to build the per-topic index."""
    from rosbags.rosbag2 import Reader

    ts = default_typestore()
    t0 = time.perf_counter()
    stamps: dict[str, list[int]] = defaultdict(list)
    with Reader(bag) as reader:
        for conn, stamp, raw in reader.messages():
            ts.deserialize_cdr(raw, conn.msgtype)
            stamps[conn.topic].append(stamp)
    out = {k: np.sort(np.asarray(v, dtype=np.int64)) for k, v in stamps.items()}
    return time.perf_counter() - t0, out


def same_timeline(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    keys = {k for k, v in a.items() if v.size} | {k for k, v in b.items() if v.size}
    return all(np.array_equal(a.get(k, np.zeros(0, np.int64)), b.get(k, np.zeros(0, np.int64)))
               for k in keys)


def run(n_messages: int, work: Path) -> dict[str, Any]:
    bag = work / 'bench_bag'
    t0 = time.perf_counter()
    info = generate_bag(bag, n_messages)
    gen_s = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in bag.iterdir())
    open_s, index_stamps, memory = time_index_open(bag)
    # A second open: the page cache is warm for both measurements alike (the decode reads
    # the whole file, which the generator just wrote).
    open2_s, _, _ = time_index_open(bag)
    decode_s, decode_stamps = time_full_decode(bag)
    ratio = decode_s / open_s if open_s > 0 else math.inf
    return {
        'messages': info.message_count, 'bag_bytes': size, 'generate_s': round(gen_s, 2),
        'index_open_s': round(open_s, 4), 'index_open_again_s': round(open2_s, 4),
        'full_decode_s': round(decode_s, 3), 'speedup': round(ratio, 1),
        'timelines_equal': same_timeline(index_stamps, decode_stamps),
        'target_open_s': TARGET_OPEN_S, 'target_speedup': TARGET_RATIO,
        'open_meets_target': open_s < TARGET_OPEN_S, 'speedup_meets_target': ratio >= TARGET_RATIO,
        **{k: v for k, v in memory.items() if k != 'warnings'},
        'model_warnings': memory['warnings'],
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n', 1)[0])
    parser.add_argument('--quick', action='store_true',
                        help=f'{QUICK_MESSAGES:,} messages instead of {FULL_MESSAGES:,}')
    parser.add_argument('--messages', type=int, default=None, help='message count (overrides)')
    parser.add_argument('--dir', type=Path, default=None,
                        help='work directory (default: a temporary one, removed afterwards)')
    args = parser.parse_args(argv)
    n = args.messages or (QUICK_MESSAGES if args.quick else FULL_MESSAGES)
    if args.dir is not None:
        args.dir.mkdir(parents=True, exist_ok=True)
        result = run(n, Path(tempfile.mkdtemp(dir=args.dir)))
    else:
        with tempfile.TemporaryDirectory(prefix='reel_open_') as tmp:
            result = run(n, Path(tmp))
    print(f"bag: {result['messages']:,} messages, {result['bag_bytes'] / 2**20:.1f} MiB "
          f"(generated in {result['generate_s']} s)")
    print(f"index open (bagmodel, full timeline): {result['index_open_s']:.3f} s "
          f"(again: {result['index_open_again_s']:.3f} s; target < {TARGET_OPEN_S} s)")
    print(f"full decode (rqt_bag's approach):      {result['full_decode_s']:.2f} s")
    print(f"speedup: {result['speedup']}x (target >= {TARGET_RATIO:.0f}x); "
          f"timelines equal: {result['timelines_equal']}")
    growth = result['peak_rss_growth_mib']
    print(f"peak RSS growth of the open: "
          f"{'n/a' if growth is None else f'{growth:.1f} MiB'} ({result['method']}); "
          f"held after the open: {result['rss_held_mib']:.1f} MiB")
    print(RESULT_PREFIX + json.dumps(result), flush=True)
    ok = result['timelines_equal']
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
