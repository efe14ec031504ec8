"""``idrrl-bringup``: the simulator, the learner and the recorder as one training run.

The project's own launcher (the PyPI ROS wheels ship neither ``ros2 launch`` nor
``launch_ros``). It starts three child processes, each resolved through the ament index exactly
as ``ros2 run`` resolves it (``get_package_prefix(pkg)/lib/pkg/exe``; nothing of ``arm_sim`` is
imported here), and gives all three ONE ROS 2 parameters file:

| node | ``ros2 run`` | section | set by bringup (``-p`` after the file: they win) |
|---|---|---|---|
| ``recorder`` | ``arm_sim recorder`` | ``recorder:`` | ``run_id``, ``bags_root`` |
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
or gives the recorder ``topics`` without all of :data:`SIM_START_TOPICS`. (4) The recorder's bags
root, unless the file sets it: annotations are resolved against the bags this bringup records.
(5) Only when the learner resumes (``resume: true``), unless the file sets it: the run's
committed episode count (``learner.json``) + 1, so that the simulator numbers its episodes on
and continues the run's sequence of start states instead of replaying the first ones.

Parameter names: every key of the file must be a parameter its node declares (a ``/**`` key:
one every node declares), or the run does not start (exit 2) and the message names the key and
the declared names closest to it. The learner's names come from its parameter table, the
simulator's from ``SimConfig``, the recorder's from its source (:func:`declared_parameters`).

Each child runs ``EXE --ros-args --params-file FILE [-p name:=value ...]``. The file is checked
before anything starts (:func:`parse_params`): it must exist and parse as YAML, every top-level
section must be one of the three node names (or ``/**``, which rcl applies to every node) and
hold a ``ros__parameters`` mapping, and no value may be null or a nested list. The run id is
``--run-id``, else a ``run_id`` the file gives the learner and/or the recorder (they must agree),
else the UTC start time (``20250131T235959Z``); the learner writes ``<runs_root>/<id>/`` and the
recorder ``<bags_root>/<id>/``, so the two directories of a run have the same name. Roots are
``--runs-root`` / ``--bags-root``, else the file's ``runs_root`` / ``bags_root``, else ``runs`` and
``bags``, made absolute against the current directory. A new run refuses an existing
``<runs_root>/<id>`` (the learner would); with ``resume: true`` in the learner section it must
exist. Any of these problems: a message on stderr and exit status 2, with nothing started.

Environment of the children: bringup's own, with ``ROS_DOMAIN_ID`` from ``--domain-id`` if given
and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the caller set the variable (a warning if
it is ``SUBNET``: DDS discovery then multicasts on the lab network), plus ``PYTHONUNBUFFERED=1``.

Start order (:data:`NODES`): the recorder; once it logs that it records (its subscriptions
exist), the simulator, which waits until they are matched before it publishes its first episode
(``start_subscribers``, (3) above); once the simulator logs its settings (its publishers exist)
and the recorder logs that it opened the first episode's bag (it receives the simulator's
states), the learner -- in lockstep nothing moves before the learner's first command, so the
recorder misses nothing however long DDS discovery takes. A log line that does not come within
``--ready-timeout-s`` is not waited for longer (a warning); a node that exits during the start
is a failure. Every line a child writes
(stdout and stderr) is printed on bringup's stdout prefixed with ``[node]``. The children run in
their own process groups, so a Ctrl-C in the terminal reaches bringup only and each child gets
exactly one SIGINT from it (a second SIGINT during a node's shutdown could interrupt its bag or
checkpoint writing); on Linux a child also gets SIGTERM should bringup itself die.

The run and its end (:class:`RunPolicy`, pure):

* the learner exiting 0 (``shutdown_when_done`` at ``max_episodes``) completes the run;
* the simulator exiting 0 (``shutdown_when_done`` at its ``max_episodes``) is expected; the
  learner then has ``--sim-done-grace-s`` to finish, else the run fails;
* any other exit -- a non-zero status, a signal, or the recorder ending at all -- is a failure
  naming the node;
* SIGINT / SIGTERM / SIGHUP to bringup interrupt the run.

Then the nodes still running are stopped in reverse start order, learner and simulator first,
the recorder last (so that it records everything they sent); a node that has logged that it
shuts down by itself (``shutdown_when_done``) first gets ``FINISH_TIMEOUT_S`` to do so (a
signal during its exit would kill it half-way); then SIGINT, after ``--stop-timeout-s``
SIGTERM, after 5 s more SIGKILL (:data:`ESCALATION`); a further Ctrl-C skips the wait of the
current step. The nodes close their bags and write their checkpoint on SIGINT and exit 0; a
node that exits otherwise while being stopped (or has to be killed) is a failure too. After a
completed run whose simulator is still up, bringup first waits ``SETTLE_S`` so that messages in
flight reach the recorder.

At the end bringup prints the run directory, the learning curve (``episodes.csv``, one row per
episode), the bag directory (one bag per episode, ``index.json``) and the command that opens the
reel annotator on the run. Exit status: 0 when the run completed or was interrupted and every
node stopped cleanly, 1 when a node failed (named on stderr), 2 when the run could not start.

Usage: ``ros2 run idrrl_learner idrrl-bringup [--params FILE] [--run-id ID] [--episodes N] ...``
(here: ``scripts/ws-env.sh scripts/ros2-run.sh idrrl_learner idrrl-bringup ...``). The default
parameters file is ``share/idrrl_learner/config/bringup.yaml`` (source:
``src/idrrl_learner/config/bringup.yaml``): 5 short lockstep episodes, recorded.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import math
import os
import re
import selectors
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, TextIO

import yaml

from idrrl_common.cli import ArgumentParser, positive_seconds
from idrrl_learner.errors import ConfigError

PROG = 'idrrl-bringup'
PACKAGE = 'idrrl_learner'
DEFAULT_PARAMS_NAME = 'bringup.yaml'
EXIT_OK = 0
EXIT_NODE_FAILED = 1
EXIT_CANNOT_START = 2

PARAMS_KEY = 'ros__parameters'
WILDCARD_SECTION = '/**'
DISCOVERY_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
DOMAIN_ENV = 'ROS_DOMAIN_ID'
# rmw accepts 0..232; Fast DDS's port formula keeps 0..101 clear of Linux's ephemeral ports.
MAX_DOMAIN_ID = 232
MAX_SAFE_DOMAIN_ID = 101

READY_TIMEOUT_S = 60.0
SIM_DONE_GRACE_S = 30.0
STOP_TIMEOUT_S = 20.0
TERM_TIMEOUT_S = 5.0
KILL_TIMEOUT_S = 5.0
# After a completed run with the simulator still up: time for in-flight messages to be recorded.
SETTLE_S = 1.0
# How long a node that announced its own shutdown may take before it is signalled (the
# simulator waits up to 2 s per publisher for its last messages to be acknowledged).
FINISH_TIMEOUT_S = 15.0
POLL_S = 0.1
# The reel annotator, resolved like ros2 run for the hint printed at the end.
REEL_PACKAGE = 'reel_annotator'
REEL_EXECUTABLE = 'reel'

# The two directory-name rules (learner: online.RunDirectory, recorder: recording.check_run_id);
# a run id must satisfy both.
_RUN_ID = re.compile(r'[A-Za-z0-9][A-Za-z0-9._-]{0,127}')


class BringupError(ConfigError):
    """The run cannot start: bad options, parameters file, run directory or installation."""


# --------------------------------------------------------------------------------------------
# The nodes
# --------------------------------------------------------------------------------------------

class StartCondition(NamedTuple):
    """A log line of ``node`` that must have appeared before the next node starts.

    ``pattern`` matches the message text only, whatever the console log format.
    """

    node: str
    pattern: re.Pattern[str]
    what: str


@dataclass(frozen=True)
class NodeSpec:
    """One child: its node name (= params section), ``ros2 run`` package and executable, what
    must have happened before it starts (``start_after``), and the log line with which it
    announces that it ends by itself (``finishing``)."""

    name: str
    package: str
    executable: str
    start_after: tuple[StartCondition, ...] = ()
    finishing: StartCondition | None = None


RECORDER = 'recorder'
SIM = 'arm_sim'
LEARNER = 'learner'

# The nodes' own log lines: the recorder logs 'recording N topic(s) into DIR' once its
# subscriptions exist, and '[partial ]episode K (sim episode E) -> DIR' when it opens a bag,
# i.e. once it receives the simulator's states; the simulator logs its settings ('...; commands
# on TOPIC') after creating its publishers, before its first state (which, with
# start_subscribers, waits until the recorder is matched).
RECORDER_SUBSCRIBED = StartCondition(
    RECORDER, re.compile(r'recording \d+ topic\(s\) into '), 'subscribed to the topics')
SIM_PUBLISHING = StartCondition(SIM, re.compile(r'; commands on /'), 'publishing')
RECORDER_RECEIVING = StartCondition(
    RECORDER, re.compile(r'episode \d+ \(sim episode (\d+|None)\) -> '),
    "recording the simulator's first episode")

# In start order. The simulator publishes its first episode only once the recorder is matched
# (start_subscribers, set by make_plan): DDS discovery between two processes can take a second
# or more on a loaded machine, and a recorder matched after the first publication got the
# transient-local start event at once but the volatile start state only from a re-publication
# seconds later, and gave up waiting for it (a spurious partial episode). The learner starts
# only once the recorder receives the simulator's states; in lockstep nothing moves before the
# learner's first command, so nothing is missed. (The learner, matched after the first
# publication, gets the first state from the sim's re-publication every lockstep_republish_s.)
# With shutdown_when_done both announce their end ('max_episodes = N episodes ended; shutting
# down', 'reached max_episodes = N (...): shutting down' or, with eval.stop_when_balanced,
# 'every start balances 60 s (...): shutting down', with eval.give_up_after 'no better greedy
# policy in N evaluations (...): shutting down'); a node that did is left to finish:
# a SIGINT during its exit, after rclpy's handlers are gone, would kill it mid-way.
SIM_FINISHING = StartCondition(SIM, re.compile(r'episodes ended; shutting down'),
                               'shutting down')
LEARNER_FINISHING = StartCondition(
    LEARNER, re.compile(
        r'(reached max_episodes|every start balances|no better greedy policy) .*: shutting down'),
    'shutting down')
NODES: tuple[NodeSpec, ...] = (
    NodeSpec(RECORDER, 'arm_sim', 'recorder'),
    NodeSpec(SIM, 'arm_sim', 'arm_sim', (RECORDER_SUBSCRIBED,), SIM_FINISHING),
    NodeSpec(LEARNER, PACKAGE, 'learner', (SIM_PUBLISHING, RECORDER_RECEIVING),
             LEARNER_FINISHING),
)
KNOWN_SECTIONS = tuple(n.name for n in NODES)
# The topics on which the simulator counts matched subscriptions for start_subscribers
# (arm_sim.node.START_TOPICS).
SIM_START_TOPICS = ('/joint_states', '/ball/odom', '/reward', '/episode/events')


def stop_groups(nodes: Sequence[NodeSpec] = NODES) -> list[tuple[str, ...]]:
    """Names in stopping order: every node but the recorder together, then the recorder."""
    others = tuple(n.name for n in reversed(nodes) if n.name != RECORDER)
    recorder = tuple(n.name for n in nodes if n.name == RECORDER)
    return [g for g in (others, recorder) if g]


class Escalation(NamedTuple):
    """One step of stopping a node: send ``signum``, then wait up to ``timeout_s``."""

    signum: int
    timeout_s: float


def escalation(stop_timeout_s: float = STOP_TIMEOUT_S) -> tuple[Escalation, ...]:
    """SIGINT (the nodes' clean shutdown), then SIGTERM, then SIGKILL."""
    return (Escalation(signal.SIGINT, stop_timeout_s), Escalation(signal.SIGTERM, TERM_TIMEOUT_S),
            Escalation(signal.SIGKILL, KILL_TIMEOUT_S))


ESCALATION = escalation()


# --------------------------------------------------------------------------------------------
# The parameters file
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParamsFile:
    """A checked ROS 2 parameters file: section -> flat parameters (dotted names)."""

    path: Path
    sections: Mapping[str, Mapping[str, Any]]

    def value(self, node: str, name: str) -> Any:
        """The value the file gives ``node`` (its own section wins over ``/**``), or None."""
        for section in (node, WILDCARD_SECTION):
            params = self.sections.get(section, {})
            if name in params:
                return params[name]
        return None


def _section_name(key: Any, source: str) -> str:
    if not isinstance(key, str):
        msg = (f'{source}: section {key!r} is not a node name; known: '
               f'{", ".join(sorted(KNOWN_SECTIONS))}')
        raise BringupError(msg)
    if key == WILDCARD_SECTION:
        return key
    name = key[1:] if key.startswith('/') else key
    if name not in KNOWN_SECTIONS:
        msg = (f'{source}: unknown section {key!r}; the sections are the node names '
               f'{", ".join(sorted(KNOWN_SECTIONS))} (or {WILDCARD_SECTION!r} for all of them)')
        raise BringupError(msg)
    return name


# A parameters file is a few hundred names at most, a few levels deep. Bounds that no real file
# reaches: YAML aliases can make a small file a mapping that refers to itself (endless
# recursion) or doubles at every level (2^n names from n lines).
MAX_NESTING = 16
MAX_PARAMETERS = 10_000


def _flatten(prefix: str, value: Any, out: dict[str, Any], where: str, depth: int = 0) -> None:
    if isinstance(value, dict):
        if not value and prefix:
            msg = f'{where}: parameter {prefix!r} is an empty mapping, expected a value'
            raise BringupError(msg)
        if depth >= MAX_NESTING:
            msg = (f'{where}: parameter {prefix!r} is nested more than {MAX_NESTING} levels '
                   'deep (a YAML alias that refers to itself?)')
            raise BringupError(msg)
        for key, sub in value.items():
            if not isinstance(key, str) or not key:
                msg = f'{where}: parameter name {key!r} under {prefix or PARAMS_KEY!r} is not a ' \
                      'non-empty string'
                raise BringupError(msg)
            _flatten(f'{prefix}.{key}' if prefix else key, sub, out, where, depth + 1)
        return
    if len(out) >= MAX_PARAMETERS:
        msg = (f'{where}: more than {MAX_PARAMETERS} parameters (YAML aliases expanding?); a '
               'node declares a few hundred at most')
        raise BringupError(msg)
    if value is None:
        msg = f'{where}: parameter {prefix!r} has no value (null); give one or delete the line'
        raise BringupError(msg)
    if isinstance(value, list):
        bad = [v for v in value if v is None or isinstance(v, list | dict)]
        if bad:
            msg = (f'{where}: parameter {prefix!r} = {value!r}: a ROS array holds plain values '
                   f'only (bool, int, float or string), not {bad[0]!r}')
            raise BringupError(msg)
    elif not isinstance(value, bool | int | float | str):
        msg = (f'{where}: parameter {prefix!r} = {value!r} is a YAML '
               f'{type(value).__name__}; expected bool, int, float, string or a list of them '
               '(quote it to make it a string)')
        raise BringupError(msg)
    out[prefix] = value


def parse_params(text: str, source: str = '<params>') -> dict[str, dict[str, Any]]:
    """Check a parameters file's text; return section -> flat parameters.

    Raises:
        BringupError: not YAML, not a mapping of known sections to ``ros__parameters``
            mappings, or a value rcl cannot take (the message names the section and parameter).
    """
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        msg = f'{source} is not valid YAML: {" ".join(str(err).split())}'  # one line
        raise BringupError(msg) from err
    if doc is None:
        msg = (f'{source} is empty; expected sections {", ".join(sorted(KNOWN_SECTIONS))} with '
               f'{PARAMS_KEY}')
        raise BringupError(msg)
    if not isinstance(doc, dict):
        msg = (f'{source} must be a mapping of node names to {{{PARAMS_KEY}: ...}}, got a '
               f'YAML {type(doc).__name__}')
        raise BringupError(msg)
    sections: dict[str, dict[str, Any]] = {}
    for key, body in doc.items():
        name = _section_name(key, source)
        if name in sections:
            msg = f'{source}: section {name!r} appears twice (as {key!r})'
            raise BringupError(msg)
        if not isinstance(body, dict) or set(body) != {PARAMS_KEY}:
            got = sorted(map(str, body)) if isinstance(body, dict) else type(body).__name__
            msg = (f'{source}: section {key!r} must hold exactly one key, {PARAMS_KEY!r}, '
                   f'with the parameters under it; got {got}')
            raise BringupError(msg)
        params = body[PARAMS_KEY]
        if params is None:
            params = {}
        if not isinstance(params, dict):
            msg = (f'{source}: {key}.{PARAMS_KEY} must be a mapping of parameter names to '
                   f'values, got a YAML {type(params).__name__}')
            raise BringupError(msg)
        flat: dict[str, Any] = {}
        _flatten('', params, flat, f'{source}, section {key!r}')
        sections[name] = flat
    return sections


def load_params(path: str | os.PathLike[str]) -> ParamsFile:
    """Read and check a parameters file (:func:`parse_params`); BringupError if unusable."""
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError as err:
        msg = f'parameters file {path} does not exist'
        raise BringupError(msg) from err
    except IsADirectoryError as err:
        msg = f'parameters file {path} is a directory, expected a YAML file'
        raise BringupError(msg) from err
    except (OSError, UnicodeDecodeError) as err:
        msg = f'cannot read the parameters file {path}: {err}'
        raise BringupError(msg) from err
    return ParamsFile(path, parse_params(text, str(path)))


# --- parameter names: a key no node declares is an error, not silently ignored -------------

def _recorder_parameter_names() -> frozenset[str]:
    """The names the recorder declares, read from its source without importing it.

    arm_sim.recorder_node declares each parameter inline (``self.declare_parameter('name',
    ...)``) and keeps no table of them; its module's source is parsed for those calls with
    literal names. ``PARAMETER_NAMES`` in the module, should it define one, wins.
    """
    import ast
    import importlib.util

    try:
        spec = importlib.util.find_spec('arm_sim.recorder_node')
    except (ImportError, ValueError):
        spec = None
    if spec is None or spec.origin is None:
        return frozenset()
    try:
        tree = ast.parse(Path(spec.origin).read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, SyntaxError):
        return frozenset()
    names: set[str] = set()
    for node in ast.walk(tree):
        if (isinstance(node, ast.Assign) and len(node.targets) == 1
                and isinstance(node.targets[0], ast.Name)
                and node.targets[0].id == 'PARAMETER_NAMES'):
            try:
                value = ast.literal_eval(node.value)
            except ValueError:
                continue
            if isinstance(value, tuple | list | set | frozenset):
                return frozenset(str(v) for v in value)
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == 'declare_parameter' and node.args
                and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str)):
            names.add(node.args[0].value)
    return frozenset(names)


