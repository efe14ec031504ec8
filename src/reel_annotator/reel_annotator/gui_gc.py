"""Python's cyclic garbage collection in the GUI thread only (one collector per process)."""

from __future__ import annotations

from typing import Any

_GUI_GC: Any = None


def collect_garbage_in_the_gui_thread() -> None:
    """Run Python's cyclic garbage collection only in the GUI thread, from a 1 s timer.

    Automatic collection runs in whichever thread happens to allocate, e.g. the bag loader's
    worker or a state plot's decoder: the widgets of views the window replaced (and of closed
    windows) are then destroyed in that thread while the GUI thread paints, which hangs the
    process (measured: about 2 of 5 runs of test_bad_paths_give_an_error_dialog, both threads
    stuck, the worker in its YAML parse). pyqtgraph's GarbageCollector disables automatic
    collection and collects on a QTimer in the GUI thread; call this from the GUI thread.
    """
    global _GUI_GC  # one collector per process
    if _GUI_GC is None:
        from pyqtgraph.util.garbage_collector import GarbageCollector

        _GUI_GC = GarbageCollector(interval=1.0)
