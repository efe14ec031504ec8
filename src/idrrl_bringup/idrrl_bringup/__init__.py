"""The graph level of IDRRL: ``idrrl-bringup`` (:mod:`idrrl_bringup.cli`) and the tools that
work on whole runs of the graph: ``idrrl-train`` (:mod:`idrrl_bringup.train`),
``idrrl-offline`` (:mod:`idrrl_bringup.offline`) and ``idrrl-graph-check``
(:mod:`idrrl_bringup.graph_check`).

It depends on the nodes' packages (arm_sim, idrrl_learner), never the other way round.
"""
