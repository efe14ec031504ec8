"""Reading fields at their CDR byte offsets: the same values as a full deserialization, and
the messages whose layout differs told apart. The reel's state plots read through it
(``reel_annotator/test/test_state_fields_layout.py``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from idrrl_interfaces.cdr import default_typestore
from idrrl_interfaces.cdr_layout import (
    Layout,
    Unsupported,
    layout_of,
    read_columns,
    same_layout,
    stack,
)
from idrrl_interfaces.errors import RecordingError

TS = default_typestore()
T = TS.types
START_NS = 1_000_000_000
STEP_NS = 10_000_000
NAMES = ['j1', 'j2', 'j3']


def cdr(msg: Any, type_name: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, type_name))


def _header(ns: int, frame: str = 'base') -> Any:
    return T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](ns // 10**9, ns % 10**9),
                                    frame)


def joint_state(i: int) -> Any:
    return T['sensor_msgs/msg/JointState'](
        _header(START_NS + i * STEP_NS), list(NAMES),
        np.array([i * 0.01, 1.0 + i * 0.01, 2.0 - i * 0.01]),
        np.array([-float(i), 0.5, float(i % 7)]), np.array([], dtype=np.float64))


def odometry(i: int) -> Any:
    vec3 = T['geometry_msgs/msg/Vector3']
    return T['nav_msgs/msg/Odometry'](
        _header(START_NS + i * STEP_NS, 'plate'), 'ball',
        T['geometry_msgs/msg/PoseWithCovariance'](
            T['geometry_msgs/msg/Pose'](
                T['geometry_msgs/msg/Point'](math.sin(i / 10), i * 0.001, 0.0),
                T['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0)),
            np.arange(36, dtype=np.float64) * i),
        T['geometry_msgs/msg/TwistWithCovariance'](
            T['geometry_msgs/msg/Twist'](vec3(0.1, 0.2, 0.0), vec3(0.0, 0.0, float(i))),
            np.zeros(36)))


def reward(i: int) -> Any:
    return T['geometry_msgs/msg/Vector3Stamped'](
        _header(START_NS + i * STEP_NS), T['geometry_msgs/msg/Vector3'](float(i), 1.0, 1.0))


def marker_array(i: int) -> Any:
    """Two sphere markers (visualization_msgs/MarkerArray), the k-th at x = k + i."""
    vec3, point = T['geometry_msgs/msg/Vector3'], T['geometry_msgs/msg/Point']
    markers = [T['visualization_msgs/msg/Marker'](
        _header(START_NS + i * STEP_NS), 'ball', k, 2, 0,
        T['geometry_msgs/msg/Pose'](point(float(k + i), 0.0, 0.0),
                                    T['geometry_msgs/msg/Quaternion'](0.0, 0.0, 0.0, 1.0)),
        vec3(0.1, 0.1, 0.1), T['std_msgs/msg/ColorRGBA'](1.0, 0.0, 0.0, 1.0),
        T['builtin_interfaces/msg/Duration'](0, 0), bool(i % 2), [], [], '',
        T['sensor_msgs/msg/CompressedImage'](_header(0), '', np.zeros(0, np.uint8)), [], '',
        '', T['visualization_msgs/msg/MeshFile']('', np.zeros(0, np.uint8)), False)
        for k in range(2)]
    return T['visualization_msgs/msg/MarkerArray'](markers)


def _paths(layout: Layout) -> list[tuple[Any, ...]]:
    """Every numeric element's path: scalars as they are, arrays element by element."""
    out: list[tuple[Any, ...]] = []
    for path, leaf in layout.leaves.items():
        out.extend([(*path, i) for i in range(leaf.count)] if leaf.array else [path])
    return out


def _value(msg: Any, path: tuple[Any, ...]) -> Any:
    for step in path:
        msg = msg[step] if isinstance(step, int) else getattr(msg, step)
    return msg


