"""Process-wide test environment defaults for every test directory (tests/ and src/*/test),
set before any test module imports rclpy or Qt.

- DDS discovery stays on loopback (mandatory on this machine: nothing may leave loopback).
- Each run gets a fixed ROS domain; under pytest-xdist each worker gets its own domain
  (base + worker index) so that parallel workers do not see each other's topics.
- Qt renders offscreen, so GUI tests need no display.

Values already in the environment win (the Makefile exports the same defaults).
"""

from __future__ import annotations

import os
import re

DEFAULT_ROS_DOMAIN_ID = 42
# Fast DDS derives UDP ports from the domain id; 0..101 is the range that is safe on Linux.
_MAX_SAFE_DOMAIN_ID = 101


def _xdist_worker_index() -> int | None:
    match = re.fullmatch(r'gw(\d+)', os.environ.get('PYTEST_XDIST_WORKER', ''))
    return int(match.group(1)) if match else None


def _domain_id() -> str:
    base_text = os.environ.get('ROS_DOMAIN_ID', '')
    base = int(base_text) if base_text.isdigit() else DEFAULT_ROS_DOMAIN_ID
    worker = _xdist_worker_index()
    if worker is None:
        return str(base)
    return str((base + worker) % (_MAX_SAFE_DOMAIN_ID + 1))


os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
if 'ROS_DOMAIN_ID' not in os.environ or _xdist_worker_index() is not None:
    os.environ['ROS_DOMAIN_ID'] = _domain_id()
os.environ.setdefault('QT_QPA_PLATFORM', 'offscreen')
# The reel keeps its layout and last path in $XDG_CONFIG_HOME/idrrl/reel.ini: tests (and the
# processes they start) write into a directory of their own, never the user's settings.
if 'IDRRL_TEST_CONFIG_HOME' not in os.environ:
    import tempfile
    os.environ['IDRRL_TEST_CONFIG_HOME'] = tempfile.mkdtemp(prefix='idrrl-test-config-')
    os.environ['XDG_CONFIG_HOME'] = os.environ['IDRRL_TEST_CONFIG_HOME']


# --- fixtures shared by the ROS tests ---------------------------------------------------------

import pytest  # noqa: E402


@pytest.fixture
def context():  # type: ignore[no-untyped-def]
    """A fresh rclpy Context, initialised for the test and shut down after it (rclpy is
    imported here, on use, so that tests without ROS do not need it)."""
    from idrrl_common.testing import rclpy_context

    with rclpy_context() as ctx:
        yield ctx


# --- test lanes -------------------------------------------------------------------------------
# Every test gets one lane marker, from what it needs (so that a new test needs no marker to
# land in the right lane): 'ros' (an rclpy context or a module that imports rclpy), 'gui' (Qt),
# 'e2e' (whole graphs of processes, network namespaces, the commands as typed), 'study' (marked
# slow, or an experiment's quick run: statistical runs, long simulations), else 'unit'.
# `make test-fast` runs the unit lane: every package's pure core. `make test` runs them all.

LANES = ('unit', 'ros', 'gui', 'e2e', 'study')
_E2E_FILES = frozenset({
    'test_graph_e2e.py', 'test_feedback_e2e.py', 'test_loopback_netns.py',
    'test_bag_time_under_load.py', 'test_commands_as_typed.py', 'test_launch_file.py',
    'test_install_layout.py', 'test_dds_default.py', 'test_readiness_nodes.py',
    'test_typecheck.py', 'test_lint.py', 'test_lanes.py', 'test_import_contract.py',
})
# Experiments in miniature (a figure's quick run, through the CLI, on Ray): they test the
# experiment layer, not a package's core, and take most of the unit time.
_STUDY_FILES = frozenset({
    'test_experiments.py', 'test_arm_experiments.py', 'test_cae_experiments.py',
    'test_swimmer_experiments.py', 'test_experiment_resume.py', 'test_ray_backend.py',
    'test_snapshots.py', 'test_sb3_baseline.py',
})
_GUI_MODULES = ('PySide6', 'pyqtgraph', 'pytestqt')


def _module_imports(module: object, names: tuple[str, ...]) -> bool:
    source_file = getattr(module, '__file__', None)
    if not source_file:
        return False
    try:
        with open(source_file, encoding='utf-8') as fh:
            text = fh.read()
    except OSError:
        return False
    return any(re.search(rf'^\s*(from|import) {re.escape(n)}\b', text, re.M) for n in names)


def lane_of(item: pytest.Item) -> str:
    """The lane of one collected test (see above)."""
    name = os.path.basename(str(item.fspath))
    if item.get_closest_marker('slow') is not None or name in _STUDY_FILES or \
            name.endswith('_quick.py'):
        return 'study'
    if os.path.basename(str(item.fspath)) in _E2E_FILES:
        return 'e2e'
    fixtures = set(getattr(item, 'fixturenames', ()))
    module = getattr(item, 'module', None)
    if 'qtbot' in fixtures or _module_imports(module, _GUI_MODULES):
        return 'gui'
    if 'context' in fixtures or _module_imports(module, ('rclpy',)):
        return 'ros'
    return 'unit'


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        item.add_marker(getattr(pytest.mark, lane_of(item)))
