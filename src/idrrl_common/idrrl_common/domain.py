"""The protocol every benchmark domain follows (Gymnasium-style, without the dependency)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from idrrl_common.errors import ConfigError, IdrrlError


@dataclass(frozen=True)
class DomainSpec:
    """Static facts about a domain that learners and reducers need.

    Attributes:
        name: Short identifier, e.g. ``'mc3d'``.
        state_low: Lower corner of the state box (used to normalise for tile coding).
        state_high: Upper corner of the state box.
        state_names: One name per state variable, with units in the name where it has any.
        n_actions: Number of discrete actions.
        action_names: One name per action.
        max_episode_steps: Steps after which an episode is truncated (not terminated).
        r_max: Largest one-step reward; used for the optimism of Q-Value Reuse (Sec 4.3.3).
    """

    name: str
    state_low: np.ndarray
    state_high: np.ndarray
    state_names: tuple[str, ...]
    n_actions: int
    action_names: tuple[str, ...]
    max_episode_steps: int
    r_max: float

    @property
    def n_states(self) -> int:
        return int(self.state_low.shape[0])


class Env(Protocol):
    """One environment, Gymnasium's API: ``reset(seed=)`` and ``step(action)``."""

    spec: DomainSpec

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]: ...

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]: ...


class VectorEnv(Protocol):
    """B independent copies stepped together; each copy is reset by the caller.

    ``step(actions)`` takes an int array of shape (B,) and returns
    ``(obs (B, n), reward (B,), terminated (B,), truncated (B,))``. Copies that ended stay
    ended until ``reset_where(mask)`` restarts them (returning the full obs array).
    """

    spec: DomainSpec
    num_envs: int

    def reset(self, *, seed: int | None = None) -> np.ndarray: ...

    def reset_where(self, mask: np.ndarray) -> np.ndarray: ...

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...


# --- the VectorEnv protocol's input checks, shared by every domain -----------------------------
# Each vector env names itself (``owner``) in the messages; the wording is the protocol's.

def check_can_step(owner: str, started: bool, done: np.ndarray) -> None:
    """IdrrlError unless ``reset`` ran and no copy waits for ``reset_where``."""
    if not started:
        msg = f'{owner}.step called before reset(); call reset(seed=...) first'
        raise IdrrlError(msg)
    if np.count_nonzero(done):  # not done.any(): a fifth of the cost on a few copies
        msg = (f'{owner}.step called while copies {np.flatnonzero(done).tolist()} have ended;'
               ' call reset_where(terminated | truncated) first')
        raise IdrrlError(msg)


def check_actions(actions: object, num_envs: int, n_actions: int) -> np.ndarray:
    """``actions`` as an int array (num_envs,) of values in 0..n_actions - 1, else ConfigError."""
    acts = np.asarray(actions)
    if acts.shape != (num_envs,) or not np.issubdtype(acts.dtype, np.integer):
        msg = (f'actions must be an int array of shape ({num_envs},), '
               f'got dtype {acts.dtype} shape {acts.shape}')
        raise ConfigError(msg)
    bad = (acts < 0) | (acts >= n_actions)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        msg = f'actions must be in 0..{n_actions - 1}, got {int(acts[i])} for copy {i}'
        raise ConfigError(msg)
    return acts


def check_reset_mask(owner: str, started: bool, mask: object, num_envs: int) -> np.ndarray:
    """``mask`` as a bool array (num_envs,) once ``reset`` ran (IdrrlError before; ConfigError
    for a wrong mask)."""
    if not started:
        msg = f'{owner}.reset_where called before reset(); call reset() first'
        raise IdrrlError(msg)
    arr = np.asarray(mask)
    if arr.dtype != np.bool_ or arr.shape != (num_envs,):
        msg = (f'mask must be a bool array of shape ({num_envs},), '
               f'got dtype {arr.dtype} shape {arr.shape}')
        raise ConfigError(msg)
    return arr
