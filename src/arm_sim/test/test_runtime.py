"""arm_sim.runtime: publishing that retries while a KEEP_ALL history is full, the executor
choice, and spinning that ends on a future or on a shutdown."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.task import Future

from arm_sim import runtime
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
        runtime.check_executor('multi')


@pytest.mark.parametrize('kind', runtime.EXECUTORS)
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


@pytest.mark.parametrize('kind', runtime.EXECUTORS)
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
    from arm_sim.runtime import wait_for_acks

    dying = _DyingPublisher("Failed to wait for all acknowledgements: publisher's context is "
                            'invalid, at /project/src/rcl/publisher.c:423')
    assert wait_for_acks([dying], 5.0) == ['/acceleration_controller/commands']
    assert dying.calls == 1
    other = _DyingPublisher('something else broke')
    with pytest.raises(RuntimeError, match='something else'):
        wait_for_acks([other], 5.0)
