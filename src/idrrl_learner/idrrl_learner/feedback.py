"""The human-feedback function H of Sec 5.2: reel annotations -> H(s) -> shaped reward r + w H(s').

Pure: no rclpy, no Qt, no bag reading (the states of an episode come from a *source*, see
:mod:`idrrl_learner.feedback_bags` for the one that reads episode bags).

From annotations to samples
    An :class:`~idrrl_learner.annotations.Annotation` names a run, an episode and a span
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

Edits, deletions, revisions (idempotent by annotation id)
    :meth:`HumanFeedback.apply` takes a whole :class:`~idrrl_learner.annotations.AnnotationSet`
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

from idrrl_learner.annotations import Annotation, AnnotationSet
from idrrl_learner.config import TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.errors import ConfigError, IdrrlError
from idrrl_learner.tilecoding import TileCoder

TARGETS = ('state', 'state_action')
INTEGRATIONS = ('shaping', 'direct_q')

REJECT_REASONS = ('unknown_episode', 'span_outside_episode', 'no_states_in_span',
                  'non_finite_reward', 'unreadable_bag', 'malformed', 'internal_error')


def _doc(help_text: str, **kw: Any) -> Any:
    return field(metadata={'help': help_text}, **kw)


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def _is_real(value: object) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_)


def _require(ok: bool, name: str, value: object, expected: str) -> None:
    if not ok:
        msg = f'{name} = {value!r} is invalid: expected {expected}'
        raise ConfigError(msg)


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
        "updates at the annotated states once, when feedback arrives (the thesis author's "
        'public code).', default='shaping')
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
        for ann in aset.annotations:
            key = (aset.run_id, ann.id)
            try:
                samples = self._resolve(ann, episodes)
            except FeedbackSourceError as err:
                rejected[key] = Rejection(ann.id, err.reason, str(err))
                continue
            except Exception as err:  # noqa: BLE001 -- apply() must never raise
                rejected[key] = Rejection(ann.id, 'internal_error',
                                          f'annotation {ann.id}: {type(err).__name__}: {err}')
                continue
            accepted[key] = samples
            if self.config.integration == 'direct_q':
                version = (aset.run_id, ann.id, ann.episode, ann.start_ns, ann.end_ns,
                           ann.reward)
                if version not in state.direct_done:
                    state.direct_done.add(version)
                    state.direct_queue.append(samples)
                    report.new_direct_samples += samples.size
        report.resolve_s = time.perf_counter() - t0
        state.sets[aset.run_id] = aset
        state.accepted = accepted
        state.rejected = rejected
        for key, rej in rejected.items():
            if key[0] == aset.run_id:
                report.rejected[rej.reason] += 1
                report.rejections.append(rej)
        report.accepted = sum(1 for k in accepted if k[0] == aset.run_id)
        self._rebuild(learner)
        report.samples = self.samples_held(learner)
        return report

    def _episode(self, run_id: str, episode: int,
                 cache: dict[int, EpisodeStates | FeedbackSourceError]) -> EpisodeStates:
        got = cache.get(episode)
        if got is None:
            try:
                got = self.source(run_id, episode)
                self._check_episode(got, run_id, episode)
            except FeedbackSourceError as err:
                got = err
            except Exception as err:  # noqa: BLE001 -- a source's own failure: unreadable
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
                     next_states: np.ndarray) -> np.ndarray:
        """``w * H(s')`` (state) or ``w * H(s, a)`` (state-action) per learner; 0 for direct_q."""
        if self.config.integration != 'shaping' or self._empty.all():
            return np.zeros(self.num_learners)
        w = self.config.shaping_weight
        if self.config.target == 'state':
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
                 next_states: np.ndarray) -> np.ndarray:
        return np.asarray(rewards, dtype=np.float64) + self.feedback.shaping_term(
            states, actions, next_states)

    def one(self, state: np.ndarray, action: int, reward: float, next_state: np.ndarray, *,
            learner: int = 0) -> float:
        """The learned-from reward of one transition of one learner."""
        fb = self.feedback
        if fb.config.integration != 'shaping':
            return float(reward)
        if fb.config.target == 'state':
            h = fb.value_at(learner, np.asarray(next_state, dtype=np.float64).reshape(1, -1))
        else:
            h = fb.value_at(learner, np.asarray(state, dtype=np.float64).reshape(1, -1),
                            np.array([action]))
        return float(reward) + fb.config.shaping_weight * float(h[0])


def apply_direct_updates(agent: Any, feedback: HumanFeedback, learner: int = 0) -> int:
    """Apply the queued direct Q updates of ``learner`` to ``agent``; returns updates made.

    Per sample (in the order given), for every action (state feedback, or a sample without a
    recorded action) or for the recorded action (state-action feedback): one Q-learning
    update of ``agent`` (a :class:`~idrrl_learner.agents.ReuseAgent` with
    ``feedback.num_learners`` learners) with reward ``w * h``, ``s'`` the next recorded state
    and no termination, for this learner only (the others are inactive in the update).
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
    count = 0
    for k in range(samples.size):
        s = np.broadcast_to(samples.states[k], (b, samples.states.shape[1])).copy()
        s2 = np.broadcast_to(samples.next_states[k], s.shape).copy()
        a_rec = int(samples.actions[k])
        acts = (all_actions if feedback.config.target == 'state' or a_rec < 0
                else np.array([a_rec]))
        feats, feats2 = agent.features(s), agent.features(s2)
        rewards = np.full(b, w * float(samples.rewards[k]))
        for a in acts:
            q, q2 = agent.q_values(feats), agent.q_values(feats2)
            agent.update(feats, q, np.full(b, int(a)), rewards, feats2, q2, not_done, active)
            count += 1
    return count
