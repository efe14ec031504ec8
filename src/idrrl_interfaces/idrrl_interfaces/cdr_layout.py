"""Where the numeric fields of a CDR message lie, and reading them from many messages at once.

A ROS 2 message's CDR bytes (little-endian XCDR1, what rosbag2 records) put every field at an
offset that depends only on its type and on the lengths of the strings and sequences before
it. :func:`layout_of` walks the type's definition (the rosbags typestore's ``fielddefs``)
over one message and returns where each numeric leaf is (:attr:`Layout.leaves`; a numeric
array or sequence is one leaf with its element count) and where the length prefixes are
(:attr:`Layout.prefixes`). Messages of the same byte length whose length prefixes are
byte-for-byte those of the walked one have the same layout, so :func:`read_columns` can read
a field from all of them with one numpy slice: about a microsecond a message instead of the
tens a full deserialization costs. Anything this does not handle (big-endian data, ``wstring``,
``float128``, a type the store lacks, bytes that do not fit) raises :class:`Unsupported` and
the caller deserializes instead (the reel's state plots do, :mod:`reel_annotator.state_fields`).
Qt-free and rclpy-free; numpy only.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idrrl_interfaces.cdr import cdr_body
from idrrl_interfaces.errors import RecordingError

_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4  # rosbags.interfaces.Nodetype
_DTYPES = {
    'bool': '?', 'byte': 'u1', 'char': 'u1', 'int8': 'i1', 'uint8': 'u1', 'int16': '<i2',
    'uint16': '<u2', 'int32': '<i4', 'uint32': '<u4', 'int64': '<i8', 'uint64': '<u8',
    'float32': '<f4', 'float64': '<f8',
}
_U32 = struct.Struct('<I')
HEADER_BYTES = 4  # the CDR encapsulation header
MAX_ELEMENTS_WALKED = 4096  # sequences of messages longer than this are not walked


class Unsupported(RecordingError):
    """This message cannot be read by layout (the caller deserializes it instead)."""


@dataclass(frozen=True)
class Leaf:
    """A numeric field: ``count`` elements of ``dtype`` from byte ``offset`` of the message
    (``count`` is 1 for a scalar; ``array`` tells a one-element array from a scalar)."""

    offset: int
    dtype: str
    count: int = 1
    array: bool = False


@dataclass
class Layout:
    size: int
    """The message's length in bytes (with its encapsulation header)."""
    leaves: dict[tuple[Any, ...], Leaf] = field(default_factory=dict)
    prefixes: list[int] = field(default_factory=list)
    """Byte offsets of the 4-byte string and sequence length prefixes."""
    strings: dict[tuple[Any, ...], tuple[int, int]] = field(default_factory=dict)
    """Path -> (offset, length) of every string's bytes (without the terminating NUL)."""

    def string(self, raw: bytes, path: tuple[Any, ...]) -> str:
        start, length = self.strings[path]
        return raw[start:start + length].decode('utf-8', 'replace')

    def find(self, path: Sequence[Any]) -> tuple[int, str] | None:
        """(offset, dtype) of the value at ``path`` (attribute names and indexes), None if
        the message has no such element (an index past a sequence's end)."""
        path = tuple(path)
        leaf = self.leaves.get(path)
        if leaf is not None and not leaf.array:
            return leaf.offset, leaf.dtype
        if path and isinstance(path[-1], int):
            leaf = self.leaves.get(path[:-1])
            if leaf is not None and leaf.array:
                i = path[-1]
                if not 0 <= i < leaf.count:
                    return None
                return leaf.offset + i * np.dtype(leaf.dtype).itemsize, leaf.dtype
        return None


def _align(pos: int, size: int) -> int:
    return pos + (-pos) % size


