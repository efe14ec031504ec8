"""The maze view: accepts maze bags only and draws the recorded path up to the playhead."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from arm_sim.recording import open_run
from idrrl_learner.domains.maze import MazeEnv
from idrrl_learner.feedback_bags import write_maze_episode
from reel_annotator.bagmodel import open_path
from reel_annotator.maze_view import MazeView, pose_xyt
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
        class pose:  # noqa: N801 (message field)
            position, orientation = P, Q

    x, y, th = pose_xyt(Msg)
    assert (x, y) == (1.5, 2.5) and th == pytest.approx(-2.0)
