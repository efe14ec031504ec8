"""Parameter names a node does not know are an error, not silently ignored.

rclpy keeps every ``-p name:=value`` and every key of a ``--params-file`` for the node as an
override, and a name the node never declares is simply never read: ``-p algoo:=q`` would run
the default algorithm without a word. Each node calls :func:`check_parameter_names` after
declaring its parameters; the error names each unknown one with the closest declared names.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from typing import Any

from idrrl_common.errors import ConfigError

# Declared by rclpy itself, or read by it (QoS overrides), not by the node's own code.
RCLPY_NAMES = frozenset({'use_sim_time', 'start_type_description_service'})
RCLPY_PREFIXES = ('qos_overrides.',)


def unknown_names(given: Iterable[str], declared: Iterable[str]) -> list[str]:
    """The names in ``given`` that are not in ``declared`` nor rclpy's own, sorted."""
    known = set(declared) | RCLPY_NAMES
    return sorted(n for n in set(given)
                  if n not in known and not n.startswith(RCLPY_PREFIXES))


def describe_unknown(node_name: str, unknown: list[str], declared: Iterable[str]) -> str:
    """A one-paragraph error naming each unknown parameter and what it may have meant."""
    known = sorted(set(declared))
    parts = []
    for name in unknown:
        close = difflib.get_close_matches(name, known, n=3, cutoff=0.6)
        parts.append(f'{name!r}' + (f' (did you mean {", ".join(map(repr, close))}?)'
                                    if close else ''))
    s = 's' if len(unknown) > 1 else ''
    return (f'{node_name}: unknown parameter{s} {", ".join(parts)}; the node declares '
            f'{len(known)} parameters (see its --help or the README)')


def check_parameter_names(node: object) -> None:
    """Raise ConfigError if ``node`` (an rclpy Node, after declaring its parameters) was given
    parameters it did not declare."""
    overrides = getattr(node, '_parameter_overrides', {})  # rclpy keeps them here (Node)
    declared = list(getattr(node, '_parameters', {}))
    unknown = unknown_names(overrides, declared)
    if unknown:
        name = node.get_name() if hasattr(node, 'get_name') else type(node).__name__
        raise ConfigError(describe_unknown(name, unknown, declared))


# The executors a node may be spun by (ROS parameter ``executor``; :mod:`idrrl_common.runtime`).
EXECUTORS = ('events', 'single')
DEFAULT_EXECUTOR = 'events'
EXECUTOR_HELP = (
    "Executor that spins the node: 'events' (rclpy's EventsExecutor, several times cheaper "
    "per callback) or 'single' (SingleThreadedExecutor, what rclpy.spin uses).")


def check_executor(kind: Any) -> str:
    if kind not in EXECUTORS:
        msg = f'parameter executor = {kind!r} is invalid: expected one of {EXECUTORS}'
        raise ConfigError(msg)
    return str(kind)
