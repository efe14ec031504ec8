"""How often a hashed weight table made two distinct tiles share a row, measured in a run.

The author's code keeps its tiles in a map (no collisions). Tables here are hashed when the
tiles of a level do not fit in ``memory_size`` rows; this probe samples the states a run
visits (every ``stride``-th step of every learner, at most ``cap`` per learner), and at the
end counts, for each learner and each hashed level, the share of the distinct tiles of those
states that share a row with another tile (:func:`idrrl_learner.tilecoding.collision_rate`).
The sample sees fewer distinct tiles than the whole run, so the rate is a lower estimate of
the run's: ``summary.json`` reports it beside the number of tiles it was measured on.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from idrrl_learner.agents import ReuseAgent
from idrrl_learner.tilecoding import collision_rate


class CollisionProbe:
    """A runner observer that samples visited states; see the module docstring."""

    def __init__(self, agent: ReuseAgent, *, stride: int = 7, cap: int = 20000) -> None:
        self.agent = agent
        self.stride = stride
        self.cap = cap
        self._buf = np.empty((agent.num_learners, cap, agent.spec.n_states))
        self._count = 0
        self._step = 0

    @property
    def active(self) -> bool:
        """Whether any level of the agent is hashed (else every rate is 0 by construction)."""
        return any(level.coder.hashed for level in self.agent.levels)

    def observe(self, next_obs: np.ndarray, rewards: Any, terminated: Any, truncated: Any,
                obs: np.ndarray) -> bool:
        self._step += 1
        if self._step % self.stride == 0 and self._count < self.cap:
            self._buf[:, self._count] = next_obs
            self._count += 1
        return False

    def metrics(self) -> dict[str, Any]:
        """Per hashed level (d): the mean and largest rate over learners, and tiles seen."""
        out: dict[str, Any] = {'collision_sampled_states': self._count}
        rates: list[float] = []
        per_level: dict[str, Any] = {}
        agent = self.agent
        for level in agent.levels:
            if not level.coder.hashed or self._count == 0:
                continue
            level_rates, tiles = [], []
            for b in range(agent.num_learners):
                states = self._buf[b, :self._count]
                if level.raw:
                    x = states
                else:
                    red = agent.reducers[0] if len(agent.reducers) == 1 else agent.reducers[b]
                    x = red.transform_unchecked(states, level.dim)
                coder = level.coder
                if coder.low.ndim == 2:  # one box per learner
                    from idrrl_learner.tilecoding import TileCoder
                    coder = TileCoder(level.coder.low[b], level.coder.low[b]
                                      + level.coder.cfg.intervals / level.coder.scale[b],
                                      level.coder.cfg)
                r, k = collision_rate(coder, x)
                level_rates.append(r)
                tiles.append(k)
            per_level[f'd{level.dim}'] = {'rate_mean': float(np.mean(level_rates)),
                                          'rate_max': float(np.max(level_rates)),
                                          'tiles_mean': float(np.mean(tiles)),
                                          'rows': int(level.coder.n_rows)}
            rates.extend(level_rates)
        out['collision_rate_max'] = float(max(rates)) if rates else 0.0
        out['collision_levels'] = per_level
        return out
