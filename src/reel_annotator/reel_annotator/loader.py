"""Bag opening in a worker thread that talks to the GUI only through signals.

:class:`BagLoader` lives in its own ``QThread``. The GUI calls :meth:`BagLoader.request`
(from the GUI thread; it only emits a queued signal); the worker opens the path or episode
with the Qt-free :mod:`reel_annotator.bagmodel` (index only: fast) and emits
``loaded(request_id, LoadResult)`` or ``failed(request_id, message)`` at once, then reads the
``/reward`` series for the graph and emits ``rewardsReady(request_id, series, note)``. Nothing
in the worker touches a widget (rqt_bag updates its scene from threads; this does not).

The reward series is the one slow part (it reads every ``/reward`` message: seconds for the
200,000 of a half-hour bag), so it comes second, from a private
:class:`~reel_annotator.bagmodel.EpisodeBag` of the same file (the GUI's instance and its lock
stay free for decoding at the playhead), and stops early when a newer request is queued.
Results of superseded requests are closed by the GUI.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PySide6.QtCore import QObject, QThread, Signal, Slot

from idrrl_bags.errors import RecordingError
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.cdr import read_vector3_stamped
from reel_annotator.bagmodel import EpisodeBag, RunSource, open_path
from reel_annotator.errors import ReelError

# The reward graph reads every /reward message; beyond this it is left out (the note says).
REWARD_SERIES_LIMIT = 1_000_000
REWARD_TYPE = 'geometry_msgs/msg/Vector3Stamped'
_CANCEL_CHECK_EVERY = 4096
READER_CHUNK_CACHE_BYTES = 2 * 2**20


@dataclass
class LoadResult:
    """What the worker hands the GUI first: the run (if a run was opened) and one episode
    bag; the reward series follows in ``rewardsReady``."""

    source: RunSource | None
    bag: EpisodeBag
    episode: int | None
    warnings: list[str] = field(default_factory=list)
    wants_rewards: bool = False
    reward_note: str = ''


def _reward_check(bag: EpisodeBag) -> str:
    """'' if the bag's /reward can be plotted, else why not."""
    track = bag.tracks.get(ifc.REWARD)
    if track is None:
        return 'no /reward topic in this bag'
    if track.type_name != REWARD_TYPE:
        return f'/reward is a {track.type_name}, not a {REWARD_TYPE}'
    if track.count == 0:
        return '/reward has no messages'
    if track.count > REWARD_SERIES_LIMIT:
        return (f'/reward has {track.count} messages (more than {REWARD_SERIES_LIMIT}): '
                'not plotted')
    return ''


def reward_series(path: str | os.PathLike[str],
                  should_stop: Callable[[], bool] = lambda: False
                  ) -> tuple[dict[str, np.ndarray] | None, str]:
    """The /reward columns of the bag at ``path`` for the graph, or None and why not.

    Columns: ``stamp_ns`` (log time), ``reward`` (vector.x), ``status`` (vector.y; -1 where
    not a valid status), ``return`` (the running sum of rewards within each episode: reset
    at a START status, a state re-published with the same header stamp counted once, as the
    recorder counts an episode's return). Reads each message's bytes directly (no full
    decode) from a private instance of the bag.
    """
    try:
        # A sequential read: no decoded-message cache, a small chunk cache.
        # Not verified at open: this read touches every chunk anyway, and a damaged one only
        # makes its /reward messages count as unreadable (the note says how many).
        bag = EpisodeBag(path, message_cache=0, chunk_cache_bytes=READER_CHUNK_CACHE_BYTES,
                         verify_chunks=False)
    except ReelError as err:
        return None, f'/reward cannot be read: {err}'
    with bag:
        why = _reward_check(bag)
        if why:
            return None, why
        track = bag.tracks[ifc.REWARD]
        n = track.count
        header = np.empty(n, dtype=np.int64)
        values = np.full((n, 2), math.nan)
        bad = 0
        for i in range(n):
            if i % _CANCEL_CHECK_EVERY == 0 and should_stop():
                return None, 'cancelled'
            try:
                stamp, x, y, _ = read_vector3_stamped(bag.raw(ifc.REWARD, i)[1])
            except (RecordingError, ReelError):
                bad += 1
                header[i] = -1
                continue
            header[i] = stamp
            values[i] = x, y
    reward = values[:, 0]
    valid = np.isfinite(values[:, 1]) & (values[:, 1] == np.round(values[:, 1]))
    status = np.where(valid, np.nan_to_num(values[:, 1]), -1).astype(np.int64)
    returns = np.empty(n)
    total = 0.0
    last: int | None = None
    for i, (h, r, st) in enumerate(zip(header.tolist(), reward.tolist(), status.tolist(),
                                       strict=True)):
        if st == ifc.STATUS_START:
            total = 0.0
        elif h != last and math.isfinite(r):
            total += r  # a re-published state (same stamp) counts once
        last = h
        returns[i] = total
    note = f'{bad} /reward messages could not be read' if bad else ''
    return {'stamp_ns': np.array(track.stamps_ns), 'reward': reward, 'status': status,
            'return': returns}, note


