"""The compiled table loops (table_kernels) learn exactly what the numpy expressions learn."""

from __future__ import annotations

import numpy as np
import pytest

from idrrl_learner import table_kernels
from idrrl_learner.agents import IDRRLAgent, QLearningAgent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig, for_reading
from idrrl_learner.domains import make_vector_env
from idrrl_learner.reducers import make_reducer
from idrrl_learner.runner import train

pytestmark = pytest.mark.skipif(not table_kernels.available(),
                                reason='numba is not installed: the numpy path is the only one')


def _numpy_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(table_kernels, '_compiled', lambda: None)


def _q_run(domain: str, q: QLearningConfig, episodes: int, steps: int) -> tuple:
    env = make_vector_env(domain, 3, max_episode_steps=steps)
    agent = QLearningAgent(env.spec, q, num_learners=3, seed=1)
    log = train(agent, env, episodes, seed=2)
    return log, [lv.weights.copy() for lv in agent.levels] + [
        lv.touched.copy() for lv in agent.levels if lv.touched is not None]


CASES = {
    # the code's arm: absolute widths, always hashed, float32 weights, random initial values
    'arm-code': ('arm-code', for_reading(QLearningConfig, 'code', tiles=TileCodingConfig(
        n_tilings=32, widths=','.join(['0.025'] * 5 + ['0.03125'] * 4), memory_size=2**16,
        weight_dtype='float32')), 6, 400),
    # the gap-increasing operators (beyond the thesis) on the same
    **{f'arm-code-{op}': ('arm-code', for_reading(QLearningConfig, 'code', operator=op,
                                                  tiles=TileCodingConfig(
        n_tilings=32, widths=','.join(['0.025'] * 5 + ['0.03125'] * 4), memory_size=2**16,
        weight_dtype='float32')), 4, 400) for op in ('consistent', 'al', 'pal')},
    'mc3d-pal': ('mc3d', QLearningConfig(operator='pal', tiles=TileCodingConfig(
        n_tilings=8, intervals=6)), 5, 300),
    # Mountain Car: a dense table of float64
    'mc3d': ('mc3d', QLearningConfig(tiles=TileCodingConfig(n_tilings=8, intervals=6)), 5, 300),
    # a small hashed float64 table: collisions within one state's tiles
    'mc3d-hashed': ('mc3d', QLearningConfig(tiles=TileCodingConfig(
        n_tilings=8, intervals=6, memory_size=64)), 5, 300),
}


@pytest.mark.parametrize('case', list(CASES))
def test_q_learning_is_bit_identical_with_and_without_the_kernels(
        case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    domain, q, episodes, steps = CASES[case]
    log_fast, w_fast = _q_run(domain, q, episodes, steps)
    # a table with random initial values also records the rows it looked up (touch)
    assert len(w_fast) == (2 if q.init_high > 0 else 1)
    _numpy_only(monkeypatch)
    log_np, w_np = _q_run(domain, q, episodes, steps)
    np.testing.assert_array_equal(log_fast.returns, log_np.returns)
    np.testing.assert_array_equal(log_fast.lengths, log_np.lengths)
    np.testing.assert_array_equal(log_fast.unchanged, log_np.unchanged)
    for a, b in zip(w_fast, w_np, strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def _idrrl_run() -> tuple:
    # 100-step episodes (all truncated, as 200-step ones are): the levels rise after episodes
    # 4 and 8 all the same, so the last 4 episodes look up two frozen sources.
    env = make_vector_env('mc3d-code', 3, max_episode_steps=100)
    rng = np.random.default_rng(0)
    states = rng.uniform(env.spec.state_low, env.spec.state_high, size=(500, env.spec.n_states))
    reducer = make_reducer('pca', standardize=False).fit(states)
    q = for_reading(QLearningConfig, 'code', tiles=TileCodingConfig(n_tilings=8, intervals=4))
    cfg = for_reading(IDRRLConfig, 'code', q=q, min_episodes_factor=1, count_cap=3, streak=1)
    agent = IDRRLAgent(env.spec, cfg, reducer, num_learners=3, seed=4)
    log = train(agent, env, 12, seed=5)
    return log, [lv.weights.copy() for lv in agent.levels] + [
        lv.touched.copy() for lv in agent.levels if lv.touched is not None]


def test_idrrl_with_frozen_levels_is_bit_identical(monkeypatch: pytest.MonkeyPatch) -> None:
    log_fast, w_fast = _idrrl_run()
    assert log_fast.dims.max() > 1   # levels changed: masked lookups and frozen sources ran
    np.testing.assert_array_equal(log_fast.dims[:, -1], 3)   # two frozen sources at the end
    _numpy_only(monkeypatch)
    log_np, w_np = _idrrl_run()
    np.testing.assert_array_equal(log_fast.returns, log_np.returns)
    np.testing.assert_array_equal(log_fast.dims, log_np.dims)
    for a, b in zip(w_fast, w_np, strict=True):
        np.testing.assert_array_equal(a, b)
