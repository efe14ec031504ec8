"""A condition stopped part-way goes on from its last snapshot and ends bit for bit as the
uninterrupted run (experiments/snapshots.py, runner.TrainState)."""

from __future__ import annotations

import dataclasses
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from idrrl_learner.agents import QLearningAgent
from idrrl_learner.config import QLearningConfig, TileCodingConfig
from idrrl_learner.domains import make_vector_env
from idrrl_learner.experiments import checkpoints, execute, snapshots
from idrrl_learner.experiments.execute import RunSettings, run_condition, run_experiment
from idrrl_learner.experiments.registry import EXPERIMENTS, for_reading
from idrrl_learner.runner import TrainingLog, train

FIELDS = ('returns', 'lengths', 'reached', 'dims', 'unchanged')


def _small(name: str, reading: str, **kw: Any) -> Any:
    """An experiment of the registry, made small enough to run in seconds."""
    exp = for_reading(EXPERIMENTS[name], reading)
    tiles = dataclasses.replace(exp.q.tiles, memory_size=min(exp.q.tiles.memory_size, 2**12))
    return dataclasses.replace(exp, q=dataclasses.replace(exp.q, tiles=tiles), **kw)


def _settings(out: Path, **kw: Any) -> RunSettings:
    base = {'runs': 2, 'episodes': 6, 'seed': 5, 'out': out, 'quick': True,
            'snapshot_minutes': 0.0}
    return RunSettings(**{**base, **kw})


def _assert_same(got: TrainingLog, want: TrainingLog) -> None:
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
    for f in ('greedy', 'greedy_after', 'visits', 'new_states'):
        if hasattr(want, f) and getattr(want, f) is not None:
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
    assert got.collisions == want.collisions


def _stop_after_snapshot(monkeypatch: pytest.MonkeyPatch, at_call: int | None) -> list[int]:
    """Snapshots count the steps, keep the state at the ``at_call``-th and the run then
    'dies' (None: only count)."""
    calls = [0]

    def keep_then_die(self: snapshots.Snapshots, state: Any, **context: Any) -> None:
        calls[0] += 1
        if calls[0] == at_call:
            self.save(state, **context)
            raise KeyboardInterrupt

    monkeypatch.setattr(snapshots.Snapshots, '__call__', keep_then_die)
    return calls


CASES = [
    # The code reading's 6-link swimmer: IDRRL's 14 levels, visit counts, collision probe.
    ('fig4.10', 'code', 'IDRRL', {'max_episode_steps': 60}, 200),
    # The text reading's Mountain Car: IDRRL climbing from d = 1 with R_max.
    ('main', 'text', 'IDRRL', {'max_episode_steps': 150}, 500),
    # The code's arm with greedy evaluations between blocks of 2 episodes (stopped in the
    # second block).
    ('fig4.11', 'code', 'Q-learning', {'max_episode_steps': 40, 'eval_every': 2}, 120),
]


@pytest.mark.parametrize(('name', 'reading', 'label', 'edits', 'at_call'), CASES,
                         ids=[f'{c[0]}-{c[1]}-{c[2]}' for c in CASES])
def test_a_resumed_condition_ends_as_the_uninterrupted_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, reading: str, label: str,
        edits: dict[str, Any], at_call: int) -> None:
    exp = _small(name, reading, **edits)
    cond = next(c for c in exp.conditions if c.label == label)
    steps = _stop_after_snapshot(monkeypatch, None)
    want, _ = run_condition(exp, cond, _settings(tmp_path / 'full', snapshot_minutes=60.0),
                            show_progress=False)
    monkeypatch.undo()
    assert steps[0] > at_call

    out = tmp_path / 'part'
    calls = _stop_after_snapshot(monkeypatch, at_call)
    with pytest.raises(KeyboardInterrupt):
        run_condition(exp, cond, _settings(out, snapshot_minutes=60.0), show_progress=False)
    assert calls[0] == at_call
    snap = snapshots.path_for(checkpoints.path_for(_settings(out), exp.conditions.index(cond),
                                                   cond))
    assert snap.is_file()
    kept = pickle.loads(snap.read_bytes())
    assert 0 < kept['train'].finished_episodes < 2 * 6 or kept['context'].get('blocks')

    monkeypatch.undo()

    def no_new_agent(*args: Any, **kw: Any) -> None:
        raise AssertionError('a resumed condition builds no new agent')

    monkeypatch.setattr(execute, 'build_agent', no_new_agent)
    rest = _stop_after_snapshot(monkeypatch, None)
    got, seconds = run_condition(exp, cond, _settings(out, snapshot_minutes=60.0, resume=True),
                                 show_progress=False)
    assert rest[0] == steps[0] - at_call  # it went on from the step it was kept at
    assert seconds >= kept['seconds'] > 0
    _assert_same(got, want)


