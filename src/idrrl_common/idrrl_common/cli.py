"""The command lines' shared argument parser: a bad option is one line, not a usage screen.

argparse answers a mistyped option with the whole usage (22 lines for idrrl-experiment) and
then the error; every executable of the project uses :class:`ArgumentParser` instead, which
prints ``PROG: error: MESSAGE (see PROG --help)`` and exits with status 2.
"""

from __future__ import annotations

import argparse
from typing import NoReturn

EXIT_USAGE = 2


class ArgumentParser(argparse.ArgumentParser):
    """argparse.ArgumentParser whose errors are one line pointing to --help."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f'{self.prog}: error: {message} (see {self.prog} --help)\n')
