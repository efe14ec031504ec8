"""End to end: ``idrrl-bringup`` runs the real graph (arm_sim, learner, recorder processes over
DDS on loopback) and leaves a consistent run on disk.

One short run (3 episodes of at most 100 lockstep steps, the default config otherwise) is
checked from every side: exit status and output of the launcher; one bag per episode, read with
rosbags (rosbag2 Reader) AND with mcap + mcap_ros2 (the same messages); in each bag every
contract topic with counts that follow from the episode's steps, header stamps increasing in
0.01 s steps, statuses, events and commands as the contract says; index.json; and the learner's
run directory (checkpoint.npz, learner.json, one episodes.csv row per episode, agreeing with the
bags). Also: a bad parameters file fails at once with exit status 2, and SIGINT during a run
stops it cleanly with every bag closed.

Runs after ``make build`` with the workspace sourced (``make test`` does both). The graph uses
its own ROS domain, ``IDRRL_E2E_DOMAIN_ID`` or the session's ROS_DOMAIN_ID + 40 (mod 102), so
that it does not meet other tests' nodes.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from ament_index_python.packages import (
    PackageNotFoundError,
    get_package_prefix,
    get_package_share_directory,
)

EPISODES = 3
MAX_EPISODE_STEPS = 100
STEP_NS = 10_000_000  # the simulator's 0.01 s per step and per episode change
# Generous: the machine may be loaded; a run itself takes ~10 s.
RUN_TIMEOUT_S = 150.0
FAIL_FAST_TIMEOUT_S = 30.0
DOMAIN_OFFSET = 40
_MAX_SAFE_DOMAIN_ID = 101

JOINT_STATES = '/joint_states'
BALL_ODOM = '/ball/odom'
REWARD = '/reward'
EVENTS = '/episode/events'
COMMANDS = '/acceleration_controller/commands'
CLOCK = '/clock'
MARKERS = '/arm/markers'
CONTRACT_TOPICS = {JOINT_STATES, BALL_ODOM, REWARD, EVENTS, COMMANDS, CLOCK, MARKERS}
STATE_TOPICS = (JOINT_STATES, BALL_ODOM, REWARD)
STATUS_RUNNING, STATUS_TERMINATED, STATUS_TRUNCATED, STATUS_START = 0, 1, 2, 3
ACCEL = 0.5
MARKERS_EVERY = 5  # the simulator's default markers_every_n_steps


def _domain_id() -> str:
    explicit = os.environ.get('IDRRL_E2E_DOMAIN_ID', '')
    if explicit:
        return explicit
    base = os.environ.get('ROS_DOMAIN_ID', '')
    base_id = int(base) if base.isdigit() else 42
    return str((base_id + DOMAIN_OFFSET) % (_MAX_SAFE_DOMAIN_ID + 1))


def _bringup() -> Path:
    try:
        prefix = Path(get_package_prefix('idrrl_bringup'))
    except (PackageNotFoundError, ValueError, KeyError) as err:
        pytest.fail(f'idrrl_bringup is not in the ament index ({err}): make build, then run the '
                    'tests inside scripts/ws-env.sh (make test does both)')
    path = prefix / 'lib' / 'idrrl_bringup' / 'idrrl-bringup'
    assert path.is_file(), f'{path} is missing: make build after adding the console script'
    return path


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'  # mandatory here
    env['ROS_DOMAIN_ID'] = _domain_id()
    return env


def _params(tmp: Path, **arm_sim: Any) -> Path:
    """The installed default config with ``arm_sim`` parameters changed."""
    default = Path(get_package_share_directory('idrrl_bringup')) / 'config' / 'bringup.yaml'
    doc = yaml.safe_load(default.read_text(encoding='utf-8'))
    doc['arm_sim']['ros__parameters'].update(arm_sim)
    path = tmp / 'params.yaml'
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    return path


def _command(tmp: Path, params: Path, run_id: str, episodes: int) -> list[str]:
    return [str(_bringup()), '--params', str(params), '--run-id', run_id,
            '--runs-root', str(tmp / 'runs'), '--bags-root', str(tmp / 'bags'),
            '--episodes', str(episodes), '--domain-id', _domain_id()]


def _popen(argv: list[str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(argv, cwd=cwd, env=_env(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen[str], timeout_s: float) -> tuple[str, str]:
    """Wait for bringup; if it hangs, stop it as a user would (SIGINT, then kill)."""
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()  # its children get SIGTERM from the kernel (parent-death signal)
            out, err = proc.communicate()
        pytest.fail(f'idrrl-bringup did not finish within {timeout_s:g} s\n--- stdout\n{out}\n'
                    f'--- stderr\n{err}')


def _describe(code: int | None, out: str, err: str) -> str:
    return f'exit {code}\n--- stdout\n{out}\n--- stderr\n{err}'


# --- reading the bags ------------------------------------------------------------------------

@dataclass(frozen=True)
class Msg:
    topic: str
    log_time_ns: int
    raw: bytes
    value: Any  # deserialised message


def _read_rosbags(bag: Path) -> list[Msg]:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        return [Msg(c.topic, t, bytes(raw), store.deserialize_cdr(raw, c.msgtype))
                for c, t, raw in reader.messages()]


def _read_mcap(bag: Path) -> list[Msg]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = sorted(bag.glob('*.mcap'))
    assert len(files) == 1, f'{bag}: expected one .mcap file, found {files}'
    with files[0].open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [Msg(ch.topic, m.log_time, bytes(m.data), decoded)
                for _, ch, m, decoded in reader.iter_decoded_messages(log_time_order=True)]


def _stamp(msg: Any) -> int:
    """The header stamp; of a MarkerArray, its first marker's."""
    if hasattr(msg, 'markers'):
        msg = msg.markers[0]
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