def test_the_snapshot_goes_once_the_condition_is_saved_and_the_summary_is_the_same(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    exp = _small('main', 'text', max_episode_steps=150)
    run_experiment(exp, _settings(tmp_path / 'full'))
    out = tmp_path / 'part'
    _stop_after_snapshot(monkeypatch, 300)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(exp, _settings(out, snapshot_minutes=60.0))
    conds = out / 'conditions'
    assert [p.suffix for p in conds.iterdir()] == ['.snapshot']
    monkeypatch.undo()
    run_experiment(exp, _settings(out, resume=True, snapshot_minutes=60.0))
    assert sorted(p.suffix for p in conds.iterdir()) == ['.npz'] * len(exp.conditions)
    want = execute.load_logs(tmp_path / 'full' / 'runs.npz')
    got = execute.load_logs(out / 'runs.npz')
    for label in want:
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(got[label], f), getattr(want[label], f))


def test_a_snapshot_of_other_settings_or_a_damaged_one_is_refused_by_name(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    exp = _small('main', 'text', max_episode_steps=150)
    cond = exp.conditions[0]
    _stop_after_snapshot(monkeypatch, 100)
    with pytest.raises(KeyboardInterrupt):
        run_condition(exp, cond, _settings(tmp_path, snapshot_minutes=60.0),
                      show_progress=False)
    monkeypatch.undo()
    snap = next((tmp_path / 'conditions').glob('*.snapshot'))
    with pytest.raises(snapshots.SnapshotError,
                       match=r"other settings \(episodes: saved '6', now '7'\)"):
        run_condition(exp, cond, _settings(tmp_path, episodes=7, resume=True),
                      show_progress=False)
    assert snap.is_file()  # refused, not replaced
    snap.write_bytes(snap.read_bytes()[:1000])
    with pytest.raises(snapshots.SnapshotError, match=f'{snap.name}: not a readable snapshot'):
        run_condition(exp, cond, _settings(tmp_path, resume=True), show_progress=False)


def test_snapshots_are_kept_on_time_not_on_every_step(tmp_path: Path) -> None:
    exp = _small('main', 'text', max_episode_steps=150)
    snap_path = tmp_path / 'x.snapshot'
    snaps = snapshots.Snapshots(snap_path, {}, 3600.0, {})
    agent = QLearningAgent(make_vector_env('mc3d', 2).spec, exp.q, 2, 0)
    venv = make_vector_env('mc3d', 2, max_episode_steps=150)
    train(agent, venv, 2, seed=0, snapshot=snaps)
    assert snaps.written == 0 and not snap_path.exists()
    snaps.every_s = 1e-9
    snaps._next = 0.0
    train(agent, venv, 1, seed=0, snapshot=snaps)
    assert snaps.written > 0 and snap_path.is_file()
    with pytest.raises(snapshots.SnapshotError, match='interval 0'):
        snapshots.Snapshots(snap_path, {}, 0.0, {})


def test_train_resumes_eligibility_traces_and_shaping_mid_episode() -> None:
    """Q(lambda) on the code's maze: the traces alive at the stop come back with the agent."""
    cfg = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1, traces='replacing',
                          tiles=TileCodingConfig(n_tilings=8, intervals=6, memory_size=2**14))

    def shaping(s: np.ndarray, a: np.ndarray, r: np.ndarray, s2: np.ndarray) -> np.ndarray:
        return r - 0.1 * s2[:, 0]

    def fresh() -> tuple[QLearningAgent, Any]:
        venv = make_vector_env('maze-code', 3, max_episode_steps=80)
        return QLearningAgent(venv.spec, cfg, 3, 1), venv

    agent, venv = fresh()
    want = train(agent, venv, 4, seed=2, shaping=shaping)

    agent, venv = fresh()
    kept: list[bytes] = []

    def keep(state: Any) -> None:
        # Kept mid-episode, with traces alive.
        if not kept and state.finished_episodes >= 3 and np.any(agent.traces.count > 0):
            kept.append(pickle.dumps((agent, venv, state)))
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(agent, venv, 4, seed=2, shaping=shaping, snapshot=keep)
    agent2, venv2, state = pickle.loads(kept[0])
    got = train(agent2, venv2, 4, seed=999, shaping=shaping, resume=state)
    for f in (*FIELDS, 'shaped_returns'):
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
    with pytest.raises(Exception, match='made with shaping, and none is given'):
        train(*pickle.loads(kept[0])[:2], 4, seed=0, resume=pickle.loads(kept[0])[2])
