"""Fig 5.4 at quick scale: the trap without feedback, and feedback through bags and files.

With the same seeds the two conditions are identical until the first session, and stay
identical if the feedback does nothing, so every difference asserted below is the feedback's.
Measured (seed 0, 4 runs x 40 episodes of 400 steps, sessions after 5, 15, 25): without
feedback 0 goal episodes, final return -5.3, time in the trap 0.98 of the last episodes' states;
with feedback 0.79 in the trap and the robot gets 1.9 m along the true path (1.1 m without).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from idrrl_learner.experiments.maze_conditions import NO_FEEDBACK, QUICK, SHAPING, Fig54Settings
from idrrl_learner.experiments.maze_feedback import run_fig54


@pytest.fixture(scope='module')
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp('fig54')
    summary = run_fig54(Fig54Settings(**QUICK, quick=True), out, show_progress=False)
    return out, summary


def test_without_feedback_the_trap_holds(quick) -> None:
    _, summary = quick
    none = summary['conditions'][NO_FEEDBACK]
    # The thesis: return near 0, the goal never reached.
    assert none['goal_episodes'] == 0
    assert abs(none['final_return_mean']) <= 10.0
    assert none['trap_fraction_final'] >= 0.9  # it sits at the wall on the wrong side
    claims = [c['holds'] for c in summary['claims'] if c['text'].startswith('without')]
    assert claims == [True, True]


def test_feedback_goes_through_bags_and_files_and_changes_behaviour(quick) -> None:
    out, summary = quick
    shaped = summary['conditions'][SHAPING]
    none = summary['conditions'][NO_FEEDBACK]
    applies = shaped['applies']
    assert applies['sets_applied'] == 3 * summary['runs']  # one per session and run
    assert applies['rejected'] == {} and applies['samples_final_mean'] > 100
    sessions = shaped['sessions']
    assert set(sessions) == {'5', '15', '25'}
    assert all(s['seconds_max'] <= 300.0 for s in sessions.values())
    # Mostly coarse negative feedback on the trap, as the thesis's first session.
    assert sessions['5']['coarse_negative_mean'] >= 1.0
    # The annotation files and the bags are where the contract puts them.
    run0 = out / 'bags' / 'feedback_shaping' / 'maze-shaping-run00'
    doc = json.loads((run0 / 'annotations.json').read_text())
    assert doc['format'] == 'idrrl-annotations' and doc['revision'] == 3
    assert (run0 / 'index.json').is_file() and (run0 / '00004' / 'metadata.yaml').is_file()
    # Feedback takes the robot out of the trap (0.98 -> 0.79 measured) and further along the
    # true path (1.1 -> 1.9 m); a feedback path that did nothing would give equal numbers.
    assert shaped['trap_fraction_final'] <= none['trap_fraction_final'] - 0.1
    assert shaped['progress_m_final'] >= none['progress_m_final'] + 0.4
    runs = np.load(out / 'runs.npz')
    labels = list(runs['labels'])
    r_none = runs[f'{labels.index(NO_FEEDBACK)}.returns']
    r_shaped = runs[f'{labels.index(SHAPING)}.returns']
    # Identical up to the first session (after episode 5), different afterwards.
    np.testing.assert_array_equal(r_none[:, :5], r_shaped[:, :5])
    assert not np.array_equal(r_none[:, 5:], r_shaped[:, 5:])
    shaped_ret = runs[f'{labels.index(SHAPING)}.shaped_returns']
    assert np.all(shaped_ret[:, :5] == r_shaped[:, :5]) and not np.allclose(
        shaped_ret[:, 6:], r_shaped[:, 6:])
    for name in ('summary.json', 'curves.csv', 'table.md', 'plot.png', 'paths.png'):
        assert (out / name).is_file()
