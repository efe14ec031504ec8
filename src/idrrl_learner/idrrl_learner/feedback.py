"""The human-feedback function H of Sec 5.2: reel annotations -> H(s) -> shaped reward r + w H(s').

Pure: no rclpy, no Qt, no bag reading (the states of an episode come from a *source*, see
:mod:`idrrl_learner.feedback_bags` for the one that reads episode bags).

From annotations to samples
    An :class:`~idrrl_interfaces.annotations.Annotation` names a run, an episode and a span
    ``[start_ns, end_ns]`` of the episode's bag time. The source returns the episode's recorded
    states as :class:`EpisodeStates` (log time of each state, the state, the action taken in it
    if recorded, and the episode's time range). The span covers the state shown at its start
    (the latest state stamped at or before ``start_ns``, as the reel's robot view shows it) and
    every state stamped in ``(start_ns, end_ns]`` (:func:`span_indices`). Each covered state
    becomes one sample ``(state, action, human reward)``.

H over the state space (generalisation)
    H has its own tile coder over the chosen state variables (``variables``), with
    ``n_tilings`` tilings of ``round(1 / width)`` tiles per variable: ``width`` is the tile
    width as a fraction of each variable's range. Each tile holds the *mean* human reward of
    the samples that fall in it (0 if none), and::

        H(s) = (1 / n_tilings) * sum over tilings t of  mean_reward[tile_t(s)]

    so at a sample H is its reward (if no other sample shares its tiles), it falls off
    linearly over about one tile width around the samples (fewer tilings share a tile), and
    it is exactly 0 one tile width or more away from every sample in any chosen variable (no
    tiling shares a tile). Overlapping feedback is averaged, not summed, so ``|H|`` never
    exceeds the largest ``|reward|`` given. With ``target='state_action'`` the tiles hold one
    mean per action: H(s, a) uses only samples of that action (a sample whose action is not
    recorded counts for every action).

    H is rebuilt from scratch from the current annotations whenever they change, so the
    result depends only on the current set, never on the order or the number of times sets
    arrived.

Integration (``integration``)
    * ``'shaping'`` (the thesis's "standard reward shaping": "every learning step, we add the
      human feedback to the domain reward"): the learner updates with
      ``r + w * H(s')`` (state feedback; ``s'`` is the state the step led to) or
      ``r + w * H(s, a)`` (state-action feedback), via :class:`ShapedReward`. This is not
      potential-based shaping: it changes what is optimal, which is the point (Sec 5.3.1).
    * ``'direct_q'`` (the alternative of the thesis author's public code, curranw/Core,
      ``TurtleStairsExperiment::load_updates``): when feedback arrives, one Q-learning update
      per sample and action (every action for state feedback; the recorded one for
      state-action feedback) is applied at once, with ``w`` times the human reward as the
      reward and the next recorded state as ``s'`` (the sample's own state at the end of the
      episode); there is no shaping afterwards. :func:`apply_direct_updates` does it.
    * ``'direct_q_code'`` (the maze as the author coded it: HRI2016,
      ``TurtleMazeExperiment::load_updates``): at each feedback session, every recorded state
      of every annotation gives one update **per action** with ``w`` times the human reward
      and ``s' = s``, through the learner's eligibility traces if it has them; and each session
      applies the samples of **every earlier session again** before its own (the code loads
      file 1 after episode 10, files 1 and 2 after 50, files 1, 2 and 3 after 100). Between the
      updates the traces decay while an epsilon-greedy pick at ``s'`` would be the first
      greedy action, else they are cut (QTiles::e_update). A session is an annotation set
      that brings at least one new annotation version; a deleted annotation is not applied
      again. Where the code differs: its last feedback update's traces and its pick carry
      into the next episode's first steps; here every episode starts without traces.
    * ``'near_state'`` (the author's switched-off shaping path, TurtleMazeExperiment::step):
      in every step, the first feedback state (in lexicographic order of its variables) that
      is within ``near_radius`` of s in every variable (unwrapped, as coded) adds ``w`` times
      its human reward to the step's reward and loses one of its ``near_uses`` uses; a state
      with none left is gone. Through the node the uses restart at each new revision.
    * ``'potential'`` (beyond the thesis): potential-based shaping
      ``r + gamma_phi * w * H(s') - w * H(s)`` (Ng et al. 1999) with ``H(s') = 0`` after a
      terminal step. It cannot be farmed by circling or sitting in annotated states, and it
      leaves the optimal policies of the task unchanged: feedback only speeds learning.
      State feedback only.

Edits, deletions, revisions (idempotent by annotation id)
    :meth:`HumanFeedback.apply` takes a whole :class:`~idrrl_interfaces.annotations.AnnotationSet`
    (all annotations of one run). Per learner and run only the highest revision is kept (a
    lower or equal one changes nothing); the new set *replaces* the old one, so an edited
    annotation replaces its previous version (same id) and a deleted one (absent) no longer
    counts. For ``'direct_q'`` an update once applied to Q cannot be taken back: each
    annotation version (id plus content) is applied once, deletions only stop further use.

Rejections
    Annotations that cannot be used are rejected with a reason (:data:`REJECT_REASONS`) and a
    message naming the annotation and the value: ``unknown_episode`` (the source has no such
    run or episode), ``span_outside_episode`` (the span is not within the episode's time
    range), ``no_states_in_span``, ``non_finite_reward``, ``unreadable_bag`` (the source
    failed to read it), ``malformed`` (not an annotation / set) and ``internal_error``
    (anything unexpected). Nothing raises out of :meth:`HumanFeedback.apply`.
"""

