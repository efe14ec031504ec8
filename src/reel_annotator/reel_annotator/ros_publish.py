"""Publishing chosen topics during playback, with the recorded QoS, plus ``/clock``.

:class:`PlaybackPublisher` owns an rclpy context and node of its own (no executor: it only
publishes). Each topic is published with the QoS its publishers offered when it was recorded,
by ``idrrl-replay``'s rule (:func:`idrrl_interfaces.playback.playback_qos`: reliable and
transient local only if every recorded publisher was, keep all if any kept all, else the
largest depth; the contract's QoS for a contract topic recorded without offers), the message
bytes exactly as recorded (``publish`` of the raw CDR). ``/clock`` carries the playhead's bag time
(rosgraph_msgs/Clock, best effort, depth 1, as ``ros2 bag play --clock`` does) unless
``/clock`` itself is among the chosen topics.

:meth:`PlaybackPublisher.advance` is called with every playhead move: moving forward by a
small step publishes every message passed over (in log-time order across topics); a jump
(backwards, or further than ``max_gap_ns``) publishes only the latest message of each
topic at the new time, as scrubbing in rqt_bag does.

The domain comes from ``ROS_DOMAIN_ID``; discovery is kept on loopback unless
``ROS_AUTOMATIC_DISCOVERY_RANGE`` says otherwise (:func:`idrrl_common.dds.default_to_localhost`).
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from idrrl_common.dds import default_to_localhost
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.playback import playback_qos

DEFAULT_MAX_GAP_NS = 2_000_000_000
MAX_BURST = 5000  # messages per advance at most (a 16x jump over a dense bag)
NODE_NAME = 'reel_player'


def playback_profile(topic: str, type_name: str, offered: Sequence[Any]) -> Any:
    """The rclpy QoSProfile to publish ``topic`` with during playback: the rule of
    ``idrrl-replay`` (:func:`idrrl_interfaces.playback.playback_qos`, over all of the recorded
    publishers' offers; the contract's QoS for a contract topic recorded without any), so that
    playing a bag from the reel and from the command line offer the same QoS."""
    return ifc.qos_profile(playback_qos(topic, type_name, offered))


class PlaybackPublisher:
    """Publishes the chosen topics of one bag as the playhead moves (see the module doc).

    ``skipped`` maps topics that could not be published to why (unknown message type).
    ``published`` counts messages sent per topic (``/clock`` included).
    """

    def __init__(self, bag: Any, topics: Iterable[str], *, context: Any = None,
                 publish_clock: bool = True, max_gap_ns: int = DEFAULT_MAX_GAP_NS) -> None:
        import rclpy
        from rclpy.context import Context

        default_to_localhost()  # before rclpy.init: DDS stays on loopback unless asked
        self.bag = bag
        self.max_gap_ns = int(max_gap_ns)
        self._own_context = context is None
        self.context = context if context is not None else Context()
        if self._own_context:
            rclpy.init(context=self.context)
        self.node: Any = rclpy.create_node(NODE_NAME, context=self.context)  # None once closed
        self.skipped: dict[str, str] = {}
        self.published: dict[str, int] = {}
        self._publishers: dict[str, Any] = {}
        for topic in topics:
            track = bag.tracks.get(topic)
            if track is None:
                self.skipped[topic] = 'not in the bag'
                continue
            try:
                msg_type = ifc.message_class(track.type_name)
            except (ImportError, AttributeError, ValueError) as err:
                self.skipped[topic] = f'type {track.type_name!r} is not available: {err}'
                continue
            self._publishers[topic] = self.node.create_publisher(
                msg_type, topic, playback_profile(topic, track.type_name,
                                                  track.qos_profiles()))
            self.published[topic] = 0
        self._clock_pub = None
        if publish_clock and ifc.CLOCK not in self._publishers:
            from rosgraph_msgs.msg import Clock

            self._clock_pub = self.node.create_publisher(Clock, ifc.CLOCK,
                                                         ifc.qos_profile(ifc.CLOCK_QOS))
            self.published[ifc.CLOCK] = 0
        self._last_ns: int | None = None

    @property
    def topics(self) -> list[str]:
        return list(self._publishers)

    def advance(self, t_ns: int) -> int:
        """The playhead is now at ``t_ns``: publish what it passed; returns messages sent."""
        t_ns = int(t_ns)
        last, self._last_ns = self._last_ns, t_ns
        sent = 0
        if last is None or t_ns < last or t_ns - last > self.max_gap_ns:
            for topic, pub in self._publishers.items():
                i = self.bag.index_at(topic, t_ns)
                if i >= 0:
                    pub.publish(self.bag.raw(topic, i)[1])
                    self.published[topic] += 1
                    sent += 1
        elif t_ns > last:
            sent += self._publish_between(last, t_ns)
        if self._clock_pub is not None and t_ns != last:
            from builtin_interfaces.msg import Time
            from rosgraph_msgs.msg import Clock

            sec, nanosec = divmod(max(t_ns, 0), 10**9)
            self._clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))
            self.published[ifc.CLOCK] += 1
        return sent

    def _publish_between(self, t0_ns: int, t1_ns: int) -> int:
        """Messages with ``t0 < stamp <= t1`` of all topics, merged in log-time order."""
        ranges: list[tuple[int, str, int, int]] = []
        for topic in self._publishers:
            stamps: np.ndarray = self.bag.tracks[topic].stamps_ns
            lo = int(np.searchsorted(stamps, t0_ns, side='right'))
            hi = int(np.searchsorted(stamps, t1_ns, side='right'))
            if hi > lo:
                ranges.append((int(stamps[lo]), topic, lo, hi))
        heapq.heapify(ranges)
        sent = 0
        while ranges and sent < MAX_BURST:
            _, topic, i, hi = heapq.heappop(ranges)
            self._publishers[topic].publish(self.bag.raw(topic, i)[1])
            self.published[topic] += 1
            sent += 1
            if i + 1 < hi:
                heapq.heappush(ranges, (int(self.bag.tracks[topic].stamps_ns[i + 1]), topic,
                                        i + 1, hi))
        return sent

    def close(self) -> None:
        """Destroy the node (and the context if it is this publisher's own)."""
        if self.node is None:
            return
        self.node.destroy_node()
        self.node = None
        if self._own_context:
            self.context.try_shutdown()