@pytest.mark.parametrize(('type_name', 'make'), [
    ('sensor_msgs/msg/JointState', joint_state),
    ('nav_msgs/msg/Odometry', odometry),
    ('geometry_msgs/msg/Vector3Stamped', reward),
    ('visualization_msgs/msg/MarkerArray', marker_array),
])
def test_every_field_reads_as_the_deserializer_reads_it(
        type_name: str, make: Callable[[int], Any]) -> None:
    raws = [cdr(make(i), type_name) for i in range(1, 40)]
    layout = layout_of(TS, type_name, raws[0])
    rows = stack(raws, layout.size)
    assert same_layout(rows, layout, raws[0]).all()
    paths = _paths(layout)
    assert len(paths) > 3
    places = [layout.find(path) for path in paths]
    assert None not in places
    got = read_columns(rows, places)
    for r, raw in enumerate(raws):
        msg = TS.deserialize_cdr(raw, type_name)
        for j, path in enumerate(paths):
            assert got[r, j] == pytest.approx(float(_value(msg, path))), path


def test_the_layout_knows_strings_arrays_and_their_ends() -> None:
    raw = cdr(joint_state(3), 'sensor_msgs/msg/JointState')
    layout = layout_of(TS, 'sensor_msgs/msg/JointState', raw)
    assert [layout.string(raw, ('name', i)) for i in range(3)] == ['j1', 'j2', 'j3']
    assert layout.string(raw, ('header', 'frame_id')) == 'base'
    position = layout.leaves[('position',)]
    assert (position.count, position.dtype, position.array) == (3, '<f8', True)
    assert layout.find(('position', 3)) is None  # past the end: no such element
    assert layout.find(('effort', 0)) is None  # an empty sequence
    place = layout.find(('position', 1))
    assert place is not None
    offset, dtype = place
    assert np.frombuffer(raw, dtype, 1, offset)[0] == pytest.approx(1.03)
    assert layout.size == len(raw)


def test_messages_of_another_layout_are_told_apart() -> None:
    make = T['sensor_msgs/msg/JointState']
    header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](1, 2), 'b')

    def js(names: list[str]) -> bytes:
        return cdr(make(header, names, np.arange(len(names), dtype=float), np.zeros(0),
                        np.zeros(0)), 'sensor_msgs/msg/JointState')

    first, other_split, reordered = js(['ab', 'c']), js(['a', 'bc']), js(['c', 'ab'])
    same_lengths, swapped = js(['ab', 'cd']), js(['cd', 'ab'])
    assert len(first) == len(other_split)
    layout = layout_of(TS, 'sensor_msgs/msg/JointState', first)
    rows = stack([first, other_split, first], layout.size)
    # Same size, other string lengths: the position array moved.
    assert same_layout(rows, layout, first).tolist() == [True, False, True]
    assert len(reordered) == len(first)
    assert same_layout(stack([first, reordered], layout.size), layout, first).tolist() == [
        True, False]
    # Same lengths, other order: the same layout, but the names must match too.
    layout = layout_of(TS, 'sensor_msgs/msg/JointState', same_lengths)
    names = [layout.strings[('name', i)] for i in range(2)]
    rows = stack([same_lengths, swapped], layout.size)
    assert same_layout(rows, layout, same_lengths).tolist() == [True, True]
    assert same_layout(rows, layout, same_lengths, names).tolist() == [True, False]


@pytest.mark.parametrize('raw', [
    b'', b'\x00\x00\x00\x00' + bytes(64), b'\x00\x01\x00\x00', b'\x00\x02\x00\x00' + bytes(64),
    b'\x01\x01\x00\x00' + bytes(64)])
def test_what_the_layout_cannot_read_is_unsupported(raw: bytes) -> None:
    # Empty, big-endian, truncated, not plain CDR (twice).
    with pytest.raises(Unsupported):
        layout_of(TS, 'nav_msgs/msg/Odometry', raw)


def test_an_unknown_type_or_a_longer_message_is_unsupported() -> None:
    raw = cdr(reward(1), 'geometry_msgs/msg/Vector3Stamped')
    with pytest.raises(Unsupported, match='unknown to the typestore'):
        layout_of(TS, 'acme/msg/Nothing', raw)
    with pytest.raises(Unsupported, match='longer than its layout'):
        layout_of(TS, 'geometry_msgs/msg/Vector3Stamped', raw + bytes(8))


def test_unsupported_is_a_recording_error() -> None:
    assert issubclass(Unsupported, RecordingError)
