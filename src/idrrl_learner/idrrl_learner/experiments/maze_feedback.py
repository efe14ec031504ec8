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
* optionally (``--fig54-direct``) ``feedback (direct Q)``: the same annotations applied as direct
  Q updates (:func:`~idrrl_learner.feedback.apply_direct_updates`) instead of shaping.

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

from arm_sim.recording import open_run
from idrrl_learner.agents import QLearningAgent
from idrrl_learner.annotations import (
    Annotation,
    AnnotationSet,
    annotations_path,
    load_annotations,
    save_annotations,
)
from idrrl_learner.atomic import atomic_open
from idrrl_learner.config import QLearningConfig, TileCodingConfig, to_flat_dict
from idrrl_learner.domains.maze import (
    DEFAULT_LAYOUT,
    MazeEnv,
    MazeLayout,
    MazeVectorEnv,
    wrap_angle,
)
from idrrl_learner.experiments import stats
from idrrl_learner.experiments.virtual_user import (
    SessionReport,
    VirtualUserConfig,
    recorded_episodes,
    review_session,
    session_after,
    summarize_sessions,
)
from idrrl_learner.feedback import (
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


@dataclass(frozen=True)
class Fig54Settings:
    """One Fig 5.4 run (the defaults are the thesis's scale)."""

    runs: int = 50
    episodes: int = 200
    max_episode_steps: int = 1000
    seed: int = 0
    q: QLearningConfig = MAZE_Q
    feedback: FeedbackConfig = MAZE_FEEDBACK
    user: VirtualUserConfig = field(default_factory=VirtualUserConfig)
    direct: bool = False
    quick: bool = False
    layout: MazeLayout = DEFAULT_LAYOUT
    keep_bags: bool = True


# Quick mode (tests, a first look): 4 runs x 40 episodes of at most 400 steps (the trap forms
# within the first ~20 steps of an episode), sessions after episodes 5, 15 and 25.
QUICK = {'runs': 4, 'episodes': 40, 'max_episode_steps': 400,
         'user': VirtualUserConfig(sessions=(5, 15, 25))}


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

    def __init__(self, env: MazeVectorEnv, on_episode: Callable[[Trajectory], None]) -> None:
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
    trap: np.ndarray | None = None  # (runs, episodes) fraction of states in the trap
    progress: np.ndarray | None = None  # (runs, episodes) best progress along the true path, m


TRAP_M = 1.5


def trap_fraction(states: np.ndarray, layout: MazeLayout = DEFAULT_LAYOUT,
                  trap_m: float = TRAP_M) -> float:
    """Fraction of an episode's states in the trap: the wrong side, within ``trap_m`` of a wall."""
    p = np.asarray(states, dtype=np.float64)[:, :2]
    inside = ~layout.sees_goal(p) & (layout.distance_to_walls(p) <= trap_m)
    return float(inside.mean())


def _run_id(label: str, b: int) -> str:
    key = {NO_FEEDBACK: 'none', SHAPING: 'shaping', DIRECT: 'direct'}[label]
    return f'maze-{key}-run{b:02d}'


def run_condition(label: str, settings: Fig54Settings, out: Path,
                  show_progress: bool = True, *, oracle: AnnotationSet | None = None,
                  tag: str | None = None) -> ConditionResult:
    """Train ``settings.runs`` learners of one condition; see the module docstring.

    With ``oracle`` (a diagnostic, not the thesis's protocol), every learner gets that
    annotation set at the first session instead of a virtual user's (its run's bags must be
    under ``out / 'bags' / tag``), and no episode is recorded. ``tag`` names the condition's
    bag directory (default: from ``label``).
    """
    b_runs = settings.runs
    env = MazeVectorEnv(b_runs, settings.layout, settings.max_episode_steps)
    spec = env.spec
    agent = QLearningAgent(spec, settings.q, b_runs, settings.seed)
    with_feedback = label != NO_FEEDBACK
    tag = tag or label.replace(' ', '_').replace('(', '').replace(')', '')
    bags_root = out / 'bags' / tag
    if with_feedback and bags_root.exists() and oracle is None:
        shutil.rmtree(bags_root)
    fcfg = dataclasses.replace(settings.feedback,
                               integration='direct_q' if label == DIRECT else 'shaping')
    source = BagEpisodeSource(bags_root, MazeDecoder(speed_m_s=env.speed_m_s,
                                                     turn_rate_rad_s=env.turn_rate_rad_s))
    feedback = HumanFeedback(spec, fcfg, source, num_learners=b_runs)
    result = ConditionResult(label, None, 0.0)  # type: ignore[arg-type]
    result.trap = np.zeros((b_runs, settings.episodes))
    result.progress = np.zeros((b_runs, settings.episodes))
    g_start = float(settings.layout.geodesic_distance(np.array([settings.layout.start]))[0])
    record = recorded_episodes(settings.user)
    runs = {}
    last = settings.episodes - 1
    show = set(range(min(b_runs, 4)))

    def on_episode(tr: Trajectory) -> None:
        if tr.number <= last:
            result.trap[tr.copy, tr.number] = trap_fraction(tr.states, settings.layout)
            g = settings.layout.geodesic_distance(tr.states[:, :2])
            result.progress[tr.copy, tr.number] = g_start - float(g.min())
        if tr.number == last and tr.copy in show:
            result.last_paths[tr.copy] = tr.states[:, :2].copy()
        if not with_feedback or tr.number > last:
            return
        b = tr.copy
        if oracle is not None:
            if tr.number + 1 == settings.user.sessions[0]:
                applied = feedback.apply(oracle, learner=b)
                updates = apply_direct_updates(agent, feedback, b) if label == DIRECT else 0
                result.applies.append({
                    'run': b, 'after_episode': tr.number + 1, 'status': applied.status,
                    'accepted': applied.accepted, 'rejected': dict(applied.rejected),
                    'samples': applied.samples, 'resolve_s': applied.resolve_s,
                    'direct_updates': updates})
            return
        if tr.number in record:
            t0 = time.perf_counter()
            run = runs.get(b)
            if run is None:
                run = runs[b] = open_run(bags_root, _run_id(label, b))
            write_maze_episode(run, tr.number, stamps_ns=tr.stamps_ns, states=tr.states,
                               actions=tr.actions, rewards=tr.rewards,
                               terminated=tr.terminated, sim_episode=tr.number + 1,
                               speed_m_s=env.speed_m_s, turn_rate_rad_s=env.turn_rate_rad_s)
            result.bag_seconds += time.perf_counter() - t0
        if session_after(tr.number, settings.user) and b in runs:
            t0 = time.perf_counter()
            rep = review_session(runs[b].run_dir, tr.number, settings.user,
                                 layout=settings.layout)
            result.user_seconds += time.perf_counter() - t0
            result.sessions.append(rep)
            aset = load_annotations(annotations_path(runs[b].run_dir))
            applied = feedback.apply(aset, learner=b)
            updates = apply_direct_updates(agent, feedback, b) if label == DIRECT else 0
            result.applies.append({
                'run': b, 'after_episode': tr.number + 1, 'status': applied.status,
                'accepted': applied.accepted, 'rejected': dict(applied.rejected),
                'samples': applied.samples, 'resolve_s': applied.resolve_s,
                'direct_updates': updates})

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


def h_grid(feedback: HumanFeedback, layout: MazeLayout, learner: int = 0,
           resolution_m: float = 0.1, headings: int = 8) -> np.ndarray:
    """H of one learner on a grid of positions, averaged over ``headings`` headings (ny, nx)."""
    xs = np.arange(resolution_m / 2, layout.width_m, resolution_m)
    ys = np.arange(resolution_m / 2, layout.height_m, resolution_m)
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
    none = results[NO_FEEDBACK].log
    shaped = results[SHAPING].log
    m_none = _metrics(none, results[NO_FEEDBACK].trap)
    m_shaped = _metrics(shaped, results[SHAPING].trap)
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
    trap_none = results[NO_FEEDBACK].trap[:, -k:].mean(axis=1)
    trap_shaped = results[SHAPING].trap[:, -k:].mean(axis=1)
    t, p = stats.welch_t(trap_shaped, trap_none)
    out.append({'text': '(ours) feedback takes the agent out of the trap: less time on the '
                        'wrong side near the wall, last 10% of episodes (Welch p < 0.05)',
                'measured': float(trap_shaped.mean() - trap_none.mean()), 'p': p,
                'holds': bool(trap_shaped.mean() < trap_none.mean() and p < 0.05)})
    return out


def run_fig54(settings: Fig54Settings, out: Path, *, show_progress: bool = True
              ) -> dict[str, Any]:
    """Run the conditions, write the outputs (see the module docstring), return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    labels = [NO_FEEDBACK, SHAPING] + ([DIRECT] if settings.direct else [])
    results = {lab: run_condition(lab, settings, out, show_progress) for lab in labels}
    conditions = {}
    for lab, res in results.items():
        conditions[lab] = {
            **_metrics(res.log, res.trap, res.progress), 'seconds': res.seconds,
            'agent_steps': res.log.total_steps,
            'bag_write_seconds': res.bag_seconds, 'virtual_user_seconds': res.user_seconds,
            'sessions': summarize_sessions(res.sessions) if res.sessions else {},
            'applies': _apply_summary(res.applies),
        }
    summary = {
        'experiment': 'fig5.4', 'figure': 'Fig 5.4',
        'title': 'Deceptive maze: Q-learning with and without human feedback (virtual user)',
        'runs': settings.runs, 'episodes': settings.episodes,
        'max_episode_steps': settings.max_episode_steps, 'seed': settings.seed,
        'quick': settings.quick, 'q_config': to_flat_dict(settings.q),
        'feedback_config': to_flat_dict(settings.feedback),
        'virtual_user': {k: (list(v) if isinstance(v, tuple) else v)
                         for k, v in dataclasses.asdict(settings.user).items()},
        'layout': {'walls': [list(map(list, w)) for w in settings.layout.walls],
                   'start': list(settings.layout.start), 'goal': list(settings.layout.goal),
                   'goal_radius_m': settings.layout.goal_radius_m},
        'conditions': conditions,
        'claims': _claims(results),
        'thesis': THESIS,
    }
    _write_json(out / 'summary.json', summary)
    _write_curves(out / 'curves.csv', results)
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


def _write_curves(path: Path, results: dict[str, ConditionResult]) -> None:
    lines = ['condition,episode,runs,return_mean,return_sem,goal_rate,length_mean,'
             'trap_fraction']
    for lab, res in results.items():
        m, s = stats.mean_sem(res.log.returns)
        g = res.log.reached.mean(axis=0)
        ln = res.log.lengths.mean(axis=0)
        tf = res.trap.mean(axis=0) if res.trap is not None else np.full(len(m), np.nan)
        for e in range(len(m)):
            lines.append(f'{lab},{e + 1},{res.log.returns.shape[0]},{m[e]:.4f},{s[e]:.4f},'
                         f'{g[e]:.4f},{ln[e]:.2f},{tf[e]:.4f}')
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
        np.savez_compressed(fh, **arrays)


def fig54_markdown(summary: dict[str, Any]) -> str:
    """The per-condition table and the claims."""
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
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(16, 4.5), dpi=110)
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
    for ax in (ax1, ax2, ax3):
        for s in summary['virtual_user']['sessions']:
            ax.axvline(s, color='0.5', ls=':', lw=0.9)
        ax.set_xlabel('episode')
        ax.grid(alpha=0.3)
    ax1.set_ylabel(f'return (mean ± SEM, {window}-episode moving average)')
    ax2.set_ylabel(f'goal-reach rate ({window}-episode moving average)')
    ax2.set_ylim(-0.03, 1.03)
    ax3.set_ylabel(f'time in the trap (fraction of states, {window}-episode mean)')
    ax3.set_ylim(-0.03, 1.03)
    ax1.legend(fontsize=8, loc='upper left')
    ax2.legend(fontsize=8, loc='upper left')
    ax3.legend(fontsize=8, loc='lower left')
    fig.suptitle(f'Fig 5.4: deceptive maze, feedback after episodes '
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


def _circle(center: tuple[float, float], r: float) -> Any:
    from matplotlib.patches import Circle
    return Circle(center, r, color='tab:red', alpha=0.6)


def true_path(layout: MazeLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """The shortest path from S to G around the walls (the thesis's white line)."""
    return layout.shortest_path()


def plot_layout(path: Path, layout: MazeLayout = DEFAULT_LAYOUT) -> Path:
    """``maze-layout.png``: the deceptive maze of Fig 5.3."""
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(5.5, 5.5), dpi=110)
    draw_layout(ax, layout)
    d = math.dist(layout.start, layout.goal)
    g = float(layout.geodesic_distance(np.array([layout.start]))[0])
    ax.set_title(f'Deceptive maze: S-G {d:.1f} m straight, {g:.1f} m around the wall;\n'
                 'grey: distance to the goal (the reward rewards reducing it)', fontsize=9)
    ax.legend(fontsize=8, loc='upper right')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path)


