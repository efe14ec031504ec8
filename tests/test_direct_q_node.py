"""The learner node's direct integrations (``feedback.integration: direct_q`` and the maze
code's ``direct_q_code``, with eligibility traces) and potential-based shaping, on bags.

The public implementation of the thesis applies feedback as Q updates at the annotated states
instead of shaping the reward. Here the learner node, with that integration, takes a snapshot
for the committed fixture run (tests/fixtures/arm_run) from ``/reward_annotations``; its worker
reads the annotated span's states from the fixture's bag; when the node installs the feedback
(as it does at the next control step) the Q-values of exactly the annotated states fall, by a
Q update with reward w h per state and action, and a second install of the same snapshot
changes nothing (idempotent by annotation id and revision).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from idrrl_common.testing import rclpy_context
from idrrl_interfaces.annotations import (
    ANNOTATION_TOPIC,
    Annotation,
    AnnotationSet,
    annotation_qos_profile,
    dumps,
)
from idrrl_learner.feedback_bags import ArmDecoder, BagEpisodeSource
from idrrl_learner.node import LearnerNode

FIXTURE = Path(__file__).resolve().parent / 'fixtures' / 'arm_run'
BAGS = FIXTURE / 'bags'
RUN = 'fixture'
EPISODE = 1
WEIGHT = 5.0


def _q(node: LearnerNode, states: np.ndarray) -> np.ndarray:
    agent = node.learner.agent  # type: ignore[union-attr]
    return np.stack([agent.q_values(agent.features(s[None, :]))[0] for s in states])


@pytest.mark.parametrize(('integration', 'traces'), [('direct_q', 'none'),
                                                     ('direct_q_code', 'accumulating')])
def test_direct_q_lowers_the_values_of_exactly_the_annotated_states(
        tmp_path: Path, integration: str, traces: str) -> None:
    from std_msgs.msg import String

    episode = BagEpisodeSource(BAGS, ArmDecoder())(RUN, EPISODE)
    stamps = episode.stamps_ns
    span = (int(stamps[20]), int(stamps[40]))  # 21 recorded states
    annotated = episode.states[20:41]
    elsewhere = episode.states[70:75]

    with rclpy_context() as context:
        node = LearnerNode(context=context, parameter_overrides=[
            Parameter('algo', value='q'), Parameter('q.tiles.memory_size', value=4096),
            Parameter('q.tiles.n_tilings', value=8), Parameter('q.traces', value=traces),
            Parameter('runs_root', value=str(tmp_path / 'runs')), Parameter('run_id', value='me'),
            Parameter('feedback.integration', value=integration),
            Parameter('feedback.shaping_weight', value=WEIGHT),
            Parameter('feedback.runs', value=RUN),
            Parameter('feedback.bags_root', value=str(BAGS))])
        sender = rclpy.create_node('direct_q_test_sender', context=context)
        pub = sender.create_publisher(String, ANNOTATION_TOPIC, annotation_qos_profile())
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.add_node(sender)
        ann = Annotation('a1', RUN, EPISODE, span[0], span[1], -1.0, 1, 1)
        pub.publish(String(data=dumps(AnnotationSet(RUN, 1, (ann,)))))
        fb = node.feedback
        assert fb is not None
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not fb.applied:
            executor.spin_once(timeout_sec=0.05)
        assert fb.applied == 1 and fb.rejected() == {}
        # Let the worker finish resolving the span before the node installs it.
        while time.monotonic() < deadline and node.feedback_installed is None:
            executor.spin_once(timeout_sec=0.05)
            learner = node.learner
            assert learner is not None
            node._install_feedback(learner)
        assert node.feedback_installed is not None
        assert node.feedback_installed.samples == len(annotated)
        # Installing it was the update: compare with a learner that never got it.
        before = np.zeros((len(annotated), 8))  # a fresh Q-learner is zero everywhere
        after = _q(node, annotated)
        assert np.all(after < before - 1e-9), after
        # Tiles the span never touched keep Q = 0 (8 tilings of 4,096 hashed rows: another
        # state may share a row by chance, so most, not all, stay exactly 0).
        far = _q(node, elsewhere)
        assert np.mean(far == 0.0) > 0.5, far
        # Resent, the same revision changes nothing.
        node.feedback_installed = None
        pub.publish(String(data=dumps(AnnotationSet(RUN, 1, (ann,)))))
        until = time.monotonic() + 1.0
        while time.monotonic() < until:
            executor.spin_once(timeout_sec=0.05)
            node._install_feedback(node.learner)
        np.testing.assert_array_equal(_q(node, annotated), after)
        node.destroy_node()
        sender.destroy_node()
