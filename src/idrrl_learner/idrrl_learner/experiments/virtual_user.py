"""A scripted annotator (a "virtual user") for the deceptive maze, following Sec 5.3.1.

It works only through what a person at the reel annotator has: it reads the recorded episode
bags of a run (``<run_dir>/index.json`` and the episode bags) and writes the run's
``annotations.json`` through the annotation contract (:mod:`idrrl_interfaces.annotations`),
adding to what is there with a higher revision. The learner then picks the file up like any
other annotation file.

What it judges (the thesis's protocol)
    "We gave coarse feedback when the robot moved in the correct (white line) or incorrect
    (black line) direction for a long period of time, and fine-grained feedback when it moved
    in the correct or incorrect direction for a short period of time. When the agent was not
    obviously moving toward or away from the goal, we gave no feedback." A person watching an
    episode at 16x sees where the robot goes over a second or two, not each 0.25 s step (the
    learned policies jitter forward and back), so each step is judged by the robot's *net*
    displacement ``p -> p'`` over a window of ``window_steps`` steps centred on it, against
    the true path (the shortest path around the walls; ``g`` its length from a position,
    :meth:`~idrrl_learner.domains.maze.MazeLayout.geodesic_distance`):

    * **incorrect**, on the wrong side of a wall (the straight line to the goal is blocked):
      towards the trap, if the straight-line distance to the goal dropped by at least
      ``lure_fraction`` of the net displacement -- heading within ~60 degrees of the goal,
      through the wall: the lure of the distance reward ("negative feedback for initially
      moving toward the goal"); or stuck in the trap, if the robot is not going anywhere (net
      displacement below ``min_move_m``, scaled down for the shorter windows at an episode's
      ends) within ``trap_m`` of a wall -- the thesis's black line, "stuck looping near the
      goal, but on the other side of the wall" (the learned trap policies here drive to the
      wall and then turn on the spot there);
    * unclear, if the robot is not going anywhere elsewhere (turning or jittering on the
      spot);
    * **correct** (along the true path, the thesis's white line): otherwise, if within
      ``corridor_m`` of the shortest path and ``g`` dropped by at least ``progress_fraction``
      of the net displacement (heading within ~60 degrees of the true path: up from the start
      towards the top of the wall, over, down to the goal);
    * otherwise unclear (circling, wandering, away from the goal): no feedback.

    Consecutive steps of one judgement form a *stretch* (up to ``gap_steps`` unclear steps
    inside are tolerated); a stretch must also hold as a whole (the same test on its first and
    last state). A stretch of
    at least ``coarse_steps`` steps gets **coarse** feedback (``+-coarse_reward`` on the whole
    stretch, like the reel's -1 / +1 presets); one of ``min_steps`` .. ``coarse_steps - 1``
    steps gets **fine** feedback (``+-fine_reward``); shorter ones are too brief to judge and
    get none. The annotation covers the states the stretch's steps arrived at (the learner
    shapes with ``H(s')``).

The bound per session (the thesis: "we limited our feedback to take no longer than 5 minutes")
    The user's time is modelled: watching a reviewed episode costs its sim duration divided by
    ``playback_speed`` (the reel plays up to 16x), a coarse annotation ``coarse_s`` (drag over
    the stretch, press a preset: two gestures plus a look), a fine one ``fine_s`` (zoom, select
    precisely, type a value). A session stops when the next item would exceed ``budget_s``
    (300 s). Within an episode the longest stretches are annotated first (the obvious ones a
    person sees first). With the defaults and 250 s episodes a session watches an episode in
    ~16 s, so it holds at most (300 - 16) / 10 = 28 annotations, fewer when fine ones are
    needed; the number and modelled time per session are reported.

Sessions are "at episodes 10, 50 and 100": after the 10th (50th, 100th) episode ended, the
user reviews the newest ``review_episodes`` recorded episodes, newest first.

The author's maze (the code reading, :mod:`idrrl_learner.domains.maze_code`)
    The same protocol judges the code's maze through :class:`CodeMazeJudgeLayout`, which gives
    :class:`~idrrl_learner.domains.maze_code.CodeMazeLayout` the five questions the judge asks
    of a layout (:class:`JudgeLayout`): ``distance_to_goal`` is the straight-line distance to
    the code's target (-4, -6.5) (the lure of its distance reward); ``geodesic_distance`` the
    length left along the true path, ``true_path_length_m - along + off``
    (:meth:`~idrrl_learner.domains.maze_code.CodeMazeLayout.path_position`); ``sees_goal`` is
    "not in the trap" (the wrong side is the inside of the inner U, from where every straight
    line to the target crosses the inner left wall); ``distance_to_walls`` the distance to the
    nearest wall box; ``distance_to_path`` the ``off`` of ``path_position``.

    The code's maze steps 0.1 s and at most 0.05 m (0.5 m/s), the text's 0.25 s and at most
    0.25 m (1 m/s), so the step-counted settings are scaled to keep the same durations and
    the distance threshold to keep the same fraction of the longest possible move
    (:func:`scaled_config`, :data:`CODE_USER`)::

        setting         text (0.25 s, 0.25 m)     code (0.1 s, 0.05 m)
        window_steps    8  = 2 s                  20 = 2 s
        min_move_m      0.75 m = 0.375 x 2 m      0.375 m = 0.375 x 1 m  (the window's
                                                  longest move: window_steps x step)
        coarse_steps    20 = 5 s                  50 = 5 s
        min_steps       8  = 2 s                  20 = 2 s
        gap_steps       2  = 0.5 s                5  = 0.5 s
        hold_steps      0 (end to end)            50 = 5 s (see below)

    A stretch must also hold as a whole. In the text's maze the true path bends once, so the
    test on a stretch's first and last state is enough; the code's true path winds round the
    U (four bends over 38.6 m), and the straight line from the start of a whole traversal to
    its end points at the goal through the inner left wall, as a lured robot's would. So in
    the code's maze a stretch longer than ``hold_steps`` (5 s, the coarse duration) must hold
    piece by piece, in ``steps // hold_steps`` equal pieces of at least 5 s each.

    The distances of the layout (``corridor_m`` 2 m, ``trap_m`` 1.5 m), the fractions, the
    rewards and the time model (budget, playback speed, the cost of an annotation) stay as
    they are; a 1,000-step episode of 100 s takes 6.25 s to watch at 16x.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np

from idrrl_bags.run_index import RunIndex
from idrrl_common.validation import doc as _doc
from idrrl_interfaces.annotations import (
    Annotation,
    AnnotationError,
    AnnotationSet,
    annotations_path,
    load_annotations,
    lock_path,
    save_annotations,
)
from idrrl_learner.domains.maze import DEFAULT_LAYOUT
from idrrl_learner.domains.maze_code import CODE_LAYOUT, CodeMazeLayout
from idrrl_learner.errors import ConfigError
from idrrl_learner.feedback import EpisodeStates
from idrrl_learner.feedback_bags import BagEpisodeSource, MazeDecoder

CORRECT = 1
UNCLEAR = 0
INCORRECT = -1


@dataclass(frozen=True)
class VirtualUserConfig:
    """The virtual user's judgement and time model (see the module docstring)."""

    sessions: tuple[int, ...] = _doc('Episodes after which a session is held (1-based).',
                                     default=(10, 50, 100))
    review_episodes: int = _doc('Recorded episodes reviewed per session, newest first.',
                                default=2)
    budget_s: float = _doc('Modelled time per session (thesis: at most 5 minutes).',
                           default=300.0)
    playback_speed: float = _doc('Speed the user watches an episode at (reel: up to 16x).',
                                 default=16.0)
    coarse_s: float = _doc('Modelled time of one coarse annotation, s.', default=10.0)
    fine_s: float = _doc('Modelled time of one fine annotation, s.', default=20.0)
    coarse_steps: int = _doc('A stretch of at least this many steps is "long": coarse.',
                             default=20)
    min_steps: int = _doc('Stretches shorter than this get no feedback.', default=8)
    window_steps: int = _doc('Steps over which a motion is judged (8 x 0.25 s = 2 s).',
                             default=8)
    min_move_m: float = _doc('Net displacement over a window below which the robot is not '
                             'obviously going anywhere, m.', default=0.75)
    gap_steps: int = _doc('Unclear steps tolerated inside a stretch.', default=2)
    hold_steps: int = _doc(
        'A stretch longer than this must hold piece by piece (each of its steps // hold_steps '
        'equal pieces, from its first to its last state) instead of end to end; 0: end to '
        "end (the text's maze, whose true path bends once).", default=0)
    coarse_reward: float = _doc('|reward| of coarse feedback (the reel\'s -1 / +1 presets).',
                                default=1.0)
    fine_reward: float = _doc('|reward| of fine feedback.', default=0.5)
    progress_fraction: float = _doc(
        'A step is along the true path if the shortest-path distance to the goal drops by at '
        'least this fraction of the distance moved.', default=0.5)
    corridor_m: float = _doc('How close to the true path (the shortest path) a step must be '
                             'to count as along it, m.', default=2.0)
    trap_m: float = _doc('Within this distance of a wall, on its wrong side, a robot that '
                         'goes nowhere is stuck in the trap, m.', default=1.5)
    lure_fraction: float = _doc(
        'A step on the wrong side of a wall is towards the trap if the straight-line distance '
        'to the goal drops by at least this fraction of the distance moved.', default=0.5)

    def __post_init__(self) -> None:
        if not self.sessions or any(not isinstance(s, int) or s < 1 for s in self.sessions):
            msg = f'sessions = {self.sessions!r} is invalid: expected episode numbers >= 1'
            raise ConfigError(msg)
        for name in ('review_episodes', 'coarse_steps', 'min_steps', 'window_steps'):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                msg = f'{name} = {v!r} is invalid: expected an integer >= 1'
                raise ConfigError(msg)
        if isinstance(self.hold_steps, bool) or not isinstance(self.hold_steps, int) or \
                self.hold_steps < 0:
            msg = f'hold_steps = {self.hold_steps!r} is invalid: expected an integer >= 0'
            raise ConfigError(msg)
        if self.min_steps > self.coarse_steps:
            msg = (f'min_steps = {self.min_steps} is invalid: expected <= coarse_steps = '
                   f'{self.coarse_steps}')
            raise ConfigError(msg)
        for name in ('budget_s', 'playback_speed', 'coarse_s', 'fine_s', 'coarse_reward',
                     'fine_reward', 'progress_fraction', 'lure_fraction', 'corridor_m',
                     'min_move_m', 'trap_m'):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not v > 0:
                msg = f'{name} = {v!r} is invalid: expected a positive number'
                raise ConfigError(msg)


