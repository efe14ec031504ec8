"""``idrrl-evaluate``: how long a saved arm learner's greedy policy balances, start by start.

A checkpoint (``runs/<run_id>/checkpoint.npz`` of the learner node, or any file written by
:func:`idrrl_learner.checkpoint.save_agent`) is loaded and its greedy policy (epsilon 0, ties
broken by a seeded generator, no learning: :func:`idrrl_learner.runner.greedy_lengths`) runs
once from each start of the task's fixed set, in process, with the simulator's own dynamics:

* the text's task ('arm'): the thesis's three starts, ball at rest left, middle and right;
* the code's task ('arm-code'): the centre and the four corners (+-0.04 m) of the start box.

The task comes from the checkpoint (its domain name; for the code's task the no-op from its
number of actions). An episode ends at a fall or at ``--limit-s`` (default 60 s, the thesis's
balance target). It prints one line per start and a summary; ``--json`` also writes them, and
``--check`` makes the exit status say whether every start reached the limit (0) or not (3),
for scripts that train until a policy balances.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_common.cli import ArgumentParser
from idrrl_learner.atomic import atomic_open
from idrrl_learner.errors import ConfigError, IdrrlError

EXIT_BELOW_LIMIT = 3
DEFAULT_LIMIT_S = 60.0


@dataclass(frozen=True)
class StartResult:
    name: str
    ball_m: tuple[float, float]
    seconds: float
    reached_limit: bool


def _checkpoint_path(path: Path) -> Path:
    if path.is_dir():
        path = path / 'checkpoint.npz'
    if not path.is_file():
        msg = f'{path}: no such checkpoint (give a run directory or its checkpoint.npz)'
        raise ConfigError(msg)
    return path


def _env_and_starts(domain: str, n_actions: int, steps: int,
                    accel_rad_s2: float) -> tuple[Any, np.ndarray, list[str], np.ndarray]:
    """The task's vector env of one copy, its starts, their names and ball positions."""
    from idrrl_learner.domains import make_vector_env

    if domain == 'arm':
        from arm_sim import env as text_env
        from arm_sim.physics import ArmParams
        venv = make_vector_env('arm', 1, max_episode_steps=steps,
                               params=ArmParams(accel_rad_s2=accel_rad_s2))
        assert isinstance(venv, text_env.ArmBalanceVectorEnv)  # what domain 'arm' builds
        starts = text_env.eval_starts(venv.params)
        from arm_sim.physics import BALL_POS
        return venv, starts, ['left', 'middle', 'right'], starts[:, BALL_POS]
    if domain == 'arm-code':
        from arm_sim import task_code
        noop = n_actions == task_code.CodeArmParams().n_actions   # the default has it
        venv = make_vector_env('arm-code', 1, max_episode_steps=steps,
                               params={'accel_rad_s2': accel_rad_s2, 'noop': noop})
        starts = task_code.eval_starts()
        balls = np.asarray(task_code.EVAL_BALL_STARTS_M)
        names = ['centre' if not x and not y else f'({x:+.2f}, {y:+.2f})' for x, y in balls]
        return venv, starts, names, balls
    msg = (f"the checkpoint's domain is {domain!r}: idrrl-evaluate evaluates the arm's "
           "learners ('arm' or 'arm-code')")
    raise ConfigError(msg)


def evaluate(checkpoint: Path, *, limit_s: float = DEFAULT_LIMIT_S,
             accel_rad_s2: float = 0.5, seed: int = 0) -> list[StartResult]:
    """The greedy policy's balance time from each start of the checkpoint's task."""
    from idrrl_learner.checkpoint import load_agent

    _check_limit(limit_s)
    agent = load_agent(_checkpoint_path(checkpoint))
    return evaluate_agent(agent, limit_s=limit_s, accel_rad_s2=accel_rad_s2, seed=seed,
                          where=str(checkpoint))


def _check_limit(limit_s: float) -> None:
    if not (isinstance(limit_s, int | float) and np.isfinite(limit_s) and limit_s > 0):
        msg = f'limit_s = {limit_s!r} is invalid: expected seconds > 0'
        raise ConfigError(msg)


