"""State plots: fields by name, several topics at once, decoding off the GUI thread, stale
results dropped, closing mid-decode; the worker thread on its own; the message tree.

The fixture bag is written here with the project's writer (``EpisodeBagWriter``) with values
that are functions of the message index, so that what the plot shows can be checked against
what was written.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PySide6.QtCore import Qt

from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_interfaces.cdr import default_typestore
from reel_annotator import state_fields, state_plot
from reel_annotator.bagmodel import EpisodeBag
from reel_annotator.decode_worker import CoalescingWorker
from reel_annotator.message_tree import MessageTree, hex_rows, message_rows
from reel_annotator.raw_view import RawView
from reel_annotator.state_fields import (
    Extractor,
    WindowDecoder,
    WindowRequest,
    default_selection,
    fields_of,
    sample_step,
    window_at,
    window_suits,
)
from reel_annotator.state_plot import StatePlotView

TS = default_typestore()
T = TS.types
JS, ODOM, REWARD, MARKERS = '/joint_states', '/ball/odom', '/reward', '/markers'
START_NS = 1_000_000_000
STEP_NS = 10_000_000
N = 600  # 6 s at 100 Hz
NAMES = ['j1', 'j2', 'j3']
WAIT_MS = 10_000


def _stamp(ns: int) -> Any:
    return T['builtin_interfaces/msg/Time'](ns // 10**9, ns % 10**9)


def _header(ns: int, frame: str = 'base') -> Any:
    return T['std_msgs/msg/Header'](_stamp(ns), frame)


def joint_state(i: int, names: list[str] | None = None) -> Any:
    names = NAMES if names is None else names
    pos = {'j1': i * 0.01, 'j2': 1.0 + i * 0.01, 'j3': 2.0 - i * 0.01}
    vel = {'j1': -float(i), 'j2': 0.5, 'j3': float(i % 7)}
    return T['sensor_msgs/msg/JointState'](
        _header(START_NS + i * STEP_NS), list(names), np.array([pos[n] for n in names]),
        np.array([vel[n] for n in names]), np.array([], dtype=np.float64))


def odometry(i: int) -> Any:
    vec3 = T['geometry_msgs/msg/Vector3']
    return T['nav_msgs/msg/Odometry'](
        _header(START_NS + i * STEP_NS, 'plate'), 'ball',
        T['geometry_msgs/msg/PoseWithCovariance'](
            T['geometry_msgs/msg/Pose'](
                T['geometry_msgs/msg/Point'](math.sin(i / 10), i * 0.001, 0.0),
                T['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0)), np.zeros(36)),
        T['geometry_msgs/msg/TwistWithCovariance'](
            T['geometry_msgs/msg/Twist'](vec3(0.1, 0.2, 0.0), vec3(0.0, 0.0, 0.0)),
            np.zeros(36)))


def reward(i: int) -> Any:
    return T['geometry_msgs/msg/Vector3Stamped'](
        _header(START_NS + i * STEP_NS), T['geometry_msgs/msg/Vector3'](float(i), 1.0, 1.0))


def marker_array(i: int) -> Any:
    """Two sphere markers (visualization_msgs/MarkerArray), the k-th at x = k."""
    vec3, point = T['geometry_msgs/msg/Vector3'], T['geometry_msgs/msg/Point']
    markers = [T['visualization_msgs/msg/Marker'](
        _header(START_NS + i * STEP_NS), 'ball', k, 2, 0,
        T['geometry_msgs/msg/Pose'](point(float(k), 0.0, 0.0),
                                    T['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0)),
        vec3(0.1, 0.1, 0.1), T['std_msgs/msg/ColorRGBA'](1.0, 0.0, 0.0, 1.0),
        T['builtin_interfaces/msg/Duration'](0, 0), False, [], [], '',
        T['sensor_msgs/msg/CompressedImage'](_header(0), '', np.zeros(0, np.uint8)), [], '',
        '', T['visualization_msgs/msg/MeshFile']('', np.zeros(0, np.uint8)), False)
        for k in range(2)]
    return T['visualization_msgs/msg/MarkerArray'](markers)


def write_bag(path: Path, n: int = N) -> Path:
    types = {JS: 'sensor_msgs/msg/JointState', ODOM: 'nav_msgs/msg/Odometry',
             REWARD: 'geometry_msgs/msg/Vector3Stamped'}
    makers = {JS: joint_state, ODOM: odometry, REWARD: reward}
    with EpisodeBagWriter(path, [TopicInfo(t, ty) for t, ty in types.items()],
                          flush=FlushPolicy(fsync=False)) as writer:
        for i in range(n):
            for topic, make in makers.items():
                writer.write(topic, types[topic], START_NS + i * STEP_NS,
                             bytes(TS.serialize_cdr(make(i), types[topic])))
    return path


@pytest.fixture(scope='module')
def bag_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_bag(tmp_path_factory.mktemp('plots') / 'bag')


@pytest.fixture
def bag(bag_dir: Path) -> Iterator[EpisodeBag]:
    episode = EpisodeBag(bag_dir)
    yield episode
    episode.close()


@pytest.fixture(autouse=True)
def fresh_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every test starts without remembered field choices."""
    monkeypatch.setattr(StatePlotView, 'remembered', {})


