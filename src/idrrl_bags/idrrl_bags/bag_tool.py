"""``idrrl-bag``: recover and inspect episode bags (like ``mcap recover`` / ``ros2 bag reindex``).

Usage::

    idrrl-bag recover PATH [--output OUT] [--no-index] [--min-age S]
    idrrl-bag info PATH [--json]

``recover`` turns a bag that its recorder did not close (killed: no summary, footer or
``metadata.yaml``) or one with damaged chunks into a closed, valid rosbag2 v9 MCAP bag that
``rosbags`` and the ``mcap`` readers read (with and without the summary), with everything a
linear read recovers (:func:`idrrl_bags.salvage.recover_bag`): every complete chunk; a damaged
chunk (CRC, decompression) is skipped and its messages are counted as lost.

Where things go (nothing is overwritten or deleted):

* in place (default): the recovered bag is written beside the original as
  ``PATH.recovering``, then the original is renamed ``PATH.damaged`` and the recovered bag
  takes the name ``PATH``. An existing ``PATH.damaged`` stops it before anything changes.
  An episode directory of a run (``<run>/00003`` with ``<run>/index.json`` not listing it)
  is then added to the run index with ``end_reason: recovered`` (``--no-index``: not);
* ``--output OUT``: the recovered bag is written to OUT (which must not exist); the original
  and the run index stay as they are.

A bag whose file changed less than ``--min-age`` seconds ago (default 10) is refused: its
recorder may still be writing it (renaming it under a live recorder would split the bag).

``info`` prints the topics (type, count), the log-time range, and the state: closed,
truncated (how far a read gets), damaged chunks, recovered (from what). It reads the whole
file (a linear read checks every chunk).

Exit status: 0 done (also "nothing to recover"), 1 a failure while writing (disk full,
permissions), 2 bad input (not a bag, nothing recoverable, a target exists), with one line
on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from idrrl_bags.errors import RecordingError
from idrrl_bags.layout import MCAP_MAGIC, METADATA_NAME
from idrrl_bags.salvage import RECOVERED_FROM_KEY, SalvageReport, recover_bag, salvage
from idrrl_bags.writer import read_bag_info
from idrrl_common.cli import ArgumentParser, bounded

PROG = 'idrrl-bag'
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
DEFAULT_MIN_AGE_S = 10.0


class BagToolError(RecordingError):
    """A path given to ``idrrl-bag`` is not a usable bag (exit status 2)."""


class _Parser(ArgumentParser):
    """One-line errors (idrrl_common.cli), exit status 2 like every bad input."""


_SECONDS = bounded(float, 0, unit=' of seconds')


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description='Recover and inspect episode bags.',
                     formatter_class=argparse.RawDescriptionHelpFormatter,
                     epilog='Exit status 0 done, 1 failed while writing, 2 bad input.')
    sub = parser.add_subparsers(dest='command', required=True, parser_class=_Parser)
    rec = sub.add_parser('recover', help='make a closed, valid bag of a truncated or damaged one',
                         description='Recover a bag its recorder did not close (or with damaged '
                                     'chunks). In place, the original is kept as PATH.damaged.')
    rec.add_argument('path', type=Path, metavar='PATH', help='bag directory or .mcap file')
    rec.add_argument('-o', '--output', type=Path, default=None, metavar='OUT',
                     help='write the recovered bag here (must not exist); leave PATH as it is')
    rec.add_argument('--no-index', action='store_true',
                     help="do not add the recovered episode to its run's index.json")
    rec.add_argument('--min-age', type=_SECONDS, default=DEFAULT_MIN_AGE_S, metavar='S',
                     help='refuse a bag modified less than S seconds ago (its recorder may '
                          f'still write it; default {DEFAULT_MIN_AGE_S:g})')
    info = sub.add_parser('info', help='topics, counts, time range and state of a bag')
    info.add_argument('path', type=Path, metavar='PATH', help='bag directory or .mcap file')
    info.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


# -- inspecting ------------------------------------------------------------------------------

def _metadata(bag_dir: Path) -> dict[str, Any] | None:
    try:
        return read_bag_info(bag_dir)
    except RecordingError as err:  # a malformed file: say so, as a bag state
        raise BagToolError(str(err)) from err


def check_bag_path(path: Path) -> tuple[Path, Path | None, str]:
    """``(file, bag directory or None, storage)`` of a bag path, or :class:`BagToolError`."""
    if not path.exists():
        raise BagToolError(f'{path} does not exist')
    if path.is_dir():
        meta = _metadata(path)
        storage = str(meta.get('storage_identifier', '')) if meta else ''
        if storage == 'sqlite3' or (not storage and any(path.glob('*.db3'))):
            files = sorted(path.glob('*.db3'))
            if not files:
                raise BagToolError(f'{path}: sqlite3 bag without a .db3 file')
            return files[0], path, 'sqlite3'
        files = sorted(p for p in path.glob('*.mcap') if p.is_file())
        if not files:
            what = 'an empty directory' if not any(path.iterdir()) else 'a directory'
            raise BagToolError(f'{path} is not a bag: {what} without a .mcap file')
        if len(files) > 1:
            raise BagToolError(f'{path} has {len(files)} .mcap files; give one of them')
        file, bag_dir = files[0], path
    elif path.suffix == '.db3':
        return path, None, 'sqlite3'
    elif path.suffix == '.mcap':
        file, bag_dir = path, None
    else:
        raise BagToolError(f'{path} is not a bag: expected a bag directory or a .mcap file')
    try:
        with file.open('rb') as handle:
            head = handle.read(len(MCAP_MAGIC))
    except OSError as err:
        raise BagToolError(f'{file} cannot be read: {err}') from err
    if head != MCAP_MAGIC:
        what = 'is empty (0 bytes)' if not head else f'starts with {head!r}, not the MCAP magic'
        raise BagToolError(f'{file} is not an MCAP file: it {what}')
    return file, bag_dir, 'mcap'


def _sqlite_info(path: Path) -> dict[str, Any]:
    from rosbags.rosbag2 import Reader

    try:
        with Reader(path) as reader:
            topics: dict[str, dict[str, Any]] = {}
            for conn in reader.connections:
                known = topics.get(conn.topic)
                topics[conn.topic] = {'type': conn.msgtype, 'count': conn.msgcount + (
                    known['count'] if known else 0)}
            count = int(reader.message_count)
            start = int(reader.start_time) if count else None
            end = int(reader.end_time) - 1 if count else None
    except Exception as err:  # rosbags raises ReaderError, apsw errors, KeyError...
        msg = f'{path} is not a readable sqlite3 bag: {type(err).__name__}: {err}'
        raise BagToolError(msg) from err
    return {'path': str(path), 'storage': 'sqlite3', 'state': 'closed', 'topics': topics,
            'message_count': count, 'start_ns': start, 'end_ns': end, 'damaged_chunks': [],
            'custom_data': {}}


def bag_info(path: Path) -> dict[str, Any]:
    """What ``idrrl-bag info`` prints, as a dict."""
    file, bag_dir, storage = check_bag_path(path)
    if storage == 'sqlite3':
        return _sqlite_info(bag_dir or file)
    types: dict[str, str] = {}

    def note_type(topic: str, type_name: str, _stamp: int, _data: bytes) -> None:
        types.setdefault(topic, type_name)

    report = salvage(file, on_message=note_type)
    meta = _metadata(bag_dir) if bag_dir is not None else None
    custom_doc = (meta or {}).get('custom_data')
    if meta is None and 'serialized_metadata' in report.metadata.get('rosbag2', {}):
        try:  # a single file: the rosbag2 record the writer closed it with
            custom_doc = yaml.safe_load(report.metadata['rosbag2']['serialized_metadata']).get(
                'custom_data')
        except Exception:
            custom_doc = None
    custom = ({str(k): str(v) for k, v in custom_doc.items()}
              if isinstance(custom_doc, dict) else {})
    if meta is not None:
        for entry in meta.get('topics_with_message_count') or []:
            with_meta = entry.get('topic_metadata') or {}
            name = with_meta.get('name')
            if isinstance(name, str):
                types.setdefault(name, str(with_meta.get('type', '')))
    if report.stopped_by is not None:
        state = f'truncated ({report.stopped_by})'
    elif report.damaged:
        state = 'damaged'
    else:
        state = 'closed'
    if report.damaged:
        state += f', {len(report.damaged)} damaged chunk(s)' if report.stopped_by else ''
    if bag_dir is not None and meta is None:
        state += f'; no {METADATA_NAME} (its writer did not close it)'
    if RECOVERED_FROM_KEY in custom:
        state += f'; recovered from {custom[RECOVERED_FROM_KEY]}'
    topics = {t: {'type': types.get(t, ''), 'count': report.message_counts.get(t, 0)}
              for t in sorted(set(types) | set(report.message_counts))}
    return {'path': str(path), 'storage': 'mcap', 'file': str(file), 'state': state,
            'complete': report.complete, 'topics': topics,
            'message_count': report.message_count, 'start_ns': report.start_ns,
            'end_ns': report.end_ns,
            'damaged_chunks': [d.describe() for d in report.damaged],
            'lost_messages': report.lost_messages, 'custom_data': custom}


def format_info(info: dict[str, Any]) -> list[str]:
    lines = [f'{info["path"]}: {info["storage"]} bag, {info["state"]}',
             f'  messages: {info["message_count"]}']
    if info['start_ns'] is not None:
        span = (info['end_ns'] - info['start_ns']) / 1e9
        lines.append(f'  log time: {info["start_ns"]} .. {info["end_ns"]} ns ({span:.3f} s)')
    for damaged in info['damaged_chunks']:
        lines.append(f'  {damaged}')
    width = max((len(t) for t in info['topics']), default=0)
    for name, topic in info['topics'].items():
        lines.append(f'  {name:<{width}}  {topic["count"]:>8}  {topic["type"]}')
    return lines


# -- recovering ------------------------------------------------------------------------------

def _describe(report: SalvageReport) -> str:
    parts = [f'{report.message_count} message(s) recovered']
    if report.damaged:
        lost = report.lost_messages
        parts.append(f'{len(report.damaged)} damaged chunk(s) skipped ('
                     f'{"an unknown number of" if lost is None else lost} message(s) lost)')
    if report.stopped_by:
        parts.append(f'read stopped: {report.stopped_by}')
    return '; '.join(parts)


def recover(args: argparse.Namespace) -> int:
    file, bag_dir, storage = check_bag_path(args.path)
    if storage != 'mcap':
        raise BagToolError(f'{args.path} is a sqlite3 bag: sqlite3 needs no recovery here '
                           '(rosbags reads it as it is)')
    age = time.time() - file.stat().st_mtime
    if age < args.min_age:
        raise BagToolError(f'{file} changed {age:.1f} s ago: is its recorder still writing it? '
                           f'(wait, or pass --min-age 0)')
    before = salvage(file)
    has_meta = bag_dir is None or (bag_dir / METADATA_NAME).is_file()
    if before.complete and has_meta:
        print(f'{PROG}: nothing to recover: {args.path} is a closed, valid bag '
              f'({before.message_count} messages)')
        return EXIT_OK
    result = recover_bag(args.path, args.output, update_index=not args.no_index)
    where = (f'{result.output} (the original is kept as {result.kept_original})'
             if args.output is None else f'{result.output} ({args.path} unchanged)')
    print(f'{PROG}: recovered {where}: {_describe(result.salvage)}'
          f'{"; added to the run index" if result.indexed else ""}')
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; ``argv`` excludes the program name."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    try:
        if args.command == 'recover':
            return recover(args)
        info = bag_info(args.path)
        if args.json:
            print(json.dumps(info, indent=1))
        else:
            print('\n'.join(format_info(info)))
        return EXIT_OK
    except RecordingError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as err:
        print(f'{PROG}: failed: {err}', file=sys.stderr)
        return EXIT_FAILED


if __name__ == '__main__':
    sys.exit(main())
