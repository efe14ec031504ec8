"""Fig 5.4: the deceptive maze with and without human feedback at episodes 10, 50 and 100.

``idrrl-experiment fig5.4`` runs ``runs`` seeded Q-learners per condition (one vectorised
batch each) for ``episodes`` episodes of at most 1,000 steps:

* ``no feedback``: Q-learning on the domain reward alone;
* ``feedback (shaping)``: the same learners (same seeds, so identical until the first session),
  each with its own virtual user: the episodes a session will review are recorded as bags
  (``bags/<run_id>/``, one bag per episode, :func:`~idrrl_learner.feedback_bags.
  write_maze_episode`); after episodes 10, 50 and 100 the user
  (:mod:`~idrrl_learner.experiments.virtual_user`) reads those bags and writes the run's
  ``annotations.json``; the learner loads the file, resolves each annotation to the states in
  its span by reading the bags (:class:`~idrrl_learner.feedback_bags.BagEpisodeSource`),
  rebuilds its H (:class:`~idrrl_learner.feedback.HumanFeedback`) and from the next step on
  learns from ``r + w * H(s')``;
* optionally (``--with-direct-q``) ``feedback (direct Q)``: the same annotations applied as direct
  Q updates (:func:`~idrrl_learner.feedback.apply_direct_updates`) instead of shaping.

The code reading (``--reading code``, :func:`code_settings`; default ``--out``
``results/fig5.4-code``) runs the maze as the thesis author's code poses it ('maze-code',
:mod:`~idrrl_learner.domains.maze_code`: 3 forward actions at 0.5 m/s, 0.1 s steps, the
laser's -10, 10 x the decrease of the straight-line distance to the target, +1000 in the goal
box) with the code's learner (Q(lambda) with accumulating traces, lambda 0.5, gamma 0.99,
alpha 0.1, epsilon 0.1; 32 tilings of 0.05 m x 0.05 m x 0.1 rad, hashed into 2^22 float32
rows; tiles first seen U[0, 1/32]; the TD target bootstraps after the goal too), 20 runs x 200
episodes of at most 1,000 steps (the code's HRI2016), feedback after episodes 10, 50, 100.
Its conditions: ``no feedback``, one per feedback integration (``integrations``: by default
``shaping``, ``direct_q_code`` -- the code's own --, ``near_state`` and ``potential``; see
:mod:`idrrl_learner.feedback`), each learner with its own virtual user (judging through
:class:`~idrrl_learner.experiments.virtual_user.CodeMazeJudgeLayout` with the user's time
settings scaled to the 0.1 s step, :data:`~idrrl_learner.experiments.virtual_user.CODE_USER`),
and an upper bound, ``oracle (...)`` (``oracle``; default with shaping): from the first
session on, every learner has the annotations of ``oracle_episodes`` recorded traversals of
the true path by a scripted pure-pursuit driver, +1 on all of each (:func:`record_code_oracle`;
applied once, not re-given at later sessions). All conditions share the seeds, so they are
identical until the first session (``--fig54-integrations`` and ``--fig54-oracle`` choose the
conditions). The summary adds per condition the goal-reach rate, return, time in the trap (the
inside of the inner U) and best progress along the true path per block of episodes, the
direct updates per session, and Welch tests of each feedback condition against ``no
feedback`` on the final return and the final time in the trap (``comparisons``); curves.csv
gains a ``progress_m`` column and plot.png a progress panel.

Outputs in ``--out`` (default ``results/fig5.4``): ``summary.json`` (settings, per-condition
metrics, per-session annotation counts and modelled times, rejections, claims),
``curves.csv`` (per condition and episode: mean and SEM of the return, goal-reach rate),
``runs.npz``, ``table.md``, ``plot.png`` (return and goal-reach rate per episode) and
``paths.png`` (the maze with the last episode of the first runs of each condition and run 0's
H). ``idrrl-experiment maze-layout`` draws ``maze-layout.png`` (the layout alone).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from idrrl_bags.run_index import RunIndex, open_run
from idrrl_interfaces.annotations import (
    Annotation,
    AnnotationSet,
    annotations_path,
    load_annotations,
    save_annotations,
)
from idrrl_learner.agents import QLearningAgent
from idrrl_learner.atomic import atomic_open
from idrrl_learner.config import (
    READINGS,
    QLearningConfig,
    TileCodingConfig,
    for_reading,
    to_flat_dict,
)
from idrrl_learner.domains.maze import (
    DEFAULT_LAYOUT,
    MazeEnv,
    MazeLayout,
    MazeVectorEnv,
    wrap_angle,
)
from idrrl_learner.domains.maze_code import (
    CODE_LAYOUT,
    CodeMazeLayout,
    MazeCodeEnv,
    MazeCodeVectorEnv,
)
from idrrl_learner.domains.maze_code import DOMAIN_NAME as CODE_DOMAIN
from idrrl_learner.errors import ConfigError
from idrrl_learner.experiments import stats
from idrrl_learner.experiments.virtual_user import (
    CODE_USER,
    CodeMazeJudgeLayout,
    SessionReport,
    VirtualUserConfig,
    recorded_episodes,
    review_session,
    session_after,
    summarize_sessions,
)
from idrrl_learner.feedback import (
    DIRECT_INTEGRATIONS,
    INTEGRATIONS,
    FeedbackConfig,
    HumanFeedback,
    ShapedReward,
    apply_direct_updates,
)
from idrrl_learner.feedback_bags import BagEpisodeSource, MazeDecoder, write_maze_episode
from idrrl_learner.runner import TrainingLog, train

NO_FEEDBACK = 'no feedback'
SHAPING = 'feedback (shaping)'
DIRECT = 'feedback (direct Q)'
DIRECT_CODE = 'feedback (direct Q, code)'
NEAR_STATE = 'feedback (near state)'
POTENTIAL = 'feedback (potential)'
# The condition of each feedback integration (feedback.INTEGRATIONS), and the short key of its
# run ids and bag directories.
INTEGRATION_LABELS = {'shaping': SHAPING, 'direct_q': DIRECT, 'direct_q_code': DIRECT_CODE,
                      'near_state': NEAR_STATE, 'potential': POTENTIAL}
_KEYS = {'shaping': 'shaping', 'direct_q': 'direct', 'direct_q_code': 'direct-code',
         'near_state': 'near', 'potential': 'potential'}
# The code reading's feedback conditions by default: the thesis's shaping, the maze code's
# direct updates, its switched-off near-state shaping, and potential-based shaping.
CODE_INTEGRATIONS = ('shaping', 'direct_q_code', 'near_state', 'potential')


def oracle_label(integration: str) -> str:
    """The oracle condition of ``integration``: 'oracle (shaping)', 'oracle (direct Q, code)'."""
    return f'oracle ({INTEGRATION_LABELS[integration][len("feedback ("):-1]})'

THESIS = {
    'source': 'Curran 2017, Sec 5.3.1, Fig 5.4',
    'no feedback': 'return converges near 0; the goal is never reached (loops near the goal '
                   'on the wrong side of the wall)',
    'feedback': 'feedback at episodes 10, 50, 100; by episode 200 the agent reaches the goal '
                'nearly every episode',
    'runs': 50, 'episodes': 200, 'steps': 1000,
}

MAZE_Q = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                         tiles=TileCodingConfig(n_tilings=16, intervals=10))
# H over the whole robot state (x, y, theta), as the thesis's feedback is on robot states: the
# heading tells "going up the true path" from "going at the wall" in the same place.
MAZE_FEEDBACK = FeedbackConfig(shaping_weight=1.0, width=0.1, n_tilings=16)

THESIS_CODE = {
    'source': "the thesis author's code, curranw/Core b54a1af: src/HRI2016.cpp, "
              'Experiments/TurtleMaze (../shared/notes/author-code-facts.md, "Maze with '
              'feedback")',
    'learner': 'Q-learning with eligibility traces (lambda 0.5, gamma 0.99, alpha 0.1, '
               'epsilon 0.1), 32 tilings of 0.05 m x 0.05 m x 0.1 rad',
    'feedback': 'after episodes 10, 50, 100: one-off direct Q updates (s\' = s, every action, '
                'through the traces, earlier files again); the human feedback files are not '
                'in the repository',
    'runs': 20, 'episodes': 200, 'steps': 1000,
}

# The maze code's learner (HRI2016.cpp): Watkins's Q(lambda) with accumulating traces (QTiles
# e_update), 32 tilings of 0.05 m x 0.05 m x 0.1 rad (absolute widths are always hashed; 2^22
# float32 rows of 3 actions are 48 MiB per learner), tiles first seen U[0, 1/32] and the
# target bootstrapping after the goal too (the 'code' bundle of QLearningConfig).
CODE_Q = for_reading(QLearningConfig, 'code', alpha=0.1, gamma=0.99, epsilon=0.1,
                     traces='accumulating', trace_lambda=0.5, trace_min=0.01,
                     tiles=TileCodingConfig(n_tilings=32, widths='0.05,0.05,0.1',
                                            memory_size=2**22, weight_dtype='float32'))
# H for the code's maze (our choice; the code has no H: its direct updates generalise through
# the learner's own tiles): tiles of 1/15 of each range, about 1.0 m x 1.0 m x 0.42 rad, as
# the text maze's 1 m, over (x, y, theta); 16 tilings.
CODE_FEEDBACK = FeedbackConfig(shaping_weight=1.0, width=1.0 / 15.0, n_tilings=16)


class Condition(NamedTuple):
    """One condition of a Fig 5.4 run: its label, integration (None: no feedback), oracle."""

    label: str
    integration: str | None
    oracle: bool = False


@dataclass(frozen=True)
class Fig54Settings:
    """One Fig 5.4 run (the defaults are the thesis's text at its scale; :func:`code_settings`
    gives the code reading's).

    ``reading`` selects the maze: 'text' (:class:`~idrrl_learner.domains.maze.MazeLayout`) or
    'code' (:class:`~idrrl_learner.domains.maze_code.CodeMazeLayout`, domain 'maze-code');
    ``layout`` must be of that maze. ``integrations`` are the feedback conditions, one per
    integration (empty: shaping, plus 'direct_q' with ``direct``, the text's conditions);
    ``oracle`` the integrations that get an oracle condition (``oracle_episodes`` scripted
    traversals of the true path, +1 on all of each, from the first session on).
    """

    runs: int = 50
    episodes: int = 200
    max_episode_steps: int = 1000
    seed: int = 0
    q: QLearningConfig = MAZE_Q
    feedback: FeedbackConfig = MAZE_FEEDBACK
    user: VirtualUserConfig = field(default_factory=VirtualUserConfig)
    direct: bool = False
    quick: bool = False
    layout: MazeLayout | CodeMazeLayout = DEFAULT_LAYOUT
    keep_bags: bool = True
    reading: str = 'text'
    integrations: tuple[str, ...] = ()
    oracle: tuple[str, ...] = ()
    oracle_episodes: int = 6

    def __post_init__(self) -> None:
        if self.reading not in READINGS:
            msg = f'reading = {self.reading!r} is invalid: expected one of {", ".join(READINGS)}'
            raise ConfigError(msg)
        want = CodeMazeLayout if self.reading == 'code' else MazeLayout
        if not isinstance(self.layout, want):
            msg = (f'layout is a {type(self.layout).__name__}: expected a {want.__name__} for '
                   f'the {self.reading} reading')
            raise ConfigError(msg)
        for name in ('integrations', 'oracle'):
            value = getattr(self, name)
            if not isinstance(value, tuple) or any(v not in INTEGRATIONS for v in value) or \
                    len(set(value)) != len(value):
                msg = (f'{name} = {value!r} is invalid: expected a tuple of distinct '
                       f'integrations from {", ".join(INTEGRATIONS)}')
                raise ConfigError(msg)
        n = self.oracle_episodes
        if self.oracle and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            msg = f'oracle_episodes = {n!r} is invalid: expected an integer >= 1'
            raise ConfigError(msg)

    @property
    def feedback_integrations(self) -> tuple[str, ...]:
        """The integrations of the virtual-user conditions, in order."""
        chosen = self.integrations or ('shaping',)
        return chosen + (('direct_q',) if self.direct and 'direct_q' not in chosen else ())

    def conditions(self) -> list[Condition]:
        """No feedback, one condition per integration, then the oracles."""
        return ([Condition(NO_FEEDBACK, None)]
                + [Condition(INTEGRATION_LABELS[i], i) for i in self.feedback_integrations]
                + [Condition(oracle_label(i), i, True) for i in self.oracle])


# Quick mode (tests, a first look): 4 runs x 40 episodes of at most 400 steps (the trap forms
# within the first ~20 steps of an episode), sessions after episodes 5, 15 and 25.
# Fig54Settings keyword arguments (as code_settings takes them).
QUICK: dict[str, Any] = {'runs': 4, 'episodes': 40, 'max_episode_steps': 400,
                         'user': VirtualUserConfig(sessions=(5, 15, 25))}


def code_settings(**changes: Any) -> Fig54Settings:
    """The code reading of Fig 5.4 (see the module docstring), with ``changes`` applied:
    20 runs x 200 episodes of at most 1,000 steps, the code's learner and maze, every
    integration, an oracle with shaping."""
    base = Fig54Settings(runs=20, episodes=200, max_episode_steps=1000, q=CODE_Q,
                         feedback=CODE_FEEDBACK, user=CODE_USER, layout=CODE_LAYOUT,
                         reading='code', integrations=CODE_INTEGRATIONS, oracle=('shaping',))
    return dataclasses.replace(base, **changes)


# The code reading's quick mode: 4 runs x 40 episodes of at most 400 steps (the true path
# takes ~720 steps, so no goal: a look at the machinery and the first learning), sessions
# after episodes 5, 15 and 25.
QUICK_CODE = {'runs': 4, 'episodes': 40, 'max_episode_steps': 400,
              'user': dataclasses.replace(CODE_USER, sessions=(5, 15, 25))}


class Trajectory(NamedTuple):
    """One finished episode of one copy: states 0..K, the K actions and rewards."""

    copy: int
    number: int            # 0-based episode number of the copy
    stamps_ns: np.ndarray  # (K + 1,) sim time of each state
    states: np.ndarray     # (K + 1, n)
    actions: np.ndarray    # (K,)
    rewards: np.ndarray    # (K,)
    terminated: bool


class EpisodeTap:
    """A VectorEnv wrapper that hands every finished episode of every copy to ``on_episode``.

    The callback runs inside ``reset_where`` -- after the learner's update of the episode's
    last step and before the copy restarts -- so whatever it changes (the feedback) acts from
    the next episode's first step on. Sim time runs per copy: state ``k`` of an episode is
    stamped ``start + k * dt_ns`` and an episode starts one step after the previous one ended.
    """

    def __init__(self, env: MazeVectorEnv | MazeCodeVectorEnv,
                 on_episode: Callable[[Trajectory], None]) -> None:
        self.env = env
        self.spec = env.spec
        self.num_envs = env.num_envs
        self.on_episode = on_episode
        self.dt_ns = int(round(env.dt_s * 1e9))
        b, t, n = env.num_envs, env.spec.max_episode_steps, env.spec.n_states
        self._states = np.zeros((b, t + 1, n))
        self._actions = np.zeros((b, t), dtype=np.int64)
        self._rewards = np.zeros((b, t))
        self._len = np.zeros(b, dtype=np.int64)
        self._number = np.zeros(b, dtype=np.int64)
        self._start_ns = np.zeros(b, dtype=np.int64)
        self._terminated = np.zeros(b, dtype=bool)
        self._rows = np.arange(b)

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        obs = self.env.reset(seed=seed)
        self._states[:, 0] = obs
        self._len[:] = 0
        self._number[:] = 0
        self._start_ns[:] = 0
        return obs

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        obs, rewards, terminated, truncated = self.env.step(actions)
        k = self._len
        self._actions[self._rows, k] = actions
        self._rewards[self._rows, k] = rewards
        self._states[self._rows, k + 1] = obs
        self._len += 1
        self._terminated = terminated
        return obs, rewards, terminated, truncated

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        for b in np.flatnonzero(mask).tolist():
            k = int(self._len[b])
            start = int(self._start_ns[b])
            self.on_episode(Trajectory(
                b, int(self._number[b]), start + self.dt_ns * np.arange(k + 1, dtype=np.int64),
                self._states[b, :k + 1].copy(), self._actions[b, :k].copy(),
                self._rewards[b, :k].copy(), bool(self._terminated[b])))
            self._start_ns[b] = start + self.dt_ns * (k + 1)
            self._number[b] += 1
            self._len[b] = 0
        obs = self.env.reset_where(mask)
        self._states[mask, 0] = obs[mask]
        return obs


@dataclass
class ConditionResult:
    label: str
    log: TrainingLog
    seconds: float
    sessions: list[SessionReport] = field(default_factory=list)
    applies: list[dict[str, Any]] = field(default_factory=list)
    last_paths: dict[int, np.ndarray] = field(default_factory=dict)
    h_grid: np.ndarray | None = None
    bag_seconds: float = 0.0
    user_seconds: float = 0.0
    direct_seconds: float = 0.0
    trap: np.ndarray | None = None  # (runs, episodes) fraction of states in the trap
    progress: np.ndarray | None = None  # (runs, episodes) best progress along the true path, m


def _trap(result: ConditionResult) -> np.ndarray:
    """``result.trap``, which :func:`run_condition` always fills."""
    assert result.trap is not None
    return result.trap


TRAP_M = 1.5


def trap_fraction(states: np.ndarray, layout: MazeLayout | CodeMazeLayout = DEFAULT_LAYOUT,
                  trap_m: float = TRAP_M) -> float:
    """Fraction of an episode's states in the trap: the text's maze, on the wrong side within
    ``trap_m`` of a wall; the code's maze, inside the inner U (``CodeMazeLayout.in_trap``)."""
    p = np.asarray(states, dtype=np.float64)[:, :2]
    if isinstance(layout, CodeMazeLayout):
        return float(layout.in_trap(p).mean())
    inside = ~layout.sees_goal(p) & (layout.distance_to_walls(p) <= trap_m)
    return float(inside.mean())


def path_progress(states: np.ndarray, layout: CodeMazeLayout = CODE_LAYOUT) -> float:
    """The code's maze: the best progress (m) of an episode along the true path, the largest
    ``along_m`` of :meth:`~idrrl_learner.domains.maze_code.CodeMazeLayout.path_position`."""
    along, _ = layout.path_position(np.asarray(states, dtype=np.float64)[:, :2])
    finite = along[np.isfinite(along)]
    return float(finite.max()) if finite.size else 0.0


def _run_id(label: str, b: int, integration: str | None = None, *, code: bool = False) -> str:
    if not code:
        key = {NO_FEEDBACK: 'none', SHAPING: 'shaping', DIRECT: 'direct'}.get(label)
        if key is None:
            key = _KEYS[integration] if integration else 'none'
        return f'maze-{key}-run{b:02d}'
    key = _KEYS[integration] if integration else 'none'
    return f'maze-code-{key}-run{b:02d}'


def _integration_of(label: str) -> str | None:
    if label == NO_FEEDBACK:
        return None
    for integration, lab in INTEGRATION_LABELS.items():
        if lab == label:
            return integration
    msg = (f'condition {label!r} is unknown: expected {NO_FEEDBACK!r} or one of '
           f'{", ".join(map(repr, INTEGRATION_LABELS.values()))} (or give its integration)')
    raise ConfigError(msg)


def make_env(settings: Fig54Settings) -> MazeVectorEnv | MazeCodeVectorEnv:
    """The vector env of ``settings.runs`` copies of the reading's maze."""
    layout = settings.layout  # a CodeMazeLayout exactly for the code reading (__post_init__)
    if isinstance(layout, CodeMazeLayout):
        return MazeCodeVectorEnv(settings.runs, settings.max_episode_steps, layout=layout)
    return MazeVectorEnv(settings.runs, layout, settings.max_episode_steps)


def run_condition(label: str, settings: Fig54Settings, out: Path,
                  show_progress: bool = True, *, oracle: AnnotationSet | None = None,
                  tag: str | None = None, integration: str | None = None) -> ConditionResult:
    """Train ``settings.runs`` learners of one condition; see the module docstring.

    ``integration`` is the feedback integration (default: the one ``label`` names, see
    :data:`INTEGRATION_LABELS`; none for :data:`NO_FEEDBACK`). With ``oracle`` (not the
    thesis's protocol), every learner gets that annotation set at the first session instead
    of a virtual user's (its run's bags must be under ``out / 'bags' / tag``), and no episode
    is recorded. ``tag`` names the condition's bag directory (default: from ``label``).
    """
    b_runs = settings.runs
    code = settings.reading == 'code'
    env = make_env(settings)
    spec = env.spec
    agent = QLearningAgent(spec, settings.q, b_runs, settings.seed)
    if integration is None:
        integration = _integration_of(label)
    with_feedback = integration is not None
    tag = tag or label.replace(' ', '_').replace('(', '').replace(')', '').replace(',', '')
    bags_root = out / 'bags' / tag
    if with_feedback and bags_root.exists() and oracle is None:
        shutil.rmtree(bags_root)
    fcfg = dataclasses.replace(settings.feedback, integration=integration or 'shaping')
    direct = with_feedback and fcfg.integration in DIRECT_INTEGRATIONS
    domain = CODE_DOMAIN if code else 'maze'
    decoder = MazeDecoder(speed_m_s=env.speed_m_s, turn_rate_rad_s=env.turn_rate_rad_s,
                          domain=domain)
    source = BagEpisodeSource(bags_root, decoder)
    feedback = HumanFeedback(spec, fcfg, source, num_learners=b_runs)
    result = ConditionResult(label, None, 0.0)  # type: ignore[arg-type]
    trap = result.trap = np.zeros((b_runs, settings.episodes))
    progress = result.progress = np.zeros((b_runs, settings.episodes))
    layout = settings.layout  # a CodeMazeLayout exactly when code (__post_init__)
    if isinstance(layout, CodeMazeLayout):
        judge: Any = CodeMazeJudgeLayout(layout)
        g_start = 0.0
    else:
        judge = layout
        g_start = float(layout.geodesic_distance(np.array([layout.start]))[0])
    record = recorded_episodes(settings.user)
    runs: dict[int, RunIndex] = {}
    last = settings.episodes - 1
    show = set(range(min(b_runs, 4)))

    def on_episode(tr: Trajectory) -> None:
        if tr.number <= last:
            trap[tr.copy, tr.number] = trap_fraction(tr.states, layout)
            if isinstance(layout, CodeMazeLayout):
                progress[tr.copy, tr.number] = path_progress(tr.states, layout)
            else:
                g = layout.geodesic_distance(tr.states[:, :2])
                progress[tr.copy, tr.number] = g_start - float(g.min())
        if tr.number == last and tr.copy in show:
            result.last_paths[tr.copy] = tr.states[:, :2].copy()
        if not with_feedback or tr.number > last:
            return
        b = tr.copy
        if oracle is not None:
            if tr.number + 1 == settings.user.sessions[0]:
                applied = feedback.apply(oracle, learner=b)
                updates = apply_direct_updates(agent, feedback, b) if direct else 0
                result.applies.append({
                    'run': b, 'after_episode': tr.number + 1, 'status': applied.status,
                    'accepted': applied.accepted, 'rejected': dict(applied.rejected),
                    'samples': applied.samples, 'resolve_s': applied.resolve_s,
                    'new_direct_samples': applied.new_direct_samples,
                    'direct_updates': updates})
            return
        if tr.number in record:
            t0 = time.perf_counter()
            run = runs.get(b)
            if run is None:
                run = runs[b] = open_run(bags_root, _run_id(label, b, integration, code=code))
            write_maze_episode(run, tr.number, stamps_ns=tr.stamps_ns, states=tr.states,
                               actions=tr.actions, rewards=tr.rewards,
                               terminated=tr.terminated, sim_episode=tr.number + 1,
                               speed_m_s=env.speed_m_s, turn_rate_rad_s=env.turn_rate_rad_s,
                               domain=domain)
            result.bag_seconds += time.perf_counter() - t0
        if session_after(tr.number, settings.user) and b in runs:
            t0 = time.perf_counter()
            rep = review_session(runs[b].run_dir, tr.number, settings.user, layout=judge,
                                 decoder=decoder if code else None)
            result.user_seconds += time.perf_counter() - t0
            result.sessions.append(rep)
            aset = load_annotations(annotations_path(runs[b].run_dir))
            applied = feedback.apply(aset, learner=b)
            t0 = time.perf_counter()
            updates = apply_direct_updates(agent, feedback, b) if direct else 0
            result.direct_seconds += time.perf_counter() - t0
            result.applies.append({
                'run': b, 'after_episode': tr.number + 1, 'status': applied.status,
                'accepted': applied.accepted, 'rejected': dict(applied.rejected),
                'samples': applied.samples, 'resolve_s': applied.resolve_s,
                'new_direct_samples': applied.new_direct_samples, 'direct_updates': updates})

    tap = EpisodeTap(env, on_episode)
    bar = None
    if show_progress:
        from tqdm import tqdm
        bar = tqdm(total=b_runs * settings.episodes, desc=f'fig5.4 {label}', unit='ep',
                   leave=False, mininterval=1.0)
    t0 = time.perf_counter()
    log = train(agent, tap, settings.episodes, seed=settings.seed,
                progress=None if bar is None else bar.update,
                shaping=ShapedReward(feedback) if with_feedback else None)
    if bar is not None:
        bar.close()
    result.log = log
    result.seconds = time.perf_counter() - t0
    if with_feedback:
        result.h_grid = h_grid(feedback, settings.layout, learner=0)
        if not settings.keep_bags:
            shutil.rmtree(bags_root, ignore_errors=True)
    return result


def layout_box(layout: MazeLayout | CodeMazeLayout) -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)`` of a maze's positions: the text's arena, the code's state box."""
    if isinstance(layout, CodeMazeLayout):
        return (layout.state_low[0], layout.state_low[1], layout.state_high[0],
                layout.state_high[1])
    return (0.0, 0.0, layout.width_m, layout.height_m)


def h_grid(feedback: HumanFeedback, layout: MazeLayout | CodeMazeLayout, learner: int = 0,
           resolution_m: float = 0.1, headings: int = 8) -> np.ndarray:
    """H of one learner on a grid of positions, averaged over ``headings`` headings (ny, nx)."""
    x0, y0, x1, y1 = layout_box(layout)
    xs = np.arange(x0 + resolution_m / 2, x1, resolution_m)
    ys = np.arange(y0 + resolution_m / 2, y1, resolution_m)
    gx, gy = np.meshgrid(xs, ys)
    total = np.zeros(gx.size)
    for theta in -math.pi + 2 * math.pi * (np.arange(headings) + 0.5) / headings:
        pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, theta)])
        total += feedback.value_at(learner, pts)
    return (total / headings).reshape(gy.shape)


