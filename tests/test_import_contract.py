"""The import contract: the pure cores import no ROS, Qt, torch or matplotlib when imported.

Every module of the four packages is imported in a fresh forked interpreter (numpy already
loaded), and the heavy packages found in ``sys.modules`` afterwards are what it pulled in:

* torch and matplotlib: none at import time, anywhere (the CAE reducer and the plots import
  them inside the functions that need them; a CLI's ``--help`` must not pay seconds for them);
* rclpy: only the node modules and their spin/runtime plumbing (:data:`ROS_MODULES`), so the
  physics, the recording core, the RL core and the experiments run without a ROS install;
* PySide6 / pyqtgraph: only the reel's widgets; the reel's bag model, annotation store and
  session, its time map and its entry point (which must say what is missing without a
  display, before Qt loads) import no Qt (:data:`REEL_CORE`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = tuple(sorted(p.name for p in (REPO / 'src').iterdir() if (p / 'package.xml').is_file()))
NEVER_AT_IMPORT = ('torch', 'matplotlib')
ROS_MODULES = frozenset({
    'arm_sim.node', 'idrrl_bags.recorder_node', 'idrrl_bags.replay_node', 'idrrl_common.runtime',
    'idrrl_common.spin', 'idrrl_learner.node', 'idrrl_learner.spin',
})
QT = ('PySide6', 'pyqtgraph')
REEL_CORE = frozenset({
    'reel_annotator', 'reel_annotator.app', 'reel_annotator.bagmodel',
    'reel_annotator.errors', 'reel_annotator.sender', 'reel_annotator.session',
    'reel_annotator.store', 'reel_annotator.timemap', 'reel_annotator.ros_publish',
})

_PROBE = r'''
import importlib, json, os, sys
import numpy  # noqa: F401  (loaded before the fork, as any caller has it)
HEAVY = ('rclpy', 'PySide6', 'pyqtgraph', 'torch', 'matplotlib')
found = {}
for mod in json.loads(sys.argv[1]):
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            importlib.import_module(mod)
            out = [m for m in HEAVY if m in sys.modules]
        except BaseException as exc:  # reported, not hidden
            out = [f'import failed: {type(exc).__name__}: {exc}']
        os.write(w, json.dumps(out).encode())
        os._exit(0)
    os.close(w)
    chunks = []
    while chunk := os.read(r, 65536):
        chunks.append(chunk)
    os.close(r)
    os.waitpid(pid, 0)
    found[mod] = json.loads(b''.join(chunks) or b'["no answer"]')
print(json.dumps(found))
'''


def all_modules() -> list[str]:
    mods = []
    for pkg in PACKAGES:
        root = REPO / 'src' / pkg
        for path in sorted((root / pkg).rglob('*.py')):
            rel = path.relative_to(root).with_suffix('')
            parts = rel.parts[:-1] if rel.name == '__init__' else rel.parts
            mods.append('.'.join(parts))
    return mods


@pytest.fixture(scope='module')
def imported() -> dict[str, list[str]]:
    env = dict(os.environ, QT_QPA_PLATFORM='offscreen')
    env['PYTHONPATH'] = os.pathsep.join(
        [str(REPO / 'src' / p) for p in PACKAGES] + [env.get('PYTHONPATH', '')])
    out = subprocess.run([sys.executable, '-c', _PROBE, json.dumps(all_modules())], env=env,
                         capture_output=True, text=True, timeout=600, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_every_module_was_probed_and_imports(imported: dict[str, list[str]]) -> None:
    assert len(imported) == len(all_modules()) > 80
    failed = {m: v for m, v in imported.items() if any(x.startswith('import failed') for x in v)}
    assert not failed


def test_no_module_imports_torch_or_matplotlib(imported: dict[str, list[str]]) -> None:
    heavy = {m: [x for x in v if x in NEVER_AT_IMPORT] for m, v in imported.items()}
    assert {m: v for m, v in heavy.items() if v} == {}


def test_rclpy_only_in_the_node_modules(imported: dict[str, list[str]]) -> None:
    with_rclpy = {m for m, v in imported.items() if 'rclpy' in v}
    assert with_rclpy <= ROS_MODULES, sorted(with_rclpy - ROS_MODULES)
    # The allowlist is not stale: each listed module exists and does need rclpy.
    assert ROS_MODULES <= with_rclpy, sorted(ROS_MODULES - with_rclpy)


def test_qt_only_in_the_reels_widgets(imported: dict[str, list[str]]) -> None:
    with_qt = {m for m, v in imported.items() if set(v) & set(QT)}
    outside = {m for m in with_qt if not m.startswith('reel_annotator')}
    assert outside == set()
    assert not with_qt & REEL_CORE, sorted(with_qt & REEL_CORE)
    assert REEL_CORE <= set(imported)  # the core's names are real modules
