"""The thesis's qualitative Mountain Car claims at quick scale, with fixed seeds.

Six seeded runs x 100 episodes on MC3D, three demonstration sets (random policy) per
condition. Margins were set from seeds 0-2 (IDRRL's lead over Q-learning in mean return
was 148-283, DRRL d=2's 277-366, all p < 0.05); a learner that does not learn, or that
reuses nothing across dimensions, falls well short of them.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from idrrl_learner.experiments.execute import RunSettings, run_experiment
from idrrl_learner.experiments.registry import EXPERIMENTS, Claim, Condition, Experiment

_MC_Q = EXPERIMENTS['main'].q


def _run(tmp_path: Path, conditions: tuple[Condition, ...], claims: tuple[Claim, ...]):
    exp = Experiment(name='quick', figure='quick', title='quick check', domain='mc3d',
                     conditions=conditions, claims=claims, episodes=100, runs=6,
                     quick_episodes=100, quick_runs=6, q=_MC_Q)
    settings = RunSettings(runs=6, episodes=100, seed=0, out=tmp_path, quick=True, jobs=1,
                           demo_sets=3)
    return run_experiment(exp, settings)


@pytest.mark.slow
def test_idrrl_learns_faster_than_q_learning_on_mc3d(tmp_path: Path) -> None:
    summary = _run(tmp_path, (Condition('Q-learning', 'q'),
                              Condition('IDRRL', 'idrrl', demos='random')),
                   (Claim('IDRRL faster', 'faster', 'IDRRL', 'Q-learning'),))
    claim = summary['claims'][0]
    assert claim['holds'], claim
    assert claim['difference'] > 100.0, claim
    # IDRRL climbed: every run left d = 1 within the 100 episodes.
    assert summary['conditions']['IDRRL']['final_dim_mean'] > 1.0
    assert (tmp_path / 'plot.png').stat().st_size > 10_000


@pytest.mark.slow
def test_drrl_in_two_dimensions_learns_faster_than_q_learning_on_mc3d(tmp_path: Path) -> None:
    summary = _run(tmp_path, (Condition('Q-learning', 'q'),
                              Condition('DRRL d=2', 'drrl', d=2, demos='random')),
                   (Claim('DRRL d=2 faster', 'faster', 'DRRL d=2', 'Q-learning'),))
    claim = summary['claims'][0]
    assert claim['holds'], claim
    assert claim['difference'] > 150.0, claim
