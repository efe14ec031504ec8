"""The learner's own estimates of the joint speeds its task leaves out of the state.

Beyond the thesis (issue 12, item 3), a change to the learner and not to the task: the code's
arm observes the five joint angles and the ball, not the joint speeds. A no-op keeps a joint's
speed, so an arm at rest and an arm drifting through the same angles look the same to the
learner, and the no-op's value at the start is the average of the two. The learner here adds
``(q_t - q_{t-1}) / dt`` for each joint angle it observes: the joint speed up to half a step's
acceleration (``w + a dt / 2``), and 0 at an episode's start (the arm starts at rest).

:class:`SpeedEstimateVectorEnv` wraps a vector env; its observations are the wrapped env's
followed by the estimates, its spec extends the state box by ``+-speed_box`` rad/s.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from idrrl_learner.errors import ConfigError


def estimate(now: np.ndarray, last: np.ndarray, span_s: float | np.ndarray) -> np.ndarray:
    """The estimate every form here computes: ``(now - last) / span_s``, the angles' change
    over the time between the two observations."""
    return (now - last) / span_s


class SpeedEstimateVectorEnv:
    def __init__(self, env: Any, indices: tuple[int, ...], dt_s: float,
                 speed_box: float = 1.0) -> None:
        n = env.spec.n_states
        if not indices or any(not 0 <= i < n for i in indices):
            msg = f'speed estimate indices {indices!r} must be state indices in 0..{n - 1}'
            raise ConfigError(msg)
        self.env = env
        self.indices = np.asarray(indices, dtype=np.int64)
        self.dt_s = float(dt_s)
        self.num_envs = env.num_envs
        names = tuple(f'{env.spec.state_names[i]}_speed_estimate' for i in indices)
        k = len(indices)
        self.spec = replace(env.spec,
                            state_low=np.concatenate([env.spec.state_low, np.full(k, -speed_box)]),
                            state_high=np.concatenate([env.spec.state_high,
                                                       np.full(k, speed_box)]),
                            state_names=(*env.spec.state_names, *names))
        self._last: np.ndarray | None = None
        self._speeds = np.zeros((self.num_envs, len(indices)))

    def __getattr__(self, name: str) -> Any:   # params, last_step_counts, ... of the wrapped env
        return getattr(self.env, name)

    def _with(self, obs: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        self._last = obs[:, self.indices].copy()
        self._speeds = speeds
        return np.concatenate([obs, speeds], axis=1)

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        obs = self.env.reset(seed=seed)
        return self._with(obs, np.zeros((obs.shape[0], self.indices.size)))

    def reset_to(self, states: np.ndarray) -> np.ndarray:
        obs = self.env.reset_to(states)
        return self._with(obs, np.zeros((obs.shape[0], self.indices.size)))

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        obs = self.env.reset_where(mask)
        assert self._last is not None
        m = np.asarray(mask, dtype=bool)
        speeds = self._speeds.copy()
        speeds[m] = 0.0   # restarted copies: at rest
        self._speeds = speeds
        out = np.concatenate([obs, speeds], axis=1)
        self._last[m] = obs[m][:, self.indices]
        return out

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        obs, rewards, terminated, truncated = self.env.step(actions)
        assert self._last is not None
        now = obs[:, self.indices]
        steps = getattr(self.env, 'last_step_counts', None)
        span = self.dt_s if steps is None else self.dt_s * np.maximum(steps, 1)[:, None]
        self._speeds = estimate(now, self._last, span)
        self._last = now.copy()
        return np.concatenate([obs, self._speeds], axis=1), rewards, terminated, truncated


SUFFIX = '_speed_estimate'
# The arm's step: the estimates divide by it (both arm tasks step 0.01 s).
ARM_DT_S = 0.01


def angle_indices(spec: Any) -> tuple[int, ...]:
    """The state variables a learner estimates speeds for: the joint angles ('*_rad')."""
    return tuple(i for i, name in enumerate(spec.state_names) if name.endswith('_rad'))


def learner_spec(spec: Any, speed_box: float = 1.0) -> Any:
    """``spec`` with a speed estimate appended for each joint angle (see the module)."""
    idx = angle_indices(spec)
    if not idx:
        msg = (f'speed_estimates: the {spec.name} state has no joint angles (state variables '
               "named '*_rad') to estimate speeds for")
        raise ConfigError(msg)
    k = len(idx)
    return replace(spec,
                   state_low=np.concatenate([spec.state_low, np.full(k, -speed_box)]),
                   state_high=np.concatenate([spec.state_high, np.full(k, speed_box)]),
                   state_names=(*spec.state_names,
                                *(spec.state_names[i] + SUFFIX for i in idx)))


class SpeedEstimator:
    """One learner's estimates, state by state: the single-learner form of
    :class:`SpeedEstimateVectorEnv` (the same arithmetic), for the online learner."""

    def __init__(self, spec: Any) -> None:
        """``spec``: the learner's spec (with the estimates, from :func:`learner_spec`)."""
        names = spec.state_names
        k = sum(1 for n in names if n.endswith(SUFFIX))
        self.n_in = len(names) - k
        self.indices = np.array([names.index(n[:-len(SUFFIX)]) for n in names[self.n_in:]],
                                dtype=np.int64)
        self._last = np.zeros(k)

    def start(self, s_in: np.ndarray) -> np.ndarray:
        self._last = s_in[self.indices].copy()
        return np.concatenate([s_in, np.zeros(self.indices.size)])

    def step(self, s_in: np.ndarray) -> np.ndarray:
        now = s_in[self.indices]
        speeds = estimate(now, self._last, ARM_DT_S)
        self._last = now.copy()
        return np.concatenate([s_in, speeds])


def add_to_demonstrations(demos: Any, spec: Any, dt_s: float = ARM_DT_S) -> Any:
    """``demos`` (recorded on ``spec``'s state, without estimates) with each state followed by
    the estimates a learner would have computed while the episode ran: 0 at an episode's
    first stored state, ``(q_t - q_{t-1}) / dt_s`` after it, for each joint angle of ``spec``
    (:func:`angle_indices`), in the order of :func:`learner_spec`.

    Every demonstration source here stores each episode from its start (a set cut to size
    loses only the end of its last episode), which is what makes the first estimate 0.
    """
    idx = np.asarray(angle_indices(spec), dtype=np.int64)
    states = np.asarray(demos.states, dtype=np.float64)
    if states.shape[1] != spec.n_states:
        msg = (f'speed estimates: the demonstrations hold {states.shape[1]} variables, the '
               f'{spec.name} state has {spec.n_states}')
        raise ConfigError(msg)
    if idx.size == 0:
        learner_spec(spec)  # raises the error that names the missing joint angles
    angles = states[:, idx]
    speeds = np.zeros_like(angles)
    speeds[1:] = estimate(angles[1:], angles[:-1], float(dt_s))
    first = np.ones(states.shape[0], dtype=bool)
    first[1:] = demos.episode_index[1:] != demos.episode_index[:-1]
    speeds[first] = 0.0
    return replace(demos, states=np.concatenate([states, speeds], axis=1))
