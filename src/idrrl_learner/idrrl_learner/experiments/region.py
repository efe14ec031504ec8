r"""Does negative feedback on a strip of the plate keep the ball out of it? In-process study.

The in-process half of the arm's personal-preference result (issue 6, section 3b;
docs/reproduction.md, "Personal preference on the arm"; the graph half is
scripts/studies/arm-region-feedback.py). It trains batches of learners on the in-process arm
(:class:`arm_sim.env.ArmBalanceVectorEnv`, random ball starts, at most ``--steps`` steps)
with the reward a user's annotations would give,
without the graph, the reel or the annotation files: r + w H(s') with the *ideal* H of the
preference, -1 wherever the ball is in the strip y < -0.05 m, 0 elsewhere. Each weight w of
``--weights`` is run with the same seeds (one batch of ``--runs`` learners per seed of
``--seeds``), so w = 0 is the learner without feedback.

Printed per algorithm and weight: the strip's share of the time on the plate, the time in the
strip and on the plate (s per episode), over the second half of the episodes (the first half
is exploration), mean and standard error over the batches. ``--reference`` adds what each
constant action and uniformly random actions give (200 episodes each): how far the time in the
strip can fall at all without balancing the ball.

Usage (a few minutes per algorithm on this machine)::

    scripts/ws-env.sh python -m idrrl_learner.experiments.region --algos q idrrl \
        --seeds 0 1 2 3 4 --reference
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from arm_sim.env import ArmBalanceVectorEnv
from arm_sim.physics import ACTION_NAMES
from idrrl_learner.agents import DRRLAgent, IDRRLAgent, QLearningAgent, ReuseAgent
from idrrl_learner.config import DRRLConfig, IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.reducers import make_reducer
from idrrl_learner.runner import train

BALL_Y = 9
REGION_Y = -0.05
STEP_S = 0.01
# The learner node's settings in scripts/studies/arm-region-feedback.py: 64 tilings x 8 intervals,
# hashed into 16,384 rows; IDRRL with >= 50 episodes per dimension and no R_max.
TILES = TileCodingConfig(n_tilings=64, intervals=8, memory_size=16384)
MIN_EPISODES_PER_DIM = 50


def demonstration_states(spec: Any, steps: int, seed: int) -> np.ndarray:
    """States of uniformly random actions (50 copies x 300 steps) inside the state box."""
    env = ArmBalanceVectorEnv(50, ball_start='random', max_episode_steps=steps)
    rng = np.random.default_rng(seed)
    obs = env.reset(seed=seed)
    out = []
    for _ in range(300):
        out.append(obs.copy())
        obs, _, term, trunc = env.step(rng.integers(0, spec.n_actions, env.num_envs))
        if (term | trunc).any():
            obs = env.reset_where(term | trunc)
    states = np.concatenate(out)
    inside = np.all((states >= spec.state_low) & (states <= spec.state_high), axis=1)
    return states[inside]


def make_agent(algo: str, spec: Any, runs: int, seed: int, steps: int, d: int) -> ReuseAgent:
    q = QLearningConfig(tiles=TILES)
    if algo == 'q':
        return QLearningAgent(spec, q, runs, seed)
    reducer = make_reducer('pca').fit(demonstration_states(spec, steps, 1000 + seed))
    if algo == 'drrl':
        return DRRLAgent(spec, DRRLConfig(q=q, d=d), reducer, runs, seed)
    cfg = IDRRLConfig(q=q, r_max=0.0, min_episodes_per_dim=MIN_EPISODES_PER_DIM)
    return IDRRLAgent(spec, cfg, reducer, runs, seed)


def run_batch(algo: str, weight: float, runs: int, episodes: int, steps: int, seed: int,
              d: int, integration: str = 'shaping') -> tuple[np.ndarray, np.ndarray]:
    """Per learner and episode: steps with the ball in the strip, steps on the plate.

    ``integration`` 'shaping' learns from r + w H(s') (the thesis); 'potential' from
    r + gamma w H(s') - w H(s), H(s') = 0 after a fall (feedback.FeedbackConfig's
    'potential'): a potential cannot change which policies are optimal."""
    if integration not in ('shaping', 'potential'):
        msg = f"integration = {integration!r} is invalid: expected 'shaping' or 'potential'"
        raise ValueError(msg)
    env = ArmBalanceVectorEnv(runs, ball_start='random', max_episode_steps=steps)
    agent = make_agent(algo, env.spec, runs, seed, steps, d)
    inside = np.zeros((runs, episodes))
    total = np.zeros((runs, episodes))
    episode = np.zeros(runs, dtype=np.int64)

    def observe(next_obs: np.ndarray, rewards: Any, terminated: Any, truncated: Any,
                obs: np.ndarray) -> bool:
        if rewards is None:
            return False
        idx = np.flatnonzero(episode < episodes)
        inside[idx, episode[idx]] += next_obs[idx, BALL_Y] < REGION_Y
        total[idx, episode[idx]] += 1
        episode[idx] += (terminated | truncated)[idx]
        return False

    gamma = agent.q_cfg.gamma

    def shaped(states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
               next_states: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        h_next = -1.0 * (next_states[:, BALL_Y] < REGION_Y)
        if integration == 'shaping':
            return rewards + weight * h_next
        h_next = np.where(terminated, 0.0, h_next)
        h = -1.0 * (states[:, BALL_Y] < REGION_Y)
        return rewards + weight * (gamma * h_next - h)

    train(agent, env, episodes, seed=seed, observer=observe,
          shaping=shaped if weight else None)
    return inside, total


def reference(steps: int, episodes: int = 200) -> dict[str, dict[str, float]]:
    """Strip share, strip time and plate time of each constant action and of random actions."""
    out = {}
    for name in [str(a) for a in range(8)] + ['random']:
        env = ArmBalanceVectorEnv(episodes, ball_start='random', max_episode_steps=steps)
        rng = np.random.default_rng(1)
        obs = env.reset(seed=1)
        inside, total = np.zeros(episodes), np.zeros(episodes)
        done = np.zeros(episodes, dtype=bool)
        while not done.all():
            acts = (rng.integers(0, 8, episodes) if name == 'random'
                    else np.full(episodes, int(name)))
            obs, _, term, trunc = env.step(acts)
            inside += ~done & (obs[:, BALL_Y] < REGION_Y)
            total += ~done
            done |= term | trunc
            if not done.all():
                obs = env.reset_where(term | trunc)  # copies already counted run on unseen
        out[name] = {'share': float(inside.sum() / total.sum()),
                     'strip_s': float(inside.mean() * STEP_S),
                     'plate_s': float(total.mean() * STEP_S)}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--algos', nargs='+', choices=('q', 'drrl', 'idrrl'),
                        default=['q', 'idrrl'])
    parser.add_argument('--d', type=int, default=2, help="dimension of 'drrl'")
    parser.add_argument('--weights', type=float, nargs='+', default=[0.0, 5.0])
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2, 3, 4])
    parser.add_argument('--runs', type=int, default=20, help='learners per batch (seed)')
    parser.add_argument('--episodes', type=int, default=300)
    parser.add_argument('--steps', type=int, default=300, help='max_episode_steps')
    parser.add_argument('--reference', action='store_true')
    parser.add_argument('--integration', choices=('shaping', 'potential'), default='shaping',
                        help="how the ideal H enters: r + w H(s') (the thesis) or the "
                             "potential gamma w H(s') - w H(s)")
    parser.add_argument('--json', type=Path, default=None)
    args = parser.parse_args(argv)
    half = args.episodes // 2
    res: dict[str, Any] = {'args': {k: v for k, v in vars(args).items() if k != 'json'},
                           'region': f'ball y < {REGION_Y} m', 'conditions': []}
    print(f'second half of {args.episodes} episodes; mean +- s.e. over {len(args.seeds)} '
          f'batches of {args.runs} learners')
    print(f'{"algo":6s} {"w":>5s}  {"strip share":>15s}  {"strip s":>15s}  {"plate s":>15s}')
    for algo in args.algos:
        for weight in args.weights:
            t0 = time.monotonic()
            per_seed = []
            for seed in args.seeds:
                inside, total = run_batch(algo, weight, args.runs, args.episodes, args.steps,
                                          seed, args.d, args.integration)
                per_seed.append({
                    'seed': seed,
                    'share': float(inside[:, half:].sum() / total[:, half:].sum()),
                    'strip_s': float(inside[:, half:].mean() * STEP_S),
                    'plate_s': float(total[:, half:].mean() * STEP_S)})
            cells = []
            for key in ('share', 'strip_s', 'plate_s'):
                v = np.array([p[key] for p in per_seed])
                se = v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else float('nan')
                cells.append(f'{v.mean():7.3f} +- {se:5.3f}')
            print(f'{algo:6s} {weight:5g}  ' + '  '.join(cells)
                  + f'   ({time.monotonic() - t0:.0f} s)', flush=True)
            res['conditions'].append({'algo': algo, 'weight': weight, 'per_seed': per_seed})
    if args.reference:
        res['reference'] = reference(args.steps)
        print('\nconstant actions and random actions (200 episodes each, all of them):')
        for name, r in res['reference'].items():
            label = ACTION_NAMES[int(name)] if name != 'random' else name
            print(f'  action {label:16s} share {r["share"]:.3f}  strip {r["strip_s"]:.3f} s  '
                  f'plate {r["plate_s"]:.2f} s')
    if args.json:
        args.json.write_text(json.dumps(res, indent=1), encoding='utf-8')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
