"""``idrrl-replay BAG...``: play recorded bags back onto their topics, like ``ros2 bag play``.

The thin rclpy side of :mod:`idrrl_bags.replay` (inputs, timeline, timing and QoS rules are
documented there). One node, ``idrrl_replay``, has one publisher per topic played, with the
topic's recorded QoS, and publishes each message's serialized CDR bytes as they are
(``Publisher.publish(bytes)`` publishes a serialized message: no decode, no encode).

Usage::

    idrrl-replay BAG [BAG ...] [-r RATE] [-l] [--topics T [T ...]] [--start-offset S]
                 [--duration S] [-p] [--clock [HZ]] [-d S] [--wait-for-subscribers S]
                 [--disable-keyboard-controls] [--ros-args ...]

BAG: a bag directory, a ``.mcap``/``.db3`` file, or a recorder run directory
(``bags/<run_id>``: its episodes in order). Several play one after the other. Name the bags
first: ``--topics`` takes every word after it (as in ``ros2 bag play``). Times are seconds
(``--start-offset``, ``--duration``: of log time; ``--delay``: of wall time). Example::

    idrrl-replay bags/20250131T235959Z --rate 4 --topics /joint_states /ball/odom --clock

Pausing. ``-p/--start-paused`` starts paused. While playing, the node serves
``~/pause``, ``~/resume`` and ``~/toggle_paused`` (std_srvs/Trigger; e.g.
``/idrrl_replay/resume``) and reads commands from stdin, one per line: Enter (an empty line)
or ``toggle`` toggles, ``pause``, ``resume``, ``quit``. Stdin is read only when it is not a
terminal of a background job (reading it would stop the process) and not with
``--disable-keyboard-controls``.

Of a run directory, the episodes that cannot be played (not in the run index: a recorder
that did not close them; a missing bag; a bag that does not open) are skipped, each named
on stderr with the reason (``idrrl-replay: warning: skipped episode 3 ...``) before playing
starts, and counted in the closing line.

The node declares no parameters of its own: a ``-p name:=value`` it does not know (only
rclpy's ``use_sim_time`` is) is an error, as is a bad value of ``use_sim_time`` or malformed
ROS arguments: one line on stderr, exit status 2.

Ends: after the last message (or never, with ``--loop``), on ``quit``, or on Ctrl-C (clean:
the node is destroyed, exit status 0). Before exiting it waits up to
:data:`ACK_TIMEOUT_S` for reliable subscribers to acknowledge what was published. Exit status:
0 played or interrupted, 1 a failure while playing (e.g. an rclpy error), 2 bad input (a missing
or corrupt bag, an unknown topic, a bad option, a message type that is not installed) -- with a
message on stderr; bad input found before playing starts nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import IO, Any

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException, ROSInterruptException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from idrrl_bags.errors import ReplayError
from idrrl_bags.reader import SkippedEpisode, open_bags
from idrrl_bags.replay import (
    DEFAULT_CLOCK_HZ,
    PlaybackControl,
    PlaybackStats,
    Played,
    Player,
    ReplayOptions,
    ReplayPlan,
    make_plan,
)
from idrrl_common.cli import ArgumentParser, bounded
from idrrl_common.dds import default_to_localhost
from idrrl_common.errors import ConfigError
from idrrl_common.params import check_parameter_names
from idrrl_interfaces import arm as interfaces

PROG = 'idrrl-replay'
NODE_NAME = 'idrrl_replay'
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
ACK_TIMEOUT_S = 2.0
_POLL_S = 0.02


def _message_class(type_name: str, topic: str) -> Any:
    try:
        return interfaces.message_class(type_name)
    except (ImportError, AttributeError, ValueError) as err:
        msg = (f'topic {topic!r} has type {type_name!r}, which is not installed here (its '
               f'Python message package cannot be imported): {err}; leave the topic out with '
               '--topics')
        raise ReplayError(msg) from err


class ReplayNode(Node):
    """Publishers for a plan's topics (+ ``/clock``) and the pause/resume services."""

    def __init__(self, plan: ReplayPlan, options: ReplayOptions, control: PlaybackControl, *,
                 context: Context | None = None, log: Callable[[str], None] | None = None
                 ) -> None:
        try:
            super().__init__(NODE_NAME, context=context)
        except ParameterException as err:  # e.g. -p use_sim_time:=maybe
            msg = f'{NODE_NAME}: bad parameter value: {err}'
            raise ConfigError(msg) from err
        try:
            check_parameter_names(self)  # it declares none: any -p but rclpy's is unknown
        except BaseException:
            super().destroy_node()
            raise
        self._log = log or (lambda text: self.get_logger().info(text))
        self.control = control
        self._pubs: dict[str, Any] = {}
        try:
            for topic in plan.topics.values():
                cls = _message_class(topic.type_name, topic.name)
                self._pubs[topic.name] = self.create_publisher(cls, topic.name,
                                                               interfaces.qos_profile(topic.qos))
            self._clock_pub = None
            if options.clock_hz > 0:
                from rosgraph_msgs.msg import Clock

                self._clock_type = Clock
                self._clock_pub = self.create_publisher(
                    Clock, interfaces.CLOCK, interfaces.qos_profile(interfaces.CLOCK_QOS))
            from std_srvs.srv import Trigger

            for name, action in (('~/pause', control.pause), ('~/resume', control.resume),
                                 ('~/toggle_paused', control.toggle)):
                self.create_service(Trigger, name, self._service(name, action))
        except BaseException:
            super().destroy_node()
            raise

    def _service(self, name: str, action: Callable[[], Any]) -> Callable[[Any, Any], Any]:
        def handle(request: Any, response: Any) -> Any:
            action()
            state = 'paused' if self.control.paused else 'playing'
            self._log(f'{name[2:]} (service): {state}')
            response.success = True
            response.message = state
            return response
        return handle

    def _guarded(self, publisher: Any, msg: Any) -> None:
        try:
            publisher.publish(msg)
        except Exception:
            # A signal (SIGINT/SIGTERM) shut the context down under the player: that is a
            # stop, not a failure. Anything else is.
            if self.context.ok():
                raise
            self.control.stop()

    def publish(self, topic: str, data: bytes) -> None:
        self._guarded(self._pubs[topic], data)

    def publish_clock(self, bag_time_ns: int) -> None:
        if self._clock_pub is None:
            return
        msg = self._clock_type()
        msg.clock.sec, msg.clock.nanosec = divmod(bag_time_ns, 1_000_000_000)
        self._guarded(self._clock_pub, msg)

    def unmatched_topics(self) -> list[str]:
        """Topics without any matched subscription yet."""
        return sorted(t for t, p in self._pubs.items() if p.get_subscription_count() < 1)

    def wait_for_acks(self, timeout_s: float) -> bool:
        """Wait (in total up to ``timeout_s``) until reliable subscribers acknowledged all."""
        deadline = time.monotonic() + timeout_s
        ok = True
        for pub in self._pubs.values():
            if pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            left = max(deadline - time.monotonic(), 0.0)
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        return ok


