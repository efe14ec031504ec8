"""Where the ``reel`` command keeps its window layout, time convention and last opened path.

An INI file, ``$XDG_CONFIG_HOME/idrrl/reel.ini`` (default ``~/.config/idrrl/reel.ini``);
``QSettings.setPath`` or ``XDG_CONFIG_HOME`` moves it (the tests do). A window built without
settings (tests, embedding) keeps nothing.
"""

from __future__ import annotations

from PySide6.QtCore import QSettings

ORGANIZATION = 'idrrl'
APPLICATION = 'reel'


def user_settings() -> QSettings:
    """The user's reel settings (INI format on every platform)."""
    return QSettings(QSettings.Format.IniFormat, QSettings.Scope.UserScope, ORGANIZATION,
                     APPLICATION)
