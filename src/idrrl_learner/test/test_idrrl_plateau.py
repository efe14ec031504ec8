"""The optional plateau switching rule of IDRRL (IDRRLConfig.plateau_window > 0).

The thesis's rule moves to d + 1 after any episode whose greedy actions were >= 90% unchanged;
on the ball-balancing arm that passes after every episode (docs/reproduction.md, "Ball
balancing"). The plateau rule additionally waits until the mean return over the last
``plateau_window`` episodes has not beaten its best by ``plateau_tolerance`` (a fraction of
|best|) for ``plateau_patience`` episodes. These tests drive the agent with chosen rewards.
"""

from __future__ import annotations

import numpy as np
import pytest

from idrrl_learner.agents import IDRRLAgent
from idrrl_learner.checkpoint import load_agent, save_agent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains import make_vector_env
from idrrl_learner.errors import ConfigError
from idrrl_learner.reducers import make_reducer

LEARNERS = 2


def make_agent(**kw: object) -> IDRRLAgent:
    spec = make_vector_env('mc3d', LEARNERS).spec
    rng = np.random.default_rng(0)
    states = rng.uniform(spec.state_low, spec.state_high, size=(200, spec.n_states))
    reducer = make_reducer('pca').fit(states)
    q = QLearningConfig(tiles=TileCodingConfig(n_tilings=2, intervals=4, memory_size=2**10))
    return IDRRLAgent(spec, IDRRLConfig(q=q, **kw), reducer, LEARNERS, seed=0)


def run_episode(agent: IDRRLAgent, returns: np.ndarray) -> np.ndarray:
    """One two-step episode per learner with the given returns; who moved up."""
    spec = agent.spec
    s = np.tile((spec.state_low + spec.state_high) / 2.0, (LEARNERS, 1))
    for _ in range(2):
        feats = agent.features(s)
        q = agent.q_values(feats)
        agent.update(feats, q, np.zeros(LEARNERS, dtype=np.int64), returns / 2.0, feats, q,
                     np.zeros(LEARNERS, dtype=bool))
    everyone = np.ones(LEARNERS, dtype=bool)
    return agent.end_episodes(everyone, np.ones(LEARNERS))  # the 90% test passes


def first_rise(agent: IDRRLAgent, returns_of_episode, n: int) -> list[int | None]:
    first: list[int | None] = [None] * LEARNERS
    for e in range(n):
        rose = run_episode(agent, returns_of_episode(e))
        for b in np.flatnonzero(rose):
            if first[b] is None:
                first[b] = e
    return first


def test_without_the_plateau_rule_the_passing_90_percent_test_moves_up_every_episode() -> None:
    agent = make_agent()
    for e in range(3):
        assert run_episode(agent, np.array([10.0 * e, 5.0])).all()
    assert agent.current_dim.tolist() == [4, 4]


def test_the_plateau_rule_waits_while_returns_improve_and_moves_once_they_level_off() -> None:
    window, patience = 5, 4
    agent = make_agent(plateau_window=window, plateau_patience=patience,
                       plateau_tolerance=0.05)
    # Learner 0 improves 20% per episode for 30 episodes, then stays flat; learner 1 is flat.
    first = first_rise(agent, lambda e: np.array([100.0 * 1.2 ** min(e, 30), 100.0]), 60)
    # Flat from the start: the first full window sets the best (episode window - 1), then
    # `patience` windows without improvement: the rise is at episode window - 1 + patience.
    assert first[1] == window - 1 + patience
    # Improving: nothing while the returns rise; once they are flat (episode 30) the windowed
    # mean still improves for part of a window, then `patience` episodes without improvement.
    assert first[0] is not None and 30 < first[0] <= 30 + window + patience


def test_the_plateau_bookkeeping_restarts_in_each_new_dimension() -> None:
    window, patience = 3, 2
    agent = make_agent(plateau_window=window, plateau_patience=patience)
    rises = [e for e in range(20) if run_episode(agent, np.array([50.0, 50.0]))[0]]
    # Flat returns: a rise every window + patience episodes, d = 1 -> 4 (mc3d has 4 states).
    assert rises == [4, 9, 14]
    assert agent.current_dim.tolist() == [4, 4]


def test_negative_returns_use_the_tolerance_of_their_magnitude() -> None:
    agent = make_agent(plateau_window=2, plateau_patience=3, plateau_tolerance=0.1)
    # -1000, -980, -960, ...: the windowed mean gains 2% of |best| per episode, which stays
    # below the 10% tolerance for `patience` episodes after the first full window (episode 1).
    first = first_rise(agent, lambda e: np.full(LEARNERS, -1000.0 + 20.0 * e), 10)
    assert first == [4, 4]


def test_a_resumed_checkpoint_keeps_the_plateau_bookkeeping(tmp_path) -> None:
    """A run stopped mid-level and resumed from its checkpoint rises when the whole run does."""
    def returns(e: int) -> np.ndarray:
        return np.array([100.0 * 1.2 ** min(e, 12), 100.0 + e % 3])

    kw = {'plateau_window': 4, 'plateau_patience': 3, 'plateau_tolerance': 0.05}
    whole = make_agent(**kw)
    rises_whole = [run_episode(whole, returns(e)).tolist() for e in range(30)]
    first = make_agent(**kw)
    rises = [run_episode(first, returns(e)).tolist() for e in range(6)]
    path = save_agent(first, tmp_path / 'ck.npz')
    resumed = load_agent(path)
    assert resumed._since_best.tolist() == first._since_best.tolist()
    rises += [run_episode(resumed, returns(e)).tolist() for e in range(6, 30)]
    assert rises == rises_whole
    assert any(any(r) for r in rises_whole[6:])  # the test covers a rise after the resume
    # A fresh agent resumed at episode 6 would restart the windows and rise later.
    fresh = make_agent(**kw)
    fresh.level_of[...] = first.level_of
    fresh.episodes_in_level[...] = first.episodes_in_level
    late = [run_episode(fresh, returns(e)).tolist() for e in range(6, 30)]
    assert late != rises_whole[6:]


@pytest.mark.parametrize(('field', 'value'), [
    ('plateau_window', -1), ('plateau_window', 2.0), ('plateau_patience', 0),
    ('plateau_tolerance', -0.1), ('plateau_tolerance', float('nan')),
])
def test_bad_plateau_settings_are_refused_by_name(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        IDRRLConfig(**{field: value})