# --- the experiment ------------------------------------------------------------------------

def _metrics(log: TrainingLog, trap: np.ndarray | None = None,
             progress: np.ndarray | None = None) -> dict[str, Any]:
    e = log.returns.shape[1]
    k_final = max(1, int(round(e * 0.1)))
    final = log.returns[:, -k_final:].mean(axis=1)
    reached = log.reached
    first = [int(np.flatnonzero(r)[0]) + 1 if r.any() else None for r in reached]
    return {
        'final_return_mean': float(final.mean()),
        'final_return_sem': float(stats.mean_sem(final)[1]),
        'return_mean': float(log.returns.mean()),
        'goal_rate_final': float(reached[:, -k_final:].mean()),
        'goal_rate_last_episode': float(reached[:, -1].mean()),
        'goal_episodes': int(reached.sum()),
        'runs_reaching_goal': int(reached.any(axis=1).sum()),
        'first_goal_episode': first,
        'length_final_mean': float(log.lengths[:, -k_final:].mean()),
        'final_episodes': k_final,
        **({'trap_fraction_final': float(trap[:, -k_final:].mean()),
            'trap_fraction_first': float(trap[:, :k_final].mean())}
           if trap is not None else {}),
        **({'progress_m_final': float(progress[:, -k_final:].mean()),
            'progress_m_max': float(progress.max())} if progress is not None else {}),
        **({'shaped_final_return_mean': float(log.shaped_returns[:, -k_final:].mean())}
           if log.shaped_returns is not None else {}),
    }


