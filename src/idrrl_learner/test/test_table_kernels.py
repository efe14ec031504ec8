"""The compiled table loops (table_kernels) learn exactly what the numpy expressions learn."""

from __future__ import annotations

import numpy as np
import pytest

from idrrl_learner import table_kernels
from idrrl_learner.agents import IDRRLAgent, QLearningAgent, ReuseAgent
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


def _every_kernel_off(monkeypatch: pytest.MonkeyPatch) -> None:
    """The numpy path everywhere: the table loops (with the agent's stacked tile rows and
    the fused observe), the single learner's selection, each tile coder's rows and Mountain
    Car's compiled step."""
    from idrrl_learner.domains import mountain_car

    _numpy_only(monkeypatch)
    monkeypatch.setattr(ReuseAgent, '_select_one',
                        lambda self, q, ties, eps: self._select_rows(q, ties, eps))
    monkeypatch.setattr(mountain_car, '_vector_step_kernel', lambda: None)


class _Recorder:
    """Every step's actions, values and TD errors, to compare two runs step by step."""

    def __init__(self, agent) -> None:
        self.agent = agent
        self.steps: list[tuple] = []
        observe, select = agent.observe, agent.select

        def rec_select(q, epsilon=None):
            a = select(q, epsilon)
            self.steps.append(('select', q.copy(), a.copy()))
            return a

        def rec_observe(*args, **kw):
            feats, q_next, res = observe(*args, **kw)
            self.steps.append(('observe', *(t.copy() for t in feats.tiles), q_next.copy(),
                               res.td_error.copy(), res.q_next.copy(),
                               res.greedy_unchanged.copy()))
            return feats, q_next, res
        agent.select, agent.observe = rec_select, rec_observe


def _single_run(kind: str, b: int, hashed: bool) -> tuple:
    env = make_vector_env('mc3d', b, max_episode_steps=120)
    tiles = TileCodingConfig(n_tilings=8, intervals=5, memory_size=97 if hashed else 2**22)
    q = QLearningConfig(tiles=tiles, epsilon=0.2)
    if kind == 'q':
        agent = QLearningAgent(env.spec, q, num_learners=b, seed=3)
    else:
        rng = np.random.default_rng(0)
        states = rng.uniform(env.spec.state_low, env.spec.state_high,
                             size=(400, env.spec.n_states))
        cfg = IDRRLConfig(q=q, min_episodes_factor=1, count_cap=1, streak=1)
        agent = IDRRLAgent(env.spec, cfg, make_reducer('pca').fit(states), num_learners=b,
                           seed=3)
    rec = _Recorder(agent)
    log = train(agent, env, 9, seed=4)
    return log, rec.steps, [lv.weights.copy() for lv in agent.levels]


@pytest.mark.parametrize('kind', ['q', 'idrrl'])
@pytest.mark.parametrize('b', [1, 2])
@pytest.mark.parametrize('hashed', [False, True])
def test_the_single_learner_fast_path_is_the_numpy_path_step_by_step(
        kind: str, b: int, hashed: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """One learner (the ROS node's B = 1) takes the scalar selection, the stacked tile rows,
    the fused Q-Value Reuse and update and the compiled Mountain Car step: every action, value
    and TD error of every step must be those of the numpy path, and so the tables after."""
    log_fast, steps_fast, w_fast = _single_run(kind, b, hashed)
    if kind == 'idrrl':
        assert log_fast.dims.max() >= 3   # frozen sources were summed and skipped
    _every_kernel_off(monkeypatch)
    log_np, steps_np, w_np = _single_run(kind, b, hashed)
    assert len(steps_fast) == len(steps_np) > 900
    for i, (x, y) in enumerate(zip(steps_fast, steps_np, strict=True)):
        assert x[0] == y[0], i
        for u, v in zip(x[1:], y[1:], strict=True):
            np.testing.assert_array_equal(u, v, err_msg=f'step record {i} ({x[0]})')
    np.testing.assert_array_equal(log_fast.returns, log_np.returns)
    np.testing.assert_array_equal(log_fast.dims, log_np.dims)
    for u, v in zip(w_fast, w_np, strict=True):
        np.testing.assert_array_equal(u, v)


def test_scalar_draws_are_the_size_one_draws() -> None:
    """The single learner's selection draws scalars where the batch draws size-1 arrays: the
    same numbers, and the generator left in the same state (numpy's bounded integers and
    doubles), for the action counts of every domain."""
    for n_actions in (2, 3, 5, 7, 8, 11, 12, 27, 729):
        g1, g2 = np.random.default_rng(n_actions), np.random.default_rng(n_actions)
        for _ in range(2000):
            assert g1.random(1)[0] == g2.random()
            assert g1.integers(0, n_actions, size=1)[0] == g2.integers(0, n_actions)
        assert g1.random() == g2.random()