def play(plan: ReplayPlan, options: ReplayOptions, *, context: Context | None = None,
         control: PlaybackControl | None = None, wait_for_subscribers_s: float = 0.0,
         max_loops: int | None = None,
         on_publish: Callable[[Played, int], None] | None = None,
         log: Callable[[str], None] | None = None) -> PlaybackStats:
    """Create the node in ``context`` (rclpy must be initialised), play the plan, clean up.

    The node's services are served by an executor in a background thread while the calling
    thread times and publishes. ``wait_for_subscribers_s`` > 0 first waits (at most that long)
    until every topic has a subscriber. Returns the stats; raises :class:`ReplayError` for a
    message type that is not installed or a bag found corrupt while playing.
    """
    control = (control if control is not None
               else PlaybackControl(paused=options.start_paused))
    say = log or print
    node = ReplayNode(plan, options, control, context=context, log=say)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def spin() -> None:
        try:
            executor.spin()
        except (ExternalShutdownException, ROSInterruptException):
            control.stop()

    thread = threading.Thread(target=spin, name='idrrl-replay-services', daemon=True)
    thread.start()
    try:
        if wait_for_subscribers_s > 0:
            deadline = time.monotonic() + wait_for_subscribers_s
            while node.unmatched_topics() and time.monotonic() < deadline:
                if control.stopped:
                    break
                control.wait(_POLL_S)
            if node.unmatched_topics():
                say(f'no subscriber after {wait_for_subscribers_s:g} s on: '
                    f'{", ".join(node.unmatched_topics())}; playing anyway')
        player = Player(plan, options, node.publish, publish_clock=node.publish_clock,
                        control=control, on_publish=on_publish)
        try:
            stats = player.run(max_loops)
        except KeyboardInterrupt:
            # Ctrl-C: what was published so far, as a stop through the control would report.
            stats = player.stats
            stats.interrupted = True
            say('interrupted')
            return stats
        # After a shutdown (SIGTERM, Ctrl-C) the publishers are gone: nothing to wait for.
        if rclpy.ok(context=context) and not node.wait_for_acks(ACK_TIMEOUT_S):
            say(f'not every reliable subscriber acknowledged within {ACK_TIMEOUT_S:g} s')
        return stats
    finally:
        control.stop()
        executor.shutdown(timeout_sec=1.0)
        thread.join(timeout=2.0)
        node.destroy_node()