def _claims(results: dict[str, ConditionResult]) -> list[dict[str, Any]]:
    out = []
    # The text's claims are about its shaping condition (or the first feedback condition).
    fed = SHAPING if SHAPING in results else next(k for k in results if k != NO_FEEDBACK)
    none = results[NO_FEEDBACK].log
    shaped = results[fed].log
    m_none = _metrics(none, results[NO_FEEDBACK].trap)
    m_shaped = _metrics(shaped, results[fed].trap)
    out.append({'text': 'without feedback the return converges near 0 (|mean return, last '
                        '10% of episodes| <= 10, i.e. 1% of the goal reward)',
                'measured': m_none['final_return_mean'],
                'holds': abs(m_none['final_return_mean']) <= 10.0})
    out.append({'text': 'without feedback the goal is never reached',
                'measured': m_none['goal_episodes'], 'holds': m_none['goal_episodes'] == 0})
    out.append({'text': 'with feedback the goal is reached in nearly every episode by the end '
                        '(goal-reach rate, last 10% of episodes, >= 0.9)',
                'measured': m_shaped['goal_rate_final'],
                'holds': m_shaped['goal_rate_final'] >= 0.9})
    k = m_shaped['final_episodes']
    t, p = stats.welch_t(shaped.returns[:, -k:].mean(axis=1), none.returns[:, -k:].mean(axis=1))
    out.append({'text': 'with feedback the final return is higher than without (Welch p < 0.05)',
                'measured': m_shaped['final_return_mean'] - m_none['final_return_mean'],
                'p': p, 'holds': bool(m_shaped['final_return_mean'] > m_none['final_return_mean']
                                      and p < 0.05)})
    trap_none = _trap(results[NO_FEEDBACK])[:, -k:].mean(axis=1)
    trap_shaped = _trap(results[fed])[:, -k:].mean(axis=1)
    t, p = stats.welch_t(trap_shaped, trap_none)
    out.append({'text': '(ours) feedback takes the agent out of the trap: less time on the '
                        'wrong side near the wall, last 10% of episodes (Welch p < 0.05)',
                'measured': float(trap_shaped.mean() - trap_none.mean()), 'p': p,
                'holds': bool(trap_shaped.mean() < trap_none.mean() and p < 0.05)})
    return out


