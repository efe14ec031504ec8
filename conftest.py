"""Process-wide test environment defaults for every test directory (tests/ and src/*/test),
set before any test module imports rclpy or Qt.

- DDS discovery stays on loopback (mandatory on this machine: nothing may leave loopback).
- Each run gets a fixed ROS domain; under pytest-xdist each worker gets its own domain
  (base + worker index) so that parallel workers do not see each other's topics.
- Qt renders offscreen, so GUI tests need no display.
- Under pytest-xdist, BLAS and OpenMP use one thread per worker (a worker per core).

Values already in the environment win (the Makefile exports the same defaults).
"""

from __future__ import annotations

import functools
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
# pytest-xdist runs one worker per core: a worker's BLAS (OpenBLAS, numpy and scipy) and OpenMP
# (torch) pools of one thread per core would oversubscribe the cores, and OpenBLAS threads
# spin-waiting on a busy core make a 1,100 x 1,100 eigh ~8x slower than one thread does. One
# thread each, read when numpy / torch load (after this file: nothing imports them earlier).
if _xdist_worker_index() is not None:
    for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ.setdefault(_var, '1')
    del _var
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
# land in the right lane): 'ros' (an rclpy context or a module that imports rclpy), 'gui' (Qt:
# pytest-qt's qtbot or qapp, a module that imports Qt, or marked gui: a Qt program started in a
# child process, which its module's imports do not show), 'e2e' (whole graphs of processes,
# network namespaces, the commands as typed), 'study' (marked slow, or an experiment's quick run:
# statistical runs, long simulations), else 'unit'.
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


@functools.cache
def _file_imports(source_file: str, names: tuple[str, ...]) -> bool | None:
    """Whether the file imports one of ``names`` at any indentation (None: unreadable); once
    per file, not once per test of it."""
    try:
        with open(source_file, encoding='utf-8') as fh:
            text = fh.read()
    except OSError:
        return None
    return any(re.search(rf'^\s*(from|import) {re.escape(n)}\b', text, re.M) for n in names)


def _module_imports(module: object, names: tuple[str, ...]) -> bool:
    source_file = getattr(module, '__file__', None)
    if not source_file:
        return False
    return bool(_file_imports(source_file, names))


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
    if 'qtbot' in fixtures or 'qapp' in fixtures or item.get_closest_marker('gui') is not None \
            or _module_imports(module, _GUI_MODULES):
        return 'gui'
    if 'context' in fixtures or _module_imports(module, ('rclpy',)):
        return 'ros'
    return 'unit'


def _file_lanes(path: str) -> frozenset[str]:
    """The lanes a test file's tests can land in, from its name and imports alone: the same
    rules as :func:`lane_of`, read off the file (a test's marker or fixtures can only move it
    to 'study' or 'gui')."""
    name = os.path.basename(path)
    if name in _STUDY_FILES or name.endswith('_quick.py'):
        return frozenset({'study'})
    if name in _E2E_FILES:
        return frozenset({'e2e', 'study'})
    if _file_imports(path, _GUI_MODULES):
        return frozenset({'gui', 'study'})
    if _file_imports(path, ('rclpy',)):
        return frozenset({'ros', 'gui', 'study'})
    return frozenset(LANES)


def pytest_ignore_collect(collection_path: object, config: pytest.Config) -> bool | None:
    """With ``-m LANE`` (one lane, as `make test-fast` runs), skip importing the test files
    that hold no test of that lane: the unit lane then neither imports torch for the SB3
    baseline nor rewrites the asserts of the ros, gui, e2e and study modules."""
    lane = (config.getoption('markexpr', '') or '').strip()
    path = str(collection_path)
    if lane not in LANES or not path.endswith('.py') or \
            not os.path.basename(path).startswith('test_'):
        return None
    return True if lane not in _file_lanes(path) else None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        item.add_marker(getattr(pytest.mark, lane_of(item)))
