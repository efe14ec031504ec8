"""Every domain as a registered ``gymnasium.Env``, for the rest of the RL world (SB3, ...).

    import inspect

import gymnasium as gym
    import idrrl_learner.gymnasium_envs  # registers the ids

    env = gym.make('idrrl/mc3d-v0')               # any name of idrrl_learner.domains
    env = gym.make('idrrl/arm-v0')                # the ball-balancing arm (needs arm_sim)
    envs = gym.make_vec('idrrl/mc3d-v0', num_envs=16, vectorization_mode='vector_entry_point')

Each id is ``idrrl/<domain>-v0`` for a name of :func:`idrrl_learner.domains.known_domains`
(and 'arm', 'arm-code'); keyword arguments of ``gym.make`` go to the domain's constructor.
Episodes are truncated as Gymnasium users expect, by its TimeLimit at the id's registered
``max_episode_steps`` (the domain's own default: 1,000 steps for 'mc3d', 6,000 for 'arm'),
which ``gym.make(id, max_episode_steps=N)`` overrides; the domain's own limit is lifted so
that it cannot cut an episode shorter. The spaces:

- actions: ``Discrete(spec.n_actions)``;
- observations: ``Box(float64)`` with the domain's state box where the domain keeps every
  observation inside it (Mountain Car clips position and velocity, the mazes their poses);
  unbounded where the box is the learner's tiling range rather than a limit (the swimmers'
  speeds, the arm's ball after it fell: their docstrings say so), with that range kept in
  ``env.unwrapped.state_box``.

The vector entry point steps the project's own batched domain (one numpy call for all copies)
with Gymnasium's same-step autoreset: a copy that ends is restarted in the same ``step``, its
last observation in ``infos['final_obs']`` (masked by ``infos['_final_obs']``).
"""

from __future__ import annotations

import inspect
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from idrrl_learner import domains as _domains
from idrrl_learner.domains import DomainSpec, known_domains, make_env, make_vector_env
from idrrl_learner.errors import ConfigError

NAMESPACE = 'idrrl'
VERSION = 0
# Domains whose observations never leave the state box (checked in test_gymnasium_envs.py).
_BOUNDED_PREFIXES = ('mc', 'maze')
# The domain's own truncation, lifted: Gymnasium's TimeLimit truncates instead.
_NO_LIMIT = 2**62


def env_id(domain: str) -> str:
    return f'{NAMESPACE}/{domain}-v{VERSION}'


def observation_space(domain: str, spec: DomainSpec) -> spaces.Box:
    if domain.startswith(_BOUNDED_PREFIXES):
        return spaces.Box(spec.state_low.astype(np.float64), spec.state_high.astype(np.float64),
                          dtype=np.float64)
    return spaces.Box(-np.inf, np.inf, shape=(spec.n_states,), dtype=np.float64)


class DomainEnv(gym.Env[np.ndarray, np.int64]):
    """One environment of the named domain behind Gymnasium's API."""

    metadata: dict[str, Any] = {'render_modes': []}  # Gymnasium's class field

    def __init__(self, domain: str, render_mode: str | None = None, **kw: Any) -> None:
        if render_mode is not None:
            msg = f'{env_id(domain)} has no render modes (got render_mode={render_mode!r})'
            raise ConfigError(msg)
        if 'max_episode_steps' in kw:
            msg = (f'{env_id(domain)}: give the episode length as gym.make(id, '
                   'max_episode_steps=N) (Gymnasium\'s TimeLimit), not as an env keyword')
            raise ConfigError(msg)
        self.domain = domain
        self._env = make_env(domain, max_episode_steps=_NO_LIMIT, **kw)
        self.state_box = (self._env.spec.state_low.copy(), self._env.spec.state_high.copy())
        self.observation_space = observation_space(domain, self._env.spec)
        self.action_space = spaces.Discrete(self._env.spec.n_actions)

    @property
    def domain_spec(self) -> DomainSpec:
        return self._env.spec

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            msg = f'{env_id(self.domain)}.reset takes no options, got {sorted(options)}'
            raise ConfigError(msg)
        if seed is None and not getattr(self, '_seeded', False):
            # Gymnasium's contract: an unseeded first reset is random; the domains need a seed.
            seed = int(self.np_random.integers(2**31))
        self._seeded = True
        obs, info = self._env.reset(seed=seed)
        return np.asarray(obs, dtype=np.float64), dict(info)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            msg = (f'{env_id(self.domain)}: action {action!r} is not in '
                   f'0..{self._env.spec.n_actions - 1}')
            raise ConfigError(msg)
        obs, reward, terminated, truncated, info = self._env.step(int(action))
        return (np.asarray(obs, dtype=np.float64), float(reward), bool(terminated),
                bool(truncated), dict(info))

    def close(self) -> None:
        """Close the domain's env where it holds resources (Mario's emulator workers end
        now, not when the object is collected)."""
        closer = getattr(self._env, 'close', None)
        if callable(closer):
            closer()
        super().close()


