"""Test support shared by the packages' suites: a fresh rclpy context per test.

Every node test runs in a context of its own (its own participant, shut down afterwards), so
that one test's nodes never see another's. :func:`rclpy_context` is the one way the suites make
one: the root ``conftest.py`` wraps it as the ``context`` fixture, and tests that need two
contexts or ROS arguments call it directly. rclpy is imported on use, so importing this module
costs nothing for tests without ROS.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Any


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
