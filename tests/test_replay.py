"""``idrrl-replay`` on the committed fixture run (tests/fixtures/arm_run): the pure plan and
player (fake clock: exact timing, pause, loop, /clock), bad input, and the rclpy node
publishing every recorded message raw, in order, with the recorded QoS (per-test Context)."""

from __future__ import annotations

import json
import shutil
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from idrrl_bags import replay_node
from idrrl_bags.errors import ReplayError
from idrrl_bags.reader import BagSource, expand_inputs, open_bag, open_bags
from idrrl_bags.replay import (
    PlaybackControl,
    Played,
    Player,
    ReplayOptions,
    ReplayPlan,
    iter_plan,
    make_plan,
)
from idrrl_bags.salvage import salvage
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.playback import playback_qos
from idrrl_interfaces.qos import ReplayQos

FIXTURE = Path(__file__).resolve().parent / 'fixtures' / 'arm_run'
BAGS = FIXTURE / 'bags' / 'fixture'
INDEX = json.loads((BAGS / 'index.json').read_text())
EPISODE_BAGS = [BAGS / e['path'] for e in INDEX['episodes']]
S = 1_000_000_000


def recorded(bag: Path) -> list[tuple[int, str, bytes]]:
    """(log time, topic, bytes) of a bag in file order, read with the recorder's own MCAP
    reader (not rosbags, which the player uses)."""
    out: list[tuple[int, str, bytes]] = []
    salvage(bag, lambda topic, _type, t, data: out.append((t, topic, bytes(data))))
    return out


@pytest.fixture(scope='module')
def sources() -> list[BagSource]:
    return open_bags([BAGS])


