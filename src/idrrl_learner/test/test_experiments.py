"""Experiments: statistics, claim evaluation, the registry, output files and the CLI."""

from __future__ import annotations

import csv
import json
import math
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats as sps

from idrrl_learner.config import IDRRLConfig
from idrrl_learner.experiments import execute, stats
from idrrl_learner.experiments.cli import main
from idrrl_learner.experiments.execute import (
    RunSettings,
    evaluate_claim,
    load_logs,
    replot,
    run_experiment,
)
from idrrl_learner.experiments.registry import EXPERIMENTS, Claim
from idrrl_learner.runner import TrainingLog

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


# --- stats --------------------------------------------------------------------------------------

def test_mean_sem_against_hand_values() -> None:
    x = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 9.0]])
    mean, sem = stats.mean_sem(x)
    np.testing.assert_allclose(mean, [3.0, 5.0])
    # Column 0: sample std 2, so SEM 2 / sqrt(3); column 1: deviations -3, -1, 4 -> var 13.
    np.testing.assert_allclose(sem, [2.0 / math.sqrt(3.0), math.sqrt(13.0) / math.sqrt(3.0)])
    mean1, sem1 = stats.mean_sem(x, axis=1)
    np.testing.assert_allclose(mean1, [1.5, 3.5, 7.0])
    np.testing.assert_allclose(sem1, [0.5, 0.5, 2.0])


def test_mean_sem_of_a_single_run_has_zero_error() -> None:
    mean, sem = stats.mean_sem(np.array([[4.0, -2.0, 7.0]]))
    np.testing.assert_array_equal(mean, [4.0, -2.0, 7.0])
    np.testing.assert_array_equal(sem, [0.0, 0.0, 0.0])


def test_smooth_is_a_trailing_mean_clipped_at_the_start() -> None:
    np.testing.assert_allclose(stats.smooth(np.array([1.0, 2.0, 3.0, 4.0]), 2),
                               [1.0, 1.5, 2.5, 3.5])
    np.testing.assert_allclose(stats.smooth(np.array([3.0, 0.0, 6.0, 3.0]), 3),
                               [3.0, 1.5, 3.0, 3.0])
    np.testing.assert_array_equal(stats.smooth(np.array([5.0, 1.0]), 1), [5.0, 1.0])


def test_welch_t_matches_the_formula_and_detects_a_clear_difference() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(0.0, 1.0, size=20)
    b = rng.normal(3.0, 2.0, size=30)
    t, p = stats.welch_t(a, b)
    va, vb = a.var(ddof=1) / 20, b.var(ddof=1) / 30
    assert t == pytest.approx((a.mean() - b.mean()) / math.sqrt(va + vb), rel=1e-12)
    dof = (va + vb) ** 2 / (va**2 / 19 + vb**2 / 29)   # Welch-Satterthwaite
    assert p == pytest.approx(2.0 * sps.t.sf(abs(t), dof), rel=1e-9)
    assert t < 0 and p < 1e-6


def test_welch_t_finds_no_difference_where_there_is_none() -> None:
    rng = np.random.default_rng(1)
    _, p = stats.welch_t(rng.normal(size=25), rng.normal(size=25))
    assert p > 0.05


@pytest.mark.parametrize(('a', 'b', 'expected'), [
    ([1.0, 1.0, 1.0], [1.0, 1.0], (0.0, 1.0)),          # constant and equal
    ([2.0, 2.0], [1.0, 1.0], (math.inf, 0.0)),          # constant and different
    ([1.0, 1.0], [2.0, 2.0], (-math.inf, 0.0)),
    ([5.0], [1.0, 2.0, 3.0], (math.inf, 0.0)),          # a single run cannot have a variance
])
def test_welch_t_degenerate_samples(a: list[float], b: list[float],
                                    expected: tuple[float, float]) -> None:
    assert stats.welch_t(np.array(a), np.array(b)) == expected


def test_per_run_metrics() -> None:
    returns = np.array([np.arange(10.0), np.arange(10.0) * -1.0])
    m = stats.per_run_metrics(returns)
    np.testing.assert_allclose(m['auc'], [4.5, -4.5])
    np.testing.assert_allclose(m['early'], [0.5, -0.5])     # first 20% = 2 episodes
    np.testing.assert_allclose(m['final'], [9.0, -9.0])     # last 10% = 1 episode
    m = stats.per_run_metrics(returns, early_fraction=0.5, final_fraction=0.3)
    np.testing.assert_allclose(m['early'], [2.0, -2.0])
    np.testing.assert_allclose(m['final'], [8.0, -8.0])
    # Very short runs still use at least one episode.
    m = stats.per_run_metrics(np.array([[3.0, 5.0]]))
    np.testing.assert_allclose(m['early'], [3.0])
    np.testing.assert_allclose(m['final'], [5.0])


