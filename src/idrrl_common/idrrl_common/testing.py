"""Test support shared by the packages' suites: a fresh rclpy context per test.

Every node test runs in a context of its own (its own participant, shut down afterwards), so
that one test's nodes never see another's. :func:`rclpy_context` is the one way the suites make
one: the root ``conftest.py`` wraps it as the ``context`` fixture, and tests that need two
contexts or ROS arguments call it directly. rclpy is imported on use, so importing this module
costs nothing for tests without ROS.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from typing import Any

FUZZ_SCALE_ENV = 'IDRRL_FUZZ_SCALE'


def fuzz_examples(full: int) -> int:
    """How many examples a fuzz test runs: ``full`` (what ``make test`` and CI run), times
    ``$IDRRL_FUZZ_SCALE`` when set (a number in (0, 1]; ``make test-fast`` sets 0.25 for the
    inner loop of development), at least 1."""
    text = os.environ.get(FUZZ_SCALE_ENV, '').strip()
    if not text:
        return full
    try:
        scale = float(text)
    except ValueError:
        scale = float('nan')
    if not 0.0 < scale <= 1.0:
        msg = f'{FUZZ_SCALE_ENV}={text!r} is invalid: expected a number in (0, 1]'
        raise ValueError(msg)
    return max(1, round(full * scale))


@contextlib.contextmanager
def rclpy_context(args: Sequence[str] | None = None) -> Iterator[Any]:
    """A new rclpy ``Context``, initialised (with ``args``, e.g. ``['x', '--ros-args', ...]``)
    for the ``with`` block and shut down after it, also when the block raises."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(args=None if args is None else list(args), context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
