"""``idrrl-offline RUN_DIR BAG...``: the learner's regression test from recorded bags alone.

Pure: no rclpy, no simulator. A recorded episode (one episode bag of the recorder,
``bags/<run_id>/<k>/``) is fed to the learner restored as it was before that episode
(:meth:`~idrrl_learner.online.OnlineLearner.at_episode`: ``checkpoints/<episode>.npz``, which
the run keeps with ``keep_checkpoints: all``), and every action it selects is compared with
the command the live learner sent at that step.

Feeding. The episode's ``/joint_states``, ``/ball/odom`` and ``/reward`` are assembled into
steps the way the learner node assembles them: one step per stamp that all three carry
(re-publications of a stamp are dropped, as ``duplicate_stamp`` in the node; a stamp missing a
part is skipped and counted), in stamp order; the state is the arm task's declared fields
(:mod:`idrrl_learner.arm_tasks`; the task from the bag's ``domain`` tag: 'arm-code' is the
code's 9 variables, else the text's 12: the joint angles and velocities of
``arm_sim.physics.USED_JOINTS`` found by name, then ball x, y, vx, vy). The first step (status
START) starts the episode, each later one is a :meth:`step` with its reward, ``terminated``
(status 1) and ``truncated`` (status 2). So the learner also *learns* as it goes: the action at
step t depends on the updates of steps before t, and the check covers acting and updating.

Commands. The k-th command of the episode (``/acceleration_controller/commands``, in log-time
order) answers its k-th non-final step, which is how the lockstep graph runs (one command per
state; the final state gets none). A command is the action whose one non-zero entry it holds
(``2j`` for ``+a`` on used joint j, ``2j + 1`` for ``-a``), whatever the magnitude ``a``. When
the replayed action differs, the mismatch is reported with its step, and the learner then acts
with the recorded action (:meth:`~idrrl_learner.online.OnlineLearner.replace_action`), so that
it keeps following the recorded trajectory and later steps stay comparable.

Exploration: restored, not switched off. The issue asked for "exploration off"; that is not
enough for a deterministic replay here, because even greedy selection draws random numbers:
ties between equal Q-values (every state of an untrained learner) are broken uniformly. The
checkpoint holds the exploration generator's state (:mod:`idrrl_learner.checkpoint`), and
:meth:`~idrrl_learner.agents.ReuseAgent.select` draws the same numbers in the same order given
the same Q-values, so the restored learner reproduces every action of the run, explorative
ones included. No evaluation episodes are needed, and every step is compared, not only the
greedy ones.

Beyond the actions, when the episode ended in the recording: its return, steps, dimension and
unchanged fraction must equal its ``episodes.csv`` row, and the learner after it must equal
the run's checkpoint from before the next episode (weights, levels, exploration state and
fitted reducer, bit for bit; also after the switch from the demonstration phase).

Which learner episode a bag is: the recorder's run index (or the bag's ``/reward`` ``vector.z``)
gives the simulator's episode number, matched with the ``source_episode`` column of
``episodes.csv``; ``--episode`` overrides it for a single bag. A partial bag (the recorder
joined mid-episode) cannot be checked and is reported as skipped. Reward shaping by human
feedback (issue 6 section 1) is not reproduced: a run that folded annotations in will mismatch.

Exit status: 0 every checked episode matched, 1 a mismatch, 2 bad input (a missing or
unreadable run directory, bag or checkpoint; nothing checked).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml

from idrrl_bags.errors import RecordingError, ReplayError
from idrrl_bags.layout import INDEX_NAME, METADATA_NAME
from idrrl_bags.reader import messages, open_bag
from idrrl_bags.run_index import RunIndex
from idrrl_common.cli import ArgumentParser
from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.arm_description import task_of_domain
from idrrl_interfaces.cdr import default_typestore
from idrrl_learner.agents import ReuseAgent
from idrrl_learner.arm_tasks import ArmTask, JointStateError, arm_task
from idrrl_learner.checkpoint import load_agent
from idrrl_learner.episode_log import read_episodes
from idrrl_learner.errors import IdrrlError
from idrrl_learner.online import OnlineLearner
from idrrl_learner.run_directory import RunDirectory

PROG = 'idrrl-offline'
EXIT_OK = 0
EXIT_MISMATCH = 1
EXIT_BAD_INPUT = 2
MAX_SHOWN = 20

_STATE_TOPICS = (interfaces.JOINT_STATES, interfaces.BALL_ODOM, interfaces.REWARD)


class OfflineError(IdrrlError):
    """A run directory, bag or checkpoint cannot be used for the offline check."""


# --------------------------------------------------------------------------------------------
# Reading a recorded episode
# --------------------------------------------------------------------------------------------

class RecordedStep(NamedTuple):
    """One assembled step: the state at ``stamp_ns`` and the /reward that came with it."""

    stamp_ns: int
    state: np.ndarray
    reward: float
    status: int
    sim_episode: int


@dataclass(frozen=True)
class RecordedEpisode:
    """What one episode bag holds for the learner: its steps and the commands sent."""

    path: Path
    steps: tuple[RecordedStep, ...]
    commands: tuple[int | None, ...]
    """Action index of each command in log-time order; None for a command that is no action."""
    duplicates: int = 0
    """Messages whose stamp their topic had already delivered (re-publications)."""
    incomplete: int = 0
    """Stamps without all three parts (skipped)."""

    @property
    def sim_episode(self) -> int | None:
        return self.steps[0].sim_episode if self.steps else None

    @property
    def partial(self) -> bool:
        """The recording does not begin with the episode's START state."""
        return not self.steps or self.steps[0].status != interfaces.STATUS_START


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