def test_messages_reads_a_window_of_topics_the_same_by_mcap_and_by_rosbags(
        sources: list[BagSource]) -> None:
    """reader.messages: both ends of the window included, topics filtered, log-time order,
    the stored bytes and types; the MCAP path (mcap reader) and the rosbags path agree."""
    from dataclasses import replace

    from idrrl_bags.reader import messages

    source = sources[0]
    everything = list(messages(source))
    assert len(everything) == source.message_count
    times = [m.log_time_ns for m in everything]
    assert times == sorted(times)
    assert sorted(everything, key=lambda m: m.log_time_ns) == everything
    by_file = sorted(recorded(source.path), key=lambda r: r[0])
    assert sorted((m.log_time_ns, m.topic, m.data) for m in everything) == sorted(by_file)
    assert {m.topic: m.type_name for m in everything} == \
        {name: t.type_name for name, t in source.topics.items()}
    joint_times = [m.log_time_ns for m in everything if m.topic == '/joint_states']
    lo, hi = joint_times[len(joint_times) // 4], joint_times[3 * len(joint_times) // 4]
    window = list(messages(source, ['/joint_states', '/reward', '/not/a/topic'], lo, hi))
    assert window and {m.topic for m in window} == {'/joint_states', '/reward'}
    assert window == [m for m in everything if m.topic in ('/joint_states', '/reward')
                      and lo <= m.log_time_ns <= hi]
    assert any(m.log_time_ns == lo for m in window) and any(m.log_time_ns == hi for m in window)
    by_rosbags = replace(source, mcap_files=())   # the SQLite path reads MCAP through rosbags
    assert list(messages(by_rosbags, ['/joint_states', '/reward'], lo, hi)) == window
    assert list(messages(source, ['/not/a/topic'])) == []


# --- inputs and QoS ---------------------------------------------------------------------------

def test_a_run_directory_is_its_episode_bags_in_index_order() -> None:
    assert expand_inputs([BAGS]) == EPISODE_BAGS
    assert expand_inputs([EPISODE_BAGS[1], BAGS]) == [EPISODE_BAGS[1], *EPISODE_BAGS]


def test_open_bag_reads_counts_range_and_recorded_qos() -> None:
    entry = INDEX['episodes'][0]
    src = open_bag(EPISODE_BAGS[0])
    assert {t.name: t.message_count for t in src.topics.values()} == entry['message_counts']
    assert (src.start_ns, src.end_ns) == (entry['bag_start_ns'], entry['bag_end_ns'])
    assert src.topics[ifc.EPISODE_EVENTS].qos == ReplayQos(True, True, 100)
    # rmw reports a remote publisher's history as unknown/0: the contract's depth is used.
    assert src.topics[ifc.JOINT_STATES].qos == ReplayQos(True, False, 100)
    assert src.topics[ifc.COMMANDS].qos == ReplayQos(True, False, 10)
    assert src.topics[ifc.CLOCK].qos == ReplayQos(False, False, 1)


def _offer(history: str = 'keep_last', depth: int = 5, reliability: str = 'reliable',
           durability: str = 'volatile') -> dict[str, object]:
    return {'history': history, 'depth': depth, 'reliability': reliability,
            'durability': durability}


@pytest.mark.parametrize(('topic', 'offers', 'expected'), [
    ('/x', [_offer()], ReplayQos(True, False, 5)),
    ('/x', [_offer(depth=3), _offer(depth=7)], ReplayQos(True, False, 7)),
    ('/x', [_offer(), _offer(reliability='best_effort')], ReplayQos(False, False, 5)),
    ('/x', [_offer(durability='transient_local')], ReplayQos(True, True, 5)),
    ('/x', [_offer(durability='transient_local'), _offer()], ReplayQos(True, False, 5)),
    ('/x', [_offer(history='keep_all', depth=0)], ReplayQos(True, False, 10, keep_all=True)),
    ('/x', [_offer(history='unknown', depth=0)], ReplayQos(True, False, 10)),
    ('/x', [], ReplayQos(True, False, 10)),
    (ifc.EPISODE_EVENTS, [], ReplayQos(True, True, 100)),
    (ifc.REWARD, [_offer(history='unknown', depth=0)], ReplayQos(True, False, 100)),
])
def test_playback_qos_rule(topic: str, offers: list[dict[str, object]],
                           expected: ReplayQos) -> None:
    type_name = ifc.TOPICS_BY_NAME[topic].type_name if topic in ifc.TOPICS_BY_NAME else 'a/b/C'
    assert playback_qos(topic, type_name, offers) == expected


def test_missing_unclosed_corrupt_and_foreign_inputs_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ReplayError, match='does not exist'):
        expand_inputs([tmp_path / 'nothing'])
    unclosed = tmp_path / 'unclosed'
    shutil.copytree(EPISODE_BAGS[1], unclosed)
    (unclosed / 'metadata.yaml').unlink()
    with pytest.raises(ReplayError, match='not a closed bag.*salvage'):
        open_bag(unclosed)
    truncated = tmp_path / 'truncated'
    shutil.copytree(EPISODE_BAGS[1], truncated)
    mcap = next(truncated.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(ReplayError, match='truncated.*unreadable or corrupt'):
        open_bag(truncated)
    text = tmp_path / 'notes.txt'
    text.write_text('hello')
    with pytest.raises(ReplayError, match='not a bag'):
        open_bag(text)


def test_a_corrupt_chunk_is_an_error_while_reading(tmp_path: Path) -> None:
    bag = tmp_path / 'flipped'
    shutil.copytree(EPISODE_BAGS[1], bag)
    mcap = next(bag.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    data[3000:3100] = bytes(b ^ 0xFF for b in data[3000:3100])  # inside the first chunk
    mcap.write_bytes(bytes(data))
    plan = make_plan([open_bag(bag)], ReplayOptions())
    with pytest.raises(ReplayError, match='flipped is corrupt after log time'):
        list(iter_plan(plan))


# --- the plan -----------------------------------------------------------------------------------

def test_the_run_plays_as_one_timeline_with_every_message_raw(sources: list[BagSource]) -> None:
    plan = make_plan(sources, ReplayOptions())
    durations = [e['bag_end_ns'] - e['bag_start_ns'] for e in INDEX['episodes']]
    assert plan.duration_ns == sum(durations)
    assert [s.position_ns for s in plan.segments] == [0, durations[0], sum(durations[:2])]
    played = list(iter_plan(plan))
    expected = [m for bag in EPISODE_BAGS for m in sorted(recorded(bag), key=lambda m: m[0])]
    assert [(p.bag_time_ns, p.topic, p.data) for p in played] == expected
    positions = [p.position_ns for p in played]
    assert positions == sorted(positions) and positions[0] == 0
    assert positions[-1] == plan.duration_ns
    # Position = the bag's offset on the timeline + the log time within the bag.
    for p in played:
        seg = max((s for s in plan.segments if s.begin_ns <= p.bag_time_ns <= s.end_ns
                   and s.position_ns <= p.position_ns), key=lambda s: s.position_ns)
        assert p.position_ns == seg.position_ns + p.bag_time_ns - seg.begin_ns


def test_offset_duration_and_topic_filter_cut_the_window(sources: list[BagSource]) -> None:
    full = list(iter_plan(make_plan(sources, ReplayOptions())))
    # From 0.2 s before the end of episode 0 to 0.3 s into episode 1.
    offset, duration = sources[0].duration_ns - S // 5, S // 2
    opts = ReplayOptions(start_offset_ns=offset, duration_ns=duration,
                         topics=(ifc.REWARD, ifc.COMMANDS))
    plan = make_plan(sources, opts)
    assert sorted(plan.topics) == sorted(opts.topics)
    got = list(iter_plan(plan))
    want = [p for p in full if offset <= p.position_ns <= offset + duration
            and p.topic in opts.topics]
    assert len(want) > 50
    assert [s.source.path for s in plan.segments] == EPISODE_BAGS[:2]
    assert [(p.position_ns + offset, p.topic, p.data) for p in got] == [
        (p.position_ns, p.topic, p.data) for p in want]
    assert plan.duration_ns == duration


@pytest.mark.parametrize(('options', 'match'), [
    (ReplayOptions(topics=('/nope', ifc.REWARD)), r'/nope are in none of the bags.*/reward'),
    (ReplayOptions(start_offset_ns=60 * S), 'start offset 60 s is past the end'),
])
def test_plan_errors_name_the_bad_value(sources: list[BagSource], options: ReplayOptions,
                                        match: str) -> None:
    with pytest.raises(ReplayError, match=match):
        make_plan(sources, options)


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'rate': 0.0}, 'rate must be'), ({'rate': float('inf')}, 'rate must be'),
    ({'start_offset_ns': -1}, 'start_offset_ns'), ({'duration_ns': 0}, 'duration_ns'),
    ({'clock_hz': -1.0}, 'clock rate'),
])
def test_bad_options_are_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ReplayError, match=match):
        ReplayOptions(**kwargs)  # type: ignore[arg-type]


