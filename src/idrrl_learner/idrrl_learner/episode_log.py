"""``episodes.csv``, a run's learning curve: one fsynced row per finished episode, never
truncated; read back complete rows only, and one row per episode for plotting.

Columns (:data:`CSV_COLUMNS`): the episode (0-based, continuing across resumes), the process
segment (+1 per resume), the phase ('demo' or 'learn'), the acting agent, the environment's own
episode number, the return, the steps, the dimension learned in, the fraction of steps whose
greedy action the update left alone, why it ended, wall and simulated seconds, the run's total
steps, the return learned from (shaped by feedback) and the feedback samples held. A file of a
run from before the last two columns (:data:`LEGACY_CSV_COLUMNS`) is appended to in its own
width.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import NamedTuple

from idrrl_learner.errors import CheckpointError

# 'return' is the domain (unshaped) return; 'shaped_return' the return learned from (r plus
# the human feedback, equal to 'return' without feedback) and 'feedback_samples' the feedback
# samples held at the episode's end. Both were appended later: a run whose CSV has the older
# header (LEGACY_CSV_COLUMNS) keeps it, and its rows, when resumed.
LEGACY_CSV_COLUMNS = ('episode', 'segment', 'phase', 'algo', 'source_episode', 'return',
                      'steps', 'dim', 'unchanged_fraction', 'reason', 'wall_s', 'sim_s',
                      'total_steps')
CSV_COLUMNS = LEGACY_CSV_COLUMNS + ('shaped_return', 'feedback_samples')

REASON_TERMINATED = 'terminated'
REASON_TRUNCATED = 'truncated'
REASON_ABORTED = 'aborted'


class EpisodeRecord(NamedTuple):
    """One finished episode, as written to ``episodes.csv``."""

    episode: int                 # 0-based, continues across resumes
    segment: int                 # 0 for the first process of a run, +1 per resume
    phase: str                   # 'demo' or 'learn'
    algo: str                    # agent that acted: 'q', 'drrl' or 'idrrl'
    source_episode: int | None   # the environment's own episode number, if given
    episode_return: float
    steps: int
    dim: int                     # dimension learned in during the episode
    unchanged_fraction: float    # steps whose greedy action the update left alone
    reason: str                  # 'terminated', 'truncated' or 'aborted'
    wall_s: float
    sim_s: float | None          # from the stamps given, if any
    total_steps: int             # steps of the whole run so far
    shaped_return: float | None = None  # return learned from (None: not recorded)
    feedback_samples: int = 0    # human-feedback samples held at the episode's end

    def csv_row(self) -> list[str]:
        def opt(v: object) -> str:
            return '' if v is None else repr(v) if isinstance(v, float) else str(v)
        return [str(self.episode), str(self.segment), self.phase, self.algo,
                opt(self.source_episode), repr(float(self.episode_return)), str(self.steps),
                str(self.dim), repr(float(self.unchanged_fraction)), self.reason,
                repr(float(self.wall_s)), opt(self.sim_s), str(self.total_steps),
                repr(float(self.episode_return if self.shaped_return is None
                           else self.shaped_return)), str(self.feedback_samples)]


class EpisodeLog:
    """``episodes.csv``: header once, then one fsynced line per episode; never truncated."""

    def __init__(self, path: Path) -> None:
        self.path = path
        header = ','.join(CSV_COLUMNS)
        legacy = ','.join(LEGACY_CSV_COLUMNS)
        self._width = len(CSV_COLUMNS)
        first, last = b'', b''
        if path.exists():
            with path.open('rb') as fh:
                first = fh.readline()
                if first:
                    fh.seek(-1, os.SEEK_END)
                    last = fh.read(1)
        self._fh = path.open('a', encoding='utf-8', newline='')
        try:
            if not first:
                self._write(header + '\n')
                return
            got = first.decode('utf-8', 'replace').rstrip('\r\n')
            if got == legacy:
                self._width = len(LEGACY_CSV_COLUMNS)  # a run from before the new columns
            elif got != header:
                msg = f'{path} has header {got!r}, expected {header!r}'
                raise CheckpointError(msg)
            if last != b'\n':
                # A crash cut the last line short: end it so the next row starts on its own line.
                self._write('\n')
        except BaseException:
            self._fh.close()
            raise

    def _write(self, text: str) -> None:
        self._fh.write(text)
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def append(self, record: EpisodeRecord) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator='\n').writerow(record.csv_row()[:self._width])
        self._write(buf.getvalue())

    def close(self) -> None:
        self._fh.close()


def read_episodes(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """The complete rows of an ``episodes.csv`` (a partial or malformed line is skipped)."""
    rows = []
    with Path(path).open(encoding='utf-8', newline='') as fh:
        for row in csv.DictReader(fh):
            if None in row or any(v is None for v in row.values()):
                continue
            try:
                int(row['episode'])
            except (TypeError, ValueError):
                continue
            rows.append(row)
    return rows


def latest_episodes(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """One row per episode of an ``episodes.csv``, in episode order: of an episode played
    again after a resume (its orphan row first, in a lower ``segment``), the row of the
    highest segment (the later one in the file on a tie). What a learning curve plots."""
    latest: dict[int, tuple[int, int, dict[str, str]]] = {}
    for position, row in enumerate(read_episodes(path)):
        try:
            segment = int(row.get('segment') or 0)
        except ValueError:
            segment = 0
        key = int(row['episode'])
        if key not in latest or (segment, position) >= latest[key][:2]:
            latest[key] = (segment, position, row)
    return [latest[k][2] for k in sorted(latest)]