def _code_claims(results: dict[str, ConditionResult],
                 comparisons: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The thesis's claims that carry over to the code's maze, per virtual-user condition.

    (The text's "return near 0 without feedback" does not: the code's reward charges -10 for
    every step at a wall, so a trapped robot's return is far below 0.)
    """
    none = _metrics(results[NO_FEEDBACK].log)
    out = [{'text': 'without feedback the goal is never reached',
            'measured': none['goal_episodes'], 'holds': none['goal_episodes'] == 0}]
    for lab, res in results.items():
        if lab == NO_FEEDBACK or lab.startswith('oracle'):
            continue
        m = _metrics(res.log)
        c = comparisons[lab]
        out.append({'text': f'{lab}: the goal is reached in nearly every episode by the end '
                            '(goal-reach rate, last 10% of episodes, >= 0.9)',
                    'measured': m['goal_rate_final'], 'holds': m['goal_rate_final'] >= 0.9})
        out.append({'text': f'{lab}: the final return is higher than without feedback '
                            '(Welch p < 0.05)',
                    'measured': c['final_return_diff'], 'p': c['final_return_p'],
                    'holds': bool(c['final_return_diff'] > 0 and c['final_return_p'] < 0.05)})
        out.append({'text': f'(ours) {lab}: less time in the trap (inside the inner U) than '
                            'without feedback, last 10% of episodes (Welch p < 0.05)',
                    'measured': c['trap_final_diff'], 'p': c['trap_final_p'],
                    'holds': bool(c['trap_final_diff'] < 0 and c['trap_final_p'] < 0.05)})
    return out


def _comparisons(results: dict[str, ConditionResult]) -> dict[str, dict[str, Any]]:
    """Welch tests of each feedback condition against no feedback: final return and trap time
    (per-run means over the last 10% of episodes)."""
    none = results[NO_FEEDBACK]
    k = _metrics(none.log)['final_episodes']
    r0 = none.log.returns[:, -k:].mean(axis=1)
    t0 = _trap(none)[:, -k:].mean(axis=1)
    out = {}
    for lab, res in results.items():
        if lab == NO_FEEDBACK:
            continue
        r1 = res.log.returns[:, -k:].mean(axis=1)
        t1 = _trap(res)[:, -k:].mean(axis=1)
        tr, pr = stats.welch_t(r1, r0)
        tt, pt = stats.welch_t(t1, t0)
        out[lab] = {'final_return_diff': float(r1.mean() - r0.mean()), 'final_return_t': tr,
                    'final_return_p': pr, 'trap_final_diff': float(t1.mean() - t0.mean()),
                    'trap_final_t': tt, 'trap_final_p': pt}
    return out


def _blocks(episodes: int, n_blocks: int = 20) -> list[np.ndarray]:
    """Episode indices in ``min(n_blocks, episodes)`` consecutive blocks (200: 20 of 10)."""
    return np.array_split(np.arange(episodes), min(n_blocks, episodes))


def _code_metrics(res: ConditionResult) -> dict[str, Any]:
    """The code reading's additions: per block of episodes, the goal-reach rate and progress."""
    blocks = _blocks(res.log.returns.shape[1])
    e = res.log.returns.shape[1]
    progress = res.progress if res.progress is not None else np.zeros_like(res.log.returns)
    trap = res.trap if res.trap is not None else np.zeros_like(res.log.returns)
    k_final = max(1, int(round(e * 0.1)))
    return {
        'block_episodes': [[int(b[0]) + 1, int(b[-1]) + 1] for b in blocks],
        'goal_rate_by_block': [float(res.log.reached[:, b].mean()) for b in blocks],
        'progress_m_by_block': [float(progress[:, b].mean()) for b in blocks],
        'trap_fraction_by_block': [float(trap[:, b].mean()) for b in blocks],
        'return_by_block': [float(res.log.returns[:, b].mean()) for b in blocks],
        'progress_m_first': float(progress[:, :k_final].mean()),
        'direct_update_seconds': res.direct_seconds,
        # Per session (after episode), mean over runs: the samples held after it, the samples
        # it queued for direct updates (direct_q_code: the earlier sessions' again) and the
        # direct Q updates made.
        **{f'{key}_by_session': {
            str(e): float(np.mean([a[key] for a in res.applies if a['after_episode'] == e]))
            for e in sorted({a['after_episode'] for a in res.applies})}
           for key in ('samples', 'new_direct_samples', 'direct_updates')},
    }


def _layout_summary(layout: MazeLayout | CodeMazeLayout) -> dict[str, Any]:
    if isinstance(layout, CodeMazeLayout):
        return {'domain': CODE_DOMAIN, 'start': list(layout.start),
                'target': list(layout.target), 'goal_box': list(layout.goal_box),
                'trap': list(layout.trap), 'true_path': [list(p) for p in layout.true_path],
                'true_path_length_m': layout.true_path_length_m}
    return {'walls': [list(map(list, w)) for w in layout.walls],
            'start': list(layout.start), 'goal': list(layout.goal),
            'goal_radius_m': layout.goal_radius_m}


def run_fig54(settings: Fig54Settings, out: Path, *, show_progress: bool = True
              ) -> dict[str, Any]:
    """Run the conditions, write the outputs (see the module docstring), return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    code = settings.reading == 'code'
    results: dict[str, ConditionResult] = {}
    oracles: dict[str, Any] = {}
    for cond in settings.conditions():
        aset, tag = None, None
        if cond.oracle:
            assert cond.integration is not None  # an oracle condition names its integration
            tag = f'oracle_{_KEYS[cond.integration]}'
            shutil.rmtree(out / 'bags' / tag, ignore_errors=True)
            layout = settings.layout  # a CodeMazeLayout exactly when code (__post_init__)
            aset = (record_code_oracle(out / 'bags' / tag, layout, n=settings.oracle_episodes)
                    if isinstance(layout, CodeMazeLayout)
                    else record_oracle(out / 'bags' / tag, layout, n=settings.oracle_episodes))
            oracles[cond.label] = {'integration': cond.integration,
                                   'annotations': len(aset.annotations),
                                   'positive': sum(a.reward > 0 for a in aset.annotations),
                                   'negative': sum(a.reward < 0 for a in aset.annotations),
                                   'after_episode': settings.user.sessions[0]}
        results[cond.label] = run_condition(cond.label, settings, out, show_progress,
                                            oracle=aset, tag=tag,
                                            integration=cond.integration)
    conditions = {}
    for lab, res in results.items():
        conditions[lab] = {
            **_metrics(res.log, res.trap, res.progress), 'seconds': res.seconds,
            'agent_steps': res.log.total_steps,
            'bag_write_seconds': res.bag_seconds, 'virtual_user_seconds': res.user_seconds,
            'sessions': summarize_sessions(res.sessions) if res.sessions else {},
            'applies': _apply_summary(res.applies),
        }
        if code:
            conditions[lab].update(_code_metrics(res))
    summary: dict[str, Any] = {
        'experiment': 'fig5.4', 'figure': 'Fig 5.4', 'reading': settings.reading,
        'title': 'Deceptive maze: Q-learning with and without human feedback (virtual user)',
        'runs': settings.runs, 'episodes': settings.episodes,
        'max_episode_steps': settings.max_episode_steps, 'seed': settings.seed,
        'quick': settings.quick, 'q_config': to_flat_dict(settings.q),
        'feedback_config': to_flat_dict(settings.feedback),
        'virtual_user': {k: (list(v) if isinstance(v, tuple) else v)
                         for k, v in dataclasses.asdict(settings.user).items()},
        'layout': _layout_summary(settings.layout),
        'conditions': conditions,
    }
    if code:
        comparisons = _comparisons(results)
        summary.update({
            'title': "Deceptive maze as the author's code poses it: Q(lambda) with and without "
                     'human feedback (virtual user), per integration, and an oracle',
            'integrations': {c.label: c.integration for c in settings.conditions()
                             if c.integration is not None},
            'oracles': oracles, 'oracle_episodes': settings.oracle_episodes,
            'comparisons': comparisons,
            'claims': _code_claims(results, comparisons),
            'thesis': THESIS, 'author_code': THESIS_CODE,
        })
    else:
        summary.update({'claims': _claims(results), 'thesis': THESIS})
        if oracles:
            summary['oracles'] = oracles
    _write_json(out / 'summary.json', summary)
    _write_curves(out / 'curves.csv', results, progress=code)
    _save_runs(out / 'runs.npz', results)
    with atomic_open(out / 'table.md', 'wb', overwrite=True) as fh:
        fh.write(fig54_markdown(summary).encode())
    plot_fig54(summary, results, out / 'plot.png')
    plot_paths(results, settings.layout, out / 'paths.png', quick=settings.quick)
    return summary


def _apply_summary(applies: list[dict[str, Any]]) -> dict[str, Any]:
    if not applies:
        return {}
    rejected: dict[str, int] = {}
    for a in applies:
        for k, v in a['rejected'].items():
            rejected[k] = rejected.get(k, 0) + v
    return {'sets_applied': len(applies),
            'samples_final_mean': float(np.mean([a['samples'] for a in applies
                                                 if a['after_episode'] == max(
                                                     x['after_episode'] for x in applies)])),
            'rejected': rejected,
            'resolve_ms_mean': 1e3 * float(np.mean([a['resolve_s'] for a in applies])),
            'resolve_ms_max': 1e3 * float(np.max([a['resolve_s'] for a in applies])),
            'direct_updates': int(sum(a['direct_updates'] for a in applies))}


def _write_json(path: Path, data: dict[str, Any]) -> None:
    def clean(o: Any) -> Any:
        if isinstance(o, dict):
            return {str(k): clean(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [clean(v) for v in o]
        if isinstance(o, float | np.floating):
            return float(o) if math.isfinite(o) else None
        if isinstance(o, np.integer):
            return int(o)
        if isinstance(o, np.bool_):
            return bool(o)
        return o
    with atomic_open(path, 'wb', overwrite=True) as fh:
        fh.write(json.dumps(clean(data), indent=2, allow_nan=False).encode())


def _write_curves(path: Path, results: dict[str, ConditionResult], *,
                  progress: bool = False) -> None:
    """Per condition and episode; ``progress`` adds the mean best progress along the true path
    (the code reading; a condition label with a comma is quoted)."""
    lines = ['condition,episode,runs,return_mean,return_sem,goal_rate,length_mean,'
             'trap_fraction' + (',progress_m' if progress else '')]
    for lab, res in results.items():
        m, s = stats.mean_sem(res.log.returns)
        g = res.log.reached.mean(axis=0)
        ln = res.log.lengths.mean(axis=0)
        tf = res.trap.mean(axis=0) if res.trap is not None else np.full(len(m), np.nan)
        pg = res.progress.mean(axis=0) if res.progress is not None else np.full(len(m), np.nan)
        name = f'"{lab}"' if ',' in lab else lab
        for e in range(len(m)):
            lines.append(f'{name},{e + 1},{res.log.returns.shape[0]},{m[e]:.4f},{s[e]:.4f},'
                         f'{g[e]:.4f},{ln[e]:.2f},{tf[e]:.4f}'
                         + (f',{pg[e]:.3f}' if progress else ''))
    with atomic_open(path, 'wb', overwrite=True) as fh:
        fh.write(('\n'.join(lines) + '\n').encode())


def _save_runs(path: Path, results: dict[str, ConditionResult]) -> None:
    arrays: dict[str, np.ndarray] = {'labels': np.array(list(results))}
    for i, res in enumerate(results.values()):
        arrays[f'{i}.returns'] = res.log.returns
        arrays[f'{i}.reached'] = res.log.reached
        arrays[f'{i}.lengths'] = res.log.lengths
        if res.trap is not None:
            arrays[f'{i}.trap'] = res.trap
        if res.progress is not None:
            arrays[f'{i}.progress'] = res.progress
        if res.log.shaped_returns is not None:
            arrays[f'{i}.shaped_returns'] = res.log.shaped_returns
    with atomic_open(path, 'wb', overwrite=True) as fh:
        # allow_pickle spelled out (its default): no array name can then be taken for it.
        np.savez_compressed(fh, allow_pickle=True, **arrays)


def _code_markdown(summary: dict[str, Any]) -> str:
    """The code reading's tables: conditions, tests, goal rate per block, sessions, claims."""
    runs = summary['runs']
    lines = [f"The maze as the author's code poses it ('maze-code'), the code's learner "
             f"(Q(lambda), 32 tilings of 0.05 m x 0.05 m x 0.1 rad): {runs} runs x "
             f'{summary["episodes"]} episodes of at most {summary["max_episode_steps"]} steps, '
             f'seed {summary["seed"]}{" (quick mode)" if summary["quick"] else ""}; virtual-user '
             f'sessions after episodes '
             f'{", ".join(map(str, summary["virtual_user"]["sessions"]))}'
             + (f'; oracles: {summary["oracle_episodes"]} scripted true-path traversals, +1 on '
                f'all, given once, after episode {summary["virtual_user"]["sessions"][0]}'
                if summary['oracles'] else '') + '.', '',
             '| condition | mean return, last 10% | goal-reach rate, last 10% | runs that ever '
             'reached the goal | episodes at the goal (all runs) | time in the trap, first / '
             'last 10% | progress along the true path, last 10% (best) | p, return vs no '
             'feedback | p, trap time vs no feedback |',
             '|---|---|---|---|---|---|---|---|---|']
    comp = summary['comparisons']
    for lab, c in summary['conditions'].items():
        t = comp.get(lab)
        p_ret = '' if t is None else f'{t["final_return_p"]:.2g} ({t["final_return_diff"]:+.0f})'
        p_trap = '' if t is None else f'{t["trap_final_p"]:.2g} ({t["trap_final_diff"]:+.2f})'
        lines.append(f'| {lab} | {c["final_return_mean"]:.0f} ± {c["final_return_sem"]:.0f} | '
                     f'{c["goal_rate_final"]:.2f} | {c["runs_reaching_goal"]} of {runs} | '
                     f'{c["goal_episodes"]} | {c["trap_fraction_first"]:.2f} / '
                     f'{c["trap_fraction_final"]:.2f} | {c["progress_m_final"]:.1f} m '
                     f'({c["progress_m_max"]:.1f} m) | {p_ret} | {p_trap} |')
    first = next(iter(summary['conditions'].values()))
    heads = [f'{a}-{b}' if a != b else f'{a}' for a, b in first['block_episodes']]
    lines += ['', 'Goal-reach rate per block of episodes:', '',
              '| condition | ' + ' | '.join(heads) + ' |', '|---' * (len(heads) + 1) + '|']
    for lab, c in summary['conditions'].items():
        lines.append(f'| {lab} | ' + ' | '.join(f'{g:.2f}' for g in c['goal_rate_by_block'])
                     + ' |')
    rows = [(lab, k, s) for lab, c in summary['conditions'].items()
            for k, s in c['sessions'].items()]
    if rows:
        lines += ['', '| condition | session (after episode) | annotations (mean / max) | '
                  'coarse - | coarse + | fine - | fine + | modelled time, s (mean / max) | '
                  'direct Q updates (mean) |', '|---|---|---|---|---|---|---|---|---|']
        for lab, k, s in rows:
            upd = f'{summary["conditions"][lab]["direct_updates_by_session"].get(k, 0.0):.0f}'
            lines.append(f'| {lab} | {k} | {s["annotations_mean"]:.1f} / '
                         f'{s["annotations_max"]} | {s["coarse_negative_mean"]:.1f} | '
                         f'{s["coarse_positive_mean"]:.1f} | {s["fine_negative_mean"]:.1f} | '
                         f'{s["fine_positive_mean"]:.1f} | {s["seconds_mean"]:.0f} / '
                         f'{s["seconds_max"]:.0f} | {upd} |')
    lines += ['', '| claim | measured | holds here |', '|---|---|---|']
    for c in summary['claims']:
        p = f' (p = {c["p"]:.2g})' if 'p' in c else ''
        lines.append(f'| {c["text"]} | {c["measured"]:.3g}{p} | '
                     f'{"yes" if c["holds"] else "**no**"} |')
    return '\n'.join(lines) + '\n'


def fig54_markdown(summary: dict[str, Any]) -> str:
    """The per-condition table and the claims."""
    if summary.get('reading') == 'code':
        return _code_markdown(summary)
    lines = [f'{summary["runs"]} runs x {summary["episodes"]} episodes of at most '
             f'{summary["max_episode_steps"]} steps, seed {summary["seed"]}'
             f'{" (quick mode)" if summary["quick"] else ""}; sessions after episodes '
             f'{", ".join(map(str, summary["virtual_user"]["sessions"]))}.', '',
             '| condition | mean return, last 10% | goal-reach rate, last 10% | goal rate, last '
             'episode | runs that ever reached the goal | episodes at the goal (all runs) | '
             'time in the trap, first / last 10% | progress along the true path, last 10% '
             '(best) |',
             '|---|---|---|---|---|---|---|---|']
    for lab, c in summary['conditions'].items():
        lines.append(f'| {lab} | {c["final_return_mean"]:.1f} ± {c["final_return_sem"]:.1f} | '
                     f'{c["goal_rate_final"]:.2f} | {c["goal_rate_last_episode"]:.2f} | '
                     f'{c["runs_reaching_goal"]} of {summary["runs"]} | {c["goal_episodes"]} | '
                     f'{c["trap_fraction_first"]:.2f} / {c["trap_fraction_final"]:.2f} | '
                     f'{c["progress_m_final"]:.1f} m ({c["progress_m_max"]:.1f} m) |')
    sess = summary['conditions'].get(SHAPING, {}).get('sessions', {})
    if sess:
        lines += ['', '| session (after episode) | annotations (mean / max) | coarse - | '
                  'coarse + | fine - | fine + | modelled time, s (mean / max) |',
                  '|---|---|---|---|---|---|---|']
        for k, s in sess.items():
            lines.append(f'| {k} | {s["annotations_mean"]:.1f} / {s["annotations_max"]} | '
                         f'{s["coarse_negative_mean"]:.1f} | {s["coarse_positive_mean"]:.1f} | '
                         f'{s["fine_negative_mean"]:.1f} | {s["fine_positive_mean"]:.1f} | '
                         f'{s["seconds_mean"]:.0f} / {s["seconds_max"]:.0f} |')
    lines += ['', '| thesis claim | measured | holds here |', '|---|---|---|']
    for c in summary['claims']:
        lines.append(f'| {c["text"]} | {c["measured"]:.3g}'
                     f'{"" if "p" not in c else f" (p = {c[chr(112)]:.2g})"} | '
                     f'{"yes" if c["holds"] else "**no**"} |')
    return '\n'.join(lines) + '\n'


def plot_fig54(summary: dict[str, Any], results: dict[str, ConditionResult], path: Path
               ) -> Path:
    """Return (mean ± SEM) and goal-reach rate per episode, one curve per condition."""
    from idrrl_learner.experiments.plotting import mean_band, pyplot, save_figure

    plt = pyplot()
    code = summary.get('reading') == 'code'
    if code:
        fig, axes = plt.subplots(1, 4, figsize=(21, 4.8), dpi=110)
        ax1, ax2, ax3, ax4 = axes
    else:
        fig, axes = plt.subplots(1, 3, figsize=(16, 4.5), dpi=110)
        ax1, ax2, ax3 = axes
    episodes = summary['episodes']
    window = max(1, episodes // 40)
    x = np.arange(1, episodes + 1)
    for lab, res in results.items():
        line = mean_band(ax1, res.log.returns, window, f'{lab} (n={res.log.returns.shape[0]})')
        rate = stats.smooth(res.log.reached.mean(axis=0), window)
        ax2.plot(x, rate, color=line.get_color(), lw=1.6, label=lab)
        if res.trap is not None:
            ax3.plot(x, stats.smooth(res.trap.mean(axis=0), window), color=line.get_color(),
                     lw=1.6, label=lab)
        if code and res.progress is not None:
            ax4.plot(x, stats.smooth(res.progress.mean(axis=0), window),
                     color=line.get_color(), lw=1.6, label=lab)
    if code:
        length = summary['layout']['true_path_length_m']
        ax4.axhline(length, color='0.3', ls='--', lw=0.9)
        ax4.set_ylabel(f'best progress along the true path (of {length:.1f} m), m',
                       fontsize=9)
        ax4.legend(fontsize=7, loc='upper left')
    for ax in axes:
        for s in summary['virtual_user']['sessions']:
            ax.axvline(s, color='0.5', ls=':', lw=0.9)
        ax.set_xlabel('episode')
        ax.grid(alpha=0.3)
    ax1.set_ylabel(f'return (mean ± SEM, {window}-episode moving average)')
    ax2.set_ylabel(f'goal-reach rate ({window}-episode moving average)')
    ax2.set_ylim(-0.03, 1.03)
    if code:
        ax3.set_ylabel(f'time in the trap, inner U (fraction of states, {window}-episode '
                       'mean)', fontsize=9)
    else:
        ax3.set_ylabel(f'time in the trap (fraction of states, {window}-episode mean)')
    ax3.set_ylim(-0.03, 1.03)
    ax1.legend(fontsize=8, loc='upper left')
    ax2.legend(fontsize=8, loc='upper left')
    ax3.legend(fontsize=8, loc='lower left')
    which = " (the author's code's maze and learner)" if code else ''
    fig.suptitle(f'Fig 5.4{which}: deceptive maze, feedback after episodes '
                 f'{", ".join(map(str, summary["virtual_user"]["sessions"]))} (dotted)'
                 + (' [quick]' if summary['quick'] else ''), fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def draw_layout(ax: Any, layout: MazeLayout = DEFAULT_LAYOUT, *, signs: bool = True) -> None:
    """The arena, walls, S, G and the true path on a matplotlib axis."""
    ax.plot([0, layout.width_m, layout.width_m, 0, 0], [0, 0, layout.height_m,
                                                         layout.height_m, 0], 'k-', lw=2)
    for (x0, y0), (x1, y1) in layout.walls:
        ax.plot([x0, x1], [y0, y1], 'k-', lw=3)
    ax.plot(*layout.start, 'o', color='tab:blue', ms=10)
    ax.annotate('S', layout.start, xytext=(-14, -14), textcoords='offset points', fontsize=12)
    ax.add_patch(_circle(layout.goal, layout.goal_radius_m))
    ax.annotate('G', layout.goal, xytext=(8, -14), textcoords='offset points', fontsize=12)
    path = true_path(layout)
    ax.plot(path[:, 0], path[:, 1], '--', color='tab:green', lw=1.5, label='true path')
    if signs:
        # The lure: contours of the straight-line distance to the goal, which the reward
        # rewards decreasing, and the wrong side of the wall, where that leads into the wall.
        xs = np.linspace(0, layout.width_m, 201)
        ys = np.linspace(0, layout.height_m, 201)
        gx, gy = np.meshgrid(xs, ys)
        d = layout.distance_to_goal(np.stack([gx, gy], axis=-1))
        cs = ax.contour(gx, gy, d, levels=np.arange(1, 12, 1.0), colors='0.7',
                        linewidths=0.6)
        ax.clabel(cs, fontsize=6, fmt='%.0f m')
        ax.annotate('trap', (4.6, 2.0), xytext=(3.4, 0.6), fontsize=9, color='tab:red',
                    arrowprops={'arrowstyle': '->', 'color': 'tab:red'})
    ax.set_xlim(-0.2, layout.width_m + 0.2)
    ax.set_ylim(-0.2, layout.height_m + 0.2)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')


def draw_code_layout(ax: Any, layout: CodeMazeLayout = CODE_LAYOUT) -> None:
    """The code's maze on a matplotlib axis: walls, goal box, trap, true path, S, target."""
    from matplotlib.patches import Polygon, Rectangle

    for poly in layout.wall_polygons():
        ax.add_patch(Polygon(poly, closed=True, color='k'))
    x0, y0, x1, y1 = layout.goal_box
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color='tab:red', alpha=0.35))
    ax.annotate('G', (x0 + 0.2, y0 + 0.2), fontsize=12)
    x0, y0, x1, y1 = layout.trap
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls=':', ec='tab:red',
                           lw=1.0))
    ax.annotate('trap (inside the inner U)', (x0 + 0.2, y1 - 0.6), fontsize=8,
                color='tab:red')
    path = np.asarray(layout.true_path)
    ax.plot(path[:, 0], path[:, 1], '--', color='tab:green', lw=1.5, label='true path')
    ax.plot(*layout.start, 'o', color='tab:blue', ms=9)
    ax.annotate('S', layout.start, xytext=(-14, -14), textcoords='offset points', fontsize=12)
    ax.plot(*layout.target, 'x', color='tab:red', ms=8)
    bx0, by0, bx1, by1 = layout_box(layout)
    ax.set_xlim(bx0 - 0.2, bx1 + 0.2)
    ax.set_ylim(by0 - 0.2, by1 + 0.2)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')


