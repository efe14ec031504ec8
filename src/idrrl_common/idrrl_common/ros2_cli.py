"""A small ``ros2`` front end for installs without the ROS 2 CLI (the PyPI wheels have none).

Only what this project's users type, mapped to what exists here:

    ros2 run PKG EXE [ARGS...]      the executable as ros2run resolves it (ament index prefix
                                    of PKG + lib/PKG/EXE), exec'd in place
    ros2 pkg executables [PKG]      what `ros2 run` can start
    ros2 bag info BAG               -> idrrl-bag info BAG
    ros2 bag play BAG... [ARGS]     -> idrrl-replay BAG... [ARGS] (rate -r, loop -l, --clock)
    ros2 bag reindex BAG            -> idrrl-bag recover BAG (closes a bag a crash left open)
    ros2 topic list [-t]            the topics the graph has, after a short discovery wait
    ros2 topic echo TOPIC [--once]  each message as YAML-like text (rosidl's own type support)

On a machine with a real ROS 2 CLI (an apt install sourced), that one is found first on PATH:
``scripts/activate`` puts this front end at the end of PATH, and only if no ``ros2`` exists.
Anything else prints what is not provided here and exits 2. Like every executable of the
project, it keeps DDS discovery on loopback unless ROS_AUTOMATIC_DISCOVERY_RANGE says
otherwise.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from idrrl_common.dds import default_to_localhost

if TYPE_CHECKING:
    from types import ModuleType

    from rclpy.node import Node

PROG = 'ros2'
# How long `topic list` / `topic echo` wait for discovery (there is no ros2 daemon here).
DISCOVERY_WAIT_S = 2.5

_USAGE = """usage: ros2 COMMAND ...
commands provided here (the ROS 2 CLI is not installed):
  run PKG EXE [ARGS...]       start an installed executable
  pkg executables [PKG]       list the executables of the workspace's packages
  bag info BAG | bag play BAG... [ARGS] | bag reindex BAG
  topic list [-t] | topic echo TOPIC [--once]
