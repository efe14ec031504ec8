""""Send to learner" saves first: a revision the learner has seen is durably in the file, so
after a crash the reopened run never sends other content under a revision already sent.

The crash is real: a reel window in a child process sends, edits on and is killed with
SIGKILL; the run is reopened here, edited and sent again; the learner side (the documented
LatestSnapshots receiver and the learner's LiveFeedback worker) must take the new content.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from idrrl_interfaces.annotations import (
    ANNOTATIONS_FILE,
    AnnotationSet,
    LatestSnapshots,
    dumps,
    load_annotations,
    loads,
)
from idrrl_learner.domains import make_env
from idrrl_learner.feedback import FeedbackConfig, FeedbackSourceError
from idrrl_learner.feedback_live import LiveFeedback

MS = 1_000_000
OpenWindow = Callable[..., Any]


class RecordingSender:
    """Stands for AnnotationSender: what was published, in order."""

    def __init__(self) -> None:
        self.sent: list[AnnotationSet] = []

    def publish(self, aset: AnnotationSet) -> None:
        self.sent.append(aset)

    def close(self) -> None:
        pass


# The child: a real window on the run; autosave debounced by an hour, so nothing but the
# first change and the send itself can have saved. Every published message is written (and
# fsynced) to a file first: it is what the learner received.
_CHILD = r"""
import os, sys
from pathlib import Path
from PySide6.QtWidgets import QApplication
from idrrl_interfaces.annotations import dumps
from reel_annotator.main_window import MainWindow

run_dir, wire = Path(sys.argv[1]), Path(sys.argv[2])

class WireSender:
    def publish(self, aset):
        with wire.open('a') as f:
            f.write(dumps(aset) + '\n')
            f.flush()
            os.fsync(f.fileno())
    def close(self):
        pass

app = QApplication([])
window = MainWindow(autosave_debounce_s=3600.0, sender_factory=WireSender)
done = []
window.loadFinished.connect(lambda ok, msg: done.append((ok, msg)))
window.open_path(run_dir)
while not done:
    app.processEvents()
assert done[0][0], done[0][1]
s = window.bag.start_ns
window.store.add(0, s + 10 * 10**6, s + 20 * 10**6, -1.0)   # saved at once (first change)
window.store.add(0, s + 30 * 10**6, s + 40 * 10**6, 1.0)    # pending (debounced)
assert window.send_to_learner(), window.last_error
window.store.add(0, s + 50 * 10**6, s + 60 * 10**6, 0.5)    # pending, never sent
print('sent', flush=True)
sys.stdin.readline()   # the parent kills us here
"""


def _source(run_id: str, episode: int) -> object:
    msg = f'no states for episode {episode} of run {run_id!r} in this test'
    raise FeedbackSourceError('unknown_episode', msg)


def test_a_kill_after_sending_never_makes_the_learner_drop_the_next_send(
        open_window: OpenWindow, run_dir: Path, tmp_path: Path) -> None:
    wire = tmp_path / 'wire.jsonl'
    env = dict(os.environ, QT_QPA_PLATFORM='offscreen')
    child = subprocess.Popen([sys.executable, '-c', _CHILD, str(run_dir), str(wire)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert child.stdout is not None
        line = child.stdout.readline()
        assert line.strip() == 'sent', f'the child reel failed: {line!r}'
    finally:
        child.send_signal(signal.SIGKILL)  # dies after publishing, with an edit unsaved
        child.wait(30)
    (first,) = [loads(t) for t in wire.read_text().splitlines()]
    assert len(first) == 2
    on_disk = load_annotations(run_dir / ANNOTATIONS_FILE)
    assert on_disk.revision >= first.revision  # what was sent had been saved
    assert on_disk == first

    # Reopen (the lock died with the child), change something, send again.
    sender = RecordingSender()
    window = open_window(run_dir, sender_factory=lambda: sender)
    assert window.session.read_only is None
    assert window.store.snapshot() == first
    bag = window.bag
    new = window.store.add(0, bag.start_ns + 70 * MS, bag.start_ns + 80 * MS, -0.1)
    assert window.send_to_learner()
    (second,) = sender.sent
    assert new.id in second.by_id() and second.revision > first.revision

    # The learner side got the first message before the crash, then the new one.
    latest = LatestSnapshots()
    assert latest.offer(first) and latest.offer(second)
    assert latest.get('run') == second
    spec = make_env('mc3d', max_episode_steps=50).spec  # type: ignore[attr-defined]
    live = LiveFeedback(spec, FeedbackConfig(variables='0', width=0.1), _source,
                        runs=['run'], log=lambda level, text: None)
    try:
        live.offer(dumps(first))
        live.offer(dumps(second))
        assert live.wait_idle(30.0)
        assert live.applied == 2 and live.drops['stale'] == 0
        ready = live.take_ready()
        assert ready is not None and ready.report.revision == second.revision
    finally:
        live.close()


def test_send_saves_first_and_sends_exactly_what_is_on_disk(
        open_window: OpenWindow, run_dir: Path) -> None:
    sender = RecordingSender()
    window = open_window(run_dir, sender_factory=lambda: sender, autosave_debounce_s=3600.0)
    bag = window.bag
    window.store.add(0, bag.start_ns + 10 * MS, bag.start_ns + 20 * MS, -1.0)
    window.store.add(0, bag.start_ns + 30 * MS, bag.start_ns + 40 * MS, 1.0)  # unsaved
    assert window.store.dirty
    assert window.send_to_learner()
    (sent,) = sender.sent
    assert load_annotations(run_dir / ANNOTATIONS_FILE) == sent == window.store.snapshot()
    assert not window.store.dirty
    assert window.save_label.text().startswith(f'saved rev {sent.revision}')
    mtime = (run_dir / ANNOTATIONS_FILE).stat().st_mtime_ns
    assert window.send_to_learner()  # nothing changed: the same snapshot, no rewrite
    assert sender.sent[1] == sent
    assert (run_dir / ANNOTATIONS_FILE).stat().st_mtime_ns == mtime


def test_when_the_save_fails_nothing_is_sent(open_window: OpenWindow, run_dir: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    sender = RecordingSender()
    window = open_window(run_dir, sender_factory=lambda: sender, autosave_debounce_s=3600.0)
    bag = window.bag
    window.store.add(0, bag.start_ns + 10 * MS, bag.start_ns + 20 * MS, -1.0)
    window.store.add(0, bag.start_ns + 30 * MS, bag.start_ns + 40 * MS, 1.0)

    def disk_full(path: Any, aset: Any) -> None:
        raise OSError(28, 'No space left on device')

    monkeypatch.setattr('reel_annotator.store.save_annotations', disk_full)
    assert not window.send_to_learner()
    assert sender.sent == []
    assert 'were not saved, so nothing was sent' in window.last_error
    assert 'No space left on device' in window.last_error
    monkeypatch.undo()
    assert window.send_to_learner()  # the disk is back
    assert sender.sent[0].revision == window.store.revision


def test_a_file_that_could_not_be_loaded_is_not_sent_over(open_window: OpenWindow,
                                                          run_dir: Path) -> None:
    path = run_dir / ANNOTATIONS_FILE
    path.write_text('{"broken')
    sender = RecordingSender()
    window = open_window(run_dir, sender_factory=lambda: sender)
    assert not window.send_to_learner()
    assert sender.sent == [] and 'was not loaded' in window.last_error
    assert path.read_text() == '{"broken'
