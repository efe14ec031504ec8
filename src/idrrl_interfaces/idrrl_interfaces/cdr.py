"""CDR: the few fields the tools need, read straight from the bytes (header stamps, /clock,
a MarkerArray's first stamp, Vector3Stamped, String; malformed bytes raise
:class:`~idrrl_interfaces.errors.RecordingError`), messages of a fixed layout written by
packing values into a serialized template (:class:`CdrTemplate`), a Float64MultiArray written
canonically (:func:`float64_multiarray_cdr`), and the rosbags typestore of
ROS 2 Jazzy for full (de)serialisation (:func:`default_typestore`). Reading the numeric fields
of many messages at their byte offsets is :mod:`idrrl_interfaces.cdr_layout`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from functools import lru_cache
from typing import Any, NamedTuple

from idrrl_interfaces.errors import RecordingError


def cdr_body(raw: bytes) -> tuple[memoryview, str]:
    """The CDR body after the 4-byte encapsulation, and the struct byte-order prefix.

    Raises:
        RecordingError: ``raw`` does not start with a plain CDR encapsulation (``0000``, big
            endian, or ``0001``, little endian).
    """
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        msg = f'unsupported CDR encapsulation {bytes(raw[:2]).hex()} (expected 0000 or 0001)'
        raise RecordingError(msg)
    return memoryview(raw)[4:], '<' if raw[1] == 1 else '>'


def _cdr_string(body: memoryview, order: str, pos: int) -> tuple[str, int]:
    pos = (pos + 3) & ~3
    try:
        (length,) = struct.unpack_from(order + 'I', body, pos)
    except struct.error as err:
        msg = f'CDR string length at offset {pos} is past the end ({len(body)} bytes)'
        raise RecordingError(msg) from err
    pos += 4
    if length < 1 or pos + length > len(body):
        msg = f'CDR string of length {length} at offset {pos} does not fit {len(body)} bytes'
        raise RecordingError(msg)
    try:
        text = bytes(body[pos:pos + length - 1]).decode('utf-8')  # the length counts the NUL
    except UnicodeDecodeError as err:
        msg = f'CDR string at offset {pos} is not UTF-8'
        raise RecordingError(msg) from err
    return text, pos + length


def _time_at(raw: bytes, offset: int, what: str) -> int:
    """A ``builtin_interfaces/Time`` (int32 sec, uint32 nanosec) at ``offset`` of the CDR body
    of ``raw``, in ns; ``what`` names it in the errors."""
    body, order = cdr_body(raw)
    if len(body) < offset + 8:
        msg = f'CDR message too short for {what}: {len(raw)} bytes'
        raise RecordingError(msg)
    sec, nanosec = struct.unpack_from(order + 'iI', body, offset)
    if sec < 0 or nanosec >= 10**9:
        msg = f'{what} out of range: sec={sec}, nanosec={nanosec}'
        raise RecordingError(msg)
    ns: int = sec * 10**9 + nanosec
    return ns


def header_stamp_ns(raw: bytes) -> int:
    """Header stamp of CDR bytes of a message whose first field is ``std_msgs/Header``.

    Reads the encapsulation (little or big endian CDR) and ``stamp.sec``/``stamp.nanosec``
    directly, without decoding the rest.
    """
    return _time_at(raw, 0, 'a header stamp')


def clock_time_ns(raw: bytes) -> int:
    """The time of CDR ``rosgraph_msgs/msg/Clock`` bytes (``clock.sec``/``clock.nanosec``)."""
    return _time_at(raw, 0, 'a Clock time')


def marker_array_stamp_ns(raw: bytes) -> int | None:
    """The header stamp of the first marker of CDR ``visualization_msgs/msg/MarkerArray``
    bytes; None for an empty array.

    The array is a sequence (uint32 length) of Markers, each starting with its
    ``std_msgs/Header``: the first stamp follows the length. The simulator stamps every marker
    of an array alike (:mod:`arm_sim.markers`).
    """
    body, order = cdr_body(raw)
    if len(body) < 4:
        msg = f'CDR message too short for a MarkerArray: {len(raw)} bytes'
        raise RecordingError(msg)
    (count,) = struct.unpack_from(order + 'I', body, 0)
    if count == 0:
        return None
    return _time_at(raw, 4, "a MarkerArray's first marker stamp")


def read_vector3_stamped(raw: bytes) -> tuple[int, float, float, float]:
    """``(stamp_ns, x, y, z)`` of a CDR ``geometry_msgs/msg/Vector3Stamped``.

    A direct read (trailing bytes after the last field are tolerated, as DDS may pad).
    """
    stamp = header_stamp_ns(raw)
    body, order = cdr_body(raw)
    _, pos = _cdr_string(body, order, 8)  # header.frame_id
    pos = (pos + 7) & ~7
    try:
        x, y, z = struct.unpack_from(order + 'ddd', body, pos)
    except struct.error as err:
        msg = f'Vector3Stamped CDR of {len(raw)} bytes is too short for its vector'
        raise RecordingError(msg) from err
    return stamp, x, y, z


def read_string(raw: bytes) -> str:
    """``data`` of a CDR ``std_msgs/msg/String``."""
    body, order = cdr_body(raw)
    text, _ = _cdr_string(body, order, 0)
    return text


class CdrSlot(NamedTuple):
    """Where one run of values goes in a :class:`CdrTemplate`: packed by ``packer`` (in the
    template's byte order) at each of ``offsets``."""

    packer: struct.Struct
    offsets: tuple[int, ...]


class CdrTemplate:
    """A message of a fixed layout serialized once, and the offsets to pack new values at.

    A message whose sequence lengths and strings do not change keeps every field at the same
    byte offset. Serialize it once with marks (distinctive values that occur nowhere else in
    its bytes) where the values to vary go; :meth:`slot` finds where each run of marks landed;
    :meth:`fill` packs new values there into a copy of the bytes: a few microseconds instead
    of building and serializing the message. ``what`` names the message in the errors.

    Raises:
        RecordingError: ``raw`` is not CDR (see :func:`cdr_body`).
    """

    def __init__(self, raw: bytes, what: str = 'message') -> None:
        _, self.order = cdr_body(raw)
        self.raw = bytes(raw)
        self.what = what

    def packer(self, fmt: str) -> struct.Struct:
        """A :class:`struct.Struct` of ``fmt`` (no byte-order prefix) in the template's order."""
        return struct.Struct(self.order + fmt)

    def find_all(self, pattern: bytes, count: int) -> list[int]:
        """Every offset of ``pattern`` in the template (overlapping occurrences included).

        Raises:
            RuntimeError: it does not occur exactly ``count`` times (the marks were not
                distinctive, or the layout is not what the caller expects).
        """
        found = []
        at = self.raw.find(pattern)
        while at >= 0:
            found.append(at)
            at = self.raw.find(pattern, at + 1)
        if len(found) != count:
            msg = (f'a marker template pattern occurs {len(found)} times in the serialized '
                   f'{self.what}, expected {count}')
            raise RuntimeError(msg)
        return found

    def slot(self, fmt: str, marks: Sequence[Any], count: int = 1) -> CdrSlot:
        """Where ``marks`` packed as ``fmt`` lie: all ``count`` occurrences (:meth:`find_all`)."""
        packer = self.packer(fmt)
        return CdrSlot(packer, tuple(self.find_all(packer.pack(*marks), count)))

    def fill(self, *values: tuple[CdrSlot, Iterable[Any]]) -> bytes:
        """A copy of the template with each ``(slot, values)``'s values packed at its slot."""
        buf = bytearray(self.raw)
        for (packer, offsets), items in values:
            for at in offsets:
                packer.pack_into(buf, at, *items)
        return bytes(buf)


@lru_cache(maxsize=1)
def default_typestore() -> Any:
    """The rosbags typestore of ROS 2 Jazzy (message definitions and CDR of standard types)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def float64_multiarray_cdr(data: Sequence[float], label: str | None = None) -> bytes:
    """A std_msgs/Float64MultiArray as canonical CDR (rosbags: padding zeroed, exact length;
    rclpy's ``serialize_message`` leaves the padding uninitialised): an empty layout, or with
    ``label`` one dimension of that label and ``size = stride = len(data)``. The learner's
    commands, /arm/step and its template are all made here."""
    import numpy as np

    ts = default_typestore()
    t = ts.types
    std = 'std_msgs/msg/'
    dims = ([] if label is None
            else [t[std + 'MultiArrayDimension'](label, len(data), len(data))])
    msg = t[std + 'Float64MultiArray'](t[std + 'MultiArrayLayout'](dims, 0),
                                       np.asarray(data, dtype=np.float64))
    return bytes(ts.serialize_cdr(msg, msg.__msgtype__))
