"""Opening recorded bags for reading: a bag directory, a single file or a whole run.

Inputs (:func:`expand_inputs`, :func:`open_bag`)
    A bag is a rosbag2 directory (``metadata.yaml`` plus its storage files: MCAP as this
    project records, or SQLite; anything ``rosbags`` reads, metadata versions up to 9) or a
    single ``.mcap`` / ``.db3`` file. A recorder *run* directory (one holding ``index.json``,
    see :mod:`idrrl_bags`) stands for its episode bags in index order. A bag whose
    writer did not close it (no ``metadata.yaml``) is refused, naming ``idrrl-bag recover``.
    Of a run directory, the episodes that cannot be played are skipped, each with a
    :class:`SkippedEpisode` saying why (the caller prints them): an episode directory the
    index does not list (its recorder did not close it), an indexed episode whose bag is
    missing, and one whose bag does not open (truncated, corrupt). A run with no playable
    episode is an error; a bag named on its own that does not open is an error too.
    Metadata and QoS are read with ``rosbags``; the messages of MCAP storage with the
    ``mcap`` reader (CRCs checked; it opens a file in about a millisecond, which matters
    between two bags), other storage with ``rosbags``. Messages are the CDR bytes stored in
    the bag and are published as they are: nothing is decoded or re-encoded. A corrupt chunk
    is found when playback reaches it (:class:`ReplayError`).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.exceptions import McapError
from mcap.reader import SeekingReader

from idrrl_bags.errors import ReplayError, RunIndexError
from idrrl_bags.layout import INDEX_NAME, METADATA_NAME
from idrrl_bags.run_index import RunIndex
from idrrl_bags.writer import yaml_load
from idrrl_interfaces.playback import playback_qos
from idrrl_interfaces.qos import ReplayQos

# Longest single wait: a paused player without /clock still re-checks its control this often.
_BAG_FILE_SUFFIXES = ('.mcap', '.db3')


@dataclass(frozen=True)
class BagTopic:
    """A topic of the bags: name, ROS 2 type, playback QoS, number of messages."""

    name: str
    type_name: str
    qos: ReplayQos
    message_count: int


@dataclass(frozen=True)
class BagSource:
    """One readable bag: its path, log-time range and topics."""

    path: Path
    start_ns: int
    """Log time of the first message (0 for an empty bag)."""
    end_ns: int
    """Log time of the last message (``start_ns`` for an empty bag)."""
    message_count: int
    topics: Mapping[str, BagTopic]
    mcap_files: tuple[Path, ...] = ()
    """The storage files when they are MCAP (read directly: opening them takes ~1 ms, the
    rosbags reader ~60 ms, which playback would lose between two bags); empty: read the bag
    with rosbags (SQLite)."""

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns


@dataclass(frozen=True)
class SkippedEpisode:
    """An episode of a run directory that is not played, and why."""

    run_dir: Path
    number: int | None
    path: Path
    reason: str

    def describe(self) -> str:
        which = f'episode {self.number}' if self.number is not None else 'a bag'
        return f'skipped {which} of run {self.run_dir} ({self.path}): {self.reason}'


class _Input(NamedTuple):
    path: Path
    run_dir: Path | None
    number: int | None


def _unindexed_reason(path: Path) -> str:
    if (path / METADATA_NAME).is_file():
        return ('not in the run index (a recovered or copied bag?); name its directory to '
                'play it')
    return (f'not in the run index and no {METADATA_NAME}: its recorder did not close it; '
            f'`idrrl-bag recover {path}` makes a playable bag of what it holds')


def _expand(paths: Iterable[str | Path], skipped: list[SkippedEpisode]) -> list[_Input]:
    out: list[_Input] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            msg = f'bag {str(path)!r} does not exist'
            raise ReplayError(msg)
        if path.is_dir() and (path / INDEX_NAME).is_file() and not (path / METADATA_NAME).exists():
            try:
                index = RunIndex.load(path)
            except RunIndexError as err:
                msg = f'run directory {path} has an unusable index: {err}'
                raise ReplayError(msg) from err
            found: list[tuple[int, _Input | SkippedEpisode]] = []
            for e in index.episodes:
                bag = index.run_dir / e.path
                if bag.exists():
                    found.append((e.number, _Input(bag, path, e.number)))
                else:
                    found.append((e.number, SkippedEpisode(
                        path, e.number, bag, 'its bag is missing (listed in the run index)')))
            for bag in index.unindexed():
                found.append((int(bag.name), SkippedEpisode(path, int(bag.name), bag,
                                                            _unindexed_reason(bag))))
            # Index order for the played ones; the skipped ones are reported in number order.
            out += [item for _, item in found if isinstance(item, _Input)]
            skipped += sorted((item for _, item in found if isinstance(item, SkippedEpisode)),
                              key=lambda s: s.number if s.number is not None else -1)
            if not index.episodes:
                msg = (f'run directory {path} has no closed episode in {INDEX_NAME}'
                       + ''.join(f'; {s.describe()}' for s in skipped if s.run_dir == path))
                raise ReplayError(msg)
        else:
            out.append(_Input(path, None, None))
    if not out and not skipped:
        msg = 'no bag given'
        raise ReplayError(msg)
    return out


def expand_inputs(paths: Iterable[str | Path],
                  skipped: list[SkippedEpisode] | None = None) -> list[Path]:
    """The bags named by ``paths``: a run directory (``index.json``) becomes its episode bags.

    Episodes of a run that are not played (see the module docstring) are appended to
    ``skipped`` when it is given.

    Raises:
        ReplayError: A path does not exist, or a run index is unreadable or lists nothing.
    """
    sink: list[SkippedEpisode] = [] if skipped is None else skipped
    return [item.path for item in _expand(paths, sink)]


def _reader(path: Path) -> Any:
    from rosbags.rosbag2 import Reader

    return Reader(path)


def open_bag(path: str | Path) -> BagSource:
    """Read a bag's metadata and storage summary (:class:`ReplayError` when unusable)."""
    path = Path(path)
    if not path.exists():
        msg = f'bag {str(path)!r} does not exist'
        raise ReplayError(msg)
    if path.is_dir() and not (path / METADATA_NAME).is_file():
        msg = (f'{path} is not a closed bag: it has no {METADATA_NAME} (a recorder that did '
               f'not close it? `idrrl-bag recover {path}` salvages what it holds)')
        raise ReplayError(msg)
    if path.is_file() and path.suffix not in _BAG_FILE_SUFFIXES:
        msg = (f'{path} is not a bag: expected a bag directory, a run directory or a '
               f'{"/".join(_BAG_FILE_SUFFIXES)} file')
        raise ReplayError(msg)
    try:
        reader = _reader(path)
        reader.open()
    except Exception as err:  # rosbags raises ReaderError, OSError, KeyError, struct.error...
        msg = f'bag {path} is unreadable or corrupt: {type(err).__name__}: {err}'
        raise ReplayError(msg) from err
    try:
        topics: dict[str, BagTopic] = {}
        for conn in reader.connections:
            offered = list(getattr(conn.ext, 'offered_qos_profiles', []) or [])
            known = topics.get(conn.topic)
            if known is not None and known.type_name != conn.msgtype:
                msg = (f'bag {path}: topic {conn.topic!r} has two types, {known.type_name!r} '
                       f'and {conn.msgtype!r}')
                raise ReplayError(msg)
            count = conn.msgcount + (known.message_count if known is not None else 0)
            topics[conn.topic] = BagTopic(conn.topic, conn.msgtype,
                                          playback_qos(conn.topic, conn.msgtype, offered), count)
        count = int(reader.message_count)
        start, end = (int(reader.start_time), int(reader.end_time) - 1) if count else (0, 0)
    finally:
        reader.close()
    return BagSource(path, start, end, count, topics, _mcap_files(path))


