"""Fuzzing the bag model's open, salvage and reads with mutated bags (hypothesis).

Seeds: an episode bag of the project's writer (uncompressed chunks with CRCs, summary,
indexes) and two third-party MCAP files with zstd and lz4 chunks. Each case flips, overwrites,
inserts, deletes or cuts bytes anywhere in one of them (so the summary, the indexes, chunk
headers, compressed data and the framing all get hit) and then opens the result (summary path
and, when the footer is gone, the linear read), with and without the chunk check at open,
reads every message of it, and runs the recorder's salvage over it. The only exceptions
allowed are the documented ones (``reel_annotator.errors.BAG_MODEL_ERRORS``,
``idrrl_bags.errors.RecordingError`` for salvage); anything else (``ZstdError``, lz4's
``RuntimeError``, ``MemoryError``, ``OverflowError``, ``ValueError``, ...) fails the test,
and pytest-timeout fails a hang. Derandomized: the same cases on every run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from idrrl_bags.errors import RecordingError
from idrrl_bags.salvage import salvage
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_common.testing import fuzz_examples
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.cdr import default_typestore
from reel_annotator.bagmodel import EpisodeBag
from reel_annotator.errors import BAG_MODEL_ERRORS, BagReadError

TS = default_typestore()
T = TS.types
STRING = 'std_msgs/msg/String'
V3S = 'geometry_msgs/msg/Vector3Stamped'
CASES_PER_SEED = fuzz_examples(700)


def _string(text: str) -> bytes:
    return bytes(TS.serialize_cdr(T[STRING](text), STRING))


def _reward(stamp_ns: int, x: float) -> bytes:
    header = T['std_msgs/msg/Header'](T['builtin_interfaces/msg/Time'](0, stamp_ns), 'plate')
    return bytes(TS.serialize_cdr(T[V3S](header, T['geometry_msgs/msg/Vector3'](x, 0.0, 1.0)),
                                  V3S))


def _own(tmp: Path) -> bytes:
    bag = tmp / 'own'
    topics = [TopicInfo.from_spec(ifc.TOPICS_BY_NAME[ifc.REWARD]),
              TopicInfo(ifc.EPISODE_EVENTS, STRING)]
    with EpisodeBagWriter(bag, topics, flush=FlushPolicy(max_messages=8, fsync=False)) as w:
        for i in range(40):
            w.write(ifc.REWARD, V3S, 1000 + i, _reward(1000 + i, -0.5))
            if i % 10 == 0:
                w.write(ifc.EPISODE_EVENTS, STRING, 1000 + i, _string(f'event {i}'))
    return (bag / 'own_0.mcap').read_bytes()


def _third_party(tmp: Path, compression: str) -> bytes:
    path = tmp / f'{compression}.mcap'
    msgdef, _ = TS.generate_msgdef(STRING, ros_version=2)
    with path.open('wb') as f:
        w = McapWriter(f, chunk_size=600, compression=CompressionType[compression.upper()])
        w.start(profile='ros2', library='third party')
        sid = w.register_schema(STRING, 'ros2msg', msgdef.encode())
        cid = w.register_channel('/chatter', 'cdr', sid)
        for i in range(40):
            w.add_message(cid, log_time=1000 + i, publish_time=1000 + i,
                          data=_string(f'hello {i} ' * 3), sequence=i)
        w.finish()
    return path.read_bytes()


@pytest.fixture(scope='module')
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    tmp = tmp_path_factory.mktemp('fuzzseeds')
    return {'own': _own(tmp), 'zstd': _third_party(tmp, 'zstd'),
            'lz4': _third_party(tmp, 'lz4')}


# One mutation: (kind, where in the file as a fraction, bytes or a length).
MUTATION = st.tuples(st.sampled_from(['flip', 'overwrite', 'insert', 'delete', 'cut']),
                     st.floats(0.0, 1.0, allow_nan=False),
                     st.binary(min_size=1, max_size=12))


def mutate(data: bytes, mutations: list[tuple[str, float, bytes]]) -> bytes:
    out = bytearray(data)
    for kind, where, blob in mutations:
        if not out:
            break
        at = min(int(where * len(out)), len(out) - 1)
        if kind == 'flip':
            out[at] ^= blob[0] or 0xFF
        elif kind == 'overwrite':
            out[at:at + len(blob)] = blob
        elif kind == 'insert':
            out[at:at] = blob
        elif kind == 'delete':
            del out[at:at + len(blob)]
        else:
            del out[at:]
    return bytes(out)


def exercise(path: Path, verify: bool, full: bool = True) -> str:
    """Open and read everything (``full``: also raw bytes and series); returns what happened
    (documented errors only)."""
    try:
        bag = EpisodeBag(path, verify_chunks=verify, chunk_cache_bytes=1 << 16)
    except BAG_MODEL_ERRORS:
        return 'refused'
    with bag:
        for topic, track in bag.tracks.items():
            for i in range(track.count):
                message = bag.message(topic, i)  # an error result, never an exception
                assert message.msg is not None or message.error
                if not full:
                    continue
                try:
                    bag.raw(topic, i)
                except BagReadError:
                    pass
            if track.count and full:
                bag.latest_at(topic, int(track.stamps_ns[track.count // 2]))
                try:
                    bag.series(topic)
                except BagReadError:
                    pass
        return 'damaged' if bag.damaged else 'salvaged' if bag.salvaged else 'opened'


def run_case(tmp: Path, data: bytes) -> str:
    path = tmp / 'case.mcap'
    path.write_bytes(data)
    outcome = exercise(path, verify=True)
    exercise(path, verify=False, full=False)
    try:
        salvage(path)
    except RecordingError:
        pass
    return outcome


FUZZ = settings(max_examples=CASES_PER_SEED, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.mark.timeout(240)
@pytest.mark.parametrize('seed', ['own', 'zstd', 'lz4'])
def test_mutated_bags_raise_only_documented_errors(seed: str, seeds: dict[str, bytes],
                                                   tmp_path: Path) -> None:
    outcomes: dict[str, int] = {}

    @FUZZ
    @given(st.lists(MUTATION, min_size=1, max_size=6))
    def case(mutations: list[tuple[str, float, bytes]]) -> None:
        what = run_case(tmp_path, mutate(seeds[seed], mutations))
        outcomes[what] = outcomes.get(what, 0) + 1

    case()
    # The cases reach every path: refused, salvaged, damaged chunks left out, clean opens.
    assert sum(outcomes.values()) >= CASES_PER_SEED * 0.9
    assert {'refused', 'opened'} <= set(outcomes) and (
        'damaged' in outcomes or 'salvaged' in outcomes), outcomes


def test_the_mutator_hits_compressed_chunk_data(seeds: dict[str, bytes], tmp_path: Path
                                                ) -> None:
    """A byte flipped in the middle of a compressed chunk is a damaged chunk, not a refusal
    (the fuzz cases above include this; here it is pinned down)."""
    from mcap.reader import make_reader

    for seed in ('zstd', 'lz4'):
        path = tmp_path / f'{seed}.mcap'
        path.write_bytes(seeds[seed])
        with path.open('rb') as f:
            chunk = make_reader(f).get_summary().chunk_indexes[1]
        where = (chunk.chunk_start_offset + chunk.chunk_length - 20) / len(seeds[seed])
        data: Any = mutate(seeds[seed], [('overwrite', where, b'\xde\xad\xbe\xef' * 3)])
        path.write_bytes(data)
        assert exercise(path, verify=True) == 'damaged'
