"""An episode played again after a resume is one point of the learning curve: its last row."""

from __future__ import annotations

import csv
from pathlib import Path

from idrrl_learner.episode_log import latest_episodes, read_episodes


def _write(path: Path, rows: list[tuple[int, int, float]], partial: str = '') -> None:
    with path.open('w', encoding='utf-8', newline='') as fh:
        writer = csv.writer(fh, lineterminator='\n')
        writer.writerow(['episode', 'segment', 'return', 'steps'])
        for episode, segment, ret in rows:
            writer.writerow([episode, segment, ret, 10 * (episode + 1)])
        fh.write(partial)


def test_the_resumed_row_replaces_the_orphan_and_order_is_by_episode(tmp_path: Path) -> None:
    path = tmp_path / 'episodes.csv'
    # Segment 0 wrote episodes 0-3, was killed after 3's row but before its checkpoint (the
    # last one covered 0-1): segment 1 plays 2 and 3 again, then 4; a kill left half a line.
    _write(path, [(0, 0, 1.0), (1, 0, 2.0), (2, 0, 3.0), (3, 0, 4.0),
                  (2, 1, 30.0), (3, 1, 40.0), (4, 1, 50.0)], partial='5,1,6')
    assert len(read_episodes(path)) == 7  # every complete row, orphans included
    rows = latest_episodes(path)
    assert [int(r['episode']) for r in rows] == [0, 1, 2, 3, 4]
    assert [float(r['return']) for r in rows] == [1.0, 2.0, 30.0, 40.0, 50.0]
    assert {r['segment'] for r in rows[2:]} == {'1'}


def test_a_later_row_of_the_same_segment_wins_and_a_lower_segment_never(
        tmp_path: Path) -> None:
    path = tmp_path / 'episodes.csv'
    _write(path, [(0, 1, 1.0), (0, 0, 9.0), (1, 2, 2.0), (1, 2, 3.0)])
    rows = latest_episodes(path)
    assert [(r['episode'], r['return']) for r in rows] == [('0', '1.0'), ('1', '3.0')]