def _mcap_files(path: Path) -> tuple[Path, ...]:
    """The bag's MCAP storage files in order, or () for another storage."""
    if path.is_file():
        return (path,) if path.suffix == '.mcap' else ()
    try:
        doc = yaml_load((path / METADATA_NAME).read_text(encoding='utf-8'))
        info = doc['rosbag2_bagfile_information']
        if info['storage_identifier'] != 'mcap':
            return ()
        return tuple(path / Path(f).name for f in info['relative_file_paths'])
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:  # rosbags read it already
        msg = f'bag {path}: unusable {METADATA_NAME}: {err}'
        raise ReplayError(msg) from err


def open_bags(paths: Iterable[str | Path],
              skipped: list[SkippedEpisode] | None = None) -> list[BagSource]:
    """:func:`expand_inputs` then :func:`open_bag` for each.

    An episode of a run directory whose bag does not open is skipped (appended to
    ``skipped``, with the reason); a bag named on its own that does not open raises, and so
    does a run directory none of whose episodes opens.
    """
    sink: list[SkippedEpisode] = [] if skipped is None else skipped
    first = len(sink)
    sources: list[BagSource] = []
    runs: set[Path] = set()
    for item in _expand(paths, sink):
        if item.run_dir is None:
            sources.append(open_bag(item.path))
            continue
        runs.add(item.run_dir)
        try:
            sources.append(open_bag(item.path))
        except ReplayError as err:
            sink.append(SkippedEpisode(item.run_dir, item.number, item.path, str(err)))
    sink[first:] = sorted(sink[first:], key=lambda s: (str(s.run_dir), s.number or -1))
    if not sources:
        why = '; '.join(s.describe() for s in sink[first:])
        msg = f'nothing to play: no episode of {", ".join(map(str, sorted(runs)))} opens: {why}'
        raise ReplayError(msg)
    return sources


