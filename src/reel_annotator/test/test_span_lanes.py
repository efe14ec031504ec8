"""Overlapping spans are stacked in sub-lanes (issue 15, item 3.4): a whole-episode span no
longer hides a fine span inside it; both are visible and clickable."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from PySide6.QtCore import QPoint, Qt

from reel_annotator.timeline_items import LANE_H, MAX_LANES, SUBLANE_H, assign_lanes

MS = 1_000_000


def test_assign_lanes_puts_overlaps_in_different_lanes() -> None:
    spans = [('whole', 0, 1000), ('fine', 400, 450), ('fine2', 440, 500), ('later', 600, 700),
             ('touch', 700, 800)]
    lanes = assign_lanes(spans)
    assert lanes == {'whole': 0, 'fine': 1, 'fine2': 2, 'later': 1, 'touch': 1}
    # No two spans of one lane overlap (touching ends may share a lane).
    for a in spans:
        for b in spans:
            if a[0] < b[0] and lanes[a[0]] == lanes[b[0]]:
                assert a[2] <= b[1] or b[2] <= a[1], (a, b)
    many = assign_lanes([(f's{k}', 0, 100 - k) for k in range(MAX_LANES + 3)])
    assert max(many.values()) == MAX_LANES - 1


def test_a_fine_span_inside_a_whole_episode_span_is_visible_and_clickable(
        qtbot: Any, open_window: Any, run_dir: Path) -> None:
    window = open_window(run_dir)
    tl = window.timeline
    y_row_before = tl.row_y('/joint_states')
    bag = window.bag
    whole = window.store.add(window.episode, bag.start_ns, bag.end_ns, -1.0)
    mid = (bag.start_ns + bag.end_ns) // 2
    fine = window.store.add(window.episode, mid, mid + 100 * MS, 0.1)
    whole_item, fine_item = tl.span_item(whole.id), tl.span_item(fine.id)
    r_whole, r_fine = whole_item.sceneBoundingRect(), fine_item.sceneBoundingRect()
    # Stacked, not on top of each other: the fine span's rectangle is below the whole one.
    assert tl.lane_count == 2 and (whole_item.lane, fine_item.lane) == (0, 1)
    assert r_fine.top() >= r_whole.bottom() - 2
    assert r_fine.width() > 10 and r_fine.height() >= SUBLANE_H - 4
    # The topic rows moved down to make room, and the lane is as high as its sub-lanes.
    assert tl.lane_height() == LANE_H + SUBLANE_H
    assert tl.row_y('/joint_states') == y_row_before + SUBLANE_H
    # Both clickable where they are drawn.
    x_mid = round(tl.x_for(mid + 50 * MS))
    qtbot.mouseClick(tl.viewport(), Qt.MouseButton.LeftButton, pos=QPoint(
        x_mid, round(tl.lane_y(1))))
    assert tl.selected_span_ids() == [fine.id]
    qtbot.mouseClick(tl.viewport(), Qt.MouseButton.LeftButton, pos=QPoint(
        x_mid, round(tl.lane_y(0))))
    assert tl.selected_span_ids() == [whole.id]
    # Removing the fine span gives the rows their place back.
    window.store.remove(fine.id)
    assert tl.lane_count == 1 and tl.row_y('/joint_states') == y_row_before
