"""Demonstrations: state trajectories that reducers are fitted on (thesis Sec 4.1.1.2, 4.2.1.1).

The thesis gathers good demonstrations (policies that reach the goal within 300 steps), bad
ones (the goal in 500-1000 steps) and random ones (a uniformly random policy), 1,000 to 25,000
states each. :func:`collect` runs a policy in an environment and keeps whole episodes that an
acceptance rule admits (:data:`GOOD`, :data:`BAD`, :data:`RANDOM`) until exactly ``n_states``
states are gathered.

Each episode contributes the states it visits: the start state and the state after every step,
so an episode of T steps gives T + 1 states (the last episode may be cut short to hit
``n_states``). ``episode_length``, ``episode_return`` and ``reached_goal`` describe each episode
as it was run, including any part cut off.

Files: :meth:`Demonstrations.save` writes an ``.npz`` archive (``np.savez_compressed``, plain
arrays only, with a format version) atomically and refuses to overwrite unless asked;
:meth:`Demonstrations.load` reads it with ``allow_pickle=False``. The path is used as given
(no ``.npz`` is appended).
"""

from __future__ import annotations

import os
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_learner.atomic import atomic_open
from idrrl_learner.domains.base import Env
from idrrl_learner.errors import ConfigError, DemonstrationError
from idrrl_learner.validation import MAX_ABS_STATE

FORMAT_VERSION = 1
FILE_MAGIC = 'idrrl-demonstrations'

Policy = Callable[[np.ndarray, np.random.Generator], int]
"""``policy(observation, rng) -> action index``; all randomness must come from ``rng``."""

