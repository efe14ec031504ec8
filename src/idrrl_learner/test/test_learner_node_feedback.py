"""The learner node's feedback parameters and its /reward_annotations subscription: bad and
foreign snapshots are counted and logged (info and warnings from the worker thread), never
fatal; a valid one for an unknown episode is applied with a counted rejection."""

from __future__ import annotations

import time
from pathlib import Path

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
from idrrl_learner.node import LearnerNode, parameter_table


def test_feedback_parameters_come_from_the_dataclass() -> None:
    table = parameter_table()
    for name in ('feedback.shaping_weight', 'feedback.width', 'feedback.target',
                 'feedback.integration', 'feedback.variables', 'feedback.enabled',
                 'feedback.bags_root', 'feedback.runs'):
        assert name in table, name
    assert table['feedback.integration'][1] == 'shaping'


def test_snapshots_on_the_topic_are_counted_and_never_fatal(tmp_path: Path) -> None:
    from std_msgs.msg import String

    with rclpy_context() as context:
        node = LearnerNode(context=context, parameter_overrides=[
            Parameter('algo', value='q'), Parameter('q.tiles.memory_size', value=4096),
            Parameter('runs_root', value=str(tmp_path / 'runs')), Parameter('run_id', value='me'),
            Parameter('feedback.bags_root', value=str(tmp_path / 'bags'))])
        sender = rclpy.create_node('feedback_test_sender', context=context)
        pub = sender.create_publisher(String, ANNOTATION_TOPIC, annotation_qos_profile())
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.add_node(sender)
        ann = Annotation('a1', 'me', 4, 0, 10, -1.0, 1, 1)
        for text in ('{broken', dumps(AnnotationSet('someone-else', 1, ())),
                     dumps(AnnotationSet('me', 1, (ann,)))):
            pub.publish(String(data=text))
        deadline = time.monotonic() + 20.0
        fb = node.feedback
        assert fb is not None
        while time.monotonic() < deadline and not (fb.applied and fb.drops['malformed']
                                                   and fb.drops['other_run']):
            executor.spin_once(timeout_sec=0.05)
        assert fb.drops == {'malformed': 1, 'other_run': 1}
        assert fb.applied == 1 and fb.rejected() == {'unknown_episode': 1}
        assert fb._thread.is_alive()  # the worker survived every log call
        ready = fb.take_ready()
        assert ready is not None and ready.samples == 0
        node.destroy_node()
        sender.destroy_node()
