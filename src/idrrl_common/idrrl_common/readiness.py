r"""Readiness notifications: how a node tells the process that started it what it has reached.

The contract between a supervisor (``idrrl-bringup``, :mod:`idrrl_bringup.supervisor`) and the
nodes it starts, in the manner of systemd's ``sd_notify`` (``READY=1``, ``STOPPING=1``):

* The supervisor gives each child its own pipe: the write end is inherited by the child, and
  its descriptor number is in the child's environment as :data:`NOTIFY_ENV`
  (``IDRRL_NOTIFY_FD``). Nothing else is written to that pipe.
* A node reports that it has reached a state by writing the line ``STATE\n`` (ASCII), STATE
  one of :data:`STATES`, with :func:`notify`. Each state is written at most once per process
  (the states are milestones, not events: reached once, they stay reached).
* A node started without the variable (``ros2 run``, ``ros2 launch``, a test, a shell) is
  unaffected: :func:`notify` does nothing. Nor does it when the descriptor is not a pipe (a
  variable inherited from elsewhere: the number may name an unrelated file) or the
  supervisor has gone: a notification never raises and never changes what the node does.

The states, and where the nodes report them:

:data:`SUBSCRIBED`
    The node's subscriptions exist. The recorder (``idrrl_bags.recorder_node``), once it has
    subscribed to the topics it records (with the log line ``recording N topic(s) into DIR``).
:data:`PUBLISHING`
    The node's publishers exist. The simulator (``arm_sim.node``), after creating its
    publishers and its command subscription, before its first episode (with its settings line
    ``...; commands on TOPIC ...``).
:data:`RECEIVING`
    The node receives what it waits for. The recorder, when it opens an episode bag, i.e. it
    has received the simulator's start of an episode (``episode K (sim episode E) -> DIR``).
:data:`STOPPING`
    The node ends by itself (``shutdown_when_done``): it must not be signalled while it
    finishes (a SIGINT during its exit, after rclpy's handlers are gone, would kill it
    half-way). The simulator when its ``max_episodes`` have ended, the learner when it has
    reached ``max_episodes`` or ended training (``eval.stop_when_balanced``,
    ``eval.give_up_after``).

Why a pipe and not a ROS topic, service or the ROS graph: the supervisor forks the nodes with a
``preexec_fn`` (the parent-death signal), which Python documents as unsafe in a process with
threads, and an rclpy context starts DDS threads; a DDS participant in the supervisor would also
be one more endpoint in the graph whose matched-subscriber counts the nodes wait for
(``start_subscribers``, ``command_subscribers``); and ``STOPPING`` must reach the supervisor
even as the node tears its DDS participant down, when a transient-local sample vanishes with
its writer. A pipe is ordered, local, reliable to the last byte written before exit, and needs
no discovery.
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Mapping

NOTIFY_ENV = 'IDRRL_NOTIFY_FD'

SUBSCRIBED = 'subscribed'
PUBLISHING = 'publishing'
RECEIVING = 'receiving'
STOPPING = 'stopping'
STATES = (SUBSCRIBED, PUBLISHING, RECEIVING, STOPPING)

_sent: set[str] = set()


def notify_fd(environ: Mapping[str, str] | None = None) -> int | None:
    """The notification descriptor from :data:`NOTIFY_ENV` if it names an open pipe, else None."""
    text = (os.environ if environ is None else environ).get(NOTIFY_ENV, '').strip()
    if not text.isdigit():
        return None
    fd = int(text)
    try:
        mode = os.fstat(fd).st_mode
    except OSError:
        return None
    return fd if stat.S_ISFIFO(mode) else None


def notify(state: str) -> bool:
    """Report ``state`` (one of :data:`STATES`) to the supervisor, once; True if written now.

    Does nothing (False) without a supervisor, for a state already reported, or when the
    write fails. Raises ValueError only for a state outside the contract (a programming error).
    """
    if state not in STATES:
        msg = f'unknown readiness state {state!r}; expected one of {", ".join(STATES)}'
        raise ValueError(msg)
    if state in _sent:
        return False
    fd = notify_fd()
    if fd is None:
        return False
    _sent.add(state)
    with contextlib.suppress(OSError):  # the supervisor has gone (EPIPE), or anything else
        return os.write(fd, f'{state}\n'.encode('ascii')) > 0
    return False
