"""The CAE experiments (Fig 4.16-4.18): wiring, the Fig 4.17 claim at small scale, percentages.

The learning claims of Fig 4.16 and 4.18 need thousands of episodes (docs/reproduction.md);
here the experiments are checked for running what they say (the reducer, its state box, the
batched encoder, the thesis's settings), and the one non-learning claim, Fig 4.17's, is
checked on one seeded demonstration set.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from idrrl_learner.agents import IDRRLAgent
from idrrl_learner.domains import known_domains, make_env
from idrrl_learner.experiments.execute import (
    QUICK_CAE,
    RunSettings,
    build_agent,
    reducer_kwargs,
    run_experiment,
)
from idrrl_learner.experiments.percent import comparisons, comparisons_markdown, percent_better
from idrrl_learner.experiments.reconstruction import reconstruction_rms
from idrrl_learner.experiments.registry import EXPERIMENTS, Experiment
from idrrl_learner.reducers_cae import CAEReducer


def test_fig416_and_fig418_use_the_thesis_settings() -> None:
    e16 = EXPERIMENTS['fig4.16']
    assert e16.domain == 'mc3d' and e16.runs == 20
    assert (e16.q.tiles.n_tilings, e16.q.tiles.intervals) == (16, 8)  # "16 tiles, 8^n tiling"
    assert [c.reducer for c in e16.conditions if c.algo == 'idrrl'] == ['cae', 'pca', 'random']
    e18 = EXPERIMENTS['fig4.18']
    assert e18.domain in known_domains()
    assert make_env(e18.domain).spec.n_states == 8  # "8 state variables and 9 actions"
    assert make_env(e18.domain).spec.n_actions == 9
    assert (e18.q.tiles.n_tilings, e18.q.tiles.intervals) == (32, 2)  # "32 tiles, 2^n tiling"
    assert {c.label: c.reducer for c in e18.conditions if c.algo == 'idrrl'} == {
        'IDRRL-CAE': 'cae', 'IDRRL-PCA': 'pca'}


def test_cae_reducers_get_the_domain_box_the_set_seed_and_the_quick_budget() -> None:
    spec = make_env('mc3d').spec
    kw = reducer_kwargs('cae', 7, spec, quick=True)
    np.testing.assert_array_equal(kw['low'], spec.state_low)
    np.testing.assert_array_equal(kw['high'], spec.state_high)
    assert kw['seed'] == 7 and kw['max_epochs'] == QUICK_CAE['max_epochs']
    assert 'max_epochs' not in reducer_kwargs('cae', 7, spec, quick=False)
    assert reducer_kwargs('random', 3, spec, quick=False) == {'seed': 3, 'standardize': True}
    assert reducer_kwargs('pca', 3, spec, quick=True) == {'standardize': True}
    assert reducer_kwargs('pca', 3, spec, quick=True, standardize=False) == {'standardize': False}


def _tiny_fig416() -> Experiment:
    exp = EXPERIMENTS['fig4.16']
    # Random demonstrations (no Q-learning run to wait for), fewer states, short episodes.
    conds = tuple(dataclasses.replace(c, demos='random', n_demo_states=2000)
                  for c in exp.conditions if c.reducer in ('cae', 'pca') or c.algo == 'q')
    return dataclasses.replace(exp, conditions=conds, claims=(), max_episode_steps=150)


@pytest.fixture(scope='module')
def demo_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One cache of demonstration sets for the tests below (they use the same seeds)."""
    return tmp_path_factory.mktemp('demos')


def test_fig416_builds_idrrl_over_per_set_caes_with_the_batched_encoder(
        tmp_path: Path, demo_cache: Path) -> None:
    exp = _tiny_fig416()
    cond = next(c for c in exp.conditions if c.reducer == 'cae')
    settings = RunSettings(runs=4, episodes=2, seed=0, out=tmp_path / 'x', quick=True,
                           demo_sets=2)
    agent, _ = build_agent(exp, cond, settings, demo_cache)
    assert isinstance(agent, IDRRLAgent)
    reducers = agent.reducers
    assert all(isinstance(r, CAEReducer) for r in reducers)
    assert reducers[0] is reducers[2] and reducers[1] is reducers[3]  # run b uses set b % 2
    assert reducers[0].seed != reducers[1].seed
    spec = make_env('mc3d').spec
    assert isinstance(reducers[0], CAEReducer)
    np.testing.assert_array_equal(reducers[0].box[0], spec.state_low)
    assert reducers[0].training_history['epochs'].max() <= QUICK_CAE['max_epochs']
    assert agent._batched_encoder is not None
    states = np.stack([make_env('mc3d').reset(seed=b)[0] for b in range(4)])
    expected = np.stack([r.transform(states[b], 4) for b, r in enumerate(reducers)])
    np.testing.assert_array_equal(agent.codes(states, 4), expected)


