"""The learner node's greedy evaluations (eval.*) and checkpoint_every, against the real
simulator node on the code's task."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from idrrl_learner import node as learner_node
from idrrl_learner.checkpoint import load_agent
from idrrl_learner.episode_log import read_episodes
from idrrl_learner.evaluate import read_evaluations
from idrrl_learner.online import OnlineLearner
from idrrl_learner.run_directory import RunDirectory


def learner_parameters(runs_root: Path, run_id: str, **extra: Any) -> list[Parameter]:
    # Small tables: each checkpoint a few MB instead of the code task's hundreds.
    values: dict[str, Any] = {'runs_root': str(runs_root), 'run_id': run_id, 'seed': 3,
                              'q.tiles.memory_size': 4096}
    values.update(extra)
    return [Parameter(k, value=v) for k, v in values.items()]


def _run(ctx: Any, tmp_path: Path, run_id: str, **extra: Any) -> learner_node.LearnerNode:
    from arm_sim.node import ArmSimNode

    executor = SingleThreadedExecutor(context=ctx)
    sim = ArmSimNode(context=ctx, parameter_overrides=[
        Parameter('task', value='code'), Parameter('seed', value=2),
        Parameter('max_episode_steps', value=30), Parameter('lockstep_republish_s', value=0.2)])
    params = learner_parameters(tmp_path, run_id, task='code', algo='q', **extra)
    node = learner_node.LearnerNode(context=ctx, parameter_overrides=params)
    executor.add_node(sim)
    executor.add_node(node)
    try:
        executor.spin_until_future_complete(node.done, timeout_sec=60.0)
        assert node.done.done(), f'not done: drops {dict(node.drops)}'
    finally:
        node.destroy_node()
        sim.destroy_node()
        executor.shutdown()
    return node


def _evaluations(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_evaluations_every_n_episodes_and_a_stop_when_every_start_balances(
        context: Any, tmp_path: Path) -> None:
    # A limit nothing reaches (the no-op is not yet learned: some start falls within 30 s)
    # first: evaluations after episodes 2 and 4, the run ends at max_episodes.
    _run(context, tmp_path, 'e1', max_episodes=4, **{'eval.every': 2, 'eval.limit_s': 30.0})
    run = RunDirectory.of(tmp_path, 'e1')
    rows = _evaluations(run.path / 'evaluations.csv')
    assert [int(r['episode']) for r in rows] == [2] * 5 + [4] * 5
    assert [r['start'] for r in rows[:5]] == ['centre', '(-0.04, -0.04)', '(-0.04, +0.04)',
                                            '(+0.04, -0.04)', '(+0.04, +0.04)']
    ev = read_evaluations(run.path / 'evaluations.csv')
    assert ev['seconds'].shape == (2, 5)
    assert ((ev['seconds'] > 0) & (ev['seconds'] <= 30.0)).all()
    # idrrl-evaluate on the run: its checkpoint's balance times and the learning curve.
    from idrrl_learner import evaluate
    assert evaluate.main([str(run.path), '--curve', '--limit-s', '30']) == 0
    png = run.path / 'learning.png'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000
    # Every start of the code task is an equilibrium and a ball needs ~0.8 s to roll off even
    # under a joint pushed for ever: every greedy policy balances 0.3 s, so the first
    # evaluation stops the run.
    _run(context, tmp_path, 'e2', max_episodes=50,
         **{'eval.every': 3, 'eval.limit_s': 0.3, 'eval.stop_when_balanced': True})
    run = RunDirectory.of(tmp_path, 'e2')
    rows = _evaluations(run.path / 'evaluations.csv')
    assert {int(r['episode']) for r in rows} == {3}
    assert all(r['reached_limit'] == '1' and float(r['seconds']) == 0.3 for r in rows)
    assert len(read_episodes(run.episodes_csv)) == 3
    # The evaluated policy is the checkpoint on disk.
    assert json.loads(run.sidecar.read_text())['episodes_done'] == 3
    assert load_agent(run.checkpoint).kind == 'q'


def test_a_run_gives_up_when_evaluations_stop_raising_the_balanced_starts(
        context: Any, tmp_path: Path) -> None:
    from idrrl_learner.evaluate import evaluations_without_progress

    node = _run(context, tmp_path, 'g1', max_episodes=60,
                **{'eval.every': 1, 'eval.limit_s': 30.0, 'eval.give_up_after': 2})
    run = RunDirectory.of(tmp_path, 'g1')
    counts = read_evaluations(run.path / 'evaluations.csv')['reached'].sum(axis=1).tolist()
    # It ended at the first evaluation that made 2 without a new best (and not all 5), long
    # before max_episodes; no earlier evaluation met that condition.
    assert node._finished and len(counts) < 60
    assert len(read_episodes(run.episodes_csv)) == len(counts)
    assert evaluations_without_progress(counts) == 2 and counts[-1] < 5
    for k in range(1, len(counts)):
        assert evaluations_without_progress(counts[:k]) < 2 or counts[k - 1] == 5, counts


@pytest.mark.parametrize(('counts', 'stalled'), [
    ([], 0), ([3], 0), ([3, 3], 1), ([3, 4, 4, 4], 2), ([5, 4], 1), ([1, 2, 3], 0)])
def test_evaluations_without_progress_count_since_the_best_was_first_reached(
        counts: list[int], stalled: int) -> None:
    from idrrl_learner.evaluate import evaluations_without_progress

    assert evaluations_without_progress(counts) == stalled


def test_checkpoint_every_saves_every_nth_episode_and_at_shutdown(
        context: Any, tmp_path: Path) -> None:
    _run(context, tmp_path, 'c1', max_episodes=5, checkpoint_every=2, keep_checkpoints='all')
    run = RunDirectory.of(tmp_path, 'c1')
    kept = sorted(int(p.stem) for p in run.checkpoints_dir.glob('*.npz'))
    assert kept == [0, 2, 4, 5]   # the new run's, every 2nd, and the final one at shutdown
    assert len(read_episodes(run.episodes_csv)) == 5
    resumed = OnlineLearner.resume(run)
    assert resumed.episodes_done == 5
    resumed.close()


@pytest.mark.parametrize(('extra', 'match'), [
    ({'checkpoint_every': 0}, r'checkpoint_every = 0 is invalid'),
    ({'checkpoint_min_interval_s': -1.0}, r'checkpoint_min_interval_s = -1.0 is invalid'),
    ({'checkpoint_min_interval_s': float('nan')}, r'checkpoint_min_interval_s = nan is invalid'),
    ({'state_source': 'bags'}, r"state_source = 'bags' is invalid: expected one of"),
    ({'eval.every': -1}, r'eval.every = -1 is invalid'),
    ({'eval.every': 2, 'eval.limit_s': 0.0}, r'eval.limit_s = 0.0 is invalid'),
    ({'eval.stop_when_balanced': True}, r'eval.stop_when_balanced needs eval.every'),
    ({'eval.give_up_after': 2}, r'eval.give_up_after needs eval.every'),
    ({'eval.every': 2, 'eval.give_up_after': -1}, r'eval.give_up_after = -1 is invalid'),
])
def test_bad_evaluation_settings_are_refused_by_name(context: Any, tmp_path: Path,
                                                     extra: dict[str, Any], match: str) -> None:
    params = learner_parameters(tmp_path, 'bad', task='code', algo='q', **extra)
    with pytest.raises(learner_node.ConfigError, match=match):
        learner_node.LearnerNode(context=context, parameter_overrides=params)


def test_a_learner_with_speed_estimates_learns_and_is_evaluated_on_fourteen_variables(
        context: Any, tmp_path: Path) -> None:
    widths = ','.join(['0.025'] * 5 + ['0.03125'] * 4 + ['0.0125'] * 5)
    _run(context, tmp_path, 's1', max_episodes=4, speed_estimates=True,
         **{'q.tiles.widths': widths, 'q.tiles.n_tilings': 8, 'eval.every': 2,
            'eval.limit_s': 5.0})
    run = RunDirectory.of(tmp_path, 's1')
    agent = load_agent(run.checkpoint)
    assert agent.spec.n_states == 14
    assert json.loads(run.sidecar.read_text())['config']['speed_estimates'] is True
    ev = read_evaluations(run.path / 'evaluations.csv')
    assert ev['seconds'].shape == (2, 5) and (ev['seconds'] > 0).all()