# --- the player with a fake clock --------------------------------------------------------------

class FakeClock:
    """Monotonic ns that only moves when the player waits; scheduled actions fire at their
    time (like another thread calling the control), ending the wait they fall into."""

    def __init__(self) -> None:
        self.now = 10 * S
        self.events: list[tuple[int, Callable[[], None]]] = []

    def clock(self) -> int:
        return self.now

    def at(self, when_ns: int, action: Callable[[], None]) -> None:
        self.events.append((when_ns, action))
        self.events.sort(key=lambda e: e[0])

    def wait(self, timeout_s: float) -> None:
        target = self.now + max(1, round(timeout_s * 1e9))
        if self.events and self.events[0][0] <= target:
            when, action = self.events.pop(0)
            self.now = max(self.now, when)
            action()
            return
        self.now = target


def _plan(episode: int = 1, **kwargs: object) -> tuple[ReplayPlan, ReplayOptions]:
    options = ReplayOptions(**kwargs)  # type: ignore[arg-type]
    return make_plan([open_bag(EPISODE_BAGS[episode])], options), options


def _run(plan: ReplayPlan, options: ReplayOptions, fake: FakeClock, *,
         control: PlaybackControl | None = None, clock_log: list[tuple[int, int]] | None = None,
         max_loops: int | None = None) -> tuple[list[tuple[Played, int]], Player]:
    log: list[tuple[Played, int]] = []
    player = Player(plan, options, lambda topic, data: None,
                    publish_clock=(lambda t: clock_log.append((fake.now, t)))
                    if clock_log is not None else None,
                    control=control, clock=fake.clock, wait=fake.wait,
                    on_publish=lambda played, wall: log.append((played, wall)))
    player.run(max_loops)
    return log, player


