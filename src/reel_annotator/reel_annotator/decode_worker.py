"""A decoding thread for a view: the latest job only, results back to the GUI by a signal.

:class:`CoalescingWorker` is a plain Python thread with a one-job mailbox: :meth:`submit`
replaces the job waiting there (only the latest one matters: a playhead that jumped three
times wants the third window), and ``should_stop()``, which the job function polls, turns
true as soon as a newer job or :meth:`stop` arrives, so a superseded job ends early. The
thread never touches a widget. It hands each result to ``deliver`` -- for a view, the
``ready`` signal of a :class:`ResultBridge`, queued to the GUI thread -- under the worker's
lock and only while the worker is not stopped; :meth:`stop` takes that lock, marks the
worker stopped and drops ``deliver``. So once :meth:`stop` has returned, no result is
delivered any more and the thread holds no reference to a Qt object (it cannot be the one
that destroys one), even if it is still finishing a message: closing a view or a bag
mid-decode is safe.

The GUI side drops stale results itself (the generation counter of
:class:`~reel_annotator.state_fields.WindowRequest`): a result that was already queued when
a newer job was submitted still arrives.

Python's automatic garbage collection would run in whatever thread allocates -- this one,
which allocates a lot -- and collect the cyclic garbage of dropped views there, destroying
Qt objects outside the GUI thread; :func:`ensure_gui_thread_gc` makes the collection happen
only in the GUI thread (the main window's collector, one per process).
"""

from __future__ import annotations

import threading
import time
import weakref
from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, Signal, Slot

STOP_TIMEOUT_S = 2.0
# Between messages the thread gives the GIL away for a moment every SLICE_S of work, so that
# the GUI thread, which needs the GIL back after every call into Qt, waits at most about a
# slice instead of the interpreter's switch interval (5 ms) each time.
SLICE_S = 0.001
REST_S = 0.0002


def ensure_gui_thread_gc() -> None:
    """Collect cyclic garbage only in the GUI thread (call it from the GUI thread)."""
    from reel_annotator.gui_gc import collect_garbage_in_the_gui_thread

    collect_garbage_in_the_gui_thread()


class CoalescingWorker:
    """Runs ``work(job, should_stop)`` for the latest submitted job in its own thread.

    ``deliver(result)`` is called in the worker thread for every result that is not None
    (see the module docstring for when it is not called). ``work`` must poll
    ``should_stop()`` (it also paces the thread, see :data:`SLICE_S`).
    """

    def __init__(self, work: Callable[[Any, Callable[[], bool]], Any],
                 deliver: Callable[[Any], None], name: str = 'reel-decoder',
                 slice_s: float | None = None, rest_s: float | None = None) -> None:
        self._work = work
        self._deliver: Callable[[Any], None] | None = deliver
        self._cond = threading.Condition()
        self._job: Any = None
        self._has_job = False
        self._stopped = False
        self._busy = False
        self._slice_s = float(SLICE_S if slice_s is None else slice_s)
        self._rest_s = float(REST_S if rest_s is None else rest_s)
        self._slice_end = 0.0
        self.jobs_run = 0
        self.jobs_superseded = 0
        self.errors: list[str] = []
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    # -- GUI side ------------------------------------------------------------------------------

    def submit(self, job: Any) -> None:
        """Queue ``job``, replacing a job that has not started (and stopping a running one
        early, through ``should_stop``)."""
        with self._cond:
            if self._stopped:
                return
            self._job = job
            self._has_job = True
            self._cond.notify()

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """No more jobs or results; waits up to ``timeout_s`` for the thread to end
        (idempotent). Call it from the thread that owns what ``deliver`` reaches."""
        with self._cond:
            self._stopped = True
            self._deliver = None
            self._job = None
            self._has_job = False
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    @property
    def stopped(self) -> bool:
        return self._stopped

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    @property
    def busy(self) -> bool:
        """A job is waiting or running."""
        with self._cond:
            return self._has_job or self._busy

    @property
    def thread_ident(self) -> int | None:
        return self._thread.ident

    # -- worker side ---------------------------------------------------------------------------

    def _should_stop(self) -> bool:
        # Called between messages: pace the thread (see SLICE_S), then look for news.
        now = time.perf_counter()
        if now >= self._slice_end:
            time.sleep(self._rest_s)
            self._slice_end = time.perf_counter() + self._slice_s
        return self._stopped or self._has_job

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._has_job and not self._stopped:
                    self._cond.wait()
                if self._stopped:
                    return
                job, self._job, self._has_job = self._job, None, False
                self._busy = True
            try:
                self._slice_end = time.perf_counter() + self._slice_s
                result = self._work(job, self._should_stop)
            except Exception as err:  # never let the thread die silently: keep the reason
                result = None
                self.errors.append(f'{type(err).__name__}: {err}')
            del job
            with self._cond:
                self._busy = False
                self.jobs_run += 1
                if result is None or self._stopped:
                    self.jobs_superseded += result is None
                    continue
                if self._deliver is not None:
                    # Under the lock: stop() cannot drop the GUI's references in between.
                    self._deliver(result)
            del result


class ResultBridge(QObject):
    """Carries a worker's results to the GUI thread (create it in the GUI thread).

    The worker emits :attr:`ready` (a queued connection to the bridge's own slot, in the
    thread the bridge lives in), the slot calls ``handler(result)``; a bound method is held
    weakly (the view owns the bridge, not the other way round). :meth:`shutdown` stops the
    worker; it is also connected to the application's ``aboutToQuit``.
    """

    ready = Signal(object)

    def __init__(self, handler: Callable[[Any], None]) -> None:
        super().__init__()
        self._handler: Callable[[], Callable[[Any], None] | None] | None = (
            weakref.WeakMethod(handler) if hasattr(handler, '__self__')
            else (lambda: handler))
        self.worker: CoalescingWorker | None = None
        self.ready.connect(self._on_ready)
        from PySide6.QtCore import QCoreApplication

        app = QCoreApplication.instance()
        if app is not None:
            app.aboutToQuit.connect(self.shutdown)

    def start(self, work: Callable[[Any, Callable[[], bool]], Any],
              name: str = 'reel-decoder') -> CoalescingWorker:
        self.worker = CoalescingWorker(work, self.ready.emit, name)
        return self.worker

    @Slot(object)
    def _on_ready(self, result: Any) -> None:
        handler = self._handler() if self._handler is not None else None
        if handler is not None:
            handler(result)

    @Slot()
    def shutdown(self) -> None:
        """Stop the worker and forget the handler (idempotent)."""
        self._handler = None
        if self.worker is not None:
            self.worker.stop()