def plot_paths(results: dict[str, ConditionResult], layout: MazeLayout, path: Path, *,
               quick: bool = False) -> Path:
    """The last episode of the first runs of each condition, over run 0's H."""
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    labs = list(results)
    fig, axes = pyplot().subplots(1, len(labs), figsize=(5.2 * len(labs), 5.2), dpi=110)
    for ax, lab in zip(np.atleast_1d(axes), labs, strict=True):
        res = results[lab]
        if res.h_grid is not None:
            lim = max(1e-9, float(np.abs(res.h_grid).max()))
            im = ax.imshow(res.h_grid, origin='lower', extent=(0, layout.width_m, 0,
                                                               layout.height_m),
                           cmap='RdBu', vmin=-lim, vmax=lim, alpha=0.7)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04,
                         label='H of run 0, mean over headings')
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
    env = MazeEnv(layout, max_episode_steps=max_steps)
    obs, _ = env.reset(seed=seed)
    states, actions, rewards, k = [obs], [], [], 0
    while True:
        while k < len(waypoints) - 1 and math.dist(obs[:2], waypoints[k]) < 0.5:
            k += 1
        a = steer_to(obs, waypoints[k])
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


VARIANTS = (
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


def run_from_cli(args: Any) -> int:
    """``idrrl-experiment fig5.4 | fig5.5 | maze-layout`` (the parsed arguments of ``cli``)."""
    import sys

    from idrrl_learner.errors import IdrrlError

    out = args.out or Path('results') / args.name
    try:
        if args.name == 'maze-layout':
            print(f'layout: {plot_layout(out / "maze-layout.png")}')
            return 0
        if args.name == 'fig5.5':
            from idrrl_learner.experiments.personalized import fig55_markdown, run_fig55
            summary = run_fig55(out)
            print(f'{summary["figure"]}: {summary["title"]}')
            print(fig55_markdown(summary))
            print(f'summary: {out / "summary.json"}\nplot:    {out / "plot.png"}')
            return 0
        base = Fig54Settings(**QUICK) if args.quick else Fig54Settings()
        settings = dataclasses.replace(
            base, runs=args.runs if args.runs is not None else base.runs,
            episodes=args.episodes if args.episodes is not None else base.episodes,
            seed=args.seed, quick=bool(args.quick), direct=bool(args.with_direct_q))
        if settings.runs < 1 or settings.episodes < 1:
            print('idrrl-experiment: error: --runs and --episodes must be >= 1',
                  file=sys.stderr)
            return 2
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
