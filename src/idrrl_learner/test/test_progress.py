"""Progress of long jobs: each condition's episodes show while it runs, also in worker
processes (experiments/backends.py: QueueProgress -> ProgressBoard)."""

from __future__ import annotations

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
    exp = EXPERIMENTS['main']
    settings = RunSettings(runs=2, episodes=3, seed=0, out=tmp_path / 'o', quick=True, jobs=2,
                           snapshot_minutes=0.0)
    run_experiment(exp, settings)
    err = capsys.readouterr().err  # type: ignore[attr-defined]
    for cond in exp.conditions:
        assert f'main {cond.label}' in err   # its progress line
        assert f'{cond.label} finished in' in err
