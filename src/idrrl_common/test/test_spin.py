"""spin_until_shutdown: a context shut down under the executor is a clean stop, nothing else is."""

from __future__ import annotations

import pytest
import rclpy

from idrrl_common import spin as spin_mod


@pytest.fixture
def node():
    # The default context, as the nodes' main() functions use it (rclpy.spin* take the
    # global executor); no other test uses the default context.
    rclpy.init()
    n = rclpy.create_node('spin_test')
    yield n
    n.destroy_node()
    rclpy.try_shutdown()


def test_error_after_the_context_was_shut_down_is_a_clean_stop(node, monkeypatch) -> None:
    def spin(n) -> None:
        rclpy.shutdown(context=n.context)  # what the signal handler does
        raise RuntimeError('failed to initialize wait set: the given context is not valid')

    monkeypatch.setattr(spin_mod.rclpy, 'spin', spin)
    spin_mod.spin_until_shutdown(node)  # returns without raising


def test_error_while_the_context_is_valid_propagates(node, monkeypatch) -> None:
    def spin(n) -> None:
        raise RuntimeError('a real failure')

    monkeypatch.setattr(spin_mod.rclpy, 'spin', spin)
    with pytest.raises(RuntimeError, match='a real failure'):
        spin_mod.spin_until_shutdown(node)


def test_future_completes_the_spin(node) -> None:
    from rclpy.task import Future

    done = Future()
    node.create_timer(0.01, lambda: done.set_result(True))
    spin_mod.spin_until_shutdown(node, done)
    assert done.result() is True
