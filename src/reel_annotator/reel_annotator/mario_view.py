"""The reel's view of a Mario episode: the screen nearest the playhead and the feature state.

Accepts bags with ``/mario/frame`` (sensor_msgs/CompressedImage, PNG or any format Qt reads,
or a raw sensor_msgs/Image in ``rgb8``, ``bgr8`` or ``mono8``) or ``/mario/state``
(std_msgs/Float64MultiArray, the 10 features); written by
:func:`idrrl_learner.domains.mario.bags.write_mario_episode`, topics in
:mod:`idrrl_interfaces.mario`. Shows

* the recorded screen nearest the playhead (frames are kept at a reduced rate, every 4th
  step by default: the nearest is at most half that away), scaled up without smoothing;
* a caption: the step of the playhead, the stage and start mode (the bag's metadata), Mario's
  x in the level, the buttons held (the super action taken in that state), the reward of the
  step into it, and which step the frame shown is of;
* the 10 features of the state at the playhead, by name and readable
  (:func:`idrrl_interfaces.mario.describe_features`): what a person needs to judge "this jump
  was a good one" before annotating it.

Only the messages shown are decoded (one frame, one state, and their step's buttons, reward
and position), each when the playhead moves to another step or frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from PySide6.QtCore import QRectF, Qt
from PySide6.QtGui import QColor, QFont, QFontDatabase, QImage, QPainter, QPaintEvent
from PySide6.QtWidgets import QHBoxLayout, QLabel, QVBoxLayout, QWidget

from idrrl_interfaces import arm as ifc
from idrrl_interfaces import mario as mi
from reel_annotator.views import StateView

REWARD_TYPE = 'geometry_msgs/msg/Vector3Stamped'
_RAW_FORMATS = {
    'rgb8': (QImage.Format.Format_RGB888, 3, False),
    'bgr8': (QImage.Format.Format_RGB888, 3, True),
    'mono8': (QImage.Format.Format_Grayscale8, 1, False),
}


def nearest_index(stamps_ns: np.ndarray, t_ns: int) -> int:
    """Index of the stamp nearest ``t_ns`` (the earlier on a tie); -1 for no stamps."""
    n = len(stamps_ns)
    if n == 0:
        return -1
    i = int(np.searchsorted(stamps_ns, int(t_ns), side='left'))
    if i == 0:
        return 0
    if i == n:
        return n - 1
    before, after = int(stamps_ns[i - 1]), int(stamps_ns[i])
    return i - 1 if int(t_ns) - before <= after - int(t_ns) else i


def frame_image(type_name: str, msg: Any) -> tuple[QImage | None, str]:
    """The QImage of a decoded frame message, or None and why not."""
    if type_name == mi.COMPRESSED_IMAGE_TYPE:
        image = QImage.fromData(bytes(np.asarray(msg.data, dtype=np.uint8)))
        if image.isNull():
            return None, f'a {msg.format or "compressed"} frame Qt cannot read'
        return image, ''
    encoding = str(msg.encoding)
    fmt = _RAW_FORMATS.get(encoding)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if fmt is None:
        return None, f'an Image in {encoding!r} (shown: rgb8, bgr8, mono8)'
    qfmt, channels, swap = fmt
    if h <= 0 or w <= 0 or step < w * channels or data.size < h * step:
        return None, f'an Image of {w} x {h} (step {step}) with {data.size} bytes'
    buf = data[:h * step].tobytes()
    image = QImage(buf, w, h, step, qfmt).copy()  # copy: own the pixels, not buf's
    return (image.rgbSwapped() if swap else image), ''


class FrameCanvas(QWidget):
    """Paints one frame as large as fits, keeping its aspect, without smoothing (NES pixels)."""

    def __init__(self) -> None:
        super().__init__()
        self.setMinimumSize(192, 180)
        self.image: QImage | None = None
        self.note = 'no frame'

    def set_image(self, image: QImage | None, note: str = '') -> None:
        self.image = image
        self.note = note
        self.update()

    def target_rect(self) -> QRectF:
        """Where the frame is painted (widget pixels)."""
        if self.image is None or self.image.isNull():
            return QRectF()
        w, h = self.image.width(), self.image.height()
        scale = min(self.width() / w, self.height() / h)
        tw, th = w * scale, h * scale
        return QRectF((self.width() - tw) / 2.0, (self.height() - th) / 2.0, tw, th)

    def paintEvent(self, event: QPaintEvent) -> None:
        painter = QPainter(self)
        painter.fillRect(self.rect(), QColor('#202020'))
        if self.image is not None and not self.image.isNull():
            # No SmoothPixmapTransform: each NES pixel stays a sharp block.
            painter.drawImage(self.target_rect(), self.image)
        else:
            painter.setPen(QColor('#dddddd'))
            painter.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter, self.note)
        painter.end()


class MarioView(StateView):
    """The screen nearest the playhead and the feature state (see the module docstring)."""

    title = 'Mario'

    def __init__(self, bag: Any) -> None:
        super().__init__(bag)
        self._widget = QWidget()
        self._caption = QLabel()
        self._caption.setWordWrap(True)
        self._canvas = FrameCanvas()
        self._features = QLabel()
        mono = QFontDatabase.systemFont(QFontDatabase.SystemFont.FixedFont)
        mono.setStyleHint(QFont.StyleHint.Monospace)
        self._features.setFont(mono)
        self._features.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self._features.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        row = QHBoxLayout()
        row.addWidget(self._canvas, 3)
        row.addWidget(self._features, 2)
        column = QVBoxLayout(self._widget)
        column.addWidget(self._caption)
        column.addLayout(row, 1)
        self._shown: tuple[int, int] | None = None
        self._frame_note = ''
        self.frame_index = -1
        """Index in ``/mario/frame`` of the frame shown (-1: none)."""
        self.state: tuple[float, ...] | None = None
        """The features of the state at the playhead (None before the first state)."""
        self.features: list[tuple[str, str]] = []
        custom = getattr(bag, 'custom_data', None)
        self._custom: dict[str, str] = custom if isinstance(custom, dict) else {}

    @classmethod
    def accepts(cls, bag: Any) -> bool:
        tracks = getattr(bag, 'tracks', {})
        frame, state = tracks.get(mi.FRAME_TOPIC), tracks.get(mi.STATE_TOPIC)
        return ((frame is not None and frame.type_name in mi.FRAME_TYPES)
                or (state is not None and state.type_name == mi.STATE_TYPE))

    def widget(self) -> QWidget:
        return self._widget

    @property
    def canvas(self) -> FrameCanvas:
        return self._canvas

    @property
    def caption(self) -> str:
        return self._caption.text()

    def _track(self, topic: str, type_names: tuple[str, ...]) -> Any:
        track = self.bag.tracks.get(topic)
        return track if track is not None and track.type_name in type_names else None

    def show_at(self, t_ns: int) -> None:
        t = int(t_ns)
        states = self._track(mi.STATE_TOPIC, (mi.STATE_TYPE,))
        frames = self._track(mi.FRAME_TOPIC, mi.FRAME_TYPES)
        i_state = self.bag.index_at(mi.STATE_TOPIC, t) if states is not None else -1
        before = t < self.bag.start_ns
        i_frame = -1 if frames is None or before else nearest_index(frames.stamps_ns, t)
        if (i_state, i_frame) == self._shown:
            return
        self._shown = (i_state, i_frame)
        self._show_frame(frames, states, i_frame, t)
        self._show_state(states, i_state)

    def _step_of(self, states: Any, t_ns: int) -> int:
        return int(np.searchsorted(states.stamps_ns, t_ns, side='right')) - 1 \
            if states is not None else -1

    def _show_frame(self, frames: Any, states: Any, i: int, t_ns: int) -> None:
        self.frame_index = i
        if i < 0:
            self._canvas.set_image(None, 'no frame' if frames is None else
                                   'before the first frame')
            self._frame_note = ''
            return
        decoded = self.bag.message(mi.FRAME_TOPIC, i)
        image, why = (frame_image(frames.type_name, decoded.msg) if decoded.msg is not None
                      else (None, decoded.error or 'an unreadable frame'))
        self._canvas.set_image(image, f'cannot show {why}' if image is None else '')
        frame_t = int(frames.stamps_ns[i])
        step = self._step_of(states, frame_t)
        offset_s = (frame_t - t_ns) / 1e9
        where = f'step {step}' if step >= 0 else f'{(frame_t - self.bag.start_ns) / 1e9:.2f} s'
        self._frame_note = f'frame of {where} ({offset_s:+.2f} s)'

    def _latest_same_step(self, topic: str, type_name: str, state_t: int) -> Any:
        """The decoded message of ``topic`` logged with the state at ``state_t``, or None."""
        if self._track(topic, (type_name,)) is None:
            return None
        got = self.bag.latest_at(topic, state_t)
        return got.msg if got is not None and got.log_time_ns == state_t else None

    def _show_state(self, states: Any, i: int) -> None:
        parts = []
        stage, mode = self._custom.get('stage'), self._custom.get('start_mode')
        if stage:
            parts.append(f'stage {stage}')
        if mode:
            parts.append(f'{mode} start')
        if states is None or i < 0:
            self.state = None
            self.features = []
            parts.insert(0, 'no /mario/state' if states is None
                         else 'before the first /mario/state message')
            self._features.setText('')
        else:
            decoded = self.bag.message(mi.STATE_TOPIC, i)
            state_t = int(states.stamps_ns[i])
            parts.insert(0, f'step {i} of {states.count - 1} '
                            f'({(state_t - self.bag.start_ns) / 1e9:.2f} s)')
            values = (tuple(float(v) for v in np.asarray(decoded.msg.data, dtype=np.float64))
                      if decoded.msg is not None else ())
            self.state = values or None
            self.features = mi.describe_features(values) if values else [
                ('state', decoded.error or 'unreadable')]
            width = max(len(name) for name, _ in self.features)
            self._features.setText('\n'.join(f'{name:<{width}}  {value}'
                                             for name, value in self.features))
            position = self._latest_same_step(mi.POSITION_TOPIC, mi.POSITION_TYPE, state_t)
            if position is not None:
                parts.append(f'x {position.point.x:.0f} px')
            buttons = self._latest_same_step(mi.BUTTONS_TOPIC, mi.BUTTONS_TYPE, state_t)
            parts.append(f'buttons {mi.pressed(list(buttons.buttons))}' if buttons is not None
                         else 'no action (last state)')
            reward = self._latest_same_step(ifc.REWARD, REWARD_TYPE, state_t)
            if reward is not None:
                parts.append(f'reward {reward.vector.x:+g}')
        if self._frame_note:
            parts.append(self._frame_note)
        self._caption.setText(' · '.join(parts))
