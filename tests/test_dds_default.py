"""Every executable that starts rclpy keeps DDS discovery on this machine by itself: run on
its own (not through idrrl-bringup or scripts/ws-env.sh), it has
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST when rclpy.init runs, and a range the user set wins."""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip('rclpy')
import rclpy

from idrrl_common.dds import DISCOVERY_ENV, default_to_localhost

BAGS = Path(__file__).resolve().parent / 'fixtures' / 'arm_run' / 'bags' / 'fixture'
MAINS = [('arm_sim.node', []), ('idrrl_bags.recorder_node', []), ('idrrl_learner.node', []),
         ('idrrl_bags.replay_node', [str(BAGS), '--disable-keyboard-controls'])]


class _AtInit(BaseException):  # not an Exception: a main's error handling must not catch it
    def __init__(self, value: str | None) -> None:
        super().__init__(value)
        self.value = value


def _range_at_init(monkeypatch: pytest.MonkeyPatch, module: str, argv: list[str]) -> Any:
    def init(*_args: Any, **_kw: Any) -> None:
        raise _AtInit(os.environ.get(DISCOVERY_ENV))

    monkeypatch.setattr(rclpy, 'init', init)
    main = importlib.import_module(module).main
    with pytest.raises(_AtInit) as seen:
        main(argv)
    return seen.value.value


@pytest.mark.parametrize(('module', 'argv'), MAINS, ids=[m for m, _ in MAINS])
def test_each_executable_defaults_to_localhost_before_rclpy_starts(
        monkeypatch: pytest.MonkeyPatch, module: str, argv: list[str]) -> None:
    monkeypatch.delenv(DISCOVERY_ENV, raising=False)
    assert _range_at_init(monkeypatch, module, argv) == 'LOCALHOST'


@pytest.mark.parametrize(('module', 'argv'), MAINS[:1], ids=['arm_sim.node'])
def test_a_range_the_user_set_is_kept(monkeypatch: pytest.MonkeyPatch, module: str,
                                      argv: list[str]) -> None:
    monkeypatch.setenv(DISCOVERY_ENV, 'SUBNET')
    assert _range_at_init(monkeypatch, module, argv) == 'SUBNET'


def test_an_empty_range_counts_as_unset(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(DISCOVERY_ENV, '')
    assert default_to_localhost() == 'LOCALHOST' and os.environ[DISCOVERY_ENV] == 'LOCALHOST'