TEXT_TASK = arm_task('text')


def _joint_part(msg: Any, where: str, task: ArmTask = TEXT_TASK) -> np.ndarray:
    try:
        values = task.layout.read_joint_state(msg.name, list(msg.position),
                                              list(msg.velocity))
    except JointStateError as err:
        raise OfflineError(f'{where}: {err.detail}') from None
    return np.array(values, dtype=np.float64)


def _ball_part(msg: Any, task: ArmTask = TEXT_TASK) -> np.ndarray:
    p, v = msg.pose.pose.position, msg.twist.twist.linear
    return np.array(task.layout.ball_values(p.x, p.y, v.x, v.y), dtype=np.float64)


def bag_task(path: Path) -> ArmTask:
    """The arm task a bag was recorded from: its ``domain`` tag ('arm-code': the code's),
    else the text's."""
    try:
        doc = yaml.safe_load((path / METADATA_NAME).read_text(encoding='utf-8'))
        custom = doc['rosbag2_bagfile_information'].get('custom_data') or {}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as err:
        msg = f'{path / METADATA_NAME} is unreadable: {err}'
        raise OfflineError(msg) from err
    name = task_of_domain(custom.get('domain'))
    return TEXT_TASK if name == 'text' else arm_task(name)


def read_recorded_episode(bag: str | Path, task: ArmTask | None = None) -> RecordedEpisode:
    """Decode what the learner needs from one episode bag (:class:`OfflineError`); the
    state and commands are those of ``task`` (default: the bag's own, :func:`bag_task`)."""
    path = Path(bag)
    if not (path / METADATA_NAME).is_file():
        msg = f'{path} is not a closed bag directory (no {METADATA_NAME})'
        raise OfflineError(msg)
    task = bag_task(path) if task is None else task
    typestore = default_typestore()
    parts: dict[str, dict[int, Any]] = {t: {} for t in _STATE_TOPICS}
    commands: list[int | None] = []
    duplicates = 0
    try:
        for m in messages(open_bag(path), (*_STATE_TOPICS, interfaces.COMMANDS)):
            msg = typestore.deserialize_cdr(m.data, m.type_name)
            if m.topic == interfaces.COMMANDS:
                commands.append(task.action_of_command(msg.data))
                continue
            stamp = _stamp(msg.header)
            by_stamp = parts[m.topic]
            if stamp in by_stamp:
                duplicates += 1
                continue
            by_stamp[stamp] = msg
    except OfflineError:
        raise
    except ReplayError as err:  # unreadable, or a corrupt chunk met on the way
        raise OfflineError(str(err)) from err
    except Exception as err:  # undecodable CDR (rosbags raises several types)
        msg_ = f'bag {path} is unreadable or corrupt: {type(err).__name__}: {err}'
        raise OfflineError(msg_) from err
    stamps = set().union(*(set(p) for p in parts.values()))
    complete = sorted(s for s in stamps if all(s in p for p in parts.values()))
    steps = []
    for s in complete:
        where = f'{path} at stamp {s} ns'
        reward = parts[interfaces.REWARD][s].vector
        state = np.concatenate([_joint_part(parts[interfaces.JOINT_STATES][s], where, task),
                                _ball_part(parts[interfaces.BALL_ODOM][s], task)])
        values = (reward.x, reward.y, reward.z)
        if not (np.all(np.isfinite(state)) and all(math.isfinite(v) for v in values)):
            msg_ = f'{where}: a non-finite state or reward'
            raise OfflineError(msg_)
        steps.append(RecordedStep(s, state, float(reward.x), int(reward.y), int(reward.z)))
    return RecordedEpisode(path, tuple(steps), tuple(commands), duplicates,
                           len(stamps) - len(complete))


