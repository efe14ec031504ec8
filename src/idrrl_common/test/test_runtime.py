"""idrrl_common.runtime: publishing that retries while a KEEP_ALL history is full, the executor
choice, and spinning that ends on a future or on a shutdown."""

from __future__ import annotations

from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.task import Future

from idrrl_common import params, runtime
from idrrl_common.errors import ConfigError


class FlakyPublisher:
    """Fails ``failures`` times as a full KEEP_ALL writer does, then publishes."""

    def __init__(self, failures: int) -> None:
        self.failures = failures
        self.published: list[object] = []
        self.attempts = 0

    def publish(self, msg: object) -> None:
        self.attempts += 1
        if self.attempts <= self.failures:
            raise runtime.RCLError('Failed to publish: cannot publish data')
        self.published.append(msg)


class FakeContext:
    def __init__(self, ok: bool) -> None:
        self._ok = ok

    def ok(self) -> bool:
        return self._ok


def test_publish_reliably_retries_until_published_and_reports_the_wait() -> None:
    pub = FlakyPublisher(failures=25)
    calls: list[int] = []
    failures = runtime.publish_reliably(pub, 'm', FakeContext(ok=True),
                                        lambda attempts, _: calls.append(attempts))
    assert failures == 25 and pub.published == ['m'] and pub.attempts == 26
    assert calls == [1, 10, 20]  # the first failure, then every BLOCKED_LOG_EVERY


def test_publish_reliably_gives_up_when_the_context_is_shut_down() -> None:
    pub = FlakyPublisher(failures=1)
    with pytest.raises(runtime.RCLError):
        runtime.publish_reliably(pub, 'm', FakeContext(ok=False))
    assert pub.published == [] and pub.attempts == 1


def test_publish_reliably_publishes_once_normally() -> None:
    pub = FlakyPublisher(failures=0)
    assert runtime.publish_reliably(pub, 'm', FakeContext(ok=True)) == 0
    assert pub.published == ['m']


def test_unknown_executor_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="executor = 'multi' is invalid"):
        params.check_executor('multi')


@pytest.mark.parametrize('kind', params.EXECUTORS)
def test_spin_node_runs_timers_until_the_future_completes(context: Context, kind: str) -> None:
    node = rclpy.create_node('spin_probe', context=context)
    ticks: list[int] = []
    done = Future()

    def tick() -> None:
        ticks.append(1)
        if len(ticks) == 5:
            done.set_result(True)

    node.create_timer(0.01, tick)
    try:
        runtime.spin_node(node, kind, done)
    finally:
        node.destroy_node()
    assert done.done() and len(ticks) >= 5


@pytest.mark.parametrize('kind', params.EXECUTORS)
def test_spin_node_returns_when_the_context_is_shut_down(context: Context, kind: str) -> None:
    node = rclpy.create_node('spin_probe', context=context)
    node.create_timer(0.05, context.try_shutdown)
    runtime.spin_node(node, kind)  # no future: until the shutdown
    assert not context.ok()
    node.destroy_node()


def test_make_executor_kinds(context: Context) -> None:
    assert isinstance(runtime.make_executor('single', context), SingleThreadedExecutor)
    events = runtime.make_executor('events', context)
    assert type(events).__name__ in ('EventsExecutor', 'SingleThreadedExecutor')
    events.shutdown()


class _DyingPublisher:
    """A publisher whose context is shut down (a Ctrl-C) while a node waits for its acks."""

    topic_name = '/acceleration_controller/commands'

    def __init__(self, message: str) -> None:
        self.message = message
        self.calls = 0

    def wait_for_all_acked(self, timeout: object) -> bool:
        self.calls += 1
        raise RuntimeError(self.message)


def test_waiting_for_acks_ends_when_the_context_dies_under_it() -> None:
    from idrrl_common.runtime import wait_for_acks

    dying = _DyingPublisher("Failed to wait for all acknowledgements: publisher's context is "
                            'invalid, at /project/src/rcl/publisher.c:423')
    assert wait_for_acks([dying], 5.0) == ['/acceleration_controller/commands']
    assert dying.calls == 1
    other = _DyingPublisher('something else broke')
    with pytest.raises(RuntimeError, match='something else'):
        wait_for_acks([other], 5.0)


class _FakeNode:
    """What run_node needs of a node: stop_after and destroy_node."""

    def __init__(self) -> None:
        self.destroyed = False
        self.stop_after_s: float | None = None

    def stop_after(self, duration_s: float) -> Future:
        self.stop_after_s = duration_s
        return Future()

    def destroy_node(self) -> None:
        self.destroyed = True


def _parser() -> object:
    from idrrl_common.cli import ArgumentParser, positive_seconds

    parser = ArgumentParser(prog='fake')
    parser.add_argument('--duration-s', type=positive_seconds, default=None)
    return parser


def test_run_node_runs_the_node_then_destroys_it_and_shuts_down() -> None:
    nodes: list[_FakeNode] = []
    seen: list[object] = []

    def make() -> _FakeNode:
        assert rclpy.ok(), 'the node is made after rclpy.init'
        nodes.append(_FakeNode())
        return nodes[-1]

    def run(node: _FakeNode, stop: Future | None) -> None:
        seen.append(stop)
        assert not node.destroyed

    code = runtime.run_node('fake', ['--duration-s', '2.5', '--ros-args', '-p', 'x:=1'],
                            build_parser=_parser, make_node=make, run=run, own_signals=False)
    assert code == runtime.EXIT_OK
    assert nodes[0].destroyed and nodes[0].stop_after_s == 2.5 and seen == [None]
    assert not rclpy.ok(), 'the context is shut down after the run'


def test_run_node_names_a_configuration_error_in_one_line(
        capsys: pytest.CaptureFixture[str]) -> None:
    def make() -> _FakeNode:
        raise ConfigError('fake: parameter rate = -1 is invalid: expected > 0')

    def run(node: _FakeNode, stop: Future | None) -> None:
        raise AssertionError('a node that could not be made is not run')

    code = runtime.run_node('fake', [], build_parser=_parser, make_node=make, run=run,
                            own_signals=False)
    assert code == runtime.EXIT_CONFIG_ERROR == 2
    # The node's own name is not repeated when the message starts with it.
    assert capsys.readouterr().err == \
        'fake: error: parameter rate = -1 is invalid: expected > 0\n'
    assert not rclpy.ok()


def test_run_node_reports_an_unreadable_parameters_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('fake: {ros__parameters: [unclosed\n')
    code = runtime.run_node('fake', ['--ros-args', '--params-file', str(bad)],
                            build_parser=_parser, make_node=_FakeNode,
                            run=lambda node, stop: None, own_signals=False)
    assert code == runtime.EXIT_CONFIG_ERROR
    err = capsys.readouterr().err
    assert err.startswith('fake: error: ') and err.count('\n') == 1