class DomainVectorEnv(VectorEnv):
    """``num_envs`` copies of the named domain, stepped by the domain's batched code."""

    metadata: dict[str, Any] = {'autoreset_mode': AutoresetMode.SAME_STEP}

    def __init__(self, domain: str, num_envs: int = 1, **kw: Any) -> None:
        self.domain = domain
        self._venv = make_vector_env(domain, num_envs, **kw)
        spec = self._venv.spec
        self.num_envs = num_envs
        self.single_observation_space = observation_space(domain, spec)
        self.single_action_space = spaces.Discrete(spec.n_actions)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                               num_envs)
        self.action_space = spaces.MultiDiscrete(np.full(num_envs, spec.n_actions))
        self.state_box = (spec.state_low.copy(), spec.state_high.copy())

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, list):
            msg = (f'{env_id(self.domain)} vector env: one seed for all copies (an int), '
                   'not a list')
            raise ConfigError(msg)
        if options:
            msg = f'{env_id(self.domain)}.reset takes no options, got {sorted(options)}'
            raise ConfigError(msg)
        self._np_random, used = gym.utils.seeding.np_random(seed)
        if seed is None:
            seed = int(self._np_random.integers(2**31))
        del used
        return np.asarray(self._venv.reset(seed=seed), dtype=np.float64), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        acts = np.asarray(actions)
        if not self.action_space.contains(acts.astype(np.int64, copy=False)):
            msg = (f'{env_id(self.domain)}: actions must be {self.num_envs} ints in '
                   f'0..{self._venv.spec.n_actions - 1}, got {acts!r}')
            raise ConfigError(msg)
        obs, rewards, terminated, truncated = self._venv.step(acts.astype(np.int64))
        obs = np.asarray(obs, dtype=np.float64)
        ended = np.asarray(terminated | truncated, dtype=bool)
        infos: dict[str, Any] = {}
        if ended.any():
            final = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                final[i] = obs[i].copy()
            infos = {'final_obs': final, '_final_obs': ended.copy()}
            obs = np.asarray(self._venv.reset_where(ended), dtype=np.float64)
        return (obs, np.asarray(rewards, dtype=np.float64), np.asarray(terminated, dtype=bool),
                np.asarray(truncated, dtype=bool), infos)


def default_episode_steps(domain: str) -> int:
    """The domain's default ``max_episode_steps``, read from its registry entry and
    constructor (no environment is built)."""
    entry = _domains._entry(domain, {})
    if 'max_episode_steps' in entry.defaults:
        return int(entry.defaults['max_episode_steps'])
    param = inspect.signature(_domains.env_factory(domain)).parameters.get('max_episode_steps')
    if param is None or not isinstance(param.default, int):
        msg = f'domain {domain!r} has no default max_episode_steps to register'
        raise ConfigError(msg)
    return int(param.default)


def register_all() -> list[str]:
    """Register ``idrrl/<domain>-v0`` for every domain (idempotent); returns the ids."""
    ids = []
    for domain in known_domains():
        eid = env_id(domain)
        ids.append(eid)
        if eid in gym.registry:
            continue
        gym.register(id=eid, entry_point=f'{__name__}:DomainEnv',
                     vector_entry_point=f'{__name__}:DomainVectorEnv',
                     kwargs={'domain': domain}, max_episode_steps=default_episode_steps(domain),
                     disable_env_checker=True, order_enforce=True)
    return ids


IDS = register_all()
