"""Agent-steps per second of Q-learning on the arm as the author coded it, beside the text's arm.

Fig 4.11's code reading learns on 'arm-code' (9 states, 11 actions, 32 tilings at absolute
widths, hashed) with a batch of 10 runs; its study budget is set by this rate (issue target:
>= 20,000 agent-steps/s for the batch). The baseline, measured in the same run, is the text's
Fig 4.11 Q-learner on 'arm' (12 states, 8 actions, 64 tilings of 8 intervals). Also reports the
code's learner with the compiled loops switched off (table_kernels and the arm's step,
task_code._step_kernel: the numpy path, the same numbers bit for bit), the physics alone
(random actions, no learner) and the table's build time. Usage::

    scripts/ws-env.sh python bench/arm_code_speed.py [--runs 10] [--episodes 100] [--warmup 20]
        [--repeats 3]

Ends with one JSON line, like the other benchmarks.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from idrrl_learner.agents import QLearningAgent
from idrrl_learner.domains import make_vector_env
from idrrl_learner.experiments.registry import EXPERIMENTS, for_reading
from idrrl_learner.runner import train


def learner_rate(domain: str, q, runs: int, episodes: int, steps: int, *, warmup: int = 20,
                 repeats: int = 3) -> dict:
    """The learning rate in steady state: ``warmup`` episodes first (untimed: the first
    touches of a fresh 2^22-row table are page faults, a one-off cost), then ``repeats`` timed
    blocks of ``episodes``; the median block is reported, with the range (this machine's
    2-s measurements varied by +-20% from run to run)."""
    env = make_vector_env(domain, runs, max_episode_steps=steps)
    t0 = time.perf_counter()
    agent = QLearningAgent(env.spec, q, num_learners=runs, seed=0)
    build = time.perf_counter() - t0
    train(agent, env, warmup, seed=0)
    rates, total, lengths = [], 0, []
    for k in range(repeats):
        t0 = time.perf_counter()
        log = train(agent, env, episodes, seed=k + 1)
        secs = time.perf_counter() - t0
        rates.append(log.total_steps / secs)
        total += int(log.total_steps)
        lengths.append(float(log.lengths.mean()))
    return {'domain': domain, 'runs': runs, 'episodes': episodes, 'warmup': warmup,
            'repeats': repeats, 'agent_steps': total,
            'agent_steps_per_s': round(float(np.median(rates))),
            'agent_steps_per_s_range': [round(min(rates)), round(max(rates))],
            'mean_episode_s': round(float(np.mean(lengths)) * 0.01, 2),
            'table_build_s': round(build, 2)}


def physics_rate(domain: str, runs: int, steps: int) -> float:
    env = make_vector_env(domain, runs)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    n = env.spec.n_actions
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc = env.step(rng.integers(0, n, size=runs))
        ended = term | trunc
        if ended.any():
            env.reset_where(ended)
    return runs * steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=10)
    parser.add_argument('--episodes', type=int, default=100, help='episodes per timed block')
    parser.add_argument('--warmup', type=int, default=20, help='untimed episodes first')
    parser.add_argument('--repeats', type=int, default=3, help='timed blocks (median shown)')
    args = parser.parse_args()
    kw = {'warmup': args.warmup, 'repeats': args.repeats}
    code = for_reading(EXPERIMENTS['fig4.11'], 'code')
    text = EXPERIMENTS['fig4.11']
    from arm_sim import task_code
    from idrrl_learner import table_kernels
    compiled, step_kernel = table_kernels._compiled, task_code._step_kernel
    table_kernels._compiled = task_code._step_kernel = lambda: None
    try:
        numpy_path = learner_rate('arm-code', code.q, args.runs, args.episodes,
                                  code.max_episode_steps, **kw)
    finally:
        table_kernels._compiled, task_code._step_kernel = compiled, step_kernel
    result = {
        'code': learner_rate('arm-code', code.q, args.runs, args.episodes,
                             code.max_episode_steps, **kw),
        'code_numpy_path': numpy_path,
        'baseline_text': learner_rate('arm', text.q, args.runs, args.episodes,
                                      text.max_episode_steps, **kw),
        'physics_only_steps_per_s': {
            'arm-code': round(physics_rate('arm-code', args.runs, 3000)),
            'arm': round(physics_rate('arm', args.runs, 3000))},
        'target_agent_steps_per_s': 20_000,
    }
    c, b = result['code'], result['baseline_text']
    lo, hi = c['agent_steps_per_s_range']
    print(f"arm-code Q-learning, {c['runs']} runs: {c['agent_steps_per_s']:,} agent-steps/s "
          f"(median of {c['repeats']} blocks of {c['episodes']} episodes after {c['warmup']}; "
          f"range {lo:,}-{hi:,}; table built in {c['table_build_s']} s); without the compiled "
          f"loops (table and physics) "
          f"{numpy_path['agent_steps_per_s']:,}; text arm baseline: "
          f"{b['agent_steps_per_s']:,}; target 20,000")
    print(f"physics alone: arm-code {result['physics_only_steps_per_s']['arm-code']:,}, "
          f"arm {result['physics_only_steps_per_s']['arm']:,} steps/s")
    print(json.dumps(result))


if __name__ == '__main__':
    main()
