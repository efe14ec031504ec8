"""Benchmark domains behind one Gymnasium-style protocol, built by name.

``make_env('mc3d')`` and ``make_vector_env('mc3d', 16)`` look the name up in one registry;
later domains (swimmer, arm, maze) join it with :func:`register_domain`, by their classes or by
entry points ``"module:Class"`` imported when the domain is first built (the mazes here). A
name with ``-code`` ('mc3d-code', 'swimmer3-code', 'swimmer3-code-full', 'maze-code', ...) is
the domain as the author's code has it rather than as the thesis's text reads
(docs/domains-as-coded.md).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from idrrl_common.registry import load_entry_point
from idrrl_learner.domains import mountain_car as _mountain_car
from idrrl_learner.domains import swimmer as _swimmer
from idrrl_learner.domains.base import DomainSpec, Env, VectorEnv
from idrrl_learner.domains.mountain_car import MountainCarEnv, MountainCarVectorEnv
from idrrl_learner.domains.swimmer import MAX_LINKS as _SWIMMER_MAX_LINKS
from idrrl_learner.domains.swimmer import SwimmerEnv, SwimmerVectorEnv, swimmer_domain_name
from idrrl_learner.errors import ConfigError

__all__ = [
    'DomainEntry',
    'DomainSpec',
    'Env',
    'VectorEnv',
    'env_factory',
    'known_domains',
    'make_env',
    'make_vector_env',
    'register_domain',
]


class DomainEntry(NamedTuple):
    """How to build one named domain.

    Attributes:
        make_env: ``make_env(**kw) -> Env``, or its entry point ``"module:attr"`` (imported
            when the domain is first built, as Gymnasium's ``entry_point``).
        make_vector_env: ``make_vector_env(num_envs, **kw) -> VectorEnv``, or its entry point.
        fixed: Keyword arguments the name fixes (e.g. ``n_axes=2`` for 'mc3d'); a caller may
            not pass them with another value.
        defaults: Keyword arguments the name only defaults (e.g. ``max_episode_steps=2000``
            for 'mc3d-code'); a caller may pass them with another value.
    """

    make_env: Callable[..., Env] | str
    make_vector_env: Callable[..., VectorEnv] | str
    fixed: dict[str, Any]
    defaults: dict[str, Any] = {}  # shared but never mutated: register_domain passes a copy


_REGISTRY: dict[str, DomainEntry] = {}


def register_domain(
    name: str,
    make_env: Callable[..., Env] | str,
    make_vector_env: Callable[..., VectorEnv] | str,
    fixed: dict[str, Any] | None = None,
    defaults: dict[str, Any] | None = None,
) -> None:
    """Add a domain to the registry; refuses a name that is already taken, and a keyword that
    is both fixed and defaulted."""
    if name in _REGISTRY:
        msg = f'domain {name!r} is already registered'
        raise ConfigError(msg)
    both = sorted(set(fixed or {}) & set(defaults or {}))
    if both:
        msg = f'domain {name!r}: keywords {both} are both fixed and defaulted'
        raise ConfigError(msg)
    _REGISTRY[name] = DomainEntry(
        make_env, make_vector_env, dict(fixed or {}), dict(defaults or {})
    )


def known_domains() -> tuple[str, ...]:
    """The registered domain names, sorted."""
    return tuple(sorted(_REGISTRY))


def _entry(name: str, kw: dict[str, Any]) -> DomainEntry:
    entry = _REGISTRY.get(name)
    if entry is None:
        # The author's-code variants are listed after the others (a shorter first list).
        names = known_domains()
        text = [n for n in names if '-code' not in n]
        code = [n for n in names if '-code' in n]
        msg = f'unknown domain {name!r}; known domains: {", ".join(text)}'
        if code:
            msg += f"; as in the author's code: {', '.join(code)}"
        raise ConfigError(msg)
    for key, value in entry.fixed.items():
        if key in kw and kw[key] != value:
            msg = f'domain {name!r} fixes {key}={value!r}, got {key}={kw[key]!r}'
            raise ConfigError(msg)
    return entry


def _callable(name: str, maker: Callable[..., Any] | str) -> Callable[..., Any]:
    if not isinstance(maker, str):
        return maker
    try:
        obj = load_entry_point(maker)
    except ImportError as err:
        package = maker.partition(':')[0].split('.')[0]
        msg = (f'domain {name!r} needs the {package} package, which cannot be imported: {err}; '
               f'put src/{package} on PYTHONPATH or install it')
        raise ConfigError(msg) from err
    if not callable(obj):
        msg = f'domain {name!r}: entry point {maker!r} names no callable, got {obj!r}'
        raise ConfigError(msg)
    return obj


def env_factory(name: str) -> Callable[..., Env]:
    """What builds one environment of domain ``name`` (its entry point imported), without
    building one: e.g. to read its constructor's defaults."""
    factory: Callable[..., Env] = _callable(name, _entry(name, {}).make_env)
    return factory


def make_env(name: str, **kw: Any) -> Env:
    """Build one environment of domain ``name`` (e.g. 'mc3d'); ``kw`` go to its constructor."""
    entry = _entry(name, kw)
    env: Env = _callable(name, entry.make_env)(**{**entry.defaults, **kw, **entry.fixed})
    return env


def make_vector_env(name: str, num_envs: int, **kw: Any) -> VectorEnv:
    """Build ``num_envs`` copies of domain ``name`` stepped together."""
    entry = _entry(name, kw)
    envs: VectorEnv = _callable(name, entry.make_vector_env)(
        num_envs, **{**entry.defaults, **kw, **entry.fixed})
    return envs


for _n_axes in (1, 2, 3):
    # The thesis's reading: the keywords that tell it from the author's code are fixed too.
    _left_wall, _goal_reward, _goal_position = _mountain_car.TEXT_VARIANT
    register_domain(
        f'mc{_n_axes + 1}d',
        MountainCarEnv,
        MountainCarVectorEnv,
        fixed={
            'n_axes': _n_axes,
            'left_wall': _left_wall,
            'goal_reward': _goal_reward,
            'goal_position': _goal_position,
        },
    )
    # Mountain Car as the author coded it (docs/domains-as-coded.md): the dynamics, goal and
    # goal reward are fixed, the start and the episode length only defaulted.
    _left_wall, _goal_reward, _goal_position = _mountain_car.CODE_VARIANTS[_n_axes]
    register_domain(
        f'mc{_n_axes + 1}d-code',
        MountainCarEnv,
        MountainCarVectorEnv,
        fixed={
            'n_axes': _n_axes,
            'left_wall': _left_wall,
            'goal_reward': _goal_reward,
            'goal_position': _goal_position,
        },
        defaults={
            'start': _mountain_car.CODE_START,
            'max_episode_steps': _mountain_car.CODE_MAX_EPISODE_STEPS,
        },
    )
del _n_axes, _left_wall, _goal_reward, _goal_position

# Any n-link swimmer (Sec 3.3) is 'swimmer<n>' (2n + 2 states) and 'swimmer<n>-body' (2n
# states: without the centre's velocity, as in the thesis's Fig 4.8-4.10); the thesis uses 3 and 6.
for _n_links in range(2, _SWIMMER_MAX_LINKS + 1):
    for _center_velocity in (True, False):
        register_domain(
            swimmer_domain_name(_n_links, _center_velocity),
            SwimmerEnv,
            SwimmerVectorEnv,
            fixed={
                'n_links': _n_links,
                'center_velocity': _center_velocity,
                'layout': 'text',
                'reward': 'displacement',
                'actions': 'full',
            },
        )
# The swimmers as the author coded them (docs/domains-as-coded.md): 'swimmer<n>-code' with
# 2(n - 1) + 1 actions (no torque, or +-torque at one joint) and 'swimmer<n>-code-full' with
# the 3^(n - 1) of the text; the observation order and the reward are fixed, the state box,
# the start and the episode length only defaulted.
for _n_links in range(2, _SWIMMER_MAX_LINKS + 1):
    for _actions in ('small', 'full'):
        _fixed = {
            'n_links': _n_links,
            'center_velocity': True,
            'layout': 'code',
            'reward': 'velocity',
            'actions': _actions,
        }
        register_domain(
            swimmer_domain_name(_n_links, layout='code', reward='velocity', actions=_actions),
            SwimmerEnv,
            SwimmerVectorEnv,
            fixed=_fixed,
            defaults={
                'angle_bound': _swimmer.CODE_ANGLE_BOUND,
                'omega_bound': _swimmer.CODE_OMEGA_BOUND,
                'start_angle': _swimmer.CODE_START_ANGLE,
                'max_episode_steps': _swimmer.CODE_MAX_EPISODE_STEPS,
            },
        )
del _n_links, _center_velocity, _actions, _fixed

# The deceptive maze of Sec 5.3.1 (Fig 5.3).
register_domain('maze', 'idrrl_learner.domains.maze:MazeEnv',
                'idrrl_learner.domains.maze:MazeVectorEnv')
# The maze as the author's code poses it (Domains/TurtleMaze; docs/domains-as-coded.md): its
# own layout, 3 actions, the laser rule. Its classes' defaults are the code's (1,000 steps).
register_domain('maze-code', 'idrrl_learner.domains.maze_code:MazeCodeEnv',
                'idrrl_learner.domains.maze_code:MazeCodeVectorEnv')
# The ball-balancing arm (Sec 3.4) and the task as its author coded it, from arm_sim (a declared
# dependency of this package): imported when first built, so that the learning core does not
# pay for the arm's modules.
register_domain('arm', 'arm_sim.env:ArmBalanceEnv', 'arm_sim.env:ArmBalanceVectorEnv')
register_domain('arm-code', 'arm_sim.task_code:CodeArmEnv', 'arm_sim.task_code:CodeArmVectorEnv')
# Super Mario Bros. on the NES (Sec 3.2): emulator workers under .venv-mario (make mario-setup),
# imported when first built.
register_domain('mario', 'idrrl_learner.domains.mario.env:MarioEnv',
                'idrrl_learner.domains.mario.env:MarioVectorEnv')
