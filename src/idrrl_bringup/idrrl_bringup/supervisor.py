"""The process supervisor of a bringup run: what exits mean (:class:`RunPolicy`, pure) and the
children's processes (:class:`Supervisor`).

Readiness (see :mod:`idrrl_bringup.nodes` for the order, :mod:`idrrl_common.readiness` for the
contract): each child gets a pipe of its own whose write end it inherits, named by
``IDRRL_NOTIFY_FD`` in its environment; the states it reports there are the only thing that
orders the start and the end. Its log text is printed, never parsed. A state that does not come
within ``--ready-timeout-s`` is not waited for longer (a warning); a node that exits during the
start is a failure. Every line a child writes (stdout and stderr) is printed on bringup's
stdout prefixed with ``[node]``. The children run in their own process groups, so a Ctrl-C in
the terminal reaches bringup only and each child gets exactly one SIGINT from it (a second
SIGINT during a node's shutdown could interrupt its bag or checkpoint writing); on Linux a child
also gets SIGTERM should bringup itself die.

The run and its end (:class:`RunPolicy`):

* the learner exiting 0 (``shutdown_when_done`` at ``max_episodes``) completes the run;
* the simulator exiting 0 (``shutdown_when_done`` at its ``max_episodes``) is expected; the
  learner then has ``--sim-done-grace-s`` to finish, else the run fails;
* any other exit -- a non-zero status, a signal, or the recorder ending at all -- is a failure
  naming the node;
* SIGINT / SIGTERM / SIGHUP to bringup interrupt the run.

Then the nodes still running are stopped in reverse start order, learner and simulator first,
the recorder last (so that it records everything they sent); a node that has reported
``stopping`` (it shuts down by itself: ``shutdown_when_done``) first gets ``FINISH_TIMEOUT_S``
to do so (a signal during its exit would kill it half-way); then SIGINT, after
``--stop-timeout-s`` SIGTERM, after 5 s more SIGKILL (:data:`~idrrl_bringup.nodes.ESCALATION`);
a further Ctrl-C skips the wait of the current step. The nodes close their bags and write their
checkpoint on SIGINT and exit 0; a node that exits otherwise while being stopped (or has to be
killed) is a failure too. After a completed run whose simulator is still up, bringup first
waits ``SETTLE_S`` so that messages in flight reach the recorder.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from idrrl_bringup.nodes import (
    EXIT_NODE_FAILED,
    EXIT_OK,
    FINISH_TIMEOUT_S,
    LEARNER,
    NODES,
    POLL_S,
    READY_TIMEOUT_S,
    RECORDER,
    SETTLE_S,
    SIM,
    SIM_DONE_GRACE_S,
    STOP_TIMEOUT_S,
    NodeSpec,
    StartCondition,
    escalation,
    stop_groups,
)
from idrrl_bringup.plan import RunPlan
from idrrl_common.readiness import NOTIFY_ENV, STATES


def describe_exit(returncode: int) -> str:
    if returncode >= 0:
        return f'exit status {returncode}'
    try:
        return f'signal {signal.Signals(-returncode).name}'
    except ValueError:
        return f'signal {-returncode}'


@dataclass
class RunPolicy:
    """Decides, from the children's exits, when the run ends and whether it failed.

    Feed it :meth:`exited`, :meth:`interrupted`, :meth:`signalled` and :meth:`tick` with the
    current (monotonic) time; read :attr:`stopping`, :attr:`complete`, :attr:`failures` and
    :attr:`exit_code`. No processes, no clocks of its own.
    """

    sim_done_grace_s: float = SIM_DONE_GRACE_S
    complete: bool = False
    interrupted_by: int | None = None
    stopping: bool = False
    stop_reason: str = ''
    failures: list[str] = field(default_factory=list)
    exits: dict[str, int] = field(default_factory=dict)
    sent: dict[str, int] = field(default_factory=dict)
    sim_done_at: float | None = None

    def _stop(self, reason: str) -> None:
        if not self.stopping:
            self.stopping = True
            self.stop_reason = reason

    def fail(self, text: str) -> None:
        """Record a failure and stop the run."""
        self.failures.append(text)
        self._stop(f'{text}; stopping the others')

    def signalled(self, name: str, signum: int) -> None:
        """Bringup sent ``signum`` to ``name`` (so its exit is part of stopping)."""
        self.sent[name] = signum

    def exited(self, name: str, returncode: int, now: float) -> None:
        self.exits[name] = returncode
        how = describe_exit(returncode)
        if name in self.sent:
            if returncode != 0:
                by = signal.Signals(self.sent[name]).name
                self.fail(f'{name} did not stop cleanly after {by} ({how})')
            return
        if self.stopping:
            # Exited on its own while the others are being stopped: fine only if cleanly.
            if returncode != 0:
                self.fail(f'{name} exited unexpectedly ({how})')
            return
        if name == LEARNER and returncode == 0:
            self.complete = True
            self._stop('the learner finished (max_episodes reached)')
        elif name == SIM and returncode == 0:
            self.sim_done_at = now  # its max_episodes ended; the learner should follow
        elif name == RECORDER:
            self.fail(f'{name} stopped during the run ({how}); the recording is incomplete')
        else:
            self.fail(f'{name} exited unexpectedly ({how})')

    def interrupted(self, signum: int) -> None:
        if self.interrupted_by is None:
            self.interrupted_by = signum
        self._stop(f'interrupted by {signal.Signals(signum).name}')

    def tick(self, now: float) -> None:
        if (not self.stopping and self.sim_done_at is not None
                and now - self.sim_done_at >= self.sim_done_grace_s):
            self.fail(f'the learner did not finish within {self.sim_done_grace_s:g} s after '
                       f'{SIM} ended (does learner.max_episodes exceed arm_sim.max_episodes? '
                       'use --episodes N)')

    def needs_settle(self) -> bool:
        """A completed run whose simulator is still up: let in-flight messages be recorded."""
        return self.complete and SIM not in self.exits and not self.failures

    @property
    def exit_code(self) -> int:
        return EXIT_NODE_FAILED if self.failures else EXIT_OK


def _parent_death_signal() -> Callable[[], None] | None:
    """A preexec function asking Linux to SIGTERM the child if bringup dies (else None)."""
    if not sys.platform.startswith('linux'):
        return None
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1

    def preexec() -> None:  # runs in the child between fork and exec: keep it tiny
        prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)

    return preexec


class _Child:
    def __init__(self, spec: NodeSpec, proc: subprocess.Popen[bytes],
                 notify_fd: int | None = None) -> None:
        self.spec = spec
        self.proc = proc
        self.buffer = b''
        self.returncode: int | None = None
        self.open = True
        # The read end of the child's notification pipe (idrrl_common.readiness) and what it
        # has reported there.
        self.notify_fd = notify_fd
        self.notify_buffer = b''
        self.states: set[str] = set()

    @property
    def name(self) -> str:
        return self.spec.name


class Supervisor:
    """Runs a :class:`RunPlan`: starts, watches, stops the children; prints their output.

    Single-threaded: the children's merged stdout/stderr pipes and their notification pipes
    are read with a selector in the same loop that polls the processes, so no thread exists
    when a child is forked.
    """

    def __init__(self, plan: RunPlan, executables: Mapping[str, Path], env: Mapping[str, str],
                 *, nodes: Sequence[NodeSpec] = NODES, out: TextIO | None = None,
                 err: TextIO | None = None, ready_timeout_s: float = READY_TIMEOUT_S,
                 stop_timeout_s: float = STOP_TIMEOUT_S,
                 sim_done_grace_s: float = SIM_DONE_GRACE_S) -> None:
        self.plan = plan
        self.executables = executables
        self.env = dict(env)
        self.nodes = tuple(nodes)
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.ready_timeout_s = ready_timeout_s
        self.escalation = escalation(stop_timeout_s)
        self.policy = RunPolicy(sim_done_grace_s=sim_done_grace_s)
        self.children: dict[str, _Child] = {}
        self.seen: set[StartCondition] = set()
        self._conditions = [c for n in self.nodes
                            for c in (*n.start_after, *([n.finishing] if n.finishing else []))]
        self._selector = selectors.DefaultSelector()
        self._signals: list[int] = []
        self._preexec = _parent_death_signal()

    # output

    def say(self, text: str, *, error: bool = False) -> None:
        stream = self.err if error else self.out
        with contextlib.suppress(BrokenPipeError, ValueError):
            print(f'[bringup] {text}', file=stream, flush=True)

    def _emit(self, child: _Child, raw: bytes) -> None:
        """Print a line of the child's output (never parsed: readiness is :meth:`_notice`)."""
        line = raw.decode('utf-8', 'replace').rstrip('\r')
        with contextlib.suppress(BrokenPipeError, ValueError):
            self.out.write(f'[{child.name}] {line}\n')
            self.out.flush()

    def _notice(self, child: _Child, raw: bytes) -> None:
        """A line of the child's notification pipe: a state it has reached."""
        state = raw.decode('ascii', 'replace').strip()
        if state not in STATES:
            return  # outside the contract: not a state of any condition
        child.states.add(state)
        for cond in self._conditions:
            if cond.node == child.name and cond.state == state:
                self.seen.add(cond)

    def _pump(self, timeout_s: float) -> None:
        """Print what the children wrote, waiting up to ``timeout_s`` for something."""
        if not self._selector.get_map():
            time.sleep(timeout_s)
            return
        for key, _ in self._selector.select(timeout_s):
            child, notices = key.data
            try:
                data = os.read(key.fd, 65536)
            except BlockingIOError:
                continue
            except OSError:
                data = b''
            if notices:
                self._read_notices(child, key.fd, data)
                continue
            if not data:
                self._selector.unregister(key.fd)
                child.open = False
                if child.buffer:
                    self._emit(child, child.buffer)
                    child.buffer = b''
                continue
            *lines, child.buffer = (child.buffer + data).split(b'\n')
            for line in lines:
                self._emit(child, line)

    def _read_notices(self, child: _Child, fd: int, data: bytes) -> None:
        if not data:  # the child (every holder of the write end) has closed it
            self._selector.unregister(fd)
            os.close(fd)
            child.notify_fd = None
            if child.notify_buffer:
                self._notice(child, child.notify_buffer)
                child.notify_buffer = b''
            return
        *lines, child.notify_buffer = (child.notify_buffer + data).split(b'\n')
        for line in lines:
            self._notice(child, line)

    # signals

    def _on_signal(self, signum: int, frame: Any) -> None:
        self._signals.append(signum)

    @contextlib.contextmanager
    def _signal_handlers(self) -> Iterator[None]:
        wanted = [signal.SIGINT, signal.SIGTERM]
        if hasattr(signal, 'SIGHUP'):
            wanted.append(signal.SIGHUP)
        previous = {s: signal.signal(s, self._on_signal) for s in wanted}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def _take_signals(self) -> list[int]:
        taken, self._signals[:] = list(self._signals), []
        return taken

    # processes

    def _start(self, spec: NodeSpec) -> _Child:
        argv = self.plan.command(spec, self.executables[spec.name])
        self.say(f'starting {spec.name}: {shlex.join(argv)}')
        # The child's notification pipe (idrrl_common.readiness): it inherits the write end
        # under the same number, named by IDRRL_NOTIFY_FD; bringup keeps the read end only.
        notify_r, notify_w = os.pipe()
        try:
            proc = subprocess.Popen(
                argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, env={**self.env, NOTIFY_ENV: str(notify_w)},
                pass_fds=(notify_w,), process_group=0, preexec_fn=self._preexec)
        except BaseException:
            os.close(notify_r)
            raise
        finally:
            os.close(notify_w)
        child = _Child(spec, proc, notify_r)
        assert proc.stdout is not None
        os.set_blocking(proc.stdout.fileno(), False)
        os.set_blocking(notify_r, False)
        self._selector.register(proc.stdout.fileno(), selectors.EVENT_READ, (child, False))
        self._selector.register(notify_r, selectors.EVENT_READ, (child, True))
        self.children[spec.name] = child
        return child

    def _reap(self, now: float) -> None:
        for child in self.children.values():
            if child.returncode is None and child.proc.poll() is not None:
                child.returncode = child.proc.returncode
                self.policy.exited(child.name, child.returncode, now)
                level = child.returncode != 0
                self.say(f'{child.name} exited ({describe_exit(child.returncode)})', error=level)

    def _alive(self, names: Sequence[str]) -> list[_Child]:
        return [self.children[n] for n in names
                if n in self.children and self.children[n].returncode is None]

    def _watch(self, until: Callable[[], bool], timeout_s: float | None = None,
               *, hurry: bool = False) -> bool:
        """Pump and reap until ``until()`` or the timeout; True if ``until()`` became true.

        Signals interrupt the run (policy) and, with ``hurry``, end the wait early.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            self._reap(now)
            for signum in self._take_signals():
                if self.policy.stopping and hurry:
                    self.say(f'{signal.Signals(signum).name} again: not waiting any longer')
                    return until()
                self.policy.interrupted(signum)
            self.policy.tick(now)
            if until():
                return True
            if deadline is not None and now >= deadline:
                return False
            self._pump(POLL_S if deadline is None else max(0.0, min(POLL_S, deadline - now)))

    def _start_all(self) -> None:
        for spec in self.nodes:
            for cond in spec.start_after:
                if self.policy.stopping:
                    return
                source = self.children.get(cond.node)

                def reported(c: StartCondition = cond, src: _Child | None = source) -> bool:
                    return (c in self.seen or self.policy.stopping
                            or (src is not None and src.returncode is not None))

                ok = self._watch(reported, self.ready_timeout_s)
                # An exit meanwhile is the policy's business (a failure, or the sim's end).
                if not ok:
                    self.say(f'warning: {cond.node} did not report {cond.what} within '
                             f'{self.ready_timeout_s:g} s; starting {spec.name} anyway',
                             error=True)
            if self.policy.stopping:
                return
            try:
                self._start(spec)
            except OSError as err:  # e.g. a broken shebang of the installed script
                self.policy.fail(f'cannot start {spec.name}: {err}')
                return

    def _stop_all(self) -> None:
        if self.policy.needs_settle():
            self._watch(lambda: SIM in self.policy.exits or bool(self.policy.failures), SETTLE_S)
        for group in stop_groups(self.nodes):
            finishing = [c for c in self._alive(group)
                         if c.spec.finishing is not None and c.spec.finishing in self.seen]
            if finishing:
                names = ', '.join(c.name for c in finishing)
                self.say(f'waiting for {names} to finish shutting down')

                def finished(f: list[_Child] = finishing) -> bool:
                    return all(c.returncode is not None for c in f)

                self._watch(finished, FINISH_TIMEOUT_S, hurry=True)
            for step in self.escalation:
                alive = self._alive(group)
                if not alive:
                    break
                for child in alive:
                    with contextlib.suppress(ProcessLookupError):
                        child.proc.send_signal(step.signum)
                    self.policy.signalled(child.name, step.signum)
                names = ', '.join(c.name for c in alive)
                self.say(f'sent {signal.Signals(step.signum).name} to {names}')

                def stopped(g: tuple[str, ...] = group) -> bool:
                    return not self._alive(g)

                self._watch(stopped, step.timeout_s, hurry=True)
        # The last output of the children (their pipes close when they exit).
        self._watch(lambda: not self._selector.get_map(), 2.0, hurry=True)
        for child in self.children.values():
            if child.proc.stdout is not None:
                child.proc.stdout.close()
            if child.notify_fd is not None:
                os.close(child.notify_fd)
                child.notify_fd = None
        self._selector.close()

    def run(self) -> int:
        """Run to the end; the exit status (see the module docstring)."""
        with self._signal_handlers():
            try:
                self._start_all()
                self._watch(lambda: self.policy.stopping)
            except BaseException:
                self.policy.fail('bringup itself failed')
                raise
            finally:
                self.say(f'stopping: {self.policy.stop_reason or "bringup ended"}')
                self._stop_all()
        return self.policy.exit_code

