"""The QoS a recorded topic is played back with, from what its publishers offered.

Each topic is published with the QoS its recorded publishers offered (``offered_qos_profiles``
of the bag's metadata): reliable only if every offer was reliable, transient-local only if
every offer was transient-local (what a subscriber of the original graph could rely on),
keep-all if any offer was, otherwise keep-last with the largest depth offered. rmw reports
the history of a remote publisher as "unknown" with depth 0 (that is what recorders see), so
then the depth is the topic contract's (:mod:`idrrl_interfaces.arm`) for a contract topic,
else 10. Without any recorded offer: the contract's QoS, else reliable, volatile, depth 10.
Deadline, lifespan and liveliness are not reproduced.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from idrrl_interfaces import arm as interfaces
from idrrl_interfaces.qos import DEFAULT_DEPTH, ReplayQos, offer_fields


def playback_qos(topic: str, type_name: str, offered: Sequence[Any]) -> ReplayQos:
    """The QoS to play ``topic`` with, from its recorded offers (rule in the module docstring)."""
    spec = interfaces.TOPICS_BY_NAME.get(topic)
    contract = spec.qos if spec is not None and spec.type_name == type_name else None
    fallback_depth = contract.depth if contract is not None else DEFAULT_DEPTH
    if not offered:
        if contract is not None:
            return ReplayQos(contract.reliable, contract.transient_local, contract.depth)
        return ReplayQos(True, False, DEFAULT_DEPTH)
    fields = [offer_fields(o) for o in offered]
    reliable = all(f[2] == 'reliable' for f in fields)
    transient_local = all(f[3] == 'transient_local' for f in fields)
    keep_all = any(f[0] == 'keep_all' for f in fields)
    depths = [f[1] for f in fields if f[0] == 'keep_last' and f[1] > 0]
    depth = max(depths) if depths else fallback_depth
    return ReplayQos(reliable, transient_local, depth, keep_all)


# --------------------------------------------------------------------------------------------
