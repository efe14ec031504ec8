"""Why does learning fail on the ball-balancing arm? One condition, with diagnostics.

Investigation script for Fig 4.11 (issue 3, section 5); not part of the packages. It trains
one condition of the ``fig4.11`` experiment (Q-learning or IDRRL) with the learning settings
given on the command line and prints, per block of episodes:

* the mean and longest balance time (s) and the fraction of 60 s episodes;
* the mean fraction of steps whose greedy action the update left unchanged (IDRRL's
  switching test) and the mean dimension d;

and, at the end, where the visited states lie relative to the tile coder's box: per input
variable of the current level, the visited range (1st-99th percentile) in tile widths and the
fraction of visits clipped to the box edge.

Usage (small runs; nice'd, one at a time on this machine)::

    PYTHONPATH=src/idrrl_common:src/idrrl_learner:src/arm_sim nice -n 10 .venv/bin/python \
        scripts/studies/arm_learning_study.py --algo idrrl --runs 3 --episodes 300 --r-max 0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.experiments.execute import RunSettings, build_agent
from idrrl_learner.experiments.registry import EXPERIMENTS, Condition
from idrrl_learner.runner import train


def _no_single_env(**kw: object) -> None:
    msg = 'this study registers only the vector env'
    raise NotImplementedError(msg)


class RepeatArmVectorEnv:
    """The arm with a control step of ``repeat`` simulation steps (the action is held).

    The same physics as :class:`arm_sim.env.ArmBalanceVectorEnv` (``step_dynamics``); the reward
    of a control step is the sum over its simulation steps (+1 each on the plate, -1000 and
    the end at a fall, after which the copy is frozen for the rest of the step).
    """

    def __init__(self, num_envs: int, params: object = None, repeat: int = 1,
                 max_episode_steps: int = 6000, ball_start: str = 'random') -> None:
        from arm_sim.env import arm_spec
        from arm_sim.physics import check_params
        self.num_envs = num_envs
        self.params = check_params(params)
        self.repeat = repeat
        spec = arm_spec(max_episode_steps, self.params)
        self.spec = dataclasses.replace(spec, r_max=float(repeat))
        self.max_episode_steps = max_episode_steps
        self.ball_start = ball_start
        self._rng: np.random.Generator | None = None
        self._state = np.zeros((num_envs, 12))
        self._steps = np.zeros(num_envs, dtype=np.int64)

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        from arm_sim.physics import sample_start
        self._rng = np.random.default_rng(seed)
        self._state = sample_start(self._rng, self.num_envs, self.params, self.ball_start)
        self._steps[:] = 0
        return self._state.copy()

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        from arm_sim.physics import sample_start
        n = int(mask.sum())
        if n:
            self._state[mask] = sample_start(self._rng, n, self.params, self.ball_start)
            self._steps[mask] = 0
        return self._state.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, ...]:
        from arm_sim.physics import step_dynamics
        reward = np.zeros(self.num_envs)
        fell = np.zeros(self.num_envs, dtype=bool)
        for _ in range(self.repeat):
            res = step_dynamics(self._state, actions, self.params)
            live = ~fell
            self._state[live] = res.state[live]
            reward[live] += res.reward[live]
            fell |= res.terminated
        self._steps += 1
        truncated = ~fell & (self._steps >= self.max_episode_steps)
        return self._state.copy(), reward, fell, truncated


def _demo_sets(exp, settings, cache):
    from idrrl_learner.experiments.demos import make_demonstration_sets
    from idrrl_learner.experiments.execute import demo_seeds
    seeds = demo_seeds(settings, max(1, min(settings.runs, settings.demo_sets)))
    return seeds, make_demonstration_sets(exp.domain, 'learned', 10000, seeds, q_cfg=exp.q,
                                          cache_dir=cache)


def demo_box(exp, settings, cache, margin):
    """Per state variable, the 1-99% range of all demonstration states +- margin * range."""
    _, sets = _demo_sets(exp, settings, cache)
    states = np.concatenate([d.states for d in sets])
    lo, hi = np.percentile(states, [1, 99], axis=0)
    span = np.maximum(hi - lo, 1e-6)
    return lo - margin * span, hi + margin * span


def _refit(exp, settings, cache, margin):
    from idrrl_learner.reducers import make_reducer
    seeds, sets = _demo_sets(exp, settings, cache)
    fitted = [make_reducer('pca', bounds_margin=margin).fit(d.states) for d in sets]
    return [fitted[b % len(fitted)] for b in range(settings.runs)]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--algo', choices=('q', 'idrrl'), default='idrrl')
    p.add_argument('--runs', type=int, default=3)
    p.add_argument('--episodes', type=int, default=300)
    p.add_argument('--block', type=int, default=50)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--alpha', type=float, default=0.1)
    p.add_argument('--gamma', type=float, default=0.99)
    p.add_argument('--epsilon', type=float, default=0.1)
    p.add_argument('--tilings', type=int, default=64)
    p.add_argument('--intervals', type=int, default=8)
    p.add_argument('--memory', type=int, default=2**18)
    p.add_argument('--initial-value', type=float, default=0.0,
                   help='initial Q of every state-action (level 0 only for IDRRL)')
    p.add_argument('--r-max', type=float, default=None)
    p.add_argument('--min-eps', type=int, default=1)
    p.add_argument('--max-eps', type=int, default=0)
    p.add_argument('--threshold', type=float, default=0.9)
    p.add_argument('--switch-rule', default=None,
                   help='IDRRLConfig.switch_rule, if that option exists')
    p.add_argument('--start-dim', type=int, default=1)
    p.add_argument('--plateau-window', type=int, default=0,
                   help='IDRRLConfig.plateau_window (0: off, the thesis rule)')
    p.add_argument('--plateau-patience', type=int, default=50)
    p.add_argument('--plateau-tolerance', type=float, default=0.05)
    p.add_argument('--max-steps', type=int, default=6000)
    p.add_argument('--repeat', type=int, default=1,
                   help='control step = this many 0.01 s simulation steps (action repeat)')
    p.add_argument('--accel', type=float, default=None,
                   help='ArmParams.accel_rad_s2 (default 0.5; 0.5 deg/s^2 is 0.008727)')
    p.add_argument('--box', choices=('full', 'demos'), default='full',
                   help="Q-learning's tile box: the joint-limit box ('full') or the "
                        "demonstrations' 1-99%% range +- --box-margin of it ('demos')")
    p.add_argument('--box-margin', type=float, default=0.5)
    p.add_argument('--bounds-margin', type=float, default=None,
                   help="IDRRL: refit the PCA reducers with this bounds_margin (default 0.1)")
    p.add_argument('--demo-cache', type=Path, default=Path('/tmp/arm_study/_demos'))
    p.add_argument('--json', type=Path, default=None, help='write the per-episode log here')
    args = p.parse_args()

    if args.accel is not None or args.repeat != 1:
        # Register 'arm' with other physics / control step before anything builds it
        # (ensure_domain then leaves it alone), so demonstrations and learners share that arm.
        from arm_sim.physics import ArmParams
        from idrrl_learner.domains import register_domain
        params = ArmParams(accel_rad_s2=0.5 if args.accel is None else args.accel)
        fixed = {'params': params, 'repeat': args.repeat}
        register_domain('arm', _no_single_env, RepeatArmVectorEnv, fixed=fixed)
        args.demo_cache = args.demo_cache.with_name(
            f'_demos_accel{params.accel_rad_s2:g}_repeat{args.repeat}')
        args.max_steps = -(-args.max_steps // args.repeat)
    base = EXPERIMENTS['fig4.11']
    tiles = TileCodingConfig(n_tilings=args.tilings, intervals=args.intervals,
                             memory_size=args.memory, weight_dtype='float32')
    q_kw = dict(alpha=args.alpha, gamma=args.gamma, epsilon=args.epsilon, tiles=tiles)
    q = QLearningConfig(**q_kw)
    exp = dataclasses.replace(base, q=q, max_episode_steps=args.max_steps)
    cond = (Condition('Q-learning', 'q') if args.algo == 'q'
            else Condition('IDRRL', 'idrrl', demos='learned'))
    id_kw = dict(q=q, r_max=args.r_max, min_episodes_per_dim=args.min_eps,
                 max_episodes_per_dim=args.max_eps, convergence_threshold=args.threshold,
                 start_dim=args.start_dim, plateau_window=args.plateau_window,
                 plateau_patience=args.plateau_patience,
                 plateau_tolerance=args.plateau_tolerance)
    if args.switch_rule is not None:
        id_kw['switch_rule'] = args.switch_rule
    settings = RunSettings(runs=args.runs, episodes=args.episodes, seed=args.seed,
                           out=args.demo_cache.parent / 'out', quick=False,
                           idrrl=IDRRLConfig(**id_kw))
    # The demonstrations come from Q-learning with the *default* fig4.11 settings, so that
    # every variation here is fitted on the same demonstration sets (cached).
    demo_exp = dataclasses.replace(exp, q=base.q)
    agent, venv = build_agent(demo_exp if args.algo == 'idrrl' else exp, cond, settings,
                              args.demo_cache)
    if args.algo == 'idrrl':
        # build_agent gave the agent the demonstration Q settings: rebuild it with ours.
        from idrrl_learner.agents import IDRRLAgent
        reducers = agent.reducers
        if args.bounds_margin is not None:
            reducers = _refit(demo_exp, settings, args.demo_cache, args.bounds_margin)
        agent = IDRRLAgent(venv.spec, dataclasses.replace(settings.idrrl, q=q),
                           reducers, args.runs, args.seed)
    elif args.box == 'demos':
        from idrrl_learner.agents import QLearningAgent
        low, high = demo_box(demo_exp, settings, args.demo_cache, args.box_margin)
        print('Q-learning box: ' + ' '.join(f'[{a:.3g}, {b:.3g}]'
                                            for a, b in zip(low, high, strict=True)))
        spec = dataclasses.replace(venv.spec, state_low=low, state_high=high)
        agent = QLearningAgent(spec, q, args.runs, args.seed)

    if args.initial_value:
        # Optimistic start: every Q(s, a) of the first level equals initial_value (each of the
        # n_tilings active weights holds 1/n of it); higher levels start at 0 on top of it.
        agent.levels[0].weights.fill(args.initial_value / args.tilings)

    samples: list[np.ndarray] = []
    counter = [0]

    def observe(next_obs, rewards, terminated, truncated, obs):
        counter[0] += 1
        if counter[0] % 7 == 0:
            samples.append(obs.copy())
        if len(samples) > 20000:
            del samples[:10000]
        return False

    t0 = time.perf_counter()
    log = train(agent, venv, args.episodes, seed=args.seed, observer=observe)
    secs = time.perf_counter() - t0
    # Balance time: each control step is `repeat` simulation steps; a fall part-way through
    # the last one is counted as the whole step (at most 0.01 * (repeat - 1) s too long).
    dt = 0.01 * args.repeat
    bal = log.lengths * dt
    print(f'{args.algo} runs={args.runs} episodes={args.episodes} alpha={args.alpha} '
          f'gamma={args.gamma} eps={args.epsilon} tilings={args.tilings}x{args.intervals} '
          f'init={args.initial_value} r_max={args.r_max} min_eps={args.min_eps} '
          f'max_eps={args.max_eps} rule={args.switch_rule} accel={args.accel} ({secs:.0f} s, '
          f'{log.total_steps / secs:,.0f} steps/s)')
    print(' episodes      mean s   max s  60s-frac  unchanged   d')
    for k in range(0, args.episodes, args.block):
        sl = slice(k, min(k + args.block, args.episodes))
        print(f' {k:5d}-{sl.stop - 1:<5d} {bal[:, sl].mean():7.2f} {bal[:, sl].max():7.2f} '
              f'{(~log.reached[:, sl]).mean():8.2f} {log.unchanged[:, sl].mean():9.3f} '
              f'{log.dims[:, sl].mean():5.1f}')
    print(f' all          {bal.mean():7.2f} {bal.max():7.2f} {(~log.reached).mean():8.2f}')

    # Coverage of the current level's box, learner 0 only (it has its own reducer); the
    # samples hold every learner's states side by side.
    top = int(agent.level_of.max())
    level = agent.levels[top]
    s0 = np.stack([s[0] for s in samples[-4000:]])
    codes = agent.reducers[0].transform_unchecked(s0, level.dim)
    low = np.atleast_2d(level.coder.low)[0]
    width = 1.0 / np.atleast_2d(level.coder.scale)[0]
    lo, hi = np.percentile(codes, [1, 99], axis=0)
    clipped = ((codes < low) | (codes > low + width * args.intervals)).mean(axis=0)
    print(f' learner 0, level d={level.dim}: visited 1-99% range in tile widths / clipped')
    print('  ' + ' '.join(f'{(h - lo_) / w:5.2f}' for lo_, h, w in zip(lo, hi, width,
                                                                      strict=True)))
    print('  ' + ' '.join(f'{c:5.2f}' for c in clipped))
    if args.json is not None:
        args.json.write_text(json.dumps({
            'args': {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            'balance_s': bal.tolist(), 'dims': log.dims.tolist(),
            'unchanged': log.unchanged.tolist(), 'fell': log.reached.tolist()}))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
