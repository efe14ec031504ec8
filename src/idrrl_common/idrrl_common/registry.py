"""Registries of named things, each given as the thing or as an entry point ``"module:attr"``
imported on first use: Gymnasium's ``register(id, entry_point=...)`` model.

A package lists what it ships by entry point, so that listing a name costs no import (the CAE
reducer's module, a reel view's Qt widgets), and a user's package adds its own with
:meth:`Registry.register` in the same way.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping
from typing import Generic, TypeVar

from idrrl_common.errors import ConfigError

T = TypeVar('T')


def load_entry_point(entry: str) -> object:
    """The object an entry point ``"module:attr"`` names (``attr`` may be dotted).

    Raises:
        ConfigError: ``entry`` is not of that form, or names nothing (the message says which).
    """
    module_name, sep, attr = entry.partition(':')
    if not sep or not module_name or not attr:
        msg = f'entry point {entry!r} is invalid: expected "module:attribute"'
        raise ConfigError(msg)
    obj: object = importlib.import_module(module_name)
    for part in attr.split('.'):
        try:
            obj = getattr(obj, part)
        except AttributeError as err:
            msg = f'entry point {entry!r} names nothing: {module_name} has no {attr!r}'
            raise ConfigError(msg) from err
    return obj


def entry_point_of(obj: object) -> str:
    """The entry point ``"module:qualname"`` of a class or function."""
    return f'{getattr(obj, "__module__", "?")}:{getattr(obj, "__qualname__", "?")}'


class Registry(Mapping[str, T], Generic[T]):
    """Names -> objects, each registered as the object or as its entry point (a string).

    Looking a name up imports its entry point once and checks the object with ``check`` (which
    raises on a wrong kind). Registering a name again is refused unless it is the same object,
    or the object an entry point registered before names (a module that registers its own class
    when its entry point imports it).
    """

    def __init__(self, what: str, check: Callable[[str, object], T],
                 error: type[Exception] = ConfigError) -> None:
        self.what = what
        self._check = check
        self._error = error
        self._entries: dict[str, T | str] = {}

    def register(self, name: str, obj: T | str) -> None:
        held = self._entries.get(name)
        if held is not None and held is not obj and held != obj:
            same = isinstance(held, str) and not isinstance(obj, str) \
                and held == entry_point_of(obj)
            if not same:
                shown = held if isinstance(held, str) else entry_point_of(held)
                msg = f'{self.what} {name!r} is already registered to {shown}'
                raise self._error(msg)
        self._entries[name] = obj

    def unregister(self, name: str) -> None:
        """Forget ``name`` (nothing happens if it is not registered)."""
        self._entries.pop(name, None)

    def __getitem__(self, name: str) -> T:
        held = self._entries[name]
        if isinstance(held, str):
            obj = self._check(name, load_entry_point(held))
            self._entries[name] = obj
            return obj
        return held

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries
