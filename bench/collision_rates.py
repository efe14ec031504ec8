"""Hash-table collision rates at the author's resolutions, for the tables the code reading uses.

The author's code keeps tiles in a map, so no two tiles ever share a weight. The code reading
here hashes a level into ``memory_size`` rows when its tiles do not fit; this measures, for
each hashed Chapter 4 domain, the share of the distinct tiles a learning Q-learner visits in
its first episodes that share a row with another tile, at several table sizes (the code
reading's own size marked), beside the dense table the tiles would need. Usage::

    scripts/ws-env.sh python bench/collision_rates.py [--episodes 20]

Ends with one JSON line, like the other benchmarks.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from idrrl_learner.agents import QLearningAgent
from idrrl_learner.domains import make_vector_env
from idrrl_learner.experiments.collisions import CollisionProbe
from idrrl_learner.experiments.registry import _ARM_CODE, _MC4D_CODE, _SWIM6_CODE
from idrrl_learner.runner import train


def measure(domain: str, q, episodes: int, steps: int, sizes: list[int]) -> dict:
    env = make_vector_env(domain, 1, max_episode_steps=steps)
    agent = QLearningAgent(env.spec, q, 1, 0)
    probe = CollisionProbe(agent, stride=1, cap=episodes * steps)
    t0 = time.perf_counter()
    train(agent, env, episodes, seed=0, observer=probe.observe)
    states = probe._buf[0, :probe._count]
    out = {'domain': domain, 'episodes': episodes, 'states': int(probe._count),
           'train_s': round(time.perf_counter() - t0, 1), 'sizes': {}}
    from idrrl_learner.tilecoding import TileCoder, collision_rate
    for rows in sizes:
        tiles = dataclasses.replace(q.tiles, memory_size=rows)
        coder = TileCoder(np.asarray(env.spec.state_low), np.asarray(env.spec.state_high), tiles)
        rate, distinct = collision_rate(coder, states)
        out['sizes'][rows] = {'rate': rate, 'distinct_tiles': distinct,
                              'mib_per_learner': rows * env.spec.n_actions * 4 / 2**20}
    side = q.tiles.intervals + 1
    # Absolute widths tile an unbounded space: no dense table exists.
    out['dense_rows'] = (float('inf') if q.tiles.widths
                         else side ** env.spec.n_states * q.tiles.n_tilings)
    out['code_reading_rows'] = q.tiles.memory_size
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--episodes', type=int, default=20)
    args = p.parse_args()
    results = []
    # The arm's episodes last ~1 s (~120 states): 25x the episodes for a comparable sample.
    for code, episodes in ((_MC4D_CODE, args.episodes), (_SWIM6_CODE, args.episodes),
                           (_ARM_CODE, 25 * args.episodes)):
        r = measure(code.domain, code.q, episodes, code.max_episode_steps,
                    [2**20, 2**22, 2**24, 2**26])
        results.append(r)
        print(f"{r['domain']}: {r['states']} visited states, dense table "
              f"{r['dense_rows']:.3g} rows; code reading: {r['code_reading_rows']} rows")
        if r['dense_rows'] == float('inf'):
            r['dense_rows'] = None  # JSON has no infinity
        for rows, v in r['sizes'].items():
            mark = ' (code reading)' if rows == r['code_reading_rows'] else ''
            print(f'  {rows:>10d} rows ({v["mib_per_learner"]:7.0f} MiB/learner): '
                  f'{100 * v["rate"]:6.2f}% of {v["distinct_tiles"]} tiles share a row{mark}')
    print(json.dumps({'bench': 'collision_rates', 'results': results}))


if __name__ == '__main__':
    main()
