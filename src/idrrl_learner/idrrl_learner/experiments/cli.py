"""``idrrl-experiment NAME``: run a named experiment and write its summary, curves and plot."""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
import textwrap
from pathlib import Path

from idrrl_common.cli import ArgumentParser
from idrrl_learner import config as cfgmod
from idrrl_learner.config import IDRRLConfig, QLearningConfig
from idrrl_learner.errors import IdrrlError
from idrrl_learner.experiments.execute import RunSettings, default_jobs, run_experiment
from idrrl_learner.experiments.registry import EXPERIMENTS, Experiment, for_reading

# Not learning-curve experiments: name -> (figure, title); run by their own function.
ANALYSES = {
    'table4.1': ('Table 4.1, Fig 4.12-4.13',
                 'Ball balancing: PCA spectrum of the learned Q-learning demonstrations '
                 '(standardised and raw); --demo-sets sets, --demo-states states each'),
    'fig5.4': ('Fig 5.4', 'Deceptive maze with and without human feedback (a virtual user '
               'annotating recorded bags at episodes 10, 50, 100); --with-direct-q adds the '
               "direct-Q-update integration; --reading code: the author's code's maze and "
               'learner, one condition per integration (--fig54-integrations) and an oracle '
               '(--fig54-oracle), 20 runs'),
    'fig5.5': ('Fig 5.5', 'Personalized path planning: negative feedback on a recorded '
               'traversal near the stairs and the corner, then re-planning'),
    'maze-layout': ('Fig 5.3', 'Draw the deceptive maze (maze-layout.png in --out)'),
    'fig4.17': ('Fig 4.17',
                "MC3D: reconstruction RMS per dimension, PCA vs CAE, on fig4.16's "
                'demonstrations; --demo-sets sets (2 with --quick), --demo-states states each'),
}


def build_parser() -> argparse.ArgumentParser:
    names = ', '.join([*EXPERIMENTS, *ANALYSES])
    p = ArgumentParser(
        prog='idrrl-experiment',
        description='Run a named IDRRL experiment with many seeded runs; writes summary.json, '
                    f'curves.csv and plot.png under --out. Experiments: {names}.')
    p.add_argument('name', nargs='?', help='experiment name (see --list)')
    p.add_argument('--list', action='store_true', help='list the experiments and exit')
    p.add_argument('--runs', type=int, help='statistical runs per condition')
    p.add_argument('--episodes', type=int, help='episodes per run')
    p.add_argument('--seed', type=int, default=0, help='base seed (default: 0)')
    p.add_argument('--quick', action='store_true',
                   help='small run counts and episodes, for tests and a first look')
    p.add_argument('--out', type=Path, default=None,
                   help='output directory (default: results/<name>)')
    p.add_argument('--demo-sets', type=int, default=5,
                   help='demonstration sets per condition, each with its own seed and fitted '
                        'reducer; run b uses set b %% N (default: %(default)s)')
    p.add_argument('--demo-states', type=int, default=None,
                   help='table4.1 only: states per demonstration set (default: 10000, '
                        '2000 with --quick)')
    p.add_argument('--with-direct-q', action='store_true',
                   help='fig5.4 only: also run the direct-Q-update integration of the feedback')
    p.add_argument('--fig54-integrations', default=None, metavar='LIST',
                   help='fig5.4 --reading code only: the feedback conditions, comma-separated '
                        'integrations (shaping, direct_q, direct_q_code, near_state, '
                        'potential; default: shaping,direct_q_code,near_state,potential)')
    p.add_argument('--fig54-oracle', default=None, metavar='LIST',
                   help='fig5.4 --reading code only: integrations that get an oracle '
                        'condition (scripted true-path traversals, +1 on all), '
                        "comma-separated, or 'none' (default: shaping)")
    p.add_argument('--fig54-weight', type=float, default=None, metavar='W',
                   help="fig5.4 only: the feedback's weight w (FeedbackConfig.shaping_weight; "
                        'default 1)')
    p.add_argument('--jobs', type=int, default=default_jobs(),
                   help='conditions run in parallel processes (default: %(default)s)')
    p.add_argument('--ray', nargs='?', const='', default=None, metavar='ADDRESS',
                   help='run one Ray task per condition: alone, on a local loopback-only '
                        'instance of --jobs CPUs; with ADDRESS (auto, HOST:PORT, '
                        'ray://HOST:PORT) on that cluster (docs/setup.md, "Sweeps on Ray")')
    p.add_argument('--resume', action='store_true',
                   help='load the conditions an earlier run with the same settings saved '
                        'under OUT/conditions/ as they finished, and run only the others; a '
                        'condition stopped part-way goes on from its last snapshot '
                        '(--snapshot-minutes); a saved condition or snapshot of other '
                        'settings is refused')
    p.add_argument('--snapshot-minutes', type=float, default=20.0, metavar='M',
                   help='keep each running condition\'s whole state (learners, simulators, '
                        'the log so far) every M minutes under OUT/conditions/, so that '
                        '--resume goes on from there after a stop instead of from episode 0 '
                        '(0: never; default: %(default)s)')
    p.add_argument('--tensorboard', type=Path, default=None, metavar='DIR',
                   help='log each condition\'s learning curve to TensorBoard under DIR as it '
                        'grows (tensorboard --logdir DIR)')
    p.add_argument('--only', action='append', default=[], metavar='LABEL',
                   help='run only this condition (repeatable; its label as in --list\'s '
                        'plots, e.g. "Q-learning") and save it under OUT/conditions/; no '
                        'summary is written until every condition is saved (then: --resume '
                        'without --only). For the parts of a long experiment in separate '
                        'processes')
    p.add_argument('--eval-every', type=int, default=None, metavar='N',
                   help='arm experiments: train in blocks of N episodes and run every '
                        "learner's greedy policy (epsilon 0, learning off) from a fixed start "
                        'set before the first block and after each (0: never; default: the '
                        "experiment's, 500 for the code reading of fig4.11)")
    p.add_argument('--reading', choices=cfgmod.READINGS, default='text',
                   help="'text': the figure as the thesis's text describes it (default); "
                        "'code': as the thesis author's public code runs it (its domain "
                        'variant, tiling, episode budget and the code bundles of the IDRRL, '
                        'DRRL and Q-learning settings; docs/reproduction.md)')
    group = p.add_argument_group('IDRRL settings (dotted names as in ROS parameters; they '
                                 'override the --reading bundle one by one)')
    cfgmod.add_arguments(group, IDRRLConfig, prefix='idrrl.')
    qgroup = p.add_argument_group('Q-learning settings shared by every condition of the '
                                  'experiment (override the experiment\'s own)')
    cfgmod.add_arguments(qgroup, QLearningConfig, prefix='q.')
    return p


