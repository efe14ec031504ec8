"""The parameters file of a bringup run: its shape, its values and its parameter names.

The file is checked before anything starts (:func:`parse_params`): it must exist and parse as
YAML, every top-level section must be one of the three node names (or ``/**``, which rcl
applies to every node) and hold a ``ros__parameters`` mapping, and no value may be null or a
nested list.

Parameter names: every key of the file must be a parameter its node declares (a ``/**`` key:
one every node declares), or the run does not start (exit 2) and the message names the key and
the declared names closest to it. The learner's names come from its parameter table, the
simulator's from ``SimConfig``, the recorder's from its source (:func:`declared_parameters`).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from idrrl_bringup.nodes import (
    DEFAULT_PARAMS_NAME,
    KNOWN_SECTIONS,
    LEARNER,
    PACKAGE,
    PARAMS_KEY,
    RECORDER,
    SIM,
    WILDCARD_SECTION,
    BringupError,
)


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

    idrrl_bags.recorder_node declares each parameter inline (``self.declare_parameter('name',
    ...)``) and keeps no table of them; its module's source is parsed for those calls with
    literal names. ``PARAMETER_NAMES`` in the module, should it define one, wins.
    """
    import ast
    import importlib.util

    try:
        spec = importlib.util.find_spec('idrrl_bags.recorder_node')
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
    """The installed default (share/idrrl_bringup/config/bringup.yaml), else the source one."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE)) / 'config'
                          / DEFAULT_PARAMS_NAME)
    except (ImportError, LookupError, ValueError):
        pass
    candidates.append(Path(__file__).resolve().parents[1] / 'config' / DEFAULT_PARAMS_NAME)
    return next((c for c in candidates if c.is_file()), candidates[0])

