"""Online learning, one step at a time, for one learner, with a run directory on disk.

:class:`OnlineLearner` is what the ``learner`` ROS node drives: the environment is somewhere
else (a simulator behind topics), so instead of calling ``env.step`` the learner is *given*
each transition. It wraps a :class:`~idrrl_learner.agents.ReuseAgent` with one learner and
follows :func:`idrrl_learner.runner.train` step for step, so that for the same seed and the
same environment it produces the same actions, updates and returns as ``train`` with B = 1
(``test_online.py`` checks this bit for bit):

* ``start_episode(s)`` computes the features and Q-values of ``s`` afresh (the level may have
  changed at the end of the previous episode) and selects the first action;
* ``step(r, s', terminated, truncated)`` updates with ``terminated`` only -- a truncated
  episode ended by the clock, ``s'`` is a real state and is bootstrapped from -- counts whether
  the update left the greedy action at ``s`` unchanged, and either selects the next action from
  the updated ``Q(s', .)`` or, at the end of the episode, applies the IDRRL convergence test
  (``end_episodes``) to the episode's unchanged fraction and returns None.

The only random numbers are the agent's (``agent.select``), drawn in the same order as in
``train``.

Demonstrations (what the reducer of 'idrrl' / 'drrl' is fitted on) come either from a file
(``demonstrations=``) or are collected online: during the first ``demo_episodes`` episodes
(phase ``'demo'``) a Q-learner in the full state space acts and learns, as the thesis gathered
its good and bad demonstrations from Q-learning runs (Sec 4.1.1.2), and every visited state is
kept (the start state and the state after each step, as :func:`~idrrl_learner.demonstrations.
collect` does). After the last demonstration episode the reducer is fitted on those states, the
demonstrations are saved, and the chosen algorithm starts from scratch (phase ``'learn'``); the
Q-learner is discarded. Q-learning rather than a random policy because on the arm a random
policy drops the ball within a second or two and its states cover little of what a learning
policy visits; the demonstration episodes are real learning episodes and are logged like the
others (``phase`` column).

Run directory ``<runs_root>/<run_id>/`` (:mod:`idrrl_learner.run_directory`):

* ``episodes.csv`` -- one row per episode (:mod:`idrrl_learner.episode_log`), appended line by
  line with flush + fsync (an append cannot be atomic; a crash can leave a partial last line,
  which a resumed run terminates with a newline and readers skip). Never truncated.
* ``checkpoint.npz`` -- the agent (:func:`~idrrl_learner.checkpoint.save_agent`), written after
  every episode.
* ``checkpoints/<k>.npz`` (5 digits, e.g. ``checkpoints/00003.npz``) -- with
  ``RunDirectory.keep_checkpoints`` ``'all'`` or ``'N'``: the committed checkpoint taken before
  episode k (after k episodes; ``00000`` is the untrained start), kept for offline replay
  (:meth:`OnlineLearner.at_episode`, :mod:`idrrl_bringup.offline`). ``'N'`` keeps the N newest,
  ``'last'`` (the default) none: then only ``checkpoint.npz`` exists, as before. Each is a hard
  link to (or, where links fail, a copy of) the committed ``checkpoint.npz``, made under a
  temporary name and renamed into place after the commit, so it is never partial.
* ``learner.json`` -- the run's commit record: config, phase, episodes done, and the SHA-256 of
  the checkpoint it belongs to.
* ``demonstrations.npz`` -- the demonstrations the reducer was (or is being) fitted on.

Commit protocol after episode k (so a crash at any point leaves a resumable run):
append the CSV row; save the demonstrations (phase 'demo'); save the agent to the staging file
``.checkpoint.staged.npz`` (atomic); write ``learner.json`` naming the staged file's hash
(atomic: this is the commit); rename the staged file over ``checkpoint.npz``; keep it as
``checkpoints/<k+1>.npz`` (if kept) and drop kept ones beyond N. :meth:`resume` loads whichever
of the two files has the committed hash and changes no file until it succeeded (then it keeps
the resumed checkpoint too, should a crash have come between the rename and the link). A crash
after the CSV row but before the commit leaves a row whose learning was lost; the resumed run
plays that episode number again in a new ``segment`` (readers keep the row of the highest
segment per episode).
"""

from __future__ import annotations

import atexit
import contextlib
import csv
import functools
import hashlib
import inspect
import json
import math
import os
import shutil
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_common.atomic import fsync_dir
from idrrl_common.validation import doc as _doc
from idrrl_common.validation import is_int as _is_int
from idrrl_learner import speed_estimates
from idrrl_learner.agents import DRRLAgent, IDRRLAgent, QLearningAgent, ReuseAgent
from idrrl_learner.atomic import atomic_open
from idrrl_learner.checkpoint import (
    AgentSnapshot,
    load_agent,
    save_agent,
    snapshot_agent,
    write_snapshot,
)
from idrrl_learner.config import (
    DRRLConfig,
    IDRRLConfig,
    QLearningConfig,
    from_flat_dict,
    reading_keys,
    to_flat_dict,
)
from idrrl_learner.demonstrations import Demonstrations
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.episode_log import (
    REASON_ABORTED,
    REASON_TERMINATED,
    REASON_TRUNCATED,
    EpisodeLog,
    EpisodeRecord,
    read_episodes,
)
from idrrl_learner.errors import (
    CheckpointError,
    ConfigError,
    DemonstrationError,
    IdrrlError,
    ReducerError,
    StateError,
)
from idrrl_learner.reducers import Reducer, make_reducer
from idrrl_learner.run_directory import RunDirectory, keep_limit
from idrrl_learner.validation import MAX_ABS_STATE, as_states

ALGOS = ('idrrl', 'drrl', 'q')
PHASE_DEMO = 'demo'
PHASE_LEARN = 'learn'

SIDECAR_FORMAT = 'idrrl-online-run'
SIDECAR_VERSION = 1

DEMO_QUALITY = 'online-q-learning'