class _Walker:
    def __init__(self, store: Any, data: bytes) -> None:
        self.store = store
        self.data = data
        self.layout = Layout(len(data) + HEADER_BYTES)

    def u32(self, pos: int) -> int:
        if pos + 4 > len(self.data):
            raise Unsupported('a length prefix lies past the end of the message')
        return int(_U32.unpack_from(self.data, pos)[0])

    def message(self, type_name: str, pos: int, path: tuple[Any, ...]) -> int:
        defs = self.store.fielddefs.get(type_name)
        if defs is None:
            raise Unsupported(f'type {type_name!r} is unknown to the typestore')
        for name, (nodetype, desc) in defs[1]:
            pos = self.entry(nodetype, desc, pos, (*path, name))
        return pos

    def base(self, type_name: str, pos: int, path: tuple[Any, ...]) -> int:
        if type_name == 'string':
            pos = _align(pos, 4)
            length = self.u32(pos)
            self.layout.prefixes.append(pos + HEADER_BYTES)
            if length < 1 or pos + 4 + length > len(self.data):
                raise Unsupported('a string does not fit the message')
            self.layout.strings[path] = (pos + 4 + HEADER_BYTES, length - 1)
            return pos + 4 + length
        dtype = _DTYPES.get(type_name)
        if dtype is None:
            raise Unsupported(f'base type {type_name!r} is not read by layout')
        size = np.dtype(dtype).itemsize
        pos = _align(pos, size)
        if pos + size > len(self.data):
            raise Unsupported('a field lies past the end of the message')
        self.layout.leaves[path] = Leaf(pos + HEADER_BYTES, dtype)
        return pos + size

    def elements(self, nodetype: int, desc: Any, count: int, pos: int,
                 path: tuple[Any, ...]) -> int:
        if nodetype == _BASE and desc[0] in _DTYPES:
            dtype = _DTYPES[desc[0]]
            size = np.dtype(dtype).itemsize
            if count:
                pos = _align(pos, size)
            if pos + size * count > len(self.data):
                raise Unsupported('an array does not fit the message')
            self.layout.leaves[path] = Leaf(pos + HEADER_BYTES, dtype, count, True)
            return pos + size * count
        if count > MAX_ELEMENTS_WALKED:
            raise Unsupported(f'a sequence of {count} messages is too long to walk')
        for i in range(count):
            pos = self.entry(nodetype, desc, pos, (*path, i))
        return pos

    def entry(self, nodetype: int, desc: Any, pos: int, path: tuple[Any, ...]) -> int:
        if nodetype == _BASE:
            return self.base(desc[0], pos, path)
        if nodetype == _NAME:
            return self.message(desc, pos, path)
        if nodetype == _ARRAY:
            (sub_type, sub_desc), count = desc
            return self.elements(sub_type, sub_desc, int(count), pos, path)
        if nodetype == _SEQUENCE:
            (sub_type, sub_desc), _ = desc
            pos = _align(pos, 4)
            count = self.u32(pos)
            self.layout.prefixes.append(pos + HEADER_BYTES)
            return self.elements(sub_type, sub_desc, count, pos + 4, path)
        raise Unsupported(f'node type {nodetype!r} is not read by layout')


def layout_of(store: Any, type_name: str, raw: bytes) -> Layout:
    """The :class:`Layout` of one message (``raw``: CDR bytes with the encapsulation header).

    Raises:
        Unsupported: the message cannot be read by layout (see the module docstring).
    """
    try:
        little_endian = cdr_body(raw)[1] == '<'
    except RecordingError:
        little_endian = False
    if not little_endian:
        raise Unsupported('not little-endian CDR')
    walker = _Walker(store, raw[HEADER_BYTES:])
    try:
        end = walker.message(type_name, 0, ())
    except RecursionError as err:
        raise Unsupported('the type nests too deeply') from err
    # What rosbags accepts: at most the 3 bytes of padding CDR may add at the end.
    if end + HEADER_BYTES + 3 < len(raw):
        raise Unsupported('the message is longer than its layout')
    return walker.layout


def same_layout(rows: np.ndarray, layout: Layout, reference: bytes,
                also: Sequence[tuple[int, int]] = ()) -> np.ndarray:
    """Which rows (messages of ``layout.size`` bytes, uint8, shape (n, size)) have the length
    prefixes of ``reference`` (the walked message), i.e. its layout, and its bytes in the
    ``also`` ranges ((offset, length): e.g. the joint names, whose order matters) (bool,
    shape (n,))."""
    ok = np.ones(rows.shape[0], dtype=bool)
    ref = np.frombuffer(reference, dtype=np.uint8)
    for offset, length in [(p, 4) for p in layout.prefixes] + list(also):
        if length:
            ok &= (rows[:, offset:offset + length] == ref[offset:offset + length]).all(axis=1)
    return ok


def read_columns(rows: np.ndarray, places: Sequence[tuple[int, str] | None]) -> np.ndarray:
    """float64 (n, len(places)): the value at each (offset, dtype) of every row; NaN for
    None."""
    out = np.full((rows.shape[0], len(places)), np.nan)
    for j, place in enumerate(places):
        if place is None:
            continue
        offset, dtype = place
        size = np.dtype(dtype).itemsize
        block = np.ascontiguousarray(rows[:, offset:offset + size])
        out[:, j] = block.view(dtype).reshape(-1).astype(np.float64)
    return out


def stack(raws: Sequence[bytes], size: int) -> np.ndarray:
    """The messages as rows of a uint8 array (all must be ``size`` bytes)."""
    return np.frombuffer(b''.join(raws), dtype=np.uint8).reshape(len(raws), size)
