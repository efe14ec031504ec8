"""A salvaged or damaged bag gets a banner over the timeline with the full text (issue 15,
item 3.5), not only a line in the status bar."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

from idrrl_bags.salvage import DamagedChunk
from reel_annotator.banner import MAX_BANNER_LINES, BagBanner, banner_lines


def test_a_salvaged_episode_shows_the_banner_above_the_timeline(
        qtbot: Any, open_window: Any, wait_loaded: Any, crashed_dir: Path) -> None:
    window = open_window(crashed_dir)
    last = window.source.episodes[-1].number
    wait_loaded(window, lambda: window.open_episode(last))
    bag = window.bag
    assert bag.salvaged and bag.warnings
    banner = window.banner
    assert banner.isVisible()
    text = banner.text()
    assert text.startswith('SALVAGED')
    for warning in bag.warnings:  # the full text, not cut off
        assert warning in text
    # Above the timeline, in the time pane, and high enough for its wrapped text.
    assert banner.geometry().bottom() < window.splitter.geometry().top()
    label = banner.label
    assert label.height() >= label.heightForWidth(label.width())
    # A complete episode clears it.
    wait_loaded(window, lambda: window.open_episode(window.source.episodes[0].number))
    assert not window.bag.salvaged and not banner.isVisible()


def test_damaged_chunks_are_listed_with_episode_times(qtbot: Any) -> None:
    chunk = DamagedChunk(offset=4096, start_ns=2_250_000_000, end_ns=2_500_000_000,
                         message_count=7, reason='CRC mismatch')
    bag = SimpleNamespace(salvaged=False, damaged=(chunk,), start_ns=2_000_000_000)
    warnings = [f'{chunk.describe()}; its messages are left out', 'another warning']
    lines = banner_lines(bag, warnings, lambda t: f'{(t - bag.start_ns) / 1e9:.3f} s')
    assert lines[0] == 'DAMAGED: 1 unreadable chunk(s), 7 messages left out.'
    assert lines[1] == ('damaged chunk at byte 4096: 0.250 s to 0.500 s, 7 messages lost: '
                        'CRC mismatch')
    assert lines[2:] == ['another warning']  # the chunk is not listed twice
    assert banner_lines(SimpleNamespace(salvaged=False, damaged=()), ['x']) == []

    banner = BagBanner()
    qtbot.addWidget(banner)
    banner.set_lines([f'line {k}' for k in range(MAX_BANNER_LINES + 3)])
    assert not banner.isHidden()
    assert banner.text().endswith('... and 3 more (hover for all)')
    assert 'line 10' in banner.toolTip()
    banner.hide_button.click()
    assert banner.isHidden()
    banner.set_lines([])
    assert banner.isHidden()
