"""One time convention (issue 15, item 3.3): episode time in seconds with milliseconds
(``12.345 s``) in the ruler, the reward graph's axis, the status bar and the table; View >
Absolute bag time switches all of them to absolute bag time."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from reel_annotator.annotation_panel import COL_START
from reel_annotator.timemap import format_seconds

SECONDS = re.compile(r'^-?\d+\.\d{3,9} s$')
MS = 1_000_000


def label_seconds(label: str) -> float:
    assert SECONDS.match(label), label
    return float(label[:-2])


@pytest.mark.parametrize(('t_ns', 'decimals', 'text'), [
    (12_345_678_901, 3, '12.346 s'), (0, 3, '0.000 s'), (-1_500_000, 3, '-0.002 s'),
    (-400_000, 3, '0.000 s'), (1_738_367_999_123_456_789, 9, '1738367999.123456789 s'),
    (1_999_500_000, 3, '2.000 s'),
])
def test_format_seconds(t_ns: int, decimals: int, text: str) -> None:
    assert format_seconds(t_ns, decimals) == text


def test_every_time_label_follows_the_convention(qtbot: Any, open_window: Any,
                                                 wait_loaded: Any, run_dir: Path) -> None:
    window = open_window(run_dir)
    wait_loaded(window, lambda: window.open_episode(1))  # starts after 0: absolute != episode
    bag = window.bag
    assert bag.start_ns > 0
    qtbot.waitUntil(lambda: window.reward_plot.time_labels() != [])
    window.store.add(window.episode, bag.start_ns + 250 * MS, bag.start_ns + 300 * MS, 1.0)
    duration_s = (bag.end_ns - bag.start_ns) / 1e9

    def shown() -> dict[str, list[str]]:
        return {'ruler': window.timeline.ruler_labels(),
                'axis': window.reward_plot.time_labels(),
                'status': [window.time_label.text().split(' time ', 1)[1]]}

    episode = shown()
    for where, labels in episode.items():
        assert labels, where
        values = [label_seconds(text) for text in labels]
        assert all(-0.1 * duration_s <= v <= 1.1 * duration_s for v in values), (where, labels)
    assert window.time_label.text() == 'episode time 0.000 s'
    assert '0.000 s' in episode['ruler']
    start_cell = window.table_model.index(0, COL_START)
    assert window.table_model.data(start_cell) == '0.250'

    window.action_map['absolute_time'].trigger()
    assert window.absolute_time
    absolute = shown()
    origin_s = bag.start_ns / 1e9
    for where, labels in absolute.items():
        values = [label_seconds(text) for text in labels]
        assert all(origin_s - 0.1 * duration_s <= v <= origin_s + 1.1 * duration_s
                   for v in values), (where, labels)
    assert window.time_label.text() == f'bag time {format_seconds(bag.start_ns)}'
    assert window.table_model.data(start_cell) == f'{(bag.start_ns + 250 * MS) / 1e9:.3f}'

    window.action_map['absolute_time'].trigger()
    assert shown() == episode
