"""Distinct states each run visits (thesis Fig 4.9), counted through the runner's observer hook.

"States" in a tile-coded learner are tiles. Two counts are kept per run, both exact (no hashing):

- ``full``: distinct tiles of the *full-space* tile coding, i.e. the tilings a Q-learner uses
  over the domain's state box (same number of tilings, intervals and offsets; tile ids left
  unhashed so that two tiles never merge). It is the same yardstick for every algorithm; for
  IDRRL it counts where its states fall once "projected to the full state space", which is what
  the thesis compares ("Although this is expected in the low-dimensional states, it was
  unexpected when projected to the full state space", Sec 4.2.1.2).
- ``own``: distinct tiles of the learner's *own* tile coder at the time of the visit: for
  IDRRL a (level, weight row) pair of the level it was learning in, for Q-learning its single
  coder's weight rows (where a level is hashed, two tiles may share a row and count once).

Every state a learner meets counts: each episode's start state and the state after every step,
until the learner has finished its episodes (the runner keeps stepping finished copies; they
are ignored here). The per-episode result is cumulative: ``full[b, e]`` is the number of
distinct tiles run ``b`` visited in episodes 0..e.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from idrrl_learner.agents import ReuseAgent
from idrrl_learner.config import TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.errors import ConfigError
from idrrl_learner.runner import TrainingLog
from idrrl_learner.tilecoding import TileCoder

_LEVEL_SHIFT = 40   # own-tile key: level << 40 | row (rows of one level are < 2^40)
_UNHASHED = 2**62   # memory_size large enough that the full-space coder never hashes


@dataclass(kw_only=True)
class VisitLog(TrainingLog):
    """A training log with the cumulative distinct-tile counts (arrays of shape (B, episodes))."""

    visits_full: np.ndarray
    visits_own: np.ndarray


class _DistinctCounter:
    """Per learner, the sorted set of keys seen so far and the number first seen per episode.

    Keys arrive in rows of shape (B, K); they are buffered and merged into the per-learner sets
    every ``capacity`` rows (and at the end), so the per-step cost is one copy.
    """

    def __init__(self, num_learners: int, width: int, episodes: int, capacity: int) -> None:
        self.known = [np.empty(0, dtype=np.int64) for _ in range(num_learners)]
        self.new_per_episode = np.zeros((num_learners, episodes), dtype=np.int64)
        self._keys = np.empty((capacity, num_learners, width), dtype=np.int64)
        self._episode = np.empty((capacity, num_learners), dtype=np.int64)
        self._valid = np.empty((capacity, num_learners), dtype=bool)
        self._fill = 0

    def add(self, keys: np.ndarray, episode: np.ndarray, valid: np.ndarray) -> None:
        if self._fill == self._keys.shape[0]:
            self.flush()
        self._keys[self._fill] = keys
        self._episode[self._fill] = episode
        self._valid[self._fill] = valid
        self._fill += 1

    def flush(self) -> None:
        f = self._fill
        width = self._keys.shape[2]
        for b in range(len(self.known)):
            rows = self._valid[:f, b]
            if not rows.any():
                continue
            keys = self._keys[:f, b][rows].reshape(-1)
            episodes = np.repeat(self._episode[:f, b][rows], width)
            # Keys in time order: the first occurrence of each key is when it was first seen.
            uniq, first = np.unique(keys, return_index=True)
            known = self.known[b]
            pos = np.searchsorted(known, uniq)
            seen = pos < known.size
            seen[seen] = known[pos[seen]] == uniq[seen]
            novel = ~seen
            np.add.at(self.new_per_episode[b], episodes[first[novel]], 1)
            self.known[b] = np.insert(known, pos[novel], uniq[novel])
        self._fill = 0

    def cumulative(self) -> np.ndarray:
        self.flush()
        return np.cumsum(self.new_per_episode, axis=1)


class VisitCounter:
    """Counts the distinct tiles each learner of ``agent`` visits; use :meth:`observe` as the
    ``observer`` of :func:`idrrl_learner.runner.train` (the agent must be the one trained).

    Args:
        agent: The learners being trained (B of them).
        spec: The domain; its state box and ``tiles`` give the full-space tiling.
        tiles: The tile coding of the experiment (the Q-learner's).
        episodes: Episodes each learner runs.
        capacity: Steps buffered between merges.
    """

    def __init__(self, agent: ReuseAgent, spec: DomainSpec, tiles: TileCodingConfig,
                 episodes: int, capacity: int = 2048) -> None:
        if episodes < 1:
            msg = f'episodes = {episodes} is invalid: expected >= 1'
            raise ConfigError(msg)
        self.agent = agent
        self.episodes = int(episodes)
        b = agent.num_learners
        self._full_coder = TileCoder(spec.state_low, spec.state_high,
                                     dataclasses.replace(tiles, memory_size=_UNHASHED))
        t = tiles.n_tilings
        self._full = _DistinctCounter(b, t, self.episodes, capacity)
        self._own = _DistinctCounter(b, t, self.episodes, capacity)
        self._done = np.zeros(b, dtype=np.int64)    # episodes each learner has finished
        self._level = agent.level_of.copy()          # level each learner is in right now

    def _own_keys(self, states: np.ndarray, level: np.ndarray) -> np.ndarray:
        agent = self.agent
        out = np.empty((states.shape[0], self._full_coder.cfg.n_tilings), dtype=np.int64)
        present = np.unique(level)
        codes = agent.codes(states, agent.dims[int(present.max())])
        for j in present:
            sel = level == j
            lvl = agent.levels[int(j)]
            # A level's coder may hold one box per learner: code every learner, keep its own.
            tiles = lvl.coder.indices(codes[:, :lvl.dim])
            out[sel] = tiles[sel] + (int(j) << _LEVEL_SHIFT)
        return out

    def _add(self, states: np.ndarray, valid: np.ndarray, level: np.ndarray) -> None:
        if not valid.any():
            return
        full = self._full_coder.indices(np.array(states, dtype=np.float64))
        self._full.add(full, self._done, valid)
        self._own.add(self._own_keys(states, level), self._done, valid)

    def observe(self, next_obs: np.ndarray, rewards: np.ndarray | None,
                terminated: np.ndarray | None, truncated: np.ndarray | None,
                obs: np.ndarray) -> bool:
        """The runner's observer: count the state each learner reached, then the restarts."""
        active = self._done < self.episodes
        if rewards is None or terminated is None or truncated is None:
            self._add(obs, active, self._level)
            return False
        # next_obs was reached in the level the learner was in before this step's episode end.
        self._add(next_obs, active, self._level)
        ended = (terminated | truncated) & active
        self._done[ended] += 1
        self._level = self.agent.level_of.copy()
        restarted = ended & (self._done < self.episodes)
        self._add(obs, restarted, self._level)
        return False

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """Cumulative distinct tiles per episode, ``(full, own)``, each (B, episodes)."""
        return self._full.cumulative(), self._own.cumulative()


def with_visits(log: TrainingLog, counter: VisitCounter) -> VisitLog:
    """The training log with the counter's results attached."""
    full, own = counter.result()
    fields = {f.name: getattr(log, f.name) for f in dataclasses.fields(TrainingLog)}
    return VisitLog(**fields, visits_full=full, visits_own=own)


def visits_metrics(log: TrainingLog) -> dict[str, np.ndarray]:
    """Per-run final counts (``states``: full space, ``states_own``), empty for a plain log."""
    if not isinstance(log, VisitLog):
        return {}
    return {'states': log.visits_full[:, -1].astype(np.float64),
            'states_own': log.visits_own[:, -1].astype(np.float64)}


def save_visits(path: Path, logs: dict[str, TrainingLog]) -> None:
    """Every run's cumulative counts, one pair of arrays per condition (no pickle)."""
    from idrrl_learner.atomic import atomic_open

    arrays: dict[str, np.ndarray] = {'labels': np.array(list(logs))}
    for i, log in enumerate(logs.values()):
        if isinstance(log, VisitLog):
            arrays[f'{i}.visits_full'] = log.visits_full
            arrays[f'{i}.visits_own'] = log.visits_own
    with atomic_open(path, 'wb', overwrite=True) as fh:
        # allow_pickle spelled out (its default): no array name can then be taken for it.
        np.savez_compressed(fh, allow_pickle=True, **arrays)


def plot_visits(title: str, logs: dict[str, TrainingLog], path: Path, *,
                quick: bool = False) -> Path:
    """Fig 4.9 style: cumulative distinct tiles per episode, mean ± SEM over runs."""
    from idrrl_learner.experiments import stats
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    fig, axes = pyplot().subplots(1, 2, figsize=(10.5, 4.2), dpi=110)
    for ax, attr, what in ((axes[0], 'visits_full', 'full-space tiles (the Q-learner\'s tiling)'),
                           (axes[1], 'visits_own', "tiles of the learner's own coder")):
        for label, log in logs.items():
            if not isinstance(log, VisitLog):
                continue
            runs = getattr(log, attr)
            m, s = stats.mean_sem(runs)
            x = np.arange(1, runs.shape[1] + 1)
            (line,) = ax.plot(x, m, label=f'{label} (n={runs.shape[0]})', lw=1.6)
            ax.fill_between(x, m - s, m + s, color=line.get_color(), alpha=0.25, lw=0)
        ax.set_xlabel('episode')
        ax.set_ylabel(f'distinct {what}')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc='upper left')
    fig.suptitle(title + (' [quick]' if quick else ''), fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)
