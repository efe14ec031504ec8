"""The colcon install layout is what ``ros2 run`` needs, for every package in src/.

For each package and each console script declared in its ``setup.py`` (read with ``ast``, so
nothing is imported or executed), the executable must be where ros2run looks for it —
``get_package_prefix(pkg) / 'lib' / pkg / exe`` — be executable, and answer ``--help``. The
nodes and windows must also start and stop on their own.

Run after ``make build`` with the workspace sourced (``make test`` does both).
"""

from __future__ import annotations

import ast
import os
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest
from ament_index_python.packages import (
    PackageNotFoundError,
    get_package_prefix,
    get_resources,
)

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / 'src'
# Generous: the first start of an executable imports rclpy/Qt from a cold disk cache.
RUN_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Script:
    package: str
    name: str
    target: str  # 'module:function'

    def __str__(self) -> str:
        return f'{self.package}/{self.name}'


def _literal(node: ast.expr, names: dict[str, object]) -> object:
    """Evaluate the small literal subset setup.py files use: constants, names, '+', lists."""
    if isinstance(node, ast.Name) and node.id in names:
        return names[node.id]
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        return _literal(node.left, names) + _literal(node.right, names)  # type: ignore[operator]
    if isinstance(node, ast.List | ast.Tuple):
        return [_literal(elt, names) for elt in node.elts]
    if isinstance(node, ast.Dict):
        return {
            _literal(k, names): _literal(v, names)
            for k, v in zip(node.keys, node.values, strict=True)
            if k is not None
        }
    return ast.literal_eval(node)


def _read_setup_py(setup_py: Path) -> tuple[str, list[Script]]:
    tree = ast.parse(setup_py.read_text(encoding='utf-8'), filename=str(setup_py))
    names: dict[str, object] = {}
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
            target = stmt.targets[0]
            if isinstance(target, ast.Name):
                try:
                    names[target.id] = _literal(stmt.value, names)
                except (ValueError, TypeError):
                    pass
    calls = [
        node
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup'
    ]
    if len(calls) != 1:
        msg = f'{setup_py}: expected one setup(...) call, found {len(calls)}'
        raise ValueError(msg)
    kwargs = {kw.arg: kw.value for kw in calls[0].keywords if kw.arg is not None}
    package = _literal(kwargs['name'], names)
    entry_points = _literal(kwargs['entry_points'], names) if 'entry_points' in kwargs else {}
    scripts = []
    for spec in entry_points.get('console_scripts', []):  # type: ignore[union-attr]
        name, _, target = (part.strip() for part in spec.partition('='))
        scripts.append(Script(str(package), name, target))
    return str(package), scripts


PACKAGES: dict[str, list[Script]] = dict(
    _read_setup_py(setup_py) for setup_py in sorted(SRC.glob('*/setup.py'))
)
SCRIPTS = [script for scripts in PACKAGES.values() for script in scripts]


def _env(**overrides: str) -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.update(overrides)
    return env


def _prefix(package: str) -> Path:
    try:
        return Path(get_package_prefix(package))
    except (PackageNotFoundError, ValueError, KeyError) as err:
        pytest.fail(
            f'package {package!r} is not in the ament index ({err}); build the workspace and '
            'source it first: make test (or scripts/ws-env.sh pytest ...)'
        )


def _executable(script: Script) -> Path:
    return _prefix(script.package) / 'lib' / script.package / script.name


def _run(argv: list[str], **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        argv,
        env=_env(**env),
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        stdin=subprocess.DEVNULL,
        check=False,
    )


def _describe(result: subprocess.CompletedProcess[str]) -> str:
    return f'exit {result.returncode}\n--- stdout\n{result.stdout}\n--- stderr\n{result.stderr}'


def test_every_package_is_found() -> None:
    assert set(PACKAGES) == {'idrrl_common', 'idrrl_learner', 'arm_sim', 'reel_annotator',
                             'idrrl_bringup', 'idrrl_bags', 'idrrl_interfaces'}


@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_package_xml_is_format_3_and_names_the_package(package: str) -> None:
    installed = _prefix(package) / 'share' / package / 'package.xml'
    assert installed.is_file(), f'{installed} is not installed'
    root = ET.parse(installed).getroot()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == package
    assert root.findtext('export/build_type') == 'ament_python'
    assert root.findtext('license') == 'Apache-2.0'


@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_resource_marker_is_in_the_ament_index(package: str) -> None:
    marker = _prefix(package) / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
    assert marker.is_file(), f'{marker} is not installed'
    assert package in get_resources('packages')


@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_python_package_is_marked_typed(package: str) -> None:
    assert (SRC / package / package / 'py.typed').is_file()


def test_ros_wheels_or_underlay_are_in_the_ament_index() -> None:
    # ros2run-style lookups of the ROS packages themselves (venv prefix, or /opt/ros/jazzy).
    assert (Path(get_package_prefix('rclpy')) / 'share' / 'rclpy' / 'package.xml').is_file()


@pytest.mark.parametrize('script', SCRIPTS, ids=str)
def test_console_script_is_installed_where_ros2_run_looks(script: Script) -> None:
    path = _executable(script)
    assert path.is_file(), f'{path} does not exist'
    assert os.access(path, os.X_OK), f'{path} is not executable'


@pytest.mark.parametrize('script', SCRIPTS, ids=str)
def test_console_script_answers_help(script: Script) -> None:
    path = _executable(script)
    result = _run([str(path), '--help'])
    assert result.returncode == 0, f'{path} --help failed: {_describe(result)}'
    assert 'usage:' in result.stdout.lower(), (
        f'{path} --help printed no usage: {_describe(result)}'
    )


def test_arm_sim_short_run_exits_cleanly() -> None:
    path = _executable(Script('arm_sim', 'arm_sim', 'arm_sim.node:main'))
    result = _run([str(path), '--duration-s', '0.5', '--ros-args', '-r', '__node:=arm_sim_test'])
    assert result.returncode == 0, _describe(result)
    # The simulator announces its mode under the node name given through --ros-args.
    assert '[arm_sim_test]' in result.stderr and 'lockstep' in result.stderr, _describe(result)


def test_reel_short_run_exits_cleanly() -> None:
    path = _executable(Script('reel_annotator', 'reel', 'reel_annotator.app:main'))
    result = _run([str(path), '--quit-after-ms', '200'], QT_QPA_PLATFORM='offscreen')
    assert result.returncode == 0, _describe(result)
