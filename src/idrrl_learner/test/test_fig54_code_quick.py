"""Fig 5.4 in the code reading at quick scale: the author's maze and learner, every feedback
integration through bags and annotation files, and the oracle.

3 runs x 24 episodes of at most 200 steps (the true path takes ~720 steps, so no run can reach
the goal), sessions after episodes 3, 8 and 15, an oracle of 3 traversals. With the same seeds
every condition is identical until the first session, so every difference asserted below is
the feedback's. Measured (seed 0; ~45 s on a busy 2-core machine): no feedback 0.98 of the last
episodes' states in the trap; every virtual-user session annotated (2.7 to 3.3 annotations on
average), none rejected; the maze code's direct updates queue 199, 447 and 671 samples per run
at the three sessions (the earlier sessions again), 11,853 updates in all; the oracle gives
each learner 2,137 samples.
"""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest

from idrrl_learner.errors import ConfigError
from idrrl_learner.experiments import cli
from idrrl_learner.experiments.maze_conditions import (
    CODE_Q,
    DIRECT_CODE,
    NEAR_STATE,
    NO_FEEDBACK,
    POTENTIAL,
    SHAPING,
    Fig54Settings,
    code_settings,
    oracle_label,
)
from idrrl_learner.experiments.maze_feedback import run_fig54
from idrrl_learner.experiments.virtual_user import CODE_USER

SESSIONS = (3, 8, 15)
RUNS, EPISODES, STEPS, ORACLE_EPISODES = 3, 24, 200, 3
ORACLE = oracle_label('shaping')
FEEDBACK = (SHAPING, DIRECT_CODE, NEAR_STATE, POTENTIAL)


@pytest.fixture(scope='module')
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp('fig54-code')
    settings = code_settings(runs=RUNS, episodes=EPISODES, max_episode_steps=STEPS, quick=True,
                             oracle_episodes=ORACLE_EPISODES,
                             user=dataclasses.replace(CODE_USER, sessions=SESSIONS))
    summary = run_fig54(settings, out, show_progress=False)
    return out, summary, np.load(out / 'runs.npz')


def arrays(runs, label: str, what: str) -> np.ndarray:
    return runs[f'{list(runs["labels"]).index(label)}.{what}']


def test_the_code_reading_runs_the_codes_maze_and_learner(quick) -> None:
    out, summary, _ = quick
    assert summary['reading'] == 'code' and summary['runs'] == RUNS
    assert list(summary['conditions']) == [NO_FEEDBACK, *FEEDBACK, ORACLE]
    assert summary['integrations'] == {SHAPING: 'shaping', DIRECT_CODE: 'direct_q_code',
                                       NEAR_STATE: 'near_state', POTENTIAL: 'potential',
                                       ORACLE: 'shaping'}
    q = summary['q_config']
    assert (q['tiles.n_tilings'], q['tiles.widths'], q['traces'], q['trace_lambda'],
            q['init_high'], q['bootstrap_terminal']) == (32, '0.05,0.05,0.1', 'accumulating',
                                                         0.5, 1 / 32, True)
    assert summary['layout']['domain'] == 'maze-code'
    assert summary['layout']['true_path_length_m'] == pytest.approx(38.573, abs=1e-3)
    for name in ('summary.json', 'curves.csv', 'runs.npz', 'table.md', 'plot.png',
                 'paths.png'):
        assert (out / name).stat().st_size > 100, name
    with (out / 'curves.csv').open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6 * EPISODES and {r['condition'] for r in rows} == set(
        summary['conditions'])
    assert 'direct Q, code' in (out / 'table.md').read_text()
    # 200 steps cannot reach the goal; the robot stays mostly in the trap (the inner U).
    none = summary['conditions'][NO_FEEDBACK]
    assert none['goal_episodes'] == 0 and none['trap_fraction_final'] >= 0.8
    assert summary['claims'][0]['text'] == 'without feedback the goal is never reached'
    assert summary['claims'][0]['holds']
    for c in summary['conditions'].values():
        assert len(c['goal_rate_by_block']) == 20 and c['block_episodes'][0] == [1, 2]
        assert c['block_episodes'][-1] == [EPISODES, EPISODES]
        assert 0.0 < c['progress_m_max'] < 38.6 and 0.0 <= c['trap_fraction_final'] <= 1.0
    for lab in (*FEEDBACK, ORACLE):
        comp = summary['comparisons'][lab]
        assert 0.0 <= comp['final_return_p'] <= 1.0 and 0.0 <= comp['trap_final_p'] <= 1.0


def test_every_feedback_condition_held_its_sessions_through_bags_and_files(quick) -> None:
    out, summary, _ = quick
    for lab in FEEDBACK:
        c = summary['conditions'][lab]
        assert set(c['sessions']) == {str(s) for s in SESSIONS}, lab
        for s in c['sessions'].values():
            assert s['runs'] == RUNS and s['annotations_mean'] >= 1.0
            assert 0.0 < s['seconds_max'] <= 300.0
        applies = c['applies']
        assert applies['sets_applied'] == len(SESSIONS) * RUNS and applies['rejected'] == {}
        assert applies['samples_final_mean'] > 100, lab
        # The files are where the contract puts them, one revision a session, and the bags
        # say which maze they record.
        tag = lab.replace(' ', '_').replace('(', '').replace(')', '').replace(',', '')
        runs = sorted((out / 'bags' / tag).iterdir())
        assert len(runs) == RUNS and runs[0].name.startswith('maze-code-')
        doc = json.loads((runs[0] / 'annotations.json').read_text())
        assert doc['format'] == 'idrrl-annotations' and doc['revision'] == len(SESSIONS)
        assert 'maze-code' in (runs[0] / '00002' / 'metadata.yaml').read_text()
    # Mostly negative feedback on the trap at the first session, as in the thesis.
    first = summary['conditions'][SHAPING]['sessions'][str(SESSIONS[0])]
    assert first['coarse_negative_mean'] + first['fine_negative_mean'] >= 1.0


