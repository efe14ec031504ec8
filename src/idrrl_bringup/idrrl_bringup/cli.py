"""``idrrl-bringup``: the simulator, the learner and the recorder as one training run.

The project's own launcher (the PyPI ROS wheels ship neither ``ros2 launch`` nor
``launch_ros``). It starts three child processes, each resolved through the ament index exactly
as ``ros2 run`` resolves it (``get_package_prefix(pkg)/lib/pkg/exe``; nothing of ``arm_sim`` is
imported here), and gives all three ONE ROS 2 parameters file. The package:

* :mod:`idrrl_bringup.nodes`: the three nodes, their start order and the readiness states each
  waits for (the contract of :mod:`idrrl_common.readiness`: a notification pipe per child, not
  the nodes' log text), the stop order, the constants;
* :mod:`idrrl_bringup.params_check`: the parameters file (its shape, values and parameter
  names: a key no node declares stops the run before it starts);
* :mod:`idrrl_bringup.plan`: run id, directories, per-node overrides, command lines and the
  children's environment (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the caller set it);
* :mod:`idrrl_bringup.supervisor`: what exits mean (pure) and the processes: start in order,
  print their output prefixed with ``[node]``, stop them cleanly;
* :mod:`idrrl_bringup.summary`: what the run left on disk;
* this module: the command line.

Any problem with the options, the parameters file, the run directory or the installation: a
message on stderr and exit status 2, with nothing started.

At the end bringup prints the run directory, the learning curve (``episodes.csv``, one row per
episode), the bag directory (one bag per episode, ``index.json``) and the command that opens the
reel annotator on the run. Exit status: 0 when the run completed or was interrupted and every
node stopped cleanly, 1 when a node failed (named on stderr), 2 when the run could not start.

Usage: ``ros2 run idrrl_bringup idrrl-bringup [--params FILE] [--run-id ID] [--episodes N] ...``
(here: ``scripts/ws-env.sh scripts/ros2-run.sh idrrl_bringup idrrl-bringup ...``). The default
parameters file is ``share/idrrl_bringup/config/bringup.yaml`` (source:
``src/idrrl_bringup/config/bringup.yaml``): 5 short lockstep episodes, recorded.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from idrrl_bringup.nodes import (
    DEFAULT_PARAMS_NAME,
    DISCOVERY_ENV,
    DOMAIN_ENV,
    EXIT_CANNOT_START,
    EXIT_OK,
    NODES,
    PROG,
    READY_TIMEOUT_S,
    REEL_EXECUTABLE,
    REEL_PACKAGE,
    SIM_DONE_GRACE_S,
    STOP_TIMEOUT_S,
    BringupError,
)
from idrrl_bringup.params_check import check_parameter_names, default_params_path, load_params
from idrrl_bringup.plan import (
    ARM_TASK_DOMAINS,
    child_environment,
    make_plan,
    resolve_executable,
)
from idrrl_bringup.summary import summary_lines
from idrrl_bringup.supervisor import Supervisor
from idrrl_common.cli import ArgumentParser, positive_seconds


def add_output_options(parser: argparse.ArgumentParser) -> None:
    """--runs-root, --bags-root and --domain-id, as idrrl-bringup and idrrl-train take them."""
    parser.add_argument('--runs-root', type=Path, default=None, metavar='DIR',
                        help="the learner's runs directory (default: the file's, else runs)")
    parser.add_argument('--bags-root', type=Path, default=None, metavar='DIR',
                        help="the recorder's bags directory (default: the file's, else bags)")
    parser.add_argument('--domain-id', type=_non_negative_int, default=None, metavar='ID',
                        help="ROS_DOMAIN_ID of the nodes (default: the environment's)")


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'expected an integer, got {text!r}') from err
    if value < 0:
        raise argparse.ArgumentTypeError(f'expected an integer >= 0, got {value}')
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description=('Start the arm simulator, the IDRRL learner and the episode recorder with '
                     'one parameters file; stop them cleanly at the end of the run or on '
                     'Ctrl-C; print where the run, its learning curve and its bags are.'),
        epilog=('exit status: 0 run completed (or interrupted) and every node stopped cleanly; '
                '1 a node failed (named on stderr); 2 the run could not start (bad options, '
                'parameters file or run directory).\n'
                'example: idrrl-bringup --episodes 20 --run-id demo  ->  runs/demo/, bags/demo/'))
    parser.add_argument('--params', type=Path, default=None, metavar='FILE',
                        help='ROS 2 parameters YAML with sections arm_sim:, learner:, recorder: '
                             f'(default: the installed config/{DEFAULT_PARAMS_NAME}, 5 short '
                             'lockstep episodes)')
    parser.add_argument('--run-id', default=None, metavar='ID',
                        help='name of runs/<ID> and bags/<ID> (default: the UTC start time)')
    add_output_options(parser)
    parser.add_argument('--episodes', type=_non_negative_int, default=None, metavar='N',
                        help='max_episodes of simulator and learner (0: until Ctrl-C)')
    parser.add_argument('--seed', type=_non_negative_int, default=None, metavar='N',
                        help="seed of the simulator and the learner (default: the file's)")
    parser.add_argument('--task', choices=tuple(ARM_TASK_DOMAINS), default=None,
                        help="the arm's task for all three nodes: 'text' (the thesis's text) "
                             "or 'code' (as its author coded it; docs/domains-as-coded.md); "
                             "default: the file's arm_sim.task / learner.task, else text")
    parser.add_argument('--ready-timeout-s', type=positive_seconds, default=READY_TIMEOUT_S,
                        metavar='S', help='wait at most this long for a node to start '
                        f'(default {READY_TIMEOUT_S:g})')
    parser.add_argument('--stop-timeout-s', type=positive_seconds, default=STOP_TIMEOUT_S,
                        metavar='S', help='after SIGINT, wait this long before SIGTERM '
                        f'(default {STOP_TIMEOUT_S:g})')
    parser.add_argument('--sim-done-grace-s', type=positive_seconds, default=SIM_DONE_GRACE_S,
                        metavar='S', help='how long the learner may take to finish after the '
                        f'simulator ended (default {SIM_DONE_GRACE_S:g})')
    parser.add_argument('--dry-run', action='store_true',
                        help='check everything and print the commands, start nothing')
    return parser


def main(argv: Sequence[str] | None = None, *, outcome: list[str] | None = None) -> int:
    """Console-script entry point; ``argv`` excludes the program name (like argparse).

    ``outcome``, for callers in this process (idrrl-train): gets how the run ended appended,
    'completed', 'interrupted', 'failed' or 'ended' (nothing when it could not start)."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    cwd = Path.cwd()
    try:
        params = load_params(args.params if args.params is not None else default_params_path())
        check_parameter_names(params)
        plan = make_plan(params, run_id=args.run_id, runs_root=args.runs_root,
                         bags_root=args.bags_root, episodes=args.episodes, cwd=cwd,
                         task=args.task, seed=args.seed)
        env, env_warnings = child_environment(os.environ, args.domain_id)
        executables = {n.name: resolve_executable(n.package, n.executable) for n in NODES}
    except BringupError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return EXIT_CANNOT_START
    reel: Path | None = None
    with contextlib.suppress(BringupError):
        reel = resolve_executable(REEL_PACKAGE, REEL_EXECUTABLE)

    supervisor = Supervisor(plan, executables, env, ready_timeout_s=args.ready_timeout_s,
                            stop_timeout_s=args.stop_timeout_s,
                            sim_done_grace_s=args.sim_done_grace_s)
    for text in (*plan.warnings, *env_warnings):
        supervisor.say(f'warning: {text}', error=True)
    supervisor.say(f'run {plan.run_id}: parameters {params.path}; ROS_DOMAIN_ID '
                   f'{env.get(DOMAIN_ENV, "(unset: 0)")}, {DISCOVERY_ENV} {env[DISCOVERY_ENV]}')
    if args.dry_run:
        for spec in NODES:
            print(shlex.join(plan.command(spec, executables[spec.name])))
        return EXIT_OK

    started = time.monotonic()
    code = supervisor.run()
    policy = supervisor.policy
    elapsed = time.monotonic() - started
    state = ('failed' if policy.failures else 'completed' if policy.complete else 'interrupted'
             if policy.interrupted_by is not None else 'ended')
    supervisor.say(f'{state} after {elapsed:.1f} s')
    if outcome is not None:
        outcome.append(state)
    for failure in policy.failures:
        print(f'{PROG}: error: {failure}', file=sys.stderr)
    with contextlib.suppress(BrokenPipeError, ValueError):
        for line in summary_lines(plan, cwd, reel):
            print(line, flush=True)
    return code


if __name__ == '__main__':
    sys.exit(main())