# --------------------------------------------------------------------------------------------
# Checking
# --------------------------------------------------------------------------------------------

class Mismatch(NamedTuple):
    """A decision whose replayed action is not the recorded one."""

    step: int
    """0-based decision of the episode (0: the action at the START state)."""
    stamp_ns: int
    recorded: int | None
    """The recorded command's action; None if the command was no action or is missing."""
    replayed: int


@dataclass
class EpisodeCheck:
    """The outcome of checking one recorded episode."""

    bag: Path
    episode: int | None
    """The learner's episode number (row of episodes.csv)."""
    sim_episode: int | None
    decisions: int = 0
    commands: int = 0
    mismatches: list[Mismatch] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    """Other disagreements: command count, CSV row, the next checkpoint."""
    notes: list[str] = field(default_factory=list)
    """What was checked beyond the actions, and what could not be."""
    skipped: str = ''
    """Why the episode could not be checked at all ('' when it was)."""

    @property
    def ok(self) -> bool:
        return not self.mismatches and not self.problems and not self.skipped


def replay_episode(learner: OnlineLearner, recorded: RecordedEpisode,
                   check: EpisodeCheck) -> bool:
    """Feed ``recorded`` to ``learner``, filling ``check``; True if the episode ended."""
    steps = recorded.steps
    first = steps[0]
    action = learner.start_episode(first.state, stamp_ns=first.stamp_ns,
                                   source_episode=first.sim_episode)
    for i, step in enumerate(steps[1:], start=1):
        _compare(learner, recorded, check, action, steps[i - 1].stamp_ns)
        if step.status == interfaces.STATUS_START:
            check.problems.append(f'a second START at stamp {step.stamp_ns} ns, step {i}')
            return False
        next_action = learner.step(step.reward, step.state,
                                   step.status == interfaces.STATUS_TERMINATED,
                                   step.status == interfaces.STATUS_TRUNCATED,
                                   stamp_ns=step.stamp_ns)
        if next_action is None:
            if i != len(steps) - 1:
                check.problems.append(f'{len(steps) - 1 - i} step(s) recorded after the end '
                                      f'of the episode (stamp {step.stamp_ns} ns)')
            return True
        action = next_action
    # The recording stopped mid-episode: the last state's command may still have been recorded.
    if check.decisions < len(recorded.commands):
        _compare(learner, recorded, check, action, steps[-1].stamp_ns)
    return False


