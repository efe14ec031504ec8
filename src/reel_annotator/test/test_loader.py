"""The bag loader: the reward series read for the graph, and the worker thread's signals."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from idrrl_bags.writer import EpisodeBagWriter, TopicInfo
from idrrl_interfaces import arm as ifc
from reel_annotator.bagmodel import EpisodeBag
from reel_annotator.errors import ReelError
from reel_annotator.loader import BagLoader, LoadResult, load, reward_series


def test_the_reward_series_matches_the_bag_models_decoded_series(
        recorded_runs: dict[str, Path]) -> None:
    bag_dir = recorded_runs['run'] / '00001'
    series, note = reward_series(bag_dir)
    assert series is not None and note == ''
    with EpisodeBag(bag_dir) as bag:
        decoded = bag.series(ifc.REWARD)  # every message fully decoded, C's reference
    for key in ('stamp_ns', 'reward', 'status', 'return'):
        np.testing.assert_array_equal(series[key], decoded[key], err_msg=key)
    assert series['status'][0] == ifc.STATUS_START and series['return'][0] == 0.0


def test_the_reward_read_stops_when_asked(recorded_runs: dict[str, Path]) -> None:
    assert reward_series(recorded_runs['run'] / '00000', lambda: True) == (None, 'cancelled')


def test_a_bag_without_rewards_says_so(tmp_path: Path) -> None:
    with EpisodeBagWriter(tmp_path / 'b', [TopicInfo.from_spec(ifc.TOPICS_BY_NAME[ifc.CLOCK])]):
        pass
    series, note = reward_series(tmp_path / 'b')
    assert series is None and 'no /reward topic' in note
    assert reward_series(tmp_path / 'missing')[1].startswith('/reward cannot be read')


def test_the_worker_hands_over_the_bag_then_the_rewards(qtbot: Any,
                                                       recorded_runs: dict[str, Path]) -> None:
    loader = BagLoader()
    try:
        with qtbot.waitSignal(loader.rewardsReady, timeout=20_000) as rewards, \
                qtbot.waitSignal(loader.loaded, timeout=20_000) as loaded:
            request = loader.request(recorded_runs['run'])
        rid, result = loaded.args
        assert rid == request and isinstance(result, LoadResult)
        assert result.episode == 0 and result.source is not None and result.wants_rewards
        rid2, series, note = rewards.args
        assert rid2 == request and len(series['reward']) == result.bag.tracks[ifc.REWARD].count
        assert request not in loader.pending
        result.bag.close()
        with qtbot.waitSignal(loader.failed, timeout=20_000) as failed:
            bad = loader.request(recorded_runs['run'] / 'nope')
        assert failed.args[0] == bad and 'does not exist' in failed.args[1]
    finally:
        loader.shutdown()
    with pytest.raises(ReelError, match='nothing to open'):
        load(None, None, None)
