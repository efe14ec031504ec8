"""The protocol every benchmark domain follows (Gymnasium-style, without the dependency)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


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
