"""The real nodes keep the readiness contract by which idrrl-bringup orders a run.

The contract is idrrl_common.readiness: started as the supervisor starts them (the installed
executables, a pipe of their own named by IDRRL_NOTIFY_FD), the recorder reports 'subscribed' and,
once the simulator's first episode reaches it, 'receiving'; the simulator reports 'publishing' and,
when its max_episodes have ended with shutdown_when_done, 'stopping' before it exits 0. (The
learner's 'stopping' is covered by the whole graph: tests/test_graph_e2e.py.)

DDS on loopback only, in the test run's own domain (conftest.py)."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import time
from pathlib import Path

import pytest

from idrrl_bringup.nodes import NODES, RECORDER, SIM
from idrrl_bringup.plan import child_environment, resolve_executable
from idrrl_common import readiness

TIMEOUT_S = 60.0


class Child:
    """One node with a notification pipe, as idrrl_bringup.supervisor starts it."""

    def __init__(self, name: str, args: list[str]) -> None:
        spec = next(n for n in NODES if n.name == name)
        exe = resolve_executable(spec.package, spec.executable)
        env, _ = child_environment(os.environ)
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] in ('LOCALHOST', os.environ.get(
            'ROS_AUTOMATIC_DISCOVERY_RANGE'))
        self.read_fd, write_fd = os.pipe()
        try:
            self.proc = subprocess.Popen(
                [str(exe), *args], env={**env, readiness.NOTIFY_ENV: str(write_fd)},
                pass_fds=(write_fd,), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT)
        finally:
            os.close(write_fd)
        self.states: list[str] = []
        self._buffer = b''

    def wait_for(self, state: str, timeout_s: float = TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while state not in self.states:
            left = deadline - time.monotonic()
            if left <= 0:
                pytest.fail(f'no {state!r} within {timeout_s:g} s (got {self.states})\n'
                            + self.output())
            ready, _, _ = select.select([self.read_fd], [], [], min(left, 0.2))
            if not ready:
                continue
            data = os.read(self.read_fd, 4096)
            if not data:
                pytest.fail(f'the pipe closed without {state!r} (got {self.states})\n'
                            + self.output())
            *lines, self._buffer = (self._buffer + data).split(b'\n')
            self.states += [line.decode('ascii') for line in lines]

    def output(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        out, _ = self.proc.communicate(timeout=TIMEOUT_S)
        return out.decode('utf-8', 'replace')

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        os.close(self.read_fd)


@pytest.fixture(autouse=True)
def _installed() -> None:
    from idrrl_bringup.nodes import BringupError

    try:
        for node in NODES:
            resolve_executable(node.package, node.executable)
    except BringupError as err:
        pytest.fail(f'workspace not built/sourced (make build; scripts/ws-env.sh): {err}')


SIM_ARGS = ['--ros-args', '-p', 'mode:=realtime', '-p', 'max_episode_steps:=50',
            '-p', 'max_episodes:=1', '-p', 'shutdown_when_done:=true',
            '-p', 'publish_markers:=false']


def test_the_simulator_reports_publishing_then_stopping_and_exits_0() -> None:
    sim = Child(SIM, SIM_ARGS)
    try:
        sim.wait_for(readiness.PUBLISHING)
        sim.wait_for(readiness.STOPPING)
        assert sim.proc.wait(timeout=TIMEOUT_S) == 0, sim.output()
        assert sim.states == [readiness.PUBLISHING, readiness.STOPPING]
    finally:
        sim.stop()


def test_the_recorder_reports_subscribed_then_receiving(tmp_path: Path) -> None:
    recorder = Child(RECORDER, ['--ros-args', '-p', f'bags_root:={tmp_path}',
                                '-p', 'run_id:=ready'])
    sim = None
    try:
        recorder.wait_for(readiness.SUBSCRIBED)
        assert recorder.states == [readiness.SUBSCRIBED]  # nothing received before the sim
        # As bringup starts it: its first episode waits until the recorder is matched.
        sim = Child(SIM, [*SIM_ARGS, '-p', 'start_subscribers:=1'])
        recorder.wait_for(readiness.RECEIVING)
        assert recorder.states == [readiness.SUBSCRIBED, readiness.RECEIVING]
        assert (tmp_path / 'ready').is_dir()  # it opened the episode's bag
    finally:
        if sim is not None:
            sim.stop()
        recorder.stop()
    assert recorder.proc.returncode == 0
