"""The command line of ``reel``: arguments, opening a recorded run, bad paths."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from reel_annotator import app


def test_help_exits_zero(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc_info:
        app.main(['--help'])
    assert exc_info.value.code == 0
    assert 'usage: reel' in capsys.readouterr().out


@pytest.mark.parametrize('text', ['-1', 'soon', '1.5'])
def test_quit_after_ms_must_be_a_non_negative_integer(text: str) -> None:
    with pytest.raises(SystemExit) as exc_info:
        app.build_parser().parse_args(['--quit-after-ms', text])
    assert exc_info.value.code == 2


def test_missing_path_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / 'no-such-bag'
    with pytest.raises(SystemExit) as exc_info:
        app.main([str(missing)])
    assert exc_info.value.code == 2
    assert str(missing) in capsys.readouterr().err


def test_a_recorded_run_opens_and_the_window_quits(qapp: Any, run_dir: Path) -> None:
    assert app.main([str(run_dir), '--quit-after-ms', '1500']) == 0


@pytest.mark.parametrize(('name', 'content', 'says'), [
    ('empty-dir', None, 'empty directory'),
    ('readme.txt', b'not a bag', 'is not a bag'),
    ('broken.mcap', b'\x89MCAP0\r\n' + bytes(64), 'nothing recoverable'),
], ids=['empty-dir', 'text-file', 'broken-mcap'])
def test_a_bad_path_prints_why_and_exits_2(qapp: Any, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str], name: str,
                                           content: bytes | None, says: str) -> None:
    path = tmp_path / name
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    assert app.main([str(path), '--quit-after-ms', '20000']) == app.EXIT_BAD_PATH
    err = capsys.readouterr().err
    assert f'reel: cannot open {path}' in err and says in err


@pytest.mark.gui   # the reel program (Qt, offscreen) in a child process
def test_the_console_entry_point_fails_cleanly_in_a_fresh_process(tmp_path: Path) -> None:
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'hello')
    env = dict(os.environ, QT_QPA_PLATFORM='offscreen')
    result = subprocess.run([sys.executable, '-m', 'reel_annotator.app', str(junk),
                             '--quit-after-ms', '20000'], capture_output=True, text=True,
                            env=env, timeout=120)
    assert result.returncode == app.EXIT_BAD_PATH
    assert 'not an MCAP file' in result.stderr and str(junk) in result.stderr
    assert 'Traceback' not in result.stderr
