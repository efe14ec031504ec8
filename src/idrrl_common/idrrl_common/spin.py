"""Spinning a node until it is done or its context is shut down (used by every node's main).

rclpy's signal handler shuts the context down from the outside. If that happens while the
executor is building its wait set, rclpy raises an RCLError ("the given context is not valid")
instead of ExternalShutdownException; both mean the same clean shutdown. Any error while the
context is still valid is a real error and propagates.
"""

from __future__ import annotations

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.task import Future


def spin_until_shutdown(node: Node, future: Future | None = None) -> None:
    """Spin ``node`` (until ``future`` completes, if given) and return on any clean shutdown."""
    try:
        if future is None:
            rclpy.spin(node)
        else:
            rclpy.spin_until_future_complete(node, future)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if node.context.ok():
            raise
        # The context was shut down under the executor (signal): a clean shutdown.
