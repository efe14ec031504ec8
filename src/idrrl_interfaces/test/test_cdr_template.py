"""A message of a fixed layout written by packing values into a serialized template: the bytes
of serializing it, marks that are not distinctive refused, CDR only. The /arm/markers encoder
is held to the same for its MarkerArray (``arm_sim/test/test_markers.py``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from idrrl_interfaces.cdr import CdrTemplate, default_typestore
from idrrl_interfaces.errors import RecordingError

TS = default_typestore()
T = TS.types
TYPE = 'geometry_msgs/msg/Vector3Stamped'
SEC_MARK, NSEC_MARK = 0x5A5A5A5A, 0x2B2B2B2B
MARKS = (-2.5e-299, -3.5e-299, -4.5e-299)


def vector3_stamped(stamp_ns: int, xyz: tuple[float, float, float], frame: str) -> Any:
    sec, nanosec = divmod(stamp_ns, 10**9)
    return T[TYPE](T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](sec, nanosec),
                                            frame), T['geometry_msgs/msg/Vector3'](*xyz))


@pytest.mark.parametrize('frame', ['w', 'plate', 'a_rather_long_frame_name'])
def test_filling_the_template_gives_the_bytes_of_serializing(frame: str) -> None:
    raw = bytes(TS.serialize_cdr(vector3_stamped(SEC_MARK * 10**9 + NSEC_MARK, MARKS, frame),
                                 TYPE))
    template = CdrTemplate(raw, 'Vector3Stamped')
    assert template.order == '<' and template.raw == raw
    stamp = template.slot('iI', (SEC_MARK, NSEC_MARK))
    vector = template.slot('3d', MARKS)
    assert (stamp.packer.format, stamp.offsets) == ('<iI', (4,))  # the header's stamp
    rng = np.random.default_rng(len(frame))
    for _ in range(20):
        stamp_ns = int(rng.integers(0, 10**13))
        x, y, z = (float(v) for v in rng.normal(size=3))
        got = template.fill((stamp, divmod(stamp_ns, 10**9)), (vector, (x, y, z)))
        assert got == bytes(TS.serialize_cdr(vector3_stamped(stamp_ns, (x, y, z), frame), TYPE))
    assert template.raw == raw  # filled copies, the template unchanged


def test_a_slot_packs_at_every_occurrence() -> None:
    raw = bytes(TS.serialize_cdr(vector3_stamped(0, (MARKS[0],) * 3, 'w'), TYPE))
    template = CdrTemplate(raw)
    slot = template.slot('d', MARKS[:1], 3)
    assert len(slot.offsets) == 3
    got = template.fill((slot, (1.5,)))
    assert TS.deserialize_cdr(got, TYPE).vector.z == 1.5


def test_marks_that_occur_other_than_expected_are_refused() -> None:
    raw = bytes(TS.serialize_cdr(vector3_stamped(0, (MARKS[0],) * 3, 'w'), TYPE))
    template = CdrTemplate(raw, 'Vector3Stamped')
    with pytest.raises(RuntimeError, match='occurs 3 times in the serialized Vector3Stamped, '
                                           'expected 1'):
        template.slot('d', MARKS[:1])
    with pytest.raises(RuntimeError, match='occurs 0 times'):
        template.find_all(template.packer('d').pack(MARKS[1]), 1)


@pytest.mark.parametrize('raw', [b'', b'\x00\x02\x00\x00', b'\x01\x01\x00\x00'])
def test_a_template_is_cdr(raw: bytes) -> None:
    with pytest.raises(RecordingError, match='CDR encapsulation'):
        CdrTemplate(raw)


def test_a_big_endian_template_packs_big_endian() -> None:
    raw = b'\x00\x00\x00\x00' + (7).to_bytes(4, 'big')
    template = CdrTemplate(raw)
    assert template.order == '>'
    assert template.fill((template.slot('I', (7,)), (258,))) == raw[:4] + (258).to_bytes(4, 'big')