def _clock(msg: Any) -> int:
    return int(msg.clock.sec) * 10**9 + int(msg.clock.nanosec)


def _distinct(msgs: list[Msg]) -> list[Msg]:
    """The states of one topic without the lockstep re-publications (same stamp, same bytes)."""
    out: list[Msg] = []
    for m in msgs:
        if out and _stamp(m.value) == _stamp(out[-1].value):
            assert m.raw == out[-1].raw, (
                f'{m.topic}: two different messages with the stamp {_stamp(m.value)} ns')
            continue
        out.append(m)
    return out


# --- the trained run -------------------------------------------------------------------------

@dataclass
class Run:
    code: int
    out: str
    err: str
    seconds: float
    run_dir: Path
    bag_dir: Path
    index: dict[str, Any]
    params: Path

    def describe(self) -> str:
        return _describe(self.code, self.out, self.err)


@pytest.fixture(scope='module')
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    tmp = tmp_path_factory.mktemp('e2e')
    params = _params(tmp, max_episode_steps=MAX_EPISODE_STEPS)
    started = time.monotonic()
    proc = _popen(_command(tmp, params, 'e2e', EPISODES), cwd=tmp)
    out, err = _finish(proc, RUN_TIMEOUT_S)
    seconds = time.monotonic() - started
    bag_dir = tmp / 'bags' / 'e2e'
    index_path = bag_dir / 'index.json'
    index = json.loads(index_path.read_text('utf-8')) if index_path.is_file() else {}
    yield Run(proc.returncode, out, err, seconds, tmp / 'runs' / 'e2e', bag_dir, index, params)


def _episodes(run: Run) -> list[dict[str, Any]]:
    """The index entries of real episodes (see test_one_bag_per_episode for the others)."""
    return [e for e in run.index.get('episodes', []) if not e['partial']]


