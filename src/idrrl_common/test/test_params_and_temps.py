"""Unknown parameter names (idrrl_common.params) and stale temporary files (atomic)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from idrrl_common.atomic import atomic_open, is_our_temp, remove_stale_temps
from idrrl_common.errors import ConfigError
from idrrl_common.params import check_parameter_names, describe_unknown, unknown_names


def test_unknown_names_skip_rclpy_own_and_qos_overrides() -> None:
    given = ['algo', 'algoo', 'use_sim_time', 'qos_overrides./clock.subscription.depth', 'x']
    assert unknown_names(given, ['algo', 'seed']) == ['algoo', 'x']


def test_the_error_suggests_the_closest_declared_names() -> None:
    msg = describe_unknown('learner', ['algoo', 'zzz'], ['algo', 'alpha', 'seed'])
    assert "'algoo' (did you mean 'algo'" in msg
    assert "'zzz';" in msg and 'unknown parameters' in msg


class _FakeNode:
    def __init__(self, overrides: list[str], declared: list[str]) -> None:
        self._parameter_overrides = dict.fromkeys(overrides)
        self._parameters = dict.fromkeys(declared)

    def get_name(self) -> str:
        return 'sim'


def test_check_parameter_names_raises_only_for_undeclared() -> None:
    check_parameter_names(_FakeNode(['seed', 'use_sim_time'], ['seed']))
    with pytest.raises(ConfigError, match=r"sim: unknown parameter 'sede' \(did you mean 'seed'"):
        check_parameter_names(_FakeNode(['sede'], ['seed']))


def test_check_parameter_names_on_a_real_node() -> None:
    from rclpy.node import Node

    from idrrl_common.testing import rclpy_context

    with rclpy_context(['x', '--ros-args', '-p', 'algoo:=q', '-p', 'algo:=idrrl']) as ctx:
        node = Node('learner_check', context=ctx)
        node.declare_parameter('algo', 'idrrl')
        with pytest.raises(ConfigError, match="'algoo' \\(did you mean 'algo'"):
            check_parameter_names(node)
        node.destroy_node()


def _interrupted_write(path: Path) -> Path:
    with pytest.raises(KeyboardInterrupt), atomic_open(path, 'wb', overwrite=True) as fh:
        fh.write(b'x')
        tmp = next(path.parent.glob(f'.{path.name}.*.tmp'))
        os.link(tmp, tmp.with_name(tmp.name + '.keep'))  # what a kill -9 would leave behind
        raise KeyboardInterrupt
    kept = tmp.with_name(tmp.name + '.keep')
    kept.rename(tmp)
    return tmp


def test_stale_temps_of_ours_are_removed_and_nothing_else(tmp_path: Path) -> None:
    tmp = _interrupted_write(tmp_path / 'ckpt.npz')
    assert is_our_temp(tmp)
    theirs = [tmp_path / 'notes.tmp', tmp_path / '.hidden.tmp', tmp_path / 'ckpt.npz.tmp']
    for p in theirs:
        p.write_bytes(b'y')
    sub = tmp_path / 'sub'
    sub.mkdir()
    nested = _interrupted_write(sub / 'a.json')
    assert remove_stale_temps(tmp_path) == []  # too recent: maybe a write in progress
    old = time.time() - 3600
    for p in (tmp, nested, *theirs):
        os.utime(p, (old, old))
    assert remove_stale_temps(tmp_path) == [tmp]
    assert not tmp.exists() and nested.exists() and all(p.exists() for p in theirs)
    assert remove_stale_temps(tmp_path / 'missing') == []


def test_stale_temps_can_be_limited_to_named_destinations(tmp_path: Path) -> None:
    ours = _interrupted_write(tmp_path / 'annotations.json')
    other = _interrupted_write(tmp_path / 'index.json')
    old = time.time() - 3600
    for p in (ours, other):
        os.utime(p, (old, old))
    assert remove_stale_temps(tmp_path, names={'annotations.json'}) == [ours]
    assert other.exists()


def test_a_bad_option_is_one_line_pointing_to_help(capsys: pytest.CaptureFixture[str]) -> None:
    from idrrl_common.cli import ArgumentParser

    parser = ArgumentParser(prog='tool')
    parser.add_argument('--runs', type=int)
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(['--runs', 'many'])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err == "tool: error: argument --runs: invalid int value: 'many' (see tool --help)\n"
