"""Ball balancing (thesis Fig 4.11, Fig 4.12-4.13, Table 4.1) through the experiment layer.

Quick mode only: the arm domain registered lazily and built by name, 'learned' demonstrations,
the table4.1 PCA spectrum and a fig4.11 --quick run with its output files.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('arm_sim.env')

from idrrl_learner.domains import make_env, make_vector_env
from idrrl_learner.errors import ConfigError, DemonstrationError
from idrrl_learner.experiments import demos
from idrrl_learner.experiments.cli import main
from idrrl_learner.experiments.demos import make_demonstration_sets
from idrrl_learner.experiments.registry import EXPERIMENTS
from idrrl_learner.experiments.spectrum import pca_spectrum

ARM_Q = EXPERIMENTS['fig4.11'].q


def test_idrrl_learner_does_not_import_arm_sim_at_import_time() -> None:
    code = ('import sys, idrrl_learner.domains, idrrl_learner.experiments.cli, '
            'idrrl_learner.experiments.execute, idrrl_learner.experiments.spectrum; '
            "assert 'arm_sim' not in sys.modules, sorted(m for m in sys.modules "
            "if m.startswith('arm_sim'))")
    subprocess.run([sys.executable, '-c', code], check=True, env=None)


def test_arm_builds_through_make_vector_env_after_registration() -> None:
    venv = make_vector_env('arm', 3, max_episode_steps=50)
    assert venv.spec.name == 'arm' and venv.spec.n_states == 12 and venv.spec.n_actions == 8
    obs = venv.reset(seed=0)
    assert obs.shape == (3, 12)
    obs, reward, terminated, truncated = venv.step(np.array([0, 3, 7]))
    assert obs.shape == (3, 12) and reward.shape == (3,)
    assert not terminated.any() and not truncated.any()
    env = make_env('arm', max_episode_steps=50)
    first, _ = env.reset(seed=0)
    assert first.shape == (12,)


def test_a_missing_arm_sim_is_a_clear_config_error(monkeypatch: pytest.MonkeyPatch) -> None:
    # The arm is registered by entry point: building it imports arm_sim, and a missing
    # package is a ConfigError that names it.
    monkeypatch.setitem(sys.modules, 'arm_sim.env', None)  # import now raises ImportError
    with pytest.raises(ConfigError, match="domain 'arm' needs the arm_sim package"):
        make_env('arm', max_episode_steps=5)


def test_unknown_quality_names_learned() -> None:
    with pytest.raises(DemonstrationError, match='learned'):
        make_demonstration_sets('arm', 'great', 100, [0], q_cfg=ARM_Q)


def test_learned_demonstrations_are_every_episode_of_learning_q(tmp_path: Path) -> None:
    sets = make_demonstration_sets('arm', 'learned', 600, [11, 12], q_cfg=ARM_Q,
                                   cache_dir=tmp_path)
    assert len(sets) == 2
    for d in sets:
        assert d.quality == 'learned' and d.domain == 'arm'
        assert d.states.shape == (600, 12)
        # Every episode is kept, each ends with the ball falling (none lasts 60 s this early),
        # and the kept episodes are consecutive: indices 0, 1, 2, ... without gaps.
        assert d.reached_goal.all()
        assert np.array_equal(np.unique(d.episode_index), np.arange(d.episode_index.max() + 1))
        assert (d.episode_return == d.episode_length - 1 - 1000).all()
    assert not np.array_equal(sets[0].states, sets[1].states)
    cached = sorted(p.name for p in tmp_path.iterdir())
    assert len(cached) == 2 and cached[0].startswith('arm-learned-q')
    assert [c.split('-')[-1] for c in cached] == ['seed11.npz', 'seed12.npz']
    again = make_demonstration_sets('arm', 'learned', 600, [11, 12], q_cfg=ARM_Q,
                                    cache_dir=tmp_path)
    assert all(np.array_equal(a.states, b.states) for a, b in zip(sets, again, strict=True))


def test_table41_quick_spectrum(tmp_path: Path) -> None:
    out = tmp_path / 'table4.1'
    summary = pca_spectrum(out=out, q_cfg=ARM_Q, n_states=800, demo_sets=2, quick=True)
    assert {'standardised', 'raw', 'subset8_standardised', 'subset8_raw'} <= set(
        summary['variants'])
    for key, v in summary['variants'].items():
        n = 8 if key.startswith('subset8') else 12
        for ratios in v['per_set_ratio']:
            r = np.asarray(ratios)
            assert r.shape == (n,)
            assert r.sum() == pytest.approx(1.0)
            assert (np.diff(r) <= 1e-12).all()      # sorted, largest first
            assert (r >= 0).all()
        assert v['cumulative_mean'][-1] == pytest.approx(1.0)
        assert np.asarray(v['components_set0']).shape == (n, n)
    for name in ('summary.json', 'table.md', 'plot.png'):
        assert (out / name).stat().st_size > 0
    on_disk = json.loads((out / 'summary.json').read_text())
    assert on_disk['thesis']['first_4_cumulative'] == pytest.approx(0.98)
    assert '| 1 | 41% |' in (out / 'table.md').read_text()


def test_table41_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 't'
    code = main(['table4.1', '--quick', '--demo-sets', '2', '--demo-states', '500',
                 '--out', str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert 'standardised' in printed and 'raw' in printed
    assert json.loads((out / 'summary.json').read_text())['n_states'] == 500


def test_fig411_quick_run_writes_its_files(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'fig4.11'
    code = main(['fig4.11', '--quick', '--jobs', '1', '--out', str(out)])
    assert code == 0
    for name in ('summary.json', 'curves.csv', 'runs.npz', 'plot.png', 'balance.png',
                 'table.md'):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / 'summary.json').read_text())
    exp = EXPERIMENTS['fig4.11']
    assert summary['domain'] == 'arm' and summary['max_episode_steps'] == 6000
    assert summary['runs'] == exp.quick_runs and summary['episodes'] == exp.quick_episodes
    assert summary['q_config']['tiles.n_tilings'] == 64
    assert summary['q_config']['tiles.intervals'] == 8
    assert 'thesis' in summary
    for c in summary['conditions'].values():
        assert 0.0 < c['balance_s_mean'] <= c['balance_s_max'] <= 60.0
        # A fall ends an episode of L steps with return (L - 1) * 1 - 1000: with every episode
        # a fall, mean return and mean length differ by 1001.
        if c['full_time_episodes'] == 0:
            assert c['auc_mean'] == pytest.approx(c['length_mean'] - 1001)
    assert len(summary['claims']) == 2
    assert 'Balance time' in (out / 'table.md').read_text()


def test_demonstrations_learned_with_other_q_settings_are_cached_apart() -> None:
    other = dataclasses.replace(ARM_Q, tiles=dataclasses.replace(ARM_Q.tiles, intervals=10))
    assert demos._q_tag('learned', ARM_Q) != demos._q_tag('learned', other)
    assert demos._q_tag('learned', ARM_Q) == demos._q_tag('learned', dataclasses.replace(ARM_Q))
    assert demos._q_tag('random', ARM_Q) == ''


def test_fig411_code_reading_is_the_codes_task_and_learner() -> None:
    from idrrl_learner.experiments.registry import ARM_CODE_WIDTHS, for_reading

    exp = for_reading(EXPERIMENTS['fig4.11'], 'code')
    assert exp.domain == 'arm-code' and exp.reading == 'code'
    assert exp.max_episode_steps == 10_000 and exp.runs >= 10
    tiles = exp.q.tiles
    assert tiles.n_tilings == 32 and tiles.width_values() == (0.025,) * 5 + (0.03125,) * 4
    assert tiles.widths == ARM_CODE_WIDTHS and exp.q.init_high > 0
    idrrl = next(c for c in exp.conditions if c.algo == 'idrrl')
    assert idrrl.demos == 'best' and idrrl.n_demo_states == 5000
    # The cross terms: the code's task with the text's learner, and the code without the no-op.
    cross = EXPERIMENTS['fig4.11-codetask']
    assert cross.domain == 'arm-code' and cross.reading == 'text'
    assert cross.q == EXPERIMENTS['fig4.11'].q
    nonoop = EXPERIMENTS['fig4.11-nonoop']
    assert nonoop.reading == 'code' and dict(nonoop.env_kwargs)['params'] == (('noop', False),)
    assert for_reading(nonoop, 'code') is nonoop


def test_fig411_code_reading_quick_run_balances_within_the_codes_plate(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'fig4.11-nonoop'
    code = main(['fig4.11-nonoop', '--quick', '--jobs', '1', '--out', str(out)])
    assert code == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['domain'] == 'arm-code' and summary['reading'] == 'code'
    assert summary['q_config']['tiles.widths'] == EXPERIMENTS['fig4.11-nonoop'].q.tiles.widths
    for c in summary['conditions'].values():
        # The code's plate is 0.25 m square: a ball at rest within +-0.05 m and an arm that
        # tilts at most ~0.5 rad/s^2 * t^2 / 2 falls within a few seconds, not within 0.3 s.
        assert 0.3 < c['balance_s_mean'] < 10.0, c['balance_s_mean']
        assert c['runs_balancing_60s'] == 0
        assert c['first_60s_episode_per_run'] == [None] * summary['runs']
    assert 'runs balancing 60 s' in (out / 'table.md').read_text()


def test_best_demonstrations_are_the_first_pool_episodes_of_learning() -> None:
    """'best' picks among the first episodes of Q-learning, whatever their length: on the
    arm they end early (falls), so the pool holds far fewer states than pool x max steps."""
    from idrrl_learner.experiments.demos import QUICK_BEST_DEMO_EPISODES
    from idrrl_learner.experiments.registry import for_reading

    q = for_reading(EXPERIMENTS['fig4.11'], 'code').q
    small = dataclasses.replace(q, tiles=dataclasses.replace(q.tiles, memory_size=2**14))
    (demos,) = make_demonstration_sets('arm-code', 'best', 100_000, [0], q_cfg=small,
                                       quick=True)
    assert 1 <= demos.n_episodes <= QUICK_BEST_DEMO_EPISODES
    assert demos.states.shape == (int(np.sum(demos.episode_length + 1)), 9)
    assert demos.states.shape[0] < QUICK_BEST_DEMO_EPISODES * 10_001
