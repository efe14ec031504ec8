"""The Mario learner of Sec 4.1.1.1 on the project's agents, in miniature (the study lane).

The configuration and the scripted demonstrator are checked on recorded RAM without an
emulator; a short DRRL run on the real emulator (skipped without ``.venv-mario``) checks that
the pieces fit: demonstrations from the domain, a PCA fitted on them, Q(lambda) learning in
the projection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from idrrl_learner.domains.mario import MarioEnv, MarioSetupError, MarioVectorEnv
from idrrl_learner.domains.mario import learner as L
from idrrl_learner.domains.mario import ram as m
from idrrl_learner.domains.mario.env import find_worker_python, mario_spec
from idrrl_learner.runner import train

DATA = Path(__file__).resolve().parent / 'data'


def _has_emulator() -> bool:
    try:
        find_worker_python()
    except MarioSetupError:
        return False
    return True


needs_emulator = pytest.mark.skipif(not _has_emulator(),
                                    reason='Mario emulator: no .venv-mario (make mario-setup)')


@pytest.fixture(scope='module')
def states() -> dict[str, np.ndarray]:
    with np.load(DATA / 'mario_ram_states.npz') as f:
        return {k: m.features(f[k]) for k in f.files}


def test_the_thesis_parameters() -> None:
    q = L.thesis_q_config()
    assert (q.alpha, q.gamma, q.epsilon, q.trace_lambda) == (0.01, 0.9, 0.05, 0.5)
    assert q.traces != 'none'  # Q(lambda)
    assert q.tiles.n_tilings == 1 and q.tiles.width_values() == (1.0,) * 10
    d = L.thesis_drrl_config(3)
    assert d.d == 3 and d.q.alpha == 0.01 and d.q.tiles.n_tilings == 1


def test_tabular_q_gives_each_state_its_own_tile(states: dict[str, np.ndarray]) -> None:
    agent = L.q_agent(mario_spec(), 1)
    obs = list(states.values())
    distinct = len({row.tobytes() for row in obs})
    assert distinct >= 9  # the recorded situations differ in at least one feature
    tiles = {np.asarray(agent.features(row[None]).tiles[0]).tobytes() for row in obs}
    assert len(tiles) == distinct


@pytest.mark.parametrize(('situation', 'action'), [
    ('standing', 'right+run'),          # nothing ahead: run right
    ('pipe_ahead', 'right+jump+run'),   # the pipe: jump
    ('goomba_close', 'right+jump+run'), # an enemy ahead: jump
    ('jumping_right', 'right+jump+run'),  # airborne: keep A held for the full jump
])
def test_scripted_demonstrator(states: dict[str, np.ndarray], situation: str,
                               action: str) -> None:
    assert m.ACTION_NAMES[L.scripted_action(states[situation])] == action


@needs_emulator
def test_drrl_on_pca_of_demonstrations_learns_on_the_emulator() -> None:
    with MarioEnv(stages=[(1, 1)], max_episode_steps=120) as env:
        demos = L.demonstrations(env, 400, seed=0)
    assert demos.states.shape == (400, 10) and demos.domain == 'mario'
    # 1-2: goombas walk at Mario from the start, so events (and rewards) come within 200 steps
    with MarioVectorEnv(2, stages=[(1, 2)], modes=[m.SMALL], max_episode_steps=200) as venv:
        agent = L.drrl_agent(venv.spec, demos, 4, 2, seed=0)
        log = train(agent, venv, 2, seed=1)
    assert log.returns.shape == (2, 2) and np.all(log.lengths > 0)
    assert np.any(log.returns != 0)  # the run met rewarded events (seeded: deterministic)
    # Q(lambda) moved the values of the projected states it learned in off their zero start
    weights = np.concatenate([level.weights.ravel() for level in agent.levels])
    assert np.count_nonzero(weights) > 0