def load(path: str | os.PathLike[str] | None, source: RunSource | None,
         episode: int | None) -> LoadResult:
    """Open ``path`` (a run: its ``episode``, default the first) or an episode of an already
    open run ``source``. Raises :class:`~reel_annotator.errors.BagOpenError` (and other
    ReelErrors) naming the path and the problem."""
    warnings: list[str] = []
    if source is None:
        if path is None:
            msg = 'nothing to open: neither a path nor a run was given'
            raise ReelError(msg)
        opened = open_path(Path(path))
        if isinstance(opened, RunSource):
            source = opened
            warnings.extend(opened.warnings)
        else:
            warnings.extend(opened.warnings)
            why = _reward_check(opened)
            return LoadResult(None, opened, opened.episode, warnings, not why, why)
    if not source.episodes:
        msg = f'run {source.path} has no episodes'
        raise ReelError(msg)
    number = source.episodes[0].number if episode is None else episode
    bag = source.open_episode(number)
    warnings.extend(bag.warnings)
    why = _reward_check(bag)
    return LoadResult(source, bag, number, warnings, not why, why)


class _Worker(QObject):
    loaded = Signal(int, object)
    rewards = Signal(int, object, str)
    failed = Signal(int, str)

    def __init__(self) -> None:
        super().__init__()
        self.latest = 0  # the newest request id (written by the GUI thread)

    @Slot(int, object, object, object)
    def work(self, request_id: int, path: Any, source: Any, episode: Any) -> None:
        try:
            result = load(path, source, episode)
        except ReelError as err:
            self.failed.emit(request_id, str(err))
            return
        except Exception as err:  # never let a worker exception vanish: report it
            self.failed.emit(request_id, f'unexpected {type(err).__name__}: {err}')
            return
        self.loaded.emit(request_id, result)
        if not result.wants_rewards:
            return
        try:
            series, note = reward_series(result.bag.path,
                                         lambda: self.latest != request_id)
        except Exception as err:  # the graph is optional: say why it is empty
            series, note = None, f'/reward cannot be plotted: {type(err).__name__}: {err}'
        self.rewards.emit(request_id, series, note)


class BagLoader(QObject):
    """The GUI-side handle of the worker thread (see the module docstring)."""

    loaded = Signal(int, object)  # request id, LoadResult
    rewardsReady = Signal(int, object, str)  # request id, series or None, note
    failed = Signal(int, str)  # request id, message
    _start = Signal(int, object, object, object)

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self._thread = QThread()
        self._thread.setObjectName('reel-bag-loader')
        self._worker = _Worker()
        self._worker.moveToThread(self._thread)
        self._start.connect(self._worker.work)
        self._worker.loaded.connect(self.loaded)
        self._worker.rewards.connect(self.rewardsReady)
        self._worker.failed.connect(self.failed)
        self._thread.start()
        self._next_id = 0
        self.pending: set[int] = set()
        self.loaded.connect(lambda rid, _: self.pending.discard(rid))
        self.failed.connect(lambda rid, _: self.pending.discard(rid))

    def request(self, path: str | os.PathLike[str] | None = None, *,
                source: RunSource | None = None, episode: int | None = None) -> int:
        """Queue an open; returns its request id (the signals carry it)."""
        self._next_id += 1
        self._worker.latest = self._next_id  # lets a running reward read stop early
        self.pending.add(self._next_id)
        self._start.emit(self._next_id, None if path is None else Path(path), source, episode)
        return self._next_id

    @property
    def last_id(self) -> int:
        return self._next_id

    def shutdown(self) -> None:
        """Stop the worker thread (a running reward read stops early; an open finishes)."""
        self._worker.latest = -1
        if self._thread.isRunning():
            self._thread.quit()
            self._thread.wait()