def evaluate_agent(agent: Any, *, limit_s: float = DEFAULT_LIMIT_S, accel_rad_s2: float = 0.5,
                   seed: int = 0, where: str = 'the agent') -> list[StartResult]:
    """The greedy policy of a one-learner arm agent from each start of its task's fixed set
    (the agent is left as it was: :func:`idrrl_learner.runner.greedy_lengths`)."""
    from idrrl_learner.runner import greedy_lengths

    _check_limit(limit_s)
    if agent.num_learners != 1:
        msg = (f'{where}: the checkpoint holds {agent.num_learners} learners; '
               "idrrl-evaluate takes one (a learner node's)")
        raise ConfigError(msg)
    spec = agent.spec
    dt = 0.01   # both tasks' step (checked below against the simulator's)
    steps = max(1, int(round(limit_s / dt)))
    venv, starts, names, balls = _env_and_starts(spec.name, spec.n_actions, steps,
                                                 accel_rad_s2)
    from idrrl_learner import speed_estimates as se
    if any(n.endswith(se.SUFFIX) for n in spec.state_names):
        # A learner with its own joint-speed estimates (OnlineConfig.speed_estimates).
        venv = se.SpeedEstimateVectorEnv(venv, se.angle_indices(venv.spec), se.ARM_DT_S)
    if venv.params.step_ns != 10_000_000:
        msg = f'the simulator steps {venv.params.step_ns} ns, idrrl-evaluate assumes 0.01 s'
        raise ConfigError(msg)
    have = venv.spec
    if (have.n_actions != spec.n_actions or have.n_states != spec.n_states
            or not np.allclose(have.state_low, spec.state_low)
            or not np.allclose(have.state_high, spec.state_high)):
        msg = (f"{where}: the learner's {spec.name} spec ({spec.n_states} states, "
               f"{spec.n_actions} actions, its state box) is not the simulator's "
               f'({have.n_states}, {have.n_actions}, its box): it was trained on another '
               'variant of the task')
        raise ConfigError(msg)
    lengths = greedy_lengths(agent, venv, starts, seed=seed)[0]
    return [StartResult(name, (float(b[0]), float(b[1])), float(n * dt), bool(n >= steps))
            for name, b, n in zip(names, balls, lengths, strict=True)]


EVALUATIONS_HEADER = ('episode', 'dim', 'start', 'ball_x_m', 'ball_y_m', 'seconds',
                      'reached_limit')


def append_evaluation(path: Path, episodes_done: int, dim: int,
                      results: list[StartResult]) -> None:
    """Append one evaluation (a row per start) to a CSV, header first if new; flushed and
    fsynced, so a crash loses at most the row being written."""
    import csv
    import io
    import os

    new = not path.exists() or path.stat().st_size == 0
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator='\n')
    if new:
        writer.writerow(EVALUATIONS_HEADER)
    for r in results:
        writer.writerow([episodes_done, dim, r.name, f'{r.ball_m[0]:.4f}', f'{r.ball_m[1]:.4f}',
                         f'{r.seconds:.2f}', int(r.reached_limit)])
    with path.open('a', encoding='utf-8') as fh:
        fh.write(buf.getvalue())
        fh.flush()
        os.fsync(fh.fileno())


def read_evaluations(path: Path) -> dict[str, np.ndarray]:
    """evaluations.csv as arrays: 'episode' (K,), 'seconds' (K, S), 'reached' (K, S) whether
    the start reached the evaluation's limit, 'starts' (S,) names."""
    import csv

    with path.open(encoding='utf-8') as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        msg = f'{path}: no evaluations'
        raise ConfigError(msg)
    starts = list(dict.fromkeys(r['start'] for r in rows))
    episodes = sorted({int(r['episode']) for r in rows})
    seconds = np.full((len(episodes), len(starts)), np.nan)
    reached = np.zeros((len(episodes), len(starts)), dtype=bool)
    at = {e: i for i, e in enumerate(episodes)}
    for r in rows:
        k, j = at[int(r['episode'])], starts.index(r['start'])
        seconds[k, j] = float(r['seconds'])
        reached[k, j] = r['reached_limit'] == '1'
    return {'episode': np.asarray(episodes), 'seconds': seconds, 'reached': reached,
            'starts': np.asarray(starts)}


def evaluations_without_progress(counts: Sequence[int]) -> int:
    """How many evaluations have passed since the best number of starts that balance (of the
    evaluations' ``counts``, oldest first) was first reached: 0 when the last one set it.

    A learner that locks into a push at a start keeps that start's greedy trajectory for good
    (in process, with make train's learner: none of the 8 runs in 30 that missed a start at
    their first evaluation balanced it in the 1,250 episodes after; docs/reproduction.md), so a
    run whose count has not
    risen for a few evaluations is better restarted than continued (``eval.give_up_after``).
    """
    if not counts:
        return 0
    best = max(counts)
    return len(counts) - 1 - list(counts).index(best)