def test_bringup_exits_0_and_reports_the_run(run: Run) -> None:
    assert run.code == 0, run.describe()
    assert run.seconds < RUN_TIMEOUT_S
    for node in ('recorder', 'arm_sim', 'learner'):
        assert f'\n[{node}] ' in run.out, f'no output of {node} prefixed [{node}]\n' + run.out
    assert '[bringup] completed after' in run.out, run.describe()
    assert 'run directory:  runs/e2e' in run.out
    assert 'learning curve: runs/e2e/episodes.csv  (3 episode row(s))' in run.out
    assert 'bags:           bags/e2e  (3 episode bag(s), 3 in index.json)' in run.out \
        or 'bags:           bags/e2e  (4 episode bag(s), 4 in index.json)' in run.out, run.out
    assert 'ros2 run reel_annotator reel bags/e2e' in run.out
    assert 'idrrl-bringup: error' not in run.err, run.describe()
    # Every node reported its readiness on its notification pipe (idrrl_common.readiness):
    # bringup waited for no state in vain.
    assert 'did not report' not in run.err, run.describe()


def test_the_graph_learns_exactly_what_the_in_process_learner_learns(run: Run) -> None:
    # Same config and seed against the in-process ArmBalanceEnv: in lockstep the transport
    # must change nothing (a lost, duplicated or reordered state would change a return).
    from idrrl_bringup.graph_check import compare

    assert run.code == 0, run.describe()
    result = compare(run.run_dir, run.params)
    assert result.n == EPISODES
    assert result.first_difference is None, (result.graph, result.in_process)
    # The run crossed the demonstration phase into IDRRL (2 demo episodes in the default).
    assert result.graph[-1].dim == 1 and result.graph[0].dim == 12


def test_one_bag_per_episode_listed_in_the_index(run: Run) -> None:
    assert run.code == 0, run.describe()
    assert run.index['format'] == 'idrrl-run-index' and run.index['run_id'] == 'e2e'
    entries = run.index['episodes']
    episodes = _episodes(run)
    assert [e['sim_episode'] for e in episodes] == list(range(1, EPISODES + 1)), entries
    assert [e['number'] for e in episodes] == list(range(EPISODES))
    # Commands carry no stamp, so the recorder places them by arrival: one that reaches it
    # after the simulator's final state (a DDS race between two writers) ends up in a partial
    # bag of its own after the last episode. Nothing else may be partial.
    extra = entries[len(episodes):]
    assert entries[:len(episodes)] == episodes, entries
    assert len(extra) <= 1, entries
    for e in extra:
        assert e['partial'] and sum(e['message_counts'][t] for t in STATE_TOPICS) == 0, e
        assert e['message_count'] <= 2, e
    dirs = sorted(p.name for p in run.bag_dir.iterdir() if p.is_dir())
    assert dirs == sorted(e['path'] for e in entries)
    for e in entries:
        assert (run.bag_dir / e['path'] / 'metadata.yaml').is_file(), e
        assert e['late_messages'] == 0, e


def test_no_partial_episode_before_the_last_episode(run: Run) -> None:
    # The simulator began its first episode only once the recorder's subscriptions were
    # matched (start_subscribers 1, set by bringup), so the recorder got the first start event
    # and start state as they were published. Before, a recorder matched after the first
    # publication got the transient-local start event at once and the volatile start state
    # only from a re-publication seconds later, and opened a partial episode for the event.
    assert run.code == 0, run.describe()
    # (The simulator logs that it waits only when the recorder is not matched yet when it
    # starts; on a quiet machine it often already is.)
    assert 'start_subscribers:=1' in run.out, run.out
    entries = run.index['episodes']
    last = max(e['number'] for e in _episodes(run))
    early = [e for e in entries if e['partial'] and e['number'] < last]
    assert early == [], entries
    assert min(e['number'] for e in entries) == _episodes(run)[0]['number'] == 0, entries
    assert _episodes(run)[0]['sim_episode'] == 1, entries


