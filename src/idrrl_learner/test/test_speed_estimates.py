"""The learner's joint-speed estimates (speed_estimates.py) in process and online alike."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from idrrl_learner import speed_estimates as se
from idrrl_learner.arm_tasks import arm_task
from idrrl_learner.config import QLearningConfig, TileCodingConfig, for_reading
from idrrl_learner.domains import make_vector_env
from idrrl_learner.errors import ConfigError
from idrrl_learner.online import OnlineConfig, OnlineLearner
from idrrl_learner.run_directory import RunDirectory

WIDTHS = ','.join(['0.025'] * 5 + ['0.03125'] * 4 + ['0.0125'] * 5)


def _config() -> OnlineConfig:
    q = for_reading(QLearningConfig, 'code', tiles=TileCodingConfig(
        n_tilings=8, widths=WIDTHS, memory_size=2**12))
    return OnlineConfig(algo='q', q=q, speed_estimates=True, seed=1)


def test_the_online_estimator_gives_the_vector_wrappers_numbers() -> None:
    venv = make_vector_env('arm-code', 1, max_episode_steps=400)
    wrapped = se.SpeedEstimateVectorEnv(venv, se.angle_indices(venv.spec), se.ARM_DT_S)
    est = se.SpeedEstimator(se.learner_spec(venv.spec))
    rng = np.random.default_rng(0)
    obs = wrapped.reset(seed=3)
    np.testing.assert_array_equal(est.start(obs[0, :9]), obs[0])
    for _ in range(300):
        obs, _, term, trunc = wrapped.step(rng.integers(0, 11, size=1))
        np.testing.assert_array_equal(est.step(obs[0, :9]), obs[0])
        if term[0] or trunc[0]:
            obs = wrapped.reset_where(term | trunc)
            np.testing.assert_array_equal(est.start(obs[0, :9]), obs[0])


def test_an_online_learner_takes_the_tasks_states_and_learns_on_fourteen(
        tmp_path: Path) -> None:
    spec = arm_task('code').spec
    run = RunDirectory.of(tmp_path, 'se1')
    learner = OnlineLearner(spec, _config(), run)
    assert learner.spec.n_states == 14 and learner.n_input == 9
    assert learner.agent.spec.state_names[-1] == 'joint_6_t_rad_speed_estimate'
    env = make_vector_env('arm-code', 1, max_episode_steps=50)
    for _ in range(2):
        obs = env.reset(seed=0)
        a = learner.start_episode(obs[0])
        while a is not None:
            obs, r, term, trunc = env.step(np.array([a]))
            a = learner.step(float(r[0]), obs[0], bool(term[0]), bool(trunc[0]))
    with pytest.raises(Exception, match='9'):
        learner.start_episode(np.zeros(14))   # the task's 9 numbers, not the learner's 14
    learner.close()
    resumed = OnlineLearner.resume(run, expected_spec=spec)
    assert resumed.episodes_done == 2 and resumed.spec.n_states == 14
    resumed.close()


def test_a_state_without_joint_angles_is_refused() -> None:
    from idrrl_learner.domains import make_env
    with pytest.raises(ConfigError, match="no joint angles"):
        se.learner_spec(make_env('mc3d').spec)


def test_demonstrations_get_the_estimates_the_wrapper_computes_while_they_run() -> None:
    """Episodes recorded on the task's 9 variables, then given estimates, hold the 14 numbers
    the wrapper shows a learner at the same steps (0 at each episode's start)."""
    from idrrl_learner.demonstrations import Demonstrations

    venv = make_vector_env('arm-code', 1, max_episode_steps=120)
    wrapped = se.SpeedEstimateVectorEnv(venv, se.angle_indices(venv.spec), se.ARM_DT_S)
    rng = np.random.default_rng(4)
    seen, index, lengths = [wrapped.reset(seed=2)[0]], [0], []
    episode, steps = 0, 0
    while episode < 3:
        obs, _, term, trunc = wrapped.step(rng.integers(0, 11, size=1))
        steps += 1
        seen.append(obs[0])
        index.append(episode)
        if term[0] or trunc[0]:
            lengths.append(steps)
            episode, steps = episode + 1, 0
            if episode < 3:
                seen.append(wrapped.reset_where(term | trunc)[0])
                index.append(episode)
    full = np.array(seen)
    assert np.abs(full[:, 9:]).max() > 0.01          # the arm moved: estimates are not all 0
    plain = Demonstrations(states=full[:, :9], episode_index=np.array(index),
                           episode_return=np.zeros(3), episode_length=np.array(lengths),
                           reached_goal=np.zeros(3, dtype=bool), quality='random',
                           domain='arm-code')
    got = se.add_to_demonstrations(plain, venv.spec)
    np.testing.assert_array_equal(got.states, full)
    np.testing.assert_array_equal(got.episode_length, lengths)
    with pytest.raises(ConfigError, match='hold 14 variables'):
        se.add_to_demonstrations(got, venv.spec)


def test_idrrl_on_the_code_arm_learns_over_the_fourteen_variables(tmp_path: Path) -> None:
    """arm-idrrl-speeds builds IDRRL with one level per variable of the 14 and a reduction
    fitted on demonstrations that carry the estimates."""
    import dataclasses

    from idrrl_learner.experiments.execute import RunSettings, build_agent
    from idrrl_learner.experiments.registry import EXPERIMENTS

    exp = EXPERIMENTS['arm-idrrl-speeds']

    # Tables of 2**14 rows, not the experiment's 2**22: what is checked here is the agent's
    # levels and reduction, not the hashing, and 15 levels x 2 learners of 2**22 rows of 11
    # random weights cost most of the test.
    def small(tiles: TileCodingConfig) -> TileCodingConfig:
        return dataclasses.replace(tiles, memory_size=2**14)
    exp = dataclasses.replace(exp, q=dataclasses.replace(exp.q, tiles=small(exp.q.tiles)))
    base = exp.conditions[1]
    assert [k for k, _ in base.q_overrides] == ['tiles']   # the 14 widths, kept
    cond = dataclasses.replace(base, n_demo_states=300,
                               q_overrides=(('tiles', small(base.q_overrides[0][1])),))
    settings = RunSettings(runs=2, episodes=1, seed=0, out=tmp_path / 'x', quick=True, jobs=1)
    agent, venv = build_agent(exp, cond, settings, tmp_path / '_demos')
    assert venv.spec.n_states == 14
    assert [lvl.dim for lvl in agent.levels] == list(range(1, 15))
    reducer = agent.reducers[0]
    assert reducer.n_components == 14
    # The estimates carry the arm's motion in the demonstrations: the 9 leading codes move
    # with them (fitted on estimates that were all 0, they would not).
    states = np.zeros((2, 14))
    states[1, 9:] = 0.1
    codes = reducer.transform(states, 9)
    assert np.abs(codes[1] - codes[0]).max() > 1e-3
