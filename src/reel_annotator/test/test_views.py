"""State views: the registry, the arm view on a recorded episode, plots and the raw view."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from PySide6.QtWidgets import QLabel, QWidget

from arm_sim import interfaces as ifc
from arm_sim.physics import JOINT_NAMES, plate_angles
from reel_annotator import views
from reel_annotator.bagmodel import DecodedMessage, EpisodeBag, RunSource, open_path
from reel_annotator.views import (
    ArmView,
    RawView,
    StatePlotView,
    StateView,
    describe_message,
    register_view,
    views_for,
)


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


def test_state_plot_view_plots_numeric_fields_when_shown(qtbot: Any, bag: EpisodeBag) -> None:
    view = StatePlotView(bag)
    widget = view.widget()
    qtbot.addWidget(widget)
    view.show_at(bag.start_ns)  # hidden: no work yet
    assert view._plotted is None
    widget.show()
    qtbot.waitExposed(widget)
    assert view._plotted is not None and view._plotted[0] == ifc.JOINT_STATES
    names = [item.name() for item in view.plot.getPlotItem().listDataItems()]
    assert 'position[1]' in names and 'velocity[4]' in names
    view.show_at(bag.start_ns + 10**9)
    assert view.cursor.value() == pytest.approx(1.0)


def test_raw_view_lists_fields(qtbot: Any, bag: EpisodeBag) -> None:
    view = RawView(bag)
    widget = view.widget()
    qtbot.addWidget(widget)
    widget.show()
    view.combo.setCurrentIndex(list(bag.tracks).index(ifc.REWARD))
    view.show_at(bag.start_ns)
    text = view.text.toPlainText()
    assert text.startswith(f'{ifc.REWARD} [1/') and 'vector.y: 3.0' in text  # START status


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