@pytest.fixture
def plot_view(qtbot: Any) -> Iterator[Callable[..., StatePlotView]]:
    """``plot_view(bag)``: a shown StatePlotView (closed at the end)."""
    made: list[StatePlotView] = []

    def make(bag: Any, span_ns: int | None = None) -> StatePlotView:
        view = StatePlotView(bag)
        if span_ns is not None:
            view.span_ns = span_ns
        widget = view.widget()
        qtbot.addWidget(widget)
        widget.resize(900, 400)
        widget.show()
        qtbot.waitExposed(widget)
        made.append(view)
        return view

    yield make
    for view in made:
        view.close()


def wait_catalog(qtbot: Any, view: StatePlotView, t_ns: int) -> None:
    view.show_at(t_ns)
    qtbot.waitUntil(lambda: view.catalog is not None, timeout=WAIT_MS)


def wait_shown(qtbot: Any, view: StatePlotView) -> None:
    qtbot.waitUntil(lambda: view.shown is not None
                    and view.shown.generation == view.generation, timeout=WAIT_MS)


def js_index(t_ns: int) -> int:
    return (t_ns - START_NS) // STEP_NS


# -- field names -----------------------------------------------------------------------------

def test_joint_states_are_named_by_joint_and_other_types_by_path() -> None:
    js = fields_of(JS, 'sensor_msgs/msg/JointState', joint_state(3), 10)
    assert [f.key for f in js.fields] == [
        'j1 position', 'j2 position', 'j3 position', 'j1 velocity', 'j2 velocity',
        'j3 velocity']  # no effort: the message leaves it empty
    assert {f.group for f in js.fields} == {'position', 'velocity'}
    assert js.fields[1].label == '/joint_states j2 position'
    odom = fields_of(ODOM, 'nav_msgs/msg/Odometry', odometry(3)).by_key()
    assert {'pose.pose.position.x', 'pose.pose.orientation.w', 'twist.twist.linear.y',
            'pose.covariance[0]', 'pose.covariance[35]'} <= set(odom)
    assert odom['pose.pose.position.x'].group == 'pose.pose.position'
    assert not any(k.startswith('header') for k in odom)  # the stamp is the x axis
    vec = fields_of(REWARD, 'geometry_msgs/msg/Vector3Stamped', reward(3))
    assert [f.key for f in vec.fields] == ['vector.x', 'vector.y', 'vector.z']
    cmd = T['std_msgs/msg/Float64MultiArray'](
        T['std_msgs/msg/MultiArrayLayout']([], 0), np.array([1.0, 2.0]))
    assert [f.key for f in fields_of('/cmd', 'std_msgs/msg/Float64MultiArray', cmd).fields] \
        == ['layout.data_offset', 'data[0]', 'data[1]']
    markers = fields_of(MARKERS, 'visualization_msgs/msg/MarkerArray', marker_array(0))
    keys = [f.key for f in markers.fields]
    assert 'markers[1].pose.position.x' in keys and 'markers[0].color.r' in keys
    assert 'markers[0].SPHERE' not in keys  # a constant of the type, not data
    assert fields_of('/x', 'acme/msg/X', None).note == 'not decoded'


