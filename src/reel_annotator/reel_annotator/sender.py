"""Sending annotations to the learner: the ``/reward_annotations`` topic and an export bag.

No Qt. rclpy is imported only by :class:`AnnotationSender` and
:func:`create_annotation_subscription`, so :func:`export_annotation_bag` works without ROS.

Topic
    :data:`~idrrl_interfaces.annotations.ANNOTATION_TOPIC` (``/reward_annotations``),
    ``std_msgs/msg/String`` whose ``data`` is one JSON snapshot
    (:func:`idrrl_interfaces.annotations.dumps`: every annotation of one run at one revision).
    QoS: reliable, transient local, KEEP_LAST depth 100
    (:func:`~idrrl_interfaces.annotations.annotation_qos_profile`), so a learner that starts
    later still receives the newest 100 snapshots the sender published (while the sender
    lives). Receivers keep the highest revision per run; re-sending is idempotent and
    deletions are absences.

:class:`AnnotationSender` owns an rclpy context (unless given one), a node and a
single-threaded executor spinning in a daemon thread; :meth:`~AnnotationSender.publish` may
be called from any thread (the GUI's). The domain comes from the environment
(``ROS_DOMAIN_ID``); when the sender creates its own context and
``ROS_AUTOMATIC_DISCOVERY_RANGE`` is unset or empty, it sets it to ``LOCALHOST`` (the
project's default, :func:`idrrl_common.dds.default_to_localhost`: nothing leaves the machine
unless the user asks for ``SUBNET``).

Export bag
    :func:`export_annotation_bag` writes a NEW rosbag2 bag (v9, MCAP, the project's
    :class:`idrrl_bags.writer.EpisodeBagWriter`) with the one topic ``/reward_annotations``
    (offered QoS recorded: reliable, transient local, depth 100) holding **one message: the
    final snapshot** given, logged at ``stamp_ns`` (default: now, wall clock). Replaying the
    bag publishes that snapshot like the reel's "Send to learner" would. An existing path is
    refused.

API (contract shared with the GUI; *added* marks additions to the first draft)::

    AnnotationSender(context=None, *, node_name=NODE_NAME, topic=ANNOTATION_TOPIC)
        publish(aset); close(); context manager; closed, published *added*,
        subscription_count *added*
    create_annotation_subscription(node, callback, *, on_reject=None) *added*
    export_annotation_bag(aset, out_dir, *, stamp_ns=None) -> BagInfo
    (errors: reel_annotator.errors.SenderError)
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from idrrl_bags.errors import BagExistsError, RecordingError
from idrrl_bags.writer import BagInfo, EpisodeBagWriter, TopicInfo
from idrrl_common.dds import default_to_localhost
from idrrl_interfaces.annotations import (
    ANNOTATION_QOS_DEPTH,
    ANNOTATION_TOPIC,
    ANNOTATION_TYPE,
    AnnotationError,
    AnnotationSet,
    annotation_qos_profile,
    check_document_size,
    dumps,
    loads,
)
from idrrl_interfaces.arm import QosSpec
from idrrl_interfaces.cdr import default_typestore
from idrrl_interfaces.qos import qos_profile_dict
from reel_annotator.errors import SenderError

if TYPE_CHECKING:
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.subscription import Subscription

NODE_NAME = 'reel_annotation_sender'
ANNOTATION_QOS = QosSpec('annotations', reliable=True, transient_local=True,
                         depth=ANNOTATION_QOS_DEPTH)
_JOIN_TIMEOUT_S = 5.0


class AnnotationSender:
    """Publish annotation snapshots on ``/reward_annotations`` (see the module docstring).

    ``context``: an rclpy context that is already initialised (the caller shuts it down);
    None: the sender creates, initialises and on :meth:`close` shuts down its own.
    """

    def __init__(self, context: Context | None = None, *, node_name: str = NODE_NAME,
                 topic: str = ANNOTATION_TOPIC) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        self._owns_context = context is None
        if context is None:
            default_to_localhost()  # before rclpy.init: DDS stays on loopback unless asked
            context = Context()
            rclpy.init(context=context)
        self.context = context
        self.topic = topic
        self._string = String
        self._lock = threading.Lock()
        self._closed = False
        self.published = 0
        try:
            self.node = rclpy.create_node(node_name, context=context)
            self._publisher = self.node.create_publisher(String, topic,
                                                         annotation_qos_profile())
            self._executor = SingleThreadedExecutor(context=context)
            self._executor.add_node(self.node)
        except Exception:
            if self._owns_context:
                context.try_shutdown()
            raise
        self._thread = threading.Thread(target=self._spin, name='annotation-sender',
                                        daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while self.context.ok() and not self._closed:
                self._executor.spin_once(timeout_sec=0.1)
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        except Exception:
            if self.context.ok() and not self._closed:
                raise
            # The context or executor was shut down under spin_once: a clean stop.

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def subscription_count(self) -> int:
        """Subscribers currently matched on the topic."""
        if self._closed:
            return 0
        return int(self._publisher.get_subscription_count())

    def publish(self, aset: AnnotationSet) -> None:
        """Publish one snapshot (all annotations of its run at its revision)."""
        if not isinstance(aset, AnnotationSet):
            msg = f'publish takes an AnnotationSet, got {type(aset).__name__}'
            raise SenderError(msg)
        text = dumps(aset)
        try:
            check_document_size(len(text.encode('utf-8')), 'the annotation message')
        except AnnotationError as err:
            raise SenderError(str(err)) from err
        with self._lock:
            if self._closed:
                msg = 'the annotation sender is closed'
                raise SenderError(msg)
            self._publisher.publish(self._string(data=text))
            self.published += 1

    def close(self) -> None:
        """Stop the executor, destroy the node and (if owned) shut the context down."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._thread.join(_JOIN_TIMEOUT_S)
        self._executor.shutdown(timeout_sec=_JOIN_TIMEOUT_S)
        self.node.destroy_node()
        if self._owns_context:
            self.context.try_shutdown()

    def __enter__(self) -> AnnotationSender:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def create_annotation_subscription(
    node: Node,
    callback: Callable[[AnnotationSet], None],
    *,
    on_reject: Callable[[str], None] | None = None,
    topic: str = ANNOTATION_TOPIC,
) -> Subscription:
    """Subscribe ``node`` to annotation snapshots with the topic's QoS.

    ``callback`` gets each valid :class:`AnnotationSet` (every one, in arrival order: keep
    the newest per run with :class:`idrrl_interfaces.annotations.LatestSnapshots`). A message
    that is not a valid document is dropped and ``on_reject(reason)`` called (default: a
    warning in the node's log, throttled to one per 5 s). ``loads`` raises nothing but
    :class:`AnnotationError` (also for a message over ``MAX_DOCUMENT_BYTES``, an integer of
    5,000 digits, bad UTF-8), so no message can end the subscriber.
    """
    from std_msgs.msg import String

    def receive(msg: Any) -> None:
        try:
            aset = loads(msg.data)
        except AnnotationError as err:
            if on_reject is not None:
                on_reject(str(err))
            else:
                node.get_logger().warning(f'dropped an annotation message: {err}',
                                          throttle_duration_sec=5.0)
            return
        callback(aset)

    return node.create_subscription(String, topic, receive, annotation_qos_profile())


