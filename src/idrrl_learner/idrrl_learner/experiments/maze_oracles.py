"""Fig 5.4's diagnostics: oracle feedback recorded by scripted drivers that follow the true path
(both mazes), and the runs of the other integrations (:func:`~idrrl_learner.experiments.
maze_feedback.run_variants`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_bags.run_index import open_run
from idrrl_interfaces.annotations import (
    Annotation,
    AnnotationSet,
    annotations_path,
    save_annotations,
)
from idrrl_learner.domains.maze import (
    DEFAULT_LAYOUT,
    MazeEnv,
    MazeLayout,
    wrap_angle,
)
from idrrl_learner.domains.maze_code import (
    CODE_LAYOUT,
    CodeMazeLayout,
    MazeCodeEnv,
)
from idrrl_learner.domains.maze_code import DOMAIN_NAME as CODE_DOMAIN
from idrrl_learner.experiments.maze_conditions import DIRECT, SHAPING
from idrrl_learner.feedback_bags import write_maze_episode

# --- diagnostics: other integrations and an oracle ----------------------------------------

def steer_to(obs: np.ndarray, target: tuple[float, float]) -> int:
    """A scripted driver: turn towards ``target``, drive forward when roughly facing it."""
    want = math.atan2(target[1] - obs[1], target[0] - obs[0])
    err = float(wrap_angle(want - obs[2]))
    turn = 0 if err < -0.3 else 2 if err > 0.3 else 1
    return 3 * turn + (0 if abs(err) < 1.2 else 1)


def scripted_episode(layout: MazeLayout, waypoints: list[tuple[float, float]], seed: int,
                     max_steps: int = 300) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """``(states, actions, rewards, reached)`` of the scripted driver along ``waypoints``."""
    k = 0

    def choose(obs: np.ndarray, _env: Any) -> int:
        nonlocal k
        while k < len(waypoints) - 1 and math.dist(obs[:2], waypoints[k]) < 0.5:
            k += 1
        return steer_to(obs, waypoints[k])

    return rollout(MazeEnv(layout, max_episode_steps=max_steps), choose, seed)


def rollout(env: Any, choose: Callable[[np.ndarray, Any], int], seed: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """``(states, actions, rewards, reached)`` of one episode of a single-copy maze env,
    acting ``choose(obs, env)`` in each state."""
    obs, _ = env.reset(seed=seed)
    states, actions, rewards = [obs], [], []
    while True:
        a = choose(obs, env)
        obs, r, term, trunc, _ = env.step(a)
        states.append(obs)
        actions.append(a)
        rewards.append(r)
        if term or trunc:
            return np.array(states), np.array(actions), np.array(rewards), term


def record_oracle(bags_root: Path, layout: MazeLayout = DEFAULT_LAYOUT, n: int = 6,
                  lure_steps: int = 40) -> AnnotationSet:
    """Bags and annotations a virtual user could never give: the whole true path, +1.

    ``n`` scripted traversals of the true path (start headings from seeds 0..n-1), each
    annotated +1 from start to goal, and ``n`` scripted lured runs (the first ``lure_steps``
    steps straight at the goal), each -1, in run ``oracle`` under ``bags_root``.
    """
    run = open_run(bags_root, 'oracle')
    top = (layout.walls[0][1][0], min(layout.height_m - 0.5, layout.walls[0][1][1] + 1.0))
    true_wp = [(layout.start[0], top[1]), top, layout.goal]
    anns = []
    for i in range(2 * n):
        lured = i >= n
        states, actions, rewards, reached = scripted_episode(
            layout, [layout.goal] if lured else true_wp, seed=i % n)
        if lured:
            states, actions, rewards = states[:lure_steps + 1], actions[:lure_steps], \
                rewards[:lure_steps]
            reached = False
        stamps = (i * 10**12) + 250_000_000 * np.arange(len(states), dtype=np.int64)
        write_maze_episode(run, i, stamps_ns=stamps, states=states, actions=actions,
                           rewards=rewards, terminated=reached, sim_episode=i + 1)
        anns.append(Annotation(f'oracle-{i}', 'oracle', i, int(stamps[1]), int(stamps[-1]),
                               -1.0 if lured else 1.0, 0, 0))
    aset = AnnotationSet('oracle', 1, tuple(anns))
    save_annotations(annotations_path(run.run_dir), aset)
    return aset


def pursue_true_path(obs: np.ndarray, layout: CodeMazeLayout = CODE_LAYOUT,
                     lookahead_m: float = 1.0, deadband_rad: float = 0.05) -> int:
    """A scripted driver of the code's maze: pure pursuit of the true path with its 3 actions.

    It aims at the path point ``lookahead_m`` ahead of the robot's projection on the path and
    turns (at 1 rad/s) while the heading is off by more than ``deadband_rad``; from the start
    it reaches the goal box in about 710-745 steps without meeting a wall (test_maze_code.py).
    """
    along, _ = layout.path_position(np.asarray(obs, dtype=np.float64)[None, :2])
    tx, ty = layout.path_point(along[0] + lookahead_m)[0]
    err = float(wrap_angle(math.atan2(ty - obs[1], tx - obs[0]) - obs[2]))
    return 1 if err > deadband_rad else 2 if err < -deadband_rad else 0


def code_scripted_episode(layout: CodeMazeLayout, seed: int, max_steps: int = 1000
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """``(states, actions, rewards, reached)`` of :func:`pursue_true_path` in the code's maze."""
    return rollout(MazeCodeEnv(max_steps, layout=layout),
                   lambda obs, _env: pursue_true_path(obs, layout), seed)


def record_code_oracle(bags_root: Path, layout: CodeMazeLayout = CODE_LAYOUT, n: int = 6
                       ) -> AnnotationSet:
    """The code maze's oracle: bags and annotations no virtual user would give.

    ``n`` traversals of the true path by :func:`pursue_true_path` (start headings from seeds
    0..n-1), recorded as episodes 0..n-1 of run ``oracle`` under ``bags_root`` (domain
    'maze-code'), each annotated +1 from its first step's state to the goal.
    """
    run = open_run(bags_root, 'oracle')
    dt_ns = int(round(MazeCodeEnv(layout=layout).dt_s * 1e9))
    anns = []
    for i in range(n):
        states, actions, rewards, reached = code_scripted_episode(layout, seed=i)
        stamps = (i * 10**12) + dt_ns * np.arange(len(states), dtype=np.int64)
        write_maze_episode(run, i, stamps_ns=stamps, states=states, actions=actions,
                           rewards=rewards, terminated=reached, sim_episode=i + 1,
                           domain=CODE_DOMAIN)
        anns.append(Annotation(f'oracle-{i}', 'oracle', i, int(stamps[1]), int(stamps[-1]),
                               1.0, 0, 0))
    aset = AnnotationSet('oracle', 1, tuple(anns))
    save_annotations(annotations_path(run.run_dir), aset)
    return aset


# (name, condition label, FeedbackConfig changes, oracle?)
VARIANTS: tuple[tuple[str, str, dict[str, Any], bool], ...] = (
    ('virtual user, state feedback (default)', SHAPING, {}, False),
    ('virtual user, state-action feedback', SHAPING, {'target': 'state_action'}, False),
    ('virtual user, direct Q updates', DIRECT, {}, False),
    ('oracle, state feedback', SHAPING, {}, True),
    ('oracle, state-action feedback', SHAPING, {'target': 'state_action'}, True),
)
