"""The shipped training file (config/train-arm.yaml, ``make train``) against the real learner
node. Moved here from idrrl_learner's test_learner_node_eval.py with the file itself (the
learner's tests do not import idrrl_bringup)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rclpy.parameter import Parameter

from idrrl_bringup import params_check
from idrrl_bringup.nodes import LEARNER
from idrrl_bringup.params_check import load_params
from idrrl_bringup.plan import make_plan
from idrrl_learner import node as learner_node


def test_the_shipped_training_file_builds_its_learner(context: Any, tmp_path: Path) -> None:
    """config/train-arm.yaml (make train): bringup accepts it and the learner node builds from
    its learner section (every key declared, every value valid) with the settings it names."""
    path = Path(params_check.__file__).resolve().parents[1] / 'config' / 'train-arm.yaml'
    file = load_params(path)
    plan = make_plan(file, run_id='t', runs_root=tmp_path, exists=lambda p: False)
    section = {**file.sections[LEARNER], **plan.overrides[LEARNER]}
    node = learner_node.LearnerNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in section.items()])
    try:
        assert node.eval_every == 250 and node.stop_when_balanced and node.give_up_after == 2
        assert node.learner.spec.n_states == 14          # the code's 9 and 5 speed estimates
        assert node.learner.agent.levels[0].coder.cfg.n_tilings == 32
    finally:
        node.destroy_node()
