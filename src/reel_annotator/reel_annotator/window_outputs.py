"""Where the window's annotations and playback go besides the file: the learner (topic), an
export bag, and topics republished during playback.

:class:`OutputChannels` owns the lazily created :class:`~reel_annotator.sender.AnnotationSender`
(it stays up after a send, so a learner started later still gets the transient-local
snapshot) and the current :class:`~reel_annotator.ros_publish.PlaybackPublisher`. Its methods
raise on failure; the window reports the error and keeps running. rclpy is imported only when
a channel is first used.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QVBoxLayout,
    QWidget,
)


class OutputChannels:
    """The sender and the playback publisher of one window (factories are test hooks)."""

    def __init__(self, sender_factory: Callable[[], Any] | None = None,
                 publisher_factory: Callable[[Any, Sequence[str]], Any] | None = None) -> None:
        self._sender_factory = sender_factory
        self._publisher_factory = publisher_factory
        self.sender: Any = None
        self.publisher: Any = None

    def send(self, aset: Any) -> None:
        """Publish a snapshot on /reward_annotations (creating the sender on first use)."""
        if self.sender is None:
            if self._sender_factory is not None:
                self.sender = self._sender_factory()
            else:
                from reel_annotator.sender import AnnotationSender

                self.sender = AnnotationSender()
        self.sender.publish(aset)

    @staticmethod
    def export(aset: Any, out_dir: str | os.PathLike[str]) -> None:
        """Write the snapshot into a new bag at ``out_dir`` (never overwrites)."""
        from reel_annotator.sender import export_annotation_bag

        export_annotation_bag(aset, out_dir)

    def start_publishing(self, bag: Any, topics: Sequence[str], t_ns: int) -> Any:
        """Publish ``topics`` of ``bag`` from now on, starting with the state at ``t_ns``."""
        self.stop_publishing()
        if self._publisher_factory is not None:
            self.publisher = self._publisher_factory(bag, list(topics))
        else:
            from reel_annotator.ros_publish import PlaybackPublisher

            self.publisher = PlaybackPublisher(bag, list(topics))
        self.publisher.advance(t_ns)
        return self.publisher

    def advance(self, t_ns: int) -> None:
        if self.publisher is not None:
            self.publisher.advance(t_ns)

    def stop_publishing(self) -> None:
        if self.publisher is not None:
            publisher, self.publisher = self.publisher, None
            publisher.close()

    def close(self) -> list[str]:
        """Stop publishing and close the sender; returns the errors met (closing goes on)."""
        errors = []
        for what, close in (('publisher', self.stop_publishing), ('sender', self._close_sender)):
            try:
                close()
            except Exception as err:  # closing must finish whatever rclpy says
                errors.append(f'closing the {what}: {type(err).__name__}: {err}')
        return errors

    def _close_sender(self) -> None:
        if self.sender is not None:
            sender, self.sender = self.sender, None
            sender.close()


def choose_topics(parent: QWidget, bag: Any) -> list[str]:
    """Ask which topics of ``bag`` to publish during playback (all checked at first)."""
    dialog = QDialog(parent)
    dialog.setWindowTitle('Publish during playback')
    layout = QVBoxLayout(dialog)
    layout.addWidget(QLabel('Topics to publish (with their recorded QoS); /clock is '
                            'published too:'))
    listing = QListWidget()
    for name, track in bag.tracks.items():
        item = QListWidgetItem(f'{name}  ({track.type_name})')
        item.setData(Qt.ItemDataRole.UserRole, name)
        item.setCheckState(Qt.CheckState.Checked)
        listing.addItem(item)
    layout.addWidget(listing)
    buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Ok
                               | QDialogButtonBox.StandardButton.Cancel)
    buttons.accepted.connect(dialog.accept)
    buttons.rejected.connect(dialog.reject)
    layout.addWidget(buttons)
    if dialog.exec() != QDialog.DialogCode.Accepted:
        return []
    return [listing.item(i).data(Qt.ItemDataRole.UserRole) for i in range(listing.count())
            if listing.item(i).checkState() == Qt.CheckState.Checked]
