r"""``idrrl-graph-check``: does a run through the ROS graph learn what the same run in-process
does?

A run of ``idrrl-bringup`` leaves the learner's config (``learner.json``) and its learning curve
(``episodes.csv``) in ``runs/<run_id>/``, and the simulator's settings in the parameters file.
This tool replays the run without ROS: the same :class:`~idrrl_learner.online.OnlineLearner`
config and seed against the in-process :class:`arm_sim.env.ArmBalanceEnv` (or, for the
simulator's ``task: code``, :class:`arm_sim.task_code.CodeArmEnv`) built from the
``arm_sim:`` section of the same parameters file (seeded like the simulator node: the first
episode ``reset(seed=seed)``, the later ones ``reset()``), and compares the curves episode by
episode: return, steps, the dimension learned in, how the episode ended, and the fraction of
steps whose update left the greedy action unchanged (which depends on every state and reward).

In lockstep the graph changes nothing about the learning: the learner acts on the state the
simulator publishes and the simulator advances one step per command. The only differences the
transport could introduce are lost, duplicated or reordered messages, float conversion of the
state, or a mismatch of the sim's and the learner's settings; each would show up as the first
episode whose return differs. So the expected result is *identical* curves, and anything else
names the first episode that differs.

Usage::

    idrrl-graph-check runs/<run_id> --params src/idrrl_bringup/config/bringup.yaml \\
        [--plot curve.png] [--json summary.json]

Exit status 0 when every episode of the graph run matches, 1 when one differs, 2 on bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from idrrl_common.cli import ArgumentParser
from idrrl_learner.episode_log import latest_episodes
from idrrl_learner.errors import CheckpointError, ConfigError, IdrrlError
from idrrl_learner.online import OnlineLearner
from idrrl_learner.run_directory import RunDirectory

PROG = 'idrrl-graph-check'
SIM_SECTION = 'arm_sim'
PARAMS_KEY = 'ros__parameters'


@dataclass(frozen=True)
class Episode:
    """The part of an episode both runs must agree on."""

    episode_return: float
    steps: int
    dim: int
    reason: str
    # Fraction of steps whose update left the greedy action alone: it depends on every state
    # and reward of the episode, so it tells apart episodes of equal length and return.
    unchanged_fraction: float


@dataclass(frozen=True)
class Comparison:
    graph: tuple[Episode, ...]
    in_process: tuple[Episode, ...]

    @property
    def n(self) -> int:
        return len(self.graph)

    @property
    def first_difference(self) -> int | None:
        """Index of the first episode that differs, or None when all match."""
        for k, (a, b) in enumerate(zip(self.graph, self.in_process, strict=True)):
            if a != b:
                return k
        return None

    @property
    def max_abs_return_difference(self) -> float:
        if not self.graph:
            return 0.0
        g = np.array([e.episode_return for e in self.graph])
        p = np.array([e.episode_return for e in self.in_process])
        return float(np.max(np.abs(g - p)))

    def summary(self) -> dict[str, Any]:
        first = self.first_difference
        returns = [e.episode_return for e in self.graph]
        return {
            'episodes': self.n,
            'identical_episodes': self.n if first is None else first,
            'first_difference': first,
            'max_abs_return_difference': self.max_abs_return_difference,
            'graph_returns': returns,
            'in_process_returns': [e.episode_return for e in self.in_process],
            'graph_steps': [e.steps for e in self.graph],
            'dims': [e.dim for e in self.graph],
            'mean_return_first_quarter': _mean(returns[: max(1, self.n // 4)]),
            'mean_return_last_quarter': _mean(returns[-max(1, self.n // 4):]),
        }


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def sim_config_from_params(path: Path) -> Any:
    """The simulator's :class:`arm_sim.sim_core.SimConfig` from a bringup parameters file."""
    from arm_sim.sim_core import SimConfig

    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as err:
        msg = f'cannot read parameters file {path}: {err}'
        raise ConfigError(msg) from err
    section = doc.get(SIM_SECTION) if isinstance(doc, dict) else None
    params = section.get(PARAMS_KEY) if isinstance(section, dict) else None
    if not isinstance(params, dict):
        msg = f"{path} has no '{SIM_SECTION}: {PARAMS_KEY}:' section"
        raise ConfigError(msg)
    known = set(SimConfig.parameter_names())
    values = {k: v for k, v in params.items() if k in known}
    try:
        return SimConfig(**values)
    except (TypeError, ValueError) as err:
        msg = f'{path}: invalid {SIM_SECTION} parameters: {err}'
        raise ConfigError(msg) from err


def graph_curve(run_dir: Path) -> tuple[Episode, ...]:
    """The episodes of a graph run's ``episodes.csv`` (the last segment's row of each)."""
    path = run_dir / 'episodes.csv'
    if not path.is_file():
        msg = f'{path} does not exist: is {run_dir} a learner run directory?'
        raise ConfigError(msg)
    rows = {int(row['episode']): row for row in latest_episodes(path)}
    if sorted(rows) != list(range(len(rows))):
        msg = f'{path}: episodes are not numbered 0..{len(rows) - 1}: {sorted(rows)}'
        raise ConfigError(msg)
    return tuple(Episode(float(r['return']), int(r['steps']), int(r['dim']), r['reason'],
                         float(r['unchanged_fraction']))
                 for _, r in sorted(rows.items()))