def _compare(learner: OnlineLearner, recorded: RecordedEpisode, check: EpisodeCheck,
             action: int, stamp_ns: int) -> None:
    """Compare decision ``check.decisions`` with its command; follow the recorded one."""
    k = check.decisions
    check.decisions += 1
    want = recorded.commands[k] if k < len(recorded.commands) else None
    if want != action:
        check.mismatches.append(Mismatch(k, stamp_ns, want, action))
        if want is not None:
            learner.replace_action(want)


def agent_differences(a: ReuseAgent, b: ReuseAgent) -> list[str]:
    """Where two agents differ (kind, levels, weights, exploration state, reducers)."""
    out = []
    if a.kind != b.kind or a.dims != b.dims:
        return [f'a {a.kind!r} agent over d = {a.dims}, the checkpoint has a {b.kind!r} agent '
                f'over d = {b.dims}']
    if not np.array_equal(a.level_of, b.level_of):
        out.append(f'level {a.level_of.tolist()} != {b.level_of.tolist()}')
    if not np.array_equal(a.episodes_in_level, b.episodes_in_level):
        out.append(f'episodes in level {a.episodes_in_level.tolist()} != '
                   f'{b.episodes_in_level.tolist()}')
    for j, (la, lb) in enumerate(zip(a.levels, b.levels, strict=True)):
        if not np.array_equal(la.weights, lb.weights):
            n = int(np.count_nonzero(la.weights != lb.weights))
            out.append(f'weights of level d={a.dims[j]} differ in {n} entries')
    if a.rng.bit_generator.state != b.rng.bit_generator.state:
        out.append('the exploration generator states differ')
    for i, (ra, rb) in enumerate(zip(a.reducers, b.reducers, strict=True)):
        if not _same_reducer(ra.state_dict(), rb.state_dict()):
            out.append(f'reducer {i} ({ra.kind}) differs')
    return out


def _same_reducer(sa: dict[str, Any], sb: dict[str, Any]) -> bool:
    """Two fitted reducers are the same fit (see :func:`_same_fit`).

    PCA's eigenvectors of a zero eigenvalue (a variable constant in the demonstrations, such
    as the arm's fixed joint) are defined only up to a rotation of their subspace, which
    another machine's rounding picks differently; the codes along them are 0 for every state
    that keeps those variables constant. Only the eigenvectors of non-zero eigenvalues are
    compared, to 1e-8.
    """
    if sa.keys() != sb.keys():
        return False
    skip: set[str] = set()
    if str(np.asarray(sa.get('kind'))) == 'pca' and 'eigenvalues' in sa:
        ev = np.asarray(sa['eigenvalues'], dtype=np.float64)
        defined = ev > 1e-9 * max(float(ev.max()), 1e-300)
        ca, cb = np.asarray(sa['components']), np.asarray(sb['components'])
        # An eigenvector is only as precise as the gaps around its eigenvalue make it: the
        # fixture run differs by 5e-10 between two machines; 1e-8 allows for that, nothing
        # of a different fit would come that close.
        if ca.shape != cb.shape or not np.allclose(ca[defined], cb[defined], rtol=0.0,
                                                   atol=1e-8):
            return False
        skip.add('components')
    return all(_same_fit(sa[k], sb[k]) for k in sa if k not in skip)


def _same_fit(x: object, y: object) -> bool:
    """Equal reducer entries; float arrays to rounding (1e-9 relative, 1e-12 absolute).

    A reducer is refitted on the replayed demonstrations, and an eigendecomposition of the
    same data rounds differently on another CPU (numpy's and OpenBLAS's SIMD kernels): a run
    recorded on one machine and checked on another differs there in the last bits. Its
    weights and every replayed action must still be exactly equal.
    """
    ax, ay = np.asarray(x), np.asarray(y)
    if ax.dtype.kind == 'f' and ay.dtype.kind == 'f' and ax.shape == ay.shape:
        return bool(np.allclose(ax, ay, rtol=1e-9, atol=1e-12))
    return bool(np.array_equal(ax, ay))