_FIELDS = (
    'magic',
    'format_version',
    'states',
    'episode_index',
    'episode_return',
    'episode_length',
    'reached_goal',
    'quality',
    'domain',
)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, copy=True)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class Demonstrations:
    """States of demonstrated episodes and what each episode achieved.

    Attributes:
        states: Visited states, shape (N, n), float64, episode after episode.
        episode_index: Episode (0 .. E-1) each state comes from, shape (N,), non-decreasing.
        episode_return: Undiscounted return of each episode as run, shape (E,).
        episode_length: Steps of each episode as run, shape (E,); an episode stores at most
            ``episode_length + 1`` states.
        reached_goal: Whether each episode reached the goal, shape (E,), bool.
        quality: Label such as 'good', 'bad' or 'random'.
        domain: Name of the domain, e.g. 'mc3d'.

    The arrays are read-only copies. Empty demonstrations are refused.
    """

    states: np.ndarray
    episode_index: np.ndarray
    episode_return: np.ndarray
    episode_length: np.ndarray
    reached_goal: np.ndarray
    quality: str
    domain: str

    def __post_init__(self) -> None:
        states = np.asarray(self.states)
        if states.dtype.kind not in 'iuf' or states.ndim != 2:
            msg = f'states must be a numeric (N, n) array, got {states.dtype} {states.shape}'
            raise DemonstrationError(msg)
        if states.shape[0] == 0 or states.shape[1] == 0:
            msg = f'demonstrations must hold at least one state, got shape {states.shape}'
            raise DemonstrationError(msg)
        states = states.astype(np.float64)
        if not np.all(np.isfinite(states)):
            row = int(np.argwhere(~np.isfinite(states))[0, 0])
            msg = f'states hold a non-finite value in row {row}'
            raise DemonstrationError(msg)
        if np.any(np.abs(states) > MAX_ABS_STATE):
            row, col = (int(i) for i in np.argwhere(np.abs(states) > MAX_ABS_STATE)[0])
            msg = (f'states hold an implausible value in row {row}, column {col}: '
                   f'{states[row, col]:g} is outside [-{MAX_ABS_STATE:g}, {MAX_ABS_STATE:g}] '
                   '(validation.MAX_ABS_STATE); no domain has states of that size')
            raise DemonstrationError(msg)
        n = states.shape[0]
        index = np.asarray(self.episode_index)
        if index.dtype.kind not in 'iu' or index.shape != (n,):
            msg = f'episode_index must be ints of shape ({n},), got {index.dtype} {index.shape}'
            raise DemonstrationError(msg)
        index = index.astype(np.int64)
        steps = np.diff(index)
        if index[0] != 0 or np.any((steps != 0) & (steps != 1)):
            msg = 'episode_index must start at 0 and grow by 0 or 1 from state to state'
            raise DemonstrationError(msg)
        n_episodes = int(index[-1]) + 1
        ret = np.asarray(self.episode_return)
        length = np.asarray(self.episode_length)
        goal = np.asarray(self.reached_goal)
        for name, arr, kinds in (
            ('episode_return', ret, 'iuf'),
            ('episode_length', length, 'iu'),
            ('reached_goal', goal, 'b'),
        ):
            if arr.dtype.kind not in kinds or arr.shape != (n_episodes,):
                msg = (
                    f'{name} must have shape ({n_episodes},) and dtype kind {kinds!r}, '
                    f'got {arr.dtype} {arr.shape}'
                )
                raise DemonstrationError(msg)
        ret = ret.astype(np.float64)
        length = length.astype(np.int64)
        if not np.all(np.isfinite(ret)):
            msg = 'episode_return holds non-finite values'
            raise DemonstrationError(msg)
        counts = np.bincount(index, minlength=n_episodes)
        if np.any(length < 0) or np.any(counts > length + 1):
            bad = int(np.flatnonzero((length < 0) | (counts > length + 1))[0])
            msg = (
                f'episode {bad} has {counts[bad]} states but length {length[bad]}; '
                'an episode of T steps has at most T + 1 states'
            )
            raise DemonstrationError(msg)
        for name, label in (('quality', self.quality), ('domain', self.domain)):
            if not isinstance(label, str) or not label:
                msg = f'{name} must be a non-empty string, got {label!r}'
                raise DemonstrationError(msg)
        object.__setattr__(self, 'states', _frozen(states))
        object.__setattr__(self, 'episode_index', _frozen(index))
        object.__setattr__(self, 'episode_return', _frozen(ret))
        object.__setattr__(self, 'episode_length', _frozen(length))
        object.__setattr__(self, 'reached_goal', _frozen(goal.astype(bool)))

    def __len__(self) -> int:
        """Number of states N."""
        return int(self.states.shape[0])

    @property
    def state_dim(self) -> int:
        """Width n of each state."""
        return int(self.states.shape[1])

    @property
    def n_episodes(self) -> int:
        return int(self.episode_return.shape[0])

    def episode_states(self, episode: int) -> np.ndarray:
        """The stored states of one episode, shape (k, n)."""
        if not 0 <= episode < self.n_episodes:
            msg = f'episode must be in 0..{self.n_episodes - 1}, got {episode}'
            raise DemonstrationError(msg)
        chosen: np.ndarray = self.states[self.episode_index == episode]
        return chosen

    def save(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
        """Write an .npz archive atomically; refuses an existing ``path`` unless ``overwrite``."""
        target = Path(path)
        try:
            with atomic_open(target, 'wb', overwrite=overwrite) as handle:
                np.savez_compressed(
                    handle,
                    magic=np.array(FILE_MAGIC),
                    format_version=np.array(FORMAT_VERSION, dtype=np.int64),
                    states=self.states,
                    episode_index=self.episode_index,
                    episode_return=self.episode_return,
                    episode_length=self.episode_length,
                    reached_goal=self.reached_goal,
                    quality=np.array(self.quality),
                    domain=np.array(self.domain),
                )
        except FileExistsError as err:
            msg = f'cannot save demonstrations to {target}: file exists (pass overwrite=True)'
            raise DemonstrationError(msg) from err
        except OSError as err:
            msg = f'cannot save demonstrations to {target}: {err}'
            raise DemonstrationError(msg) from err

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Demonstrations:
        """Read a file written by :meth:`save`; any problem raises DemonstrationError."""
        target = Path(path)
        if not target.is_file():
            reason = 'not a regular file' if target.exists() else 'no such file'
            msg = f'cannot load demonstrations from {target}: {reason}'
            raise DemonstrationError(msg)
        try:
            archive = np.load(target, allow_pickle=False)
            if not isinstance(archive, np.lib.npyio.NpzFile):
                msg = f'cannot load demonstrations from {target}: not an .npz archive'
                raise DemonstrationError(msg)
            with archive:
                missing = [f for f in _FIELDS if f not in archive.files]
                if missing:
                    msg = f'cannot load demonstrations from {target}: missing fields {missing}'
                    raise DemonstrationError(msg)
                fields = {f: archive[f] for f in _FIELDS}
        except DemonstrationError:
            raise
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as err:
            msg = f'cannot load demonstrations from {target}: corrupt or unreadable ({err})'
            raise DemonstrationError(msg) from err
        if fields['magic'].shape != () or str(fields['magic']) != FILE_MAGIC:
            msg = f'cannot load demonstrations from {target}: not a demonstrations file'
            raise DemonstrationError(msg)
        version = fields['format_version']
        if version.shape != () or version.dtype.kind not in 'iu':
            msg = f'cannot load demonstrations from {target}: malformed format_version'
            raise DemonstrationError(msg)
        if int(version) != FORMAT_VERSION:
            msg = (
                f'cannot load demonstrations from {target}: format version {int(version)}, '
                f'expected {FORMAT_VERSION}'
            )
            raise DemonstrationError(msg)
        labels = {}
        for name in ('quality', 'domain'):
            value = fields[name]
            if value.shape != () or value.dtype.kind != 'U':
                msg = f'cannot load demonstrations from {target}: {name} is not a string'
                raise DemonstrationError(msg)
            labels[name] = str(value)
        try:
            return cls(
                states=fields['states'],
                episode_index=fields['episode_index'],
                episode_return=fields['episode_return'],
                episode_length=fields['episode_length'],
                reached_goal=fields['reached_goal'],
                quality=labels['quality'],
                domain=labels['domain'],
            )
        except DemonstrationError as err:
            msg = f'cannot load demonstrations from {target}: {err}'
            raise DemonstrationError(msg) from err


class AcceptRule:
    """Accept an episode by its length and whether it reached the goal; carries a label.

    ``min_steps`` / ``max_steps`` bound the episode length (inclusive, None = unbounded) and
    ``need_goal`` requires the goal. Called as ``rule(length, reached_goal) -> bool``.
    """

    def __init__(
        self,
        label: str,
        *,
        need_goal: bool = False,
        min_steps: int | None = None,
        max_steps: int | None = None,
    ) -> None:
        self.label = label
        self.need_goal = need_goal
        self.min_steps = min_steps
        self.max_steps = max_steps

    def __call__(self, length: int, reached_goal: bool) -> bool:
        if self.need_goal and not reached_goal:
            return False
        if self.min_steps is not None and length < self.min_steps:
            return False
        return self.max_steps is None or length <= self.max_steps

    def __repr__(self) -> str:
        return (
            f'AcceptRule({self.label!r}, need_goal={self.need_goal}, '
            f'min_steps={self.min_steps}, max_steps={self.max_steps})'
        )


GOOD = AcceptRule('good', need_goal=True, max_steps=300)
"""Thesis: good demonstrations reached the goal within 300 time steps."""

BAD = AcceptRule('bad', need_goal=True, min_steps=500, max_steps=1000)
"""Thesis: bad demonstrations reached the goal, but only within 500-1000 steps."""

RANDOM = AcceptRule('random')
"""Any episode (use with :func:`random_policy`)."""


def random_policy(n_actions: int) -> Policy:
    """A policy choosing uniformly among ``n_actions`` actions with the given generator."""
    if isinstance(n_actions, bool) or not isinstance(n_actions, (int, np.integer)):
        msg = f'n_actions must be an int, got {n_actions!r}'
        raise ConfigError(msg)
    if n_actions < 1:
        msg = f'n_actions must be >= 1, got {n_actions}'
        raise ConfigError(msg)
    count = int(n_actions)

    def policy(obs: np.ndarray, rng: np.random.Generator) -> int:
        return int(rng.integers(count))

    return policy


def _check_count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        msg = f'{name} must be an int >= 1, got {value!r}'
        raise ConfigError(msg)
    return int(value)


def collect(
    env: Env,
    policy: Policy,
    n_states: int,
    *,
    seed: int,
    accept: Callable[[int, bool], bool] | None = None,
    max_episodes: int = 100000,
    quality: str | None = None,
) -> Demonstrations:
    """Run ``policy`` in ``env`` and keep accepted episodes until exactly ``n_states`` states.

    Args:
        env: The environment; its first episode is reset with a seed derived from ``seed``,
            later ones continue its generator.
        policy: ``policy(obs, rng) -> action``; ``rng`` is a generator derived from ``seed``
            (independent of the environment's).
        n_states: Number of states to gather (>= 1); the last episode is cut to fit.
        seed: Seed of the whole collection (same seed, env and policy -> same demonstrations).
        accept: ``accept(length, reached_goal)``; None accepts every episode. An episode
            reached the goal if it terminated, unless its last step's info has a
            ``'reached_goal'`` entry, which is used instead (so that a failure that ends the
            episode, like a dropped ball, does not count).
        max_episodes: Episodes to run at most before giving up.
        quality: Label of the result; defaults to the rule's ``label`` (GOOD -> 'good', ...)
            or 'unlabelled'.

    Raises:
        DemonstrationError: ``max_episodes`` ran without gathering ``n_states`` states, or the
            environment did not end an episode within its ``max_episode_steps``.
    """
    n_states = _check_count('n_states', n_states)
    max_episodes = _check_count('max_episodes', max_episodes)
    label = quality if quality is not None else str(getattr(accept, 'label', 'unlabelled'))
    env_seq, policy_seq = np.random.SeedSequence(seed).spawn(2)
    env_seed = int(env_seq.generate_state(1, dtype=np.uint64)[0])
    rng = np.random.default_rng(policy_seq)
    step_limit = env.spec.max_episode_steps

    chunks: list[np.ndarray] = []
    returns: list[float] = []
    lengths: list[int] = []
    goals: list[bool] = []
    gathered = 0
    for episode in range(max_episodes):
        obs, _ = env.reset(seed=env_seed if episode == 0 else None)
        visited = [np.array(obs, dtype=np.float64)]
        total = 0.0
        reached = False
        ended = False
        for _ in range(step_limit):
            obs, reward, terminated, truncated, info = env.step(policy(obs, rng))
            visited.append(np.array(obs, dtype=np.float64))
            total += float(reward)
            if terminated or truncated:
                reached = bool(info.get('reached_goal', terminated))
                ended = True
                break
        if not ended:
            msg = (
                f'{env.spec.name} did not end an episode within its max_episode_steps '
                f'({step_limit})'
            )
            raise DemonstrationError(msg)
        length = len(visited) - 1
        if accept is not None and not accept(length, reached):
            continue
        keep = min(len(visited), n_states - gathered)
        chunks.append(np.stack(visited[:keep]))
        returns.append(total)
        lengths.append(length)
        goals.append(reached)
        gathered += keep
        if gathered == n_states:
            break
    else:
        msg = (
            f'collected only {gathered} of {n_states} states from {len(chunks)} accepted '
            f'episodes in {max_episodes} episodes'
        )
        raise DemonstrationError(msg)
    index = np.concatenate([np.full(len(c), i, dtype=np.int64) for i, c in enumerate(chunks)])
    return Demonstrations(
        states=np.concatenate(chunks),
        episode_index=index,
        episode_return=np.array(returns),
        episode_length=np.array(lengths, dtype=np.int64),
        reached_goal=np.array(goals, dtype=bool),
        quality=label,
        domain=env.spec.name,
    )


def describe(demos: Demonstrations) -> dict[str, Any]:
    """A small summary (for logs and reports)."""
    return {
        'domain': demos.domain,
        'quality': demos.quality,
        'states': len(demos),
        'episodes': demos.n_episodes,
        'goal_rate': float(demos.reached_goal.mean()),
        'mean_length': float(demos.episode_length.mean()),
        'mean_return': float(demos.episode_return.mean()),
    }
