"""Bag time under CPU load: a lockstep run of the real graph (``idrrl-bringup``: arm_sim,
learner and recorder processes over DDS on loopback), recorded while busy processes spin on
every core, has bag (MCAP log) time equal to the header stamps, message for message.

The former recorder stamped log time with its own clock at receipt (sim time from /clock):
when it lagged, a whole episode landed on 2-3 distinct log times seconds away from the
stamps, and the reel played clumps and a fine annotation span selected the wrong states.
The contract (recorder_node, "Bag time"): a stamped message's log time is its header stamp,
/clock's the time it carries, an /episode/events message's the stamp it names, and a command's
the stamp of the newest /reward published before it (the step it answers).

Runs after ``make build`` with the workspace sourced (``make test`` does both), in its own ROS
domain (``ROS_DOMAIN_ID`` + 45, mod 102).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from ament_index_python.packages import (
    PackageNotFoundError,
    get_package_prefix,
    get_package_share_directory,
)

EPISODES = 3
MAX_EPISODE_STEPS = 120
RUN_TIMEOUT_S = 300.0
DOMAIN_OFFSET = 45
_MAX_SAFE_DOMAIN_ID = 101

JOINT_STATES = '/joint_states'
BALL_ODOM = '/ball/odom'
REWARD = '/reward'
EVENTS = '/episode/events'
COMMANDS = '/acceleration_controller/commands'
CLOCK = '/clock'
STATE_TOPICS = (JOINT_STATES, BALL_ODOM, REWARD)


def _spin(stop: Any) -> None:
    """A busy loop until ``stop`` is set (one per core)."""
    x = 0
    while not stop.is_set():
        for _ in range(10_000):
            x = (x * 1_103_515_245 + 12_345) & 0xFFFFFFFF


class CpuHog:
    """``n`` processes spinning at 100% CPU, started and stopped by the test."""

    def __init__(self, n: int) -> None:
        ctx = multiprocessing.get_context('spawn')
        self._stop = ctx.Event()
        self._procs = [ctx.Process(target=_spin, args=(self._stop,), daemon=True)
                       for _ in range(n)]

    def __enter__(self) -> CpuHog:
        for p in self._procs:
            p.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for p in self._procs:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()  # our own child
                p.join(timeout=5)


def _domain_id() -> str:
    base = os.environ.get('ROS_DOMAIN_ID', '')
    base_id = int(base) if base.isdigit() else 42
    return str((base_id + DOMAIN_OFFSET) % (_MAX_SAFE_DOMAIN_ID + 1))


def _bringup() -> Path:
    try:
        prefix = Path(get_package_prefix('idrrl_bringup'))
    except (PackageNotFoundError, ValueError, KeyError) as err:
        pytest.fail(f'idrrl_bringup is not in the ament index ({err}): make build, then run the '
                    'tests inside scripts/ws-env.sh (make test does both)')
    return prefix / 'lib' / 'idrrl_bringup' / 'idrrl-bringup'


def _stamp(raw: bytes) -> int:
    """Header stamp (or Clock time: the same first field) of little-endian CDR bytes."""
    assert raw[:2] == b'\x00\x01', 'expected little-endian CDR'
    sec = int.from_bytes(raw[4:8], 'little', signed=True)
    nanosec = int.from_bytes(raw[8:12], 'little')
    return sec * 10**9 + nanosec


def _string(raw: bytes) -> str:
    """``data`` of little-endian CDR std_msgs/String bytes."""
    length = int.from_bytes(raw[4:8], 'little')
    return raw[8:8 + length - 1].decode('utf-8')


def _read(bag: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    (path,) = sorted(bag.glob('*.mcap'))
    with path.open('rb') as fh:
        return [(ch.topic, m.log_time, bytes(m.data))
                for _, ch, m in make_reader(fh).iter_messages(log_time_order=True)]


@pytest.fixture(scope='module')
def loaded_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp('load')
    default = Path(get_package_share_directory('idrrl_bringup')) / 'config' / 'bringup.yaml'
    doc = yaml.safe_load(default.read_text(encoding='utf-8'))
    doc['arm_sim']['ros__parameters']['max_episode_steps'] = MAX_EPISODE_STEPS
    params = tmp / 'params.yaml'
    params.write_text(yaml.safe_dump(doc), encoding='utf-8')
    argv = [str(_bringup()), '--params', str(params), '--run-id', 'load',
            '--runs-root', str(tmp / 'runs'), '--bags-root', str(tmp / 'bags'),
            '--episodes', str(EPISODES), '--domain-id', _domain_id()]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=_domain_id())
    with CpuHog(max(2, os.cpu_count() or 2)):
        proc = subprocess.Popen(argv, cwd=tmp, env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGINT)
            try:
                out, err = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
            pytest.fail(f'idrrl-bringup did not finish within {RUN_TIMEOUT_S:g} s\n{out}\n{err}')
    index_path = tmp / 'bags' / 'load' / 'index.json'
    index = json.loads(index_path.read_text('utf-8')) if index_path.is_file() else {}
    yield {'code': proc.returncode, 'out': out, 'err': err, 'index': index,
           'bag_dir': tmp / 'bags' / 'load'}


def _episodes(run: dict[str, Any]) -> list[dict[str, Any]]:
    assert run['code'] == 0, f"exit {run['code']}\n{run['out']}\n{run['err']}"
    episodes = [e for e in run['index'].get('episodes', []) if not e['partial']]
    assert len(episodes) == EPISODES, run['index']
    return episodes


def test_state_log_times_are_the_header_stamps_under_load(loaded_run: dict[str, Any]) -> None:
    """Per episode and state topic: as many distinct log times as distinct stamps (steps + 1),
    and max |log time - header stamp| == 0."""
    figures = []
    failures = []
    for entry in _episodes(loaded_run):
        msgs = _read(loaded_run['bag_dir'] / entry['path'])
        for topic in (*STATE_TOPICS, CLOCK):
            items = [(t, _stamp(raw)) for name, t, raw in msgs if name == topic]
            assert items, f"episode {entry['number']}: no {topic}"
            distinct_times = len({t for t, _ in items})
            distinct_stamps = len({s for _, s in items})
            worst = max(abs(t - s) for t, s in items)
            figures.append(f"episode {entry['number']} {topic}: {distinct_times} distinct log "
                           f"times for {distinct_stamps} stamps (steps {entry['steps']}), "
                           f'max |log time - stamp| {worst / 1e9:.3f} s')
            if topic != CLOCK and distinct_stamps != entry['steps'] + 1:
                failures.append(f'{topic}: {distinct_stamps} stamps')
            if distinct_times != distinct_stamps or worst != 0:
                failures.append(figures[-1])
    assert not failures, '\n'.join(failures + ['--- all:'] + figures)


def test_commands_and_events_are_logged_at_their_step(loaded_run: dict[str, Any]) -> None:
    """A command's log time is the stamp of the state it answers: one command per state
    but the last, in order; the start and end events at the first and last state's stamp."""
    for entry in _episodes(loaded_run):
        msgs = _read(loaded_run['bag_dir'] / entry['path'])
        stamps = sorted({_stamp(raw) for name, _, raw in msgs if name == REWARD})
        commands = [t for name, t, _ in msgs if name == COMMANDS]
        assert commands == stamps[:-1], (
            f"episode {entry['number']}: command log times {commands[:5]}... "
            f'({len(commands)}) are not the stamps of its non-terminal states {stamps[:5]}... '
            f'({len(stamps) - 1})')
        events = {json.loads(_string(raw))['event']: t for name, t, raw in msgs
                  if name == EVENTS}
        assert events == {'start': entry['start_ns'], 'end': entry['end_ns']}, events
        assert entry['start_ns'] == stamps[0] and entry['end_ns'] == stamps[-1]