from __future__ import annotations

import copy
import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from idrrl_common.validation import doc as _doc
from idrrl_common.validation import is_int as _is_int
from idrrl_common.validation import is_real as _is_real
from idrrl_common.validation import require as _require
from idrrl_interfaces.annotations import Annotation, AnnotationSet
from idrrl_learner.config import TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.errors import ConfigError, IdrrlError
from idrrl_learner.tilecoding import TileCoder

TARGETS = ('state', 'state_action')
INTEGRATIONS = ('shaping', 'direct_q', 'direct_q_code', 'near_state', 'potential')
# The integrations that change the learned-from reward of each step (the others update Q).
SHAPING_INTEGRATIONS = ('shaping', 'near_state', 'potential')
DIRECT_INTEGRATIONS = ('direct_q', 'direct_q_code')

REJECT_REASONS = ('unknown_episode', 'span_outside_episode', 'no_states_in_span',
                  'non_finite_reward', 'unreadable_bag', 'malformed', 'internal_error')


@dataclass(frozen=True)
class FeedbackConfig:
    """How annotations become H and how H enters learning (ROS parameters ``feedback.*``)."""

    shaping_weight: float = _doc(
        'w in r + w * H(s\'): scale of the human feedback against the domain reward (for '
        "'direct_q': the factor on the human reward of each direct update).", default=1.0)
    width: float = _doc(
        'Generalisation width of H: tile width as a fraction of each state variable\'s range '
        '(rounded to 1 / an integer number of tiles). Feedback reaches states up to about one '
        'width away and no further.', default=0.1)
    n_tilings: int = _doc('Tilings of H\'s tile coder (more: smoother fall-off).', default=16)
    variables: str = _doc(
        "State variables H is defined over, as comma-separated indices (e.g. '0,1' for a "
        "maze's x and y); '' means all of them.", default='')
    target: str = _doc("'state': H(s') of the state reached; 'state_action': H(s, a) of the "
                       'state and the action taken in it.', default='state')
    integration: str = _doc(
        "'shaping': learn from r + w * H every step (the thesis); 'direct_q': apply Q "
        "updates at the annotated states once, when feedback arrives (the author's stairs "
        "code); 'direct_q_code': the author's maze code (s' = s, every action, through the "
        "traces, earlier sessions applied again); 'near_state': the author's switched-off "
        'shaping (the reward of a feedback state within near_radius, near_uses times); '
        "'potential': r + gamma_phi w H(s') - w H(s) (beyond the thesis).",
        default='shaping')
    near_radius: float = _doc("'near_state': a feedback state counts for s within this "
                              'distance in every variable (the code: 0.25).', default=0.25)
    near_uses: int = _doc("'near_state': how many steps each feedback state rewards (the "
                          'code: 10).', default=10)
    gamma_phi: float = _doc("'potential': the discount of F = gamma_phi Phi(s') - Phi(s); "
                            "the learner's gamma keeps the optimal policies.", default=0.99)
    memory_size: int = _doc('Largest table of H, in rows; larger spaces are hashed.',
                            default=2**20)

    def __post_init__(self) -> None:
        _require(_is_real(self.shaping_weight) and math.isfinite(self.shaping_weight)
                 and self.shaping_weight >= 0.0, 'shaping_weight', self.shaping_weight,
                 'a finite number >= 0')
        _require(_is_real(self.width) and 0.0 < self.width <= 1.0, 'width', self.width,
                 'a fraction in (0, 1]')
        _require(_is_int(self.n_tilings) and self.n_tilings >= 1, 'n_tilings', self.n_tilings,
                 'a positive integer')
        _require(isinstance(self.variables, str), 'variables', self.variables,
                 "comma-separated state indices, or ''")
        self.variable_indices(None)  # syntax check now; range checked against a spec later
        _require(self.target in TARGETS, 'target', self.target, f'one of {TARGETS}')
        _require(self.integration in INTEGRATIONS, 'integration', self.integration,
                 f'one of {INTEGRATIONS}')
        _require(self.integration != 'potential' or self.target == 'state', 'target',
                 self.target, "'state' with integration 'potential' (a potential of s)")
        _require(_is_real(self.near_radius) and math.isfinite(self.near_radius)
                 and self.near_radius > 0.0, 'near_radius', self.near_radius,
                 'a finite number > 0')
        _require(_is_int(self.near_uses) and self.near_uses >= 1, 'near_uses',
                 self.near_uses, 'an integer >= 1')
        _require(_is_real(self.gamma_phi) and 0.0 <= self.gamma_phi <= 1.0, 'gamma_phi',
                 self.gamma_phi, 'a value in [0, 1]')
        _require(_is_int(self.memory_size) and self.memory_size >= self.n_tilings,
                 'memory_size', self.memory_size, f'at least n_tilings = {self.n_tilings}')

    @property
    def intervals(self) -> int:
        """Tiles per variable in one tiling: ``round(1 / width)``, at least 1."""
        return max(1, int(round(1.0 / self.width)))

    def variable_indices(self, n_states: int | None) -> tuple[int, ...]:
        """The indices of :attr:`variables` (all ``n_states`` when empty)."""
        text = self.variables.strip()
        if not text:
            return tuple(range(n_states)) if n_states is not None else ()
        try:
            idx = tuple(int(part) for part in text.split(','))
        except ValueError as err:
            msg = (f'variables = {self.variables!r} is invalid: expected comma-separated '
                   'integers such as "0,1"')
            raise ConfigError(msg) from err
        if len(set(idx)) != len(idx) or any(i < 0 for i in idx) or (
                n_states is not None and any(i >= n_states for i in idx)):
            limit = '' if n_states is None else f' below {n_states}'
            msg = (f'variables = {self.variables!r} is invalid: expected distinct indices >= 0'
                   f'{limit}')
            raise ConfigError(msg)
        return idx