@pytest.mark.parametrize('number', range(EPISODES))
def test_bag_reads_the_same_with_rosbags_and_mcap(run: Run, number: int) -> None:
    assert run.code == 0, run.describe()
    entry = _episodes(run)[number]
    bag = run.bag_dir / entry['path']
    by_rosbags = _read_rosbags(bag)
    by_mcap = _read_mcap(bag)
    assert len(by_rosbags) == len(by_mcap) == entry['message_count']
    assert Counter(m.topic for m in by_rosbags) == Counter(m.topic for m in by_mcap) == Counter(
        {t: n for t, n in entry['message_counts'].items() if n})
    assert sorted((m.topic, m.log_time_ns, m.raw) for m in by_rosbags) == sorted(
        (m.topic, m.log_time_ns, m.raw) for m in by_mcap)
    # The decoders agree on content, e.g. every header stamp.
    stamps_r = [(m.topic, _stamp(m.value)) for m in by_rosbags if m.topic in STATE_TOPICS]
    stamps_m = [(m.topic, _stamp(m.value)) for m in by_mcap if m.topic in STATE_TOPICS]
    assert sorted(stamps_r) == sorted(stamps_m)
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text('utf-8'))
    info = metadata['rosbag2_bagfile_information']
    assert info['storage_identifier'] == 'mcap'
    assert info['message_count'] == entry['message_count']
    assert {t['topic_metadata']['name'] for t in info['topics_with_message_count']} == \
        CONTRACT_TOPICS


@pytest.mark.parametrize('number', range(EPISODES))
def test_bag_content_follows_the_contract(run: Run, number: int) -> None:
    assert run.code == 0, run.describe()
    entry = _episodes(run)[number]
    steps, sim_episode = entry['steps'], entry['sim_episode']
    assert 1 <= steps <= MAX_EPISODE_STEPS
    assert entry['end_reason'] in ('fell', 'time_limit')
    msgs = _read_rosbags(run.bag_dir / entry['path'])
    by_topic = {t: [m for m in msgs if m.topic == t] for t in CONTRACT_TOPICS}
    for topic, items in by_topic.items():
        assert items, f'episode {number}: no {topic} message'

    # Every state topic: steps + 1 distinct states (start .. end) in 0.01 s steps, in order,
    # re-publications byte-identical; the three topics share their stamps.
    expected = [entry['start_ns'] + k * STEP_NS for k in range(steps + 1)]
    assert expected[-1] == entry['end_ns']
    for topic in STATE_TOPICS:
        stamps = [_stamp(m.value) for m in by_topic[topic]]
        assert stamps == sorted(stamps), f'{topic} stamps decrease'
        assert [_stamp(m.value) for m in _distinct(by_topic[topic])] == expected, topic
        assert entry['message_counts'][topic] == len(stamps)

    rewards = [m.value for m in _distinct(by_topic[REWARD])]
    statuses = [int(r.vector.y) for r in rewards]
    last = STATUS_TERMINATED if entry['end_reason'] == 'fell' else STATUS_TRUNCATED
    assert statuses == [STATUS_START] + [STATUS_RUNNING] * (steps - 1) + [last]
    assert {int(r.vector.z) for r in rewards} == {sim_episode}
    assert rewards[0].vector.x == 0.0
    assert math.isclose(sum(r.vector.x for r in rewards[1:]), entry['return'], abs_tol=1e-6)
    if last == STATUS_TRUNCATED:
        assert steps == MAX_EPISODE_STEPS

    for m in _distinct(by_topic[JOINT_STATES]):
        js = m.value
        assert js.header.frame_id == 'base_link' and len(js.name) == 6
        assert len(js.position) == len(js.velocity) == 6
        assert np.all(np.isfinite(js.position)) and np.all(np.isfinite(js.velocity))
    for m in _distinct(by_topic[BALL_ODOM]):
        assert m.value.header.frame_id == 'plate' and m.value.child_frame_id == 'ball'

    # Events: this episode's start and end, the end naming its steps, return and stamp.
    events = [json.loads(m.value.data) for m in by_topic[EVENTS]]
    assert sorted((e['event'], e['episode']) for e in events) == [
        ('end', sim_episode), ('start', sim_episode)], events
    end = next(e for e in events if e['event'] == 'end')
    assert end['steps'] == steps and end['stamp_ns'] == entry['end_ns']
    assert math.isclose(end['return'], entry['return'], abs_tol=1e-9)

    # Commands: one of the 8 actions each, one per non-terminal state. A command carries no
    # stamp, so one at an episode boundary may land in the neighbouring bag (see
    # test_commands_total); the run's total is exact.
    for m in by_topic[COMMANDS]:
        data = np.asarray(m.value.data)
        assert data.shape == (4,) and np.count_nonzero(data) == 1, data
        assert np.isclose(np.abs(data).max(), ACCEL)
    assert abs(len(by_topic[COMMANDS]) - steps) <= 1, (len(by_topic[COMMANDS]), steps)

    # Bag time is sim time (the default config records with use_sim_time): a message is
    # logged at the latest /clock the recorder had taken, close to its state's stamp (the
    # recorder takes its topics in its own order, so a few steps either way), and the bag
    # spans the episode's sim time (wall time would span a fraction of it in lockstep).
    slack = 10 * STEP_NS
    for m in by_topic[REWARD]:
        assert abs(_stamp(m.value) - m.log_time_ns) <= 5 * slack, (m.log_time_ns, m.value)
    log_times = [m.log_time_ns for m in msgs]
    assert abs(min(log_times) - entry['start_ns']) <= slack, (min(log_times), entry)
    assert abs(max(log_times) - entry['end_ns']) <= slack, (max(log_times), entry)

    # /arm/markers: the simulator's every 5th state from the start and the last one (a lockstep
    # re-publication aside: same stamp, same bytes), logged at their stamps, in frame world.
    markers = _distinct(by_topic[MARKERS])
    assert [_stamp(m.value.markers[0]) for m in markers] == [
        t for k, t in enumerate(expected) if k % MARKERS_EVERY == 0 or k == steps]
    for m in by_topic[MARKERS]:
        assert [(x.ns, x.id) for x in m.value.markers] == [
            ('arm', 0), ('arm', 1), ('plate', 0), ('ball', 0)]
        assert {_stamp(x) for x in m.value.markers} == {m.log_time_ns}
        assert {x.header.frame_id for x in m.value.markers} == {'world'}

    # /clock (best effort): sim time of this episode's states, never backwards.
    clocks = [_clock(m.value) for m in by_topic[CLOCK]]
    assert clocks == sorted(clocks)
    assert set(clocks) <= set(expected) | {expected[0] - STEP_NS, expected[-1] + STEP_NS}
    assert len(set(clocks)) >= (steps + 1) // 2  # loopback delivers nearly all of them


