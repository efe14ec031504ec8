"""``idrrl-train``: train the arm through the live graph until its greedy policy balances the
ball from every start of the task's fixed set, restarting with the next seed when a run stalls.

Each attempt is one ``idrrl-bringup`` run of the parameters file (``make train`` uses
``config/train-arm.yaml``) with its own run directory, ``<runs_root>/<ID>-seed<K>``, and its own
seed for the simulator and the learner. The learner evaluates its greedy policy every
``eval.every`` episodes (``evaluations.csv``) and ends the run at the first evaluation in which
every start balances (``eval.stop_when_balanced``), when ``eval.give_up_after`` evaluations in
a row have not raised the number of starts that balance, or at ``max_episodes``. A run that
ended without balancing every start is followed by the next seed, up to ``--attempts``.

Why restarts: with the code's task and the Q-learner of ``train-arm.yaml``, 7 of 10 seeds in
process balance every start at their first evaluation (250 episodes); the other 3 lock into a
push at one or two corner starts and keep it (no run recovered in the 1,250 episodes after;
docs/reproduction.md). A fresh seed is the cheaper cure: 1 - 0.3^k of the runs succeed within
k attempts.

The outcome of every attempt, and which run holds the policy that balances, is written to
``<runs_root>/<ID>.train.json``; ``idrrl-evaluate --curve`` runs on that run at the end.

Exit status: 0 a run balances every start; 3 no attempt did; 1 a run or the evaluation failed;
2 bad options (or a run directory that exists already); 130 interrupted (Ctrl-C: the run
stops cleanly and no further seed starts).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from idrrl_common.cli import ArgumentParser
from idrrl_learner.errors import IdrrlError

PROG = 'idrrl-train'
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_NOT_BALANCED = 3
EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class Attempt:
    """One run of the graph and what its evaluations showed."""

    seed: int
    run_id: str
    run_dir: str
    exit_status: int
    evaluations: int            # rows of evaluations.csv (one per evaluation)
    last_episode: int           # episodes learned at the last evaluation
    balanced_starts: int        # at the last evaluation
    starts: int
    best_balanced: int          # at any evaluation

    @property
    def balances(self) -> bool:
        return self.starts > 0 and self.balanced_starts == self.starts


def outcome(run_dir: Path, seed: int, exit_status: int) -> Attempt:
    """What the run's ``evaluations.csv`` says (no evaluations: nothing balanced)."""
    from idrrl_learner.evaluate import read_evaluations

    path = run_dir / 'evaluations.csv'
    if exit_status != 0 or not path.is_file() or path.stat().st_size == 0:
        return Attempt(seed, run_dir.name, str(run_dir), exit_status, 0, 0, 0, 0, 0)
    ev = read_evaluations(path)
    counts = ev['reached'].sum(axis=1)
    return Attempt(seed, run_dir.name, str(run_dir), exit_status, len(counts),
                   int(ev['episode'][-1]), int(counts[-1]), int(ev['reached'].shape[1]),
                   int(counts.max()))


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='Train the arm through the ROS graph (idrrl-bringup) until the greedy '
                    'policy balances the ball from every start; a run that stalls is '
                    'followed by one with the next seed.',
        epilog='exit status: 0 a run balances every start; 3 no attempt did; 1 a run or the '
               'evaluation failed; 2 bad options.\n'
               'example: idrrl-train --params src/idrrl_bringup/config/train-arm.yaml '
               '--run-id train  ->  runs/train-seed0/, runs/train.train.json')
    p.add_argument('--params', type=Path, required=True, metavar='FILE',
                   help='the bringup parameters file; its learner section must set eval.every '
                        'and eval.stop_when_balanced (config/train-arm.yaml does)')
    p.add_argument('--run-id', required=True, metavar='ID',
                   help='attempt k runs as <ID>-seed<seed + k>; the summary is <ID>.train.json')
    p.add_argument('--seed', type=int, default=0, metavar='N', help='first seed (default 0)')
    p.add_argument('--attempts', type=int, default=4, metavar='K',
                   help='seeds to try at most (default 4)')
    from idrrl_bringup.cli import add_output_options

    add_output_options(p)  # the same options as idrrl-bringup's, passed on to it
    return p


def _check_params(path: Path) -> tuple[Path, float]:
    """The runs root the file names and its eval.limit_s; errors name what is missing."""
    from idrrl_bringup.nodes import LEARNER
    from idrrl_bringup.params_check import load_params

    params = load_params(path)
    every = params.value(LEARNER, 'eval.every')
    if not isinstance(every, int) or isinstance(every, bool) or every <= 0:
        msg = (f'{path}: learner eval.every is {every!r}: idrrl-train needs evaluations '
               '(eval.every > 0) to know when a policy balances')
        raise IdrrlError(msg)
    if params.value(LEARNER, 'eval.stop_when_balanced') is not True:
        msg = (f'{path}: learner eval.stop_when_balanced must be true (a run that balances '
               'ends there and is kept)')
        raise IdrrlError(msg)
    limit = params.value(LEARNER, 'eval.limit_s')
    runs = params.value(LEARNER, 'runs_root')
    return Path(runs if isinstance(runs, str) and runs else 'runs'), float(
        limit if isinstance(limit, int | float) and not isinstance(limit, bool) else 60.0)


