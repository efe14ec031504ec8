"""Run ids and the run index.

Run index (:class:`RunIndex`) — ``index.json``, format ``idrrl-run-index`` version 1::

    {"format": "idrrl-run-index", "version": 1, "run_id": "...", "created_utc": "...",
     "episodes": [{"number": 0, "path": "00000", "sim_episode": 0, "partial": false,
                   "start_ns": ..., "end_ns": ..., "steps": 12, "return": -3.5,
                   "end_reason": "fell", "late_messages": 0, "message_count": 60,
                   "message_counts": {"/joint_states": 13, ...},
                   "bag_start_ns": ..., "bag_end_ns": ...}, ...]}

    ``number`` is the recorder's episode sequence number and the directory name (5 digits);
    ``sim_episode`` the simulator's episode number (``vector.z`` / event ``"episode"``, null if
    never seen). ``start_ns``/``end_ns`` are header/event stamps (sim time): the START stamp
    (for a partial episode its first state stamp) and the end event's ``stamp_ns`` (else the
    last state stamp). ``steps``/``return``/``end_reason`` come from the end event; without one
    steps and return are counted from /reward (steps: non-START rewards with distinct stamps,
    as the sim may re-publish a state with the same stamp; null without any /reward) and the
    reason is
    ``no_end_event`` (superseded) or ``recording_stopped`` (recorder shut down).
    ``bag_start_ns``/``bag_end_ns`` are the bag's log-time range (the messages' own sim
    time: recorder_node.py, "Bag time"). The file is rewritten atomically after each episode
    closes; episodes are listed in closing order. Episode directories without an entry are
    bags of a recorder that did not close them: see :meth:`RunIndex.unindexed` and
    :func:`salvage`.
"""

from __future__ import annotations

import datetime
import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from idrrl_bags.errors import RunIndexError
from idrrl_bags.layout import EPISODE_DIR_DIGITS, INDEX_NAME, RUN_INDEX_FORMAT, RUN_INDEX_VERSION
from idrrl_bags.splitter import EpisodeSummary
from idrrl_bags.writer import BagInfo
from idrrl_common.atomic import atomic_write_bytes
from idrrl_interfaces import run_ids
from idrrl_interfaces.errors import RecordingError


def check_run_id(run_id: object) -> str:
    """A run id is a plain directory name (:mod:`idrrl_interfaces.run_ids`)."""
    return run_ids.check_run_id(run_id, RecordingError)


