"""Registries by entry point: nothing imported until asked for, one object per name."""

from __future__ import annotations

import subprocess
import sys

import pytest

from idrrl_common.errors import ConfigError
from idrrl_common.registry import Registry, entry_point_of, load_entry_point


def _any(name: str, obj: object) -> object:
    return obj


def _only_types(name: str, obj: object) -> type:
    if not isinstance(obj, type):
        msg = f'{name}: not a class: {obj!r}'
        raise ConfigError(msg)
    return obj


def test_an_entry_point_is_imported_on_first_lookup_only() -> None:
    code = ('import sys\n'
            'from idrrl_common.registry import Registry\n'
            "r = Registry('thing', lambda n, o: o)\n"
            "r.register('frac', 'fractions:Fraction')\n"
            "assert 'frac' in r and list(r) == ['frac'] and len(r) == 1\n"
            "assert 'fractions' not in sys.modules, 'imported at registration'\n"
            "import fractions\n"
            "assert r['frac'] is fractions.Fraction\n")
    subprocess.run([sys.executable, '-c', code], check=True)


def test_names_are_one_object_each() -> None:
    reg: Registry[object] = Registry('widget', _any)
    reg.register('od', 'collections:OrderedDict')
    from collections import OrderedDict

    reg.register('od', OrderedDict)   # the object its entry point names: the same
    assert reg['od'] is OrderedDict
    reg.register('od', OrderedDict)   # again: a no-op
    with pytest.raises(ConfigError, match="widget 'od' is already registered to collections"):
        reg.register('od', dict)
    with pytest.raises(KeyError):
        reg['missing']
    reg.unregister('od')   # forgotten: the name may then name another object
    assert 'od' not in reg and len(reg) == 0
    reg.register('od', dict)
    assert reg['od'] is dict
    reg.unregister('never registered')   # a no-op


def test_bad_entry_points_and_wrong_kinds_are_clear_errors() -> None:
    with pytest.raises(ConfigError, match='expected "module:attribute"'):
        load_entry_point('collections.OrderedDict')
    with pytest.raises(ConfigError, match="collections has no 'Nope'"):
        load_entry_point('collections:Nope')
    assert load_entry_point('os.path:join.__name__') == 'join'
    reg: Registry[type] = Registry('kind', _only_types, error=ValueError)
    reg.register('join', 'os.path:join')
    with pytest.raises(ConfigError, match='join: not a class'):
        reg['join']
    with pytest.raises(ValueError, match="kind 'join' is already registered"):
        reg.register('join', int)
    assert entry_point_of(Registry) == 'idrrl_common.registry:Registry'
