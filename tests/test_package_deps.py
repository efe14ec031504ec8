"""The packages' declared dependencies are what their code imports, and they form no cycle.

colcon orders the build by package.xml; a package that imports a sibling it does not declare
works in a merged workspace and breaks for a user who builds it alone
(``colcon build --packages-up-to idrrl_learner``). Read statically (ast, package.xml), nothing
is imported.
"""

from __future__ import annotations

import ast
import functools
import xml.etree.ElementTree as ET
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / 'package.xml').is_file())
DEPEND_TAGS = ('depend', 'exec_depend', 'build_depend', 'build_export_depend')


def declared(package: str) -> set[str]:
    root = ET.parse(SRC / package / 'package.xml').getroot()
    return {el.text.strip() for tag in DEPEND_TAGS for el in root.iter(tag) if el.text}


def imported_siblings(package: str) -> dict[str, str]:
    """Sibling packages imported by the package's library code -> one file that imports it."""
    return dict(_imported_siblings(package))


@functools.cache
def _imported_siblings(package: str) -> tuple[tuple[str, str], ...]:
    # Parsed once per package (several tests ask about the same one), kept immutable.
    found: dict[str, str] = {}
    for path in sorted((SRC / package / package).rglob('*.py')):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top in PACKAGES and top != package:
                    found.setdefault(top, str(path.relative_to(SRC)))
    return tuple(found.items())


def test_the_workspace_has_the_expected_packages() -> None:
    assert PACKAGES == ['arm_sim', 'idrrl_bags', 'idrrl_bringup', 'idrrl_common',
                        'idrrl_interfaces', 'idrrl_learner', 'reel_annotator']


@pytest.mark.parametrize('package', PACKAGES)
def test_every_imported_sibling_is_declared(package: str) -> None:
    missing = {dep: where for dep, where in imported_siblings(package).items()
               if dep not in declared(package)}
    assert not missing, f'{package}/package.xml does not declare what its code imports: {missing}'


def test_sibling_dependencies_form_no_cycle() -> None:
    graph = {p: declared(p) & set(PACKAGES) for p in PACKAGES}
    try:
        order = list(TopologicalSorter(graph).static_order())
    except CycleError as err:
        pytest.fail(f'package dependency cycle: {err.args[1]}')
    assert order.index('idrrl_common') < order.index('arm_sim') < order.index('idrrl_learner')
    assert order.index('idrrl_learner') < order.index('idrrl_bringup')


def test_arm_sim_does_not_depend_on_the_learner() -> None:
    # The simulator and recorder run without any learning code.
    assert 'idrrl_learner' not in declared('arm_sim')
    assert 'idrrl_learner' not in imported_siblings('arm_sim')


@pytest.mark.parametrize('package', [p for p in PACKAGES if p != 'idrrl_bringup'])
def test_nothing_depends_on_the_graph_level(package: str) -> None:
    # idrrl_bringup (the launcher and the tools on whole graph runs) depends on the nodes'
    # packages, never the other way round.
    assert 'idrrl_bringup' not in declared(package)
    assert 'idrrl_bringup' not in imported_siblings(package)


# The layers under the nodes: the contract, then the bag library, each needing only what is
# below it (the simulator and the bag tools install without the learner or Qt).
LAYERS = {
    'idrrl_common': set(),
    'idrrl_interfaces': {'idrrl_common'},
    'idrrl_bags': {'idrrl_common', 'idrrl_interfaces'},
    'arm_sim': {'idrrl_common', 'idrrl_interfaces', 'idrrl_bags'},
    # A generic timeline tool: it installs without the simulator and the learner (and torch).
    'reel_annotator': {'idrrl_common', 'idrrl_interfaces', 'idrrl_bags'},
}


@pytest.mark.parametrize('package', sorted(LAYERS))
def test_the_lower_layers_depend_only_on_what_is_below_them(package: str) -> None:
    siblings = declared(package) & set(PACKAGES)
    assert siblings <= LAYERS[package], f'{package} declares {sorted(siblings - LAYERS[package])}'
    imported = set(imported_siblings(package))
    assert imported <= LAYERS[package], f'{package} imports {imported_siblings(package)}'


@pytest.mark.parametrize('package', ['arm_sim', 'idrrl_learner', 'reel_annotator'])
def test_the_node_packages_use_the_shared_contract_and_bags(package: str) -> None:
    # No node package reads or writes bags, or names a topic, with code of its own.
    assert {'idrrl_interfaces', 'idrrl_bags'} <= declared(package)
