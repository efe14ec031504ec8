"""Benchmark domains behind one Gymnasium-style protocol, built by name.

``make_env('mc3d')`` and ``make_vector_env('mc3d', 16)`` look the name up in one registry;
later domains (swimmer, arm, maze) join it with :func:`register_domain`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from idrrl_learner.domains.base import DomainSpec, Env, VectorEnv
from idrrl_learner.domains.maze import MazeEnv, MazeVectorEnv
from idrrl_learner.domains.mountain_car import MountainCarEnv, MountainCarVectorEnv
from idrrl_learner.domains.swimmer import MAX_LINKS as _SWIMMER_MAX_LINKS
from idrrl_learner.domains.swimmer import SwimmerEnv, SwimmerVectorEnv, swimmer_domain_name
from idrrl_learner.errors import ConfigError

__all__ = [
    'DomainEntry',
    'DomainSpec',
    'Env',
    'VectorEnv',
    'known_domains',
    'make_env',
    'make_vector_env',
    'register_domain',
]


class DomainEntry(NamedTuple):
    """How to build one named domain.

    Attributes:
        make_env: ``make_env(**kw) -> Env``.
        make_vector_env: ``make_vector_env(num_envs, **kw) -> VectorEnv``.
        fixed: Keyword arguments the name fixes (e.g. ``n_axes=2`` for 'mc3d'); a caller may
            not pass them with another value.
    """

    make_env: Callable[..., Env]
    make_vector_env: Callable[..., VectorEnv]
    fixed: dict[str, Any]


_REGISTRY: dict[str, DomainEntry] = {}


def register_domain(
    name: str,
    make_env: Callable[..., Env],
    make_vector_env: Callable[..., VectorEnv],
    fixed: dict[str, Any] | None = None,
) -> None:
    """Add a domain to the registry; refuses a name that is already taken."""
    if name in _REGISTRY:
        msg = f'domain {name!r} is already registered'
        raise ConfigError(msg)
    _REGISTRY[name] = DomainEntry(make_env, make_vector_env, dict(fixed or {}))


def known_domains() -> tuple[str, ...]:
    """The registered domain names, sorted."""
    return tuple(sorted(_REGISTRY))


def _entry(name: str, kw: dict[str, Any]) -> DomainEntry:
    entry = _REGISTRY.get(name)
    if entry is None:
        msg = f'unknown domain {name!r}; known domains: {", ".join(known_domains())}'
        raise ConfigError(msg)
    for key, value in entry.fixed.items():
        if key in kw and kw[key] != value:
            msg = f'domain {name!r} fixes {key}={value!r}, got {key}={kw[key]!r}'
            raise ConfigError(msg)
    return entry


def make_env(name: str, **kw: Any) -> Env:
    """Build one environment of domain ``name`` (e.g. 'mc3d'); ``kw`` go to its constructor."""
    entry = _entry(name, kw)
    return entry.make_env(**{**kw, **entry.fixed})


def make_vector_env(name: str, num_envs: int, **kw: Any) -> VectorEnv:
    """Build ``num_envs`` copies of domain ``name`` stepped together."""
    entry = _entry(name, kw)
    return entry.make_vector_env(num_envs, **{**kw, **entry.fixed})


for _n_axes in (1, 2, 3):
    register_domain(
        f'mc{_n_axes + 1}d',
        MountainCarEnv,
        MountainCarVectorEnv,
        fixed={'n_axes': _n_axes},
    )
del _n_axes

# Any n-link swimmer (Sec 3.3) is 'swimmer<n>' (2n + 2 states) and 'swimmer<n>-body' (2n
# states: without the centre's velocity, as in the thesis's Fig 4.8-4.10); the thesis uses 3 and 6.
for _n_links in range(2, _SWIMMER_MAX_LINKS + 1):
    for _center_velocity in (True, False):
        register_domain(
            swimmer_domain_name(_n_links, _center_velocity),
            SwimmerEnv,
            SwimmerVectorEnv,
            fixed={'n_links': _n_links, 'center_velocity': _center_velocity},
        )
del _n_links, _center_velocity

# The deceptive maze of Sec 5.3.1 (Fig 5.3).
register_domain('maze', MazeEnv, MazeVectorEnv)