@pytest.mark.parametrize('rate', [1.0, 2.5, 0.5])
def test_each_message_is_published_at_its_position_over_the_rate(rate: float) -> None:
    plan, options = _plan(rate=rate)
    fake = FakeClock()
    start = fake.now
    log, player = _run(plan, options, fake)
    assert [p for p, _ in log] == list(iter_plan(plan))
    for played, wall in log:
        # Never early; late by at most the 1 ns rounding of a wait.
        assert 0 <= wall - (start + played.position_ns / rate) <= 2
    assert player.stats.messages == len(log) == sum(t.message_count for t in plan.topics.values())
    assert not player.stats.interrupted and player.stats.loops == 1


def test_pause_freezes_the_position_and_resume_keeps_the_spacing() -> None:
    plan, options = _plan()
    fake = FakeClock()
    start = fake.now
    control = PlaybackControl()
    pause_at, resume_at = start + plan.duration_ns // 3, start + plan.duration_ns // 3 + 7 * S
    fake.at(pause_at, control.pause)
    fake.at(resume_at, control.resume)
    log, _ = _run(plan, options, fake, control=control)
    assert [p for p, _ in log] == list(iter_plan(plan))
    paused_for = resume_at - pause_at
    before = [(p, w) for p, w in log if w <= pause_at]
    after = [(p, w) for p, w in log if w > pause_at]
    assert before and after
    for played, wall in before:
        assert 0 <= wall - (start + played.position_ns) <= 2
    for played, wall in after:
        assert wall >= resume_at
        assert 0 <= wall - (start + played.position_ns + paused_for) <= 2


def test_start_paused_publishes_nothing_until_resumed() -> None:
    plan, options = _plan(start_paused=True)
    fake = FakeClock()
    players: list[Player] = []
    resume_at = fake.now + 30 * S
    fake.at(resume_at, lambda: players[0].control.resume())
    log: list[tuple[Played, int]] = []
    player = Player(plan, options, lambda topic, data: None, clock=fake.clock, wait=fake.wait,
                    on_publish=lambda played, wall: log.append((played, wall)))
    players.append(player)
    assert player.control.paused
    player.run()
    assert len(log) == sum(t.message_count for t in plan.topics.values())
    assert min(w for _, w in log) == resume_at


