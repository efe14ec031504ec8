"""Ball-balancing arm simulator (Yaskawa MH5F carrying a plate with a ball; thesis Sec 3.4).

- :mod:`arm_sim.physics` — the arm's parameters and vectorised dynamics (numpy only).
- :mod:`arm_sim.env` — Gymnasium-style Env / VectorEnv on the physics, for learning without ROS.
- :mod:`arm_sim.task_code` — the task as the thesis author coded it (``task: code``).
- :mod:`arm_sim.markers` — the /arm/markers MarkerArray (RViz / Foxglove).
- :mod:`arm_sim.sim_core` — what the node does, without ROS: parameters, episodes, stamps,
  command validation, episode events.
- :mod:`arm_sim.node` — the ``arm_sim`` rclpy node, a thin adapter over ``sim_core``.

Only :mod:`arm_sim.node` imports rclpy. The topics, types and QoS it serves are
:mod:`idrrl_interfaces.arm`; the recorder and bag tools are :mod:`idrrl_bags`.
"""

__version__ = '0.1.0'
