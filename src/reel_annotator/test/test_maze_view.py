"""The maze view: accepts maze bags only, draws the recorded path up to the playhead, and draws
the maze the bag's metadata names (the text's or the author's code's)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from idrrl_bags.run_index import open_run
from idrrl_learner.domains.maze import DEFAULT_LAYOUT, MazeEnv
from idrrl_learner.domains.maze_code import CODE_LAYOUT, MazeCodeEnv
from idrrl_learner.feedback_bags import write_maze_episode, write_pose_episode
from reel_annotator.bagmodel import open_path
from reel_annotator.maze_view import MazeView, maze_drawing, pose_xyt
from reel_annotator.views import views_for

DT_NS = 250_000_000
T0_NS = 5 * 10**9


@pytest.fixture
def maze_bag(tmp_path: Path) -> tuple[Any, np.ndarray]:
    env = MazeEnv(max_episode_steps=60)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(3)
    states, actions, rewards = [obs], [], []
    done = False
    while not done:
        a = int(rng.integers(9))
        obs, r, term, trunc, _ = env.step(a)
        states.append(obs)
        actions.append(a)
        rewards.append(r)
        done = term or trunc
    run = open_run(tmp_path, 'maze-run')
    stamps = T0_NS + DT_NS * np.arange(len(states))
    write_maze_episode(run, 0, stamps_ns=stamps, states=np.array(states),
                       actions=np.array(actions), rewards=np.array(rewards),
                       terminated=bool(term), sim_episode=1)
    bag = open_path(run.episode_path(0))
    yield bag, np.array(states)
    bag.close()


def test_only_maze_bags_get_the_maze_view(qtbot: Any, maze_bag: tuple[Any, np.ndarray]) -> None:
    bag, _ = maze_bag  # (views are widgets: qtbot provides the QApplication)
    assert MazeView.accepts(bag)
    assert any(isinstance(v, MazeView) for v in views_for(bag))
    assert not MazeView.accepts(object())


def test_the_path_grows_with_the_playhead(qtbot: Any, maze_bag: tuple[Any, np.ndarray]) -> None:
    bag, states = maze_bag
    view = MazeView(bag)
    qtbot.addWidget(view.widget())
    view.show_at(T0_NS - 1)
    assert len(view.path) == 0
    view.show_at(T0_NS)
    np.testing.assert_allclose(view.path, states[:1], atol=1e-9)
    view.show_at(T0_NS + 10 * DT_NS + DT_NS // 2)  # between poses 10 and 11: up to pose 10
    np.testing.assert_allclose(view.path, states[:11], atol=1e-9)
    view.show_at(bag.end_ns)
    np.testing.assert_allclose(view.path, states, atol=1e-9)
    view.widget().resize(300, 300)
    view.widget().grab()  # paints without error


def test_heading_comes_from_the_quaternion() -> None:
    class Q:
        x = y = 0.0
        z, w = np.sin(-2.0 / 2), np.cos(-2.0 / 2)

    class P:
        x, y, z = 1.5, 2.5, 0.0

    class Msg:
        class pose:
            position, orientation = P, Q

    x, y, th = pose_xyt(Msg)
    assert (x, y) == (1.5, 2.5) and th == pytest.approx(-2.0)


@pytest.fixture
def maze_code_bag(tmp_path: Path) -> tuple[Any, np.ndarray]:
    env = MazeCodeEnv(max_episode_steps=80)
    obs, _ = env.reset(seed=4)
    states, actions, rewards = [obs], [], []
    done = False
    while not done:
        a = len(actions) // 20 % 3
        obs, r, term, trunc, _ = env.step(a)
        states.append(obs)
        actions.append(a)
        rewards.append(r)
        done = term or trunc
    run = open_run(tmp_path, 'code-run')
    stamps = T0_NS + 100_000_000 * np.arange(len(states))
    write_maze_episode(run, 0, stamps_ns=stamps, states=np.array(states),
                       actions=np.array(actions), rewards=np.array(rewards),
                       terminated=bool(term), sim_episode=1, domain='maze-code')
    bag = open_path(run.episode_path(0))
    yield bag, np.array(states)
    bag.close()


def _pixel(canvas: Any, image: Any, x: float, y: float) -> tuple[int, int, int]:
    p = canvas.to_px(x, y)
    c = image.pixelColor(int(round(p.x())), int(round(p.y())))
    return c.red(), c.green(), c.blue()


def _dark(rgb: tuple[int, int, int]) -> bool:
    return max(rgb) < 0x60


def _green(rgb: tuple[int, int, int]) -> bool:
    r, g, b = rgb
    return g > r + 15 and g > b + 15


def test_a_maze_code_bag_shows_the_codes_maze(qtbot: Any,
                                               maze_code_bag: tuple[Any, np.ndarray]) -> None:
    bag, states = maze_code_bag
    assert bag.custom_data['domain'] == 'maze-code'
    view = MazeView(bag)
    canvas = view.widget()
    qtbot.addWidget(canvas)
    d = view.drawing
    assert d.domain == 'maze-code' and not d.border and not d.wall_lines
    assert len(d.wall_polygons) == 13 and d.goal_circle is None
    assert d.goal_box == (-6.5, -7.0, -2.5, -5.0) and d.bounds == (-7.0, -8.0, 8.2, 7.0)
    np.testing.assert_allclose(np.array(d.wall_polygons), CODE_LAYOUT.wall_polygons())
    view.show_at(bag.end_ns)
    np.testing.assert_allclose(view.path, states, atol=1e-9)
    canvas.resize(400, 400)
    image = canvas.grab().toImage()
    # The walls are painted where the code's layout has them, the goal box is green, the
    # corridors are floor.
    for wall_point in [(1.0, 4.0), (-2.65, -6.0), (4.67, 1.0), (-6.77, 0.0), (8.2, -4.0),
                       (1.0, -7.89), (2.0, 7.0)]:
        assert _dark(_pixel(canvas, image, *wall_point)), wall_point
    assert _green(_pixel(canvas, image, -4.5, -6.0))
    for floor in [(6.4, 0.0), (1.0, 5.5), (-4.7, 0.0), (2.0, -2.0)]:
        rgb = _pixel(canvas, image, *floor)
        assert not _dark(rgb) and not _green(rgb), floor
    # Nothing of the text's maze: no arena border at x = 0 or y = 0 (both open floor here).
    assert not _dark(_pixel(canvas, image, 0.0, 2.0))
    assert not _dark(_pixel(canvas, image, 2.0, 0.0))


def test_text_and_old_bags_keep_the_text_maze(qtbot: Any, maze_bag: tuple[Any, np.ndarray],
                                              tmp_path: Path) -> None:
    bag, _ = maze_bag
    view = MazeView(bag)
    qtbot.addWidget(view.widget())
    d = view.drawing
    assert d.domain == 'maze' and d.border and d.wall_lines == DEFAULT_LAYOUT.walls
    assert d.bounds == (0.0, 0.0, 10.0, 10.0) and d.goal_box is None
    assert d.goal_circle == (7.5, 2.0, 0.5)
    canvas = view.widget()
    canvas.resize(300, 300)
    image = canvas.grab().toImage()
    assert _dark(_pixel(canvas, image, 5.0, 4.0))      # the inner wall
    assert _green(_pixel(canvas, image, 7.5, 2.0))     # the goal circle
    assert not _dark(_pixel(canvas, image, 2.5, 8.0))
    # A bag without a domain in its metadata (a traversal; bags before 'maze-code').
    run = open_run(tmp_path, 'old')
    write_pose_episode(run, 0, stamps_ns=[T0_NS, T0_NS + DT_NS], states=np.zeros((2, 3)),
                       pose_topic='/maze/pose', frame_id='maze')
    old = open_path(run.episode_path(0))
    try:
        assert 'domain' not in old.custom_data and MazeView.accepts(old)
        assert MazeView(old).drawing == maze_drawing() == maze_drawing('maze')
    finally:
        old.close()