def _read_commands(stream: IO[str], control: PlaybackControl, say: Callable[[str], None]
                   ) -> None:
    try:
        for line in stream:
            say(control.command(line))
            if control.stopped:
                return
    except (OSError, ValueError):  # stdin closed under us
        return


def _stdin_usable(stream: IO[str] | None) -> bool:
    """Reading a terminal from a background job would stop the process (SIGTTIN)."""
    if stream is None or stream.closed:
        return False
    try:
        fd = stream.fileno()
    except (OSError, ValueError):
        return False
    if not os.isatty(fd):
        return True
    try:
        return os.tcgetpgrp(fd) == os.getpgrp()
    except OSError:
        return False


# --- command line ---------------------------------------------------------------------------

_POSITIVE = bounded(float, 0, strict=True)
_SECONDS = bounded(float, 0, unit=' of seconds')
_POSITIVE_SECONDS = bounded(float, 0, strict=True, unit=' of seconds')


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description=('Play recorded bags back onto their topics (like ros2 bag play): each '
                     'topic with its recorded QoS, the serialized messages as recorded, timed '
                     'by their log times. ROS arguments go after --ros-args.'),
        epilog=('While playing: Enter toggles pause, or type pause / resume / quit; services '
                '~/pause, ~/resume, ~/toggle_paused (std_srvs/Trigger). Exit status 0 played '
                'or interrupted, 1 failed while playing, 2 bad input.'))
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='bag directory, .mcap/.db3 file, or recorder run directory '
                             '(index.json: its episodes in order); several play in sequence')
    parser.add_argument('-r', '--rate', type=_POSITIVE, default=1.0,
                        help='playback speed factor (default 1.0)')
    parser.add_argument('-l', '--loop', action='store_true', help='play again until stopped')
    parser.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                        help='play only these topics (each must be in a bag)')
    parser.add_argument('--start-offset', type=_SECONDS, default=0.0, metavar='S',
                        help='start this many seconds into the bags')
    parser.add_argument('--duration', type=_POSITIVE_SECONDS, default=None, metavar='S',
                        help='play this many seconds of the bags (default: to the end)')
    parser.add_argument('-p', '--start-paused', action='store_true',
                        help='start paused (resume: Enter on stdin or ~/resume)')
    parser.add_argument('--clock', type=_POSITIVE, nargs='?', const=DEFAULT_CLOCK_HZ,
                        default=0.0, metavar='HZ',
                        help='publish the bag time on /clock at HZ Hz of wall time '
                             f'(default {DEFAULT_CLOCK_HZ:g} when given without a value)')
    parser.add_argument('-d', '--delay', type=_SECONDS, default=0.0, metavar='S',
                        help='wait this many seconds before playing')
    parser.add_argument('--wait-for-subscribers', type=_SECONDS, default=0.0,
                        metavar='S', help='first wait up to S seconds until every topic has a '
                                          'subscriber')
    parser.add_argument('--disable-keyboard-controls', action='store_true',
                        help='do not read commands from stdin')
    return parser


