"""Run ids: one rule and one default format for every package.

A run id names ``runs/<id>/`` (the learner), ``bags/<id>/`` (the recorder), the runs an
annotation file covers, and what ``idrrl-bringup`` passes to all three: a plain directory name of
1-128 letters, digits, ``.``, ``_`` or ``-``, starting with a letter or digit. The default, when a
node is given none, is the UTC time of the start in ISO 8601 basic format, e.g.
``20250131T235959Z`` (two runs started in the same second into the same root are refused by the
second one: a run directory is never reused for a new run).
"""

from __future__ import annotations

import datetime
import re
from typing import Any

from idrrl_common.validation import brief

RUN_ID_PATTERN = re.compile(r'[A-Za-z0-9][A-Za-z0-9._-]{0,127}')
RUN_ID_RULE = '1-128 letters, digits, ".", "_" or "-", starting with a letter or digit'
RUN_ID_FORMAT = '%Y%m%dT%H%M%SZ'


def is_run_id(value: Any) -> bool:
    """``value`` is a string that follows the rule."""
    return isinstance(value, str) and RUN_ID_PATTERN.fullmatch(value) is not None


def run_id_problem(value: Any, what: str = 'run_id') -> str | None:
    """None if ``value`` is a run id, else the sentence that says why not (it quotes ``value``,
    cut to a readable length, as ``what``)."""
    if is_run_id(value):
        return None
    return f'{what} must be {RUN_ID_RULE}, got {brief(value)}'


def check_run_id(value: Any, error: type[Exception], what: str = 'run_id',
                 context: str = '') -> str:
    """``value`` if it is a run id.

    Raises:
        error: It is not; the message is :func:`run_id_problem`'s, then ``context``.
    """
    problem = run_id_problem(value, what)
    if problem is not None:
        raise error(problem + context)
    return str(value)


def new_run_id(now: datetime.datetime | None = None) -> str:
    """The default run id: ``now`` (default: the current time) in UTC, ``%Y%m%dT%H%M%SZ``."""
    now = now or datetime.datetime.now(datetime.UTC)
    return now.astimezone(datetime.UTC).strftime(RUN_ID_FORMAT)
