"""The Mario learner of thesis Sec 4.1.1.1 on the project's agents.

"A Q(lambda)-learner with a tabular state representation and alpha = 0.01, lambda = 0.5,
gamma = 0.9 and epsilon = 0.05"; DRRL in a PCA projection of d = 1..n dimensions fitted on
demonstrations. The project's agents already have all of it:

* Q(lambda): :class:`~idrrl_learner.config.QLearningConfig` ``traces`` (Watkins's: traces cut
  after an exploratory action). The thesis does not say which traces; ``'replacing'`` is the
  usual tabular choice.
* Tabular: one tiling whose tiles are 1 wide on every feature (``widths``): every integer state
  of the 10 Mario features is a tile of its own, hashed into ``memory_size`` rows (exact up to
  hash collisions, which are rare while the states visited stay well below the 2^18 rows).
* DRRL: :class:`~idrrl_learner.agents.DRRLAgent` over a
  :class:`~idrrl_learner.reducers.PCAReducer` fitted on demonstration states; the projection is
  tiled by one tiling of ``level_intervals`` intervals per component over the demonstrations'
  code box (a grid: tabular in the projection).

:func:`scripted_policy` is a demonstrator on the features alone (run right, jump at obstacles
and enemies ahead, shoot when it can); :func:`demonstrations` runs it (or a random policy) in a
:class:`~idrrl_learner.domains.mario.env.MarioEnv`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from idrrl_learner.agents import DRRLAgent, QLearningAgent
from idrrl_learner.config import DRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.demonstrations import Demonstrations, collect, random_policy
from idrrl_learner.domains.base import DomainSpec, Env
from idrrl_learner.domains.mario import ram as mario_ram
from idrrl_learner.reducers import make_reducer

ALPHA, TRACE_LAMBDA, GAMMA, EPSILON = 0.01, 0.5, 0.9, 0.05
MEMORY_SIZE = 2**18


def thesis_q_config(**overrides: Any) -> QLearningConfig:
    """Q(lambda) of Sec 4.1.1.1, tabular over the 10 features; ``overrides`` replace fields."""
    cfg = QLearningConfig(
        alpha=ALPHA, gamma=GAMMA, epsilon=EPSILON, traces='replacing',
        trace_lambda=TRACE_LAMBDA,
        tiles=TileCodingConfig(n_tilings=1, memory_size=MEMORY_SIZE,
                               widths=','.join(['1'] * mario_ram.N_FEATURES)))
    return dataclasses.replace(cfg, **overrides)


def thesis_drrl_config(d: int, level_intervals: int = 10) -> DRRLConfig:
    """DRRL in a d-dimensional PCA projection with the same Q(lambda), one tiling of
    ``level_intervals`` intervals per component."""
    q = thesis_q_config(tiles=TileCodingConfig(n_tilings=1, intervals=level_intervals,
                                               memory_size=MEMORY_SIZE))
    return DRRLConfig(q=q, d=d, level_intervals=level_intervals)


def q_agent(spec: DomainSpec, num_learners: int, seed: int = 0) -> QLearningAgent:
    return QLearningAgent(spec, thesis_q_config(), num_learners, seed)


def drrl_agent(spec: DomainSpec, demos: Demonstrations, d: int, num_learners: int,
               seed: int = 0) -> DRRLAgent:
    """DRRL at dimension ``d`` on a PCA fitted on ``demos`` (standardised, as the project's
    PCA default: the features' ranges differ from 1 to 255)."""
    cfg = thesis_drrl_config(d)
    reducer = make_reducer('pca', standardize=cfg.standardize)
    reducer.fit(demos.states)
    return DRRLAgent(spec, cfg, reducer, num_learners, seed)


_NAMES = mario_ram.FEATURE_NAMES
_ACT = {name: i for i, name in enumerate(mario_ram.ACTION_NAMES)}


def scripted_action(obs: np.ndarray) -> int:
    """Run right; jump (holding it while airborne) at an obstacle or an enemy ahead; fire
    whenever fire Mario can."""
    f = dict(zip(_NAMES, (int(v) for v in obs), strict=True))
    ahead = f['obstacles'] & 0b0011 or f['enemies_close'] & 0b10000011 or (
        f['enemies_mid'] & 0b10000011)
    jump = (f['can_jump'] and ahead) or not f['on_ground']
    return _ACT['right+jump+run' if jump else 'right+run']


def scripted_policy(obs: np.ndarray, rng: np.random.Generator) -> int:
    """:func:`scripted_action`, with a random action 10% of the time (varied demonstrations)."""
    if rng.random() < 0.1:
        return int(rng.integers(mario_ram.N_ACTIONS))
    return scripted_action(obs)


def demonstrations(env: Env, n_states: int, *, seed: int, quality: str = 'good'
                   ) -> Demonstrations:
    """``n_states`` demonstration states: the scripted demonstrator ('good') or random."""
    policy: Callable[[np.ndarray, np.random.Generator], int] = (
        scripted_policy if quality == 'good' else random_policy(mario_ram.N_ACTIONS))
    return collect(env, policy, n_states, seed=seed, quality=quality)