class BagMessage(NamedTuple):
    """One stored message: topic, ROS 2 type, log time and the CDR bytes as recorded."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


def messages(source: BagSource, topics: Iterable[str] | None = None,
             start_ns: int | None = None, end_ns: int | None = None) -> Iterator[BagMessage]:
    """The messages of ``source`` (:func:`open_bag`) on ``topics`` (default: all) whose log
    times lie in ``[start_ns, end_ns]`` (both ends included; None: unbounded), in log-time order
    (ties in file order), undecoded. The one way the workspace reads a closed bag's messages
    (replay, the offline check).

    MCAP storage is read with the ``mcap`` reader (CRCs checked; a bag's files one after
    another), other storage (SQLite) with ``rosbags``. A corrupt chunk is found when the
    iteration reaches it: :class:`ReplayError` "bag ... is corrupt after log time N ns".
    """
    wanted = set(source.topics) if topics is None else set(topics) & set(source.topics)
    if not wanted:
        return
    if source.mcap_files:
        yield from _mcap_messages(source, wanted, start_ns, end_ns)
    else:
        yield from _rosbags_messages(source, wanted, start_ns, end_ns)


def _mcap_messages(source: BagSource, wanted: set[str], start_ns: int | None,
                   end_ns: int | None) -> Iterator[BagMessage]:
    types = {name: topic.type_name for name, topic in source.topics.items()}
    for path in source.mcap_files:
        last = source.start_ns if start_ns is None else start_ns
        try:
            with path.open('rb') as stream:
                reader = SeekingReader(stream, validate_crcs=True)
                for _, channel, message in reader.iter_messages(
                        topics=sorted(wanted), starting_at=start_ns, ending_at=end_ns,
                        log_time_order=True):
                    last = message.log_time
                    yield BagMessage(channel.topic, types[channel.topic], message.log_time,
                                     bytes(message.data))
        except (OSError, McapError, EOFError, struct.error, ValueError) as err:
            msg = (f'bag {source.path} is corrupt after log time {last} ns ({path.name}): '
                   f'{type(err).__name__}: {err}')
            raise ReplayError(msg) from err


def _rosbags_messages(source: BagSource, wanted: set[str], start_ns: int | None,
                      end_ns: int | None) -> Iterator[BagMessage]:
    path = source.path
    try:
        reader = _reader(path)
        reader.open()
    except Exception as err:  # the bag changed since it was opened
        msg = f'bag {path} is unreadable or corrupt: {type(err).__name__}: {err}'
        raise ReplayError(msg) from err
    try:
        conns = [c for c in reader.connections if c.topic in wanted]
        stream = reader.messages(conns, start_ns, None if end_ns is None else end_ns + 1)
        last = source.start_ns if start_ns is None else start_ns
        while True:
            try:
                conn, stamp, data = next(stream)
            except StopIteration:
                return
            except Exception as err:  # a corrupt chunk: CRC, truncation, decompression
                msg = (f'bag {path} is corrupt after log time {last} ns: '
                       f'{type(err).__name__}: {err}')
                raise ReplayError(msg) from err
            last = stamp
            yield BagMessage(conn.topic, conn.msgtype, stamp, bytes(data))
    finally:
        reader.close()