def _csv_rows(run: RunDirectory) -> dict[int, dict[str, str]]:
    if not run.episodes_csv.exists():
        return {}
    # A replayed episode (resume after a lost commit) keeps its last row: the committed one.
    return {int(r['episode']): r for r in read_episodes(run.episodes_csv)}


def learner_episode(rows: dict[int, dict[str, str]], sim_episode: int | None) -> int:
    """The learner episode whose ``source_episode`` is ``sim_episode`` (:class:`OfflineError`)."""
    if sim_episode is None:
        msg = 'the bag names no simulator episode; give --episode'
        raise OfflineError(msg)
    found = sorted(k for k, r in rows.items() if r.get('source_episode') == str(sim_episode))
    if len(found) != 1:
        what = 'no' if not found else f'{len(found)} ({found})'
        msg = (f'episodes.csv has {what} learner episode(s) of simulator episode '
               f'{sim_episode}; give --episode')
        raise OfflineError(msg)
    return found[0]


def check_episode(run: RunDirectory, bag: str | Path, episode: int | None = None, *,
                  rows: dict[int, dict[str, str]] | None = None) -> EpisodeCheck:
    """Check one episode bag against the run (see the module docstring).

    ``episode`` is the learner's episode number; None finds it from the simulator episode.
    Raises :class:`OfflineError` for unusable input (including a missing checkpoint).
    """
    rows = _csv_rows(run) if rows is None else rows
    recorded = read_recorded_episode(bag)
    if episode is None and recorded.steps:
        episode = learner_episode(rows, recorded.sim_episode)
    check = EpisodeCheck(Path(bag), episode, recorded.sim_episode,
                         commands=len(recorded.commands))
    if recorded.partial or episode is None:
        check.skipped = ("the recording does not start with the episode's START state "
                         '(a partial episode)')
        return check
    try:
        learner = OnlineLearner.at_episode(run, episode)
    except IdrrlError as err:
        raise OfflineError(str(err)) from err
    phase = f'{learner.phase} {learner.agent.kind}'
    ended = replay_episode(learner, recorded, check)
    if check.decisions != len(recorded.commands):
        check.problems.append(f'{check.decisions} decisions but {len(recorded.commands)} '
                              'commands recorded')
    check.notes.append(phase)
    if not ended:
        check.notes.append('the recording stops before the episode ends: no CSV/checkpoint '
                           'comparison')
        return check
    _check_outcome(run, learner, rows.get(episode), check)
    return check


def _check_outcome(run: RunDirectory, learner: OnlineLearner, row: dict[str, str] | None,
                   check: EpisodeCheck) -> None:
    rec = learner.last_record
    if rec is None:  # ended is True only after the learner recorded the episode
        return
    if row is None:
        check.notes.append('no episodes.csv row to compare with')
    else:
        got = {'return': repr(float(rec.episode_return)), 'steps': str(rec.steps),
               'dim': str(rec.dim), 'unchanged_fraction': repr(float(rec.unchanged_fraction)),
               'reason': rec.reason}
        diff = [f'{k} {v} != {row.get(k)}' for k, v in got.items() if row.get(k) != v]
        if diff:
            check.problems.append('episodes.csv row differs: ' + ', '.join(diff))
        else:
            check.notes.append(f'return {rec.episode_return:g} and {rec.steps} steps as in '
                               'episodes.csv')
    nxt = run.episode_checkpoint(learner.episodes_done)
    if not nxt.is_file():
        check.notes.append(f'no {nxt.parent.name}/{nxt.name} to compare the learner with')
        return
    diff = agent_differences(learner.agent, load_agent(nxt))
    if diff:
        check.problems.append(f'the learner after the episode differs from {nxt.name}: '
                              + '; '.join(diff))
    else:
        check.notes.append(f'learner after the episode equals {nxt.parent.name}/{nxt.name}')


