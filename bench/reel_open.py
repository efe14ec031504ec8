"""Reel open benchmark: time to a full timeline from the MCAP indexes, against the bag size and
against two baselines measured in the same run.

For each size of ``--sizes`` (default 100,000, 1,000,000, 2,000,000 and 5,000,000 messages;
``--quick``: 10,000 and 100,000), in a temporary directory (each bag removed once measured):

1. :func:`generate_bag` writes an episode bag of that many messages with the project's writer
   (:class:`idrrl_bags.writer.EpisodeBagWriter`, default chunking: a chunk per 200 messages /
   256 KiB / 0.5 s of bag time, as the recorder writes; fsync off, it is a temp file). The
   stream is the graph's at 100 Hz, per step: the command, ``/clock``, ``/joint_states`` (6
   joints), ``/ball/odom``, ``/reward``, plus ``/episode/events`` at each episode start and
   end (an episode per 60 s); sizes are the real messages' (serialized with the rosbags
   typestore), log time = the header stamp.
2. **index**: ``reel_annotator.bagmodel.EpisodeBag(path)`` as the reel opens a bag (every
   chunk's CRC checked, the whole per-topic timeline: ``stamps_ns`` of every message, nothing
   decoded), twice (the second open is the one printed first: both run with the bag in the
   page cache, as the generator just wrote it).
3. **baseline 1, the mcap reader path**: the same open with the index built through the
   ``mcap`` library's reader (``idrrl_bags.mcap_index._index_with_reader``: summary records
   parsed by mcap, one ``pread`` and one Python parse per chunk), which was the only path
   before the numpy one; both timelines are checked to be equal.
4. **baseline 2, full decode** (rqt_bag's approach; at one size only, ``--decode-size``,
   default 1,000,000): read every message with the rosbags reader and deserialize it,
   collecting per-topic stamps to build the same timeline (checked equal too).

Prints a table of open time against bag size and one JSON line (``RESULT {...}``) with
``meets_target``: the index open of ``TARGET_MESSAGES`` (5,000,000) messages under 1 s, and
>= 20x faster than the full decode where that ran. Also the peak RSS growth of each index
open (VmHWM reset through ``/proc/self/clear_refs`` before the open; falls back to
``ru_maxrss`` growth).

``generate_bag`` is importable (``bench/reel_frames.py`` reuses it).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import shutil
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
TARGET_MESSAGES = 5_000_000
DEFAULT_SIZES = (100_000, 1_000_000, 2_000_000, TARGET_MESSAGES)
QUICK_SIZES = (10_000, QUICK_MESSAGES)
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


def time_index_open(bag: Path, reader_path: bool = False
                    ) -> tuple[float, dict[str, np.ndarray], dict[str, Any]]:
    """Open with the bag model; returns (seconds, per-topic stamps, memory figures).

    ``reader_path``: build the index through the mcap library's reader (the baseline)."""
    from idrrl_bags import mcap_index
    from reel_annotator.bagmodel import EpisodeBag

    gc.collect()
    can_reset = _reset_peak()
    rss0 = _status_kib('VmRSS')
    maxrss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    fast = mcap_index._index_mapped
    if reader_path:
        def declined(*_: Any) -> Any:
            raise mcap_index._Unusual

        mcap_index._index_mapped = declined  # index_from_summary takes the reader path
    try:
        t0 = time.perf_counter()
        c0 = time.process_time()
        model = EpisodeBag(bag)
        stamps = {name: track.stamps_ns for name, track in model.tracks.items()}
        elapsed = time.perf_counter() - t0
        cpu = time.process_time() - c0
    finally:
        mcap_index._index_mapped = fast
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
              'warnings': list(model.warnings), 'cpu_s': cpu}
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


def measure_size(n_messages: int, work: Path, decode: bool) -> dict[str, Any]:
    """Generate one bag, time its opens (and the full decode if ``decode``), remove it."""
    bag = work / f'bench_bag_{n_messages}'
    t0 = time.perf_counter()
    info = generate_bag(bag, n_messages)
    gen_s = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in bag.iterdir())
    try:
        first_s, index_stamps, memory = time_index_open(bag)
        # Index and reader path alternate, so that both see the same load.
        reader_s, reader_stamps, reader_memory = time_index_open(bag, reader_path=True)
        open_s, _, memory2 = time_index_open(bag)
        reader2_s, _, _ = time_index_open(bag, reader_path=True)
        row: dict[str, Any] = {
            'messages': info.message_count, 'bag_bytes': size, 'generate_s': round(gen_s, 2),
            'index_open_s': round(min(first_s, open_s), 4),
            'index_open_runs_s': [round(first_s, 4), round(open_s, 4)],
            'index_open_cpu_s': round(min(memory['cpu_s'], memory2['cpu_s']), 4),
            'reader_path_open_s': round(min(reader_s, reader2_s), 4),
            'reader_path_open_runs_s': [round(reader_s, 4), round(reader2_s, 4)],
            'reader_path_cpu_s': round(reader_memory['cpu_s'], 4),
            'timelines_equal': same_timeline(index_stamps, reader_stamps),
            'peak_rss_growth_mib': memory['peak_rss_growth_mib'],
            'reader_path_peak_rss_growth_mib': reader_memory['peak_rss_growth_mib'],
            'rss_held_mib': memory['rss_held_mib'], 'method': memory['method'],
            'salvaged': memory['salvaged'], 'model_warnings': memory['warnings'],
        }
        row['speedup_vs_reader_path'] = round(row['reader_path_open_s'] /
                                              max(row['index_open_s'], 1e-9), 2)
        if decode:
            decode_s, decode_stamps = time_full_decode(bag)
            row['full_decode_s'] = round(decode_s, 3)
            row['speedup_vs_full_decode'] = round(decode_s / max(row['index_open_s'], 1e-9), 1)
            row['timelines_equal'] = row['timelines_equal'] and same_timeline(
                index_stamps, decode_stamps)
    finally:
        shutil.rmtree(bag, ignore_errors=True)
    return row