def _bringup(argv: list[str]) -> tuple[int, str]:
    from idrrl_bringup import cli

    outcome: list[str] = []
    status = cli.main(argv, outcome=outcome)
    return status, (outcome[0] if outcome else 'not started')


def main(argv: Sequence[str] | None = None, *,
         run_bringup: Callable[[list[str]], tuple[int, str]] | None = None,
         run_evaluate: Callable[[list[str]], int] | None = None) -> int:
    """Console-script entry point. ``run_bringup`` (exit status and how the run ended, as
    idrrl-bringup reports it) and ``run_evaluate`` default to the ``idrrl-bringup`` and
    ``idrrl-evaluate`` entry points, called in this process."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.attempts < 1:
        print(f'{PROG}: error: --attempts {args.attempts} is invalid: expected >= 1',
              file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.seed < 0:
        print(f'{PROG}: error: --seed {args.seed} is invalid: expected >= 0', file=sys.stderr)
        return EXIT_BAD_INPUT
    from idrrl_bringup.nodes import EXIT_CANNOT_START
    from idrrl_bringup.plan import check_run_id
    from idrrl_learner import evaluate

    run_bringup = run_bringup or _bringup
    run_evaluate = run_evaluate or evaluate.main
    try:
        file_runs, limit_s = _check_params(args.params)
        check_run_id(args.run_id)
    except (IdrrlError, OSError) as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    runs_root = args.runs_root or file_runs
    summary_path = runs_root / f'{args.run_id}.train.json'
    attempts: list[Attempt] = []
    chosen: Attempt | None = None
    for k in range(args.attempts):
        seed = args.seed + k
        run_id = f'{args.run_id}-seed{seed}'
        cmd = ['--params', str(args.params), '--run-id', run_id, '--seed', str(seed),
               '--runs-root', str(runs_root)]
        if args.bags_root is not None:
            cmd += ['--bags-root', str(args.bags_root)]
        if args.domain_id is not None:
            cmd += ['--domain-id', str(args.domain_id)]
        print(f'[{PROG}] attempt {k + 1} of {args.attempts}: seed {seed}, run {run_id}',
              flush=True)
        try:
            status, ended = run_bringup(cmd)
        except KeyboardInterrupt:            # between two runs' signal handling
            print(f'[{PROG}] interrupted', flush=True)
            return EXIT_INTERRUPTED
        if status == EXIT_CANNOT_START and not attempts:
            return EXIT_BAD_INPUT            # bringup said why (e.g. the run directory exists)
        attempt = outcome(runs_root / run_id, seed, status)
        attempts.append(attempt)
        _write_summary(summary_path, args, limit_s, attempts, None)
        if ended == 'interrupted':
            print(f'[{PROG}] interrupted during {run_id}: no further seed; summary: '
                  f'{summary_path}', flush=True)
            return EXIT_INTERRUPTED
        print(f'[{PROG}] seed {seed}: {attempt.balanced_starts} of {attempt.starts} starts '
              f'balance {limit_s:g} s after {attempt.last_episode} episodes (best '
              f'{attempt.best_balanced}, {attempt.evaluations} evaluations, bringup exit '
              f'{status})', flush=True)
        if status != 0:
            print(f'{PROG}: error: the run {run_id} failed (idrrl-bringup exit {status})',
                  file=sys.stderr)
            return EXIT_FAILED
        if attempt.balances:
            chosen = attempt
            break
    _write_summary(summary_path, args, limit_s, attempts, chosen)
    print(f'[{PROG}] summary: {summary_path}')
    if chosen is None:
        best = max(attempts, key=lambda a: a.best_balanced)
        print(f'[{PROG}] no attempt balanced every start; the best, {best.run_dir}, held '
              f'{best.best_balanced} of {best.starts}', flush=True)
        return EXIT_NOT_BALANCED
    print(f'[{PROG}] balances every start: {chosen.run_dir}', flush=True)
    if run_evaluate([chosen.run_dir, '--curve', '--limit-s', f'{limit_s:g}']) != 0:
        return EXIT_FAILED
    return EXIT_OK


def _write_summary(path: Path, args: argparse.Namespace, limit_s: float,
                   attempts: list[Attempt], chosen: Attempt | None) -> None:
    from idrrl_learner.atomic import atomic_open

    doc = {'params': str(args.params), 'run_id': args.run_id, 'first_seed': args.seed,
           'max_attempts': args.attempts, 'limit_s': limit_s,
           'attempts': [{**asdict(a), 'balances': a.balances} for a in attempts],
           'balancing_run': None if chosen is None else chosen.run_dir}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, 'wb', overwrite=True) as fh:
        fh.write(json.dumps(doc, indent=2).encode())


if __name__ == '__main__':
    sys.exit(main())