def test_episodes_to_reach_with_censoring() -> None:
    returns = np.array([[-100.0, -50.0, 0.0, 10.0, 20.0],
                        [-100.0, -100.0, -100.0, -100.0, -100.0],
                        [5.0, -100.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(stats.episodes_to_reach(returns, 0.0, 1), [2, 5, 0])
    # Trailing mean over 2: row 0 is -100, -75, -25, 5, 15 -> first >= 0 at episode 3.
    np.testing.assert_array_equal(stats.episodes_to_reach(returns, 0.0, 2), [3, 5, 0])
    # Never reached: censored at the number of episodes.
    np.testing.assert_array_equal(stats.episodes_to_reach(returns, 50.0, 1), [5, 5, 5])


# --- claims -------------------------------------------------------------------------------------

def metrics(auc: list[float], final: list[float]) -> dict[str, np.ndarray]:
    return {'auc': np.array(auc), 'early': np.array(auc), 'final': np.array(final)}


LOW = [-900.0, -910.0, -890.0, -905.0, -895.0]
HIGH = [-400.0, -420.0, -380.0, -410.0, -390.0]
HIGH_NOISY = [-400.0, -600.0, -200.0, -500.0, -300.0]


@pytest.mark.parametrize(('kind', 'a', 'b', 'tol', 'holds'), [
    ('faster', HIGH, LOW, 0.0, True),
    ('faster', LOW, HIGH, 0.0, False),              # a is slower
    ('faster', LOW, [x + 1.0 for x in LOW], 0.0, False),
    ('slower', LOW, HIGH, 0.0, True),               # 'slightly': no significance needed
    ('slower', [-899.0, -910.0], [-900.0, -905.0], 0.0, True),
    ('slower', HIGH, LOW, 0.0, False),
    ('no_difference', HIGH, HIGH_NOISY, 0.0, True),
    ('no_difference', HIGH, LOW, 0.0, False),
])
def test_auc_claims(kind: str, a: list[float], b: list[float], tol: float,
                    holds: bool) -> None:
    m = {'A': metrics(a, [0.0] * len(a)), 'B': metrics(b, [0.0] * len(b))}
    res = evaluate_claim(Claim('A vs B', kind, 'A', 'B', tol=tol), m)
    assert res['metric'] == 'auc'
    assert res['holds'] is holds
    assert res['a_mean'] == pytest.approx(float(np.mean(a)))
    assert res['difference'] == pytest.approx(float(np.mean(a) - np.mean(b)))
    assert res['kind'] == kind and res['text'] == 'A vs B'
    json.dumps(res, allow_nan=False)


@pytest.mark.parametrize(('kind', 'a', 'b', 'tol', 'holds'), [
    ('same_final', HIGH, HIGH_NOISY, 0.0, True),              # not significantly different
    ('same_final', HIGH, LOW, 0.0, False),                    # clearly different
    ('same_final', [-100.0, -101.0, -99.0], [-105.0, -106.0, -104.0], 10.0, True),  # within tol
    ('same_final', [-100.0, -101.0, -99.0], [-105.0, -106.0, -104.0], 1.0, False),
    ('worse_final', LOW, HIGH, 0.0, True),
    ('worse_final', HIGH, LOW, 0.0, False),
    ('worse_final', [x - 20.0 for x in HIGH_NOISY], HIGH, 0.0, False),  # lower, not signif.
])
def test_final_claims(kind: str, a: list[float], b: list[float], tol: float,
                      holds: bool) -> None:
    m = {'A': metrics([0.0] * len(a), a), 'B': metrics([0.0] * len(b), b)}
    res = evaluate_claim(Claim('A vs B', kind, 'A', 'B', tol=tol), m)
    assert res['metric'] == 'final'
    assert res['holds'] is holds


def test_unknown_claim_kind_raises() -> None:
    m = {'A': metrics(LOW, LOW), 'B': metrics(HIGH, HIGH)}
    with pytest.raises(ValueError, match=r"unknown claim kind 'quicker'"):
        evaluate_claim(Claim('?', 'quicker', 'A', 'B'), m)


def test_registry_is_consistent() -> None:
    assert 'main' in EXPERIMENTS
    kinds = {'faster', 'slower', 'same_final', 'worse_final', 'no_difference', 'fewer_states'}
    for name, exp in EXPERIMENTS.items():
        assert exp.name == name
        labels = [c.label for c in exp.conditions]
        assert len(set(labels)) == len(labels)
        for claim in exp.claims:
            assert claim.kind in kinds
            assert claim.a in labels and claim.b in labels
        for cond in exp.conditions:
            assert cond.algo in ('q', 'drrl', 'idrrl', 'sb3-dqn')
            assert cond.algo != 'drrl' or cond.d >= 1
        assert 1 <= exp.quick_runs <= exp.runs
        assert 1 <= exp.quick_episodes <= exp.episodes


# --- outputs without training -----------------------------------------------------------------

def fake_log(value: float, runs: int, episodes: int, dims: int = 4) -> TrainingLog:
    return TrainingLog(np.full((runs, episodes), value), np.full((runs, episodes), 1000),
                       np.zeros((runs, episodes), dtype=bool),
                       np.full((runs, episodes), dims), np.zeros((runs, episodes)))


@pytest.mark.parametrize('runs', [1, 3])
def test_outputs_are_valid_json_when_the_statistics_degenerate(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, runs: int) -> None:
    # Constant returns that differ between conditions make Welch's t infinite; the summary
    # must still be standard JSON (null where a number is not finite).
    def fake(exp: Any, cond: Any, settings: RunSettings, show_progress: bool = True) -> Any:
        return fake_log(-1000.0 if cond.algo == 'q' else -500.0, settings.runs,
                        settings.episodes), 1.0

    monkeypatch.setattr(execute, 'run_condition', fake)
    out = tmp_path / 'out'
    settings = RunSettings(runs=runs, episodes=5, seed=0, out=out, quick=True)
    summary = run_experiment(EXPERIMENTS['main'], settings)
    assert summary['claims'][0]['t'] == math.inf
    text = (out / 'summary.json').read_text()
    data = json.loads(text, parse_constant=lambda c: pytest.fail(f'non-standard JSON {c}'))
    assert data['claims'][0]['t'] is None
    assert data['claims'][0]['p'] == 0.0
    assert data['claims'][0]['holds'] is True
    # A quick run's verdict says what it is worth, in the summary, the table and the output.
    assert data['claims'][0]['verdict'] == 'quick: not a test of the claim'
    assert '| quick: not a test of the claim (yes) |' in (out / 'table.md').read_text()


def test_summary_reports_the_q_settings_that_were_used(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(execute, 'run_condition',
                        lambda exp, cond, settings, show_progress=True:
                        (fake_log(-900.0 + cond.d, 2, 4), 1.0))
    exp = EXPERIMENTS['fig4.7']   # its own tile settings: 2^19 rows, float32
    summary = run_experiment(exp, RunSettings(runs=2, episodes=4, seed=0,
                                              out=tmp_path / 'o', quick=True,
                                              idrrl=IDRRLConfig(convergence_threshold=0.8)))
    assert summary['idrrl_config']['q.tiles.memory_size'] == exp.q.tiles.memory_size == 2**19
    assert summary['idrrl_config']['q.tiles.weight_dtype'] == 'float32'
    assert summary['idrrl_config']['convergence_threshold'] == 0.8


# --- the CLI end to end ---------------------------------------------------------------------

def test_cli_main_quick_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'out'   # demonstrations are cached beside it, in tmp_path/_demos
    code = main(['main', '--quick', '--runs', '2', '--episodes', '15', '--out', str(out),
                 '--jobs', '1'])
    assert code == 0
    printed = capsys.readouterr().out
    assert 'IDRRL converges faster than Q-learning' in printed

    summary = json.loads((out / 'summary.json').read_text(),
                         parse_constant=lambda c: pytest.fail(f'non-standard JSON {c}'))
    assert summary['experiment'] == 'main'
    assert summary['runs'] == 2 and summary['episodes'] == 15 and summary['quick'] is True
    assert set(summary['conditions']) == {'Q-learning', 'IDRRL'}
    for cond in summary['conditions'].values():
        assert -1000.0 <= cond['auc_mean'] <= 100.0
        assert cond['agent_steps'] > 0
    assert len(summary['claims']) == 1
    claim = summary['claims'][0]
    assert isinstance(claim['holds'], bool) and 0.0 <= claim['p'] <= 1.0
    assert summary['conditions']['Q-learning']['final_dim_mean'] == 4.0

    with open(out / 'curves.csv', newline='') as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ['condition', 'episode', 'runs', 'return_mean', 'return_sem',
                       'length_mean', 'goal_rate', 'dim_mean']
    assert len(rows) == 1 + 2 * 15
    for label in ('Q-learning', 'IDRRL'):
        mine = [r for r in rows[1:] if r[0] == label]
        assert [int(r[1]) for r in mine] == list(range(15))
        assert all(r[2] == '2' for r in mine)
        assert all(-1000.0 <= float(r[3]) <= 100.0 for r in mine)

    png = (out / 'plot.png').read_bytes()
    assert png[:8] == PNG_SIGNATURE
    assert png[12:16] == b'IHDR'
    width, height = struct.unpack('>II', png[16:24])
    assert width > 100 and height > 100
    assert not list(out.glob('*.tmp*'))
    assert (tmp_path / '_demos').is_dir()

    # Every run's record is kept: the curves' means are reproduced from it, and the plot can
    # be redrawn without rerunning.
    logs = load_logs(out / 'runs.npz')
    assert list(logs) == ['Q-learning', 'IDRRL']
    for label, log in logs.items():
        assert log.returns.shape == (2, 15)
        mine = [r for r in rows[1:] if r[0] == label]
        np.testing.assert_allclose([float(r[3]) for r in mine], log.returns.mean(axis=0),
                                   atol=1e-3)
    (out / 'plot.png').unlink()
    replot(out, EXPERIMENTS['main'])
    assert (out / 'plot.png').read_bytes()[:8] == PNG_SIGNATURE
    assert '| IDRRL |' in (out / 'table.md').read_text()


def test_cli_unknown_experiment(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(['fig9.9', '--quick'])
    assert info.value.code != 0
    err = capsys.readouterr().err
    assert "unknown experiment 'fig9.9'; known: " in err
    assert 'main' in err


def test_cli_rejects_an_invalid_idrrl_field(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'out'
    code = main(['main', '--quick', '--idrrl.convergence_threshold', '0', '--out', str(out)])
    assert code != 0
    err = capsys.readouterr().err
    assert 'convergence_threshold = 0.0 is invalid: expected a fraction in (0, 1]' in err
    assert not out.exists()   # refused before anything ran


@pytest.mark.parametrize(('argv', 'match'), [
    (['main', '--runs', '0'],
     r'--runs, --episodes, --jobs and --demo-sets must be >= 1 \(got 0, '),
    (['main', '--episodes', '0'], r'must be >= 1 \(got \d+, 0, '),
    (['main', '--jobs', '0'], r'must be >= 1 \(got \d+, \d+, 0, \d+\)'),
    (['main', '--demo-sets', '0'], r'must be >= 1 \(got \d+, \d+, \d+, 0\)'),
    (['main', '--idrrl.q.alpha', '0.5'], r'--idrrl.q.alpha: the Q-learning settings of an '
                                         r'experiment are shared by all its conditions'),
    (['main', '--idrrl.min_episodes_per_dim', 'two'], r'invalid int value'),
])
def test_cli_refuses_bad_flags(argv: list[str], match: str, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main([*argv, '--out', str(tmp_path / 'out')])
    assert info.value.code == 2
    assert re.search(match, capsys.readouterr().err)
    assert not (tmp_path / 'out').exists()


def test_cli_list_and_missing_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['--list']) == 0
    listed = capsys.readouterr().out
    assert all(name in listed for name in EXPERIMENTS)
    assert main([]) == 2


def test_plots_are_written_as_png_pdf_and_svg_with_the_switches_marked(tmp_path: Path) -> None:
    from idrrl_learner.experiments.plotting import plot_experiment, switch_episodes

    dims = np.array([[1] * 3 + [2] * 4 + [3] * 3, [1] * 5 + [2] * 5, [1] * 10])
    # d=2: first at episodes 4 and 6 (2 of 3 runs): median 5; d=3 reached by 1 of 3: unmarked.
    assert switch_episodes(dims) == [(2, 5.0)]
    log = fake_log(-100.0, 3, 10)
    log.dims = dims
    out = plot_experiment(EXPERIMENTS['main'], {'IDRRL': log, 'Q-learning': fake_log(-90, 3, 10)},
                          tmp_path / 'plot.png')
    for ext in ('png', 'pdf', 'svg'):
        assert out.with_suffix(f'.{ext}').stat().st_size > 1000
    assert 'd=2' in out.with_suffix('.svg').read_text()
    assert not list(tmp_path.glob('*.tmp*'))