def run(sizes: Sequence[int], work: Path, decode_size: int) -> dict[str, Any]:
    rows = [measure_size(n, work, decode=(n == decode_size)) for n in sizes]
    target = next((r for r in rows if r['messages'] == TARGET_MESSAGES), None)
    decoded = next((r for r in rows if 'full_decode_s' in r), None)
    result: dict[str, Any] = {
        'sizes': rows, 'target_messages': TARGET_MESSAGES, 'target_open_s': TARGET_OPEN_S,
        'target_speedup': TARGET_RATIO,
        'target_open_s_measured': None if target is None else target['index_open_s'],
        'open_meets_target': None if target is None else target['index_open_s'] < TARGET_OPEN_S,
        'speedup_meets_target': None if decoded is None else (
            decoded['speedup_vs_full_decode'] >= TARGET_RATIO),
        'timelines_equal': all(r['timelines_equal'] for r in rows),
        'load_average': [round(x, 2) for x in os.getloadavg()], 'cpus': os.cpu_count(),
    }
    # How the open grows with the bag: seconds per million messages between the sizes.
    if len(rows) > 1:
        n = np.array([r['messages'] for r in rows], dtype=np.float64)
        t = np.array([r['index_open_s'] for r in rows])
        slope, intercept = np.polyfit(n / 1e6, t, 1)
        result['index_open_s_per_million'] = round(float(slope), 4)
        result['index_open_fixed_s'] = round(float(intercept), 4)
        tr = np.array([r['reader_path_open_s'] for r in rows])
        result['reader_path_s_per_million'] = round(float(np.polyfit(n / 1e6, tr, 1)[0]), 4)
    checks = [v for v in (result['open_meets_target'], result['speedup_meets_target'])
              if v is not None]
    result['meets_target'] = bool(checks) and all(checks) and result['timelines_equal']
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n', 1)[0])
    parser.add_argument('--quick', action='store_true',
                        help=f'sizes {", ".join(f"{n:,}" for n in QUICK_SIZES)} instead of '
                             f'{", ".join(f"{n:,}" for n in DEFAULT_SIZES)}')
    parser.add_argument('--sizes', type=int, nargs='+', default=None,
                        help='message counts to measure (overrides)')
    parser.add_argument('--messages', type=int, default=None,
                        help='one message count (same as --sizes N)')
    parser.add_argument('--decode-size', type=int, default=None,
                        help='the size at which the full decode baseline runs (default '
                             f'{FULL_MESSAGES:,}, or the largest size if that is not measured)')
    parser.add_argument('--dir', type=Path, default=None,
                        help='work directory (default: a temporary one, removed afterwards)')
    args = parser.parse_args(argv)
    sizes = args.sizes or ([args.messages] if args.messages else None) or list(
        QUICK_SIZES if args.quick else DEFAULT_SIZES)
    decode_size = args.decode_size or (FULL_MESSAGES if FULL_MESSAGES in sizes else max(sizes))
    if args.dir is not None:
        args.dir.mkdir(parents=True, exist_ok=True)
        result = run(sizes, Path(tempfile.mkdtemp(dir=args.dir)), decode_size)
    else:
        with tempfile.TemporaryDirectory(prefix='reel_open_') as tmp:
            result = run(sizes, Path(tmp), decode_size)
    print(f"{'messages':>10s} {'MiB':>8s} {'index open s':>13s} {'(CPU s)':>8s} "
          f"{'mcap reader path s':>19s} {'ratio':>6s} {'full decode s':>14s} "
          f"{'peak RSS MiB':>13s}")
    for r in result['sizes']:
        decode = f"{r['full_decode_s']:14.2f}" if 'full_decode_s' in r else f"{'':14s}"
        growth = r['peak_rss_growth_mib']
        print(f"{r['messages']:10,d} {r['bag_bytes'] / 2**20:8.1f} {r['index_open_s']:13.3f} "
              f"{r['index_open_cpu_s']:8.2f} {r['reader_path_open_s']:19.3f} "
              f"{r['speedup_vs_reader_path']:6.1f} {decode} "
              f"{'n/a' if growth is None else f'{growth:.1f}':>13s}")
    if 'index_open_s_per_million' in result:
        print(f"open time grows {result['index_open_s_per_million']:.3f} s per million "
              f"messages (+ {result['index_open_fixed_s']:.3f} s); the mcap reader path "
              f"{result['reader_path_s_per_million']:.3f} s per million")
    if result['open_meets_target'] is not None:
        verdict = 'met' if result['open_meets_target'] else 'NOT met'
        print(f"target: {TARGET_MESSAGES:,} messages open in < {TARGET_OPEN_S} s "
              f"({result['target_open_s_measured']:.3f} s) -> {verdict}")
    if result['speedup_meets_target'] is not None:
        verdict = 'met' if result['speedup_meets_target'] else 'NOT met'
        print(f'target: >= {TARGET_RATIO:.0f}x faster than the full decode -> {verdict}')
    print(f"timelines equal: {result['timelines_equal']}; load average "
          f"{result['load_average']} on {result['cpus']} CPUs")
    print(RESULT_PREFIX + json.dumps(result), flush=True)
    return 0 if result['timelines_equal'] else 1


if __name__ == '__main__':
    sys.exit(main())
