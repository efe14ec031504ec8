"""The command lines' shared argparse types: bounds, kinds and one-line messages."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

import pytest

from idrrl_common.cli import ArgumentParser, bounded, positive_seconds


@pytest.mark.parametrize(('parse', 'text', 'value'), [
    (bounded(float, 0), '0', 0.0),
    (bounded(float, 0), '2.5', 2.5),
    (bounded(float, 0, strict=True), '1e-9', 1e-9),
    (bounded(int, 0), '0', 0),
    (bounded(int, 3), '7', 7),
    (positive_seconds, '0.25', 0.25),
])
def test_accepted_values_keep_their_kind(parse: Callable[[str], Any], text: str,
                                         value: float) -> None:
    got = parse(text)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize(('parse', 'text', 'message'), [
    (bounded(float, 0, strict=True), '0', "expected a finite number > 0, got '0'"),
    (bounded(float, 0), '-1', "expected a finite number >= 0, got '-1'"),
    (bounded(float, 0), 'nan', "expected a finite number >= 0, got 'nan'"),
    (bounded(float, 0), 'inf', "expected a finite number >= 0, got 'inf'"),
    (bounded(float, 0), 'x', "expected a number, got 'x'"),
    (bounded(int, 0), '1.5', "expected an integer, got '1.5'"),
    (bounded(int, 0), '-2', "expected an integer >= 0, got '-2'"),
    (bounded(int, 1, unit=' number of milliseconds'), '0',
     "expected an integer number of milliseconds >= 1, got '0'"),
    (positive_seconds, '0', "expected a finite number of seconds > 0, got '0'"),
    (positive_seconds, 'soon', "expected a number of seconds, got 'soon'"),
])
def test_rejected_values_say_what_was_expected(parse: Callable[[str], Any], text: str,
                                               message: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError) as err:
        parse(text)
    assert str(err.value) == message


def test_a_bad_value_is_one_line_with_exit_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    parser = ArgumentParser(prog='tool')
    parser.add_argument('--rate', type=bounded(float, 0, strict=True))
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(['--rate', '-3'])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err == "tool: error: argument --rate: expected a finite number > 0, got '-3' " \
        '(see tool --help)\n'
    assert math.isclose(parser.parse_args(['--rate', '0.5']).rate, 0.5)
