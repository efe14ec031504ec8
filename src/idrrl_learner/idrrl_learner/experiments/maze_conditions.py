"""Fig 5.4's conditions: the settings of both readings, one condition's run (learners, feedback
sessions, recorded episodes), and the per-condition metrics (trap share, goal, path progress).

The experiment is :mod:`idrrl_learner.experiments.maze_feedback`.
"""

from __future__ import annotations

import dataclasses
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
    AnnotationSet,
    annotations_path,
    load_annotations,
)
from idrrl_learner.agents import QLearningAgent
from idrrl_learner.config import (
    READINGS,
    QLearningConfig,
    TileCodingConfig,
    for_reading,
)
from idrrl_learner.domains.maze import (
    DEFAULT_LAYOUT,
    MazeLayout,
    MazeVectorEnv,
)
from idrrl_learner.domains.maze_code import (
    CODE_LAYOUT,
    CodeMazeLayout,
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