def test_commands_total_is_one_per_non_terminal_state(run: Run) -> None:
    assert run.code == 0, run.describe()
    entries = run.index['episodes']
    commands = sum(e['message_counts'][COMMANDS] for e in entries)
    assert commands == sum(e['steps'] for e in _episodes(run)), entries


def test_episodes_follow_each_other_in_sim_time(run: Run) -> None:
    assert run.code == 0, run.describe()
    episodes = _episodes(run)
    assert episodes[0]['start_ns'] == 0
    for prev, nxt in zip(episodes, episodes[1:], strict=False):
        assert nxt['start_ns'] == prev['end_ns'] + STEP_NS


def test_learner_run_directory_matches_the_bags(run: Run) -> None:
    assert run.code == 0, run.describe()
    checkpoint = run.run_dir / 'checkpoint.npz'
    assert checkpoint.is_file()
    with np.load(checkpoint, allow_pickle=False) as data:
        assert len(data.files) > 0
    sidecar = json.loads((run.run_dir / 'learner.json').read_text('utf-8'))
    assert sidecar['episodes_done'] == EPISODES, sidecar
    with (run.run_dir / 'episodes.csv').open(encoding='utf-8', newline='') as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r['episode']) for r in rows] == list(range(EPISODES))
    by_sim = {e['sim_episode']: e for e in _episodes(run)}
    for row in rows:
        entry = by_sim[int(row['source_episode'])]
        assert int(row['steps']) == entry['steps'], (row, entry)
        assert math.isclose(float(row['return']), entry['return'], abs_tol=1e-6)
        assert row['reason'] == ('terminated' if entry['end_reason'] == 'fell' else 'truncated')
    # The default config: 2 demonstration episodes, then IDRRL.
    assert [r['phase'] for r in rows] == ['demo', 'demo', 'learn']