"""


class CliError(Exception):
    """A command this front end cannot run: printed as one line, exit status 2."""


def _prefix(package: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        return Path(get_package_prefix(package))
    except PackageNotFoundError:
        msg = (f"package '{package}' not found in the ament index (is the workspace built "
               'and sourced? make build; source scripts/activate)')
        raise CliError(msg) from None


def executable(package: str, name: str) -> Path:
    path = _prefix(package) / 'lib' / package / name
    if not (path.is_file() and os.access(path, os.X_OK)):
        have = ', '.join(sorted(p.name for p in (path.parent.iterdir() if path.parent.is_dir()
                                                 else ()) if os.access(p, os.X_OK)))
        msg = f"no executable '{name}' in package '{package}' (it has: {have or 'none'})"
        raise CliError(msg)
    return path


def _exec(path: Path, args: Sequence[str]) -> int:
    os.execv(str(path), [str(path), *args])
    return 0  # not reached


def _packages() -> list[str]:
    from ament_index_python.packages import get_packages_with_prefixes

    return sorted(get_packages_with_prefixes())


def cmd_run(args: Sequence[str]) -> int:
    if len(args) < 2:
        raise CliError('usage: ros2 run PKG EXE [ARGS...]')
    return _exec(executable(args[0], args[1]), args[2:])


def cmd_pkg(args: Sequence[str]) -> int:
    if not args or args[0] != 'executables':
        raise CliError('usage: ros2 pkg executables [PKG] (other pkg verbs are not provided)')
    for package in (args[1:2] or _packages()):
        lib = _prefix(package) / 'lib' / package
        if lib.is_dir():
            for exe in sorted(p for p in lib.iterdir() if os.access(p, os.X_OK) and p.is_file()):
                print(f'{package} {exe.name}')
    return 0


def cmd_bag(args: Sequence[str]) -> int:
    if not args:
        raise CliError('usage: ros2 bag info|play|reindex BAG ...')
    verb, rest = args[0], list(args[1:])
    if verb == 'info':
        return _exec(executable('idrrl_bags', 'idrrl-bag'), ['info', *rest])
    if verb == 'reindex':
        return _exec(executable('idrrl_bags', 'idrrl-bag'), ['recover', *rest])
    if verb == 'play':
        return _exec(executable('idrrl_bags', 'idrrl-replay'), rest)
    msg = f"'ros2 bag {verb}' is not provided here (info, play and reindex are)"
    raise CliError(msg)


def _node(name: str) -> tuple[ModuleType, Node]:
    """The rclpy module, initialised, and a node ``name`` (rclpy is imported only here)."""
    import rclpy
    from rclpy.node import Node

    default_to_localhost()
    rclpy.init(args=[PROG])
    return rclpy, Node(name)


def cmd_topic(args: Sequence[str]) -> int:
    if not args or args[0] not in ('list', 'echo'):
        raise CliError('usage: ros2 topic list [-t] | ros2 topic echo TOPIC [--once]')
    if args[0] == 'list':
        rclpy, node = _node('ros2_topic_list')
        try:
            end = time.monotonic() + DISCOVERY_WAIT_S
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.1)
            for topic, types in sorted(node.get_topic_names_and_types()):
                print(f'{topic} [{", ".join(types)}]' if '-t' in args else topic)
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
        return 0
    if len(args) < 2:
        raise CliError('usage: ros2 topic echo TOPIC [--once]')
    return _echo(args[1], once='--once' in args)


def message_class(type_name: str) -> type:
    """The Python class of a ROS type name ('std_msgs/msg/String')."""
    import importlib

    parts = type_name.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        msg = f"'{type_name}' is not a message type name (PKG/msg/TYPE)"
        raise CliError(msg)
    try:
        cls: type = getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
        return cls
    except (ImportError, AttributeError) as err:
        msg = f"message type '{type_name}' is not installed here: {err}"
        raise CliError(msg) from None


def to_text(msg: object, indent: str = '') -> str:
    """A message as indented ``field: value`` lines (what ros2 topic echo prints); written
    here because rosidl_runtime_py is not among the wheels."""
    lines = []
    fields = getattr(msg, 'get_fields_and_field_types', None)
    for name in (fields() if fields is not None else {}):
        value = getattr(msg, name)
        if hasattr(value, 'get_fields_and_field_types'):
            lines.append(f'{indent}{name}:')
            lines.append(to_text(value, indent + '  '))
        elif isinstance(value, (list, tuple)) and value and hasattr(
                value[0], 'get_fields_and_field_types'):
            lines.append(f'{indent}{name}:')
            for item in value:
                inner = to_text(item, indent + '  ').lstrip()
                lines.append(f'{indent}- {inner}')
        else:
            if hasattr(value, 'tolist'):
                value = value.tolist()
            elif isinstance(value, (bytes, bytearray)):
                value = list(value)
            lines.append(f'{indent}{name}: {value!r}' if isinstance(value, str)
                         else f'{indent}{name}: {value}')
    return '\n'.join(lines)


def _echo(topic: str, once: bool) -> int:
    from rclpy.qos import qos_profile_sensor_data

    rclpy, node = _node('ros2_topic_echo')
    try:
        end = time.monotonic() + DISCOVERY_WAIT_S * 2
        types: list[str] = []
        while time.monotonic() < end and not types:
            rclpy.spin_once(node, timeout_sec=0.1)
            types = dict(node.get_topic_names_and_types()).get(topic, [])
        if not types:
            msg = f"topic '{topic}' has no publisher in this domain (ROS_DOMAIN_ID " \
                  f"{os.environ.get('ROS_DOMAIN_ID', '0')})"
            raise CliError(msg)
        msg_type = message_class(types[0])
        seen = []

        def show(msg: object) -> None:
            print(to_text(msg), end='\n---\n', flush=True)
            seen.append(1)

        node.create_subscription(msg_type, topic, show, qos_profile_sensor_data)
        while rclpy.ok() and not (once and seen):
            rclpy.spin_once(node, timeout_sec=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


COMMANDS = {'run': cmd_run, 'pkg': cmd_pkg, 'bag': cmd_bag, 'topic': cmd_topic}


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ('-h', '--help'):
        print(_USAGE, end='')
        return 0 if args else 2
    command = COMMANDS.get(args[0])
    try:
        if command is None:
            msg = (f"'ros2 {args[0]}' is not provided here (the ROS 2 CLI is not installed; "
                   f'this front end has: {", ".join(COMMANDS)})')
            raise CliError(msg)
        return command(args[1:])
    except CliError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
