"""Sending annotations: the transient-local topic (late joiners) and the export bag.

rclpy tests use their own contexts (never the global default one); run them with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a private ``ROS_DOMAIN_ID``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest
import rclpy
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rosbags.rosbag2 import Reader as RosbagsReader
from std_msgs.msg import String

from idrrl_interfaces.annotations import (
    ANNOTATION_TOPIC,
    Annotation,
    AnnotationSet,
    LatestSnapshots,
    annotation_qos_profile,
    loads,
)
from idrrl_interfaces.cdr import default_typestore
from reel_annotator.bagmodel import EpisodeBag
from reel_annotator.errors import SenderError
from reel_annotator.sender import (
    AnnotationSender,
    create_annotation_subscription,
    export_annotation_bag,
)

WAIT_S = 30.0  # an upper bound for discovery on a loaded machine, not a speed requirement


def ann(i: int, run_id: str = 'run1', reward: float = -1.0) -> Annotation:
    return Annotation(f'{i:032x}', run_id, 0, 10 * i, 10 * i + 5, reward, 100 + i, 100 + i)


class Receiver:
    """A late-joining subscriber on its own node and executor."""

    def __init__(self, context: Context, name: str) -> None:
        self.node = rclpy.create_node(name, context=context)
        self.got: list[AnnotationSet] = []
        self.rejects: list[str] = []
        self.latest = LatestSnapshots()
        create_annotation_subscription(self.node, self._on, on_reject=self.rejects.append)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def _on(self, aset: AnnotationSet) -> None:
        self.got.append(aset)
        self.latest.offer(aset)

    def spin_until(self, done: Callable[[], bool]) -> bool:
        deadline = time.monotonic() + WAIT_S
        while not done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return done()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def test_a_subscriber_started_later_gets_the_snapshots(context: Context) -> None:
    r1 = AnnotationSet('run1', 1, (ann(0), ann(1)))
    r2 = AnnotationSet('run1', 2, (ann(1, reward=0.5),))        # ann 0 deleted, ann 1 edited
    other = AnnotationSet('run2', 1, (ann(7, run_id='run2'),))
    with AnnotationSender() as sender:                             # its own context
        for aset in (r1, r2, r2, other):                           # r2 twice: idempotent
            sender.publish(aset)
        assert sender.published == 4
        receiver = Receiver(context, 'late_learner')               # joins after publishing
        try:
            assert receiver.spin_until(lambda: len(receiver.got) >= 4), receiver.got
            assert receiver.got == [r1, r2, r2, other]             # history, in order
            assert receiver.latest.get('run1') == r2
            assert [a.id for a in receiver.latest.annotations()] == [f'{1:032x}', f'{7:032x}']
            assert receiver.latest.get('run1').annotations[0].reward == 0.5
            assert sender.subscription_count >= 1
            # A live edit after the subscriber joined arrives too.
            r3 = AnnotationSet('run1', 3, ())
            sender.publish(r3)
            assert receiver.spin_until(lambda: receiver.latest.get('run1') == r3)
            assert receiver.latest.get('run1').annotations == ()
            assert receiver.rejects == []
        finally:
            receiver.close()
    assert sender.closed
    with pytest.raises(SenderError, match='closed'):
        sender.publish(r1)


def test_sender_on_a_given_context_and_rejected_messages(context: Context) -> None:
    sender = AnnotationSender(context, node_name='reel_sender_test')
    junk_node = rclpy.create_node('junk_publisher', context=context)
    junk = junk_node.create_publisher(String, ANNOTATION_TOPIC, annotation_qos_profile())
    try:
        junk.publish(String(data='{"format": "idrrl-annotations", "version": 99}'))
        junk.publish(String(data='not json'))
        sender.publish(AnnotationSet('run1', 5, (ann(3),)))
        receiver = Receiver(context, 'learner_with_rejects')
        try:
            assert receiver.spin_until(lambda: receiver.got and len(receiver.rejects) >= 2)
            assert receiver.got == [AnnotationSet('run1', 5, (ann(3),))]
            assert any('version 99 is newer' in r for r in receiver.rejects)
            assert any('not valid JSON' in r for r in receiver.rejects)
        finally:
            receiver.close()
        with pytest.raises(SenderError, match='takes an AnnotationSet'):
            sender.publish('{}')  # type: ignore[arg-type]
    finally:
        sender.close()
        junk_node.destroy_node()
    assert context.ok()  # a given context is left to its owner


def test_export_bag_is_readable_by_rosbags_mcap_and_the_reel(tmp_path: Path) -> None:
    aset = AnnotationSet('run1', 4, (ann(0), ann(1, reward=0.25)))
    out = tmp_path / 'exports' / 'run1_annotations'
    info = export_annotation_bag(aset, out, stamp_ns=123_456_789)
    assert info.message_counts == {ANNOTATION_TOPIC: 1}
    ts = default_typestore()
    with RosbagsReader(out) as reader:
        (conn,) = reader.connections
        assert (conn.topic, conn.msgtype) == (ANNOTATION_TOPIC, 'std_msgs/msg/String')
        qos = conn.ext.offered_qos_profiles[0]
        assert qos.durability.name == 'TRANSIENT_LOCAL' and qos.reliability.name == 'RELIABLE'
        assert qos.depth == 100
        ((_, stamp, raw),) = list(reader.messages())
    assert stamp == 123_456_789
    assert loads(ts.deserialize_cdr(raw, conn.msgtype).data) == aset
    with next(out.glob('*.mcap')).open('rb') as handle:
        decoded = list(make_reader(handle, decoder_factories=[DecoderFactory()])
                       .iter_decoded_messages())
    assert len(decoded) == 1 and loads(decoded[0].decoded_message.data) == aset
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['custom_data']['idrrl.annotations.revision'] == '4'
    with EpisodeBag(out) as bag:
        assert loads(bag.message(ANNOTATION_TOPIC, 0).msg.data) == aset


def test_export_refuses_an_existing_path(tmp_path: Path) -> None:
    aset = AnnotationSet('run1', 1, (ann(0),))
    out = tmp_path / 'bag'
    export_annotation_bag(aset, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(SenderError, match='exists already; annotation bags are never overwr'):
        export_annotation_bag(AnnotationSet('run1', 2), out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    (tmp_path / 'empty').mkdir()
    with pytest.raises(SenderError, match='exists already'):
        export_annotation_bag(aset, tmp_path / 'empty')
    assert list((tmp_path / 'empty').iterdir()) == []
    (tmp_path / 'file').write_text('x')
    with pytest.raises(SenderError, match='exists already'):
        export_annotation_bag(aset, tmp_path / 'file')
    with pytest.raises(SenderError, match='stamp_ns must be an integer >= 0'):
        export_annotation_bag(aset, tmp_path / 'new', stamp_ns=-1)
    assert not (tmp_path / 'new').exists()