def episode_bags(paths: Iterable[str | Path]) -> list[Path]:
    """Episode bag directories: a recorder run directory (index.json) gives its bags."""
    out: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir() and (path / INDEX_NAME).is_file() and not (path / METADATA_NAME).exists():
            try:
                index = RunIndex.load(path)
            except RecordingError as err:
                raise OfflineError(f'{path}: {err}') from err
            out += [index.run_dir / e.path for e in index.episodes]
        elif path.exists():
            out.append(path)
        else:
            msg = f'bag {str(path)!r} does not exist'
            raise OfflineError(msg)
    return out


def check_run(run_dir: str | Path, bags: Iterable[str | Path],
              episode: int | None = None) -> list[EpisodeCheck]:
    """Check every episode bag of ``bags`` against the learner run ``run_dir``."""
    run = RunDirectory(Path(run_dir))
    if not run.sidecar.is_file():
        msg = f'{run.path} is not a learner run directory (no {run.sidecar.name})'
        raise OfflineError(msg)
    paths = episode_bags(bags)
    if episode is not None and len(paths) != 1:
        msg = f'--episode needs exactly one episode bag, got {len(paths)}'
        raise OfflineError(msg)
    rows = _csv_rows(run)
    return [check_episode(run, p, episode, rows=rows) for p in paths]


def format_check(check: EpisodeCheck) -> list[str]:
    head = (f'episode {check.episode} (sim episode {check.sim_episode}, {check.bag}): ')
    if check.skipped:
        return [head + 'skipped: ' + check.skipped]
    verdict = 'OK' if check.ok else 'MISMATCH'
    lines = [head + f'{verdict}: {check.decisions - len(check.mismatches)} of '
             f'{check.decisions} actions equal the recorded commands'
             + (f'; {"; ".join(check.notes)}' if check.notes else '')]
    for m in check.mismatches[:MAX_SHOWN]:
        lines.append(f'  step {m.step} (stamp {m.stamp_ns / 1e9:.2f} s): recorded '
                     f'{"no action" if m.recorded is None else f"action {m.recorded}"}, '
                     f'replayed action {m.replayed}')
    if len(check.mismatches) > MAX_SHOWN:
        lines.append(f'  ... and {len(check.mismatches) - MAX_SHOWN} more')
    lines += [f'  {p}' for p in check.problems]
    return lines


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=PROG, description=(
            "Offline regression of the learner: feed recorded episodes to the learner "
            "restored from the checkpoint taken before each (the run must keep them: "
            "keep_checkpoints all) and compare its actions with the recorded commands. "
            'No simulator, no ROS graph.'),
        epilog='Exit status: 0 all equal, 1 a mismatch, 2 bad input.')
    parser.add_argument('run_dir', metavar='RUN_DIR', help='the learner run (runs/<run_id>)')
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='episode bag directories, or the recorder run (bags/<run_id>)')
    parser.add_argument('--episode', type=int, default=None,
                        help="the learner episode of a single bag (default: found from the "
                             "simulator episode number in episodes.csv)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; ``argv`` excludes the program name (like argparse)."""
    args = build_parser().parse_args(argv)
    try:
        checks = check_run(args.run_dir, args.bags, args.episode)
    except (OfflineError, IdrrlError, RecordingError) as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    for check in checks:
        for line in format_check(check):
            print(line)
    checked = [c for c in checks if not c.skipped]
    bad = [c for c in checked if not c.ok]
    print(f'{len(checked)} episode(s) checked, {len(bad)} with mismatches, '
          f'{len(checks) - len(checked)} skipped')
    if not checked:
        return EXIT_BAD_INPUT
    return EXIT_MISMATCH if bad else EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
