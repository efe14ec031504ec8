"""Progress of long jobs: each condition's episodes show while it runs, also in worker
processes (experiments/backends.py: QueueProgress -> ProgressBoard)."""

from __future__ import annotations

import dataclasses
import multiprocessing
import queue as queue_mod
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from idrrl_learner.experiments.backends import ProgressBoard, QueueProgress
from idrrl_learner.experiments.execute import RunSettings, run_experiment
from idrrl_learner.experiments.registry import EXPERIMENTS


def test_queue_progress_batches_and_flushes_everything() -> None:
    q: queue_mod.Queue = queue_mod.Queue()
    prog = QueueProgress(q, 3, interval_s=3600.0)
    prog(1)           # the first call sends (nothing sent yet)
    for _ in range(99):
        prog(1)       # within the interval: held back
    assert q.qsize() == 1
    prog.flush()
    items = [q.get() for _ in range(q.qsize())]
    assert items == [(3, 1), (3, 99)]


def _worker(q: object, index: int, n: int) -> int:
    prog = QueueProgress(q, index, interval_s=0.0)
    for _ in range(n):
        prog(2)
    prog.flush()
    return n


def test_the_board_counts_what_worker_processes_report() -> None:
    exp = EXPERIMENTS['main']
    tasks = [(exp, c, RunSettings(runs=2, episodes=50, seed=0, out=Path('.'), quick=True))
             for c in exp.conditions]
    with multiprocessing.Manager() as manager:
        q = manager.Queue()
        board = ProgressBoard(tasks, q, show=False)
        with ProcessPoolExecutor(max_workers=2) as pool:
            futs = [pool.submit(_worker, q, i, 20 + i) for i in range(len(tasks))]
            assert [f.result() for f in futs] == [20 + i for i in range(len(tasks))]
        board.close()
    assert board.counts == [2 * (20 + i) for i in range(len(tasks))]


def test_jobs_above_one_show_a_line_per_condition(tmp_path: Path, capsys: object) -> None:
    # 100-step episodes, not the job's 1,000: the progress lines, not the learning, are checked.
    exp = dataclasses.replace(EXPERIMENTS['main'], max_episode_steps=100)
    settings = RunSettings(runs=2, episodes=3, seed=0, out=tmp_path / 'o', quick=True, jobs=2,
                           snapshot_minutes=0.0)
    run_experiment(exp, settings)
    err = capsys.readouterr().err  # type: ignore[attr-defined]
    for cond in exp.conditions:
        assert f'main {cond.label}' in err   # its progress line
        assert f'{cond.label} finished in' in err


def test_curves_grow_as_conditions_finish_and_within_a_condition(
        tmp_path: Path, monkeypatch: object) -> None:
    import csv

    import numpy as np
    import pytest

    from idrrl_learner.experiments import execute
    from idrrl_learner.runner import TrainState

    # 100-step episodes: the curve's rows, not the learning, are checked.
    exp = dataclasses.replace(EXPERIMENTS['main'], max_episode_steps=100)
    real = execute.run_condition
    calls: list[str] = []

    def dies_on_the_second(e, cond, s, show_progress=True, progress=None):  # type: ignore[no-untyped-def]
        calls.append(cond.label)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(e, cond, s, show_progress, progress)

    monkeypatch.setattr(execute, 'run_condition', dies_on_the_second)  # type: ignore[attr-defined]
    out = tmp_path / 'o'
    settings = RunSettings(runs=2, episodes=3, seed=0, out=out, quick=True,
                           snapshot_minutes=0.0)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(exp, settings)
    with (out / 'curves.csv').open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r['condition'] for r in rows} == {exp.conditions[0].label} and len(rows) == 3

    # Within a condition: episodes averaged over the runs that finished them.
    log = execute.TrainingLog(np.array([[-5.0, -6.0, 0.0], [-7.0, 0.0, 0.0]]),
                              np.array([[5, 6, 0], [7, 0, 0]]), np.zeros((2, 3), dtype=bool),
                              np.ones((2, 3), dtype=np.int64), np.zeros((2, 3)))
    state = TrainState(3, log, np.array([2, 1]), np.zeros(2), np.zeros(2),
                       np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64),
                       np.zeros(2, dtype=np.int64), np.zeros((2, 4)), None, np.zeros((2, 5)))
    live = execute.LiveCurve(tmp_path / 'c.live.csv', 'IDRRL', every_s=3600.0)
    live(state)
    assert live.written == 0
    live.write(state)
    with (tmp_path / 'c.live.csv').open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r['episode'], r['runs'], float(r['return_mean'])) for r in rows] == [
        ('0', '2', -6.0), ('1', '1', -6.0)]


def test_tensorboard_gets_each_conditions_curve(tmp_path: Path) -> None:
    import numpy as np
    import pytest

    pytest.importorskip('tensorboard')
    import dataclasses

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from idrrl_learner.experiments.execute import load_logs

    exp = dataclasses.replace(EXPERIMENTS['main'], max_episode_steps=100)
    settings = RunSettings(runs=2, episodes=3, seed=0, out=tmp_path / 'o', quick=True,
                           snapshot_minutes=0.0, tensorboard=tmp_path / 'tb')
    run_experiment(exp, settings)
    logs = load_logs(tmp_path / 'o' / 'runs.npz')
    for cond in exp.conditions:
        acc = EventAccumulator(str(tmp_path / 'tb' / 'main' / cond.label.replace(' ', '-')))
        acc.Reload()
        events = acc.Scalars('return/mean')
        assert [e.step for e in events] == [0, 1, 2]
        np.testing.assert_allclose([e.value for e in events],
                                   logs[cond.label].returns.mean(axis=0), rtol=1e-6)
