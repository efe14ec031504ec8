"""rclpy plumbing shared by the graph's nodes: which executor spins them, and publishing that
never drops a message.

Executors (:data:`idrrl_common.params.EXECUTORS`, ROS parameter ``executor`` of each node):

* ``'events'`` (default): rclpy's ``EventsExecutor`` (``rclpy.experimental``, in Jazzy since
  rclpy 7.1.4): a C++ event queue instead of a wait set rebuilt in Python for every callback.
  Measured here (bench/graph_lockstep.py, docs/performance.md): a ping-pong round trip costs
  ~70 us of CPU per side instead of ~300 us. It is experimental in Jazzy: ``spin()`` and
  ``spin_once()`` without a timeout never return on this rclpy (7.1.6), so :func:`spin_node`
  only ever calls ``spin_until_future_complete`` with a timeout, and checks the context in
  between.
* ``'single'``: the stock ``SingleThreadedExecutor`` (what ``rclpy.spin`` uses).

If the EventsExecutor cannot be imported (an older rclpy), ``'events'`` falls back to
``'single'`` with a warning.

Publishing (:func:`publish_reliably`): the state and command topics are KEEP_ALL
(:mod:`idrrl_interfaces.arm`), so when a reliable subscriber lags so far behind that the
writer's resource limit is reached, rmw_fastrtps blocks the publish for up to its
``max_blocking_time`` (100 ms) and then fails it *without* queueing the sample. Retrying is
then exact (no duplicate), and it is what turns a slow subscriber into backpressure instead of
loss.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.utilities import remove_ros_args

from idrrl_common.dds import default_to_localhost
from idrrl_common.errors import IdrrlError
from idrrl_common.params import DEFAULT_EXECUTOR, check_executor

# How often spin_node looks at the context and the future (a shutdown is noticed this late).
SPIN_SLICE_S = 0.1
# A publish that failed this many times in a row is logged (then every this many more).
BLOCKED_LOG_EVERY = 10

RCLError = _rclpy.RCLError


def make_executor(kind: str, context: Context | None = None,
                  warn: Callable[[str], None] | None = None) -> Any:
    """A new executor of ``kind`` (one of EXECUTORS) on ``context``."""
    check_executor(kind)
    if kind == 'events':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError as err:
            if warn is not None:
                warn(f'the EventsExecutor is not available in this rclpy ({err}): using the '
                     'SingleThreadedExecutor')
        else:
            return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def spin_node(node: Node, kind: str = DEFAULT_EXECUTOR, future: Future | None = None,
              executor: Any = None) -> None:
    """Spin ``node`` on a new executor of ``kind`` (or on ``executor``, a new one made by the
    caller) until ``future`` completes (if given) or the context shuts down; a shutdown
    (Ctrl-C, SIGTERM, ``context.try_shutdown()``) returns. The executor is shut down after.

    As :func:`idrrl_common.spin.spin_until_shutdown`: an error raised while the context is
    still valid and ``future`` not done propagates; one raised because the context was shut
    down under the executor, or once ``future`` is done, is a clean stop.
    """
    if executor is None:
        executor = make_executor(kind, node.context, node.get_logger().warning)
    executor.add_node(node)
    wait_for = future if future is not None else Future()
    try:
        while node.context.ok() and not wait_for.done():
            executor.spin_until_future_complete(wait_for, timeout_sec=SPIN_SLICE_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # Raised because the context is being shut down under the executor (a Ctrl-C during a
        # run: rclpy's signal handler releases the wait set's handles, and the executor's call
        # fails converting one, a moment before context.ok() turns false) or after the node
        # finished: a clean stop. Anything else propagates.
        if not wait_for.done() and not _shut_down_soon(node.context):
            raise
    finally:
        if node.context.ok():
            executor.remove_node(node)
        executor.shutdown()


def _shut_down_soon(context: Context, within_s: float = 1.0) -> bool:
    """Whether ``context`` is shut down now or within ``within_s`` (polled every 10 ms)."""
    deadline = time.monotonic() + within_s
    while context.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def publish_reliably(publisher: Any, msg: Any, context: Context,
                     on_blocked: Callable[[int, float], None] | None = None) -> int:
    """Publish ``msg``, retrying while the writer's KEEP_ALL history is full.

    ``on_blocked(attempts, blocked_s)`` is called after the first failed attempt and then every
    BLOCKED_LOG_EVERY attempts. Returns the number of failed attempts (0 normally). Raises the
    rmw error if the context has shut down meanwhile (the caller's spin loop ends then).
    """
    failures = 0
    t0 = 0.0
    while True:
        try:
            publisher.publish(msg)
            return failures
        except RCLError:
            if not context.ok():
                raise
            if failures == 0:
                t0 = time.monotonic()
            failures += 1
            if on_blocked is not None and (failures == 1 or failures % BLOCKED_LOG_EVERY == 0):
                on_blocked(failures, time.monotonic() - t0)


class StopSignals:
    """SIGINT and SIGTERM handled by the node's main instead of by rclpy.

    rclpy's own handlers shut the context down at once: a node can then neither wait for its
    subscribers to acknowledge what it published last (a recorder that lags behind would lose
    that tail) nor take what was delivered to it. With these handlers (and
    ``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``) the first signal completes
    :attr:`future` (spin until it, then finish cleanly), a second one raises
    KeyboardInterrupt (stop at once). Install them before ``rclpy.init``.
    """

    def __init__(self, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self.future = Future()
        self.count = 0
        for signum in signals:
            signal.signal(signum, self._on_signal)

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.count += 1
        if self.count > 1:
            raise KeyboardInterrupt
        if not self.future.done():
            self.future.set_result(signum)

    def request_stop(self) -> None:
        """Stop as the first signal would (e.g. ``--duration-s`` elapsed)."""
        if not self.future.done():
            self.future.set_result(0)


def wait_for_acks(publishers: Sequence[Any], timeout_s: float,
                  abort: Callable[[], bool] = lambda: False) -> list[str]:
    """Wait until every reliable subscriber has acknowledged everything ``publishers`` sent,
    at most ``timeout_s`` in all, in slices (``abort()`` true ends it early: a second
    Ctrl-C). Returns the topics not acknowledged in time."""
    deadline = time.monotonic() + timeout_s
    pending = list(publishers)
    names = {id(p): p.topic_name for p in pending}  # now: a dead context cannot tell them
    while pending and not abort():
        left = deadline - time.monotonic()
        if left <= 0:
            break
        slice_ns = int(min(left, 0.2) * 1e9)
        try:
            pending = [p for p in pending
                       if not p.wait_for_all_acked(Duration(nanoseconds=slice_ns))]
        except RuntimeError as err:  # rclpy's RCLError
            # A Ctrl-C that arrives while waiting shuts the context down under the publishers
            # ("publisher's context is invalid"): there is nothing left to wait for, and the
            # node must still end cleanly.
            if 'context is invalid' not in str(err):
                raise
            break
    return [names[id(p)] for p in pending]


EXIT_OK = 0
EXIT_CONFIG_ERROR = 2
"""A node's exit status when its ROS arguments, parameters file or a parameter are invalid."""


def one_line(err: BaseException) -> str:
    """``err`` as one line (an OSError with the file it names)."""
    text = str(err) or type(err).__name__
    if isinstance(err, OSError) and err.filename is not None and str(err.filename) not in text:
        text = f'{text}: {err.filename}'
    return ' '.join(text.split())


def _print_error(name: str, err: BaseException) -> None:
    text = one_line(err)
    text = text.removeprefix(f'{name}: ')  # a message that already names the node
    print(f'{name}: error: {text}', file=sys.stderr)


def run_node(name: str, argv: Sequence[str] | None, *, build_parser: Callable[[], Any],
             make_node: Callable[[], Any], run: Callable[[Any, Future | None], None],
             own_signals: bool = True,
             config_errors: tuple[type[BaseException], ...] = (IdrrlError,)) -> int:
    """The ``main`` of every long-running node of the graph, one skeleton and one exit-code
    convention; ``argv`` excludes the program name (like argparse).

    1. The node's own options (``build_parser()``; argparse never sees ``--ros-args ...``,
       which rcl parses; a bad option exits 2 with one line).
    2. DDS stays on loopback unless the caller asked otherwise (:func:`default_to_localhost`,
       before ``rclpy.init``).
    3. With ``own_signals`` the first SIGINT/SIGTERM completes a future instead of shutting
       the context down (:class:`StopSignals`), so the node can finish cleanly; a second one
       stops at once.
    4. ``make_node()``. Malformed ROS arguments or parameters file (rcl), or an error of
       ``config_errors`` while the node declares and checks its parameters, are one line
       ``NAME: error: ...`` and exit status :data:`EXIT_CONFIG_ERROR` (2).
    5. ``--duration-s`` (if the parser has it) calls ``node.stop_after(s)``; then
       ``run(node, stop)`` spins until the node is done or ``stop`` (the signals' future,
       None without ``own_signals``) completes. The node is destroyed and the context shut
       down whatever happens; exit status 0.
    """
    full_argv = [sys.argv[0], *(sys.argv[1:] if argv is None else argv)]
    try:
        own_argv = remove_ros_args(full_argv)[1:]
    except RuntimeError as err:  # rcl's RCLInvalidROSArgsError: e.g. a params file that is
        _print_error(name, err)  # not valid YAML, or a malformed -p
        return EXIT_CONFIG_ERROR
    args = build_parser().parse_args(own_argv)
    stop = StopSignals() if own_signals else None
    default_to_localhost()   # before rclpy.init: DDS stays on loopback unless asked
    try:
        rclpy.init(args=full_argv,
                   signal_handler_options=SignalHandlerOptions.NO if own_signals else None)
    except RuntimeError as err:  # rcl's RCLError, e.g. a --params-file that is not valid YAML
        _print_error(name, err)
        return EXIT_CONFIG_ERROR
    try:
        node = make_node()
    except config_errors as err:
        _print_error(name, err)
        rclpy.try_shutdown()
        return EXIT_CONFIG_ERROR
    try:
        duration_s = getattr(args, 'duration_s', None)
        if duration_s is not None:
            expired = node.stop_after(duration_s)
            if stop is not None:
                expired.add_done_callback(lambda _: stop.request_stop())
        run(node, None if stop is None else stop.future)
    except KeyboardInterrupt:
        pass  # the second signal: stop at once
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return EXIT_OK