def _circle(center: tuple[float, float], r: float) -> Any:
    from matplotlib.patches import Circle
    return Circle(center, r, color='tab:red', alpha=0.6)


def true_path(layout: MazeLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """The shortest path from S to G around the walls (the thesis's white line)."""
    return layout.shortest_path()


def plot_layout(path: Path, layout: MazeLayout | CodeMazeLayout = DEFAULT_LAYOUT) -> Path:
    """``maze-layout.png``: the deceptive maze of Fig 5.3 (or the code's, for its layout)."""
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(5.5, 5.5), dpi=110)
    if isinstance(layout, CodeMazeLayout):
        draw_code_layout(ax, layout)
        d = float(layout.distance_to_target(np.array(layout.start)))
        ax.set_title(f"The author's code's maze: S-target {d:.1f} m straight, "
                     f'{layout.true_path_length_m:.1f} m along the true path', fontsize=9)
        ax.legend(fontsize=8, loc='upper right')
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        return save_figure(fig, path)
    draw_layout(ax, layout)
    d = math.dist(layout.start, layout.goal)
    g = float(layout.geodesic_distance(np.array([layout.start]))[0])
    ax.set_title(f'Deceptive maze: S-G {d:.1f} m straight, {g:.1f} m around the wall;\n'
                 'grey: distance to the goal (the reward rewards reducing it)', fontsize=9)
    ax.legend(fontsize=8, loc='upper right')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path)