# --- failing fast and stopping ---------------------------------------------------------------

@pytest.mark.parametrize(('content', 'message'), [
    (None, 'does not exist'),
    ('arm_sim: [unclosed\n', 'is not valid YAML'),
    ('arm_sim:\n  ros__parameters: {seed: 1}\nsimulator:\n  ros__parameters: {}\n',
     "unknown section 'simulator'"),
    ('learner:\n  max_episodes: 3\n', "exactly one key, 'ros__parameters'"),
])
def test_bad_params_file_fails_fast_with_exit_2(tmp_path: Path, content: str | None,
                                                message: str) -> None:
    params = tmp_path / 'bad.yaml'
    if content is not None:
        params.write_text(content, encoding='utf-8')
    started = time.monotonic()
    result = subprocess.run(_command(tmp_path, params, 'bad', 1), cwd=tmp_path, env=_env(),
                            stdin=subprocess.DEVNULL, capture_output=True, text=True,
                            timeout=FAIL_FAST_TIMEOUT_S, check=False)
    assert result.returncode == 2, _describe(result.returncode, result.stdout, result.stderr)
    assert f'idrrl-bringup: error: {params}' in result.stderr or (
        f'parameters file {params}' in result.stderr), result.stderr
    assert message in result.stderr, result.stderr
    assert 'starting' not in result.stdout  # nothing was started
    assert not (tmp_path / 'runs').exists() and not (tmp_path / 'bags').exists()
    assert time.monotonic() - started < FAIL_FAST_TIMEOUT_S


def test_sigint_during_a_run_stops_cleanly_with_closed_bags(tmp_path: Path) -> None:
    # Unlimited episodes: only the interrupt ends this run.
    params = _params(tmp_path, max_episode_steps=MAX_EPISODE_STEPS)
    proc = _popen(_command(tmp_path, params, 'int', 0), cwd=tmp_path)
    index_path = tmp_path / 'bags' / 'int' / 'index.json'
    deadline = time.monotonic() + RUN_TIMEOUT_S
    closed = 0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.25)
            try:
                closed = len(json.loads(index_path.read_text('utf-8'))['episodes'])
            except (OSError, ValueError, KeyError):
                continue
            if closed >= 1:
                break
        assert proc.poll() is None, 'bringup ended before the interrupt'
        assert closed >= 1, 'no episode was recorded in time'
        proc.send_signal(signal.SIGINT)
    finally:
        out, err = _finish(proc, RUN_TIMEOUT_S)
    assert proc.returncode == 0, _describe(proc.returncode, out, err)
    assert '[bringup] stopping: interrupted by SIGINT' in out
    assert '[bringup] interrupted after' in out
    bag_dir = tmp_path / 'bags' / 'int'
    dirs = sorted(p for p in bag_dir.iterdir() if p.is_dir())
    assert dirs, out
    for bag in dirs:
        assert (bag / 'metadata.yaml').is_file(), f'{bag} was not closed\n{out}'
        assert _read_rosbags(bag) is not None
    index = json.loads(index_path.read_text('utf-8'))
    assert sorted(e['path'] for e in index['episodes']) == [p.name for p in dirs]
    run_dir = tmp_path / 'runs' / 'int'
    assert (run_dir / 'checkpoint.npz').is_file()
    with (run_dir / 'episodes.csv').open(encoding='utf-8', newline='') as fh:
        assert len(list(csv.DictReader(fh))) >= 1