def test_stop_interrupts_and_reports_what_was_published() -> None:
    plan, options = _plan()
    fake = FakeClock()
    control = PlaybackControl()
    fake.at(fake.now + plan.duration_ns // 2, control.stop)
    log, player = _run(plan, options, fake, control=control)
    assert player.stats.interrupted
    assert 0 < player.stats.messages == len(log) < len(list(iter_plan(plan)))


def test_loop_replays_the_window_from_its_start() -> None:
    plan, options = _plan(loop=True, topics=(ifc.REWARD,))
    fake = FakeClock()
    start = fake.now
    log, player = _run(plan, options, fake, max_loops=3)
    one = list(iter_plan(plan))
    assert [p for p, _ in log] == one * 3
    assert player.stats.loops == 3
    # Pass k starts once pass k-1 has played its whole window.
    for k in range(3):
        first_wall = log[k * len(one)][1]
        assert 0 <= first_wall - (start + k * plan.duration_ns + one[0].position_ns) <= 2 * (k + 1)


def test_delay_and_clock_publish_the_bag_time() -> None:
    plan, options = _plan(clock_hz=20.0, delay_ns=S // 2)
    fake = FakeClock()
    start = fake.now
    ticks: list[tuple[int, int]] = []
    log, player = _run(plan, options, fake, clock_log=ticks)
    first_bag_time = plan.segments[0].begin_ns
    assert min(w for _, w in log) >= start + S // 2
    # Ticks every 50 ms of wall time from the start; during the delay the time stays at the
    # bag's beginning, then it follows the playback position.
    walls = [w for w, _ in ticks]
    assert walls[0] == start
    assert all(49_000_000 <= b - a <= 51_000_000 for a, b in zip(walls, walls[1:], strict=False))
    total_s = (walls[-1] - start) / 1e9
    assert player.stats.clock_ticks == len(ticks) == pytest.approx(total_s * 20 + 1, abs=1)
    for wall, bag_time in ticks:
        expected = first_bag_time + max(0, wall - (start + S // 2))
        assert abs(bag_time - expected) <= 2


def test_text_commands_drive_the_control() -> None:
    control = PlaybackControl()
    assert control.command('\n') == 'paused' and control.paused
    assert control.command('toggle') == 'playing' and not control.paused
    assert control.command('pause') == 'paused' and control.paused
    assert control.command('r') == 'playing' and not control.paused
    assert 'unknown command' in control.command('jump')
    assert control.command('quit') == 'stopping' and control.stopped


# --- the command line (bad input needs no ROS) ----------------------------------------------

@pytest.mark.parametrize(('argv', 'match'), [
    ([str(BAGS / 'missing')], 'does not exist'),
    ([str(BAGS), '--topics', '/nope'], '/nope are in none of the bags'),
    ([str(BAGS), '--start-offset', '100'], 'past the end'),
    ([str(BAGS), '--rate', '0'], 'expected a finite number > 0'),
])
def test_cli_bad_input_exits_2_with_a_clear_message(argv: list[str], match: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = replay_node.main([*argv, '--disable-keyboard-controls'])
    except SystemExit as exc:  # argparse
        code = exc.code
    assert code == 2
    assert match in capsys.readouterr().err
    assert not rclpy.ok()


# --- the node ---------------------------------------------------------------------------------


class Receiver(Node):
    """Raw subscriptions to the played topics (reliable topics: reliable, deep queue)."""

    def __init__(self, context: Context, plan: ReplayPlan) -> None:
        super().__init__('replay_receiver', context=context)
        self.got: dict[str, list[bytes]] = defaultdict(list)
        self._lock = threading.Lock()
        for topic in plan.topics.values():
            qos = QoSProfile(depth=10_000, reliability=(
                ReliabilityPolicy.RELIABLE if topic.qos.reliable
                else ReliabilityPolicy.BEST_EFFORT))
            self.create_subscription(ifc.message_class(topic.type_name), topic.name,
                                     self._callback(topic.name), qos, raw=True)

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        def on_message(data: bytes) -> None:
            with self._lock:
                self.got[topic].append(bytes(data))
        return on_message

    def count(self) -> int:
        with self._lock:
            return sum(len(v) for v in self.got.values())


@pytest.fixture
def spinning() -> Iterator[Callable[[Context, Node], SingleThreadedExecutor]]:
    started: list[tuple[SingleThreadedExecutor, threading.Thread]] = []

    def start(ctx: Context, node: Node) -> SingleThreadedExecutor:
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        thread = threading.Thread(target=executor.spin, daemon=True)
        thread.start()
        started.append((executor, thread))
        return executor

    yield start
    for executor, thread in started:
        executor.shutdown(timeout_sec=1.0)
        thread.join(timeout=2.0)


def _wait_for(done: Callable[[], bool], timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > deadline:
            pytest.fail(f'condition not met within {timeout_s} s')
        time.sleep(0.01)


def test_node_publishes_every_message_raw_in_order_with_the_recorded_qos(
        context: Context, spinning: Callable[[Context, Node], SingleThreadedExecutor]) -> None:
    # Every reliable topic of episode 1 (/clock is best effort: losses would be allowed).
    topics = tuple(sorted(t for t in INDEX['episodes'][1]['message_counts'] if t != ifc.CLOCK))
    plan, options = _plan(rate=2.0, topics=topics)
    receiver = Receiver(context, plan)
    spinning(context, receiver)
    qos_seen: dict[str, tuple[object, object]] = {}
    released: list[tuple[int, int]] = []

    def on_publish(played: Played, wall: int) -> None:
        released.append((played.position_ns, wall))
        if played.topic not in qos_seen:
            info = receiver.get_publishers_info_by_topic(played.topic)
            mine = [i for i in info if i.node_name == replay_node.NODE_NAME]
            qos_seen[played.topic] = (mine[0].qos_profile.reliability,
                                      mine[0].qos_profile.durability)

    stats = replay_node.play(plan, options, context=context, wait_for_subscribers_s=15.0,
                             on_publish=on_publish, log=lambda text: None)
    want: dict[str, list[bytes]] = defaultdict(list)
    for _, topic, data in sorted(recorded(EPISODE_BAGS[1]), key=lambda m: m[0]):
        if topic in topics:
            want[topic].append(data)
    total = sum(len(v) for v in want.values())
    assert stats.messages == total and not stats.interrupted
    _wait_for(lambda: receiver.count() >= total)
    assert dict(receiver.got) == dict(want)  # per topic: every message, in order, unchanged
    assert qos_seen[ifc.EPISODE_EVENTS] == (ReliabilityPolicy.RELIABLE,
                                            DurabilityPolicy.TRANSIENT_LOCAL)
    assert qos_seen[ifc.JOINT_STATES] == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
    # Never early: each message is released at its position over the rate, or later (the
    # messages span 0.2 s and more of log time: publishing without waiting would fail this).
    # Late only loosely (a loaded machine): the rate itself is checked with the fake clock.
    assert stats.start_ns is not None
    assert released[-1][0] - released[0][0] > 0.2 * S
    assert all(wall >= stats.start_ns + pos / options.rate for pos, wall in released)
    last_pos, last_wall = released[-1]
    assert last_wall - (stats.start_ns + last_pos / options.rate) < 5 * S
    receiver.destroy_node()


def test_node_starts_paused_until_the_resume_service_and_publishes_clock(
        context: Context, spinning: Callable[[Context, Node], SingleThreadedExecutor]) -> None:
    plan, options = _plan(topics=(ifc.REWARD,), clock_hz=50.0)
    receiver = Receiver(context, plan)
    clocks: list[int] = []
    receiver.create_subscription(
        ifc.message_class(ifc.TOPICS_BY_NAME[ifc.CLOCK].type_name), ifc.CLOCK,
        lambda m: clocks.append(m.clock.sec * S + m.clock.nanosec),
        ifc.qos_profile(ifc.CLOCK_QOS))
    client = receiver.create_client(Trigger, f'/{replay_node.NODE_NAME}/resume')
    spinning(context, receiver)
    control = PlaybackControl(paused=True)
    result: dict[str, object] = {}
    worker = threading.Thread(target=lambda: result.update(stats=replay_node.play(
        plan, options, context=context, control=control, wait_for_subscribers_s=15.0,
        log=lambda text: None)), daemon=True)
    worker.start()
    try:
        assert client.wait_for_service(timeout_sec=15.0)
        _wait_for(lambda: len(clocks) >= 3)  # the clock ticks while paused...
        assert receiver.count() == 0 and control.paused  # ...but nothing is played
        frozen = set(clocks)
        assert frozen == {plan.segments[0].begin_ns}
        future = client.call_async(Trigger.Request())
        _wait_for(future.done)
        assert future.result().success and future.result().message == 'playing'
        want = plan.topics[ifc.REWARD].message_count
        _wait_for(lambda: receiver.count() >= want)
        worker.join(timeout=15.0)
        assert not worker.is_alive()
    finally:
        control.stop()
        worker.join(timeout=5.0)
    assert receiver.count() == want
    # Once playing, /clock follows the bag time within the episode's log-time range.
    seg = plan.segments[0]
    assert all(seg.begin_ns <= c <= seg.end_ns for c in clocks)
    assert max(clocks) > seg.begin_ns
    receiver.destroy_node()