_DECLARED: dict[str, frozenset[str]] = {}


def declared_parameters() -> dict[str, frozenset[str]]:
    """Node name -> the parameter names it declares (computed once per process).

    The learner's from its parameter table (``idrrl_learner.node.parameter_table``), the
    simulator's from its config (``arm_sim.sim_core.SimConfig``), the recorder's from its
    source (:func:`_recorder_parameter_names`). A node whose names cannot be had is left out
    (then its own start-up check is the only one).
    """
    if not _DECLARED:
        from arm_sim.sim_core import SimConfig
        from idrrl_learner.node import parameter_table

        _DECLARED[LEARNER] = frozenset(parameter_table())
        _DECLARED[SIM] = frozenset(SimConfig.parameter_names())
        recorder = _recorder_parameter_names()
        if recorder:
            _DECLARED[RECORDER] = recorder
    return dict(_DECLARED)


def check_parameter_names(params: ParamsFile,
                          declared: Mapping[str, Iterable[str]] | None = None) -> None:
    """BringupError naming every parameter of the file that its node does not declare.

    A node's own section is checked against its names; a ``/**`` key reaches every node, so it
    must be one that each of them declares. The message says what each unknown name may have
    meant (:func:`idrrl_common.params.describe_unknown`).
    """
    from idrrl_common.params import describe_unknown, unknown_names

    known = {n: frozenset(v) for n, v in (declared_parameters() if declared is None
                                          else declared).items()}
    problems = []
    for node in KNOWN_SECTIONS:
        if node not in known:
            continue
        section = unknown_names(params.sections.get(node, {}), known[node])
        if section:
            problems.append(describe_unknown(f'{params.path}, section {node!r}', section,
                                             known[node]))
        wild = unknown_names(params.sections.get(WILDCARD_SECTION, {}), known[node])
        if wild:
            problems.append(describe_unknown(
                f'{params.path}, section {WILDCARD_SECTION!r} (it applies to every node; '
                f'{node!r} does not know it)', wild, known[node]))
    if problems:
        raise BringupError('; '.join(problems))