def plot_paths(results: dict[str, ConditionResult], layout: MazeLayout | CodeMazeLayout,
               path: Path, *, quick: bool = False) -> Path:
    """The last episode of the first runs of each condition, over run 0's H."""
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    labs = list(results)
    fig, axes = pyplot().subplots(1, len(labs), figsize=(5.2 * len(labs), 5.2), dpi=110)
    x0, y0, x1, y1 = layout_box(layout)
    for ax, lab in zip(np.atleast_1d(axes), labs, strict=True):
        res = results[lab]
        if res.h_grid is not None:
            lim = max(1e-9, float(np.abs(res.h_grid).max()))
            im = ax.imshow(res.h_grid, origin='lower', extent=(x0, x1, y0, y1),
                           cmap='RdBu', vmin=-lim, vmax=lim, alpha=0.7)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04,
                         label='H of run 0, mean over headings')
        if isinstance(layout, CodeMazeLayout):
            draw_code_layout(ax, layout)
        else:
            draw_layout(ax, layout, signs=False)
        for b, pts in sorted(res.last_paths.items()):
            ax.plot(pts[:, 0], pts[:, 1], lw=0.9, alpha=0.8, label=f'run {b}')
        ax.set_title(f'{lab}: last episode' + (' [quick]' if quick else ''), fontsize=9)
        ax.legend(fontsize=7, loc='upper right')
    fig.tight_layout()
    return save_figure(fig, path)


