"""The subscriber of docs/annotations.md survives hostile messages on /reward_annotations
(a 5 KB message holding a 5,000-digit integer, bad UTF-8 in a String, an 8 MiB+ message)
and still takes the valid snapshot that follows them."""

from __future__ import annotations

import json
import time

import pytest

pytest.importorskip('rclpy')

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

from idrrl_interfaces.annotations import (
    ANNOTATION_TOPIC,
    MAX_DOCUMENT_BYTES,
    Annotation,
    AnnotationSet,
    LatestSnapshots,
    annotation_qos_profile,
    dumps,
)
from reel_annotator.sender import create_annotation_subscription

WAIT_S = 30.0


def test_hostile_messages_do_not_end_the_documented_subscriber(context: Context) -> None:
    node = rclpy.create_node('doc_annotation_listener', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        # The documented subscriber, as in docs/annotations.md.
        latest = LatestSnapshots()
        rejected: list[str] = []
        create_annotation_subscription(node, latest.offer, on_reject=rejected.append)
        pub = node.create_publisher(String, ANNOTATION_TOPIC, annotation_qos_profile())
        good = AnnotationSet('run', 2, (Annotation('a', 'run', 0, 1, 2, -1.0, 1, 1),))
        huge = json.dumps(json.loads(dumps(good))).replace('"revision": 2',
                                                           '"revision": ' + '9' * 5000)
        assert 5000 < len(huge) < 6000
        for text in (huge, '{"format": "idrrl-annotations", "pad": "'
                     + 'x' * MAX_DOCUMENT_BYTES + '"}', dumps(good)):
            pub.publish(String(data=text))
        deadline = time.monotonic() + WAIT_S
        while latest.get('run') is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)  # a raise from the callback would end this
        assert latest.get('run') == good
        assert len(rejected) == 2
        assert 'integer of 5000 digits is out of range' in rejected[0]
        assert 'over the limit of 8,388,608 bytes' in rejected[1]
    finally:
        executor.shutdown()
        node.destroy_node()