@dataclass(frozen=True)
class OnlineConfig:
    """Everything that decides what an online run learns; one family per algorithm.

    The flat dotted names (``idrrl.q.alpha``, ``drrl.d``, ``q.tiles.n_tilings``, ...) are the
    ROS parameter names of the ``learner`` node. Only the family named by ``algo`` is used.
    """

    algo: str = _doc("Algorithm: 'idrrl' (Alg. 4, Q-Value Reuse over d = 1..n), 'drrl' "
                     "(Alg. 3, one fixed d) or 'q' (Q-learning in the full state space).",
                     default='idrrl')
    reducer: str = _doc("Dimensionality reducer of 'idrrl' and 'drrl', fitted on the "
                        "demonstrations: 'pca', 'random' (sparse random projection), ...",
                        default='pca')
    demo_episodes: int = _doc(
        'Without a demonstrations file: episodes acted and learned by a full-space '
        'Q-learner whose visited states become the demonstrations; then the reducer is '
        "fitted and the chosen algorithm starts. 0: a file is required ('q' needs none).",
        default=20)
    seed: int = _doc('Seed of the exploration generator (and of a random-projection reducer).',
                     default=0)
    q: QLearningConfig = _doc("Settings of algo 'q'.", default_factory=QLearningConfig)
    drrl: DRRLConfig = _doc("Settings of algo 'drrl'.", default_factory=DRRLConfig)
    idrrl: IDRRLConfig = _doc("Settings of algo 'idrrl'.", default_factory=IDRRLConfig)
    speed_estimates: bool = _doc(
        'Beyond the thesis: the learner appends its own estimate of each joint speed, '
        '(q_t - q_{t-1}) / 0.01 s for every joint angle of the state (0 at a start), to the '
        "state it learns on: the code's task observes the angles only, and its no-op keeps a "
        "joint's speed (docs/reproduction.md, 'Beyond the thesis: what the code's Q-learner "
        "lacks'). The tiling then needs widths for the added variables.", default=False)

    def __post_init__(self) -> None:
        if not isinstance(self.speed_estimates, bool):
            msg = f'speed_estimates = {self.speed_estimates!r} is invalid: expected true or false'
            raise ConfigError(msg)
        if self.algo not in ALGOS:
            msg = f'algo = {self.algo!r} is invalid: expected one of {", ".join(ALGOS)}'
            raise ConfigError(msg)
        if not isinstance(self.reducer, str) or not self.reducer:
            msg = f'reducer = {self.reducer!r} is invalid: expected a reducer kind name'
            raise ConfigError(msg)
        if not _is_int(self.demo_episodes) or self.demo_episodes < 0:
            msg = f'demo_episodes = {self.demo_episodes!r} is invalid: expected an integer >= 0'
            raise ConfigError(msg)
        if not _is_int(self.seed) or self.seed < 0:
            msg = f'seed = {self.seed!r} is invalid: expected an integer >= 0'
            raise ConfigError(msg)

    @property
    def family(self) -> QLearningConfig | DRRLConfig | IDRRLConfig:
        """The config of the selected algorithm."""
        config: QLearningConfig | DRRLConfig | IDRRLConfig = getattr(self, self.algo)
        return config

    @property
    def q_config(self) -> QLearningConfig:
        """The Q-learning settings of the selected algorithm (also used by the demo phase)."""
        family = self.family
        return family if isinstance(family, QLearningConfig) else family.q

    @property
    def needs_demonstrations(self) -> bool:
        return self.algo != 'q'


def config_from_parameters(requested: dict[str, Any], defaults: dict[str, Any]) -> OnlineConfig:
    """The run's config from ROS parameters: dotted name -> value, with their declared defaults.

    A ROS parameter cannot say whether it was set, so a field of a selected reading's bundle
    (``idrrl.reading: code``) left at its declared default is taken from the bundle; every
    other value is applied as given. Under the code reading a bundle field can therefore be
    set to its text default only by leaving that reading at 'text'.
    """
    kept = dict(requested)
    while True:  # a bundle may name a nested reading (q.reading), whose bundle then counts too
        keys = reading_keys(OnlineConfig, kept)
        narrowed = {k: v for k, v in kept.items()
                    if k not in keys or k not in defaults or v != defaults[k]}
        if narrowed == kept:
            return from_flat_dict(OnlineConfig, kept)
        kept = narrowed


def config_conflicts(saved: OnlineConfig, requested: dict[str, Any],
                     defaults: dict[str, Any]) -> list[str]:
    """Dotted names a resuming caller set to something other than the saved run's value.

    A requested value equal to its default counts as "not set" (the caller cannot tell the
    two apart, e.g. for ROS parameters), so resuming needs no repetition of the run's settings
    but refuses a contradiction.
    """
    saved_flat = to_flat_dict(saved)
    return [f'{key}: requested {value!r}, the run has {saved_flat[key]!r}'
            for key, value in sorted(requested.items())
            if key in saved_flat and value != defaults.get(key) and value != saved_flat[key]]


# At interpreter exit, how long a learner's checkpoint worker may take to finish its commits.
EXIT_COMMIT_TIMEOUT_S = 120.0


