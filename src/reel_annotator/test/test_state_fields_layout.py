"""The state plots read fields at their CDR byte offsets (:mod:`idrrl_interfaces.cdr_layout`,
tested in ``idrrl_interfaces/test/test_cdr_layout.py``): every field :func:`fields_of` offers
is found by the layout and reads as the deserializer reads it, and a window decodes the same by
layout and by deserializing."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_interfaces.cdr import default_typestore
from idrrl_interfaces.cdr_layout import layout_of, read_columns, same_layout, stack
from reel_annotator.bagmodel import EpisodeBag
from reel_annotator.state_fields import WindowDecoder, WindowRequest, fields_of

from .test_state_plots import joint_state, marker_array, odometry, reward

TS = default_typestore()


def cdr(msg: Any, type_name: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, type_name))


@pytest.mark.parametrize(('type_name', 'make'), [
    ('sensor_msgs/msg/JointState', joint_state),
    ('nav_msgs/msg/Odometry', odometry),
    ('geometry_msgs/msg/Vector3Stamped', reward),
    ('visualization_msgs/msg/MarkerArray', marker_array),
])
def test_every_offered_field_reads_as_the_deserializer_reads_it(type_name: str,
                                                                   make: Any) -> None:
    raws = [cdr(make(i), type_name) for i in range(1, 40)]
    specs = [f for f in fields_of('/t', type_name, make(1)).fields if not f.joint]
    if type_name == 'sensor_msgs/msg/JointState':  # by index, as the generic paths go
        specs = [f for f in fields_of('/t', 'acme/msg/NotJointState', make(1)).fields]
    layout = layout_of(TS, type_name, raws[0])
    rows = stack(raws, layout.size)
    assert same_layout(rows, layout, raws[0]).all()
    places = [layout.find(f.path) for f in specs]
    assert None not in places
    got = read_columns(rows, places)
    for r, raw in enumerate(raws):
        msg = TS.deserialize_cdr(raw, type_name)
        for j, spec in enumerate(specs):
            value: Any = msg
            for step in spec.path:
                value = value[step] if isinstance(step, int) else getattr(value, step)
            assert got[r, j] == pytest.approx(float(value)), spec.key


def test_the_decoder_gives_the_same_windows_by_layout_and_by_deserializing(
        tmp_path: Path) -> None:
    """Joints in another order every 7th message, a joint missing every 11th, longer frame
    ids now and then: the fast path and the full decode agree."""
    path = tmp_path / 'bag'
    types = {'/js': 'sensor_msgs/msg/JointState', '/odom': 'nav_msgs/msg/Odometry'}
    with EpisodeBagWriter(path, [TopicInfo(t, ty) for t, ty in types.items()],
                          flush=FlushPolicy(fsync=False)) as writer:
        for i in range(400):
            names = ['j3', 'j1', 'j2'] if i % 7 == 0 else (['j1', 'j3'] if i % 11 == 0
                                                           else None)
            msg = joint_state(i, names)
            if i % 13 == 0:
                msg.header.frame_id = 'a_longer_frame'
            stamp = 10**9 + i * 10**7
            writer.write('/js', types['/js'], stamp, cdr(msg, types['/js']))
            writer.write('/odom', types['/odom'], stamp, cdr(odometry(i), types['/odom']))
    with EpisodeBag(path) as bag:
        js = fields_of('/js', types['/js'], joint_state(0)).fields
        odom = fields_of('/odom', types['/odom'], odometry(0)).by_key()
        selection = (('/js', js), ('/odom', (odom['pose.pose.position.x'],
                                             odom['pose.covariance[7]'])))
        request = WindowRequest(1, bag.start_ns, bag.end_ns, selection, max_samples=1000)
        fast = WindowDecoder(bag).decode(request)
        slow_decoder = WindowDecoder(bag)
        slow_decoder.use_layout = False
        slow = slow_decoder.decode(request)
    assert fast is not None and slow is not None
    for topic in ('/js', '/odom'):
        for key, column in slow.series[topic].columns.items():
            np.testing.assert_array_equal(fast.series[topic].columns[key], column,
                                          err_msg=key)
    j2 = fast.series['/js'].columns['j2 position']
    assert math.isnan(j2[11]) and j2[7] == pytest.approx(1.07)  # missing; reordered