def replay_in_process(run_dir: Path, params_file: Path, episodes: int,
                      sim_seed: int | None = None) -> tuple[Episode, ...]:
    """``episodes`` episodes of the run's learner config against the in-process arm.

    ``sim_seed`` replaces the file's simulator seed (a run started with ``idrrl-bringup
    --seed N``, which sets it for that run only)."""
    from arm_sim.env import ArmBalanceEnv
    from arm_sim.task_code import CodeArmEnv
    from idrrl_learner.arm_tasks import arm_task

    config = OnlineLearner.saved_config(RunDirectory(run_dir))
    sim = sim_config_from_params(params_file)
    if sim_seed is not None:
        sim = dataclasses.replace(sim, seed=sim_seed)
    if sim.seed < 0:
        msg = (f'{params_file}: arm_sim seed {sim.seed} draws the starts from OS entropy; '
               'a run can only be replayed with a fixed seed >= 0')
        raise ConfigError(msg)
    # The simulator's task ('text' or 'code'), in process.
    env: Any = (CodeArmEnv(sim.code_params, sim.max_episode_steps) if sim.task == 'code'
                else ArmBalanceEnv(sim.arm_params, sim.ball_start, sim.max_episode_steps))
    # The learner node's spec: the task with the learner's own (default) episode limit; the
    # episodes end when the simulator says so.
    learner = OnlineLearner(arm_task(sim.task, noop=sim.noop).spec, config)
    out: list[Episode] = []
    for k in range(episodes):
        obs, _ = env.reset(seed=sim.seed if k == 0 else None)
        action: int | None = learner.start_episode(obs)
        while action is not None:
            obs, reward, terminated, truncated, _ = env.step(action)
            action = learner.step(reward, obs, terminated, truncated)
        rec = learner.last_record
        if rec is None:  # pragma: no cover - step() returned None, so an episode ended
            msg = 'the in-process learner finished an episode without a record'
            raise IdrrlError(msg)
        out.append(Episode(rec.episode_return, rec.steps, rec.dim, rec.reason,
                           rec.unchanged_fraction))
    return tuple(out)


def compare(run_dir: Path, params_file: Path, sim_seed: int | None = None) -> Comparison:
    graph = graph_curve(run_dir)
    return Comparison(graph, replay_in_process(run_dir, params_file, len(graph), sim_seed))


def plot(comparison: Comparison, path: Path, title: str) -> None:
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    x = np.arange(1, comparison.n + 1)
    graph = np.array([e.episode_return for e in comparison.graph])
    local = np.array([e.episode_return for e in comparison.in_process])
    ax.plot(x, local, lw=2.5, alpha=0.3, color='tab:blue', label="in-process (the sim's task)")
    ax.plot(x, graph, lw=0.6, color='black', alpha=0.6,
            label='through the ROS graph (idrrl-bringup)')
    window = max(1, min(50, comparison.n // 10))
    if window > 1:
        kernel = np.ones(window) / window
        ax.plot(x[window - 1:], np.convolve(local, kernel, mode='valid'), lw=3.0,
                color='tab:blue', label=f'in-process, mean of {window} episodes')
        ax.plot(x[window - 1:], np.convolve(graph, kernel, mode='valid'), lw=1.2,
                color='tab:orange', ls='--', label=f'graph, mean of {window} episodes')
    ax.set_xlabel('episode')
    ax.set_ylabel('return (steps on the plate, -1000 on a fall)')
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    save_figure(fig, path)


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description=__doc__.split('\n\n')[0])
    p.add_argument('run_dir', type=Path, help='the learner run directory, runs/<run_id>')
    p.add_argument('--params', type=Path, required=True,
                   help='the parameters file the run was started with (its arm_sim: section)')
    p.add_argument('--seed', type=int, default=None, metavar='N',
                   help="the simulator's seed, if the run was started with idrrl-bringup "
                        "--seed N (default: the parameters file's)")
    p.add_argument('--plot', type=Path, help='write both learning curves to this image')
    p.add_argument('--json', type=Path, help='write the comparison to this JSON file')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        result = compare(args.run_dir, args.params, args.seed)
    except (ConfigError, CheckpointError) as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 2
    summary = result.summary()
    first = result.first_difference
    print(f'{result.n} episodes; identical: {summary["identical_episodes"]}; '
          f'max |return difference| {result.max_abs_return_difference:g}')
    q1, q4 = summary['mean_return_first_quarter'], summary['mean_return_last_quarter']
    if q1 is not None and q4 is not None:
        print(f'mean return, first quarter {q1:.1f}, last quarter {q4:.1f}')
    if first is not None:
        print(f'first difference at episode {first}: graph {result.graph[first]}, '
              f'in-process {result.in_process[first]}')
    if args.plot is not None:
        plot(result, args.plot, f'{args.run_dir.name}: {result.n} episodes, '
             f'{summary["identical_episodes"]} identical')
        print(f'plot: {args.plot}')
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1, allow_nan=False) + '\n')
        print(f'json: {args.json}')
    return 0 if first is None else 1


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())


__all__ = ['Comparison', 'Episode', 'compare', 'graph_curve', 'main', 'replay_in_process',
           'sim_config_from_params']
