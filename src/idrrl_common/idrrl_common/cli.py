"""The command lines' shared argument parser: a bad option is one line, not a usage screen.

argparse answers a mistyped option with the whole usage (22 lines for idrrl-experiment) and
then the error; every executable of the project uses :class:`ArgumentParser` instead, which
prints ``PROG: error: MESSAGE (see PROG --help)`` and exits with status 2.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any, NoReturn

EXIT_USAGE = 2


class ArgumentParser(argparse.ArgumentParser):
    """argparse.ArgumentParser whose errors are one line pointing to --help."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def bounded(kind: type[int] | type[float], minimum: float = 0, *, strict: bool = False,
            unit: str = '') -> Callable[[str], Any]:
    """An argparse ``type=``: an int (``kind=int``) or a finite float ``>= minimum`` (``>`` with
    ``strict``), with one-line errors that say what was expected, e.g.
    ``bounded(float, 0, strict=True, unit=' of seconds')`` answers ``-d x`` with "expected a number
    of seconds, got 'x'" and ``-d 0`` with "expected a finite number of seconds > 0, got '0'"."""
    noun = 'an integer' if kind is int else 'a number'
    bound_noun = noun if kind is int else 'a finite number'
    relation = '>' if strict else '>='

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError as err:
            msg = f'expected {noun}{unit}, got {text!r}'
            raise argparse.ArgumentTypeError(msg) from err
        if not math.isfinite(value) or value < minimum or (strict and value == minimum):
            msg = f'expected {bound_noun}{unit} {relation} {minimum:g}, got {text!r}'
            raise argparse.ArgumentTypeError(msg)
        return value

    parse.__name__ = f'{kind.__name__} {relation} {minimum:g}'
    return parse


positive_seconds = bounded(float, 0, strict=True, unit=' of seconds')
"""argparse ``type=``: a finite number of seconds > 0."""