def test_only_the_codes_direct_updates_update_q_at_once(quick) -> None:
    _, summary, runs = quick
    direct = summary['conditions'][DIRECT_CODE]
    assert direct['applies']['direct_updates'] > 1000
    queued, updates = (direct['new_direct_samples_by_session'],
                       direct['direct_updates_by_session'])
    # One update per queued sample and action (3 actions), and each session queues the earlier
    # sessions' samples again: later sessions queue more.
    for s in map(str, SESSIONS):
        assert updates[s] == pytest.approx(3 * queued[s]) and queued[s] > 0
    assert queued['15'] > queued['3']
    for lab in (SHAPING, NEAR_STATE, POTENTIAL, ORACLE):
        assert summary['conditions'][lab]['applies']['direct_updates'] == 0
    # Direct updates act at once: the episode after the first session differs already.
    s0 = SESSIONS[0]
    assert (arrays(runs, DIRECT_CODE, 'returns')[:, s0]
            != arrays(runs, NO_FEEDBACK, 'returns')[:, s0]).any()


def test_same_seeds_until_the_first_session_then_feedback_changes_learning(quick) -> None:
    _, _, runs = quick
    s0 = SESSIONS[0]
    none = arrays(runs, NO_FEEDBACK, 'returns')
    for lab in (*FEEDBACK, ORACLE):
        got = arrays(runs, lab, 'returns')
        np.testing.assert_array_equal(got[:, :s0], none[:, :s0], err_msg=lab)
        assert not np.array_equal(got[:, s0:], none[:, s0:]), lab
    # The shaping integrations change the rewards learned from only after the first session.
    for lab in (SHAPING, NEAR_STATE, POTENTIAL, ORACLE):
        ret, shaped = arrays(runs, lab, 'returns'), arrays(runs, lab, 'shaped_returns')
        np.testing.assert_array_equal(shaped[:, :s0], ret[:, :s0])
        assert not np.allclose(shaped[:, s0:], ret[:, s0:]), lab
    # The oracle's +1 along the true path: the learners collect positive feedback.
    oracle = arrays(runs, ORACLE, 'shaped_returns') - arrays(runs, ORACLE, 'returns')
    assert np.all(oracle[:, s0:].sum(axis=1) > 0)


def test_the_oracle_is_scripted_true_path_traversals(quick) -> None:
    out, summary, _ = quick
    n = ORACLE_EPISODES
    assert summary['oracles'][ORACLE] == {'integration': 'shaping', 'annotations': n,
                                          'positive': n, 'negative': 0,
                                          'after_episode': SESSIONS[0]}
    applies = summary['conditions'][ORACLE]['applies']
    # Once per learner, all of it: traversals of ~720 states each.
    assert applies['sets_applied'] == RUNS and applies['rejected'] == {}
    assert n * 690 <= applies['samples_final_mean'] <= n * 760
    index = json.loads((out / 'bags' / 'oracle_shaping' / 'oracle' / 'index.json').read_text())
    assert len(index['episodes']) == n


def test_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match='expected a CodeMazeLayout for the code reading'):
        Fig54Settings(reading='code')
    with pytest.raises(ConfigError, match="integrations = \\('shaping', 'bogus'\\)"):
        code_settings(integrations=('shaping', 'bogus'))
    with pytest.raises(ConfigError, match="reading = 'codes' is invalid"):
        Fig54Settings(reading='codes')
    assert code_settings().runs == 20 and code_settings().q == CODE_Q
    assert [c.label for c in code_settings(oracle=()).conditions()] == [NO_FEEDBACK, *FEEDBACK]
    # The text reading keeps its conditions.
    assert [c.label for c in Fig54Settings().conditions()] == [NO_FEEDBACK, SHAPING]


def test_cli_reading_code(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    rc = cli.main(['fig5.4', '--reading', 'code', '--runs', '1', '--episodes', '2',
                   '--fig54-integrations', 'direct_q_code', '--fig54-oracle', 'none',
                   '--fig54-weight', '10'])
    assert rc == 0
    summary = json.loads((tmp_path / 'results' / 'fig5.4-code' / 'summary.json').read_text())
    assert summary['reading'] == 'code' and summary['runs'] == 1
    assert summary['feedback_config']['shaping_weight'] == 10.0
    assert list(summary['conditions']) == [NO_FEEDBACK, DIRECT_CODE]
    assert summary['max_episode_steps'] == 1000 and summary['virtual_user']['window_steps'] == 20
    assert cli.main(['fig5.4', '--reading', 'code', '--fig54-integrations', 'shaping,bogus']
                    ) == 1
    assert "--fig54-integrations 'shaping,bogus' is invalid" in capsys.readouterr().err
    assert cli.main(['fig5.4', '--fig54-oracle', 'shaping']) == 2
    assert 'is for the code reading' in capsys.readouterr().err
    assert cli.main(['fig5.4', '--reading', 'code', '--fig54-weight', '-1']) == 2
    assert '--fig54-weight -1.0 is invalid' in capsys.readouterr().err
