"""The reel's toolbar icons, painted here in the palette's text colour.

Qt's standard media pixmaps (``QStyle.SP_Media*``) exist for only half of the commands (none
for message steps, zoom, loop or annotation mode) and differ in weight and size from style
to style; icon themes (``QIcon.fromTheme``) are empty without a desktop (offscreen, CI, most
containers). So every toolbar icon is a few shapes on a 64 px pixmap, one consistent set that
follows the palette (light or dark) and looks the same on every machine.
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6.QtCore import QPointF, QRectF, Qt
from PySide6.QtGui import QColor, QIcon, QPainter, QPainterPath, QPalette, QPen, QPixmap
from PySide6.QtWidgets import QApplication

SIZE = 64


def _triangle(p: QPainter, x: float, left: bool, w: float = 18.0, h: float = 28.0) -> None:
    """A filled triangle with its flat side at ``x``, pointing left or right."""
    tip = x - w if left else x + w
    path = QPainterPath(QPointF(x, 32 - h / 2))
    path.lineTo(QPointF(tip, 32))
    path.lineTo(QPointF(x, 32 + h / 2))
    path.closeSubpath()
    p.fillPath(path, p.pen().color())


def _bar(p: QPainter, x: float, w: float = 6.0, h: float = 28.0) -> None:
    p.fillRect(QRectF(x, 32 - h / 2, w, h), p.pen().color())


def _magnifier(p: QPainter, sign: str) -> None:
    pen = QPen(p.pen().color(), 5.0, Qt.PenStyle.SolidLine, Qt.PenCapStyle.RoundCap)
    p.setPen(pen)
    p.drawEllipse(QRectF(8, 8, 34, 34))
    p.drawLine(QPointF(37, 37), QPointF(56, 56))
    if sign in '+-':
        p.drawLine(QPointF(17, 25), QPointF(33, 25))
    if sign == '+':
        p.drawLine(QPointF(25, 17), QPointF(25, 33))


def _fit(p: QPainter) -> None:
    pen = QPen(p.pen().color(), 5.0, Qt.PenStyle.SolidLine, Qt.PenCapStyle.SquareCap)
    p.setPen(pen)
    for x, dx in ((8, 10), (56, -10)):  # brackets [ ] around a span
        p.drawLine(QPointF(x, 14), QPointF(x, 50))
        p.drawLine(QPointF(x, 14), QPointF(x + dx, 14))
        p.drawLine(QPointF(x, 50), QPointF(x + dx, 50))
    p.drawLine(QPointF(20, 32), QPointF(44, 32))


def _loop(p: QPainter) -> None:
    pen = QPen(p.pen().color(), 5.0, Qt.PenStyle.SolidLine, Qt.PenCapStyle.RoundCap)
    p.setPen(pen)
    p.drawArc(QRectF(10, 12, 44, 40), 40 * 16, 280 * 16)
    colour = pen.color()
    head = QPainterPath(QPointF(44, 6))
    head.lineTo(QPointF(56, 20))
    head.lineTo(QPointF(40, 24))
    head.closeSubpath()
    p.fillPath(head, colour)


def _annotate(p: QPainter) -> None:
    """A span on a row, with a bracket: select a span to annotate."""
    colour = p.pen().color()
    span = QColor(colour)
    span.setAlpha(110)
    p.fillRect(QRectF(14, 22, 36, 20), span)
    pen = QPen(colour, 5.0)
    p.setPen(pen)
    p.drawLine(QPointF(14, 12), QPointF(14, 52))
    p.drawLine(QPointF(50, 12), QPointF(50, 52))
    p.drawLine(QPointF(4, 32), QPointF(60, 32))


def _shapes(*shapes: Callable[[QPainter], None]) -> Callable[[QPainter], None]:
    """One painter drawing ``shapes`` in order (an icon of several bars and triangles)."""
    def paint(p: QPainter) -> None:
        for shape in shapes:
            shape(p)
    return paint


PAINTERS: dict[str, Callable[[QPainter], None]] = {
    'play': lambda p: _triangle(p, 22, left=False, w=26, h=36),
    'pause': _shapes(lambda p: _bar(p, 18, 9, 36), lambda p: _bar(p, 37, 9, 36)),
    'prev': _shapes(lambda p: _bar(p, 16), lambda p: _triangle(p, 46, left=True, w=24)),
    'next': _shapes(lambda p: _triangle(p, 18, left=False, w=24), lambda p: _bar(p, 42)),
    'start': _shapes(lambda p: _bar(p, 8), lambda p: _triangle(p, 34, left=True),
                     lambda p: _triangle(p, 54, left=True)),
    'end': _shapes(lambda p: _triangle(p, 10, left=False),
                   lambda p: _triangle(p, 30, left=False), lambda p: _bar(p, 50)),
    'slower': _shapes(lambda p: _triangle(p, 32, left=True, w=20),
                      lambda p: _triangle(p, 54, left=True, w=20)),
    'faster': _shapes(lambda p: _triangle(p, 10, left=False, w=20),
                      lambda p: _triangle(p, 32, left=False, w=20)),
    'reverse': lambda p: _triangle(p, 42, left=True, w=26, h=36),
    'loop': _loop,
    'zoom_in': lambda p: _magnifier(p, '+'),
    'zoom_out': lambda p: _magnifier(p, '-'),
    'zoom_fit': _fit,
    'annotation_mode': _annotate,
}


def icon(name: str, colour: QColor | None = None) -> QIcon:
    """The icon of toolbar command ``name`` (a key of :data:`PAINTERS`)."""
    if name not in PAINTERS:
        raise KeyError(f'no reel icon named {name!r}; known: {", ".join(sorted(PAINTERS))}')
    if colour is None:
        app = QApplication.instance()
        palette = app.palette() if isinstance(app, QApplication) else QPalette()
        colour = palette.color(QPalette.ColorRole.ButtonText)
    pixmap = QPixmap(SIZE, SIZE)
    pixmap.fill(Qt.GlobalColor.transparent)
    painter = QPainter(pixmap)
    try:
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        painter.setPen(QPen(colour))
        PAINTERS[name](painter)
    finally:
        painter.end()
    return QIcon(pixmap)
