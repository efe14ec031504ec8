"""``idrrl-bag info`` and the command line's errors (recovery itself: test_recording.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from idrrl_bags import bag_tool
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy
from idrrl_interfaces.cdr import default_typestore

TS = default_typestore()
STRING = 'std_msgs/msg/String'


def _cdr(text: str) -> bytes:
    return bytes(TS.serialize_cdr(TS.types[STRING](text), STRING))


def _bag(path: Path, count: int = 30, close: bool = True) -> Path:
    writer = EpisodeBagWriter(path, flush=FlushPolicy(max_messages=7, fsync=False))
    for i in range(count):
        writer.write('/chatter', STRING, 100 + i, _cdr(f'm{i}'))
    if close:
        writer.close()
    else:
        writer.flush()
        writer.abort()
    return path


def _info(path: Path, capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    assert bag_tool.main(['info', str(path), '--json']) == 0
    return json.loads(capsys.readouterr().out)


def test_info_tells_closed_truncated_and_recovered_apart(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    closed = _info(_bag(tmp_path / 'closed'), capsys)
    assert closed['state'] == 'closed' and closed['message_count'] == 30
    assert closed['topics'] == {'/chatter': {'type': STRING, 'count': 30}}
    assert (closed['start_ns'], closed['end_ns']) == (100, 129)
    open_bag = _bag(tmp_path / 'open', count=30, close=False)
    truncated = _info(open_bag, capsys)
    assert str(truncated['state']).startswith('truncated') and 'no metadata.yaml' in str(
        truncated['state'])
    assert bag_tool.main(['recover', str(open_bag), '--min-age', '0']) == 0
    capsys.readouterr()
    recovered = _info(open_bag, capsys)
    assert recovered['state'] == 'closed; recovered from open.damaged'
    assert recovered['message_count'] == 30
    assert bag_tool.main(['info', str(open_bag)]) == 0  # the text form
    text = capsys.readouterr().out
    assert 'recovered from open.damaged' in text and '/chatter' in text


def test_info_reads_a_sqlite3_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with Writer(tmp_path / 'sq', version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conn = writer.add_connection('/chatter', STRING, typestore=TS)
        for i in range(5):
            writer.write(conn, 10 + i, _cdr(str(i)))
    info = _info(tmp_path / 'sq', capsys)
    assert info['storage'] == 'sqlite3' and info['message_count'] == 5
    assert bag_tool.main(['recover', str(tmp_path / 'sq'), '--min-age', '0']) == 2
    assert 'sqlite3' in capsys.readouterr().err


@pytest.mark.parametrize(('make', 'match'), [
    (lambda d: d / 'missing', 'does not exist'),
    (lambda d: (d / 'empty').mkdir() or d / 'empty', 'empty directory without a .mcap'),
    (lambda d: (d / 'notes.txt').write_text('hi') and d / 'notes.txt', 'is not a bag'),
    (lambda d: (d / 'zero.mcap').write_bytes(b'') or d / 'zero.mcap', 'is empty (0 bytes)'),
    (lambda d: (d / 'junk.mcap').write_bytes(b'junk' * 50) and d / 'junk.mcap',
     'not the MCAP magic'),
    (lambda d: (d / 'head.mcap').write_bytes(b'\x89MCAP0\r\n' + b'\x01' * 40)
     and d / 'head.mcap', 'nothing recoverable'),
])
@pytest.mark.parametrize('command', ['info', 'recover'])
def test_non_bags_are_one_line_errors_with_exit_2(tmp_path: Path, make: object, match: str,
                                                  command: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    path = make(tmp_path)  # type: ignore[operator]
    if command == 'info' and match == 'nothing recoverable':
        assert bag_tool.main(['info', str(path)]) == 0  # info shows what it is: 0 messages
        assert 'truncated' in capsys.readouterr().out
        return
    code = bag_tool.main([command, str(path), '--min-age', '0'] if command == 'recover'
                         else [command, str(path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith('idrrl-bag: error:') and match in err and str(path) in err
    assert not list(tmp_path.glob('*.recovering')) and not list(tmp_path.glob('*.damaged'))
