"""The run plan: everything decided before a process starts (:func:`make_plan`).

Each child runs ``EXE --ros-args --params-file FILE [-p name:=value ...]`` (:func:`node_command`):
the one parameters file, then what bringup sets (``-p`` after the file: they win):

| node | ``ros2 run`` | section | set by bringup |
|---|---|---|---|
| ``recorder`` | ``idrrl_bags recorder`` | ``recorder:`` | ``run_id``, ``bags_root`` |
| ``arm_sim`` | ``arm_sim arm_sim`` | ``arm_sim:`` | ``max_episodes`` (1), |
| | | | ``start_subscribers`` (3), ``first_episode`` (5) |
| ``learner`` | ``idrrl_learner learner`` | ``learner:`` | ``run_id``, ``runs_root``, |
| | | | ``max_episodes`` (1), ``command_subscribers`` (2), |
| | | | ``feedback.bags_root`` (4) |

(1) Only with ``--episodes``. (2) 2 (the simulator and the recorder: the learner holds its first
command until both are matched, so that the recorder has it too), unless the file sets it.
(3) 1 (the recorder: the simulator begins its first episode only once the recorder's
subscriptions are matched, so that the recorder gets the first start event and start state as
they are published, not the event alone from the transient-local history and the state seconds
later from a re-publication: that opened a spurious partial episode), unless the file sets it
or gives the recorder ``topics`` without all of :data:`~idrrl_bringup.nodes.SIM_START_TOPICS`.
(4) The recorder's bags root, unless the file sets it: annotations are resolved against the
bags this bringup records. (5) Only when the learner resumes (``resume: true``), unless the
file sets it: the run's committed episode count (``learner.json``) + 1, so that the simulator
numbers its episodes on and continues the run's sequence of start states instead of replaying
the first ones.

The run id is ``--run-id``, else a ``run_id`` the file gives the learner and/or the recorder
(they must agree), else the UTC start time (``20250131T235959Z``); the learner writes
``<runs_root>/<id>/`` and the recorder ``<bags_root>/<id>/``, so the two directories of a run
have the same name. Roots are ``--runs-root`` / ``--bags-root``, else the file's ``runs_root`` /
``bags_root``, else ``runs`` and ``bags``, made absolute against the current directory. A new
run refuses an existing ``<runs_root>/<id>`` (the learner would); with ``resume: true`` in the
learner section it must exist. Any of these problems: a :class:`BringupError` (exit status 2,
nothing started).

Environment of the children (:func:`child_environment`): bringup's own, with ``ROS_DOMAIN_ID``
from ``--domain-id`` if given and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the caller
set the variable (a warning if it is ``SUBNET``: DDS discovery then multicasts on the lab
network), plus ``PYTHONUNBUFFERED=1``. (The supervisor adds each child's notification
descriptor, ``IDRRL_NOTIFY_FD``.)
"""

from __future__ import annotations

import datetime
import json
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from idrrl_bringup.nodes import (
    DISCOVERY_ENV,
    DOMAIN_ENV,
    LEARNER,
    MAX_DOMAIN_ID,
    MAX_SAFE_DOMAIN_ID,
    RECORDER,
    SIM,
    SIM_START_TOPICS,
    BringupError,
    NodeSpec,
)
from idrrl_bringup.params_check import ParamsFile
from idrrl_interfaces import run_ids
from idrrl_interfaces.run_ids import new_run_id


def check_run_id(run_id: str) -> str:
    return run_ids.check_run_id(run_id, BringupError, 'run id',
                                ' (it names runs/<id> and bags/<id>)')