def default_params_path() -> Path:
    """The installed default (share/idrrl_learner/config/bringup.yaml), else the source one."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE)) / 'config'
                          / DEFAULT_PARAMS_NAME)
    except (ImportError, LookupError, ValueError):
        pass
    candidates.append(Path(__file__).resolve().parents[1] / 'config' / DEFAULT_PARAMS_NAME)
    return next((c for c in candidates if c.is_file()), candidates[0])


# --------------------------------------------------------------------------------------------
# The run plan: ids, directories, command lines, environment
# --------------------------------------------------------------------------------------------

def utc_run_id(now: datetime.datetime | None = None) -> str:
    """The default run id: the UTC time, e.g. ``20250131T235959Z`` (the recorder's format)."""
    now = now or datetime.datetime.now(datetime.UTC)
    return now.astimezone(datetime.UTC).strftime('%Y%m%dT%H%M%SZ')


def check_run_id(run_id: str) -> str:
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        msg = (f'run id {run_id!r} is invalid: expected 1-128 letters, digits, ".", "_" or "-", '
               'starting with a letter or digit (it names runs/<id> and bags/<id>)')
        raise BringupError(msg)
    return run_id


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
        run_id = next(iter(given.values()), None) or utc_run_id(now)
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


# --------------------------------------------------------------------------------------------
# What exits mean (pure)
# --------------------------------------------------------------------------------------------

def describe_exit(returncode: int) -> str:
    if returncode >= 0:
        return f'exit status {returncode}'
    try:
        return f'signal {signal.Signals(-returncode).name}'
    except ValueError:
        return f'signal {-returncode}'


@dataclass
class RunPolicy:
    """Decides, from the children's exits, when the run ends and whether it failed.

    Feed it :meth:`exited`, :meth:`interrupted`, :meth:`signalled` and :meth:`tick` with the
    current (monotonic) time; read :attr:`stopping`, :attr:`complete`, :attr:`failures` and
    :attr:`exit_code`. No processes, no clocks of its own.
    """

    sim_done_grace_s: float = SIM_DONE_GRACE_S
    complete: bool = False
    interrupted_by: int | None = None
    stopping: bool = False
    stop_reason: str = ''
    failures: list[str] = field(default_factory=list)
    exits: dict[str, int] = field(default_factory=dict)
    sent: dict[str, int] = field(default_factory=dict)
    sim_done_at: float | None = None

    def _stop(self, reason: str) -> None:
        if not self.stopping:
            self.stopping = True
            self.stop_reason = reason

    def fail(self, text: str) -> None:
        """Record a failure and stop the run."""
        self.failures.append(text)
        self._stop(f'{text}; stopping the others')

    def signalled(self, name: str, signum: int) -> None:
        """Bringup sent ``signum`` to ``name`` (so its exit is part of stopping)."""
        self.sent[name] = signum

    def exited(self, name: str, returncode: int, now: float) -> None:
        self.exits[name] = returncode
        how = describe_exit(returncode)
        if name in self.sent:
            if returncode != 0:
                by = signal.Signals(self.sent[name]).name
                self.fail(f'{name} did not stop cleanly after {by} ({how})')
            return
        if self.stopping:
            # Exited on its own while the others are being stopped: fine only if cleanly.
            if returncode != 0:
                self.fail(f'{name} exited unexpectedly ({how})')
            return
        if name == LEARNER and returncode == 0:
            self.complete = True
            self._stop('the learner finished (max_episodes reached)')
        elif name == SIM and returncode == 0:
            self.sim_done_at = now  # its max_episodes ended; the learner should follow
        elif name == RECORDER:
            self.fail(f'{name} stopped during the run ({how}); the recording is incomplete')
        else:
            self.fail(f'{name} exited unexpectedly ({how})')

    def interrupted(self, signum: int) -> None:
        if self.interrupted_by is None:
            self.interrupted_by = signum
        self._stop(f'interrupted by {signal.Signals(signum).name}')

    def tick(self, now: float) -> None:
        if (not self.stopping and self.sim_done_at is not None
                and now - self.sim_done_at >= self.sim_done_grace_s):
            self.fail(f'the learner did not finish within {self.sim_done_grace_s:g} s after '
                       f'{SIM} ended (does learner.max_episodes exceed arm_sim.max_episodes? '
                       'use --episodes N)')

    def needs_settle(self) -> bool:
        """A completed run whose simulator is still up: let in-flight messages be recorded."""
        return self.complete and SIM not in self.exits and not self.failures

    @property
    def exit_code(self) -> int:
        return EXIT_NODE_FAILED if self.failures else EXIT_OK


# --------------------------------------------------------------------------------------------
# The end summary
# --------------------------------------------------------------------------------------------

def _shown(path: Path, cwd: Path) -> str:
    try:
        return str(path.relative_to(cwd))
    except ValueError:
        return str(path)


def _count_csv_rows(path: Path) -> int | None:
    if not path.is_file():
        return None
    from idrrl_learner.online import latest_episodes

    try:
        return len(latest_episodes(path))
    except (OSError, ValueError):
        return None


def _bag_status(bag_dir: Path) -> str:
    if not bag_dir.is_dir():
        return 'not created'
    episodes = sorted(p for p in bag_dir.iterdir() if p.is_dir() and p.name.isdigit())
    unclosed = [p.name for p in episodes if not (p / 'metadata.yaml').is_file()]
    indexed: int | str = 'no'
    with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
        indexed = len(json.loads((bag_dir / 'index.json').read_text('utf-8'))['episodes'])
    text = f'{len(episodes)} episode bag(s), {indexed} in index.json'
    if unclosed:
        text += f'; NOT closed (no metadata.yaml): {", ".join(unclosed)}'
    return text


def summary_lines(plan: RunPlan, cwd: Path, reel: Path | None = None) -> list[str]:
    """What the run left on disk and how to look at it."""
    rows = _count_csv_rows(plan.episodes_csv)
    bags = _shown(plan.bag_dir, cwd)
    lines = [
        f'run {plan.run_id}',
        f'  run directory:  {_shown(plan.run_dir, cwd)}'
        + ('' if plan.run_dir.is_dir() else '  (not created)'),
        f'  learning curve: {_shown(plan.episodes_csv, cwd)}'
        + (f'  ({rows} episode row(s))' if rows is not None else '  (missing)'),
        f'  bags:           {bags}  ({_bag_status(plan.bag_dir)})',
        f'  annotate:       ros2 run {REEL_PACKAGE} {REEL_EXECUTABLE} {shlex.quote(bags)}',
    ]
    repo = _checkout_of(reel)
    if repo is not None:
        # A full path to the installed script fails from a plain shell (its packages are not
        # on the path): name the two ways that work in this checkout.
        quoted = shlex.quote(bags)
        where = 'this checkout' if repo.resolve() == cwd.resolve() else _shown(repo, cwd)
        lines.append(f'                  (in {where}: make reel RUN={quoted}, or '
                     f'source scripts/activate, then reel {quoted})')
    elif reel is not None:
        lines.append(f'                  (without the ros2 CLI: {shlex.quote(str(reel))} '
                     f'{shlex.quote(bags)})')
    return lines


def _checkout_of(reel: Path | None) -> Path | None:
    """The repository whose workspace installed ``reel`` (``REPO/ros2_ws/install/...``) if it
    has scripts/activate, else None."""
    if reel is None:
        return None
    for parent in reel.parents:
        if parent.name == 'ros2_ws' and (parent.parent / 'scripts' / 'activate').is_file():
            return parent.parent
    return None


# --------------------------------------------------------------------------------------------
# Processes
# --------------------------------------------------------------------------------------------

def _parent_death_signal() -> Callable[[], None] | None:
    """A preexec function asking Linux to SIGTERM the child if bringup dies (else None)."""
    if not sys.platform.startswith('linux'):
        return None
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1

    def preexec() -> None:  # runs in the child between fork and exec: keep it tiny
        prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)

    return preexec


