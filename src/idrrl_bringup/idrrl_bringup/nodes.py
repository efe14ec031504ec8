"""The three nodes of a bringup run, the readiness each waits for, the stop order; constants.

Start order (:data:`NODES`) and readiness. The order is decided by the readiness contract of
:mod:`idrrl_common.readiness`, not by the nodes' log text: each child gets its own
notification pipe (``IDRRL_NOTIFY_FD``) and reports the states it reaches on it. A
:class:`StartCondition` names a state of a node that must have been reported before the next
node starts:

* the recorder first; once it reports ``subscribed`` (its subscriptions exist), the simulator,
  which waits until they are matched before it publishes its first episode
  (``start_subscribers``, set by :func:`idrrl_bringup.plan.make_plan`);
* once the simulator reports ``publishing`` (its publishers exist) and the recorder
  ``receiving`` (it opened the first episode's bag: it has the simulator's states), the
  learner -- in lockstep nothing moves before the learner's first command, so the recorder
  misses nothing however long DDS discovery takes.

A node that reports ``stopping`` ends by itself (``shutdown_when_done``): at the end of the run
it is given ``FINISH_TIMEOUT_S`` to do so before it is signalled (:attr:`NodeSpec.finishing`).
"""

from __future__ import annotations

import signal
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from idrrl_common.readiness import PUBLISHING, RECEIVING, STOPPING, SUBSCRIBED
from idrrl_learner.errors import ConfigError

PROG = 'idrrl-bringup'
PACKAGE = 'idrrl_bringup'
# The packages of the nodes bringup starts (resolved like ros2 run; none of them is imported).
RECORDER_PACKAGE = 'idrrl_bags'
SIM_PACKAGE = 'arm_sim'
LEARNER_PACKAGE = 'idrrl_learner'
DEFAULT_PARAMS_NAME = 'bringup.yaml'
EXIT_OK = 0
EXIT_NODE_FAILED = 1
EXIT_CANNOT_START = 2

PARAMS_KEY = 'ros__parameters'
WILDCARD_SECTION = '/**'
DISCOVERY_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
DOMAIN_ENV = 'ROS_DOMAIN_ID'
# rmw accepts 0..232; Fast DDS's port formula keeps 0..101 clear of Linux's ephemeral ports.
MAX_DOMAIN_ID = 232
MAX_SAFE_DOMAIN_ID = 101

READY_TIMEOUT_S = 60.0
SIM_DONE_GRACE_S = 30.0
STOP_TIMEOUT_S = 20.0
TERM_TIMEOUT_S = 5.0
KILL_TIMEOUT_S = 5.0
# After a completed run with the simulator still up: time for in-flight messages to be recorded.
SETTLE_S = 1.0
# How long a node that announced its own shutdown may take before it is signalled (the
# simulator waits up to 2 s per publisher for its last messages to be acknowledged).
FINISH_TIMEOUT_S = 15.0
POLL_S = 0.1
# The reel annotator, resolved like ros2 run for the hint printed at the end.
REEL_PACKAGE = 'reel_annotator'
REEL_EXECUTABLE = 'reel'


class BringupError(ConfigError):
    """The run cannot start: bad options, parameters file, run directory or installation."""


class StartCondition(NamedTuple):
    """A readiness state (:data:`idrrl_common.readiness.STATES`) that ``node`` must have
    reported on its notification pipe; ``what`` says it in words for the messages."""

    node: str
    state: str
    what: str


@dataclass(frozen=True)
class NodeSpec:
    """One child: its node name (= params section), ``ros2 run`` package and executable, what
    must have been reported before it starts (``start_after``), and the state with which it
    announces that it ends by itself (``finishing``)."""

    name: str
    package: str
    executable: str
    start_after: tuple[StartCondition, ...] = ()
    finishing: StartCondition | None = None


RECORDER = 'recorder'
SIM = 'arm_sim'
LEARNER = 'learner'

# The recorder reports 'subscribed' once its subscriptions exist and 'receiving' when it opens
# a bag, i.e. once it receives the simulator's states; the simulator reports 'publishing' after
# creating its publishers, before its first state (which, with start_subscribers, waits until
# the recorder is matched).
RECORDER_SUBSCRIBED = StartCondition(RECORDER, SUBSCRIBED, 'subscribed to the topics')
SIM_PUBLISHING = StartCondition(SIM, PUBLISHING, 'publishing')
RECORDER_RECEIVING = StartCondition(RECORDER, RECEIVING,
                                    "recording the simulator's first episode")

# In start order. The simulator publishes its first episode only once the recorder is matched
# (start_subscribers, set by make_plan): DDS discovery between two processes can take a second
# or more on a loaded machine, and a recorder matched after the first publication got the
# transient-local start event at once but the volatile start state only from a re-publication
# seconds later, and gave up waiting for it (a spurious partial episode). The learner starts
# only once the recorder receives the simulator's states; in lockstep nothing moves before the
# learner's first command, so nothing is missed. (The learner, matched after the first
# publication, gets the first state from the sim's re-publication every lockstep_republish_s.)
# With shutdown_when_done both report 'stopping' when they end by themselves (the simulator
# when its max_episodes have ended; the learner at max_episodes, with eval.stop_when_balanced
# when every start balances, with eval.give_up_after when it gives up); a node that did is left
# to finish: a SIGINT during its exit, after rclpy's handlers are gone, would kill it mid-way.
SIM_FINISHING = StartCondition(SIM, STOPPING, 'shutting down')
LEARNER_FINISHING = StartCondition(LEARNER, STOPPING, 'shutting down')
NODES: tuple[NodeSpec, ...] = (
    NodeSpec(RECORDER, RECORDER_PACKAGE, 'recorder'),
    NodeSpec(SIM, SIM_PACKAGE, 'arm_sim', (RECORDER_SUBSCRIBED,), SIM_FINISHING),
    NodeSpec(LEARNER, LEARNER_PACKAGE, 'learner', (SIM_PUBLISHING, RECORDER_RECEIVING),
             LEARNER_FINISHING),
)
KNOWN_SECTIONS = tuple(n.name for n in NODES)
# The topics on which the simulator counts matched subscriptions for start_subscribers
# (arm_sim.node.START_TOPICS).
SIM_START_TOPICS = ('/joint_states', '/ball/odom', '/reward', '/episode/events')


def stop_groups(nodes: Sequence[NodeSpec] = NODES) -> list[tuple[str, ...]]:
    """Names in stopping order: every node but the recorder together, then the recorder."""
    others = tuple(n.name for n in reversed(nodes) if n.name != RECORDER)
    recorder = tuple(n.name for n in nodes if n.name == RECORDER)
    return [g for g in (others, recorder) if g]


class Escalation(NamedTuple):
    """One step of stopping a node: send ``signum``, then wait up to ``timeout_s``."""

    signum: int
    timeout_s: float


def escalation(stop_timeout_s: float = STOP_TIMEOUT_S) -> tuple[Escalation, ...]:
    """SIGINT (the nodes' clean shutdown), then SIGTERM, then SIGKILL."""
    return (Escalation(signal.SIGINT, stop_timeout_s), Escalation(signal.SIGTERM, TERM_TIMEOUT_S),
            Escalation(signal.SIGKILL, KILL_TIMEOUT_S))


ESCALATION = escalation()

