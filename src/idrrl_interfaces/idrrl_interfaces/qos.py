"""QoS, defined once and converted three ways: a named :class:`QosSpec` (rclpy-free), the
rclpy profile (:func:`qos_profile`), the rosbag2 metadata dict (:func:`qos_profile_dict`,
:func:`duration_dict`), and the QoS a recorded topic is played back with
(:class:`ReplayQos`; the rule is :func:`idrrl_interfaces.playback.playback_qos`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class QosSpec:
    """A named QoS choice, rclpy-free: reliability, durability, history.

    ``keep_all``: history KEEP_ALL (``depth`` is then only what a KEEP_LAST reader of the same
    topic should use; rmw ignores it under KEEP_ALL); else KEEP_LAST ``depth``.
    """

    name: str
    reliable: bool
    transient_local: bool
    depth: int
    keep_all: bool = False


def qos_profile(spec: Any) -> Any:
    """The rclpy QoSProfile for ``spec``: a :class:`QosSpec`, or anything with its fields
    (``reliable``, ``transient_local``, ``depth``, ``keep_all``), such as the playback QoS of
    :func:`idrrl_interfaces.playback.playback_qos`. The one conversion to rclpy of the workspace
    (imports rclpy lazily)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if spec.keep_all else HistoryPolicy.KEEP_LAST,
        depth=max(int(spec.depth), 1),
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                    else DurabilityPolicy.VOLATILE))


_INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}


def qos_profile_dict(spec: QosSpec) -> dict[str, Any]:
    """The rosbag2 (metadata v9) dict of a contract QoS (its history and depth; infinite
    durations)."""
    return {
        'history': 'keep_all' if spec.keep_all else 'keep_last',
        'depth': spec.depth,
        'reliability': 'reliable' if spec.reliable else 'best_effort',
        'durability': 'transient_local' if spec.transient_local else 'volatile',
        'deadline': dict(_INFINITE_DURATION),
        'lifespan': dict(_INFINITE_DURATION),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(_INFINITE_DURATION),
        'avoid_ros_namespace_conventions': False,
    }


def duration_dict(nanoseconds: int) -> dict[str, int]:
    """``{'sec', 'nsec'}`` of a duration; rmw's infinite (and beyond) maps to rosbag2's value."""
    if nanoseconds >= _INFINITE_DURATION['sec'] * 10**9 + _INFINITE_DURATION['nsec']:
        return dict(_INFINITE_DURATION)
    return {'sec': nanoseconds // 10**9, 'nsec': nanoseconds % 10**9}


DEFAULT_DEPTH = 10


@dataclass(frozen=True)
class ReplayQos:
    """The QoS a topic is played with (rclpy-free)."""

    reliable: bool
    transient_local: bool
    depth: int
    keep_all: bool = False

    def describe(self) -> str:
        history = 'keep_all' if self.keep_all else f'keep_last {self.depth}'
        return (f'{"reliable" if self.reliable else "best_effort"}, '
                f'{"transient_local" if self.transient_local else "volatile"}, {history}')


def offer_fields(offer: Any) -> tuple[str, int, str, str]:
    """(history, depth, reliability, durability) of a rosbags ``Qos`` or a rosbag2 dict."""
    if isinstance(offer, Mapping):
        values = [offer.get('history', 'unknown'), offer.get('depth', 0),
                  offer.get('reliability', 'unknown'), offer.get('durability', 'unknown')]
    else:
        values = [offer.history, offer.depth, offer.reliability, offer.durability]
    names = [str(getattr(v, 'name', v)).lower() for v in (values[0], values[2], values[3])]
    try:
        depth = int(values[1])
    except (TypeError, ValueError):
        depth = 0
    return names[0], depth, names[1], names[2]


def qos_to_dict(profile: Any) -> dict[str, Any]:
    """An rclpy QoS profile (e.g. a discovered publisher's) as the rosbag2 (metadata v9) dict;
    read by attribute, so this module needs no rclpy."""
    return {
        'history': profile.history.name.lower(),
        'depth': int(profile.depth),
        'reliability': profile.reliability.name.lower(),
        'durability': profile.durability.name.lower(),
        'deadline': duration_dict(profile.deadline.nanoseconds),
        'lifespan': duration_dict(profile.lifespan.nanoseconds),
        'liveliness': profile.liveliness.name.lower(),
        'liveliness_lease_duration': duration_dict(profile.liveliness_lease_duration.nanoseconds),
        'avoid_ros_namespace_conventions': bool(profile.avoid_ros_namespace_conventions),
    }