def ros_param_value(value: Any) -> str:
    """``value`` as the YAML of a ``-p name:=value`` argument (rcl parses it as YAML).

    Strings are always single-quoted so that ``123`` or ``true`` stay strings.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            msg = f'cannot pass the non-finite value {value!r} as a ROS parameter'
            raise BringupError(msg)
        mantissa, e, exponent = repr(value).partition('e')
        if '.' not in mantissa:
            # YAML 1.1 readers (PyYAML) take 1e-05 for a string; 1.0e-05 is a float everywhere.
            mantissa += '.0'
        return mantissa + e + exponent
    if isinstance(value, str | os.PathLike):
        return "'" + os.fspath(value).replace("'", "''") + "'"
    msg = f'cannot pass {value!r} ({type(value).__name__}) as a ROS parameter'
    raise BringupError(msg)


def node_command(executable: str | os.PathLike[str], params_file: str | os.PathLike[str],
                 overrides: Mapping[str, Any] | None = None) -> list[str]:
    """``EXE --ros-args --params-file FILE -p name:=value ...`` (later arguments win in rcl)."""
    argv = [os.fspath(executable), '--ros-args', '--params-file', os.fspath(params_file)]
    for name, value in (overrides or {}).items():
        argv += ['-p', f'{name}:={ros_param_value(value)}']
    return argv


@dataclass(frozen=True)
class RunPlan:
    """Everything decided before a process starts (see :func:`make_plan`)."""

    params: ParamsFile
    run_id: str
    runs_root: Path
    bags_root: Path
    episodes: int | None
    overrides: Mapping[str, Mapping[str, Any]]
    warnings: tuple[str, ...] = ()

    @property
    def run_dir(self) -> Path:
        return self.runs_root / self.run_id

    @property
    def episodes_csv(self) -> Path:
        return self.run_dir / 'episodes.csv'

    @property
    def bag_dir(self) -> Path:
        return self.bags_root / self.run_id

    def command(self, node: NodeSpec, executable: str | os.PathLike[str]) -> list[str]:
        return node_command(executable, self.params.path, self.overrides.get(node.name, {}))


def _from_file(params: ParamsFile, node: str, name: str, kind: type) -> Any:
    value = params.value(node, name)
    if value is not None and not isinstance(value, kind):
        msg = (f'{params.path}: {node}.{name} = {value!r} must be a {kind.__name__}')
        raise BringupError(msg)
    return value


def make_plan(params: ParamsFile, *, run_id: str | None = None,
              runs_root: str | os.PathLike[str] | None = None,
              bags_root: str | os.PathLike[str] | None = None, episodes: int | None = None,
              cwd: Path | None = None, now: datetime.datetime | None = None,
              exists: Callable[[Path], bool] = Path.exists,
              task: str | None = None, seed: int | None = None) -> RunPlan:
    """Decide the run id, the directories and the per-node overrides; see the module doc.

    Raises:
        BringupError: an invalid or inconsistent run id, episode count or run directory.
    """
    cwd = cwd or Path.cwd()
    warnings: list[str] = []
    file_ids = {n: _from_file(params, n, 'run_id', str) for n in (LEARNER, RECORDER)}
    given = {n: v for n, v in file_ids.items() if v}
    if run_id is None:
        if len(set(given.values())) > 1:
            msg = (f'{params.path}: learner.run_id {file_ids[LEARNER]!r} and recorder.run_id '
                   f'{file_ids[RECORDER]!r} differ; a run has one id (or use --run-id)')
            raise BringupError(msg)
        run_id = next(iter(given.values()), None) or new_run_id(now)
    check_run_id(run_id)

    def root(cli: Any, node: str, name: str, default: str) -> Path:
        chosen = cli if cli is not None else _from_file(params, node, name, str) or default
        path = Path(chosen).expanduser()
        return path if path.is_absolute() else cwd / path

    runs = root(runs_root, LEARNER, 'runs_root', 'runs')
    bags = root(bags_root, RECORDER, 'bags_root', 'bags')

    if episodes is not None and (isinstance(episodes, bool) or episodes < 0):
        msg = f'--episodes {episodes!r} is invalid: expected an integer >= 0 (0: unlimited)'
        raise BringupError(msg)
    sim_max = _from_file(params, SIM, 'max_episodes', int)
    learner_max = _from_file(params, LEARNER, 'max_episodes', int)
    if episodes is None and (sim_max or 0) and (learner_max or 0) > (sim_max or 0):
        warnings.append(f'learner.max_episodes {learner_max} > arm_sim.max_episodes {sim_max}: '
                        'the learner cannot finish; the run will fail after the simulator ends '
                        '(use --episodes N to set both)')
    effective_max = episodes if episodes is not None else learner_max
    if _from_file(params, LEARNER, 'shutdown_when_done', bool) is False:
        warnings.append('learner.shutdown_when_done is false: the run does not end by itself; '
                        'stop it with Ctrl-C')
    elif effective_max == 0 or (effective_max is None and episodes is None):
        warnings.append('learner.max_episodes is 0 (unlimited): the run does not end by itself; '
                        'stop it with Ctrl-C')

    run_dir = runs / run_id
    first_episode: int | None = None
    resume = bool(_from_file(params, LEARNER, 'resume', bool))
    if resume:
        if not exists(run_dir):
            msg = f'learner.resume is true but the run directory {run_dir} does not exist'
            raise BringupError(msg)
        first_episode, why = resumed_first_episode(run_dir)
        if first_episode is None:
            warnings.append(f'{why}: the simulator starts at episode 1 and replays the run\'s '
                            'first start states (the learner checks the run itself)')
    elif exists(run_dir):
        msg = (f'the run directory {run_dir} exists already: choose another --run-id (or set '
               'resume: true in the learner section to continue it)')
        raise BringupError(msg)

    overrides: dict[str, dict[str, Any]] = {
        RECORDER: {'run_id': run_id, 'bags_root': str(bags)},
        SIM: {},
        LEARNER: {'run_id': run_id, 'runs_root': str(runs)},
    }
    if params.value(LEARNER, 'command_subscribers') is None:
        # The simulator and the recorder: otherwise the learner's first commands can go out
        # while only the simulator is matched, and the recorder misses them.
        overrides[LEARNER]['command_subscribers'] = 2
    recorded = params.value(RECORDER, 'topics')
    if params.value(SIM, 'start_subscribers') is None and (
            not isinstance(recorded, list) or set(SIM_START_TOPICS) <= set(recorded)):
        # The recorder, started first: otherwise the simulator's first start state can go out
        # before the recorder is matched, and the recorder opens a partial episode instead.
        # (A recorder that leaves one of these topics out would never be counted.)
        overrides[SIM]['start_subscribers'] = 1
    if params.value(LEARNER, 'feedback.bags_root') is None:
        # The learner resolves annotations against the bags this run's recorder writes (and
        # its earlier runs under the same root), wherever bringup was started from.
        overrides[LEARNER]['feedback.bags_root'] = str(bags)
    if episodes is not None:
        overrides[SIM]['max_episodes'] = episodes
        overrides[LEARNER]['max_episodes'] = episodes
    if first_episode is not None and params.value(SIM, 'first_episode') is None:
        # The resumed run continues: the simulator numbers its episodes on from those done
        # and draws their start states, not the run's first ones again.
        overrides[SIM]['first_episode'] = first_episode
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            msg = f'--seed {seed!r} is invalid: expected an integer >= 0'
            raise BringupError(msg)
        # One seed for the run: the simulator's starts and the learner's tables and choices.
        overrides[SIM]['seed'] = seed
        overrides[LEARNER]['seed'] = seed
    _agree_on_task(params, task, overrides)
    return RunPlan(params, run_id, runs, bags, episodes, overrides, tuple(warnings))


def resumed_first_episode(run_dir: Path) -> tuple[int | None, str]:
    """The simulator's first episode for resuming ``run_dir``: the committed episode count of
    its ``learner.json`` + 1 (the learner resumes after those), or (None, why not)."""
    sidecar = run_dir / 'learner.json'
    try:
        meta = json.loads(sidecar.read_text(encoding='utf-8'))
        done = meta['episodes_done']
    except (OSError, UnicodeDecodeError, ValueError, TypeError, KeyError) as err:
        return None, f'cannot read the episodes done from {sidecar} ({type(err).__name__})'
    if isinstance(done, bool) or not isinstance(done, int) or done < 0:
        return None, f'{sidecar} has episodes_done = {done!r}, not an integer >= 0'
    return done + 1, ''


ARM_TASK_DOMAINS = {'text': '', 'code': 'arm-code'}  # the recorder's domain tag per arm task


def _agree_on_task(params: ParamsFile, task: str | None,
                   overrides: dict[str, dict[str, Any]]) -> None:
    """One arm task for the three nodes: ``--task``, else the file's (simulator or learner).

    The simulator, the learner (``task``, ``noop``) and the recorder's bag tag (``domain``)
    must agree, or every command would be refused and the bags drawn as the other task.
    """
    if task is not None and task not in ARM_TASK_DOMAINS:
        msg = f'--task {task!r} is invalid: expected one of {", ".join(ARM_TASK_DOMAINS)}'
        raise BringupError(msg)
    sim_task = _from_file(params, SIM, 'task', str)
    learner_task = _from_file(params, LEARNER, 'task', str)
    if task is None:
        if sim_task and learner_task and sim_task != learner_task:
            msg = (f'{params.path}: arm_sim.task {sim_task!r} and learner.task '
                   f'{learner_task!r} differ; the learner must learn the simulator\'s task '
                   '(or use --task)')
            raise BringupError(msg)
        task = sim_task or learner_task or None
    if task is None:
        return
    if task not in ARM_TASK_DOMAINS:
        which = 'arm_sim.task' if sim_task else 'learner.task'
        msg = (f'{params.path}: {which} {task!r} is invalid: expected one of '
               f'{", ".join(ARM_TASK_DOMAINS)}')
        raise BringupError(msg)
    sim_noop = _from_file(params, SIM, 'noop', bool)
    learner_noop = _from_file(params, LEARNER, 'noop', bool)
    if sim_noop is not None and learner_noop is not None and sim_noop != learner_noop:
        msg = (f'{params.path}: arm_sim.noop {sim_noop} and learner.noop {learner_noop} differ; '
               'they must agree')
        raise BringupError(msg)
    noop = sim_noop if sim_noop is not None else learner_noop
    overrides[SIM]['task'] = task
    overrides[LEARNER]['task'] = task
    if noop is not None:
        overrides[SIM]['noop'] = noop
        overrides[LEARNER]['noop'] = noop
    domain = _from_file(params, RECORDER, 'domain', str)
    if domain and domain != ARM_TASK_DOMAINS[task]:
        msg = (f'{params.path}: recorder.domain {domain!r} does not match the arm task '
               f'{task!r} (expected {ARM_TASK_DOMAINS[task]!r})')
        raise BringupError(msg)
    if ARM_TASK_DOMAINS[task]:
        overrides[RECORDER]['domain'] = ARM_TASK_DOMAINS[task]


def child_environment(environ: Mapping[str, str], domain_id: int | None = None
                      ) -> tuple[dict[str, str], list[str]]:
    """The children's environment and the warnings about it (see the module docstring)."""
    env = dict(environ)
    warnings: list[str] = []
    if domain_id is not None:
        if isinstance(domain_id, bool) or not 0 <= domain_id <= MAX_DOMAIN_ID:
            msg = f'--domain-id {domain_id!r} is invalid: expected 0..{MAX_DOMAIN_ID}'
            raise BringupError(msg)
        if domain_id > MAX_SAFE_DOMAIN_ID:
            warnings.append(f'ROS domain {domain_id} > {MAX_SAFE_DOMAIN_ID}: its DDS ports may '
                            'collide with ephemeral ports on Linux')
        env[DOMAIN_ENV] = str(domain_id)
    discovery = env.get(DISCOVERY_ENV, '').strip()
    if not discovery:
        # Unset or empty means SUBNET to rmw: multicast discovery on every interface.
        env[DISCOVERY_ENV] = 'LOCALHOST'
    elif discovery.upper() == 'SUBNET':
        warnings.append(f'{DISCOVERY_ENV}=SUBNET: DDS discovery multicasts on the local network; '
                        'unset it (or set LOCALHOST) to stay on this machine')
    env['PYTHONUNBUFFERED'] = '1'
    return env, warnings


def resolve_executable(package: str, executable: str) -> Path:
    """``get_package_prefix(package)/lib/package/executable``, as ``ros2 run`` finds it."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    except ImportError as err:
        msg = 'ament_index_python is not importable: run inside the ROS / workspace environment'
        raise BringupError(msg) from err
    try:
        prefix = Path(get_package_prefix(package))
    except (PackageNotFoundError, ValueError, LookupError) as err:
        msg = (f'package {package!r} is not in the ament index (is the workspace built and '
               'sourced? make build; scripts/ws-env.sh ...)')
        raise BringupError(msg) from err
    path = prefix / 'lib' / package / executable
    if not path.is_file() or not os.access(path, os.X_OK):
        msg = f'no executable {executable!r} in {prefix / "lib" / package}'
        raise BringupError(msg)
    return path

