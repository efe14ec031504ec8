"""Live human feedback for an online learner: annotation snapshots in, a frozen H out.

Pure (no rclpy, no Qt): the learner node feeds it the ``data`` of each ``/reward_annotations``
message (and the annotation files of its runs at start) and polls :meth:`LiveFeedback.take_ready`
at the top of each control step.

Off the control path. Parsing a snapshot and reading the bags of its episodes (the slow
part: :class:`~idrrl_learner.feedback_bags.BagEpisodeSource`) happen in one worker thread,
which owns the :class:`~idrrl_learner.feedback.HumanFeedback`. When a snapshot changed the
feedback, the worker takes a :meth:`~idrrl_learner.feedback.HumanFeedback.snapshot` (H's table
copied) and publishes it in one reference assignment; the control thread takes it at its next
step and swaps it in (:class:`Ready`), so a step never sees half a rebuild and never waits for
a bag.

What is counted (:attr:`LiveFeedback.drops`, one warning per reason at most every
``warn_period_s``): ``malformed`` (not a valid annotation document or file), ``other_run`` (a
snapshot of a run this learner does not take feedback from), ``stale`` (a revision not newer
than the one held; counted without a warning: the file and the topic, or a re-send, deliver
the same revision). Annotations that cannot be used are counted by
:class:`~idrrl_learner.feedback.HumanFeedback` per reason (:meth:`LiveFeedback.rejected`).
Nothing raises out of the worker.
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from idrrl_interfaces.annotations import (
    ANNOTATIONS_FILE,
    AnnotationError,
    AnnotationSet,
    load_annotations,
    loads,
)
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.feedback import (
    ApplyReport,
    FeedbackConfig,
    HumanFeedback,
    StateSource,
)

Log = Callable[[str, str], None]
"""``log(level, text)`` with level ``'info'`` or ``'warning'``."""

MAX_REJECTION_LINES = 3


class Ready(NamedTuple):
    """A new H, ready for the control thread.

    ``arrival_ns`` is when the snapshot (or the start-up file request) was offered and
    ``ready_ns`` when the worker had read its bags and rebuilt H (both ``clock_ns`` time).
    """

    feedback: HumanFeedback
    report: ApplyReport
    arrival_ns: int
    ready_ns: int
    annotations: int
    samples: int
    rejected: Counter[str]


class LiveFeedback:
    """The worker that turns snapshots into a frozen H; see the module docstring.

    Args:
        spec: The domain of the learner.
        config: How annotations become H.
        source: ``source(run_id, episode)`` -> the episode's states (reads bags).
        runs: Run ids whose annotations count.
        log: Where log lines go (called from the worker thread).
        clock_ns: Monotonic clock for the latency figures.
        warn_period_s: Shortest time between two warnings of one drop reason.
    """

    def __init__(self, spec: DomainSpec, config: FeedbackConfig, source: StateSource, *,
                 runs: Sequence[str], log: Log,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 warn_period_s: float = 5.0) -> None:
        self.feedback = HumanFeedback(spec, config, source)
        self.config = config
        self.runs = tuple(runs)
        self._log = log
        self._clock_ns = clock_ns
        self.warn_period_s = float(warn_period_s)
        self.drops: Counter[str] = Counter()
        self.applied = 0
        self._last_warn: dict[str, float] = {}
        self._ready: Ready | None = None
        self._lock = threading.Lock()
        self._queue: queue.Queue[tuple[str, Any, int] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name='feedback-worker', daemon=True)
        self._thread.start()

    # --- feeding (any thread) ---------------------------------------------------------------

    def offer(self, text: Any, arrival_ns: int | None = None) -> None:
        """Queue the JSON text of one snapshot (a ``/reward_annotations`` message's data)."""
        self._queue.put(('text', text, self._clock_ns() if arrival_ns is None else arrival_ns))

    def offer_file(self, path: str | Path) -> None:
        """Queue an annotation file (read in the worker); a missing file is only logged."""
        self._queue.put(('file', Path(path), self._clock_ns()))

    def load_run_files(self, bags_root: str | Path) -> None:
        """Queue ``<bags_root>/<run>/annotations.json`` of every run of :attr:`runs`."""
        for run in self.runs:
            self.offer_file(Path(bags_root) / run / ANNOTATIONS_FILE)

    # --- the control thread -------------------------------------------------------------------

    @property
    def has_ready(self) -> bool:
        """A new H waits to be taken (one attribute read: the per-step check)."""
        return self._ready is not None

    def take_ready(self) -> Ready | None:
        """The newest H made since the last call, or None (cheap: for every control step)."""
        if self._ready is None:
            return None
        with self._lock:
            ready, self._ready = self._ready, None
        return ready

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until every queued item is processed (tests, benches); False on timeout."""
        deadline = time.monotonic() + timeout_s
        while self._queue.unfinished_tasks:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the worker (a bag read in progress is finished first, up to ``timeout_s``)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join(timeout_s)

    # --- what is held (a consistent view is in each Ready) -------------------------------------

    def rejected(self) -> Counter[str]:
        return Counter(self.feedback.rejected_counts(0))

    # --- the worker ---------------------------------------------------------------------------

    def _drop(self, reason: str, detail: str) -> None:
        self.drops[reason] += 1
        now = time.monotonic()
        if now - self._last_warn.get(reason, -math.inf) >= self.warn_period_s:
            self._last_warn[reason] = now
            self._log('warning', f'feedback: dropped a snapshot, {reason}: {detail} '
                      f'({self.drops[reason]} so far; next warning for {reason!r} in '
                      f'{self.warn_period_s:g} s at the earliest)')

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                self._handle(*item)
            except Exception as err:  # the worker must outlive any snapshot
                self.drops['internal_error'] += 1
                with contextlib.suppress(Exception):  # even a failing log callable
                    self._log('warning', f'feedback: snapshot dropped, internal_error: '
                              f'{type(err).__name__}: {err}')
            finally:
                self._queue.task_done()

    def _parse(self, kind: str, payload: Any) -> AnnotationSet | None:
        if kind == 'file':
            path: Path = payload
            if not path.exists():
                self._log('info', f'feedback: no annotation file {path} (yet)')
                return None
            try:
                return load_annotations(path)
            except AnnotationError as err:
                self._drop('malformed', str(err))
                return None
        if not isinstance(payload, str | bytes):
            self._drop('malformed', f'expected JSON text, got {type(payload).__name__}')
            return None
        try:
            return loads(payload)
        except AnnotationError as err:
            self._drop('malformed', str(err))
            return None

    def _handle(self, kind: str, payload: Any, arrival_ns: int) -> None:
        aset = self._parse(kind, payload)
        if aset is None:
            return
        if aset.run_id not in self.runs:
            self._drop('other_run', f'run {aset.run_id!r} is not one of {list(self.runs)}')
            return
        fb = self.feedback
        report = fb.apply(aset)
        if report.status == 'stale':
            # Expected, not a warning: the file and the topic (or a re-send) deliver the same
            # revision. Counted only.
            self.drops['stale'] += 1
            return
        if report.status != 'applied':
            self._drop('malformed', report.summary())
            return
        snap = fb.snapshot()
        ready = Ready(snap, report, arrival_ns, self._clock_ns(), fb.annotations_held(0),
                      fb.samples_held(0), fb.rejected_counts(0))
        with self._lock:
            self._ready = ready
        self.applied += 1
        origin = f'file {payload}' if kind == 'file' else 'topic'
        self._log('info', f'feedback ({origin}): ' + report.summary())
        for rej in report.rejections[:MAX_REJECTION_LINES]:
            self._log('warning', f'feedback: rejected annotation {rej.annotation_id} '
                      f'({rej.reason}): {rej.message}')
        extra = len(report.rejections) - MAX_REJECTION_LINES
        if extra > 0:
            self._log('warning', f'feedback: {extra} more rejected annotation(s) of revision '
                      f'{report.revision} not shown')
