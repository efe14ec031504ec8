"""Fuzzing idrrl-bringup's parameters-file checker (issue 14): whatever a file holds, the check
ends quickly with a plan or with its documented error (BringupError, a ConfigError), never
another exception and never a hang."""

from __future__ import annotations

import datetime
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from idrrl_bringup import params_check
from idrrl_bringup import plan as bringup_plan
from idrrl_bringup.nodes import NODES, BringupError
from idrrl_bringup.params_check import ParamsFile, check_parameter_names
from idrrl_common.testing import fuzz_examples

NOW = datetime.datetime(2025, 1, 31, 23, 59, 59, tzinfo=datetime.UTC)
DECLARED = params_check.declared_parameters()
NAMES = sorted(set().union(*DECLARED.values()))
SECTIONS = ['learner', 'arm_sim', 'recorder', '/**', '/learner', '/arm_sim', 'Learner', 'sim',
            '']
# No database: nothing written into the source tree (.hypothesis/).
FUZZ = settings(max_examples=fuzz_examples(1000), deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def check(text: str, exists: bool) -> None:
    """The whole pre-start check of bringup's main: BringupError or a usable plan."""
    try:
        params = ParamsFile(Path('f.yaml'), params_check.parse_params(text, 'f.yaml'))
        check_parameter_names(params, DECLARED)
        plan = bringup_plan.make_plan(params, cwd=Path('/nonexistent/cwd'), now=NOW,
                                 exists=lambda _p: exists)
        for spec in NODES:
            argv = plan.command(spec, '/bin/node')
            assert argv[:4] == ['/bin/node', '--ros-args', '--params-file', 'f.yaml']
    except BringupError as err:
        assert str(err) and '\n' not in str(err), str(err)  # one line, naming the problem


scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-2**70, max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.sampled_from(['text', 'code', 'maze', 'lockstep', '', 'true', '1e5', 'runs', '../x']))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8)
keys = st.one_of(st.sampled_from(NAMES), st.sampled_from(NAMES).map(lambda n: n[:-1] + 'x'),
                 st.text(min_size=0, max_size=10), st.integers(), st.booleans(), st.none())
sections = st.dictionaries(keys, values, max_size=6)
bodies = st.one_of(
    sections.map(lambda p: {'ros__parameters': p}),
    st.just({'ros__parameters': None}),
    st.dictionaries(st.text(max_size=8), values, max_size=2),
    values)
documents = st.one_of(
    st.dictionaries(st.one_of(st.sampled_from(SECTIONS), st.text(max_size=6), st.integers()),
                    bodies, max_size=4),
    values)


@pytest.mark.timeout(60)
@FUZZ
@given(doc=documents, exists=st.booleans())
def test_generated_files_give_a_plan_or_a_bringup_error(doc: Any, exists: bool) -> None:
    check(yaml.safe_dump(doc, allow_unicode=True), exists)


@pytest.mark.timeout(60)
@FUZZ
@given(text=st.text(alphabet=st.sampled_from(list(':-{}[]&*!|>#\'" \n\tabc0.1_/')),
                    max_size=80), exists=st.booleans())
def test_arbitrary_text_gives_a_plan_or_a_bringup_error(text: str, exists: bool) -> None:
    check(text, exists)


@pytest.mark.timeout(20)
@pytest.mark.parametrize('text', [
    'learner: &a\n  ros__parameters:\n    x: *a\n',                      # refers to itself
    'learner:\n  ros__parameters: &a\n    b: *a\n',
    # 2^20 parameters from 22 lines: each level holds the one below twice
    'learner:\n  ros__parameters:\n'
    + ''.join(f'    l{i}: &l{i} {{a: *l{i - 1}, b: *l{i - 1}}}\n' if i else '    l0: &l0 {v: 1}\n'
              for i in range(20)),
])
def test_alias_bombs_are_refused_quickly(text: str) -> None:
    started = time.monotonic()
    with pytest.raises(BringupError, match='nested more than|more than 10000 parameters'):
        params_check.parse_params(text, 'f.yaml')
    assert time.monotonic() - started < 5.0


def test_a_task_no_node_has_is_a_bringup_error() -> None:
    params = ParamsFile(Path('f.yaml'), params_check.parse_params(
        'arm_sim:\n  ros__parameters:\n    task: maze\n'))
    with pytest.raises(BringupError, match=r"arm_sim.task 'maze' is invalid"):
        bringup_plan.make_plan(params, cwd=Path('/x'), now=NOW, exists=lambda _p: False)