def test_unnamed_joints_fall_back_to_indexes() -> None:
    msg = joint_state(1)
    msg.name = []
    keys = [f.key for f in fields_of(JS, 'sensor_msgs/msg/JointState', msg).fields]
    assert keys[:2] == ['position[0]', 'position[1]']


def test_the_extractor_reads_joints_by_name_whatever_their_order() -> None:
    specs = {f.key: f for f in fields_of(JS, 'sensor_msgs/msg/JointState',
                                         joint_state(0)).fields}
    extractor = Extractor([specs['j2 position'], specs['j3 velocity'], specs['j1 position']])
    row = np.zeros(3)
    extractor.row(joint_state(5), row)
    np.testing.assert_allclose(row, [1.05, 5.0, 0.05])
    extractor.row(joint_state(5, ['j3', 'j1', 'j2']), row)  # another order: same values
    np.testing.assert_allclose(row, [1.05, 5.0, 0.05])
    extractor.row(joint_state(5, ['j3', 'j1']), row)  # j2 missing: NaN
    assert math.isnan(row[0]) and row[1] == 5.0 and row[2] == pytest.approx(0.05)


def test_the_default_ticks_the_ball_and_the_joint_positions() -> None:
    catalog = {
        JS: fields_of(JS, 'sensor_msgs/msg/JointState', joint_state(0)),
        '/ball/odom': fields_of('/ball/odom', 'nav_msgs/msg/Odometry', odometry(0)),
    }
    assert [f.key for f in default_selection(catalog)] == [
        'pose.pose.position.x', 'pose.pose.position.y', 'j1 position', 'j2 position',
        'j3 position']
    other = {'/clock': fields_of('/clock', 'rosgraph_msgs/msg/Clock',
                                 T['rosgraph_msgs/msg/Clock'](_stamp(5))),
             REWARD: fields_of(REWARD, 'geometry_msgs/msg/Vector3Stamped', reward(0))}
    assert [f.key for f in default_selection(other)] == ['vector.x', 'vector.y', 'vector.z']


# -- windows ---------------------------------------------------------------------------------

@pytest.mark.parametrize(('n', 'max_samples', 'step'), [
    (0, 10, 1), (10, 10, 1), (11, 10, 2), (2001, 1024, 2), (5000, 1024, 8)])
def test_the_sample_step_is_a_power_of_two(n: int, max_samples: int, step: int) -> None:
    assert sample_step(n, max_samples) == step


def test_a_sample_step_needs_a_positive_maximum() -> None:
    with pytest.raises(ValueError, match='max_samples = 0 is invalid'):
        sample_step(5, 0)


@pytest.mark.parametrize(('t', 'lead', 'window'), [
    (50, 0.5, (40, 60)), (50, 0.125, (48, 68)), (2, 0.5, (0, 20)), (99, 0.5, (80, 100))])
def test_windows_stay_inside_the_bag(t: int, lead: float, window: tuple[int, int]) -> None:
    assert window_at(t, 0, 100, 20, lead) == window
    assert window_at(t, 0, 10, 20, lead) == (0, 10)  # a short bag: the whole of it


@pytest.mark.parametrize(('t', 'suits'), [
    (40, False), (44, False), (45, True), (75, True), (76, False), (90, False)])
def test_a_window_suits_the_playhead_away_from_its_edges(t: int, suits: bool) -> None:
    assert window_suits((40, 80), t, 0, 100, 1 / 8) is suits
    assert window_suits((0, 20), 1, 0, 100, 1 / 8)  # the bag's start: no earlier window
    assert window_suits((80, 100), 99, 0, 100, 1 / 8)


@pytest.mark.parametrize(('data', 'current', 'expected'), [
    ((0.0, 1.0), None, (0.0, 1.0)),
    ((-0.1015, 0.27), None, (-0.2, 0.3)),
    ((0.1, 0.9), (0.0, 1.0), (0.0, 1.0)),   # fits and fills half: the axis stays
    ((0.1, 0.3), (0.0, 1.0), (0.1, 0.3)),   # fills less than half: zoom in
    ((0.5, 1.2), (0.0, 1.0), (0.4, 1.2)),   # does not fit: move
    ((2.0, 2.0), None, (1.75, 2.25)),       # a constant: room around it
    (None, None, (-1.0, 1.0)),
])
def test_the_y_range_is_round_and_steady(data: Any, current: Any,
                                         expected: tuple[float, float]) -> None:
    assert state_plot.steady_y_range(data, current) == pytest.approx(expected)


