"""The readiness contract's node side (idrrl_common.readiness): one line per state, once, on
the pipe named by IDRRL_NOTIFY_FD; nothing at all without one."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from idrrl_common import readiness


@pytest.fixture(autouse=True)
def _fresh(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(readiness, '_sent', set())
    monkeypatch.delenv(readiness.NOTIFY_ENV, raising=False)


@pytest.fixture
def pipe(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    r, w = os.pipe()
    monkeypatch.setenv(readiness.NOTIFY_ENV, str(w))
    os.set_blocking(r, False)
    yield r
    os.close(r)
    os.close(w)


def _read(fd: int) -> bytes:
    try:
        return os.read(fd, 4096)
    except BlockingIOError:
        return b''


def test_each_state_is_one_line_once(pipe: int) -> None:
    assert readiness.notify(readiness.SUBSCRIBED)
    assert not readiness.notify(readiness.SUBSCRIBED)  # a milestone: reported once
    assert readiness.notify(readiness.RECEIVING)
    assert _read(pipe) == b'subscribed\nreceiving\n'


def test_without_a_supervisor_nothing_happens() -> None:
    assert readiness.notify_fd() is None
    assert not readiness.notify(readiness.PUBLISHING)


@pytest.mark.parametrize('value', ['', 'x', '-1', '99999'])
def test_a_variable_that_names_no_descriptor_is_ignored(monkeypatch: pytest.MonkeyPatch,
                                                        value: str) -> None:
    monkeypatch.setenv(readiness.NOTIFY_ENV, value)
    assert not readiness.notify(readiness.STOPPING)


def test_a_descriptor_that_is_not_a_pipe_is_not_written(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    # An inherited variable may name an unrelated open file: it must stay untouched.
    path = tmp_path / 'f'
    fd = os.open(path, os.O_WRONLY | os.O_CREAT)
    try:
        monkeypatch.setenv(readiness.NOTIFY_ENV, str(fd))
        assert not readiness.notify(readiness.SUBSCRIBED)
    finally:
        os.close(fd)
    assert path.read_bytes() == b''


def test_a_supervisor_gone_is_not_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    r, w = os.pipe()
    os.close(r)  # EPIPE on write (Python ignores SIGPIPE)
    monkeypatch.setenv(readiness.NOTIFY_ENV, str(w))
    try:
        assert not readiness.notify(readiness.STOPPING)
    finally:
        os.close(w)


def test_a_state_outside_the_contract_is_a_programming_error(pipe: int) -> None:
    with pytest.raises(ValueError, match='unknown readiness state'):
        readiness.notify('ready')
    assert _read(pipe) == b''