def plot_run(run_dir: Path, out: Path | None = None, *, limit_s: float = DEFAULT_LIMIT_S) -> Path:
    """learning.png of a run directory: balance time per episode (episodes.csv, epsilon on)
    and the greedy evaluations (evaluations.csv), per start and their mean."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    episodes_csv = run_dir / 'episodes.csv'
    if not episodes_csv.is_file():
        msg = f'{run_dir}: no episodes.csv (not a learner run directory?)'
        raise ConfigError(msg)
    from idrrl_learner.episode_log import latest_episodes

    rows = latest_episodes(episodes_csv)  # an episode played again after a resume: once
    steps = np.array([int(r['steps']) for r in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    if steps.size:
        ax.plot(np.arange(1, steps.size + 1), steps * 0.01, lw=0.4, alpha=0.4, color='0.5',
                label='training episodes (epsilon on)')
        k = max(1, steps.size // 50)
        smooth = np.convolve(steps * 0.01, np.ones(k) / k, mode='valid')
        ax.plot(np.arange(k, steps.size + 1), smooth, color='k', lw=1.2,
                label=f'training, mean of {k}')
    ev_path = run_dir / 'evaluations.csv'
    if ev_path.is_file():
        ev = read_evaluations(ev_path)
        for j, name in enumerate(ev['starts']):
            ax.plot(ev['episode'], ev['seconds'][:, j], 'o-', ms=3, lw=0.8, alpha=0.7,
                    label=f'greedy from {name}')
        ax.plot(ev['episode'], np.nanmean(ev['seconds'], axis=1), 's-', color='C3', lw=2,
                label='greedy, mean over starts')
    ax.axhline(limit_s, color='C2', ls='--', lw=1, label=f'{limit_s:g} s')
    ax.set_xlabel('episode')
    ax.set_ylabel('balance time (s)')
    ax.set_title(f'{run_dir.name}: balance time while learning and of the greedy policy')
    ax.legend(fontsize=7, loc='upper left', ncol=2)
    fig.tight_layout()
    out = out or run_dir / 'learning.png'
    from idrrl_learner.atomic import atomic_open
    with atomic_open(out, 'wb', overwrite=True) as fh:
        fig.savefig(fh, format='png', dpi=120)
    plt.close(fig)
    return out


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog='idrrl-evaluate',
        description="Run a saved arm learner's greedy policy once from each start of its "
                    "task's fixed set and print how long it balances the ball.")
    p.add_argument('checkpoint', type=Path,
                   help='a learner checkpoint (.npz), or a run directory holding checkpoint.npz')
    p.add_argument('--limit-s', type=float, default=DEFAULT_LIMIT_S,
                   help='episode limit in seconds: the balance target (default: %(default)s)')
    p.add_argument('--accel-rad-s2', type=float, default=0.5,
                   help="the action's joint acceleration the learner was trained with (the "
                        'checkpoint does not record it; default: %(default)s)')
    p.add_argument('--seed', type=int, default=0, help='seed of the tie-breaking generator')
    p.add_argument('--json', type=Path, default=None, help='also write the results here')
    p.add_argument('--curve', action='store_true',
                   help="also plot the run's learning curve (episodes.csv and the node's "
                        'evaluations.csv) to <run>/learning.png; needs a run directory')
    p.add_argument('--check', action='store_true',
                   help=f'exit {EXIT_BELOW_LIMIT} unless every start balances the whole limit')
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        results = evaluate(args.checkpoint, limit_s=args.limit_s,
                           accel_rad_s2=args.accel_rad_s2, seed=args.seed)
    except IdrrlError as err:
        print(f'idrrl-evaluate: error: {err}', file=sys.stderr)
        return 1
    if args.curve:
        run_dir = args.checkpoint if args.checkpoint.is_dir() else args.checkpoint.parent
        try:
            print(f'learning curve: {plot_run(run_dir, limit_s=args.limit_s)}')
        except (OSError, IdrrlError) as err:
            print(f'idrrl-evaluate: error: {err}', file=sys.stderr)
            return 1
    width = max(len(r.name) for r in results)
    for r in results:
        mark = '  (limit)' if r.reached_limit else ''
        print(f'{r.name:{width}s}  ball ({r.ball_m[0]:+.3f}, {r.ball_m[1]:+.3f}) m  '
              f'{r.seconds:7.2f} s{mark}')
    n_ok = sum(r.reached_limit for r in results)
    print(f'balances {args.limit_s:g} s from {n_ok} of {len(results)} starts; '
          f'mean {np.mean([r.seconds for r in results]):.2f} s')
    if args.json is not None:
        doc = {'checkpoint': str(args.checkpoint), 'limit_s': args.limit_s,
               'starts': [r.__dict__ for r in results], 'all_reached_limit': n_ok == len(results)}
        try:
            with atomic_open(args.json, 'wb', overwrite=True) as fh:
                fh.write(json.dumps(doc, indent=2).encode())
        except OSError as err:
            print(f'idrrl-evaluate: error: cannot write {args.json}: {err}', file=sys.stderr)
            return 1
    if args.check and n_ok < len(results):
        return EXIT_BELOW_LIMIT
    return 0


if __name__ == '__main__':
    sys.exit(main())
