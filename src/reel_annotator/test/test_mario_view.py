"""The Mario view: accepts Mario bags only, shows the frame nearest the playhead and the state at
it; a Mario run opens in the reel with the view as its first tab, and a span annotated there is
saved and read back by the 'mario' bag decoder as per-step feedback."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from idrrl_bags.run_index import open_run
from idrrl_interfaces import mario as mi
from idrrl_interfaces.annotations import ANNOTATIONS_FILE, load_annotations
from idrrl_learner.domains.mario import ram
from idrrl_learner.domains.mario.bags import mario_stamps, write_mario_episode
from idrrl_learner.domains.mario.env import mario_spec
from idrrl_learner.feedback import FeedbackConfig, HumanFeedback
from idrrl_learner.feedback_bags import BagEpisodeSource, bag_decoder
from reel_annotator.bagmodel import open_path
from reel_annotator.mario_view import MarioView, nearest_index
from reel_annotator.views import views_for

T0_NS = 2 * 10**9
STEPS = 40
H, W = 60, 64


def colour(k: int) -> tuple[int, int, int]:
    return (5 * k) % 256, (255 - 3 * k) % 256, 90


def frame(k: int) -> np.ndarray:
    out = np.empty((H, W, 3), dtype=np.uint8)
    out[...] = colour(k)
    return out


def write_run(root: Path, run_id: str = 'mario-run', image: str = 'png'
              ) -> tuple[Path, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(11)
    low, high = ram.FEATURE_LOW.astype(np.int64), ram.FEATURE_HIGH.astype(np.int64)
    states = rng.integers(low, high + 1, size=(STEPS + 1, 10)).astype(np.float64)
    actions = rng.integers(ram.N_ACTIONS, size=STEPS)
    rewards = np.zeros(STEPS)
    rewards[[4, 17]] = (16.0, 10.0)  # a coin on the step into state 5, a kill into 18
    rewards[-1] = -512.0
    run = open_run(root, run_id)
    write_mario_episode(run, 0, states=states, actions=actions, rewards=rewards,
                        frames={k: frame(k) for k in range(0, STEPS + 1, 4)},
                        x_pos=40.0 + 3.0 * np.arange(STEPS + 1), terminated=True,
                        sim_episode=1, t0_ns=T0_NS, stage=(1, 1), start_mode=0, image=image,
                        frame_every=4)
    return run.run_dir, states, actions


@pytest.fixture
def mario_bag(tmp_path: Path) -> Any:
    run_dir, states, actions = write_run(tmp_path)
    bag = open_path(run_dir / '00000')
    yield bag, states, actions
    bag.close()


STAMPS = mario_stamps(STEPS + 1, t0_ns=T0_NS)


def pixel(view: MarioView) -> tuple[int, int, int]:
    image = view.canvas.image
    assert image is not None and (image.width(), image.height()) == (W, H)
    c = image.pixelColor(W // 2, H // 2)
    return c.red(), c.green(), c.blue()


@pytest.mark.parametrize(('t', 'expected'), [
    (-5, 0), (0, 0), (4, 0), (5, 0), (6, 1), (10, 1), (99, 1)])
def test_nearest_index(t: int, expected: int) -> None:
    assert nearest_index(np.array([0, 10]), t) == expected  # a tie (5) takes the earlier
    assert nearest_index(np.array([], dtype=np.int64), t) == -1


def test_only_mario_bags_get_the_mario_view(qtbot: Any, mario_bag: Any) -> None:
    bag, _, _ = mario_bag
    assert MarioView.accepts(bag)
    assert [type(v).__name__ for v in views_for(bag)] == ['MarioView', 'StatePlotView',
                                                          'RawView']
    assert not MarioView.accepts(object())
    wrong = SimpleNamespace(tracks={mi.FRAME_TOPIC: SimpleNamespace(
        type_name='std_msgs/msg/String')})
    assert not MarioView.accepts(wrong)


@pytest.mark.parametrize('image', ['png', 'rgb8'])
def test_the_frame_nearest_the_playhead_and_the_state_at_it(qtbot: Any, tmp_path: Path,
                                                            image: str) -> None:
    run_dir, states, actions = write_run(tmp_path, image=image)
    bag = open_path(run_dir / '00000')
    try:
        view = MarioView(bag)
        qtbot.addWidget(view.widget())
        view.show_at(T0_NS - 1)  # before the bag
        assert view.frame_index == -1 and view.state is None
        assert 'before the first /mario/state' in view.caption
        # Frames at steps 0, 4, 8, ...: step 5 shows the frame of step 4, step 7 that of 8,
        # step 6 (halfway) the earlier one.
        for step, frame_step in [(0, 0), (5, 4), (6, 4), (7, 8), (STEPS, STEPS)]:
            view.show_at(int(STAMPS[step]))
            assert view.frame_index == frame_step // 4, step
            assert pixel(view) == colour(frame_step), step
            np.testing.assert_array_equal(view.state, states[step])
            assert f'step {step} of {STEPS}' in view.caption
            assert f'frame of step {frame_step}' in view.caption
        view.show_at(int(STAMPS[5]) + 1)  # between steps: the state of step 5
        np.testing.assert_array_equal(view.state, states[5])
        assert 'reward +16' in view.caption and 'x 55 px' in view.caption
        held = mi.pressed(mi.buttons_of_byte(ram.ACTION_BUTTONS[int(actions[5])]))
        assert f'buttons {held}' in view.caption
        assert 'stage 1-1' in view.caption and 'small start' in view.caption
        assert [name for name, _ in view.features][:3] == ['can_jump', 'on_ground',
                                                          'can_shoot']
        assert dict(view.features) == dict(mi.describe_features(states[5]))
        view.show_at(bag.end_ns)
        assert 'no action (last state)' in view.caption and 'reward -512' in view.caption
        view.widget().resize(500, 300)
        grabbed = view.widget().grab().toImage()
        assert grabbed.width() >= 500 and grabbed.height() >= 300
    finally:
        bag.close()


def test_a_mario_run_is_annotated_in_the_reel_and_read_back_as_feedback(
        qtbot: Any, tmp_path: Path, open_window: Callable[..., Any]) -> None:
    run_dir, states, _ = write_run(tmp_path)
    window = open_window(None)
    with qtbot.waitSignal(window.loadFinished, timeout=20_000) as blocker:
        window.open_path(run_dir)
    assert blocker.args[0], blocker.args  # (ok, the message saying why not)
    tabs = [window.view_tabs.tabText(i) for i in range(window.view_tabs.count())]
    assert tabs == ['Mario', 'State plots', 'Raw message']
    assert mi.FRAME_TOPIC in window.timeline.topics
    # A span over steps 10-19 in the reel's store: autosaved beside the run's bags.
    ann = window.store.add(0, int(STAMPS[10]), int(STAMPS[19]), -1.0)
    window.playback.set_position(int(STAMPS[15]))
    qtbot.waitUntil(lambda: window.views[0].frame_index == 4)  # step 15: the frame of 16
    saved = load_annotations(run_dir / ANNOTATIONS_FILE)
    assert [a.id for a in saved.annotations] == [ann.id] and saved.run_id == 'mario-run'
    shot = tmp_path / 'reel-mario.png'
    assert window.grab().save(str(shot)) and shot.stat().st_size > 0
    # The learner's side: the saved set, the bags, the 'mario' decoder.
    fb = HumanFeedback(mario_spec(), FeedbackConfig(),
                       BagEpisodeSource(tmp_path, bag_decoder('mario')))
    report = fb.apply(saved)
    assert report.accepted == 1 and report.samples == 10
    np.testing.assert_array_equal(fb.samples().states, states[10:20])
    assert (fb.samples().rewards == -1.0).all()
