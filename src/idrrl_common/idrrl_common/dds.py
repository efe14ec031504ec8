"""The project's DDS default: discovery stays on this machine unless the user asks otherwise.

Every executable that starts rclpy calls :func:`default_to_localhost` before ``rclpy.init``,
so a node run on its own (``ros2 run``, a console script, a test) behaves like one started by
``idrrl-bringup`` or ``scripts/ws-env.sh``: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless
the variable is already set (``SUBNET`` to reach other machines, as ROS 2 documents it).
"""

from __future__ import annotations

import os

DISCOVERY_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
DEFAULT_RANGE = 'LOCALHOST'


def default_to_localhost() -> str:
    """Set the discovery range to LOCALHOST if it is unset or empty; return the range in use."""
    if not os.environ.get(DISCOVERY_ENV):
        os.environ[DISCOVERY_ENV] = DEFAULT_RANGE
    return os.environ[DISCOVERY_ENV]