def test_fig416_runs_end_to_end_at_tiny_scale(tmp_path: Path, demo_cache: Path) -> None:
    # run_experiment caches demonstrations beside its output: start from the shared cache.
    (tmp_path / '_demos').symlink_to(demo_cache, target_is_directory=True)
    settings = RunSettings(runs=2, episodes=2, seed=0, out=tmp_path / 'fig', quick=True,
                           demo_sets=2)
    summary = run_experiment(_tiny_fig416(), settings)
    assert summary['conditions']['IDRRL-CAE']['reducer'] == 'cae'
    assert summary['conditions']['IDRRL-CAE']['agent_steps'] > 0
    assert (tmp_path / 'fig' / 'plot.png').stat().st_size > 10_000


def test_fig417_cae_reconstructs_better_than_pca_at_one_dimension(tmp_path: Path) -> None:
    # One set of 10,000 random-policy MC3D states (seed 0) and the reducers exactly as fig4.16
    # builds them (thesis grid validation, full training budget). Measured: CAE 0.59 vs PCA
    # 0.77 standardised RMS at d = 1 (demo seeds 0-3: 11-23% lower). A linear or untrained
    # cascade could not beat PCA at d = 1.
    summary = reconstruction_rms(out=tmp_path / 'fig417', q_cfg=EXPERIMENTS['fig4.16'].q,
                                 quality='random', n_states=10000, demo_sets=1,
                                 cache_dir=tmp_path / 'demos', variants=('pca', 'cae'))
    claim = summary['claim']
    assert claim['holds'], claim
    assert claim['cae_d1_mean'] < 0.9 * claim['pca_d1_mean'], claim
    pca = summary['results']['pca']['fit_z']['mean']
    assert pca[-1] == pytest.approx(0.0, abs=1e-9)  # PCA is exact at d = n
    assert all(b < a for a, b in zip(pca, pca[1:], strict=False))
    assert (tmp_path / 'fig417' / 'plot.png').stat().st_size > 10_000
    assert 'CAE (grid validation, thesis)' in (tmp_path / 'fig417' / 'table.md').read_text()


def test_percent_better_reads_the_thesis_way() -> None:
    assert percent_better(1.71, 1.0) == pytest.approx(71.0)
    assert percent_better(-0.5, -1.0) == pytest.approx(50.0)  # less negative is better
    assert percent_better(0.5, -1.0) == pytest.approx(150.0)
    assert percent_better(1.0, 0.0) is None
    summary = {'experiment': 'fig4.18', 'conditions': {
        'Q-learning': {'final_mean': 2.0, 'auc_mean': 1.0},
        'IDRRL-CAE': {'final_mean': 3.42, 'auc_mean': 2.0},
        'IDRRL-PCA': {'final_mean': 3.0, 'auc_mean': 2.5}}}
    rows = comparisons(summary)
    assert rows[0]['final_percent'] == pytest.approx(71.0)
    assert rows[1]['final_percent'] == pytest.approx(14.0)
    assert rows[1]['auc_percent'] == pytest.approx(-20.0)
    assert '| IDRRL-CAE vs Q-learning | +71% | +71%' in comparisons_markdown(rows)
    with pytest.raises(KeyError, match='no condition'):
        comparisons({'experiment': 'x', 'conditions': {}})


def test_fig417_code_reading_fits_the_code_reducers(tmp_path: Path) -> None:
    # The code reading: fig4.16's code demonstrations (mc3d-code), PCA without standardisation
    # and the author's cascade; checked against reducers fitted here on the same states.
    from idrrl_learner.experiments.registry import for_reading
    from idrrl_learner.reducers import PCAReducer

    exp = for_reading(EXPERIMENTS['fig4.16'], 'code')
    summary = reconstruction_rms(out=tmp_path / 'fig417c', q_cfg=exp.q, domain=exp.domain,
                                 quality='random', n_states=600, demo_sets=1,
                                 cache_dir=tmp_path / 'demos', variants=('pca', 'cae'),
                                 reading='code')
    assert summary['reading'] == 'code' and summary['domain'] == 'mc3d-code'
    assert summary['cae_settings']['architecture'] == 'code'
    assert summary['title'].endswith('[code reading]')
    from idrrl_learner.experiments.demos import make_demonstration_sets

    x = make_demonstration_sets('mc3d-code', 'random', 600, summary['demo_seeds'], q_cfg=exp.q,
                                cache_dir=tmp_path / 'demos')[0].states
    scale = x.std(axis=0)
    for standardize in (False, True):
        pca = PCAReducer(standardize=standardize).fit(x)
        err = x - pca.inverse_transform(pca.transform(x, 1))
        rms = float(np.sqrt(np.mean((err / scale) ** 2)))
        got = summary['results']['pca']['fit_z']['mean'][0]
        assert (got == pytest.approx(rms, rel=1e-9)) is (not standardize)
    assert summary['results']['pca']['fit_z']['mean'][-1] == pytest.approx(0.0, abs=1e-9)
    table = (tmp_path / 'fig417c' / 'table.md').read_text()
    assert "CAE (the author's network)" in table and 'PCA (not standardised)' in table
