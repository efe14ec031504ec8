"""Fig 4.2 in miniature (the study lane): the module runs on a few hundred emulator states and
its outputs agree with each other.

Needs ``.venv-mario`` (``make mario-setup``); where it is missing the emulator tests skip and
say what is missing, as test_mario_worker.py does.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from idrrl_learner.domains.mario import emulator_missing
from idrrl_learner.domains.mario import ram as m
from idrrl_learner.errors import ConfigError
from idrrl_learner.experiments import mario_pca

STATES = 300




MISSING = emulator_missing()
needs_emulator = pytest.mark.skipif(MISSING is not None, reason=f'Mario emulator: {MISSING}')

ARGS = ['--states', str(STATES), '--seed', '3', '--max-episode-steps', '120']


@pytest.fixture(scope='module')
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    if MISSING is not None:
        pytest.skip(f'Mario emulator: {MISSING}')
    out = tmp_path_factory.mktemp('fig4.2')
    assert mario_pca.main([*ARGS, '--out', str(out)]) == 0
    with open(out / 'summary.json', encoding='utf-8') as fh:
        return out, json.load(fh)


@needs_emulator
def test_files_are_written(run: tuple[Path, dict[str, Any]]) -> None:
    out, summary = run
    for name in ('summary.json', 'table.md', 'fig4.2.png', 'fig4.2.pdf', 'fig4.2.svg'):
        assert (out / name).stat().st_size > 0, name
    assert (out / 'fig4.2.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    table = (out / 'table.md').read_text(encoding='utf-8')
    assert all(f in table for f in m.FEATURE_NAMES)
    assert table.count('| thesis claim |') == 1 and len(summary['claims']) == 3
    assert summary['features'] == list(m.FEATURE_NAMES)
    d = summary['demonstrations']
    assert d['states'] == STATES and d['states_per_worker'] == [150, 150]
    assert d['quality'] == 'good' and summary['settings']['demonstrator'] == 'scripted'


@needs_emulator
@pytest.mark.parametrize('fit', ['pca', 'raw'])
def test_variance_ratios_are_sorted_and_sum_to_at_most_one(
        run: tuple[Path, dict[str, Any]], fit: str) -> None:
    ratio = np.asarray(run[1][fit]['explained_variance_ratio'])
    assert ratio.shape == (m.N_FEATURES,)
    assert np.all(ratio >= 0.0) and ratio.sum() <= 1.0 + 1e-9
    assert np.all(np.diff(ratio) <= 1e-12)
    assert np.allclose(np.cumsum(ratio), run[1][fit]['cumulative_ratio'])
    assert run[1][fit]['standardize'] is (fit == 'pca')


@needs_emulator
@pytest.mark.parametrize('fit', ['pca', 'raw'])
def test_loadings_are_orthonormal_unit_vectors(run: tuple[Path, dict[str, Any]],
                                               fit: str) -> None:
    w = np.asarray(run[1][fit]['loadings'])
    assert w.shape == (m.N_FEATURES, m.N_FEATURES)
    assert np.allclose(np.linalg.norm(w, axis=1), 1.0)
    assert np.allclose(w @ w.T, np.eye(m.N_FEATURES), atol=1e-9)
    by_feature = run[1][fit]['loadings_by_feature']
    assert [list(row.values()) for row in by_feature] == w.tolist()


@needs_emulator
@pytest.mark.parametrize('fit', ['pca', 'raw'])
def test_ranking_matches_the_loadings(run: tuple[Path, dict[str, Any]], fit: str) -> None:
    res = run[1][fit]
    w = np.asarray(res['loadings'])
    names = list(m.FEATURE_NAMES)
    for k, ranking in enumerate(res['ranking']):
        assert sorted(r['feature'] for r in ranking) == sorted(names)  # each feature once
        for r in ranking:
            assert r['loading'] == w[k, names.index(r['feature'])]
        mags = [abs(r['loading']) for r in ranking]
        assert mags == sorted(mags, reverse=True)
    for j, f in enumerate(names):
        assert res['home_pc'][f] == int(np.argmax(np.abs(w[:, j]))) + 1


@needs_emulator
def test_claims_follow_from_the_rankings(run: tuple[Path, dict[str, Any]]) -> None:
    summary = run[1]
    fit = summary['pca']
    top = [{r['feature'] for r in rank[:mario_pca.TOP_K]} for rank in fit['ranking']]
    claim = next(c for c in summary['claims'] if c['key'] == 'six_features_in_first_4')
    want = all(any(f in top[k] for k in range(4)) for f in mario_pca.CLAIMS[2].features)
    if not any(f in fit['constant_features'] for f in mario_pca.CLAIMS[2].features):
        assert claim['holds'] is want
    # the share of a feature's variance kept grows with d to all of it at d = n
    for f in m.FEATURE_NAMES:
        if f in fit['constant_features']:
            continue
        shares = [row[f] for row in fit['variance_share_first_d']]
        assert np.all(np.diff(shares) >= -1e-12) and shares[-1] == pytest.approx(1.0)


@needs_emulator
def test_same_seed_same_states(run: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    assert mario_pca.main([*ARGS, '--out', str(tmp_path)]) == 0
    again = json.loads((tmp_path / 'summary.json').read_text(encoding='utf-8'))
    assert again['demonstrations']['feature_mean'] == run[1]['demonstrations']['feature_mean']
    assert again['pca']['loadings'] == run[1]['pca']['loadings']


@pytest.mark.parametrize(('field', 'value', 'match'), [
    ('states', 19, 'states must be >= 20'),
    ('workers', 0, 'workers must be in 1..8'),
    ('demonstrator', 'human', "demonstrator must be one of \\['random', 'scripted'\\]"),
])
def test_bad_settings_are_named(field: str, value: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        mario_pca.Fig42Config(**{field: value})


def test_bad_arguments_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert mario_pca.main(['--states', '30', '--workers', '4']) == 2
    assert 'at least 10 per worker (40 for 4 workers), got 30' in capsys.readouterr().err
