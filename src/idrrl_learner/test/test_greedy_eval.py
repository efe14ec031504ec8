"""Greedy evaluations of the arm's learners from a fixed start set (runner.greedy_lengths)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from idrrl_learner.agents import QLearningAgent
from idrrl_learner.config import QLearningConfig, TileCodingConfig, for_reading
from idrrl_learner.domains import make_vector_env
from idrrl_learner.errors import ConfigError
from idrrl_learner.experiments.cli import main
from idrrl_learner.experiments.registry import ARM_CODE_WIDTHS
from idrrl_learner.runner import greedy_lengths, train

pytest.importorskip('arm_sim')
from arm_sim import task_code
from arm_sim.env import eval_starts


def _code_agent(runs: int, steps: int) -> tuple[QLearningAgent, object]:
    q = for_reading(QLearningConfig, 'code', alpha=0.1, gamma=0.99, epsilon=0.1,
                    tiles=TileCodingConfig(n_tilings=4, widths=ARM_CODE_WIDTHS,
                                           memory_size=2**14, weight_dtype='float32'))
    env = make_vector_env('arm-code', runs, max_episode_steps=steps)
    return QLearningAgent(env.spec, q, num_learners=runs, seed=0), env


def test_the_no_op_balances_for_ever_from_every_start_of_the_code_task() -> None:
    """Every start of the code's task is an equilibrium: a policy preferring the no-op
    everywhere balances the whole episode; one always accelerating a joint drops the ball."""
    agent, env = _code_agent(2, 700)
    starts = task_code.eval_starts()
    agent.levels[0].weights[0, :, 10] += 1.0    # learner 0: the no-op wins in every tile
    agent.levels[0].weights[1, :, 0] += 1.0     # learner 1: always +joint_2_l
    lengths = greedy_lengths(agent, env, starts, seed=0)
    assert lengths.shape == (2, len(starts))
    np.testing.assert_array_equal(lengths[0], 700)
    # +joint_2_l tilts the plate to pitch = -0.25 t^2 rad, so x'' ~ -9.8 * 0.25 t^2 and the
    # ball at rest at x0 has moved 0.204 t^4 m towards -x: it leaves the 0.125 m half plate at
    # t = ((0.125 + x0) / 0.204)^(1/4), i.e. 0.88 s from the centre, 0.80 s from x0 = -0.04
    # and 0.95 s from x0 = +0.04 (whatever y0).
    x0 = starts[:, task_code.BALL_P][:, 0]
    expect = np.round(((0.125 + x0) / (9.8 * 0.25 / 12)) ** 0.25 / 0.01)
    np.testing.assert_allclose(lengths[1], expect, atol=1)


def test_greedy_evaluation_leaves_the_learner_as_it_was() -> None:
    agent, env = _code_agent(3, 300)
    train(agent, env, 4, seed=1)
    level = agent.levels[0]
    weights = level.weights.copy()
    touched = level.touched.copy()
    rng_state = agent.rng.bit_generator.state
    eval_env = make_vector_env('arm-code', 3, max_episode_steps=300)
    first = greedy_lengths(agent, eval_env, task_code.eval_starts(), seed=5)
    again = greedy_lengths(agent, eval_env, task_code.eval_starts(), seed=5)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(level.weights, weights)
    np.testing.assert_array_equal(level.touched, touched)
    assert agent.rng.bit_generator.state == rng_state
    assert np.all((first >= 1) & (first <= 300))


def test_text_arm_eval_starts_are_the_theses_three() -> None:
    starts = eval_starts()
    np.testing.assert_array_equal(starts[:, 8], [-0.125, 0.0, 0.125])
    np.testing.assert_array_equal(np.delete(starts, 8, axis=1), 0.0)
    env = make_vector_env('arm', 2)
    obs = env.reset_to(np.repeat(starts[:1], 2, axis=0))
    np.testing.assert_array_equal(obs, np.repeat(starts[:1], 2, axis=0))
    with pytest.raises(ConfigError, match=r'shape \(2, 12\), got shape \(3, 12\)'):
        env.reset_to(starts)


def test_an_evaluated_quick_run_reports_greedy_balance(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'codetask'
    code = main(['fig4.11-codetask', '--quick', '--jobs', '1', '--eval-every', '2',
                 '--out', str(out)])
    assert code == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['episodes'] == 3
    for c in summary['conditions'].values():
        assert c['greedy_after_episodes'] == [0, 2, 3]
        assert len(c['greedy_balance_s_mean']) == 3
        assert all(0.0 < v <= 100.0 for v in c['greedy_balance_s_mean'])
        assert len(c['greedy_first_all_starts_60s_per_run']) == summary['runs']
    assert (out / 'greedy.png').stat().st_size > 0
    assert 'Greedy policy' in (out / 'table.md').read_text()
    from idrrl_learner.experiments.execute import load_logs
    logs = load_logs(out / 'runs.npz')
    for log in logs.values():
        assert log.greedy is not None and log.greedy.shape == (summary['runs'], 3, 5)
        assert log.lengths.shape == (summary['runs'], 3)