def episode_dir_name(number: int) -> str:
    return f'{number:0{EPISODE_DIR_DIGITS}d}'


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode of the run index (the fields are documented in the module docstring)."""

    number: int
    path: str
    sim_episode: int | None
    partial: bool
    start_ns: int | None
    end_ns: int | None
    steps: int | None
    return_: float | None
    end_reason: str
    late_messages: int
    message_counts: dict[str, int] = field(default_factory=dict)
    bag_start_ns: int | None = None
    bag_end_ns: int | None = None

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())

    @classmethod
    def from_close(cls, summary: EpisodeSummary, bag: BagInfo, run_dir: Path) -> EpisodeRecord:
        ret = summary.return_
        return cls(summary.number, bag.path.relative_to(run_dir).as_posix(),
                   summary.sim_episode, summary.partial, summary.start_ns, summary.end_ns,
                   summary.steps, ret if ret is None or math.isfinite(ret) else None,
                   summary.end_reason, summary.late_messages, dict(bag.message_counts),
                   bag.start_ns, bag.end_ns)

    def to_json(self) -> dict[str, Any]:
        return {
            'number': self.number, 'path': self.path, 'sim_episode': self.sim_episode,
            'partial': self.partial, 'start_ns': self.start_ns, 'end_ns': self.end_ns,
            'steps': self.steps, 'return': self.return_, 'end_reason': self.end_reason,
            'late_messages': self.late_messages, 'message_count': self.message_count,
            'message_counts': dict(self.message_counts), 'bag_start_ns': self.bag_start_ns,
            'bag_end_ns': self.bag_end_ns,
        }

    @classmethod
    def from_json(cls, doc: Any) -> EpisodeRecord:
        if not isinstance(doc, dict):
            msg = f'run index episode must be an object, got {type(doc).__name__}'
            raise RunIndexError(msg)
        try:
            counts = doc['message_counts']
            if not isinstance(counts, dict) or not all(
                    isinstance(k, str) and isinstance(v, int) for k, v in counts.items()):
                msg = f'message_counts must map topics to ints, got {counts!r}'
                raise RunIndexError(msg)
            record = cls(
                number=_int_field(doc, 'number'), path=_str_field(doc, 'path'),
                sim_episode=_int_field(doc, 'sim_episode', optional=True),
                partial=bool(doc['partial']),
                start_ns=_int_field(doc, 'start_ns', optional=True),
                end_ns=_int_field(doc, 'end_ns', optional=True),
                steps=_int_field(doc, 'steps', optional=True),
                return_=None if doc['return'] is None else float(doc['return']),
                end_reason=_str_field(doc, 'end_reason'),
                late_messages=_int_field(doc, 'late_messages'),
                message_counts=dict(counts),
                bag_start_ns=_int_field(doc, 'bag_start_ns', optional=True),
                bag_end_ns=_int_field(doc, 'bag_end_ns', optional=True))
        except KeyError as err:
            msg = f'run index episode lacks the field {err.args[0]!r}: {doc!r}'
            raise RunIndexError(msg) from err
        except (TypeError, ValueError) as err:
            msg = f'run index episode has a malformed field: {err}'
            raise RunIndexError(msg) from err
        if Path(record.path).is_absolute() or '..' in Path(record.path).parts:
            msg = f'run index episode path must be relative inside the run, got {record.path!r}'
            raise RunIndexError(msg)
        return record


def _int_field(doc: Mapping[str, Any], key: str, optional: bool = False) -> Any:
    value = doc[key]
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        msg = f'run index field {key!r} must be an int{" or null" if optional else ""}, ' \
              f'got {value!r}'
        raise RunIndexError(msg)
    return value


def _str_field(doc: Mapping[str, Any], key: str) -> str:
    value = doc[key]
    if not isinstance(value, str):
        msg = f'run index field {key!r} must be a string, got {value!r}'
        raise RunIndexError(msg)
    return value


class RunIndex:
    """``<bags_root>/<run_id>/index.json``: the episodes of a run (format in the module doc).

    :meth:`add` appends an episode and rewrites the file atomically (temp file, fsync,
    rename, directory fsync), so a reader sees the previous or the new list, never a part.
    """

    def __init__(self, run_dir: str | os.PathLike[str], run_id: str,
                 episodes: Sequence[EpisodeRecord] = (), created_utc: str | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.run_id = check_run_id(run_id)
        self._episodes: list[EpisodeRecord] = list(episodes)
        self.created_utc = created_utc or datetime.datetime.now(datetime.UTC).isoformat(
            timespec='seconds')
        # Each record's JSON, as it stands in the file (records are frozen): a save encodes
        # only the new ones, not the whole run again (the rewrite grew with the run).
        self._encoded: dict[int, tuple[EpisodeRecord, str]] = {}

    @property
    def path(self) -> Path:
        return self.run_dir / INDEX_NAME

    @property
    def episodes(self) -> tuple[EpisodeRecord, ...]:
        return tuple(self._episodes)

    def episode_path(self, number: int) -> Path:
        return self.run_dir / episode_dir_name(number)

    def next_number(self) -> int:
        """One more than any indexed episode or existing episode directory (never reuse)."""
        numbers = [e.number for e in self._episodes]
        if self.run_dir.is_dir():
            numbers += [int(p.name) for p in self.run_dir.iterdir()
                        if p.name.isdigit() and p.is_dir()]
        return max(numbers) + 1 if numbers else 0

    def unindexed(self) -> list[Path]:
        """Episode directories without an index entry (a recorder crashed or is still open)."""
        indexed = {e.path for e in self._episodes}
        if not self.run_dir.is_dir():
            return []
        return sorted(p for p in self.run_dir.iterdir()
                      if p.is_dir() and p.name.isdigit() and p.name not in indexed)

    def add(self, record: EpisodeRecord) -> None:
        if any(e.number == record.number for e in self._episodes):
            msg = f'episode {record.number} is already in the run index {self.path}'
            raise RunIndexError(msg)
        # Only a saved entry counts: if the write fails, memory and file both stay as they were.
        self._save([*self._episodes, record])
        self._episodes.append(record)

    def to_json(self) -> dict[str, Any]:
        return self._doc(self._episodes)

    def save(self) -> None:
        self._save(self._episodes)

    def _doc(self, episodes: Sequence[EpisodeRecord]) -> dict[str, Any]:
        return {'format': RUN_INDEX_FORMAT, 'version': RUN_INDEX_VERSION,
                'run_id': self.run_id, 'created_utc': self.created_utc,
                'episodes': [e.to_json() for e in episodes]}

    def _save(self, episodes: Sequence[EpisodeRecord]) -> None:
        atomic_write_bytes(self.path, self._text(episodes).encode(), overwrite=True)

    def _text(self, episodes: Sequence[EpisodeRecord]) -> str:
        """``json.dumps(self._doc(episodes), indent=1)`` and a newline, character for
        character (tested), from each record's cached text: an item of the episodes list is
        its own indent=1 text shifted by the list's depth (two spaces)."""
        head = json.dumps(self._doc(()), indent=1, allow_nan=False)
        if not episodes:
            return head + '\n'
        items = []
        encoded: dict[int, tuple[EpisodeRecord, str]] = {}
        for e in episodes:
            hit = self._encoded.get(id(e))
            if hit is None or hit[0] is not e:
                text = json.dumps(e.to_json(), indent=1, allow_nan=False)
                hit = (e, '  ' + text.replace('\n', '\n  '))
            encoded[id(e)] = hit
            items.append(hit[1])
        self._encoded = encoded
        assert head.endswith('[]\n}')
        return head[:-4] + '[\n' + ',\n'.join(items) + '\n ]\n}\n'

    @classmethod
    def load(cls, run_dir: str | os.PathLike[str]) -> RunIndex:
        path = Path(run_dir) / INDEX_NAME
        try:
            doc = json.loads(path.read_text(encoding='utf-8'))
        except FileNotFoundError as err:
            msg = f'no run index at {path}'
            raise RunIndexError(msg) from err
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            msg = f'run index {path} is unreadable or not JSON: {err}'
            raise RunIndexError(msg) from err
        if not isinstance(doc, dict) or doc.get('format') != RUN_INDEX_FORMAT:
            got = doc.get('format') if isinstance(doc, dict) else type(doc).__name__
            msg = f'{path} is not a run index: format {got!r}, expected {RUN_INDEX_FORMAT!r}'
            raise RunIndexError(msg)
        if doc.get('version') != RUN_INDEX_VERSION:
            msg = (f'run index {path} has version {doc.get("version")!r}; this reader knows '
                   f'version {RUN_INDEX_VERSION}')
            raise RunIndexError(msg)
        episodes = doc.get('episodes')
        if not isinstance(episodes, list):
            msg = f'run index {path}: "episodes" must be a list, got {episodes!r}'
            raise RunIndexError(msg)
        try:
            run_id = check_run_id(doc.get('run_id'))
        except RecordingError as err:
            raise RunIndexError(f'run index {path}: {err}') from err
        return cls(run_dir, run_id, [EpisodeRecord.from_json(e) for e in episodes],
                   created_utc=str(doc.get('created_utc', '')) or None)


def open_run(bags_root: str | os.PathLike[str], run_id: str) -> RunIndex:
    """Open ``<bags_root>/<run_id>`` for recording: load its index, or create an empty one.

    Recording into an existing run continues the episode numbering; no bag is overwritten.
    """
    run_dir = Path(bags_root) / check_run_id(run_id)
    run_dir.mkdir(parents=True, exist_ok=True)
    if (run_dir / INDEX_NAME).exists():
        index = RunIndex.load(run_dir)
        if index.run_id != run_id:
            msg = f'run index {index.path} is of run {index.run_id!r}, not {run_id!r}'
            raise RunIndexError(msg)
        return index
    index = RunIndex(run_dir, run_id)
    index.save()
    return index


def read_run_index(run_dir: str | os.PathLike[str]) -> RunIndex:
    """Load ``<run_dir>/index.json`` (:class:`RunIndexError` if missing, corrupt or unknown)."""
    return RunIndex.load(run_dir)


def iter_episode_bags(run_dir: str | os.PathLike[str]) -> Iterator[tuple[EpisodeRecord, Path]]:
    """The indexed episodes of a run with their bag directories, in index order."""
    index = RunIndex.load(run_dir)
    for record in index.episodes:
        yield record, index.run_dir / record.path
