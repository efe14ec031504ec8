"""idrrl-graph-check: the in-process replay of a run and the comparison of the two curves.

The real comparison against a graph run is in tests/test_graph_e2e.py; here a run directory is
made in-process, so the replay must match it exactly, and a changed row must be found.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

from idrrl_bringup import graph_check
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.errors import ConfigError
from idrrl_learner.online import OnlineConfig, OnlineLearner
from idrrl_learner.run_directory import RunDirectory

arm_env = pytest.importorskip('arm_sim.env')

EPISODES = 4
SMALL = TileCodingConfig(n_tilings=8, intervals=4, memory_size=4096, weight_dtype='float32')


def _params(tmp_path: Path, **sim: object) -> Path:
    doc = {'arm_sim': {'ros__parameters': {'seed': 3, 'ball_start': 'random',
                                           'max_episode_steps': 300, 'mode': 'lockstep', **sim}},
           'learner': {'ros__parameters': {}}}
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    return path


def _run(tmp_path: Path, params: Path) -> Path:
    """A run made the way the learner node makes it, against the in-process arm."""
    config = OnlineConfig(algo='idrrl', demo_episodes=2, seed=5, q=QLearningConfig(tiles=SMALL),
                          idrrl=IDRRLConfig(q=QLearningConfig(tiles=SMALL)))
    run = RunDirectory.of(tmp_path / 'runs', 'r')
    learner = OnlineLearner(arm_env.arm_spec(), config, run)
    sim = graph_check.sim_config_from_params(params)
    env = arm_env.ArmBalanceEnv(sim.arm_params, sim.ball_start, sim.max_episode_steps)
    for k in range(EPISODES):
        obs, _ = env.reset(seed=sim.seed if k == 0 else None)
        action = learner.start_episode(obs)
        while action is not None:
            obs, reward, terminated, truncated, _ = env.step(action)
            action = learner.step(reward, obs, terminated, truncated)
    learner.close()
    return run.path


def test_an_identical_run_compares_identical(tmp_path: Path) -> None:
    params = _params(tmp_path)
    result = graph_check.compare(_run(tmp_path, params), params)
    assert result.n == EPISODES and result.first_difference is None
    assert result.max_abs_return_difference == 0.0
    # Two full-space demonstration episodes, then IDRRL from d = 1.
    assert [e.dim for e in result.graph][:3] == [12, 12, 1]
    assert graph_check.main([str(tmp_path / 'runs' / 'r'), '--params', str(params),
                             '--json', str(tmp_path / 's.json')]) == 0


def test_a_changed_episode_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = _params(tmp_path)
    run_dir = _run(tmp_path, params)
    path = run_dir / 'episodes.csv'
    rows = list(csv.DictReader(path.open(encoding='utf-8')))
    rows[2]['return'] = repr(float(rows[2]['return']) + 1.0)
    with path.open('w', encoding='utf-8', newline='') as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    result = graph_check.compare(run_dir, params)
    assert result.first_difference == 2 and result.max_abs_return_difference == 1.0
    assert graph_check.main([str(run_dir), '--params', str(params)]) == 1
    assert 'first difference at episode 2' in capsys.readouterr().out


def test_other_sim_settings_do_not_match(tmp_path: Path) -> None:
    run_dir = _run(tmp_path, _params(tmp_path))
    (tmp_path / 'other').mkdir()
    other = _params(tmp_path / 'other', seed=4)
    assert graph_check.compare(run_dir, other).first_difference == 0
    # a run started with idrrl-bringup --seed 3 on the other file: --seed names it
    assert graph_check.compare(run_dir, other, sim_seed=3).first_difference is None
    assert graph_check.main([str(run_dir), '--params', str(other), '--seed', '3']) == 0


@pytest.mark.parametrize(('text', 'match'), [
    ('arm_sim: {}\n', "no 'arm_sim: ros__parameters:' section"),
    ('[1, 2\n', 'cannot read parameters file'),
    ('arm_sim:\n  ros__parameters:\n    max_episode_steps: -5\n', 'invalid arm_sim parameters'),
    ('arm_sim:\n  ros__parameters:\n    seed: -1\n', 'OS entropy'),
])
def test_bad_parameters_files_are_named(tmp_path: Path, text: str, match: str) -> None:
    run_dir = _run(tmp_path, _params(tmp_path))
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text, encoding='utf-8')
    with pytest.raises(ConfigError, match=match):
        graph_check.compare(run_dir, bad)
    assert graph_check.main([str(run_dir), '--params', str(bad)]) == 2


def test_not_a_run_directory(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match='learner run directory'):
        graph_check.graph_curve(tmp_path)


def test_a_code_task_run_replays_identically_and_not_as_the_text_task(tmp_path: Path) -> None:
    """The simulator's task: code is replayed with the code's arm (9 states, 11 actions)."""
    from arm_sim.task_code import CodeArmEnv
    from idrrl_learner.arm_tasks import arm_task

    params = _params(tmp_path, task='code')
    config = OnlineConfig(algo='idrrl', demo_episodes=2, seed=5, q=QLearningConfig(tiles=SMALL),
                          idrrl=IDRRLConfig(q=QLearningConfig(tiles=SMALL)))
    run = RunDirectory.of(tmp_path / 'runs', 'c')
    learner = OnlineLearner(arm_task('code').spec, config, run)
    sim = graph_check.sim_config_from_params(params)
    env = CodeArmEnv(sim.code_params, sim.max_episode_steps)
    for k in range(EPISODES):
        obs, _ = env.reset(seed=sim.seed if k == 0 else None)
        assert obs.shape == (9,)
        action = learner.start_episode(obs)
        while action is not None:
            obs, reward, terminated, truncated, _ = env.step(action)
            action = learner.step(reward, obs, terminated, truncated)
    learner.close()
    result = graph_check.compare(run.path, params)
    assert result.n == EPISODES and result.first_difference is None
    assert [e.dim for e in result.graph][:3] == [9, 9, 1]
    # The same run replayed as the text's task differs from the first episode on.
    (tmp_path / 't').mkdir()
    text = graph_check.compare(run.path, _params(tmp_path / 't', task='text'))
    assert text.first_difference == 0
    assert [e.dim for e in text.in_process][:1] == [12]