class EpisodeStates(NamedTuple):
    """The recorded states of one episode, in bag (log) time.

    Attributes:
        stamps_ns: (K,) int64, sorted: log time of each state.
        states: (K, n) float64.
        actions: (K,) int64 action taken in each state, -1 where not recorded; or None.
        start_ns: Start of the episode's time range (the bag's first log time).
        end_ns: End of the episode's time range (the bag's last log time).
    """

    stamps_ns: np.ndarray
    states: np.ndarray
    actions: np.ndarray | None
    start_ns: int
    end_ns: int


class FeedbackSourceError(IdrrlError):
    """The source cannot give an episode's states; ``reason`` is a :data:`REJECT_REASONS` key."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


StateSource = Callable[[str, int], EpisodeStates]
"""``source(run_id, episode) -> EpisodeStates``; raises :class:`FeedbackSourceError`."""


class Samples(NamedTuple):
    """Feedback samples: one per covered state."""

    states: np.ndarray       # (N, n)
    actions: np.ndarray      # (N,) int64, -1 = not recorded
    rewards: np.ndarray      # (N,) human reward
    next_states: np.ndarray  # (N, n): the next recorded state (itself at the episode's end)

    @classmethod
    def empty(cls, n_states: int) -> Samples:
        return cls(np.empty((0, n_states)), np.empty(0, dtype=np.int64), np.empty(0),
                   np.empty((0, n_states)))

    @property
    def size(self) -> int:
        """Number of samples."""
        return int(self.rewards.shape[0])


def concat_samples(parts: Sequence[Samples], n_states: int) -> Samples:
    if not parts:
        return Samples.empty(n_states)
    return Samples(*(np.concatenate([getattr(p, f) for p in parts]) for f in Samples._fields))


class Rejection(NamedTuple):
    annotation_id: str
    reason: str
    message: str


@dataclass
class ApplyReport:
    """What one :meth:`HumanFeedback.apply` did.

    ``status``: ``'applied'`` (the set replaced the learner's feedback of its run),
    ``'stale'`` (a revision not newer than the one held: nothing changed) or ``'invalid'``
    (not an AnnotationSet: nothing changed).
    """

    run_id: str
    revision: int
    learner: int
    status: str
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    rejections: list[Rejection] = field(default_factory=list)
    samples: int = 0            # samples the learner holds after this call
    new_direct_samples: int = 0  # samples queued for direct Q updates by this call
    resolve_s: float = 0.0      # time spent getting states from the source (bag reads)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def summary(self) -> str:
        """One log line."""
        rej = ', '.join(f'{k} {v}' for k, v in sorted(self.rejected.items())) or 'none'
        return (f'feedback of run {self.run_id!r} revision {self.revision} for learner '
                f'{self.learner}: {self.status}; {self.accepted} annotations accepted, '
                f'rejected: {rej}; {self.samples} samples held; states read in '
                f'{self.resolve_s * 1e3:.1f} ms')


def span_indices(stamps_ns: np.ndarray, start_ns: int, end_ns: int) -> np.ndarray:
    """Indices of the states a span ``[start_ns, end_ns]`` covers (see the module docstring).

    The state shown at ``start_ns`` (latest stamp <= start_ns; the first state if the span
    starts before it) and every state stamped in ``(start_ns, end_ns]``.
    """
    stamps = np.asarray(stamps_ns)
    first = int(np.searchsorted(stamps, start_ns, side='right')) - 1
    last = int(np.searchsorted(stamps, end_ns, side='right'))
    if first < 0:
        first = 0
    return np.arange(first, max(first, last))


def _finite_reward(value: object) -> bool:
    return _is_real(value) and math.isfinite(float(value))  # type: ignore[arg-type]


class _LearnerFeedback:
    """One learner's current annotation sets and the samples resolved from them."""

    def __init__(self) -> None:
        self.sets: dict[str, AnnotationSet] = {}
        self.accepted: dict[tuple[str, str], Samples] = {}  # (run_id, id) -> samples
        self.rejected: dict[tuple[str, str], Rejection] = {}
        self.direct_done: set[tuple[Any, ...]] = set()
        self.direct_queue: list[Samples] = []
        # 'direct_q_code': the annotation versions of each session, in order, and the current
        # version of each accepted annotation.
        self.sessions: list[list[tuple[Any, ...]]] = []
        self.version_of: dict[tuple[str, str], tuple[Any, ...]] = {}
        # 'near_state': the feedback states in lexicographic order, their rewards, the uses
        # they have left, and the (version, sample) each comes from.
        self.near_states = np.zeros((0, 0))
        self.near_rewards = np.zeros(0)
        self.near_uses = np.zeros(0, dtype=np.int64)
        self.near_keys: list[tuple[tuple[Any, ...], int]] = []


class HumanFeedback:
    """H for ``num_learners`` learners (one H each), from annotation sets; see the module doc.

    Args:
        spec: The domain (state width and box, number of actions).
        config: See :class:`FeedbackConfig`.
        source: Gives an episode's recorded states (e.g.
            :class:`~idrrl_learner.feedback_bags.BagEpisodeSource`).
        num_learners: B; every array method takes and returns one row per learner.
    """

    def __init__(self, spec: DomainSpec, config: FeedbackConfig, source: StateSource, *,
                 num_learners: int = 1) -> None:
        if not isinstance(config, FeedbackConfig):
            msg = f'config must be a FeedbackConfig, got {type(config).__name__}'
            raise ConfigError(msg)
        _require(_is_int(num_learners) and num_learners >= 1, 'num_learners', num_learners,
                 'an integer >= 1')
        self.spec = spec
        self.config = config
        self.source = source
        self.num_learners = int(num_learners)
        self.variables = config.variable_indices(spec.n_states)
        vars_ = list(self.variables)
        tiles = TileCodingConfig(n_tilings=config.n_tilings, intervals=config.intervals,
                                 memory_size=config.memory_size)
        self.coder = TileCoder(spec.state_low[vars_], spec.state_high[vars_], tiles)
        self.n_actions = spec.n_actions
        per_row = spec.n_actions if config.target == 'state_action' else 1
        self._table = np.zeros((self.num_learners, self.coder.n_rows, per_row))
        self._flat = self._table.reshape(-1)
        self._row_base = (np.arange(self.num_learners, dtype=np.int64)
                          * self.coder.n_rows * per_row)[:, None]
        self._learners = [_LearnerFeedback() for _ in range(self.num_learners)]
        self._empty = np.ones(self.num_learners, dtype=bool)

    # --- geometry ---------------------------------------------------------------------------

    @property
    def tile_width(self) -> np.ndarray:
        """Width of one tile of H in each chosen variable, in the variable's units."""
        vars_ = list(self.variables)
        return (self.spec.state_high[vars_] - self.spec.state_low[vars_]) / self.config.intervals

    # --- applying annotation sets -------------------------------------------------------------

    def apply(self, aset: object, learner: int = 0) -> ApplyReport:
        """Make ``aset`` the feedback of its run for ``learner`` (if newer); never raises."""
        run_id = str(getattr(aset, 'run_id', '?'))
        revision = getattr(aset, 'revision', -1)
        if not isinstance(aset, AnnotationSet) or not (
                _is_int(learner) and 0 <= learner < self.num_learners):
            report = ApplyReport(run_id, revision if _is_int(revision) else -1,
                                 int(learner) if _is_int(learner) else -1, 'invalid')
            what = (f'learner {learner!r} is not in 0..{self.num_learners - 1}'
                    if isinstance(aset, AnnotationSet)
                    else f'expected an AnnotationSet, got {type(aset).__name__}')
            report.rejected['malformed'] += 1
            report.rejections.append(Rejection('', 'malformed', what))
            return report
        state = self._learners[learner]
        held = state.sets.get(aset.run_id)
        if held is not None and aset.revision <= held.revision:
            return ApplyReport(aset.run_id, aset.revision, learner, 'stale',
                               samples=self.samples_held(learner))
        report = ApplyReport(aset.run_id, aset.revision, learner, 'applied')
        t0 = time.perf_counter()
        accepted: dict[tuple[str, str], Samples] = {
            k: v for k, v in state.accepted.items() if k[0] != aset.run_id}
        rejected = {k: v for k, v in state.rejected.items() if k[0] != aset.run_id}
        episodes: dict[int, EpisodeStates | FeedbackSourceError] = {}
        versions: dict[tuple[str, str], tuple[tuple[Any, ...], Samples]] = {}
        for ann in aset.annotations:
            key = (aset.run_id, ann.id)
            try:
                samples = self._resolve(ann, episodes)
            except FeedbackSourceError as err:
                rejected[key] = Rejection(ann.id, err.reason, str(err))
                continue
            except Exception as err:  # apply() must never raise
                rejected[key] = Rejection(ann.id, 'internal_error',
                                          f'annotation {ann.id}: {type(err).__name__}: {err}')
                continue
            accepted[key] = samples
            version = (aset.run_id, ann.id, ann.episode, ann.start_ns, ann.end_ns, ann.reward)
            versions[key] = (version, samples)
            if self.config.integration == 'direct_q':
                if version not in state.direct_done:
                    state.direct_done.add(version)
                    state.direct_queue.append(samples)
                    report.new_direct_samples += samples.size
        report.resolve_s = time.perf_counter() - t0
        state.sets[aset.run_id] = aset
        state.accepted = accepted
        state.rejected = rejected
        state.version_of = {k: v for k, v in state.version_of.items() if k in accepted}
        by_version = {v: smp for v, smp in versions.values()}
        state.version_of.update({k: v for k, (v, _) in versions.items()})
        if self.config.integration == 'direct_q_code':
            report.new_direct_samples += self._queue_session(state, by_version)
        for key, rej in rejected.items():
            if key[0] == aset.run_id:
                report.rejected[rej.reason] += 1
                report.rejections.append(rej)
        report.accepted = sum(1 for k in accepted if k[0] == aset.run_id)
        self._rebuild(learner)
        if self.config.integration == 'near_state':
            self._rebuild_near(state)
        report.samples = self.samples_held(learner)
        return report

    def _queue_session(self, state: _LearnerFeedback,
                       new: dict[tuple[Any, ...], Samples]) -> int:
        """'direct_q_code': a session with new annotation versions queues the samples of
        every session so far (the earlier ones again), of the versions still accepted."""
        seen = {v for session in state.sessions for v in session}
        fresh = [v for v in new if v not in seen]
        if not fresh:
            return 0
        state.sessions.append(fresh)
        # The current version of every accepted annotation (the new ones among them).
        samples = {state.version_of[key]: smp for key, smp in state.accepted.items()}
        parts = [samples[v] for session in state.sessions for v in session if v in samples]
        queued = concat_samples(parts, self.spec.n_states)
        state.direct_queue.append(queued)
        return queued.size

    def _rebuild_near(self, state: _LearnerFeedback) -> None:
        """'near_state': the learner's feedback states, sorted, with the uses they have left
        (a version seen before keeps its count; a new one starts with near_uses)."""
        left = {key: int(u) for key, u in zip(state.near_keys, state.near_uses, strict=True)}
        keys, states, rewards = [], [], []
        for key, smp in state.accepted.items():
            version = state.version_of[key]
            for i in range(smp.size):
                keys.append((version, i))
                states.append(smp.states[i, list(self.variables)])
                rewards.append(smp.rewards[i])
        uses = np.array([left.get(k, self.config.near_uses) for k in keys], dtype=np.int64)
        arr = np.array(states, dtype=np.float64).reshape(len(keys), len(self.variables))
        # used-up states stay (with 0 uses left), so that a later revision keeps them used up
        keep = np.lexsort(arr.T[::-1]) if len(keys) else np.zeros(0, dtype=np.int64)
        state.near_keys = [keys[i] for i in keep]
        state.near_states = arr[keep]
        state.near_rewards = np.asarray(rewards, dtype=np.float64)[keep] if len(keys) \
            else np.zeros(0)
        state.near_uses = uses[keep]

    def near_bonus(self, learner: int, state: np.ndarray) -> float:
        """'near_state': the human reward of the first feedback state near ``state`` (n,),
        using it once (0.0 if none is near)."""
        mine = self._learners[learner]
        if mine.near_states.shape[0] == 0:
            return 0.0
        s = np.asarray(state, dtype=np.float64)[list(self.variables)]
        near = np.all(np.abs(mine.near_states - s) <= self.config.near_radius, axis=1)
        near &= mine.near_uses > 0
        if not near.any():
            return 0.0
        k = int(np.argmax(near))
        mine.near_uses[k] -= 1
        return float(mine.near_rewards[k])

    def _episode(self, run_id: str, episode: int,
                 cache: dict[int, EpisodeStates | FeedbackSourceError]) -> EpisodeStates:
        got = cache.get(episode)
        if got is None:
            try:
                got = self.source(run_id, episode)
                self._check_episode(got, run_id, episode)
            except FeedbackSourceError as err:
                got = err
            except Exception as err:  # a source's own failure: unreadable
                got = FeedbackSourceError(
                    'unreadable_bag', f'episode {episode} of run {run_id!r} could not be read: '
                    f'{type(err).__name__}: {err}')
            cache[episode] = got
        if isinstance(got, FeedbackSourceError):
            raise FeedbackSourceError(got.reason, str(got))
        return got

    def _check_episode(self, ep: object, run_id: str, episode: int) -> None:
        ok = (isinstance(ep, EpisodeStates) and isinstance(ep.states, np.ndarray)
              and ep.states.ndim == 2 and ep.states.shape[1] == self.spec.n_states
              and ep.stamps_ns.shape == (ep.states.shape[0],)
              and (ep.actions is None or ep.actions.shape == ep.stamps_ns.shape)
              and bool(np.all(np.isfinite(ep.states))))
        if not ok:
            shape = getattr(getattr(ep, 'states', None), 'shape', None)
            msg = (f'episode {episode} of run {run_id!r}: the source returned unusable states '
                   f'(shape {shape}, expected (K, {self.spec.n_states}) finite values)')
            raise FeedbackSourceError('unreadable_bag', msg)

    def _resolve(self, ann: Annotation,
                 cache: dict[int, EpisodeStates | FeedbackSourceError]) -> Samples:
        if not _finite_reward(ann.reward):
            msg = f'annotation {ann.id}: reward must be finite, got {ann.reward!r}'
            raise FeedbackSourceError('non_finite_reward', msg)
        ep = self._episode(ann.run_id, ann.episode, cache)
        if ann.start_ns < ep.start_ns or ann.end_ns > ep.end_ns:
            msg = (f'annotation {ann.id}: span [{ann.start_ns}, {ann.end_ns}] ns is not within '
                   f'episode {ann.episode} of run {ann.run_id!r}, which covers '
                   f'[{ep.start_ns}, {ep.end_ns}] ns')
            raise FeedbackSourceError('span_outside_episode', msg)
        idx = span_indices(ep.stamps_ns, ann.start_ns, ann.end_ns)
        if idx.size == 0:
            msg = (f'annotation {ann.id}: no recorded state in span [{ann.start_ns}, '
                   f'{ann.end_ns}] ns of episode {ann.episode} of run {ann.run_id!r}')
            raise FeedbackSourceError('no_states_in_span', msg)
        k = ep.states.shape[0]
        nxt = np.minimum(idx + 1, k - 1)
        actions = (np.full(idx.size, -1, dtype=np.int64) if ep.actions is None
                   else np.asarray(ep.actions, dtype=np.int64)[idx])
        return Samples(ep.states[idx].astype(np.float64), actions,
                       np.full(idx.size, float(ann.reward)), ep.states[nxt].astype(np.float64))

    def _rebuild(self, learner: int) -> None:
        """Recompute the learner's H table from its accepted samples (order-independent)."""
        state = self._learners[learner]
        table = self._table[learner]
        table.fill(0.0)
        samples = concat_samples(list(state.accepted.values()), self.spec.n_states)
        self._empty[learner] = samples.size == 0
        if samples.size == 0:
            return
        tiles = self.coder.indices(samples.states[:, list(self.variables)])  # (N, T)
        per_row = table.shape[1]
        rewards = np.repeat(samples.rewards, tiles.shape[1])
        if per_row == 1:
            flat = tiles.reshape(-1)
            weights = rewards
        else:
            acts = np.repeat(samples.actions, tiles.shape[1])
            known = acts >= 0
            rows = tiles.reshape(-1)
            # A sample without a recorded action counts for every action.
            flat = np.concatenate([rows[known] * per_row + acts[known],
                                   (rows[~known][:, None] * per_row
                                    + np.arange(per_row)).reshape(-1)])
            weights = np.concatenate([rewards[known], np.repeat(rewards[~known], per_row)])
        size = table.size
        sums = np.bincount(flat, weights=weights, minlength=size)
        counts = np.bincount(flat, minlength=size)
        mean = np.divide(sums, counts, out=np.zeros(size), where=counts > 0)
        table.reshape(-1)[:] = mean

    def clear(self, learner: int | None = None) -> None:
        """Forget all feedback (of one learner, or of all)."""
        for b in range(self.num_learners) if learner is None else [learner]:
            self._learners[b] = _LearnerFeedback()
            self._table[b].fill(0.0)
            self._empty[b] = True

    # --- what is held --------------------------------------------------------------------------

    def samples_held(self, learner: int = 0) -> int:
        return sum(s.size for s in self._learners[learner].accepted.values())

    def annotations_held(self, learner: int = 0) -> int:
        """Accepted annotations the learner's H is built from."""
        return len(self._learners[learner].accepted)

    def rejected_counts(self, learner: int = 0) -> Counter[str]:
        """Reasons of the annotations of the current sets that could not be used."""
        return Counter(r.reason for r in self._learners[learner].rejected.values())

    def rejections(self, learner: int = 0) -> list[Rejection]:
        return list(self._learners[learner].rejected.values())

    def samples(self, learner: int = 0) -> Samples:
        """Every accepted sample of the learner (in no particular order)."""
        return concat_samples(list(self._learners[learner].accepted.values()),
                              self.spec.n_states)

    def runs(self, learner: int = 0) -> dict[str, int]:
        """Run id -> revision held."""
        return {k: v.revision for k, v in self._learners[learner].sets.items()}

    # --- evaluating H --------------------------------------------------------------------------

    def _tiles(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        if s.shape != (self.num_learners, self.spec.n_states):
            msg = (f'states must have shape ({self.num_learners}, {self.spec.n_states}), got '
                   f'{s.shape}')
            raise ConfigError(msg)
        return self.coder.indices(s[:, list(self.variables)])

    def value(self, states: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
        """H of each learner's state (B,); with ``target='state_action'`` H(s, a).

        For state-action feedback without ``actions``, the mean over actions is returned.
        """
        tiles = self._tiles(states)
        per_row = self._table.shape[2]
        if per_row == 1:
            return self._flat[tiles + self._row_base].sum(axis=1) / tiles.shape[1]
        if actions is None:
            vals = self._flat[(tiles * per_row)[..., None] + np.arange(per_row)
                              + self._row_base[..., None]]
            return vals.sum(axis=1).mean(axis=1) / tiles.shape[1]
        acts = np.asarray(actions, dtype=np.int64).reshape(-1, 1)
        return self._flat[tiles * per_row + acts + self._row_base].sum(axis=1) / tiles.shape[1]

    def value_at(self, learner: int, states: np.ndarray,
                 actions: np.ndarray | None = None) -> np.ndarray:
        """H of one learner at many states (N, n) -> (N,) (state-action: mean over actions
        unless ``actions`` (N,) are given); for plots and planners."""
        s = np.atleast_2d(np.asarray(states, dtype=np.float64))
        tiles = self.coder.indices(s[:, list(self.variables)])
        table = self._table[learner]
        if actions is None:
            vals = table.mean(axis=1)[tiles]
        else:
            vals = table[tiles, np.asarray(actions, dtype=np.int64).reshape(-1, 1)]
        return vals.sum(axis=1) / tiles.shape[1]

    def shaping_term(self, states: np.ndarray, actions: np.ndarray,
                     next_states: np.ndarray,
                     terminated: np.ndarray | None = None) -> np.ndarray:
        """What feedback adds to each learner's reward of the step s -> s' (B,): ``w * H(s')``
        (state) or ``w * H(s, a)`` (state-action) for 'shaping', the near feedback state's
        reward for 'near_state' (using it), ``gamma_phi w H(s') - w H(s)`` for 'potential'
        (``H(s') = 0`` where ``terminated``); 0 for the direct integrations."""
        cfg = self.config
        if cfg.integration not in SHAPING_INTEGRATIONS or self._empty.all():
            return np.zeros(self.num_learners)
        w = cfg.shaping_weight
        if cfg.integration == 'near_state':
            s = np.asarray(states, dtype=np.float64)
            return w * np.array([self.near_bonus(b, s[b]) for b in range(self.num_learners)])
        if cfg.integration == 'potential':
            h_next = self.value(next_states)
            if terminated is not None:
                h_next = np.where(np.asarray(terminated, dtype=bool), 0.0, h_next)
            return w * (cfg.gamma_phi * h_next - self.value(states))
        if cfg.target == 'state':
            return w * self.value(next_states)
        return w * self.value(states, actions)

    def snapshot(self) -> HumanFeedback:
        """A frozen copy for another thread: H's table copied (later :meth:`apply` calls on
        ``self`` do not change it) and the queued direct-update samples moved to the copy.

        A learner that resolves annotations in a worker thread hands the copy to its control
        thread in one reference assignment (the swap is atomic). The copy shares the source
        and the tile coder (both read-only here); do not :meth:`apply` to it.
        """
        out = copy.copy(self)
        out._table = self._table.copy()
        out._flat = out._table.reshape(-1)
        out._empty = self._empty.copy()
        out._learners = []
        for state in self._learners:
            mine = copy.copy(state)
            mine.accepted = dict(state.accepted)
            mine.rejected = dict(state.rejected)
            mine.sets = dict(state.sets)
            mine.direct_queue, state.direct_queue = state.direct_queue, []
            mine.near_states = state.near_states.copy()
            mine.near_rewards = state.near_rewards.copy()
            mine.near_uses = state.near_uses.copy()
            mine.near_keys = list(state.near_keys)
            out._learners.append(mine)
        return out

    # --- direct Q updates ------------------------------------------------------------------------

    def take_direct_samples(self, learner: int = 0) -> Samples:
        """The samples queued for direct Q updates of ``learner`` since the last call."""
        state = self._learners[learner]
        out = concat_samples(state.direct_queue, self.spec.n_states)
        state.direct_queue = []
        return out


class ShapedReward:
    """The reward a learner learns from: ``r + w * H`` (see :meth:`HumanFeedback.shaping_term`).

    ``shaped(states, actions, rewards, next_states)`` is the ``shaping`` hook of
    :func:`idrrl_learner.runner.train`; :meth:`one` is the single-learner form for an online
    learner (B = 1).
    """

    def __init__(self, feedback: HumanFeedback) -> None:
        self.feedback = feedback

    def __call__(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                 next_states: np.ndarray, terminated: np.ndarray | None = None) -> np.ndarray:
        return np.asarray(rewards, dtype=np.float64) + self.feedback.shaping_term(
            states, actions, next_states, terminated)

    def one(self, state: np.ndarray, action: int, reward: float, next_state: np.ndarray, *,
            learner: int = 0, terminated: bool = False) -> float:
        """The learned-from reward of one transition of one learner."""
        fb = self.feedback
        cfg = fb.config
        if cfg.integration not in SHAPING_INTEGRATIONS:
            return float(reward)
        w = cfg.shaping_weight
        s = np.asarray(state, dtype=np.float64).reshape(1, -1)
        s2 = np.asarray(next_state, dtype=np.float64).reshape(1, -1)
        if cfg.integration == 'near_state':
            return float(reward) + w * fb.near_bonus(learner, s[0])
        if cfg.integration == 'potential':
            h2 = 0.0 if terminated else float(fb.value_at(learner, s2)[0])
            return float(reward) + w * (cfg.gamma_phi * h2 - float(fb.value_at(learner, s)[0]))
        if cfg.target == 'state':
            h = fb.value_at(learner, s2)
        else:
            h = fb.value_at(learner, s, np.array([action]))
        return float(reward) + w * float(h[0])


def apply_direct_updates(agent: Any, feedback: HumanFeedback, learner: int = 0) -> int:
    """Apply the queued direct Q updates of ``learner`` to ``agent``; returns updates made.

    ``'direct_q'``: per sample (in the order given), for every action (state feedback, or a
    sample without a recorded action) or for the recorded action (state-action feedback):
    one Q-learning update of ``agent`` (a :class:`~idrrl_learner.agents.ReuseAgent` with
    ``feedback.num_learners`` learners) with reward ``w * h``, ``s'`` the next recorded state
    and no termination, for this learner only (the others are inactive in the update).

    ``'direct_q_code'``: per sample, one update for every action with ``s' = s``, through the
    agent's traces if it has them: after each update the agent picks an epsilon-greedy
    action at ``s'`` from the values before it (its own random numbers), and the traces are
    cut before the next update unless that pick is the first greedy action (QTiles e_update).
    """
    samples = feedback.take_direct_samples(learner)
    if samples.size == 0:
        return 0
    b = agent.num_learners
    if b != feedback.num_learners:
        msg = f'agent has {b} learners, the feedback {feedback.num_learners}'
        raise ConfigError(msg)
    active = np.zeros(b, dtype=bool)
    active[learner] = True
    not_done = np.zeros(b, dtype=bool)
    w = feedback.config.shaping_weight
    all_actions = np.arange(feedback.n_actions)
    code = feedback.config.integration == 'direct_q_code'
    cut = np.zeros(b, dtype=bool)
    count = 0
    for k in range(samples.size):
        s = np.broadcast_to(samples.states[k], (b, samples.states.shape[1])).copy()
        a_rec = int(samples.actions[k])
        rewards = np.full(b, w * float(samples.rewards[k]))
        feats = agent.features(s)
        if code:
            for a in all_actions:
                q = agent.q_values(feats)
                pick = agent.select(q)
                agent.update(feats, q, np.full(b, int(a)), rewards, feats, q, not_done, active,
                             cut=cut)
                cut = pick != np.argmax(q, axis=1)  # for the next update
                count += 1
            continue
        s2 = np.broadcast_to(samples.next_states[k], s.shape).copy()
        acts = (all_actions if feedback.config.target == 'state' or a_rec < 0
                else np.array([a_rec]))
        feats2 = agent.features(s2)
        for a in acts:
            q, q2 = agent.q_values(feats), agent.q_values(feats2)
            agent.update(feats, q, np.full(b, int(a)), rewards, feats2, q2, not_done, active)
            count += 1
    # The feedback's traces end with it: the learner's next episode starts without any (the
    # author's code leaves them, and its last pick, to the next episode's first steps).
    agent.clear_traces(np.array([learner]))
    return count
