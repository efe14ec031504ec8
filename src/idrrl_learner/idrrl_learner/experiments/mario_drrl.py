"""Fig 4.3: DRRL in a d-dimensional PCA projection of the Mario state against Q(lambda) in the
full state.

Thesis Sec 4.1.1.1: Q(lambda), tabular state, alpha 0.01, lambda 0.5, gamma 0.9, epsilon 0.05;
a random level and start mode per episode; 100 trials; "By projecting the state down to a
low-dimensional manifold (less than 4), the learning algorithm converged quickly to bad
policies. However, when using a manifold of 4 dimensions or greater, we converged quickly to a
much better policy"; the bold lines of Fig 4.3 "performed better or equal to learning with the
full state"; "dimensions greater than 5 performed similarly to the full state space".

Here (:mod:`idrrl_learner.domains.mario`, the NES game, not the Mario AI benchmark): one
condition per learner kind, ``q`` (Q(lambda) on the 10 features, exactly tabular up to hash
collisions) and ``dK`` (DRRL, Alg. 3, at d = K on a standardised PCA fitted once on
``demo_states`` states of the scripted demonstrator, shared by every DRRL condition). A
condition is one batch of ``trials`` learners on ``trials`` emulator workers, each learner its
own trial (own weights, own episode draws). Every episode draws a stage of world 1 and a start
mode (small, large, fire) uniformly, as the thesis randomised levels and modes; the NES has no
procedural levels.

Besides the return, every episode's furthest x (pixels from the stage's start), its deaths and
finishes are kept: the thesis's reward has no term for moving right, so the distance tells
whether a policy plays the level at all.

Resumable: each condition is written to ``<out>/<condition>.json`` (atomically) when it ends,
with the hash of the settings it ran under; a second run with the same settings skips the
conditions already there and only makes the summary; the demonstrations are kept as
``<out>/demonstrations-<hash>.npz`` (:class:`~idrrl_learner.demonstrations.Demonstrations`).
The settings, the claims' rules and the
statistics were fixed before the first run (``CLAIMS``).

Run: ``scripts/ws-env.sh python -m idrrl_learner.experiments.mario_drrl [--trials N]
[--episodes E] [--out results/fig4.3]``; needs ``.venv-mario`` (``make mario-setup``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from idrrl_common.validation import check_int, doc
from idrrl_learner.agents import ReuseAgent
from idrrl_learner.atomic import atomic_open
from idrrl_learner.demonstrations import Demonstrations
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.domains.mario import learner as mario_learner
from idrrl_learner.domains.mario import ram as mario_ram
from idrrl_learner.domains.mario.env import DEFAULT_MODES, DEFAULT_STAGES, MarioEnv, MarioVectorEnv
from idrrl_learner.errors import ConfigError, IdrrlError
from idrrl_learner.experiments.stats import smooth, welch_t

THESIS_CLAIMS = (
    'By projecting the state down to a low-dimensional manifold (less than 4), the learning '
    'algorithm converged quickly to bad policies',
    'When using a manifold of 4 dimensions or greater, we converged quickly to a much better '
    'policy',
    'Lines in bold are experiments that performed better or equal to learning with the full '
    'state (the d >= 4 lines)',
)
ALPHA_TEST = 0.05


class Claim(NamedTuple):
    key: str
    thesis: str
    rule: str


# The rules, fixed before the first run. "final" = a trial's mean return over its last
# `window` episodes; "early" = over its first `window`. Tests: Welch's t over trials.
CLAIMS = (
    Claim('low_d_bad', THESIS_CLAIMS[0],
          'each DRRL condition with d < 4 has a lower mean final return than every DRRL '
          'condition with d >= 4, and the pooled d < 4 trials are below the pooled d >= 4 '
          f'trials at p < {ALPHA_TEST}'),
    Claim('high_d_better', THESIS_CLAIMS[1],
          'the pooled d >= 4 trials have a higher final return than the pooled d < 4 trials at '
          f'p < {ALPHA_TEST}, and a higher early return than Q(lambda) (learned faster)'),
    Claim('high_d_not_worse_than_full', THESIS_CLAIMS[2],
          'no DRRL condition with d >= 4 has a lower final return than Q(lambda) at '
          f'p < {ALPHA_TEST} (one Welch test per condition, two-sided)'),
)
THESIS = {
    'source': 'Curran 2017, Sec 4.1.1.1 and Fig 4.3',
    'trials': 100, 'episodes': '> 5,000 (the text: "after more than 5000 episodes")',
    'levels': 'procedurally generated (Mario AI benchmark), a seed in [0, 1e6], difficulty 0',
    'learner': 'Q(lambda), tabular, alpha 0.01, lambda 0.5, gamma 0.9, epsilon 0.05',
    'claims': list(THESIS_CLAIMS),
}


def _check_condition(name: str) -> int:
    """0 for ``'q'``, else K of ``'dK'`` (1..10)."""
    if name == 'q':
        return 0
    if name.startswith('d') and name[1:].isdigit() and 1 <= int(name[1:]) <= mario_ram.N_FEATURES:
        return int(name[1:])
    msg = (f"condition must be 'q' or 'd1'..'d{mario_ram.N_FEATURES}', got {name!r}")
    raise ConfigError(msg)


@dataclass(frozen=True)
class Fig43Config:
    """The settings of one Fig 4.3 run (the CLI's flags)."""

    conditions: tuple[str, ...] = doc(
        "Learners to run, in order: 'q' (Q(lambda), full state) and 'dK' (DRRL at d = K).",
        default=('q', 'd1', 'd2', 'd3', 'd4', 'd5'))
    trials: int = doc('Trials per condition (learners of one batch, one emulator each).',
                      low=1, high=8, default=4)
    episodes: int = doc('Episodes per trial.', low=1, default=125)
    window: int = doc('Episodes at the start (early) and end (final) of a trial that the '
                      'statistics average.', low=1, default=25)
    max_episode_steps: int = doc('Episode cap in steps of frame_skip frames (600 = 20 game '
                                 'seconds).', low=1, default=600)
    frame_skip: int = doc('Frames each action is held (30 decisions/s).', low=1, default=2)
    demo_states: int = doc('States of the scripted demonstrator the PCA is fitted on.',
                           low=20, default=5000)
    seed: int = doc('Seed of the demonstrations, the agents and the episode draws.', default=0)
    stages: tuple[tuple[int, int], ...] = doc('Stages drawn uniformly per episode.',
                                              default=DEFAULT_STAGES)
    modes: tuple[int, ...] = doc('Start modes drawn uniformly per episode.',
                                 default=DEFAULT_MODES)

    def __post_init__(self) -> None:
        check_int('trials', self.trials, 1, 8)
        check_int('episodes', self.episodes, 1)
        check_int('window', self.window, 1)
        check_int('max_episode_steps', self.max_episode_steps, 1)
        check_int('frame_skip', self.frame_skip, 1)
        check_int('demo_states', self.demo_states, 20)
        check_int('seed', self.seed, 0)
        if not self.conditions:
            raise ConfigError('conditions must name at least one learner')
        for c in self.conditions:
            _check_condition(c)
        if len(set(self.conditions)) != len(self.conditions):
            msg = f'conditions must not repeat, got {list(self.conditions)}'
            raise ConfigError(msg)
        if 2 * self.window > self.episodes:
            msg = (f'window = {self.window} must be at most half of episodes = '
                   f'{self.episodes} (early and final windows must not overlap)')
            raise ConfigError(msg)

    def settings(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out['conditions'] = list(self.conditions)
        out['stages'] = [list(s) for s in self.stages]
        out['modes'] = list(self.modes)
        return out

    def run_hash(self) -> str:
        """Hash of what a condition's result depends on (not the list of conditions)."""
        s = self.settings()
        del s['conditions'], s['window']
        return hashlib.sha256(json.dumps(s, sort_keys=True).encode()).hexdigest()[:16]


class EpisodeTracker:
    """A VectorEnv wrapper that keeps, per copy and episode, the furthest x, deaths and
    finishes (read from the Mario env after each step, before the runner restarts a copy)."""

    def __init__(self, env: MarioVectorEnv) -> None:
        self.env = env
        self.num_envs = env.num_envs
        self.spec: DomainSpec = env.spec
        self.max_episode_steps = env.max_episode_steps
        self._max_x = np.zeros(self.num_envs, dtype=np.int64)
        self._died = np.zeros(self.num_envs, dtype=bool)
        self._finished = np.zeros(self.num_envs, dtype=bool)
        self.episodes: list[list[tuple[int, bool, bool]]] = [[] for _ in range(self.num_envs)]
        self._i_died = mario_ram.EVENT_NAMES.index('died')
        self._i_fin = mario_ram.EVENT_NAMES.index('finished')

    def reset(self, seed: int | None = None) -> np.ndarray:
        obs = self.env.reset(seed=seed)
        self._max_x[:] = self.env.x_pos
        self._died[:] = False
        self._finished[:] = False
        return obs

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        out = self.env.step(actions)
        np.maximum(self._max_x, self.env.x_pos, out=self._max_x)
        ev = self.env.last_events
        self._died |= ev[:, self._i_died] > 0
        self._finished |= ev[:, self._i_fin] > 0
        return out

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        for i in np.flatnonzero(mask):
            self.episodes[i].append((int(self._max_x[i]), bool(self._died[i]),
                                     bool(self._finished[i])))
        obs = self.env.reset_where(mask)
        idx = np.flatnonzero(mask)
        self._max_x[idx] = self.env.x_pos[idx]
        self._died[idx] = False
        self._finished[idx] = False
        return obs

    def arrays(self, episodes: int) -> dict[str, np.ndarray]:
        """(trials, episodes) arrays of the first ``episodes`` episodes of every copy."""
        rows = [e[:episodes] for e in self.episodes]
        if any(len(r) < episodes for r in rows):
            msg = f'a copy ended fewer than {episodes} episodes: {[len(r) for r in rows]}'
            raise IdrrlError(msg)
        a = np.asarray(rows, dtype=np.int64).reshape(self.num_envs, episodes, 3)
        return {'max_x': a[..., 0], 'died': a[..., 1].astype(bool),
                'finished': a[..., 2].astype(bool)}


def demonstration_states(cfg: Fig43Config) -> tuple[Demonstrations, dict[str, Any]]:
    """The scripted demonstrator's states of ``cfg`` (what every DRRL condition's PCA is fitted
    on) and what they were."""
    t0 = time.perf_counter()
    with MarioEnv(stages=cfg.stages, modes=cfg.modes, frame_skip=cfg.frame_skip,
                  max_episode_steps=cfg.max_episode_steps) as env:
        demos = mario_learner.demonstrations(env, cfg.demo_states, seed=cfg.seed)
    info = {'states': len(demos), 'episodes': int(np.asarray(demos.episode_length).size),
            'episode_return_mean': float(np.mean(demos.episode_return)),
            'seconds': time.perf_counter() - t0}
    return demos, info


def run_condition(cfg: Fig43Config, name: str, demos: Demonstrations | None
                  ) -> dict[str, Any]:
    """One condition: ``cfg.trials`` learners x ``cfg.episodes`` episodes."""
    from idrrl_learner.runner import train

    d = _check_condition(name)
    # The agent's seed differs per condition; the episode draws (stage, start mode) start from
    # the same seed in every condition (common random numbers for the first episodes).
    agent_seed = int(np.random.SeedSequence([cfg.seed, 43, d]).generate_state(1)[0])
    env_seed = int(np.random.SeedSequence([cfg.seed, 43, 100]).generate_state(1)[0])
    venv = MarioVectorEnv(cfg.trials, stages=cfg.stages, modes=cfg.modes,
                          frame_skip=cfg.frame_skip, max_episode_steps=cfg.max_episode_steps)
    try:
        tracker = EpisodeTracker(venv)
        agent: ReuseAgent
        if d == 0:
            agent = mario_learner.q_agent(venv.spec, cfg.trials, seed=agent_seed)
        else:
            if demos is None:
                raise IdrrlError(f'condition {name} needs demonstration states')
            agent = mario_learner.drrl_agent(venv.spec, demos, d, cfg.trials,
                                             seed=agent_seed)
        t0 = time.perf_counter()
        log = train(agent, tracker, cfg.episodes, seed=env_seed)
        seconds = time.perf_counter() - t0
        extra = tracker.arrays(cfg.episodes)
    finally:
        venv.close()
    return {
        'condition': name, 'd': d, 'run_hash': cfg.run_hash(),
        'agent_seed': agent_seed, 'env_seed': env_seed,
        'seconds': seconds, 'steps': int(log.total_steps),
        'steps_per_second': float(log.total_steps / seconds) if seconds > 0 else None,
        'returns': log.returns.tolist(), 'lengths': log.lengths.tolist(),
        'max_x': extra['max_x'].tolist(), 'died': extra['died'].astype(int).tolist(),
        'finished': extra['finished'].astype(int).tolist(),
    }


def _stats(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    t, p = welch_t(a, b)
    return {'difference': float(np.mean(a) - np.mean(b)), 't': t, 'p': p}


def summarise(cfg: Fig43Config, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    w = cfg.window
    per: dict[str, Any] = {}
    final: dict[str, np.ndarray] = {}
    early: dict[str, np.ndarray] = {}
    for name in cfg.conditions:
        if name not in results:
            continue
        r = np.asarray(results[name]['returns'], dtype=np.float64)
        x = np.asarray(results[name]['max_x'], dtype=np.float64)
        died = np.asarray(results[name]['died'], dtype=np.float64)
        fin = np.asarray(results[name]['finished'], dtype=np.float64)
        final[name], early[name] = r[:, -w:].mean(axis=1), r[:, :w].mean(axis=1)
        per[name] = {
            'd': results[name]['d'], 'trials': int(r.shape[0]), 'episodes': int(r.shape[1]),
            'early_return': _ms(early[name]), 'final_return': _ms(final[name]),
            'all_return': _ms(r.mean(axis=1)),
            'early_max_x': _ms(x[:, :w].mean(axis=1)), 'final_max_x': _ms(x[:, -w:].mean(axis=1)),
            'early_death_rate': _ms(died[:, :w].mean(axis=1)),
            'final_death_rate': _ms(died[:, -w:].mean(axis=1)),
            'finishes': int(fin.sum()),
            'final_vs_early': _stats(final[name], early[name]),
            'seconds': results[name]['seconds'], 'steps': results[name]['steps'],
            'steps_per_second': results[name]['steps_per_second'],
        }
        if 'q' in results and name != 'q':
            per[name]['final_vs_q'] = _stats(final[name], final['q'])
            per[name]['early_vs_q'] = _stats(early[name], early['q'])
    return {'experiment': 'fig4.3', 'figure': 'Fig 4.3',
            'title': 'Mario: DRRL in d-dimensional PCA projections against Q(lambda)',
            'settings': cfg.settings(), 'run_hash': cfg.run_hash(), 'conditions': per,
            'claims': evaluate_claims(cfg, final, early), 'thesis': THESIS,
            'missing': [c for c in cfg.conditions if c not in results]}


def _ms(v: np.ndarray) -> dict[str, float]:
    v = np.asarray(v, dtype=np.float64)
    sd = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return {'mean': float(v.mean()), 'sd': sd, 'sem': sd / math.sqrt(v.size)}


def evaluate_claims(cfg: Fig43Config, final: dict[str, np.ndarray],
                    early: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Each claim's rule on the conditions that ran; ``holds`` None when a condition it needs
    is missing."""
    low = [c for c in final if c != 'q' and _check_condition(c) < 4]
    high = [c for c in final if c != 'q' and _check_condition(c) >= 4]
    out: list[dict[str, Any]] = []
    for claim in CLAIMS:
        holds: bool | None
        detail: dict[str, Any] = {}
        if claim.key in ('low_d_bad', 'high_d_better'):
            if not low or not high or (claim.key == 'high_d_better' and 'q' not in final):
                holds = None
            else:
                lo = np.concatenate([final[c] for c in low])
                hi = np.concatenate([final[c] for c in high])
                t, p = welch_t(hi, lo)
                detail = {'pooled_high_minus_low': float(hi.mean() - lo.mean()), 't': t, 'p': p}
                if claim.key == 'low_d_bad':
                    order = all(final[a].mean() < final[b].mean() for a in low for b in high)
                    detail['every_low_below_every_high'] = order
                    holds = bool(order and t > 0 and p < ALPHA_TEST)
                else:
                    he = np.concatenate([early[c] for c in high])
                    detail['early_high_minus_q'] = float(he.mean() - early['q'].mean())
                    holds = bool(t > 0 and p < ALPHA_TEST and he.mean() > early['q'].mean())
        else:
            if 'q' not in final or not high:
                holds = None
            else:
                tests = {c: _stats(final[c], final['q']) for c in high}
                detail = {'vs_q': tests}
                holds = not any(s['difference'] < 0 and s['p'] < ALPHA_TEST
                                for s in tests.values())
        out.append({'key': claim.key, 'thesis': claim.thesis, 'rule': claim.rule,
                    'holds': holds, **detail})
    return out


def _label(name: str) -> str:
    return 'Q(lambda), full state' if name == 'q' else f'DRRL, PCA d = {name[1:]}'


def fig43_markdown(summary: dict[str, Any]) -> str:
    s = summary['settings']
    lines = [f"Fig 4.3 (Mario): {s['trials']} trials x {s['episodes']} episodes per condition, "
             f"cap {s['max_episode_steps']} steps, early/final = first/last {s['window']} "
             'episodes (mean +- sd over trials)', '',
             '| condition | early return | final return | final - Q (p) | final furthest x | '
             'final death rate | finishes | steps/s |', '|---|---|---|---|---|---|---|---|']
    for name, c in summary['conditions'].items():
        vs = c.get('final_vs_q')
        vs_txt = f"{vs['difference']:+.1f} ({vs['p']:.2g})" if vs else '-'
        lines.append(
            f"| {_label(name)} | {c['early_return']['mean']:.1f} +- {c['early_return']['sd']:.1f}"
            f" | {c['final_return']['mean']:.1f} +- {c['final_return']['sd']:.1f} | {vs_txt} | "
            f"{c['final_max_x']['mean']:.0f} +- {c['final_max_x']['sd']:.0f} | "
            f"{c['final_death_rate']['mean']:.2f} | {c['finishes']} | "
            f"{c['steps_per_second']:.0f} |")
    lines += ['', '| claim | rule | holds |', '|---|---|---|']
    for cl in summary['claims']:
        verdict = {True: 'yes', False: 'no', None: 'not tested'}[cl['holds']]
        p = f" (p = {cl['p']:.2g})" if 'p' in cl else ''
        lines.append(f"| {cl['thesis']} | {cl['rule']} | {verdict}{p} |")
    if summary['missing']:
        lines += ['', f"Not run yet: {', '.join(summary['missing'])}"]
    return '\n'.join(lines) + '\n'


def plot_fig43(summary: dict[str, Any], results: dict[str, dict[str, Any]], path: Path
               ) -> Path:
    from idrrl_learner.experiments.plotting import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    window = max(1, summary['settings']['window'] // 2)
    for name in summary['conditions']:
        r = np.asarray(results[name]['returns'], dtype=np.float64)
        x = np.asarray(results[name]['max_x'], dtype=np.float64)
        bold = name != 'q' and _check_condition(name) >= 4
        for ax, v in ((axes[0], r), (axes[1], x)):
            curves = np.stack([smooth(row, window) for row in v])
            m = curves.mean(axis=0)
            e = np.arange(1, m.size + 1)
            ax.plot(e, m, lw=2.4 if bold else 1.2, ls='--' if name == 'q' else '-',
                    label=_label(name))
            if curves.shape[0] > 1:
                sem = curves.std(axis=0, ddof=1) / math.sqrt(curves.shape[0])
                ax.fill_between(e, m - sem, m + sem, alpha=0.15)
    axes[0].set(xlabel='episode', ylabel=f'return (moving mean of {window})',
                title='Return')
    axes[1].set(xlabel='episode', ylabel='furthest x (px)', title='Distance into the stage')
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Mario, Fig 4.3: {summary['settings']['trials']} trials per condition "
                 '(bands: SEM over trials)')
    fig.tight_layout()
    return save_figure(fig, path)


def _load(path: Path, run_hash: str) -> dict[str, Any] | None:
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    return data if data.get('run_hash') == run_hash else None


def run_fig43(cfg: Fig43Config, out: Path, *, log: Any = None) -> dict[str, Any]:
    """Run every condition not already in ``out``; write summary.json, table.md, fig4.3.png."""
    out.mkdir(parents=True, exist_ok=True)
    h = cfg.run_hash()
    results: dict[str, dict[str, Any]] = {}
    for name in cfg.conditions:
        old = _load(out / f'{name}.json', h)
        if old is not None:
            results[name] = old
    # The settings' own file: a rerun with other settings collects its own.
    demo_file = out / f'demonstrations-{h}.npz'
    demos: Demonstrations | None = None
    if any(c != 'q' and c not in results for c in cfg.conditions):
        if demo_file.exists():
            demos = Demonstrations.load(demo_file)
        else:
            demos, info = demonstration_states(cfg)
            demos.save(demo_file)
            _say(log, f'demonstrations: {info}')
    for name in cfg.conditions:
        if name in results:
            _say(log, f'{name}: already run')
            continue
        res = run_condition(cfg, name, demos)
        with atomic_open(out / f'{name}.json', 'wb', overwrite=True) as fh:
            fh.write(json.dumps(res, allow_nan=False).encode())
        results[name] = res
        r = np.asarray(res['returns'])
        w = cfg.window
        _say(log, f"{name}: {res['seconds']:.0f} s, {res['steps']} steps, return first {w} "
                  f"{r[:, :w].mean():.1f}, last {r[:, -w:].mean():.1f}")
    summary = summarise(cfg, results)
    with atomic_open(out / 'summary.json', 'wb', overwrite=True) as fh:
        fh.write(json.dumps(summary, indent=2, allow_nan=False).encode())
    with atomic_open(out / 'table.md', 'wb', overwrite=True) as fh:
        fh.write(fig43_markdown(summary).encode())
    if results:
        plot_fig43(summary, results, out / 'fig4.3.png')
    return summary


def _say(log: Any, text: str) -> None:
    if log is not None:
        print(text, file=log, flush=True)


def _parser() -> argparse.ArgumentParser:
    fields = {f.name: f for f in dataclasses.fields(Fig43Config)}
    defaults = Fig43Config()
    p = argparse.ArgumentParser(prog='fig4.3', description=__doc__.splitlines()[0])

    def add(name: str, **kw: Any) -> None:
        dflt = getattr(defaults, name)
        shown = ','.join(dflt) if isinstance(dflt, tuple) else dflt
        help_text = f'{fields[name].metadata["help"]} Default: {shown}.'
        p.add_argument(f'--{name.replace("_", "-")}', default=shown,
                       help=help_text.replace('%', '%%'), **kw)

    add('conditions')
    for name in ('trials', 'episodes', 'window', 'max_episode_steps', 'demo_states', 'seed'):
        add(name, type=int)
    p.add_argument('--out', type=Path, default=Path('results') / 'fig4.3',
                   help='output directory (default: results/fig4.3)')
    return p


def main(argv: list[str] | None = None) -> int:
    """``python -m idrrl_learner.experiments.mario_drrl``: run Fig 4.3; prints the table."""
    args = _parser().parse_args(argv)
    try:
        cfg = Fig43Config(conditions=tuple(c.strip() for c in str(args.conditions).split(',')
                                           if c.strip()),
                          trials=args.trials, episodes=args.episodes, window=args.window,
                          max_episode_steps=args.max_episode_steps,
                          demo_states=args.demo_states, seed=args.seed)
    except ConfigError as err:
        print(f'fig4.3: error: {err}', file=sys.stderr)
        return 2
    try:
        summary = run_fig43(cfg, args.out, log=sys.stderr)
    except IdrrlError as err:
        print(f'fig4.3: error: {err}', file=sys.stderr)
        return 1
    print(fig43_markdown(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