# The text maze's step: 0.25 s and at most 0.25 m (1 m/s), what VirtualUserConfig's step counts
# and min_move_m are set for.
TEXT_STEP_S = 0.25
TEXT_STEP_M = 0.25


def scaled_config(step_s: float, step_m: float, base: VirtualUserConfig | None = None
                  ) -> VirtualUserConfig:
    """``base`` (default: the text maze's user) for a maze stepping ``step_s`` seconds and at
    most ``step_m`` metres: the same durations and the same fraction of the longest move.

    The step counts (window, coarse, min, gap) are scaled by ``0.25 s / step_s`` and rounded;
    ``min_move_m`` keeps its fraction of the window's longest move (``window_steps x step``).
    Distances of the layout, fractions, rewards and the time model are kept.
    """
    base = base or VirtualUserConfig()
    for name, v in (('step_s', step_s), ('step_m', step_m)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
            msg = f'{name} = {v!r} is invalid: expected a positive number'
            raise ConfigError(msg)
    ratio = TEXT_STEP_S / step_s

    def steps(n: int) -> int:
        return max(1, int(round(n * ratio)))

    window = steps(base.window_steps)
    fraction = base.min_move_m / (base.window_steps * TEXT_STEP_M)
    return dataclasses.replace(
        base, window_steps=window, min_move_m=fraction * window * step_m,
        coarse_steps=steps(base.coarse_steps), min_steps=steps(base.min_steps),
        gap_steps=int(round(base.gap_steps * ratio)))


class JudgeLayout(Protocol):
    """What the judge asks of a maze, for positions (N, 2) (see the module docstring)."""

    def distance_to_goal(self, p: np.ndarray) -> np.ndarray: ...

    def geodesic_distance(self, p: np.ndarray) -> np.ndarray: ...

    def sees_goal(self, p: np.ndarray) -> np.ndarray: ...

    def distance_to_walls(self, p: np.ndarray) -> np.ndarray: ...

    def distance_to_path(self, p: np.ndarray) -> np.ndarray: ...


class CodeMazeJudgeLayout:
    """The author's maze as the judge sees it: the five questions of :class:`JudgeLayout`.

    * ``distance_to_goal``: straight-line distance to the code's target (the lure);
    * ``geodesic_distance``: the length left along the true path, ``L - along + off``;
    * ``sees_goal``: not in the trap (the inside of the inner U is the wrong side);
    * ``distance_to_walls``: to the nearest wall box;
    * ``distance_to_path``: ``off``, the distance to the true path's nearest segment in sight.

    A position inside a wall has no place on the path: its geodesic distance is ``nan`` and
    its distance to the path ``inf`` (never "correct").
    """

    def __init__(self, layout: CodeMazeLayout = CODE_LAYOUT) -> None:
        if not isinstance(layout, CodeMazeLayout):
            msg = f'layout must be a CodeMazeLayout, got {type(layout).__name__}'
            raise ConfigError(msg)
        self.layout = layout

    def distance_to_goal(self, p: np.ndarray) -> np.ndarray:
        return self.layout.distance_to_target(np.atleast_2d(np.asarray(p, dtype=np.float64)))

    def geodesic_distance(self, p: np.ndarray) -> np.ndarray:
        along, off = self.layout.path_position(p)
        return self.layout.true_path_length_m - along + off

    def sees_goal(self, p: np.ndarray) -> np.ndarray:
        return ~self.layout.in_trap(p)

    def distance_to_walls(self, p: np.ndarray) -> np.ndarray:
        return self.layout.distance_to_walls(p)

    def distance_to_path(self, p: np.ndarray) -> np.ndarray:
        return self.layout.path_position(p)[1]


class Stretch(NamedTuple):
    """Steps ``first .. last`` (inclusive; step k goes from state k to state k + 1)."""

    label: int      # CORRECT or INCORRECT
    first: int
    last: int

    @property
    def steps(self) -> int:
        return self.last - self.first + 1


class PlannedAnnotation(NamedTuple):
    episode: int
    stretch: Stretch
    coarse: bool
    reward: float
    start_ns: int
    end_ns: int


@dataclass
class SessionReport:
    """What one session did (modelled time, annotations by kind)."""

    run_id: str
    after_episode: int
    reviewed: list[int] = field(default_factory=list)
    planned: list[PlannedAnnotation] = field(default_factory=list)
    skipped_for_time: int = 0
    unwatched_for_time: list[int] = field(default_factory=list)
    seconds: float = 0.0
    revision: int = 0
    unreadable: list[str] = field(default_factory=list)

    @property
    def counts(self) -> dict[str, int]:
        out = {'coarse_negative': 0, 'coarse_positive': 0, 'fine_negative': 0,
               'fine_positive': 0}
        for p in self.planned:
            out[f'{"coarse" if p.coarse else "fine"}_{"positive" if p.reward > 0 else "negative"}'
                ] += 1
        return out

    def to_json(self) -> dict[str, Any]:
        return {'run_id': self.run_id, 'after_episode': self.after_episode,
                'reviewed': self.reviewed, 'annotations': len(self.planned), **self.counts,
                'annotated_states_steps': int(sum(p.stretch.steps for p in self.planned)),
                'skipped_for_time': self.skipped_for_time,
                'unwatched_for_time': self.unwatched_for_time, 'seconds': self.seconds,
                'revision': self.revision, 'unreadable': self.unreadable}


def _judge(p0: np.ndarray, p1: np.ndarray, min_move: np.ndarray, cfg: VirtualUserConfig,
           layout: JudgeLayout) -> np.ndarray:
    """CORRECT / INCORRECT / UNCLEAR of net moves ``p0[i] -> p1[i]`` (see the module doc)."""
    net = np.hypot(*(p1 - p0).T)
    moving = net >= min_move
    dd = layout.distance_to_goal(p1) - layout.distance_to_goal(p0)
    dg = layout.geodesic_distance(p1) - layout.geodesic_distance(p0)
    wrong_side = ~layout.sees_goal(p0)
    lured = moving & (dd <= -cfg.lure_fraction * net)
    stuck = ~moving & (layout.distance_to_walls(p1) <= cfg.trap_m)
    incorrect = wrong_side & (lured | stuck)
    near_path = layout.distance_to_path(p0) <= cfg.corridor_m
    correct = moving & ~incorrect & near_path & (dg <= -cfg.progress_fraction * net)
    return np.where(correct, CORRECT, np.where(incorrect, INCORRECT, UNCLEAR)).astype(np.int64)


def classify_steps(states: np.ndarray, cfg: VirtualUserConfig | None = None,
                   layout: JudgeLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """Judge each step ``k`` (state k -> k + 1) by the window centred on it (K,)."""
    cfg = cfg or VirtualUserConfig()
    p = np.asarray(states, dtype=np.float64)[:, :2]
    k = len(p) - 1
    if k < 1:
        return np.zeros(0, dtype=np.int64)
    half = cfg.window_steps // 2
    j = np.arange(k)
    lo = np.maximum(j + 1 - cfg.window_steps + half, 0)
    hi = np.minimum(lo + cfg.window_steps, k)
    lo = np.maximum(hi - cfg.window_steps, 0)
    min_move = cfg.min_move_m * (hi - lo) / cfg.window_steps
    return _judge(p[lo], p[hi], min_move, cfg, layout)


def find_stretches(labels: np.ndarray, gap_steps: int = 2) -> list[Stretch]:
    """Maximal runs of one judgement, tolerating ``gap_steps`` unclear steps inside."""
    out: list[Stretch] = []
    label, first, last, gap = UNCLEAR, -1, -1, 0
    for k, lab in enumerate(np.asarray(labels).tolist()):
        if lab == UNCLEAR:
            if label != UNCLEAR:
                gap += 1
                if gap > gap_steps:
                    out.append(Stretch(label, first, last))
                    label, gap = UNCLEAR, 0
            continue
        if lab == label:
            last, gap = k, 0
            continue
        if label != UNCLEAR:
            out.append(Stretch(label, first, last))
        label, first, last, gap = lab, k, k, 0
    if label != UNCLEAR:
        out.append(Stretch(label, first, last))
    return out


def stretch_holds(st: Stretch, states: np.ndarray, cfg: VirtualUserConfig,
                  layout: JudgeLayout = DEFAULT_LAYOUT) -> bool:
    """Whether a stretch's judgement holds from its first to its last state (piece by piece
    for a stretch longer than ``cfg.hold_steps``, if set)."""
    p = np.asarray(states, dtype=np.float64)[:, :2]
    if cfg.hold_steps == 0 or st.steps <= cfg.hold_steps:
        got = _judge(p[st.first:st.first + 1], p[st.last + 1:st.last + 2],
                     np.array([cfg.min_move_m]), cfg, layout)
        return bool(got[0] == st.label)
    # A long way round a winding path: its two ends alone may face the goal through a wall.
    pieces = st.steps // cfg.hold_steps
    bounds = np.rint(np.linspace(st.first, st.last + 1, pieces + 1)).astype(np.int64)
    got = _judge(p[bounds[:-1]], p[bounds[1:]], np.full(pieces, cfg.min_move_m), cfg, layout)
    return bool(np.all(got == st.label))


def plan_episode(episode: int, ep: EpisodeStates, cfg: VirtualUserConfig,
                 layout: JudgeLayout = DEFAULT_LAYOUT) -> list[PlannedAnnotation]:
    """The annotations the user would make on one episode, longest stretch first."""
    labels = classify_steps(ep.states, cfg, layout)
    plans = []
    for st in find_stretches(labels, cfg.gap_steps):
        if st.steps < cfg.min_steps or not stretch_holds(st, ep.states, cfg, layout):
            continue
        coarse = st.steps >= cfg.coarse_steps
        size = cfg.coarse_reward if coarse else cfg.fine_reward
        # The states the stretch's steps arrived at: first + 1 .. last + 1.
        start = int(ep.stamps_ns[st.first + 1])
        end = int(ep.stamps_ns[st.last + 1])
        plans.append(PlannedAnnotation(episode, st, coarse, size * st.label, start, end))
    plans.sort(key=lambda p: (-p.stretch.steps, p.start_ns))
    return plans


# The virtual user of the code's maze (0.1 s, at most 0.05 m per step): the text's scaled
# (scaled_config), and long stretches tested piece by piece, 5 s a piece (the module docstring).
CODE_USER = dataclasses.replace(scaled_config(0.1, 0.05), hold_steps=50)
CODE_JUDGE = CodeMazeJudgeLayout(CODE_LAYOUT)


def review_session(run_dir: str | Path, after_episode: int, cfg: VirtualUserConfig, *,
                   layout: JudgeLayout = DEFAULT_LAYOUT, decoder: MazeDecoder | None = None,
                   clock: Callable[[], int] = time.time_ns) -> SessionReport:
    """Review a run's newest recorded episodes and save the annotations; see the module doc.

    ``after_episode`` is the 0-based number of the episode just ended; the user reviews the
    recorded episodes numbered at most that, newest first, ``cfg.review_episodes`` of them.
    ``layout`` is what the maze is judged against and ``decoder`` reads its bags: for the
    code's maze, :data:`CODE_JUDGE` (or a :class:`CodeMazeJudgeLayout`), ``MazeDecoder(
    domain='maze-code')`` and :data:`CODE_USER` as ``cfg``.
    """
    run_dir = Path(run_dir)
    source = BagEpisodeSource(run_dir.parent, decoder or MazeDecoder())
    run_id = run_dir.name
    report = SessionReport(run_id, after_episode)
    path = annotations_path(run_dir)
    held = load_annotations(path) if path.exists() else AnnotationSet(run_id, 0, ())
    numbers = sorted((e.number for e in RunIndex.load(run_dir).episodes
                      if e.number <= after_episode), reverse=True)[:cfg.review_episodes]
    spent = 0.0
    new: list[Annotation] = []
    now = clock()
    out_of_time = False
    for i, number in enumerate(numbers):
        if out_of_time:
            report.unwatched_for_time += numbers[i:]
            break
        try:
            ep = source(run_id, number)
        except Exception as err:  # a person skips an episode that won't open
            report.unreadable.append(f'episode {number}: {err}')
            continue
        watch = (ep.end_ns - ep.start_ns) * 1e-9 / cfg.playback_speed
        if spent + watch > cfg.budget_s:
            report.unwatched_for_time += numbers[i:]
            break
        spent += watch
        report.reviewed.append(number)
        for plan in plan_episode(number, ep, cfg, layout):
            cost = cfg.coarse_s if plan.coarse else cfg.fine_s
            if out_of_time or spent + cost > cfg.budget_s:
                out_of_time = True
                report.skipped_for_time += 1
                continue
            spent += cost
            report.planned.append(plan)
            new.append(Annotation(
                f'vu-{after_episode}-{number}-{plan.stretch.first}', run_id, number,
                plan.start_ns, plan.end_ns, plan.reward, now, now))
    report.seconds = spent
    known = {a.id for a in held.annotations}
    merged = tuple(held.annotations) + tuple(a for a in new if a.id not in known)
    aset = AnnotationSet(run_id, held.revision + 1, merged)
    _save_locked(path, aset)
    report.revision = aset.revision
    return report


def session_after(episode_number: int, cfg: VirtualUserConfig) -> bool:
    """Whether a session follows the 0-based episode ``episode_number``."""
    return episode_number + 1 in cfg.sessions


def recorded_episodes(cfg: VirtualUserConfig) -> set[int]:
    """The 0-based episode numbers a session reviews (the ones worth recording)."""
    out: set[int] = set()
    for s in cfg.sessions:
        out.update(range(max(0, s - cfg.review_episodes), s))
    return out


def summarize_sessions(reports: Sequence[SessionReport]) -> dict[str, Any]:
    """Per session number: mean annotations by kind and modelled time over runs."""
    by: dict[int, list[SessionReport]] = {}
    for r in reports:
        by.setdefault(r.after_episode + 1, []).append(r)
    out: dict[str, Any] = {}
    for session, reps in sorted(by.items()):
        counts = [r.counts for r in reps]
        out[str(session)] = {
            'runs': len(reps),
            'annotations_mean': float(np.mean([len(r.planned) for r in reps])),
            'annotations_max': int(max(len(r.planned) for r in reps)),
            **{f'{k}_mean': float(np.mean([c[k] for c in counts])) for k in counts[0]},
            'seconds_mean': float(np.mean([r.seconds for r in reps])),
            'seconds_max': float(max(r.seconds for r in reps)),
            'sessions_out_of_time': int(sum(r.skipped_for_time > 0 or bool(r.unwatched_for_time)
                                            for r in reps)),
        }
    return out


LOCK_TIMEOUT_S = 5.0


def _save_locked(path: Path, aset: AnnotationSet) -> None:
    """Save under the file's write lock (annotations.lock_path), as the reel does: a reel
    window open on the run keeps the lock, and the virtual user then refuses to write rather
    than replace that window's work."""
    from filelock import FileLock, Timeout

    lock = FileLock(lock_path(path), thread_local=False)
    try:
        lock.acquire(timeout=LOCK_TIMEOUT_S)
    except Timeout:
        msg = (f'{path} is open for writing elsewhere (a reel window holds {lock_path(path)}); '
               'close it, then run the virtual user again')
        raise AnnotationError(msg) from None
    try:
        save_annotations(path, aset)
    finally:
        lock.release()