def test_the_decoder_decimates_and_reuses_decoded_blocks(bag: EpisodeBag) -> None:
    specs = fields_of(JS, 'sensor_msgs/msg/JointState', joint_state(0)).by_key()
    decoder = WindowDecoder(bag)
    sel = ((JS, (specs['j2 position'],)),)
    t0, t1 = START_NS, START_NS + 299 * STEP_NS
    result = decoder.decode(WindowRequest(1, t0, t1, sel, max_samples=100))
    assert result is not None
    series = result.series[JS]
    assert series.step == 4  # 300 messages, at most 100 samples
    idx = np.arange(0, 300, 4)
    np.testing.assert_allclose(series.columns['j2 position'], 1.0 + idx * 0.01)
    np.testing.assert_array_equal(series.stamps_ns, START_NS + idx * STEP_NS)
    np.testing.assert_allclose(series.x_s, idx * STEP_NS / 1e9)
    assert result.decoded == state_fields.BLOCK_SAMPLES  # whole blocks: samples 0..127
    again = decoder.decode(WindowRequest(2, t0 + 40 * STEP_NS, t1, sel, max_samples=100))
    assert again is not None and again.decoded == 0  # all from the block cache
    assert decoder.decode(WindowRequest(3, t0, t1, sel), lambda: True) is None  # stopped


# -- the plot view ---------------------------------------------------------------------------

def test_several_fields_of_two_topics_are_plotted_with_the_values_written(
        qtbot: Any, bag: EpisodeBag, plot_view: Callable[..., StatePlotView]) -> None:
    view = plot_view(bag, span_ns=2 * 10**9)
    t = START_NS + 300 * STEP_NS
    wait_catalog(qtbot, view, t)
    # The picker names the joints; the defaults are ticked (no ball here: /joint_states).
    assert view.picker.leaf(JS, 'j2 position') is not None
    assert view.picker.leaf(JS, 'j2 position').text(0) == 'j2'
    wanted = [(JS, 'j2 position'), (JS, 'j1 velocity'), (ODOM, 'pose.pose.position.x'),
              (ODOM, 'pose.pose.position.y')]
    view.picker.set_checked(wanted, only=True)
    qtbot.waitUntil(lambda: set(view.curves) == set(wanted), timeout=WAIT_MS)
    wait_shown(qtbot, view)
    t0, t1 = view.shown.t0_ns, view.shown.t1_ns
    assert (t0, t1) == (t - 10**9, t + 10**9)  # 2 s centred on the playhead
    i = np.arange(js_index(t0), js_index(t1) + 1)  # 201 messages: every one of them
    expected = {(JS, 'j2 position'): 1.0 + i * 0.01, (JS, 'j1 velocity'): -i.astype(float),
                (ODOM, 'pose.pose.position.x'): np.sin(i / 10),
                (ODOM, 'pose.pose.position.y'): i * 0.001}
    for fid, values in expected.items():
        data = view.curve_data(*fid)
        assert data is not None, fid
        x, y = data
        np.testing.assert_allclose(y, values, err_msg=str(fid))
        np.testing.assert_allclose(x, (i * STEP_NS + START_NS - bag.start_ns) / 1e9)
        # The curve on screen is that data: one path element per sample.
        path = view.curves[fid].path()
        assert path.elementCount() == len(values)
        last = path.elementAt(path.elementCount() - 1)
        assert (last.x, last.y) == pytest.approx((x[-1], values[-1]))
    # The legend is the picker: each drawn field shows its curve's colour.
    colours = {view.picker.colour_of(*fid) for fid in wanted}
    assert len(colours) == 4
    for fid in wanted:
        assert view.curves[fid].pen().color().name() == view.picker.colour_of(*fid)
    assert view.picker.colour_of(JS, 'j3 position') is None  # not ticked: no swatch
    assert view.viewbox.viewRange()[0] == pytest.approx([(t0 - bag.start_ns) / 1e9,
                                                         (t1 - bag.start_ns) / 1e9])
    assert '4 fields of 2 topics' in view.note.text()
    # Unticking removes the curve at once, without waiting for the worker.
    view.picker.set_checked([(ODOM, 'pose.pose.position.y')], on=False)
    qtbot.waitUntil(lambda: (ODOM, 'pose.pose.position.y') not in view.curves,
                    timeout=WAIT_MS)


