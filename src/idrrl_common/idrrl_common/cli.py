"""The command lines' shared argument parser: a bad option is one line, not a usage screen.

argparse answers a mistyped option with the whole usage (22 lines for idrrl-experiment) and
then the error; every executable of the project uses :class:`ArgumentParser` instead, which
prints ``PROG: error: MESSAGE (see PROG --help)`` and exits with status 2.
"""

from __future__ import annotations

import argparse
import math
from typing import NoReturn

EXIT_USAGE = 2


class ArgumentParser(argparse.ArgumentParser):
    """argparse.ArgumentParser whose errors are one line pointing to --help."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def positive_seconds(text: str) -> float:
    """argparse ``type=``: a finite number of seconds > 0 (one-line error otherwise)."""
    try:
        value = float(text)
    except ValueError as err:
        msg = f'expected a number of seconds, got {text!r}'
        raise argparse.ArgumentTypeError(msg) from err
    if not math.isfinite(value) or value <= 0.0:
        msg = f'expected a finite number of seconds > 0, got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return value
