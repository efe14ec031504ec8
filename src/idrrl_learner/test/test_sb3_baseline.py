"""The SB3 DQN peer runs as a condition of an experiment (experiments/sb3_baseline.py)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('stable_baselines3')

from idrrl_learner.experiments.execute import RunSettings, run_experiment
from idrrl_learner.experiments.registry import EXPERIMENTS
from idrrl_learner.experiments.sb3_baseline import run_sb3_condition


def test_each_episode_is_logged_and_runs_are_seeded() -> None:
    log, seconds = run_sb3_condition('mc3d', 2, 3, 60, 4, {}, quick=True)
    assert log.returns.shape == (2, 3) and seconds > 0
    # MC3D pays -1 per step until the goal: a 60-step episode that misses the goal is -60.
    np.testing.assert_array_equal(log.returns, -log.lengths)
    assert ((log.lengths >= 1) & (log.lengths <= 60)).all()
    assert (log.reached == (log.lengths < 60)).all()
    assert (log.dims == 4).all()
    again, _ = run_sb3_condition('mc3d', 1, 3, 60, 4, {}, quick=True)  # run 0 alone
    np.testing.assert_array_equal(again.lengths[0], log.lengths[0])


def test_the_baseline_experiment_summarises_dqn_beside_idrrl(tmp_path: Path) -> None:
    exp = dataclasses.replace(EXPERIMENTS['baseline-sb3'], max_episode_steps=80)
    settings = RunSettings(runs=2, episodes=3, seed=0, out=tmp_path / 'out', quick=True,
                           snapshot_minutes=0.0)
    summary = run_experiment(exp, settings)
    assert summary is not None
    assert set(summary['conditions']) == {'Q-learning', 'IDRRL', 'SB3 DQN'}
    written = json.loads((tmp_path / 'out' / 'summary.json').read_text())
    assert [c['text'] for c in written['claims']] == [c.text for c in exp.claims]