def test_the_plot_follows_the_playhead_and_pages_ahead_when_playing(
        qtbot: Any, bag: EpisodeBag, plot_view: Callable[..., StatePlotView]) -> None:
    view = plot_view(bag, span_ns=2 * 10**9)
    t = START_NS + 100 * STEP_NS
    wait_catalog(qtbot, view, t)
    view.picker.set_checked([(JS, 'j1 position')], only=True)
    qtbot.waitUntil(lambda: list(view.curves) == [(JS, 'j1 position')], timeout=WAIT_MS)
    wait_shown(qtbot, view)
    first = (view.shown.t0_ns, view.shown.t1_ns)
    # Play forward in small steps: past the middle the next window is asked for ...
    while t < (first[0] + first[1]) // 2 + STEP_NS:
        t += 5 * STEP_NS
        view.show_at(t)
    assert view._next is not None and view._next[0] > first[0]
    asked = view.generation
    qtbot.waitUntil(lambda: view._ready is not None, timeout=WAIT_MS)
    assert (view.shown.t0_ns, view.shown.t1_ns) == first  # not shown before it is due
    # ... and shown when the playhead nears the edge, with the playhead an eighth in.
    edge = first[1] - (first[1] - first[0]) // 8
    while t <= edge:
        t += 5 * STEP_NS
        view.show_at(t)
    assert view.generation == asked and view.stale_dropped == 0
    t0, t1 = view.shown.t0_ns, view.shown.t1_ns
    assert t0 < t < t1 and t - t0 <= (t1 - t0) // 4
    x, y = view.curve_data(JS, 'j1 position')
    np.testing.assert_allclose(y, ((x * 1e9 + bag.start_ns - START_NS) / STEP_NS) * 0.01,
                               atol=1e-9)
    # A jump elsewhere: a window centred there.
    far = START_NS + 500 * STEP_NS
    view.show_at(far)
    wait_shown(qtbot, view)
    assert (view.shown.t0_ns + view.shown.t1_ns) // 2 == min(far, bag.end_ns - 10**9)


