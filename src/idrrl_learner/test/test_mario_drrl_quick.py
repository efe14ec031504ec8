"""Fig 4.3 in miniature (the study lane): Q(lambda) and DRRL on the emulator for a few short
episodes; the per-condition files, the summary, the table and the figure agree with each other,
a second run with the same settings runs nothing again, and bad settings are refused by name.
The episode tracker (furthest x, deaths, finishes) is checked on a scripted vector env too.

Needs ``.venv-mario`` (``make mario-setup``) for the emulator tests; where it is missing they skip
and say what is missing, as test_mario_worker.py does.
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
from idrrl_learner.experiments import mario_drrl

MISSING = emulator_missing()
needs_emulator = pytest.mark.skipif(MISSING is not None, reason=f'Mario emulator: {MISSING}')

CONDITIONS = ('q', 'd1', 'd4')
TRIALS, EPISODES, CAP = 2, 4, 40
ARGS = ['--conditions', ','.join(CONDITIONS), '--trials', str(TRIALS), '--episodes',
        str(EPISODES), '--window', '2', '--max-episode-steps', str(CAP), '--demo-states', '200',
        '--seed', '5']


@pytest.fixture(scope='module')
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    if MISSING is not None:
        pytest.skip(f'Mario emulator: {MISSING}')
    out = tmp_path_factory.mktemp('fig4.3')
    assert mario_drrl.main([*ARGS, '--out', str(out)]) == 0
    return out, json.loads((out / 'summary.json').read_text(encoding='utf-8'))


@needs_emulator
def test_every_condition_is_written_and_summarised(run: tuple[Path, dict[str, Any]]) -> None:
    out, summary = run
    for name in ('summary.json', 'table.md', 'fig4.3.png',
                 f"demonstrations-{summary['run_hash']}.npz",
                 *(f'{c}.json' for c in CONDITIONS)):
        assert (out / name).stat().st_size > 0, name
    assert (out / 'fig4.3.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert list(summary['conditions']) == list(CONDITIONS) and summary['missing'] == []
    table = (out / 'table.md').read_text(encoding='utf-8')
    assert 'DRRL, PCA d = 4' in table and 'Q(lambda), full state' in table
    for c in CONDITIONS:
        res = json.loads((out / f'{c}.json').read_text(encoding='utf-8'))
        returns, lengths = np.asarray(res['returns']), np.asarray(res['lengths'])
        died, fin = np.asarray(res['died'], bool), np.asarray(res['finished'], bool)
        for a in (returns, lengths, died, fin, np.asarray(res['max_x'])):
            assert a.shape == (TRIALS, EPISODES)
        assert int(lengths.sum()) == res['steps'] and lengths.max() <= CAP
        # A death costs -512 (thesis); the other events of 40 steps cannot make up for it.
        assert np.all(returns[died] <= -512 + 200) and np.all(returns[~died] > -512)
        assert np.all(np.asarray(res['max_x']) >= 0)
        s = summary['conditions'][c]
        assert s['trials'] == TRIALS and s['episodes'] == EPISODES
        early = returns[:, :2].mean(axis=1)
        assert s['early_return']['mean'] == pytest.approx(float(early.mean()))
        assert s['final_death_rate']['mean'] == pytest.approx(float(died[:, -2:].mean()))
        assert ('final_vs_q' in s) == (c != 'q')
    assert {cl['key'] for cl in summary['claims']} == {c.key for c in mario_drrl.CLAIMS}
    assert all(isinstance(cl['holds'], bool) for cl in summary['claims'])


@needs_emulator
def test_a_second_run_runs_nothing_again(run: tuple[Path, dict[str, Any]]) -> None:
    out, summary = run
    before = {c: (out / f'{c}.json').read_bytes() for c in CONDITIONS}
    assert mario_drrl.main([*ARGS, '--out', str(out)]) == 0
    assert {c: (out / f'{c}.json').read_bytes() for c in CONDITIONS} == before
    again = json.loads((out / 'summary.json').read_text(encoding='utf-8'))
    assert again['conditions'] == summary['conditions']
    # Other settings are another run: its conditions are not taken from these files.
    other = mario_drrl.Fig43Config(conditions=CONDITIONS, trials=TRIALS, episodes=EPISODES + 2,
                                   window=2, max_episode_steps=CAP, demo_states=200, seed=5)
    assert other.run_hash() != json.loads(before['q'])['run_hash']
    assert mario_drrl._load(out / 'q.json', other.run_hash()) is None


@pytest.mark.parametrize(('args', 'match'), [
    (['--conditions', 'q,d11'], "condition must be 'q' or 'd1'"),
    (['--conditions', 'q,q'], 'conditions must not repeat'),
    (['--episodes', '10', '--window', '6'], 'window = 6 must be at most half'),
    (['--trials', '9'], 'trials'),
])
def test_bad_settings_are_refused_by_name(args: list[str], match: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert mario_drrl.main(args) == 2
    assert match in capsys.readouterr().err
    with pytest.raises(ConfigError):
        mario_drrl.Fig43Config(conditions=('q', 'x1'))


class _ScriptedMario:
    """Two copies whose x, events and episode ends follow a script (no emulator)."""

    def __init__(self) -> None:
        self.num_envs = 2
        self.spec = None
        self.max_episode_steps = 10
        self.x_pos = np.zeros(2, dtype=np.int64)
        self.last_events = np.zeros((2, len(m.EVENT_NAMES)), dtype=np.int64)
        self.next_events: list[tuple[int, str]] = []  # (copy, event) of the next step

    def reset(self, seed: int | None = None) -> np.ndarray:
        self.x_pos[:] = (40, 40)
        return np.zeros((2, m.N_FEATURES))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, ...]:
        self.x_pos += (10, -5)
        self.last_events[:] = 0
        for copy, name in self.next_events:
            self.last_events[copy, m.EVENT_NAMES.index(name)] = 1
        self.next_events = []
        return np.zeros((2, m.N_FEATURES)), np.zeros(2), np.zeros(2, bool), np.zeros(2, bool)

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        self.x_pos[np.flatnonzero(mask)] = 40
        self.last_events[np.flatnonzero(mask)] = 0
        return np.zeros((2, m.N_FEATURES))


def test_the_tracker_keeps_each_episodes_furthest_x_deaths_and_finishes() -> None:
    env = _ScriptedMario()
    t = mario_drrl.EpisodeTracker(env)  # type: ignore[arg-type]
    t.reset(seed=0)
    for _ in range(3):
        t.step(np.zeros(2, dtype=np.int64))
    env.x_pos[1] = 10
    env.next_events = [(1, 'died')]
    t.step(np.zeros(2, dtype=np.int64))  # copy 1 dies on this step, copy 0 moves on
    t.reset_where(np.array([False, True]))
    env.next_events = [(0, 'finished')]
    t.step(np.zeros(2, dtype=np.int64))
    t.reset_where(np.array([True, True]))
    a = t.arrays(1)
    assert a['max_x'].tolist() == [[40 + 50], [40]]  # copy 1 went left: its start is furthest
    assert a['died'].tolist() == [[False], [True]]
    assert a['finished'].tolist() == [[True], [False]]
    assert t.episodes[1][1] == (40, False, False)  # the episode after the death: fresh
    with pytest.raises(Exception, match='fewer than 3 episodes'):
        t.arrays(3)