def listing() -> list[tuple[str, str, str]]:
    """(name, figure, title) of every experiment and analysis, in registry order."""
    rows = [(exp.name, exp.figure, exp.title) for exp in EXPERIMENTS.values()]
    rows += [(name, figure, title) for name, (figure, title) in ANALYSES.items()]
    return rows


def format_listing(width: int | None = None) -> str:
    """``--list``: name, figure and title in aligned columns, long cells wrapped in theirs."""
    rows = listing()
    name_w = max(len(r[0]) for r in rows)
    fig_w = min(max(len(r[1]) for r in rows), 22)
    indent = name_w + fig_w + 4
    width = width or max(shutil.get_terminal_size((100, 24)).columns, indent + 40)
    lines = []
    for name, figure, title in rows:
        figs = textwrap.wrap(figure, fig_w, break_on_hyphens=False) or ['']
        titles = textwrap.wrap(title, width - indent, break_on_hyphens=False) or ['']
        for k in range(max(len(figs), len(titles))):
            cells = (name if k == 0 else '', figs[k] if k < len(figs) else '',
                     titles[k] if k < len(titles) else '')
            lines.append(f'{cells[0]:<{name_w}}  {cells[1]:<{fig_w}}  {cells[2]}'.rstrip())
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list or not args.name:
        print(format_listing())
        return 0 if args.list else 2
    if args.name in ('fig5.4', 'fig5.5', 'maze-layout'):
        from idrrl_learner.experiments.maze_feedback import run_from_cli
        return run_from_cli(args)
    if args.name == 'fig4.17':
        from idrrl_learner.experiments.reconstruction import run as run_fig417
        return run_fig417(out=args.out or Path('results') / 'fig4.17', seed=args.seed,
                          demo_sets=min(args.demo_sets, 2) if args.quick else args.demo_sets,
                          demo_states=args.demo_states, quick=args.quick)
    if args.name in ANALYSES:
        return _run_table41(parser, args)
    if args.name not in EXPERIMENTS:
        parser.error(f'unknown experiment {args.name!r}; known: '
                     f'{", ".join([*EXPERIMENTS, *ANALYSES])}')
    try:
        exp = _with_q_flags(for_reading(EXPERIMENTS[args.name], args.reading), args)
    except IdrrlError as err:
        print(f'idrrl-experiment: error: {err}', file=sys.stderr)
        return 1
    # `is None`, not `or`: an explicit --runs 0 must be refused below, not replaced by the default.
    runs = args.runs if args.runs is not None else (exp.quick_runs if args.quick else exp.runs)
    episodes = (args.episodes if args.episodes is not None
                else (exp.quick_episodes if args.quick else exp.episodes))
    if runs < 1 or episodes < 1 or args.jobs < 1 or args.demo_sets < 1:
        parser.error(f'--runs, --episodes, --jobs and --demo-sets must be >= 1 (got {runs}, '
                     f'{episodes}, {args.jobs}, {args.demo_sets})')
    shared_q = sorted(k for k in vars(args)
                      if k.startswith('idrrl.q.') and getattr(args, k) is not None)
    if shared_q:
        # build_agent gives every condition the experiment's own Q-learning settings (a fair
        # comparison), so these flags would be silently ignored.
        parser.error(f'{", ".join("--" + k for k in shared_q)}: the Q-learning settings of an '
                     f'experiment are shared by all its conditions: set them with --q.* '
                     f'(e.g. --{shared_q[0][len("idrrl."):]})')
    default_out = exp.name if exp.reading == 'text' else f'{exp.name}-{exp.reading}'
    out = args.out or Path('results') / default_out
    try:
        overrides = {k[len('idrrl.'):]: v for k, v in vars(args).items()
                     if k.startswith('idrrl.') and v is not None}
        if args.snapshot_minutes < 0:
            parser.error(f'--snapshot-minutes {args.snapshot_minutes}: expected M >= 0 '
                         '(0: no snapshots)')
        if args.eval_every is not None and args.eval_every < 0:
            parser.error(f'--eval-every {args.eval_every}: expected N >= 0 (0: no evaluations)')
        idrrl = cfgmod.from_flat_dict(IDRRLConfig, {'reading': exp.reading, **overrides})
        settings = RunSettings(runs=runs, episodes=episodes, seed=args.seed, out=out,
                               quick=args.quick, jobs=args.jobs, demo_sets=args.demo_sets,
                               idrrl=idrrl, use_ray=args.ray is not None,
                               ray_address=args.ray or None, eval_every=args.eval_every,
                               resume=args.resume, only=tuple(args.only),
                               snapshot_minutes=args.snapshot_minutes,
                               tensorboard=args.tensorboard)
        summary = run_experiment(exp, settings)
    except IdrrlError as err:
        print(f'idrrl-experiment: error: {err}', file=sys.stderr)
        return 1
    if summary is None:
        print(f'{exp.figure}: saved {", ".join(args.only)} under {out / "conditions"}; the '
              f'other conditions are not saved yet: when they are, run it again with --resume '
              f'(without --only) to write the summary')
        return 0
    print(f'{exp.figure}: {exp.title}')
    for label, c in summary['conditions'].items():
        print(f'  {label:16s} mean return {c["auc_mean"]:8.1f} (all episodes)  '
              f'final {c["final_mean"]:8.1f} +- {c["final_sem"]:.1f}  '
              f'goal rate {c["goal_rate_final"]:.2f}  {c["steps_per_second"]:,.0f} steps/s')
    for claim in summary['claims']:
        mark = 'holds' if claim['holds'] else 'DOES NOT HOLD'
        if 'verdict' in claim:
            mark = f'{claim["verdict"]}; {"held" if claim["holds"] else "did not hold"} here'
        print(f'  [{mark}] {claim["text"]} ({claim["metric"]}: {claim["a_mean"]:.1f} vs '
              f'{claim["b_mean"]:.1f}, p={claim["p"]:.3g})')
    print(f'summary: {out / "summary.json"}')
    print(f'curves:  {out / "curves.csv"}')
    print(f'table:   {out / "table.md"}')
    print(f'runs:    {out / "runs.npz"}')
    print(f'plot:    {out / "plot.png"}')
    return 0


