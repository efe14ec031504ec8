"""Run ids: the one rule every package checks (interfaces, bags, learner, bringup), its messages
and the default format."""

from __future__ import annotations

import datetime

import pytest

from idrrl_bags.errors import RecordingError
from idrrl_bags.run_index import check_run_id as bags_check
from idrrl_bringup.nodes import BringupError
from idrrl_bringup.plan import check_run_id as bringup_check
from idrrl_common.errors import ConfigError
from idrrl_interfaces.annotations import AnnotationError
from idrrl_interfaces.annotations import check_run_id as annotations_check
from idrrl_interfaces.run_ids import (
    RUN_ID_PATTERN,
    check_run_id,
    is_run_id,
    new_run_id,
    run_id_problem,
)
from idrrl_learner.run_directory import RunDirectory

GOOD = ['a', '7', 'run_1.b-2', '20250131T235959Z', 'x' * 128]
BAD = ['', '-a', '.hidden', '_x', 'a/b', '../x', 'a b', 'é', 'x' * 129, None, 7, b'abc']


@pytest.mark.parametrize('value', GOOD)
def test_good_run_ids_pass_every_check(value: str, tmp_path) -> None:
    assert is_run_id(value) and run_id_problem(value) is None
    assert check_run_id(value, ValueError) == value
    assert annotations_check(value) == bags_check(value) == bringup_check(value) == value
    assert RunDirectory.of(tmp_path, value).path == tmp_path / value


@pytest.mark.parametrize('value', BAD)
def test_bad_run_ids_are_refused_alike_with_the_package_error(value: object, tmp_path) -> None:
    assert not is_run_id(value)
    problem = run_id_problem(value)
    assert problem is not None and problem.startswith('run_id must be 1-128 letters')
    assert repr(value)[:20] in problem
    for check, error in ((annotations_check, AnnotationError), (bags_check, RecordingError)):
        with pytest.raises(error, match='run_id must be 1-128 letters'):
            check(value)
    with pytest.raises(ConfigError, match='run_id must be 1-128 letters'):
        RunDirectory.of(tmp_path, value)  # type: ignore[arg-type]
    with pytest.raises(BringupError, match=r'run id must be .* \(it names runs/<id>'):
        bringup_check(value)  # type: ignore[arg-type]


def test_a_long_bad_value_is_quoted_cut() -> None:
    problem = run_id_problem('/' * 10_000, what='run')
    assert problem is not None and problem.startswith('run must be')
    assert len(problem) < 200 and '(10002 characters)' in problem


def test_the_default_is_the_utc_start_in_basic_format() -> None:
    now = datetime.datetime(2025, 1, 31, 23, 59, 59, tzinfo=datetime.UTC)
    assert new_run_id(now) == '20250131T235959Z'
    east = now.astimezone(datetime.timezone(datetime.timedelta(hours=5)))
    assert new_run_id(east) == '20250131T235959Z'
    assert RUN_ID_PATTERN.fullmatch(new_run_id())
