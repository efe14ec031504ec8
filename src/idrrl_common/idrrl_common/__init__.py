"""What every package of the project shares, and nothing else.

- :mod:`idrrl_common.errors` — the root of the project's exceptions and ``ConfigError``.
- :mod:`idrrl_common.atomic` — atomic file writes (checkpoints, bag metadata, run indexes,
  annotation files).
- :mod:`idrrl_common.domain` — the Gymnasium-style protocol every domain follows
  (``DomainSpec``, ``Env``, ``VectorEnv``).
- :mod:`idrrl_common.spin` — spinning a node until it is done or shut down (needs rclpy; the
  other modules import neither rclpy nor Qt).

It exists so that ``arm_sim`` (the simulator and recorder) and ``idrrl_learner`` (which trains
on the arm and so depends on ``arm_sim``) do not depend on each other in a cycle.
"""