def options_from_args(args: argparse.Namespace) -> ReplayOptions:
    return ReplayOptions(
        rate=args.rate, loop=args.loop, topics=tuple(args.topics),
        start_offset_ns=round(args.start_offset * 1e9),
        duration_ns=None if args.duration is None else max(round(args.duration * 1e9), 1),
        start_paused=args.start_paused, clock_hz=args.clock, delay_ns=round(args.delay * 1e9))


def describe_plan(plan: ReplayPlan, options: ReplayOptions) -> list[str]:
    bags = {seg.source.path for seg in plan.segments}
    lines = [f'playing {len(bags)} bag(s), {plan.duration_ns / 1e9:.3f} s of log time at rate '
             f'{options.rate:g}{" in a loop" if options.loop else ""}'
             f'{f", /clock at {options.clock_hz:g} Hz" if options.clock_hz else ""}:']
    for topic in plan.topics.values():
        lines.append(f'  {topic.name} ({topic.type_name}, {topic.message_count} msgs): '
                     f'{topic.qos.describe()}')
    return lines


def _first_line(err: BaseException) -> str:
    """rcl's message without its source location (``..., at /path/arguments.c:356``)."""
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text.split(', at /')[0]


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; ``argv`` excludes the program name (like argparse)."""
    full_argv = [sys.argv[0], *(sys.argv[1:] if argv is None else argv)]
    try:
        own_argv = remove_ros_args(full_argv)[1:]
    except Exception as err:  # malformed --ros-args: rclpy's RCLInvalidROSArgsError
        print(f'{PROG}: error: bad ROS arguments: {_first_line(err)}', file=sys.stderr)
        return EXIT_BAD_INPUT
    args = build_parser().parse_args(own_argv)

    def say(text: str) -> None:
        print(f'[{PROG}] {text}', flush=True)

    skipped: list[SkippedEpisode] = []
    try:
        options = options_from_args(args)
        plan = make_plan(open_bags(args.bags, skipped), options)
    except ReplayError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        for item in skipped:
            print(f'{PROG}: warning: {item.describe()}', file=sys.stderr, flush=True)
    for line in describe_plan(plan, options):
        say(line)
    control = PlaybackControl(paused=options.start_paused)
    if not args.disable_keyboard_controls and _stdin_usable(sys.stdin):
        threading.Thread(target=_read_commands, args=(sys.stdin, control, say),
                         name='idrrl-replay-stdin', daemon=True).start()
    if options.start_paused:
        say('paused: press Enter (or call ~/resume) to start')
    default_to_localhost()   # before rclpy.init: DDS stays on loopback unless asked
    try:
        rclpy.init(args=full_argv)
    except Exception as err:  # malformed --ros-args (rclpy's RCLInvalidROSArgsError, ...)
        print(f'{PROG}: error: bad ROS arguments: {_first_line(err)}', file=sys.stderr)
        return EXIT_BAD_INPUT
    stats: PlaybackStats | None = None
    try:
        stats = play(plan, options, control=control,
                     wait_for_subscribers_s=args.wait_for_subscribers, log=say)
    except KeyboardInterrupt:  # during the setup, before playing
        say('interrupted')
    except (ReplayError, ConfigError) as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as err:  # an rclpy failure while playing
        print(f'{PROG}: failed: {type(err).__name__}: {err}', file=sys.stderr)
        return EXIT_FAILED
    finally:
        rclpy.try_shutdown()
    if stats is not None:
        how = 'stopped' if stats.interrupted else 'done'
        say(f'{how}: {stats.messages} message(s) published'
            f'{f", {stats.loops} loop(s)" if options.loop else ""}'
            f'{f", {stats.clock_ticks} clock tick(s)" if options.clock_hz else ""}'
            f'{f", {len(skipped)} episode(s) skipped (see the warnings)" if skipped else ""}')
    return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
