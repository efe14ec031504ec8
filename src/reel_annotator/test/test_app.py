"""The skeleton window and the command line of ``reel``."""

from __future__ import annotations

from pathlib import Path

import pytest

from reel_annotator import app


def test_help_exits_zero(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc_info:
        app.main(['--help'])
    assert exc_info.value.code == 0
    assert 'usage: reel' in capsys.readouterr().out


@pytest.mark.parametrize('text', ['-1', 'soon', '1.5'])
def test_quit_after_ms_must_be_a_non_negative_integer(text: str) -> None:
    with pytest.raises(SystemExit) as exc_info:
        app.build_parser().parse_args(['--quit-after-ms', text])
    assert exc_info.value.code == 2


def test_missing_path_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / 'no-such-bag'
    with pytest.raises(SystemExit) as exc_info:
        app.main([str(missing)])
    assert exc_info.value.code == 2
    assert str(missing) in capsys.readouterr().err


@pytest.mark.parametrize('with_path', [False, True])
def test_window_says_not_implemented(qtbot, tmp_path: Path, with_path: bool) -> None:
    path = tmp_path if with_path else None
    window = app.create_main_window(path)
    qtbot.addWidget(window)
    window.show()
    text = window.centralWidget().text()
    assert app.NOT_IMPLEMENTED_TEXT in text
    assert (str(tmp_path) in text) is with_path
    assert window.windowTitle().startswith(app.WINDOW_TITLE)
