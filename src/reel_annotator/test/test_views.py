"""State views: the registry, the arm view on a recorded episode, plots and the raw view."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from PySide6.QtWidgets import QLabel, QWidget

from arm_sim.physics import JOINT_NAMES, plate_angles
from idrrl_common.errors import ConfigError
from idrrl_interfaces import arm as ifc
from reel_annotator import views
from reel_annotator.arm_view import ArmState, ArmView
from reel_annotator.bagmodel import DecodedMessage, EpisodeBag, RunSource, open_path
from reel_annotator.raw_view import RawView, describe_message
from reel_annotator.state_plot import StatePlotView
from reel_annotator.views import StateView, register_view, views_for


@pytest.fixture
def bag(recorded_runs: dict[str, Path]) -> Any:
    source = open_path(recorded_runs['run'])
    assert isinstance(source, RunSource)
    episode = source.open_episode(source.episodes[0].number)
    yield episode
    episode.close()


def test_builtin_views_accept_an_arm_bag_in_order(qtbot: Any, bag: EpisodeBag) -> None:
    names = [type(v).__name__ for v in views_for(bag)]
    assert names == ['ArmView', 'StatePlotView', 'RawView']


def test_the_arm_view_needs_joint_states_and_ball_odometry() -> None:
    tracks = {ifc.JOINT_STATES: SimpleNamespace(type_name='sensor_msgs/msg/JointState')}
    assert not ArmView.accepts(SimpleNamespace(tracks=tracks))
    tracks[ifc.BALL_ODOM] = SimpleNamespace(type_name='nav_msgs/msg/Odometry')
    assert ArmView.accepts(SimpleNamespace(tracks=tracks))
    tracks[ifc.BALL_ODOM] = SimpleNamespace(type_name='std_msgs/msg/String')
    assert not ArmView.accepts(SimpleNamespace(tracks=tracks))


def test_a_later_domain_registers_its_own_view(qtbot: Any,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(views, '_REGISTRY', list(views.registered_views()))

    class SwimmerView(StateView):
        title = 'Swimmer'
        shown: list[int] = []

        @classmethod
        def accepts(cls, bag: Any) -> bool:
            return '/swimmer/joints' in bag.tracks

        def __init__(self, bag: Any) -> None:
            super().__init__(bag)
            self._w = QLabel('swimmer')

        def widget(self) -> QWidget:
            return self._w

        def show_at(self, t_ns: int) -> None:
            self.shown.append(t_ns)

    assert register_view(SwimmerView) is SwimmerView
    register_view(SwimmerView)  # twice: still once
    assert views.registered_views().count(SwimmerView) == 1
    swimmer_bag = SimpleNamespace(tracks={'/swimmer/joints': SimpleNamespace(
        type_name='sensor_msgs/msg/JointState', count=0)})
    assert [type(v) for v in views_for(swimmer_bag)] == [StatePlotView, RawView, SwimmerView]
    with pytest.raises(TypeError, match='StateView subclass'):
        register_view(int)  # type: ignore[arg-type]


def test_arm_view_shows_the_recorded_state_at_the_playhead(qtbot: Any, bag: EpisodeBag) -> None:
    view = ArmView(bag)
    qtbot.addWidget(view.widget())
    js = bag.tracks[ifc.JOINT_STATES]
    t = int(js.stamps_ns[js.count // 2]) + 3  # between two messages: the earlier one
    view.show_at(t)
    expected = bag.latest_at(ifc.JOINT_STATES, t)
    assert expected is not None
    q = np.asarray(expected.msg.position)
    assert list(expected.msg.name) == list(JOINT_NAMES)
    np.testing.assert_allclose(view.state.q, q)
    pitch, roll = plate_angles(q[1:5])
    assert view.state.pitch_rad == pytest.approx(float(pitch))
    assert view.state.roll_rad == pytest.approx(float(roll))
    odom = bag.latest_at(ifc.BALL_ODOM, t)
    assert view.state.ball_xy == (odom.msg.pose.pose.position.x, odom.msg.pose.pose.position.y)
    assert view.state.on_plate
    image = view.widget().grab().toImage()  # it paints without error
    assert image.width() > 0
    view.show_at(int(js.stamps_ns[0]) - 1)  # before the first message
    assert view.state is None


def test_the_last_state_of_a_fallen_episode_is_off_the_plate(qtbot: Any,
                                                             bag: EpisodeBag) -> None:
    view = ArmView(bag)
    qtbot.addWidget(view.widget())
    view.show_at(bag.end_ns)
    assert not view.state.on_plate  # the recorded episode ended with a fall
    assert 'off the plate' in view.widget().caption


def test_arm_view_draws_the_code_tasks_square_plate(qtbot: Any, tmp_path: Path,
                                                    bag: EpisodeBag) -> None:
    """A bag of the code task (recorded with domain 'arm-code') is drawn with the code's
    0.25 m square plate and tilt; a bag without a domain stays the text's."""
    from arm_sim import task_code
    from arm_sim.sample_run import record_arm_run

    text_view = ArmView(bag)
    assert bag.custom_data['run_id'] == 'run' and 'domain' not in bag.custom_data
    assert text_view.task == 'text'
    run = record_arm_run(tmp_path, 'code', episodes=1, max_episode_steps=400, seed=2,
                         task='code')
    source = open_path(run)
    assert isinstance(source, RunSource)
    episode = source.open_episode(source.episodes[0].number)
    try:
        assert episode.custom_data['domain'] == 'arm-code'
        view = ArmView(episode)
        qtbot.addWidget(view.widget())
        assert view.task == 'code'
        view.show_at(episode.start_ns)  # the arm at rest, the plate level
        assert view.state.plate_half == (0.125, 0.125)
        width = np.ptp(view.state.plate_side[:, 0])
        assert width == pytest.approx(0.25)  # the text's plate would be 0.5 m along x
        js = episode.tracks[ifc.JOINT_STATES]
        t = int(js.stamps_ns[js.count // 2])
        view.show_at(t)
        q = np.asarray(episode.latest_at(ifc.JOINT_STATES, t).msg.position)
        pitch, roll = task_code.plate_angles(q[1:6])
        assert (view.state.pitch_rad, view.state.roll_rad) == (float(pitch), float(roll))
        assert (view.state.x_tilt_rad, view.state.y_tilt_rad) == (float(pitch), float(roll))
        assert view.widget().grab().toImage().width() > 0
        # The episode ended with a fall off the code's plate: beyond 0.125 m, within 0.25 m.
        view.show_at(episode.end_ns)
        x, y = view.state.ball_xy
        assert max(abs(x), abs(y)) > 0.125 and abs(x) < 0.25
        assert not view.state.on_plate and 'off the plate' in view.widget().caption
    finally:
        episode.close()


def test_arm_state_tilts_the_plate_as_each_task_does() -> None:
    # joint_2_l: the text's pitch (y), minus the code's pitch (x); joint_6_t: the code's roll.
    text = ArmState({'joint_2_l': 0.1, 'joint_6_t': 0.2}, (0.0, 0.0), None)
    assert (text.x_tilt_rad, text.y_tilt_rad) == (0.0, pytest.approx(0.1))
    code = ArmState({'joint_2_l': 0.1, 'joint_6_t': 0.2}, (0.0, 0.0), None, task='code')
    assert (code.x_tilt_rad, code.y_tilt_rad) == (pytest.approx(-0.1), pytest.approx(0.2))
    level = ArmState({}, (0.0, 0.0), None, task='code')
    tilted = ArmState({'joint_3_u': 0.2}, (0.0, 0.0), None, task='code')
    # +x tilt lowers the +x edge: corner (+x, +y) first, (-x, +y) second (plate_pose order).
    assert tilted.plate_side[0, 1] - tilted.plate_side[1, 1] < 0.0
    assert level.plate_side[0, 1] == pytest.approx(level.plate_side[1, 1])
    with pytest.raises(ConfigError, match="task = 'maze' is invalid"):
        ArmState({}, None, None, task='maze')


def test_state_plot_view_plots_the_ball_and_the_joints_when_shown(
        qtbot: Any, bag: EpisodeBag, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(StatePlotView, 'remembered', {})
    view = StatePlotView(bag)
    widget = view.widget()
    qtbot.addWidget(widget)
    view.show_at(bag.start_ns)  # hidden: no work yet, not even a thread
    assert view.worker is None and view.catalog is None
    widget.show()
    qtbot.waitExposed(widget)
    qtbot.waitUntil(lambda: view.shown is not None, timeout=20_000)
    try:
        labels = [view.curves[(s.topic, s.key)].toolTip() for s in view.drawn()]
        assert labels == [f'{ifc.JOINT_STATES} {n} position' for n in JOINT_NAMES] + [
            f'{ifc.BALL_ODOM} pose.pose.position.x', f'{ifc.BALL_ODOM} pose.pose.position.y']
        x, y = view.curve_data(ifc.BALL_ODOM, 'pose.pose.position.x')
        odom = bag.tracks[ifc.BALL_ODOM]
        assert len(x) == odom.count  # a short episode: the whole of it
        last = bag.message(ifc.BALL_ODOM, odom.count - 1).msg.pose.pose.position.x
        assert y[-1] == pytest.approx(last)
        view.show_at(bag.start_ns + 10**9)
        assert view.cursor.value() == pytest.approx(1.0)
    finally:
        view.close()
    assert not view.worker.alive


def test_raw_view_shows_the_message_as_a_tree(qtbot: Any, bag: EpisodeBag) -> None:
    view = RawView(bag)
    widget = view.widget()
    qtbot.addWidget(widget)
    widget.show()
    view.combo.setCurrentIndex(list(bag.tracks).index(ifc.REWARD))
    view.show_at(bag.start_ns)
    assert view.header.text().startswith(f'{ifc.REWARD} [1/')
    assert view.tree.item_at('vector', 'y').text(1) == '3'  # START status
    view.combo.setCurrentIndex(list(bag.tracks).index(ifc.JOINT_STATES))
    position = view.tree.item_at('position')
    assert [position.child(i).text(0) for i in range(position.childCount())] == list(
        JOINT_NAMES)


def test_raw_view_of_an_unknown_type_shows_hex() -> None:
    raw = bytes(range(40))
    decoded = DecodedMessage('/mystery', 'acme_msgs/msg/Widget', 5_000_000_000, 0, None, raw,
                             {}, "type 'acme_msgs/msg/Widget' is unknown")
    track = SimpleNamespace(count=1, type_name='acme_msgs/msg/Widget')
    fake = SimpleNamespace(tracks={'/mystery': track}, start_ns=4_000_000_000,
                           message=lambda topic, i: decoded)
    text = describe_message(fake, '/mystery', 0)
    assert 'not decoded: type' in text and '40 bytes of CDR' in text
    assert '000010  10 11 12 13' in text
    assert 'no message at or before' in describe_message(fake, '/mystery', -1)