# --- diagnostics: other integrations and an oracle ----------------------------------------

def steer_to(obs: np.ndarray, target: tuple[float, float]) -> int:
    """A scripted driver: turn towards ``target``, drive forward when roughly facing it."""
    want = math.atan2(target[1] - obs[1], target[0] - obs[0])
    err = float(wrap_angle(want - obs[2]))
    turn = 0 if err < -0.3 else 2 if err > 0.3 else 1
    return 3 * turn + (0 if abs(err) < 1.2 else 1)


def scripted_episode(layout: MazeLayout, waypoints: list[tuple[float, float]], seed: int,
                     max_steps: int = 300) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """``(states, actions, rewards, reached)`` of the scripted driver along ``waypoints``."""
    k = 0

    def choose(obs: np.ndarray, _env: Any) -> int:
        nonlocal k
        while k < len(waypoints) - 1 and math.dist(obs[:2], waypoints[k]) < 0.5:
            k += 1
        return steer_to(obs, waypoints[k])

    return rollout(MazeEnv(layout, max_episode_steps=max_steps), choose, seed)


def rollout(env: Any, choose: Callable[[np.ndarray, Any], int], seed: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """``(states, actions, rewards, reached)`` of one episode of a single-copy maze env,
    acting ``choose(obs, env)`` in each state."""
    obs, _ = env.reset(seed=seed)
    states, actions, rewards = [obs], [], []
    while True:
        a = choose(obs, env)
        obs, r, term, trunc, _ = env.step(a)
        states.append(obs)
        actions.append(a)
        rewards.append(r)
        if term or trunc:
            return np.array(states), np.array(actions), np.array(rewards), term


def record_oracle(bags_root: Path, layout: MazeLayout = DEFAULT_LAYOUT, n: int = 6,
                  lure_steps: int = 40) -> AnnotationSet:
    """Bags and annotations a virtual user could never give: the whole true path, +1.

    ``n`` scripted traversals of the true path (start headings from seeds 0..n-1), each
    annotated +1 from start to goal, and ``n`` scripted lured runs (the first ``lure_steps``
    steps straight at the goal), each -1, in run ``oracle`` under ``bags_root``.
    """
    run = open_run(bags_root, 'oracle')
    top = (layout.walls[0][1][0], min(layout.height_m - 0.5, layout.walls[0][1][1] + 1.0))
    true_wp = [(layout.start[0], top[1]), top, layout.goal]
    anns = []
    for i in range(2 * n):
        lured = i >= n
        states, actions, rewards, reached = scripted_episode(
            layout, [layout.goal] if lured else true_wp, seed=i % n)
        if lured:
            states, actions, rewards = states[:lure_steps + 1], actions[:lure_steps], \
                rewards[:lure_steps]
            reached = False
        stamps = (i * 10**12) + 250_000_000 * np.arange(len(states), dtype=np.int64)
        write_maze_episode(run, i, stamps_ns=stamps, states=states, actions=actions,
                           rewards=rewards, terminated=reached, sim_episode=i + 1)
        anns.append(Annotation(f'oracle-{i}', 'oracle', i, int(stamps[1]), int(stamps[-1]),
                               -1.0 if lured else 1.0, 0, 0))
    aset = AnnotationSet('oracle', 1, tuple(anns))
    save_annotations(annotations_path(run.run_dir), aset)
    return aset


def pursue_true_path(obs: np.ndarray, layout: CodeMazeLayout = CODE_LAYOUT,
                     lookahead_m: float = 1.0, deadband_rad: float = 0.05) -> int:
    """A scripted driver of the code's maze: pure pursuit of the true path with its 3 actions.

    It aims at the path point ``lookahead_m`` ahead of the robot's projection on the path and
    turns (at 1 rad/s) while the heading is off by more than ``deadband_rad``; from the start
    it reaches the goal box in about 710-745 steps without meeting a wall (test_maze_code.py).
    """
    along, _ = layout.path_position(np.asarray(obs, dtype=np.float64)[None, :2])
    tx, ty = layout.path_point(along[0] + lookahead_m)[0]
    err = float(wrap_angle(math.atan2(ty - obs[1], tx - obs[0]) - obs[2]))
    return 1 if err > deadband_rad else 2 if err < -deadband_rad else 0


def code_scripted_episode(layout: CodeMazeLayout, seed: int, max_steps: int = 1000
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """``(states, actions, rewards, reached)`` of :func:`pursue_true_path` in the code's maze."""
    return rollout(MazeCodeEnv(max_steps, layout=layout),
                   lambda obs, _env: pursue_true_path(obs, layout), seed)


def record_code_oracle(bags_root: Path, layout: CodeMazeLayout = CODE_LAYOUT, n: int = 6
                       ) -> AnnotationSet:
    """The code maze's oracle: bags and annotations no virtual user would give.

    ``n`` traversals of the true path by :func:`pursue_true_path` (start headings from seeds
    0..n-1), recorded as episodes 0..n-1 of run ``oracle`` under ``bags_root`` (domain
    'maze-code'), each annotated +1 from its first step's state to the goal.
    """
    run = open_run(bags_root, 'oracle')
    dt_ns = int(round(MazeCodeEnv(layout=layout).dt_s * 1e9))
    anns = []
    for i in range(n):
        states, actions, rewards, reached = code_scripted_episode(layout, seed=i)
        stamps = (i * 10**12) + dt_ns * np.arange(len(states), dtype=np.int64)
        write_maze_episode(run, i, stamps_ns=stamps, states=states, actions=actions,
                           rewards=rewards, terminated=reached, sim_episode=i + 1,
                           domain=CODE_DOMAIN)
        anns.append(Annotation(f'oracle-{i}', 'oracle', i, int(stamps[1]), int(stamps[-1]),
                               1.0, 0, 0))
    aset = AnnotationSet('oracle', 1, tuple(anns))
    save_annotations(annotations_path(run.run_dir), aset)
    return aset


# (name, condition label, FeedbackConfig changes, oracle?)
VARIANTS: tuple[tuple[str, str, dict[str, Any], bool], ...] = (
    ('virtual user, state feedback (default)', SHAPING, {}, False),
    ('virtual user, state-action feedback', SHAPING, {'target': 'state_action'}, False),
    ('virtual user, direct Q updates', DIRECT, {}, False),
    ('oracle, state feedback', SHAPING, {}, True),
    ('oracle, state-action feedback', SHAPING, {'target': 'state_action'}, True),
)


def run_variants(out: Path, *, runs: int = 8, episodes: int = 200, seed: int = 0,
                 show_progress: bool = False) -> dict[str, Any]:
    """The integrations side by side, and an oracle: ``variants.json`` and ``variants.md``."""
    out.mkdir(parents=True, exist_ok=True)
    base = Fig54Settings(runs=runs, episodes=episodes, seed=seed)
    rows: dict[str, Any] = {}
    for i, (name, label, changes, oracle) in enumerate(VARIANTS):
        settings = dataclasses.replace(
            base, feedback=dataclasses.replace(base.feedback, **changes))
        tag = f'variant{i}'
        aset = None
        if oracle:
            shutil.rmtree(out / 'bags' / tag, ignore_errors=True)
            assert isinstance(settings.layout, MazeLayout)  # base is the text reading's
            aset = record_oracle(out / 'bags' / tag, settings.layout)
        res = run_condition(label, settings, out, show_progress, oracle=aset, tag=tag)
        m = _metrics(res.log, res.trap, res.progress)
        m.pop('first_goal_episode')
        rows[name] = {**m, 'seconds': res.seconds, 'applies': _apply_summary(res.applies),
                      'goal_rate_by_20': res.log.reached.reshape(runs, -1, 20).mean(
                          axis=(0, 2)).round(3).tolist() if episodes % 20 == 0 else None}
    summary = {'runs': runs, 'episodes': episodes, 'seed': seed, 'variants': rows,
               'feedback_config': to_flat_dict(base.feedback)}
    _write_json(out / 'variants.json', summary)
    lines = [f'{runs} runs x {episodes} episodes, seed {seed}; oracle feedback from episode '
             f'{base.user.sessions[0]} on.', '',
             '| variant | goal-reach rate, last 10% | runs that reached the goal | episodes at '
             'the goal | time in the trap, last 10% | progress along the true path, last 10% |',
             '|---|---|---|---|---|---|']
    for name, r in rows.items():
        lines.append(f'| {name} | {r["goal_rate_final"]:.2f} | {r["runs_reaching_goal"]} of '
                     f'{runs} | {r["goal_episodes"]} | {r["trap_fraction_final"]:.2f} | '
                     f'{r["progress_m_final"]:.1f} m |')
    with atomic_open(out / 'variants.md', 'wb', overwrite=True) as fh:
        fh.write(('\n'.join(lines) + '\n').encode())
    return summary


def main(argv: list[str] | None = None) -> int:
    """``python -m idrrl_learner.experiments.maze_feedback variants [--runs N] [--out DIR]``."""
    import argparse

    p = argparse.ArgumentParser(prog='python -m idrrl_learner.experiments.maze_feedback',
                                description='Fig 5.4 diagnostics: integrations and an oracle.')
    p.add_argument('what', choices=['variants'])
    p.add_argument('--runs', type=int, default=8)
    p.add_argument('--episodes', type=int, default=200)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', type=Path, default=Path('results') / 'fig5.4-variants')
    args = p.parse_args(argv)
    summary = run_variants(args.out, runs=args.runs, episodes=args.episodes, seed=args.seed,
                           show_progress=True)
    print((args.out / 'variants.md').read_text())
    del summary
    return 0


def _integration_list(text: str | None, flag: str) -> tuple[str, ...] | None:
    """``'shaping,potential'`` -> ``('shaping', 'potential')``; ``'none'`` -> ``()``."""
    if text is None:
        return None
    parts = tuple(p.strip() for p in text.split(',') if p.strip())
    if parts == ('none',):
        return ()
    bad = [p for p in parts if p not in INTEGRATIONS]
    if not parts or bad or len(set(parts)) != len(parts):
        msg = (f'{flag} {text!r} is invalid: expected distinct comma-separated integrations '
               f'from {", ".join(INTEGRATIONS)}' + (", or 'none'" if flag.endswith('oracle')
                                                    else ''))
        raise ConfigError(msg)
    return parts


def run_from_cli(args: Any) -> int:
    """``idrrl-experiment fig5.4 | fig5.5 | maze-layout`` (the parsed arguments of ``cli``).

    ``--reading code`` runs fig5.4 in the code reading (:func:`code_settings`,
    ``--fig54-integrations`` / ``--fig54-oracle`` choose its conditions) into
    ``results/fig5.4-code`` and draws the code's maze for maze-layout
    (``results/maze-layout-code``); fig5.5 has one reading.
    """
    import sys

    from idrrl_learner.errors import IdrrlError

    reading = getattr(args, 'reading', 'text') or 'text'
    code = reading == 'code'
    out = args.out or Path('results') / (f'{args.name}-code' if code and args.name != 'fig5.5'
                                         else args.name)
    try:
        if args.name == 'maze-layout':
            layout = CODE_LAYOUT if code else DEFAULT_LAYOUT
            print(f'layout: {plot_layout(out / "maze-layout.png", layout)}')
            return 0
        if args.name == 'fig5.5':
            from idrrl_learner.experiments.personalized import fig55_markdown, run_fig55
            summary = run_fig55(out)
            print(f'{summary["figure"]}: {summary["title"]}')
            print(fig55_markdown(summary))
            print(f'summary: {out / "summary.json"}\nplot:    {out / "plot.png"}')
            return 0
        if code:
            base = code_settings(**QUICK_CODE) if args.quick else code_settings()
            changes: dict[str, Any] = {}
            chosen = _integration_list(getattr(args, 'fig54_integrations', None),
                                       '--fig54-integrations')
            if chosen is not None:
                changes['integrations'] = chosen
            oracle = _integration_list(getattr(args, 'fig54_oracle', None), '--fig54-oracle')
            if oracle is not None:
                changes['oracle'] = oracle
            base = dataclasses.replace(base, **changes)
        else:
            base = Fig54Settings(**QUICK) if args.quick else Fig54Settings()
            for flag in ('fig54_integrations', 'fig54_oracle'):
                if getattr(args, flag, None) is not None:
                    print(f'idrrl-experiment: error: --{flag.replace("_", "-")} is for the '
                          'code reading (--reading code)', file=sys.stderr)
                    return 2
        settings = dataclasses.replace(
            base, runs=args.runs if args.runs is not None else base.runs,
            episodes=args.episodes if args.episodes is not None else base.episodes,
            seed=args.seed, quick=bool(args.quick), direct=bool(args.with_direct_q))
        if settings.runs < 1 or settings.episodes < 1:
            print('idrrl-experiment: error: --runs and --episodes must be >= 1',
                  file=sys.stderr)
            return 2
        weight = getattr(args, 'fig54_weight', None)
        if weight is not None:
            if not (math.isfinite(weight) and weight > 0):
                print(f'idrrl-experiment: error: --fig54-weight {weight} is invalid: expected '
                      'a finite number > 0', file=sys.stderr)
                return 2
            settings = dataclasses.replace(settings, feedback=dataclasses.replace(
                settings.feedback, shaping_weight=weight))
        summary = run_fig54(settings, out)
    except IdrrlError as err:
        print(f'idrrl-experiment: error: {err}', file=sys.stderr)
        return 1
    print(f'{summary["figure"]}: {summary["title"]}')
    print(fig54_markdown(summary))
    for name in ('summary.json', 'curves.csv', 'table.md', 'plot.png', 'paths.png'):
        print(f'{name.split(".")[0] + ":":9s}{out / name}')
    return 0


if __name__ == '__main__':
    import sys as _sys

    _sys.exit(main())