class _Child:
    def __init__(self, spec: NodeSpec, proc: subprocess.Popen[bytes]) -> None:
        self.spec = spec
        self.proc = proc
        self.buffer = b''
        self.returncode: int | None = None
        self.open = True

    @property
    def name(self) -> str:
        return self.spec.name


class Supervisor:
    """Runs a :class:`RunPlan`: starts, watches, stops the children; prints their output.

    Single-threaded: the children's merged stdout/stderr pipes are read with a selector in
    the same loop that polls the processes, so no thread exists when a child is forked.
    """

    def __init__(self, plan: RunPlan, executables: Mapping[str, Path], env: Mapping[str, str],
                 *, nodes: Sequence[NodeSpec] = NODES, out: TextIO | None = None,
                 err: TextIO | None = None, ready_timeout_s: float = READY_TIMEOUT_S,
                 stop_timeout_s: float = STOP_TIMEOUT_S,
                 sim_done_grace_s: float = SIM_DONE_GRACE_S) -> None:
        self.plan = plan
        self.executables = executables
        self.env = dict(env)
        self.nodes = tuple(nodes)
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.ready_timeout_s = ready_timeout_s
        self.escalation = escalation(stop_timeout_s)
        self.policy = RunPolicy(sim_done_grace_s=sim_done_grace_s)
        self.children: dict[str, _Child] = {}
        self.seen: set[StartCondition] = set()
        self._conditions = [c for n in self.nodes
                            for c in (*n.start_after, *([n.finishing] if n.finishing else []))]
        self._selector = selectors.DefaultSelector()
        self._signals: list[int] = []
        self._preexec = _parent_death_signal()

    # output

    def say(self, text: str, *, error: bool = False) -> None:
        stream = self.err if error else self.out
        with contextlib.suppress(BrokenPipeError, ValueError):
            print(f'[bringup] {text}', file=stream, flush=True)

    def _emit(self, child: _Child, raw: bytes) -> None:
        line = raw.decode('utf-8', 'replace').rstrip('\r')
        for cond in self._conditions:
            if cond.node == child.name and cond not in self.seen and cond.pattern.search(line):
                self.seen.add(cond)
        with contextlib.suppress(BrokenPipeError, ValueError):
            self.out.write(f'[{child.name}] {line}\n')
            self.out.flush()

    def _pump(self, timeout_s: float) -> None:
        """Print what the children wrote, waiting up to ``timeout_s`` for something."""
        if not self._selector.get_map():
            time.sleep(timeout_s)
            return
        for key, _ in self._selector.select(timeout_s):
            child: _Child = key.data
            try:
                data = os.read(key.fd, 65536)
            except BlockingIOError:
                continue
            except OSError:
                data = b''
            if not data:
                self._selector.unregister(key.fd)
                child.open = False
                if child.buffer:
                    self._emit(child, child.buffer)
                    child.buffer = b''
                continue
            *lines, child.buffer = (child.buffer + data).split(b'\n')
            for line in lines:
                self._emit(child, line)

    # signals

    def _on_signal(self, signum: int, frame: Any) -> None:
        self._signals.append(signum)

    @contextlib.contextmanager
    def _signal_handlers(self) -> Iterator[None]:
        wanted = [signal.SIGINT, signal.SIGTERM]
        if hasattr(signal, 'SIGHUP'):
            wanted.append(signal.SIGHUP)
        previous = {s: signal.signal(s, self._on_signal) for s in wanted}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def _take_signals(self) -> list[int]:
        taken, self._signals[:] = list(self._signals), []
        return taken

    # processes

    def _start(self, spec: NodeSpec) -> _Child:
        argv = self.plan.command(spec, self.executables[spec.name])
        self.say(f'starting {spec.name}: {shlex.join(argv)}')
        proc = subprocess.Popen(  # noqa: S603 (our own resolved executables)
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            env=self.env, process_group=0, preexec_fn=self._preexec)
        child = _Child(spec, proc)
        assert proc.stdout is not None  # noqa: S101 (stdout=PIPE)
        os.set_blocking(proc.stdout.fileno(), False)
        self._selector.register(proc.stdout.fileno(), selectors.EVENT_READ, child)
        self.children[spec.name] = child
        return child

    def _reap(self, now: float) -> None:
        for child in self.children.values():
            if child.returncode is None and child.proc.poll() is not None:
                child.returncode = child.proc.returncode
                self.policy.exited(child.name, child.returncode, now)
                level = child.returncode != 0
                self.say(f'{child.name} exited ({describe_exit(child.returncode)})', error=level)

    def _alive(self, names: Sequence[str]) -> list[_Child]:
        return [self.children[n] for n in names
                if n in self.children and self.children[n].returncode is None]

    def _watch(self, until: Callable[[], bool], timeout_s: float | None = None,
               *, hurry: bool = False) -> bool:
        """Pump and reap until ``until()`` or the timeout; True if ``until()`` became true.

        Signals interrupt the run (policy) and, with ``hurry``, end the wait early.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            self._reap(now)
            for signum in self._take_signals():
                if self.policy.stopping and hurry:
                    self.say(f'{signal.Signals(signum).name} again: not waiting any longer')
                    return until()
                self.policy.interrupted(signum)
            self.policy.tick(now)
            if until():
                return True
            if deadline is not None and now >= deadline:
                return False
            self._pump(POLL_S if deadline is None else max(0.0, min(POLL_S, deadline - now)))

    def _start_all(self) -> None:
        for spec in self.nodes:
            for cond in spec.start_after:
                if self.policy.stopping:
                    return
                source = self.children.get(cond.node)
                ok = self._watch(lambda c=cond, src=source: c in self.seen or self.policy.stopping
                                 or (src is not None and src.returncode is not None),
                                 self.ready_timeout_s)
                # An exit meanwhile is the policy's business (a failure, or the sim's end).
                if not ok:
                    self.say(f'warning: {cond.node} did not report {cond.what} within '
                             f'{self.ready_timeout_s:g} s; starting {spec.name} anyway',
                             error=True)
            if self.policy.stopping:
                return
            try:
                self._start(spec)
            except OSError as err:  # e.g. a broken shebang of the installed script
                self.policy.fail(f'cannot start {spec.name}: {err}')
                return

    def _stop_all(self) -> None:
        if self.policy.needs_settle():
            self._watch(lambda: SIM in self.policy.exits or bool(self.policy.failures), SETTLE_S)
        for group in stop_groups(self.nodes):
            finishing = [c for c in self._alive(group)
                         if c.spec.finishing is not None and c.spec.finishing in self.seen]
            if finishing:
                names = ', '.join(c.name for c in finishing)
                self.say(f'waiting for {names} to finish shutting down')
                self._watch(lambda f=finishing: all(c.returncode is not None for c in f),
                            FINISH_TIMEOUT_S, hurry=True)
            for step in self.escalation:
                alive = self._alive(group)
                if not alive:
                    break
                for child in alive:
                    with contextlib.suppress(ProcessLookupError):
                        child.proc.send_signal(step.signum)
                    self.policy.signalled(child.name, step.signum)
                names = ', '.join(c.name for c in alive)
                self.say(f'sent {signal.Signals(step.signum).name} to {names}')
                self._watch(lambda g=group: not self._alive(g), step.timeout_s, hurry=True)
        # The last output of the children (their pipes close when they exit).
        self._watch(lambda: not self._selector.get_map(), 2.0, hurry=True)
        for child in self.children.values():
            if child.proc.stdout is not None:
                child.proc.stdout.close()
        self._selector.close()

    def run(self) -> int:
        """Run to the end; the exit status (see the module docstring)."""
        with self._signal_handlers():
            try:
                self._start_all()
                self._watch(lambda: self.policy.stopping)
            except BaseException:
                self.policy.fail('bringup itself failed')
                raise
            finally:
                self.say(f'stopping: {self.policy.stop_reason or "bringup ended"}')
                self._stop_all()
        return self.policy.exit_code


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------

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