def _string_cdr(text: str) -> bytes:
    ts = default_typestore()
    return bytes(ts.serialize_cdr(ts.types[ANNOTATION_TYPE](text), ANNOTATION_TYPE))


def export_annotation_bag(aset: AnnotationSet, out_dir: str | os.PathLike[str], *,
                          stamp_ns: int | None = None) -> BagInfo:
    """Write a new bag at ``out_dir`` with one ``/reward_annotations`` message: ``aset``.

    Refuses an existing ``out_dir`` (:class:`SenderError`, nothing written). ``stamp_ns``
    is the message's log time (default ``time.time_ns()``).
    """
    if not isinstance(aset, AnnotationSet):
        msg = f'export_annotation_bag takes an AnnotationSet, got {type(aset).__name__}'
        raise SenderError(msg)
    stamp = time.time_ns() if stamp_ns is None else stamp_ns
    if isinstance(stamp, bool) or not isinstance(stamp, int) or stamp < 0:
        msg = f'stamp_ns must be an integer >= 0, got {stamp_ns!r}'
        raise SenderError(msg)
    path = Path(out_dir)
    if os.path.lexists(path):
        msg = f'export path {path} exists already; annotation bags are never overwritten'
        raise SenderError(msg)
    topic = TopicInfo(ANNOTATION_TOPIC, ANNOTATION_TYPE,
                      (qos_profile_dict(ANNOTATION_QOS),))
    custom = {'idrrl.annotations.run_id': aset.run_id,
              'idrrl.annotations.revision': str(aset.revision),
              'idrrl.annotations.count': str(len(aset))}
    try:
        writer = EpisodeBagWriter(path, [topic], custom_data=custom)
    except BagExistsError as err:
        msg = f'export path {path} exists already; annotation bags are never overwritten'
        raise SenderError(msg) from err
    try:
        writer.write(ANNOTATION_TOPIC, ANNOTATION_TYPE, stamp, _string_cdr(dumps(aset)))
    except RecordingError as err:
        writer.abort()
        msg = f'cannot export annotations to {path}: {err}'
        raise SenderError(msg) from err
    return writer.close()