def _finish_checkpoints_at_exit(ref: weakref.ref[OnlineLearner]) -> None:
    """atexit: let a learner that was not closed commit the copies handed to its worker (the
    daemon thread would otherwise die with the interpreter, which the protocol survives, but
    the run would lose episodes)."""
    learner = ref()
    if learner is None or learner._bg_thread is None:
        return
    with learner._bg:
        learner._bg_stop = True
        learner._bg.notify_all()
    learner._bg_thread.join(EXIT_COMMIT_TIMEOUT_S)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open('rb') as fh:
        for block in iter(lambda: fh.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


def _build_learning_agent(spec: DomainSpec, config: OnlineConfig, states: np.ndarray
                          ) -> ReuseAgent:
    if config.algo == 'q':
        return QLearningAgent(spec, config.q, 1, config.seed)
    kw: dict[str, Any] = {'seed': config.seed} if config.reducer == 'random' else {}
    if config.reducer in ('pca', 'random'):
        # The author's code fits PCA / the projection on the raw states (standardize False).
        family = config.drrl if config.algo == 'drrl' else config.idrrl
        kw['standardize'] = family.standardize
    try:
        reducer: Reducer = make_reducer(config.reducer, **kw).fit(states)
    except (ReducerError, StateError) as err:
        msg = f'cannot fit reducer {config.reducer!r} on {len(states)} demonstration states: {err}'
        raise ConfigError(msg) from err
    if config.algo == 'drrl':
        return DRRLAgent(spec, config.drrl, reducer, 1, config.seed)
    return IDRRLAgent(spec, config.idrrl, reducer, 1, config.seed)


def _reached_goal(terminated: bool, last_reward: float) -> bool:
    # Termination is the goal in Mountain Car (+100) but a failure on the arm (the ball fell,
    # -1000): only a termination with a positive last reward counts as reaching a goal.
    return terminated and last_reward > 0.0


class OnlineLearner:
    """One learner fed one transition at a time; see the module docstring.

    Args:
        spec: The domain (state width and box, actions, r_max).
        config: What to learn.
        run_dir: Where to keep the run (created; must not exist yet). None keeps nothing on
            disk (no CSV, no checkpoints).
        demonstrations: States to fit the reducer on; None collects them online for
            ``config.demo_episodes`` episodes (only for 'idrrl' and 'drrl').
        clock: Wall clock in seconds for the ``wall_s`` column.

    Raises:
        ConfigError: Inconsistent settings (no demonstrations and ``demo_episodes = 0``,
            demonstrations of another width, an existing run directory, ...).
    """

    # Declared before __init__ assigns them (set first by _init_common).
    agent: ReuseAgent
    _log: EpisodeLog | None

    def __init__(self, spec: DomainSpec, config: OnlineConfig, run_dir: RunDirectory | None = None,
                 *, demonstrations: Demonstrations | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if config.speed_estimates:
            spec = speed_estimates.learner_spec(spec)
        self._init_common(spec, config, run_dir, clock)
        if config.needs_demonstrations:
            make_reducer(config.reducer)  # an unknown kind fails now, not after the demo phase
        if not config.needs_demonstrations:
            self.phase = PHASE_LEARN
            self.agent = _build_learning_agent(spec, config, np.empty((0, spec.n_states)))
        elif demonstrations is not None:
            states = self._check_demonstrations(demonstrations)
            self.phase = PHASE_LEARN
            self.agent = _build_learning_agent(spec, config, states)
        elif config.demo_episodes >= 1:
            self.phase = PHASE_DEMO
            self.agent = QLearningAgent(spec, config.q_config, 1, config.seed)
        else:
            msg = (f"algo {config.algo!r} needs demonstrations: give a demonstrations file or "
                   'set demo_episodes >= 1')
            raise ConfigError(msg)
        if run_dir is not None:
            try:
                run_dir.path.mkdir(parents=True, exist_ok=False)
            except FileExistsError as err:
                msg = (f'run directory {run_dir.path} already exists: resume it, or choose '
                       'another run_id')
                raise ConfigError(msg) from err
            if demonstrations is not None and config.needs_demonstrations:
                demonstrations.save(run_dir.demonstrations)
            self._log = EpisodeLog(run_dir.episodes_csv)
            # A checkpoint of episode 0 makes the run resumable from the start.
            self.checkpoint()

    def _init_common(self, spec: DomainSpec, config: OnlineConfig, run_dir: RunDirectory | None,
                     clock: Callable[[], float]) -> None:
        self.spec = spec   # the learner's (with the speed estimates, if any)
        self.config = config
        # The states given to start_episode / step are the task's: the estimator appends the
        # speed estimates (config.speed_estimates) or there is none.
        self._speeds = speed_estimates.SpeedEstimator(spec) if config.speed_estimates else None
        self.n_input = spec.n_states if self._speeds is None else self._speeds.n_in
        self.run_dir = run_dir
        self.run_id = run_dir.run_id if run_dir is not None else ''
        self._clock = clock
        self.phase = PHASE_LEARN
        self.episodes_done = 0
        self.total_steps = 0
        self.segment = 0
        self.created_utc = datetime.now(UTC).isoformat(timespec='seconds')
        self.last_record: EpisodeRecord | None = None
        self.orphan_rows = 0
        self._log = None
        self._unsaved = False
        # With background_checkpoints (the node's checkpoint_background) each checkpoint is a
        # copy of the agent taken at once and committed by one worker thread (the same files,
        # the same protocol), so that the next episode starts without waiting for the disk
        # (an fsync-bound commit takes ~40 ms here, longer than a short episode). After an
        # episode the copy is taken only if the worker is ready for it (_episode_checkpoint);
        # an explicit checkpoint() always hands one over (replacing one still waiting: the
        # newer holds all the older learned). With kept checkpoints ('all' or N) every
        # episode's copy is committed, one at a time. close() commits the rest and waits.
        self.background_checkpoints = False
        # ... and at most one copy per this many seconds after an episode (the episodes in
        # between are saved by the next; 0: whenever the worker is idle): a disk that commits
        # as fast as short episodes end keeps a core busy writing, and each copy costs the
        # step that takes it ~1-3 ms.
        self.background_min_interval_s = 1.0
        self._bg_ready_at = 0.0  # time.monotonic() from which the worker takes the next copy
        self._bg = threading.Condition()
        self._bg_job: tuple[Any, ...] | None = None  # the newest copy not yet being written
        self._bg_busy = False  # the worker is writing a copy
        self._bg_error: tuple[int, BaseException] | None = None  # a failed commit's
        self._bg_thread: threading.Thread | None = None
        self._bg_stop = False
        self._exit_hook: Callable[[], None] | None = None
        # Checkpoint after every this-many episodes (the node's checkpoint_every); the run's
        # end and a shutdown checkpoint whatever was not saved.
        self.checkpoint_every = 1
        # Human feedback (Sec 5.2): shaping(s, a, r, s') -> the reward learned from, e.g.
        # feedback.ShapedReward(...).one; None learns from r. Set by the owner (the node swaps
        # it when new feedback is ready); feedback_samples is logged per episode in the CSV.
        # shaping(state, action, reward, next_state, *, terminated) -> learned-from reward
        self.shaping: Callable[..., float] | None = None
        self._shaping_checked: object = None
        self._shaping_kw = False
        self.feedback_samples = 0
        self._s = np.zeros(spec.n_states)
        self._s_task = np.zeros(self.n_input)
        self._ep_shaped_return = 0.0
        # Demonstrations collected in phase 'demo'.
        self._demo_chunks: list[np.ndarray] = []
        self._demo_returns: list[float] = []
        self._demo_lengths: list[int] = []
        self._demo_goals: list[bool] = []
        # The running episode.
        self._in_episode = False
        self._feats: Any = None
        self._q = np.empty((1, spec.n_actions))
        self._action = 0
        self._ep_return = 0.0
        self._ep_len = 0
        self._ep_unchanged = 0
        self._ep_states: list[np.ndarray] = []
        self._ep_wall0 = 0.0
        self._ep_stamp0: int | None = None
        self._ep_stamp: int | None = None
        self._ep_source: int | None = None

    def _check_demonstrations(self, demos: Demonstrations) -> np.ndarray:
        states = np.asarray(demos.states)
        if states.shape[1] != self.spec.n_states:
            msg = (f'demonstrations have {states.shape[1]} state variables, {self.spec.name} '
                   f'has {self.spec.n_states}')
            raise ConfigError(msg)
        if demos.domain != self.spec.name:
            msg = f'demonstrations are of domain {demos.domain!r}, expected {self.spec.name!r}'
            raise ConfigError(msg)
        return states

    # --- state --------------------------------------------------------------------------------

    @property
    def in_episode(self) -> bool:
        return self._in_episode

    @property
    def current_dim(self) -> int:
        """The dimension the acting agent learns in now."""
        return int(self.agent.current_dim[0])

    @property
    def demo_states(self) -> int:
        """Demonstration states collected so far (phase 'demo')."""
        return sum(len(c) for c in self._demo_chunks)

    @property
    def unsaved(self) -> bool:
        """True if an episode ended since the last successful checkpoint (a background one
        counts once committed)."""
        with self._bg:
            return (self._unsaved or self._bg_job is not None or self._bg_busy
                    or self._bg_error is not None)

    # --- acting and learning --------------------------------------------------------------------

    def start_episode(self, state: object, *, stamp_ns: int | None = None,
                      source_episode: int | None = None) -> int:
        """Begin an episode in ``state``; returns the first action.

        Raises:
            StateError: ``state`` has the wrong width or non-finite values.
            IdrrlError: An episode is already running (finish it with :meth:`step` or
                :meth:`abort_episode`).
        """
        if self._in_episode:
            msg = ('start_episode called while episode '
                   f'{self.episodes_done} is running; step it to its end or abort_episode()')
            raise IdrrlError(msg)
        s = as_states(state, self.n_input, max_abs=MAX_ABS_STATE).reshape(1, -1)
        self._s_task = s[0].copy()
        if self._speeds is not None:
            s = self._speeds.start(s[0]).reshape(1, -1)
        # Fresh features: the previous episode's end may have moved the learner up a level;
        # no eligibility trace outlives its episode (an aborted one's included).
        self.agent.clear_traces()
        self._feats = self.agent.features(s)
        self._q = self.agent.q_values(self._feats)
        self._action = int(self.agent.select(self._q)[0])
        self._in_episode = True
        self._s = s[0].copy()
        self._ep_return = 0.0
        self._ep_shaped_return = 0.0
        self._ep_len = 0
        self._ep_unchanged = 0
        self._ep_states = [s[0].copy()] if self.phase == PHASE_DEMO else []
        self._ep_wall0 = self._clock()
        self._ep_stamp0 = self._ep_stamp = stamp_ns
        self._ep_source = source_episode
        return self._action

    def step(self, reward: float, next_state: object, terminated: bool, truncated: bool, *,
             stamp_ns: int | None = None) -> int | None:
        """Learn from the transition of the last action; returns the next action, or None.

        None means the episode ended (``terminated`` or ``truncated``): it was recorded, the
        convergence test applied, and (with a run directory) the run checkpointed.

        Raises:
            StateError: ``next_state`` or ``reward`` is invalid (nothing was learned).
            IdrrlError: No episode is running.
            CheckpointError: The episode ended but could not be written to disk; the learner
                itself is consistent (the episode is finished) and :meth:`checkpoint` may be
                retried.
        """
        if not self._in_episode:
            msg = 'step called without a running episode; call start_episode first'
            raise IdrrlError(msg)
        try:
            r = float(reward)
        except (TypeError, ValueError) as err:
            msg = f'reward must be a number, got {reward!r}'
            raise StateError(msg) from err
        if not np.isfinite(r):
            msg = f'reward must be finite, got {r}'
            raise StateError(msg)
        if abs(r) > MAX_ABS_STATE:
            msg = (f'reward = {r:g} is implausible: expected within +-{MAX_ABS_STATE:g} '
                   '(validation.MAX_ABS_STATE)')
            raise StateError(msg)
        s2 = as_states(next_state, self.n_input, 'next_state',
                       max_abs=MAX_ABS_STATE).reshape(1, -1)
        s2_task = s2[0].copy()
        term = bool(terminated)
        r_learn = r
        if self.shaping is not None:
            # Feedback is about the task's states, not the learner's estimates.
            r_learn = float(self._call_shaping(self._s_task, self._action, r, s2_task, term))
            if not math.isfinite(r_learn):
                msg = f'the shaping hook returned {r_learn} for reward {r}: expected finite'
                raise StateError(msg)
        if self._speeds is not None:
            s2 = self._speeds.step(s2_task).reshape(1, -1)
        self._s_task = s2_task
        agent = self.agent
        # Terminated only, never terminated | truncated: a truncated s2 is bootstrapped from.
        # observe: the tiles and values of s2 and the update, one compiled call where it can.
        feats2, _, res = agent.observe(self._feats, self._q, np.array([self._action]),
                                       np.array([r_learn]), s2, np.array([term]))
        self._s = s2[0].copy()
        self._ep_return += r
        self._ep_shaped_return += r_learn
        self._ep_len += 1
        self._ep_unchanged += int(res.greedy_unchanged[0])
        self.total_steps += 1
        self._ep_stamp = stamp_ns
        if self.phase == PHASE_DEMO:
            self._ep_states.append(s2[0].copy())
        if term or truncated:
            frac = self._ep_unchanged / max(self._ep_len, 1)
            dim = self.current_dim
            # Alg. 4 lines 18-25: the convergence test of the episode just ended.
            agent.end_episodes(np.array([True]), np.array([frac]))
            reason = REASON_TERMINATED if term else REASON_TRUNCATED
            self._finish(reason, dim, frac, _reached_goal(term, r))
            return None
        # q_next holds Q(s2, .) after the update: the values the next action is chosen from.
        self._q = res.q_next
        self._feats = feats2
        self._action = int(agent.select(self._q)[0])
        return self._action

    def replace_action(self, action: int) -> None:
        """Act with ``action`` instead of the action just returned; the next step learns it.

        For replaying recorded commands (:mod:`idrrl_bringup.offline`): after a mismatch the
        replayed learner follows the recorded trajectory. The random draws are not affected.

        Raises:
            IdrrlError: No episode is running.
            StateError: ``action`` is not one of the domain's actions.
        """
        if not self._in_episode:
            msg = 'replace_action called without a running episode'
            raise IdrrlError(msg)
        if not _is_int(action) or not 0 <= action < self.spec.n_actions:
            msg = f'action = {action!r} is invalid: expected 0..{self.spec.n_actions - 1}'
            raise StateError(msg)
        self._action = int(action)

    def _call_shaping(self, s: np.ndarray, a: int, r: float, s2: np.ndarray,
                      term: bool) -> float:
        """``self.shaping`` of one step, given ``terminated=`` if it takes it (checked once
        per hook: ShapedReward.one does, an older four-argument hook does not)."""
        hook = self.shaping
        assert hook is not None
        if self._shaping_checked is not hook:
            try:
                params = inspect.signature(hook).parameters
                self._shaping_kw = 'terminated' in params or any(
                    p.kind is p.VAR_KEYWORD for p in params.values())
            except (TypeError, ValueError):
                self._shaping_kw = False
            self._shaping_checked = hook
        if self._shaping_kw:
            return float(hook(s, a, r, s2, terminated=term))
        return float(hook(s, a, r, s2))

    def abort_episode(self, reason: str = REASON_ABORTED) -> EpisodeRecord | None:
        """End the running episode without an outcome (e.g. the simulator was reset).

        The updates of its steps stay learned and the episode is recorded and numbered, but
        it does not enter the convergence test: it has no last transition. Returns the record,
        or None if no episode was running.
        """
        if not self._in_episode:
            return None
        frac = self._ep_unchanged / max(self._ep_len, 1)
        self._finish(reason, self.current_dim, frac, False)
        return self.last_record

    def _finish(self, reason: str, dim: int, frac: float, reached: bool) -> None:
        self._in_episode = False
        wall = self._clock() - self._ep_wall0
        sim = (None if self._ep_stamp0 is None or self._ep_stamp is None
               else (self._ep_stamp - self._ep_stamp0) * 1e-9)
        record = EpisodeRecord(self.episodes_done, self.segment, self.phase, self.agent.kind,
                               self._ep_source, self._ep_return, self._ep_len, dim, frac, reason,
                               wall, sim, self.total_steps, self._ep_shaped_return,
                               int(self.feedback_samples))
        self.last_record = record
        self.episodes_done += 1
        self._unsaved = True
        if self.phase == PHASE_DEMO:
            self._demo_chunks.append(np.stack(self._ep_states))
            self._demo_returns.append(self._ep_return)
            self._demo_lengths.append(self._ep_len)
            self._demo_goals.append(reached)
            self._ep_states = []
        io_errors: list[str] = []
        fit_error = ''
        if self._log is not None:
            try:
                self._log.append(record)
            except OSError as err:
                io_errors.append(f'CSV row not written: {err}')
        if self.phase == PHASE_DEMO:
            self._save_demonstrations(io_errors)
            if len(self._demo_chunks) >= self.config.demo_episodes:
                try:
                    self.agent = _build_learning_agent(self.spec, self.config,
                                                       np.concatenate(self._demo_chunks))
                    self.phase = PHASE_LEARN
                except ConfigError as err:
                    # Stay in the demonstration phase: more states may make the fit possible.
                    fit_error = f'{err}; collecting one more demonstration episode'
        # Every checkpoint_every-th episode (and at the end of the demonstrations): a table of
        # 10^8 weights takes longer to write than a short episode takes to run. The episodes
        # after the last checkpoint are the CSV's orphan rows on a resume, and run again.
        if self.run_dir is not None and (self.episodes_done % self.checkpoint_every == 0
                                         or self.phase != record.phase):
            try:
                self._episode_checkpoint()
            except (OSError, CheckpointError) as err:
                io_errors.append(f'checkpoint not written: {err}')
        if io_errors:
            msg = f'episode {record.episode} ended but ' + '; '.join(io_errors + [fit_error])
            raise CheckpointError(msg.rstrip('; '))
        if fit_error:
            raise ReducerError(f'episode {record.episode} ended the demonstration phase but '
                               f'{fit_error}')

    def _save_demonstrations(self, errors: list[str]) -> None:
        if self.run_dir is None:
            return
        try:
            self.demonstrations().save(self.run_dir.demonstrations, overwrite=True)
        except (OSError, DemonstrationError) as err:
            errors.append(f'demonstrations not written: {err}')

    def demonstrations(self) -> Demonstrations:
        """The demonstrations collected online so far (phase 'demo', or the completed set)."""
        if not self._demo_chunks:
            msg = 'no demonstration episodes have been collected'
            raise DemonstrationError(msg)
        index = np.concatenate([np.full(len(c), i, dtype=np.int64)
                                for i, c in enumerate(self._demo_chunks)])
        return Demonstrations(states=np.concatenate(self._demo_chunks), episode_index=index,
                              episode_return=np.array(self._demo_returns, dtype=np.float64),
                              episode_length=np.array(self._demo_lengths, dtype=np.int64),
                              reached_goal=np.array(self._demo_goals, dtype=bool),
                              quality=DEMO_QUALITY, domain=self.spec.name)

    # --- persistence ---------------------------------------------------------------------------

    def _sidecar(self, digest: str) -> dict[str, Any]:
        return {
            'format': SIDECAR_FORMAT,
            'format_version': SIDECAR_VERSION,
            'run_id': self.run_id,
            'domain': self.spec.name,
            'created_utc': self.created_utc,
            'updated_utc': datetime.now(UTC).isoformat(timespec='seconds'),
            'config': to_flat_dict(self.config),
            'phase': self.phase,
            'agent_kind': self.agent.kind,
            'episodes_done': self.episodes_done,
            'total_steps': self.total_steps,
            'segment': self.segment,
            'demo_episodes_done': len(self._demo_chunks),
            'current_dim': self.current_dim,
            'checkpoint_sha256': digest,
        }

    def _write_sidecar(self, run_dir: RunDirectory, meta: dict[str, Any]) -> None:
        with atomic_open(run_dir.sidecar, 'w', overwrite=True) as fh:
            json.dump(meta, fh, indent=1, sort_keys=True)
            fh.write('\n')

    def checkpoint(self) -> Path:
        """Write the agent and the run's commit record (see the module docstring).

        Called after every episode; call it yourself only to retry after a failure. With an
        episode running, the weights include that episode's updates so far while the episode
        count does not include it. With :attr:`background_checkpoints` the commit of a copy
        taken now happens in a worker thread and this returns at once (after waiting for the
        commit still in flight, if any: a failure of that one is raised here, and this
        checkpoint is then not taken).

        Raises:
            CheckpointError, OSError: the checkpoint (or, in the background, the previous one)
                was not written; the run keeps its last committed checkpoint.
        """
        if self.run_dir is None:
            msg = 'this learner has no run directory to checkpoint to'
            raise ConfigError(msg)
        self._raise_background_error()
        rd = self.run_dir
        meta = self._sidecar('')
        keep = None if self._in_episode else self.episodes_done
        if not self.background_checkpoints:
            self._wait_idle()  # a commit of the worker's must not interleave with this one
            save_agent(self.agent, rd.staged_checkpoint, overwrite=True)
            self._commit(rd, meta, keep)
            self._unsaved = False
            return rd.checkpoint
        if keep_limit(rd.keep_checkpoints) != 0:
            self._wait_idle()  # each kept checkpoint is one episode's: commit every copy
        snap = snapshot_agent(self.agent)  # copies: the agent learns on while it is written
        with self._bg:
            self._bg_job = (rd, snap, meta, keep, self.episodes_done)
            if self._bg_thread is None:
                self._bg_stop = False
                # A daemon thread, so that a learner never closed does not hold its process
                # at exit; the exit hook lets it finish the commit in flight first.
                self._bg_thread = threading.Thread(target=self._bg_run, name='checkpoint',
                                                   daemon=True)
                self._bg_thread.start()
                # One hook per learner (unregister removes every registration equal to it).
                self._exit_hook = functools.partial(_finish_checkpoints_at_exit,
                                                    weakref.ref(self))
                atexit.register(self._exit_hook)
            self._bg.notify_all()
        self._unsaved = False
        return rd.checkpoint

    def _bg_run(self) -> None:
        """The checkpoint worker: commit the newest copy, until told to stop with none left."""
        while True:
            with self._bg:
                while self._bg_job is None and not self._bg_stop:
                    self._bg.wait()
                if self._bg_job is None:
                    return
                job, self._bg_job = self._bg_job, None
                self._bg_busy = True
            rd, snap, meta, keep, episodes = job
            try:
                self._write_and_commit(rd, snap, meta, keep)
            except (OSError, CheckpointError) as err:
                with self._bg:
                    self._bg_error = (episodes, err)
            finally:
                with self._bg:
                    self._bg_busy = False
                    self._bg_ready_at = time.monotonic() + self.background_min_interval_s
                    self._bg.notify_all()

    def _wait_idle(self) -> None:
        with self._bg:
            while self._bg_job is not None or self._bg_busy:
                self._bg.wait()

    def _episode_checkpoint(self) -> None:
        """The checkpoint after an episode. In the background, with no checkpoint kept per
        episode, a copy is taken only when the worker is ready for one (idle, and
        :attr:`background_min_interval_s` after its last commit): the episodes in between stay
        unsaved, and the next copy (or :meth:`close`) holds them."""
        rd = self.run_dir
        if self.background_checkpoints and rd is not None and keep_limit(
                rd.keep_checkpoints) == 0:
            self._raise_background_error()
            with self._bg:
                if (self._bg_job is not None or self._bg_busy
                        or time.monotonic() < self._bg_ready_at):
                    return
        self.checkpoint()

    def _write_and_commit(self, rd: RunDirectory, snap: AgentSnapshot, meta: dict[str, Any],
                          keep: int | None) -> None:
        write_snapshot(snap, rd.staged_checkpoint, overwrite=True)
        self._commit(rd, meta, keep)

    def _commit(self, rd: RunDirectory, meta: dict[str, Any], keep: int | None) -> None:
        """Commit the staged checkpoint: its hash in learner.json, then the rename; keep it as
        ``checkpoints/<keep>.npz`` (None: taken mid-episode, not kept)."""
        meta['checkpoint_sha256'] = _sha256(rd.staged_checkpoint)
        self._write_sidecar(rd, meta)  # the commit
        os.replace(rd.staged_checkpoint, rd.checkpoint)
        fsync_dir(rd.path)
        # Only between episodes: a mid-episode save must not replace "before episode k".
        if keep is not None:
            self._keep_checkpoint(rd, rd.checkpoint, keep)

    def flush(self) -> None:
        """Wait until the background worker has committed every copy handed to it.

        Raises:
            CheckpointError: a background commit failed (the run keeps the commit before it;
                the learner counts its episodes as not saved, so that the next checkpoint
                takes them again).
        """
        self._wait_idle()
        self._raise_background_error()

    def _raise_background_error(self) -> None:
        with self._bg:
            failed, self._bg_error = self._bg_error, None
        if failed is not None:
            episodes, err = failed
            self._unsaved = True
            msg = f'the background checkpoint after episode {episodes} was not written: {err}'
            raise CheckpointError(msg) from err

    def _keep_checkpoint(self, rd: RunDirectory, committed: Path, episodes: int) -> None:
        """Keep ``committed`` as ``checkpoints/<episodes>.npz``; prune beyond the limit."""
        limit = keep_limit(rd.keep_checkpoints)
        if limit == 0:
            return
        target = rd.episode_checkpoint(episodes)
        tmp = target.with_name(f'.{target.name}.tmp')
        try:
            rd.checkpoints_dir.mkdir(exist_ok=True)
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            try:
                # A second name for the committed file: no copy of (possibly) 100+ MB. Safe
                # because checkpoint.npz is only ever replaced by rename, never rewritten.
                os.link(committed, tmp)
            except OSError:
                shutil.copyfile(committed, tmp)
                with tmp.open('rb+') as fh:
                    os.fsync(fh.fileno())
            os.replace(tmp, target)
            if limit is not None:
                for old in list(rd.kept_checkpoints().values())[:-limit]:
                    old.unlink()
            fsync_dir(rd.checkpoints_dir)
        except OSError as err:
            msg = (f'the run is committed, but its checkpoint before episode '
                   f'{episodes} was not kept as {target}: {err}')
            raise CheckpointError(msg) from err

    def close(self) -> None:
        """Commit what the background checkpoints have not yet taken, wait for the worker,
        then close the CSV file.

        Raises:
            CheckpointError: that checkpoint failed (the CSV is closed all the same).
        """
        try:
            if (self.background_checkpoints and self.run_dir is not None
                    and self._bg_thread is not None and self._unsaved):
                self.checkpoint()
            self.flush()
        finally:
            with self._bg:
                self._bg_stop = True
                self._bg.notify_all()
            if self._bg_thread is not None:
                self._bg_thread.join()
                self._bg_thread = None
                if self._exit_hook is not None:
                    atexit.unregister(self._exit_hook)
                    self._exit_hook = None
            if self._log is not None:
                self._log.close()
                self._log = None

    @staticmethod
    def saved_config(run_dir: RunDirectory) -> OnlineConfig:
        """The config of a run, read from its ``learner.json`` (nothing is changed)."""
        meta = _read_sidecar(run_dir)
        try:
            config: OnlineConfig = from_flat_dict(OnlineConfig, meta['config'])
        except (AttributeError, KeyError, TypeError, ValueError, ConfigError) as err:
            msg = f'{run_dir.sidecar} is not a valid run record: {err}'
            raise CheckpointError(msg) from err
        return config

    @classmethod
    def resume(cls, run_dir: RunDirectory, *, expected_spec: DomainSpec | None = None,
               clock: Callable[[], float] = time.monotonic) -> OnlineLearner:
        """Reload a run from its last committed checkpoint and continue its numbering.

        No file is changed unless the whole state loaded; then ``learner.json`` is rewritten
        with the new segment number and the CSV is opened for appending.

        Raises:
            CheckpointError: The run is missing, its files are corrupt, disagree with each
                other, or are for another domain than ``expected_spec``.
        """
        meta = _read_sidecar(run_dir)
        try:
            config = from_flat_dict(OnlineConfig, meta['config'])
            phase = meta['phase']
            episodes_done = int(meta['episodes_done'])
            total_steps = int(meta['total_steps'])
            segment = int(meta['segment'])
            demo_done = int(meta['demo_episodes_done'])
            digest = str(meta['checkpoint_sha256'])
            kind = str(meta['agent_kind'])
            created = str(meta.get('created_utc', ''))
        except (AttributeError, KeyError, TypeError, ValueError, ConfigError) as err:
            msg = f'{run_dir.sidecar} is not a valid run record: {err}'
            raise CheckpointError(msg) from err
        if phase not in (PHASE_DEMO, PHASE_LEARN) or min(episodes_done, total_steps, segment,
                                                         demo_done) < 0:
            msg = f'{run_dir.sidecar} is not a valid run record: phase {phase!r}, counts {meta}'
            raise CheckpointError(msg)
        path = _committed_checkpoint(run_dir, digest)
        if expected_spec is not None and config.speed_estimates:
            expected_spec = speed_estimates.learner_spec(expected_spec)
        if phase == PHASE_DEMO:
            expected_cfg: Any = config.q_config
        else:
            expected_cfg = config.family
        agent = load_agent(path, expected_config=expected_cfg, expected_spec=expected_spec)
        want_kind = 'q' if phase == PHASE_DEMO else config.algo
        if agent.kind != kind or agent.kind != want_kind or agent.num_learners != 1:
            msg = (f'{path} holds a {agent.kind!r} agent with {agent.num_learners} learners; '
                   f'{run_dir.sidecar} expects one {want_kind!r} learner')
            raise CheckpointError(msg)
        demos: Demonstrations | None = None
        if phase == PHASE_DEMO and demo_done > 0:
            try:
                demos = Demonstrations.load(run_dir.demonstrations)
            except DemonstrationError as err:
                msg = f'cannot resume the demonstration phase of {run_dir.path}: {err}'
                raise CheckpointError(msg) from err
            if demos.n_episodes < demo_done:
                msg = (f'{run_dir.demonstrations} holds {demos.n_episodes} episodes, '
                       f'{run_dir.sidecar} counts {demo_done}')
                raise CheckpointError(msg)
        learner = cls.__new__(cls)
        learner._init_common(agent.spec, config, run_dir, clock)
        learner.run_id = str(meta.get('run_id') or run_dir.run_id)
        learner.created_utc = created or learner.created_utc
        learner.agent = agent
        learner.phase = phase
        learner.episodes_done = episodes_done
        learner.total_steps = total_steps
        learner.segment = segment + 1
        if demos is not None:
            # Episodes after the committed count belong to an episode whose commit was lost.
            for i in range(demo_done):
                sel = demos.episode_index == i
                learner._demo_chunks.append(np.array(demos.states[sel]))
                learner._demo_returns.append(float(demos.episode_return[i]))
                learner._demo_lengths.append(int(demos.episode_length[i]))
                learner._demo_goals.append(bool(demos.reached_goal[i]))
        if run_dir.episodes_csv.exists():
            try:
                rows = read_episodes(run_dir.episodes_csv)
            except (OSError, UnicodeDecodeError, csv.Error) as err:
                msg = f'cannot read {run_dir.episodes_csv}: {err}'
                raise CheckpointError(msg) from err
            learner.orphan_rows = sum(1 for r in rows if int(r['episode']) >= episodes_done)
        learner._log = EpisodeLog(run_dir.episodes_csv)
        try:
            learner._write_sidecar(run_dir, learner._sidecar(digest))
            # The resumed state is "before episode episodes_done": keep it if it is not yet.
            if not run_dir.episode_checkpoint(episodes_done).exists():
                learner._keep_checkpoint(run_dir, path, episodes_done)
        except BaseException:
            learner.close()
            raise
        return learner

    @classmethod
    def at_episode(cls, run_dir: RunDirectory, episode: int, *,
                   expected_spec: DomainSpec | None = None,
                   clock: Callable[[], float] = time.monotonic) -> OnlineLearner:
        """A detached copy of the run's learner as it was before ``episode`` (0-based).

        Loaded from ``checkpoints/<episode>.npz`` (kept with ``keep_checkpoints`` 'all' or N),
        or from the committed checkpoint if the run has done exactly ``episode`` episodes, with
        the run's config (``learner.json``) and, in the demonstration phase, the demonstration
        episodes before ``episode``. The checkpoint holds the exploration generator's state, so
        given the transitions of the recorded episode it selects the very actions the run
        selected (:mod:`idrrl_bringup.offline`). It has no run directory: nothing is written.
        ``total_steps`` is counted from ``episodes.csv`` (0 without it); ``segment`` is 0.

        Raises:
            CheckpointError: No checkpoint of that episode was kept, or the run's files are
                missing, corrupt, or disagree with each other or ``expected_spec``.
        """
        if not _is_int(episode) or episode < 0:
            msg = f'episode = {episode!r} is invalid: expected an integer >= 0'
            raise CheckpointError(msg)
        meta = _read_sidecar(run_dir)
        config = cls.saved_config(run_dir)
        path = run_dir.episode_checkpoint(episode)
        if not path.is_file():
            if meta.get('episodes_done') != episode:
                kept = sorted(run_dir.kept_checkpoints())
                msg = (f'the run {run_dir.path} kept no checkpoint from before episode '
                       f'{episode} ({path.name} is missing; kept: {kept or "none"}, committed: '
                       f'before episode {meta.get("episodes_done")!r}); record the run with '
                       "keep_checkpoints 'all'")
                raise CheckpointError(msg)
            path = _committed_checkpoint(run_dir, str(meta.get('checkpoint_sha256')))
        agent = load_agent(path, expected_spec=expected_spec)
        # A full-space Q-learner of an algorithm that needs demonstrations: the demo phase.
        demo = config.needs_demonstrations and agent.kind == 'q'
        want_kind = 'q' if demo else config.algo
        expected_cfg = config.q_config if demo else config.family
        saved_cfg = getattr(agent, 'cfg', None)
        if agent.kind != want_kind or agent.num_learners != 1 or saved_cfg != expected_cfg:
            msg = (f'{path} holds a {agent.kind!r} agent with {agent.num_learners} learners '
                   f'and another config than {run_dir.sidecar} gives for one {want_kind!r} '
                   'learner')
            raise CheckpointError(msg)
        learner = cls.__new__(cls)
        learner._init_common(agent.spec, config, None, clock)
        learner.run_id = str(meta.get('run_id') or run_dir.run_id)
        learner.agent = agent
        learner.phase = PHASE_DEMO if demo else PHASE_LEARN
        learner.episodes_done = episode
        if demo and episode > 0:
            try:
                demos = Demonstrations.load(run_dir.demonstrations)
            except DemonstrationError as err:
                msg = f'cannot restore the demonstration phase of {run_dir.path}: {err}'
                raise CheckpointError(msg) from err
            if demos.n_episodes < episode:
                msg = (f'{run_dir.demonstrations} holds {demos.n_episodes} episodes, episode '
                       f'{episode} of the demonstration phase needs {episode}')
                raise CheckpointError(msg)
            for i in range(episode):
                sel = demos.episode_index == i
                learner._demo_chunks.append(np.array(demos.states[sel]))
                learner._demo_returns.append(float(demos.episode_return[i]))
                learner._demo_lengths.append(int(demos.episode_length[i]))
                learner._demo_goals.append(bool(demos.reached_goal[i]))
        if run_dir.episodes_csv.exists():
            try:
                rows = read_episodes(run_dir.episodes_csv)
            except (OSError, UnicodeDecodeError, csv.Error) as err:
                msg = f'cannot read {run_dir.episodes_csv}: {err}'
                raise CheckpointError(msg) from err
            # A replayed episode (a resume after a lost commit) counts once: its last row.
            steps = {int(r['episode']): int(r['steps']) for r in rows}
            learner.total_steps = sum(n for k, n in steps.items() if k < episode)
        return learner


def _read_sidecar(run_dir: RunDirectory) -> dict[str, Any]:
    path = run_dir.sidecar
    if not run_dir.path.is_dir():
        msg = f'run directory {run_dir.path} does not exist'
        raise CheckpointError(msg)
    try:
        meta = json.loads(path.read_text(encoding='utf-8'))
    except FileNotFoundError as err:
        msg = f'{path} does not exist: {run_dir.path} is not a run directory'
        raise CheckpointError(msg) from err
    except (OSError, UnicodeDecodeError, ValueError) as err:
        msg = f'{path} is corrupt: {err}'
        raise CheckpointError(msg) from err
    if not isinstance(meta, dict) or meta.get('format') != SIDECAR_FORMAT:
        msg = f'{path} is not a run record (format {SIDECAR_FORMAT!r} expected)'
        raise CheckpointError(msg)
    if meta.get('format_version') != SIDECAR_VERSION:
        msg = (f'{path} has format version {meta.get("format_version")!r}; this build reads '
               f'version {SIDECAR_VERSION}')
        raise CheckpointError(msg)
    return meta


def _committed_checkpoint(run_dir: RunDirectory, digest: str) -> Path:
    """The checkpoint file whose content ``learner.json`` committed."""
    seen = []
    for path in (run_dir.checkpoint, run_dir.staged_checkpoint):
        if path.is_file():
            got = _sha256(path)
            if got == digest:
                # The staged file matches only after a crash between the commit and the rename.
                return path
            seen.append(f'{path.name} has sha256 {got[:12]}...')
    found = '; '.join(seen) if seen else 'no checkpoint file exists'
    msg = (f'no checkpoint in {run_dir.path} matches {run_dir.sidecar.name} (sha256 '
           f'{digest[:12]}...): {found}; the checkpoint is corrupt or from another run')
    raise CheckpointError(msg)