def _with_q_flags(exp: Experiment, args: argparse.Namespace) -> Experiment:
    """``exp`` with the ``--q.*`` flags applied to the Q-learning settings of all conditions."""
    given = {k[len('q.'):]: v for k, v in vars(args).items()
             if k.startswith('q.') and v is not None}
    if not given:
        return exp
    q = cfgmod.from_flat_dict(QLearningConfig, {**cfgmod.to_flat_dict(exp.q), **given})
    return dataclasses.replace(exp, q=q)


def _run_table41(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """PCA spectrum of fig4.11's IDRRL demonstrations (same seeds, cache and Q settings)."""
    from idrrl_learner.experiments.spectrum import pca_spectrum

    exp = EXPERIMENTS['fig4.11']
    cond = next(c for c in exp.conditions if c.algo == 'idrrl')
    n_states = (args.demo_states if args.demo_states is not None
                else (2000 if args.quick else cond.n_demo_states))
    if n_states < 2 or args.demo_sets < 1:
        parser.error(f'--demo-states must be >= 2 and --demo-sets >= 1 (got {n_states}, '
                     f'{args.demo_sets})')
    out = args.out or Path('results') / args.name
    try:
        summary = pca_spectrum(out=out, q_cfg=exp.q, domain=exp.domain, quality=cond.demos,
                               n_states=n_states, seed=args.seed, demo_sets=args.demo_sets,
                               quick=args.quick)
    except IdrrlError as err:
        print(f'idrrl-experiment: error: {err}', file=sys.stderr)
        return 1
    print(f'{summary["figure"]}: {summary["title"]}')
    thesis = summary['thesis']['explained_variance_ratio']
    print('  thesis: ' + ', '.join(f'{k} {100 * v:.0f}%' for k, v in thesis.items())
          + f', first 4 {100 * summary["thesis"]["first_4_cumulative"]:.0f}%')
    for key, v in summary['variants'].items():
        ratios = ', '.join(f'{100 * r:.1f}' for r in v['ratio_mean'][:4])
        print(f'  {key:22s} PC1-4 {ratios} %, first 4 {100 * v["cumulative_mean"][3]:.1f}%')
    for name in ('summary.json', 'table.md', 'plot.png'):
        print(f'{name.split(".")[0] + ":":9s}{out / name}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
