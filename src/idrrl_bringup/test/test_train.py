"""idrrl-train: attempts with the next seed until a run's greedy policy balances every start."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from idrrl_bringup import train
from idrrl_learner.evaluate import EVALUATIONS_HEADER

PARAMS = """\
learner:
  ros__parameters:
    runs_root: runs
    eval.every: 250
    eval.limit_s: 60.0
    eval.stop_when_balanced: true
    eval.give_up_after: 2
"""
STARTS = ('centre', 'a', 'b', 'c', 'd')


def _write_evaluations(run_dir: Path, counts: list[int]) -> None:
    """An evaluations.csv whose k-th evaluation balances the first counts[k] starts."""
    run_dir.mkdir(parents=True)
    lines = [','.join(EVALUATIONS_HEADER)]
    for k, n in enumerate(counts):
        for j, name in enumerate(STARTS):
            ok = j < n
            lines.append(f'{250 * (k + 1)},14,{name},0,0,{60.0 if ok else 2.2},{int(ok)}')
    (run_dir / 'evaluations.csv').write_text('\n'.join(lines) + '\n')


class FakeGraph:
    """Stands in for idrrl-bringup: each call 'runs' the next scripted evaluations."""

    def __init__(self, runs_root: Path, scripts: list[list[int]], status: int = 0,
                 ended: str = 'completed') -> None:
        self.runs_root, self.scripts, self.status = runs_root, list(scripts), status
        self.ended = ended
        self.calls: list[list[str]] = []
        self.evaluated: list[list[str]] = []

    def bringup(self, argv: list[str]) -> tuple[int, str]:
        self.calls.append(argv)
        run_id = argv[argv.index('--run-id') + 1]
        _write_evaluations(self.runs_root / run_id, self.scripts.pop(0))
        return self.status, self.ended

    def evaluate(self, argv: list[str]) -> int:
        self.evaluated.append(argv)
        return 0


def _train(tmp_path: Path, graph: FakeGraph, *extra: str) -> int:
    params = tmp_path / 'train.yaml'
    params.write_text(PARAMS)
    return train.main(['--params', str(params), '--run-id', 't', '--runs-root',
                       str(graph.runs_root), *extra],
                      run_bringup=graph.bringup, run_evaluate=graph.evaluate)


def test_a_stalled_seed_is_followed_by_the_next_until_one_balances(tmp_path: Path) -> None:
    graph = FakeGraph(tmp_path / 'runs', [[4, 4, 4], [5]])
    assert _train(tmp_path, graph, '--seed', '3') == train.EXIT_OK
    seeds = [c[c.index('--seed') + 1] for c in graph.calls]
    assert seeds == ['3', '4']
    assert [c[c.index('--run-id') + 1] for c in graph.calls] == ['t-seed3', 't-seed4']
    assert graph.evaluated == [[str(tmp_path / 'runs' / 't-seed4'), '--curve',
                                '--limit-s', '60']]
    doc = json.loads((tmp_path / 'runs' / 't.train.json').read_text())
    assert doc['balancing_run'] == str(tmp_path / 'runs' / 't-seed4')
    assert [(a['seed'], a['balanced_starts'], a['best_balanced'], a['last_episode'],
             a['balances']) for a in doc['attempts']] == [(3, 4, 4, 750, False),
                                                          (4, 5, 5, 250, True)]


def test_no_balancing_attempt_exits_3_and_names_the_best(tmp_path: Path,
                                                         capsys: Any) -> None:
    graph = FakeGraph(tmp_path / 'runs', [[2, 2, 2], [3, 4, 4, 4]])
    assert _train(tmp_path, graph, '--attempts', '2') == train.EXIT_NOT_BALANCED
    assert graph.evaluated == []
    out = capsys.readouterr().out
    assert 'no attempt balanced every start' in out and 't-seed1' in out and '4 of 5' in out
    doc = json.loads((tmp_path / 'runs' / 't.train.json').read_text())
    assert doc['balancing_run'] is None and len(doc['attempts']) == 2


def test_an_interrupted_run_starts_no_further_seed(tmp_path: Path) -> None:
    graph = FakeGraph(tmp_path / 'runs', [[4], [5]], ended='interrupted')
    assert _train(tmp_path, graph) == train.EXIT_INTERRUPTED
    assert len(graph.calls) == 1 and graph.evaluated == []
    doc = json.loads((tmp_path / 'runs' / 't.train.json').read_text())
    assert [a['balanced_starts'] for a in doc['attempts']] == [4]


def test_a_failed_run_stops_the_training(tmp_path: Path) -> None:
    graph = FakeGraph(tmp_path / 'runs', [[5]], status=1)
    assert _train(tmp_path, graph) == train.EXIT_FAILED
    assert len(graph.calls) == 1 and graph.evaluated == []


@pytest.mark.parametrize(('text', 'match'), [
    (PARAMS.replace('eval.every: 250', 'eval.every: 0'), 'eval.every is 0'),
    (PARAMS.replace('eval.stop_when_balanced: true', 'eval.stop_when_balanced: false'),
     'stop_when_balanced must be true'),
])
def test_a_params_file_without_evaluations_is_refused(tmp_path: Path, capsys: Any, text: str,
                                                      match: str) -> None:
    params = tmp_path / 'p.yaml'
    params.write_text(text)
    graph = FakeGraph(tmp_path / 'runs', [])
    assert train.main(['--params', str(params), '--run-id', 't'],
                      run_bringup=graph.bringup) == train.EXIT_BAD_INPUT
    assert match in capsys.readouterr().err and graph.calls == []


@pytest.mark.parametrize(('flags', 'match'), [
    (['--attempts', '0'], '--attempts 0 is invalid'), (['--seed', '-2'], '--seed -2 is invalid'),
    (['--run-id', 'a/b'], 'run id'),
])
def test_bad_options_are_refused(tmp_path: Path, capsys: Any, flags: list[str],
                                 match: str) -> None:
    params = tmp_path / 'p.yaml'
    params.write_text(PARAMS)
    argv = ['--params', str(params), '--run-id', 't']
    if '--run-id' in flags:
        argv = ['--params', str(params)]
    assert train.main([*argv, *flags], run_bringup=FakeGraph(tmp_path, []).bringup) == 2
    assert match in capsys.readouterr().err
