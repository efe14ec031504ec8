"""The launch file for apt installs (src/idrrl_bringup/launch/bringup.launch.py).

Where ``launch`` and ``launch_ros`` are importable (an apt install) the launch description is
built and its three nodes checked. Everywhere (the PyPI wheels have no launch), the file is
read statically: it is installed, names executables the workspace installs, and sets only
parameters its nodes declare (idrrl_bringup.params_check.declared_parameters), so it cannot drift
from the nodes while nobody here can run it.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

LAUNCH = Path(__file__).resolve().parents[1] / 'src' / 'idrrl_bringup' / 'launch' / \
    'bringup.launch.py'


def _literal(name: str) -> object:
    tree = ast.parse(LAUNCH.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f'{name} not found in {LAUNCH}')


def _override_keys() -> dict[str, set[str]]:
    """The keys of the ``overrides`` dict and of its later item assignments, per node."""
    tree = ast.parse(LAUNCH.read_text())
    keys: dict[str, set[str]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name) and \
                node.targets[0].id == 'overrides' and isinstance(node.value, ast.Dict):
            for k, v in zip(node.value.keys, node.value.values, strict=True):
                assert isinstance(k, ast.Constant) and isinstance(v, ast.Dict)
                keys[k.value] = {kk.value for kk in v.keys if isinstance(kk, ast.Constant)}
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Subscript):
            outer = node.targets[0].value
            if isinstance(outer, ast.Subscript) and isinstance(outer.value, ast.Name) and \
                    outer.value.id == 'overrides':
                keys[outer.slice.value].add(node.targets[0].slice.value)  # type: ignore[attr-defined]
    return keys


def test_it_starts_the_three_nodes_the_workspace_installs() -> None:
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    nodes = _literal('NODES')
    assert [n[2] for n in nodes] == ['arm_sim', 'learner', 'recorder']
    for package, exe, _ in nodes:
        assert (Path(get_package_prefix(package)) / 'lib' / package / exe).is_file()
    share = Path(get_package_share_directory('idrrl_bringup'))
    assert (share / 'launch' / 'bringup.launch.py').is_file()
    assert (share / 'config' / 'bringup.yaml').is_file()


def test_it_sets_only_parameters_the_nodes_declare() -> None:
    from idrrl_bringup.params_check import declared_parameters

    declared = declared_parameters()
    keys = _override_keys()
    assert set(keys) == {'arm_sim', 'learner', 'recorder'}
    assert keys['learner'] >= {'run_id', 'runs_root', 'command_subscribers', 'max_episodes'}
    for node, names in keys.items():
        unknown = names - set(declared[node])
        assert not unknown, f'{node}: {sorted(unknown)} are not parameters it declares'


@pytest.mark.skipif(importlib.util.find_spec('launch_ros') is None,
                    reason='launch and launch_ros come with an apt install of ROS 2, not '
                           'with the PyPI wheels')
def test_the_launch_description_builds_its_nodes() -> None:  # pragma: no cover (apt only)
    from launch import LaunchContext
    from launch.actions import OpaqueFunction

    spec = importlib.util.spec_from_file_location('bringup_launch', LAUNCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    ld = module.generate_launch_description()
    context = LaunchContext()
    for entity in ld.entities:
        if not isinstance(entity, OpaqueFunction):
            entity.visit(context)
    (opaque,) = [e for e in ld.entities if isinstance(e, OpaqueFunction)]
    nodes = opaque.execute(context)
    assert [n.node_executable for n in nodes] == ['arm_sim', 'learner', 'recorder']
