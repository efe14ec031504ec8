"""IDRRL: iterative dimensionality-reduced reinforcement learning (Curran 2017).

The core (tile coding, Q-learning, DRRL, IDRRL, reducers, domains, demonstrations,
checkpoints) imports neither rclpy nor Qt; the ROS node is a thin adapter over it.
"""

__version__ = '0.1.0'