def test_decoding_happens_in_the_worker_thread(qtbot: Any, bag: EpisodeBag,
                                                plot_view: Callable[..., StatePlotView],
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    threads: dict[str, set[int]] = {'decode': set(), 'catalog': set(), 'paths': set(),
                                     'raw': set()}
    decode, catalog_of, plot_page = (WindowDecoder.decode, state_fields.catalog_of,
                                     state_plot.plot_page)
    raw = bag.raw

    def spy(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapped(*args: Any, **kwargs: Any) -> Any:
            threads[name].add(threading.get_ident())
            return fn(*args, **kwargs)
        return wrapped

    monkeypatch.setattr(WindowDecoder, 'decode', spy('decode', decode))
    monkeypatch.setattr(state_fields, 'catalog_of', spy('catalog', catalog_of))
    monkeypatch.setattr(state_plot, 'plot_page', spy('paths', plot_page))
    monkeypatch.setattr(bag, 'raw', spy('raw', raw))
    view = plot_view(bag)
    wait_catalog(qtbot, view, START_NS + 10**9)
    wait_shown(qtbot, view)
    gui = threading.get_ident()
    assert view.worker is not None, 'no worker thread: decoded in the GUI thread?'
    worker = view.worker.thread_ident
    assert worker is not None and worker != gui
    assert threads == {'decode': {worker}, 'catalog': {worker}, 'paths': {worker},
                       'raw': {worker}}


class Gate:
    """A ``WindowDecoder.decode`` (:attr:`method`) that waits at a gate before it decodes,
    polling ``should_stop`` meanwhile (``obey_stop``) or not."""

    def __init__(self, obey_stop: bool = True) -> None:
        self.obey_stop = obey_stop
        self.open = threading.Event()
        self.entered = threading.Event()
        self.calls: list[int] = []
        original = WindowDecoder.decode

        def method(decoder: Any, request: Any,
                   should_stop: Callable[[], bool] = lambda: False) -> Any:
            self.calls.append(request.generation)
            self.entered.set()
            while not self.open.wait(0.005):
                if self.obey_stop and should_stop():
                    return None
            return original(decoder, request, lambda: False)

        self.method = method


def test_stale_results_are_dropped(qtbot: Any, bag: EpisodeBag,
                                   plot_view: Callable[..., StatePlotView],
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    gate = Gate(obey_stop=False)  # the first result is delivered, late
    monkeypatch.setattr(WindowDecoder, 'decode', gate.method)
    view = plot_view(bag, span_ns=10**9)
    t1 = START_NS + 100 * STEP_NS
    wait_catalog(qtbot, view, t1)
    view.show_at(t1)
    qtbot.waitUntil(gate.entered.is_set, timeout=WAIT_MS)
    first = view.generation
    t2 = START_NS + 500 * STEP_NS  # a jump while the first window is decoding
    view.show_at(t2)
    assert view.generation > first
    gate.open.set()
    wait_shown(qtbot, view)
    assert view.stale_dropped >= 1  # the first window's result came back and was dropped
    assert view.shown.t0_ns <= t2 <= view.shown.t1_ns
    assert gate.calls == [first, view.generation]


def test_a_fast_scrub_decodes_only_where_it_stops(qtbot: Any, bag: EpisodeBag,
                                                   plot_view: Callable[..., StatePlotView],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    view = plot_view(bag, span_ns=10**9)
    wait_catalog(qtbot, view, START_NS)
    wait_shown(qtbot, view)
    decoded: list[int] = []
    decode = WindowDecoder.decode

    def spy(decoder: Any, request: Any, should_stop: Callable[[], bool] = lambda: False
            ) -> Any:
        decoded.append(request.generation)
        return decode(decoder, request, should_stop)

    monkeypatch.setattr(WindowDecoder, 'decode', spy)
    for k in range(10):  # a jump every frame (no event loop in between: timing-proof)
        view.show_at(START_NS + (50 + 53 * k) * STEP_NS)
        time.sleep(0.01)  # time for a worker to start on a request, were one submitted
    wait_shown(qtbot, view)
    assert decoded == [view.generation]  # only the window where the playhead stopped
    last = START_NS + (50 + 53 * 9) * STEP_NS
    assert view.shown.t0_ns <= last <= view.shown.t1_ns


def test_the_worker_runs_only_the_latest_job() -> None:
    gate = threading.Event()
    ran: list[int] = []
    got: list[int] = []

    def work(job: int, should_stop: Callable[[], bool]) -> int:
        ran.append(job)
        if job == 0:
            gate.wait(5)
        return job

    worker = CoalescingWorker(work, got.append)
    try:
        worker.submit(0)
        deadline = time.monotonic() + 5
        while not ran and time.monotonic() < deadline:
            time.sleep(0.001)
        for job in range(1, 6):
            worker.submit(job)
        gate.set()
        deadline = time.monotonic() + 5
        while worker.busy and time.monotonic() < deadline:
            time.sleep(0.001)
        assert ran == [0, 5] and got == [0, 5]
    finally:
        worker.stop()
    assert not worker.alive


def test_a_stopped_worker_delivers_nothing_even_if_its_job_ends_later() -> None:
    gate = threading.Event()
    started = threading.Event()
    got: list[Any] = []

    def work(job: Any, should_stop: Callable[[], bool]) -> Any:
        started.set()
        gate.wait(5)  # ignores should_stop: a job that cannot be interrupted
        return job

    worker = CoalescingWorker(work, got.append)
    worker.submit('late')
    assert started.wait(5)
    worker.stop(timeout_s=0.01)  # returns while the job still runs
    assert worker.alive
    gate.set()
    deadline = time.monotonic() + 5
    while worker.alive and time.monotonic() < deadline:
        time.sleep(0.001)
    assert not worker.alive and got == []
    worker.submit('after')  # ignored
    assert got == []


def test_closing_the_view_and_the_bag_mid_decode_is_safe(
        qtbot: Any, bag_dir: Path, plot_view: Callable[..., StatePlotView],
        monkeypatch: pytest.MonkeyPatch) -> None:
    gate = Gate()
    monkeypatch.setattr(WindowDecoder, 'decode', gate.method)
    bag = EpisodeBag(bag_dir)
    view = plot_view(bag)
    wait_catalog(qtbot, view, START_NS + 10**9)
    qtbot.waitUntil(gate.entered.is_set, timeout=WAIT_MS)  # the first window is being decoded
    t0 = time.monotonic()
    view.close()  # as the main window does before it closes the bag
    assert time.monotonic() - t0 < 1.0 and not view.worker.alive
    bag.close()
    gate.open.set()
    qtbot.wait(100)
    assert view.shown is None and view.stale_dropped == 0  # nothing reached the view
    view.show_at(START_NS + 2 * 10**9)  # a closed view ignores the playhead
    qtbot.wait(50)
    assert view.shown is None


def test_closing_the_bag_under_a_running_decode_is_safe(
        qtbot: Any, bag_dir: Path, plot_view: Callable[..., StatePlotView]) -> None:
    bag = EpisodeBag(bag_dir, chunk_cache_bytes=0)
    view = plot_view(bag, span_ns=10 * 10**9)  # the whole bag: 600 messages of 2 topics
    view.max_samples = 10_000
    wait_catalog(qtbot, view, START_NS)
    view.picker.set_checked([(JS, 'j1 position'), (ODOM, 'pose.pose.position.x')], only=True)
    qtbot.waitUntil(lambda: view.worker.busy, timeout=WAIT_MS)
    bag.close()  # under the worker: its reads now fail, it gives the window up
    qtbot.waitUntil(lambda: not view.worker.busy, timeout=WAIT_MS)
    assert view.worker.errors == []
    view.close()
    assert not view.worker.alive


def test_destroying_the_widget_mid_decode_stops_the_worker(
        qtbot: Any, bag: EpisodeBag, monkeypatch: pytest.MonkeyPatch) -> None:
    import shiboken6

    gate = Gate()
    monkeypatch.setattr(WindowDecoder, 'decode', gate.method)
    view = StatePlotView(bag)
    widget = view.widget()
    widget.show()
    qtbot.waitExposed(widget)
    wait_catalog(qtbot, view, START_NS + 10**9)
    qtbot.waitUntil(gate.entered.is_set, timeout=WAIT_MS)
    worker = view.worker
    shiboken6.delete(widget)  # its owner dropped it without close()
    assert worker.stopped
    gate.open.set()
    deadline = time.monotonic() + 5
    while worker.alive and time.monotonic() < deadline:
        qtbot.wait(10)
    assert not worker.alive and view.shown is None


def test_the_choice_of_fields_is_remembered_for_the_next_bag(
        qtbot: Any, bag: EpisodeBag, plot_view: Callable[..., StatePlotView]) -> None:
    first = plot_view(bag)
    wait_catalog(qtbot, first, START_NS)
    first.picker.set_checked([(JS, 'j3 velocity'), (REWARD, 'vector.x')], only=True)
    qtbot.waitUntil(lambda: len(first.curves) == 2, timeout=WAIT_MS)
    first.close()
    second = plot_view(bag)
    wait_catalog(qtbot, second, START_NS)
    assert [(f.topic, f.key) for f in second.picker.selected()] == [
        (JS, 'j3 velocity'), (REWARD, 'vector.x')]


def test_the_picker_filters_fields_by_name(qtbot: Any, bag: EpisodeBag,
                                           plot_view: Callable[..., StatePlotView]) -> None:
    view = plot_view(bag)
    wait_catalog(qtbot, view, START_NS)
    view.picker.filter.setText('j2')
    shown = [f.key for f in view.picker.fields()
             if not view.picker.leaf(f.topic, f.key).isHidden()]
    assert shown == ['j2 position', 'j2 velocity']
    view.picker.filter.setText('')
    assert not view.picker.leaf(ODOM, 'twist.twist.linear.x').isHidden()
    # Ticking a group ticks its fields (Qt's tristate), one selection change.
    group = view.picker.leaf(JS, 'j1 velocity').parent()
    assert group.text(0) == 'velocity'
    group.setCheckState(0, Qt.CheckState.Checked)
    qtbot.waitUntil(lambda: {(JS, 'j1 velocity'), (JS, 'j2 velocity'),
                             (JS, 'j3 velocity')} <= set(view.curves), timeout=WAIT_MS)


# -- the message tree ------------------------------------------------------------------------

def test_the_tree_shows_nested_fields_and_joints_by_name(qtbot: Any, bag: EpisodeBag) -> None:
    view = RawView(bag)
    widget = view.widget()
    qtbot.addWidget(widget)
    widget.show()
    view.combo.setCurrentIndex(list(bag.tracks).index(JS))
    t = START_NS + 42 * STEP_NS
    view.show_at(t)
    tree = view.tree
    assert view.header.text().startswith(f'{JS} [43/{N}]')
    assert tree.item_at('header', 'stamp', 'sec').text(1) == '1'
    assert tree.item_at('header', 'stamp', 'nanosec').text(1) == str(42 * STEP_NS)
    assert tree.item_at('header', 'frame_id').text(1) == "'base'"
    position = tree.item_at('position')
    assert position.text(2) == 'float64[3]' and position.text(1).startswith('[3] 0.42')
    assert [position.child(k).text(0) for k in range(3)] == NAMES  # by joint name
    assert tree.item_at('position', 'j2').text(1) == '1.42'
    assert tree.item_at('velocity', 'j1').text(1) == '-42'
    assert tree.item_at('name', '[2]').text(1) == "'j3'"
    assert tree.item_at('effort').text(1) == '[0]'
    # The next message has the same shape: values change on the same items.
    rebuilds = tree.rebuilds
    item = tree.item_at('position', 'j2')
    view.show_at(t + STEP_NS)
    assert tree.rebuilds == rebuilds and tree.item_at('position', 'j2') is item
    assert item.text(1) == '1.43'
    view.show_at(t + STEP_NS + 3)  # the same message: nothing to do
    assert tree.updates == 1
    # Another topic: another shape, nested messages and a 36-element array (collapsed).
    view.combo.setCurrentIndex(list(bag.tracks).index(ODOM))
    assert tree.rebuilds == rebuilds + 1
    x = tree.item_at('pose', 'pose', 'position', 'x')
    assert float(x.text(1)) == pytest.approx(math.sin(4.3), rel=1e-5)
    covariance = tree.item_at('pose', 'covariance')
    assert covariance.childCount() == 36 and not covariance.isExpanded()
    assert tree.item_at('pose', 'pose').isExpanded()


def test_tree_rows_of_sequences_and_undecodable_messages(qtbot: Any) -> None:
    rows = message_rows(marker_array(0))
    names = [(rows[r.parent].name if r.parent >= 0 else '', r.name) for r in rows]
    assert ('', 'markers') in names and ('markers', '[1]') in names
    top = next(r for r in rows if r.name == 'markers')
    assert top.value == '[2]' and top.kind == 'Marker[2]'
    assert not any(r.name == 'SPHERE' for r in rows)  # constants are not data
    hexed = hex_rows(bytes(range(40)), "type 'acme/msg/W' is unknown")
    assert hexed[0].value == "type 'acme/msg/W' is unknown"
    assert hexed[1].value == '40 bytes' and hexed[3].value.startswith('10 11 12 13')
    tree = MessageTree()
    qtbot.addWidget(tree)
    assert tree.show_rows(hexed) and not tree.show_rows(hexed)
    assert tree.item_at('CDR bytes', '000010').text(1).startswith('10 11')


def test_the_window_replaces_and_closes_plots_mid_decode(qtbot: Any, open_window: Any,
                                                         wait_loaded: Any, run_dir: Path
                                                         ) -> None:
    """In the main window: the next episode replaces the views (and closes the bag) while
    the plot's worker decodes; closing the window stops it too."""
    window = open_window(run_dir)
    assert window.load_ok
    plots = next(v for v in window.views if isinstance(v, StatePlotView))
    window.view_tabs.setCurrentWidget(plots.widget())
    qtbot.waitUntil(lambda: plots.shown is not None, timeout=WAIT_MS)
    old = plots.worker
    window.playback.set_position(window.bag.start_ns + 10**9)  # a new window is on the way
    wait_loaded(window, lambda: window.step_episode(1))
    assert old.stopped and not old.alive and old.errors == []
    current = next(v for v in window.views if isinstance(v, StatePlotView))
    assert current is not plots and current.bag is window.bag
    window.view_tabs.setCurrentWidget(current.widget())
    qtbot.waitUntil(lambda: current.shown is not None, timeout=WAIT_MS)
    window.playback.set_position(window.bag.end_ns)
    window.close()
    assert current.worker.stopped and not current.worker.alive
