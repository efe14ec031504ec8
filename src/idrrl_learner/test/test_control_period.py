"""The learner's control period (control_period.py): k simulation steps per decision."""

from __future__ import annotations

import numpy as np
import pytest

from idrrl_learner.agents import QLearningAgent
from idrrl_learner.config import QLearningConfig, TileCodingConfig, for_reading
from idrrl_learner.control_period import ControlPeriodVectorEnv
from idrrl_learner.domains import make_vector_env
from idrrl_learner.errors import ConfigError
from idrrl_learner.runner import greedy_lengths, train

NOOP = 10


def _env(n: int = 3, steps: int = 95) -> ControlPeriodVectorEnv:
    return make_vector_env('arm-code', n, max_episode_steps=steps)


def _q() -> QLearningConfig:
    return for_reading(QLearningConfig, 'code', tiles=TileCodingConfig(
        n_tilings=8, widths=','.join(['0.025'] * 5 + ['0.03125'] * 4), memory_size=2**12))


def test_a_period_of_one_learns_exactly_what_the_plain_env_learns() -> None:
    logs = []
    for wrap in (False, True):
        env = _env()
        env = ControlPeriodVectorEnv(env, 1) if wrap else env
        agent = QLearningAgent(env.spec, _q(), num_learners=3, seed=0)
        logs.append(train(agent, env, 4, seed=1))
    for f in ('returns', 'lengths', 'unchanged'):
        np.testing.assert_array_equal(getattr(logs[0], f), getattr(logs[1], f))


def test_a_decision_holds_its_action_for_k_steps_and_sums_the_rewards() -> None:
    env = ControlPeriodVectorEnv(_env(2, steps=95), 10)
    assert env.spec.max_episode_steps == 10     # ceil(95 / 10) decisions
    env.reset(seed=0)
    for _ in range(9):
        _, r, term, trunc = env.step(np.array([NOOP, NOOP]))
        assert r.tolist() == [10.0, 10.0] and not term.any() and not trunc.any()
        assert env.last_step_counts.tolist() == [10, 10]
    # The 10th decision runs into the 95-step limit after 5 steps.
    _, r, term, trunc = env.step(np.array([NOOP, NOOP]))
    assert r.tolist() == [5.0, 5.0] and trunc.all() and not term.any()
    assert env.last_step_counts.tolist() == [5, 5]


def test_a_fall_ends_the_decision_of_that_copy_only_and_lengths_stay_in_sim_steps() -> None:
    env = ControlPeriodVectorEnv(_env(2, steps=5000), 25)
    env.reset(seed=0)
    falls = [0, 0]
    steps = np.zeros(2, dtype=int)
    obs = None
    while not all(falls):
        # copy 0 pushes joint 0 for ever (the ball falls), copy 1 holds still
        obs, r, term, _ = env.step(np.array([0, NOOP]))
        steps += np.where(np.array(falls) == 0, env.last_step_counts, 0)
        if term[0] and not falls[0]:
            falls[0] = int(steps[0])
            assert r[0] < 0 and env.last_step_counts[0] <= 25
            env.reset_where(np.array([True, False]))
        if steps[1] >= 2000:
            falls[1] = -1
    assert 0 < falls[0] < 1000      # a fall within 10 s, counted to the step
    assert falls[1] == -1 and obs is not None


def test_the_runner_and_greedy_lengths_count_simulation_steps() -> None:
    env = ControlPeriodVectorEnv(_env(2, steps=95), 10)
    agent = QLearningAgent(env.spec, _q(), num_learners=2, seed=0)
    agent.levels[0].weights[..., NOOP] = 1.0   # greedy: the no-op, which balances for ever
    log = train(agent, env, 2, seed=0)
    assert log.lengths.max() <= 95
    from arm_sim.task_code import eval_starts
    assert greedy_lengths(agent, env, eval_starts()).tolist() == [[95] * 5] * 2


def test_a_bad_period_is_refused() -> None:
    with pytest.raises(ConfigError, match='control_period = 0 is invalid'):
        ControlPeriodVectorEnv(_env(), 0)


def test_speed_estimates_are_the_joint_speeds_up_to_half_a_steps_acceleration() -> None:
    from arm_sim import task_code
    from idrrl_learner.speed_estimates import SpeedEstimateVectorEnv

    inner = _env(2, steps=500)
    env = SpeedEstimateVectorEnv(inner, tuple(range(5)), 0.01)
    assert env.spec.n_states == 14 and env.spec.state_names[9] == 'joint_2_l_rad_speed_estimate'
    obs = env.reset(seed=0)
    assert obs.shape == (2, 14) and (obs[:, 9:] == 0).all()   # at rest
    for _ in range(20):
        obs, *_ = env.step(np.array([0, NOOP]))               # push joint 0 / hold still
    w = inner._sim[:, task_code.W]
    # after k pushes of 0.5 rad/s^2: w = 0.5 * 0.01 k, the estimate w - a dt / 2
    np.testing.assert_allclose(obs[0, 9], w[0, 0] - 0.5 * 0.01 / 2, rtol=1e-9)
    assert (obs[1, 9:] == 0).all() and (obs[0, 10:] == 0).all()
    obs = env.reset_where(np.array([True, False]))
    assert (obs[0, 9:] == 0).all()
    # With a control period inside, the estimate is the mean speed over the decision.
    env2 = SpeedEstimateVectorEnv(ControlPeriodVectorEnv(_env(1, steps=500), 10),
                                  tuple(range(5)), 0.01)
    env2.reset(seed=0)
    obs, *_ = env2.step(np.array([0]))
    np.testing.assert_allclose(obs[0, 9], 0.5 * (0.01 * 10) / 2, rtol=1e-9)
