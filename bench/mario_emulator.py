"""Mario emulator speed: steps per second of one worker and of a vector of 2 workers.

The Mario domain (docs/mario.md) runs each NES emulator in a worker process under
``.venv-mario`` (Python 3.13) and steps it over a pipe. Measured here, with random super
actions and episodes restarted as they end (stages 1-1 to 1-4, random start modes):

* ``raw_frames_per_s``: the emulator alone, in the worker's interpreter, no pipe (one frame per
  ``step``, the gym-super-mario-bros env as a user of it would step it);
* ``one_worker``: :class:`MarioVectorEnv` of 1 worker, ``frame_skip`` 1 (a step is a frame:
  the pipe's cost per frame) and 2 (the domain's default), in env steps/s and emulator frames/s;
* ``two_workers``: a vector of 2 workers, frame_skip 2: env steps/s summed over both copies,
  and per copy (on 2 free cores the sum is about twice one worker's).

Variants are measured in interleaved rounds and the medians reported, so that load from other
processes affects each alike. Worker start-up (about 0.5 s per stage built) is outside the
timed region. Prints one JSON line at the end; ``--quick`` shortens the measurement. Without
``.venv-mario`` (``make mario-setup``) it prints ``{"skipped": "<what is missing>"}``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import time

import numpy as np

from idrrl_learner.domains.mario import MarioVectorEnv, emulator_missing, find_worker_python

_RAW = r'''
import sys, time
from gym_super_mario_bros import SuperMarioBrosEnv
import numpy as np
n = int(sys.argv[1])
env = SuperMarioBrosEnv(target=(1, 1))
env.reset()
buttons = np.random.default_rng(0).choice([0x80, 0x81, 0x82, 0x83, 0x40, 0x01], size=n)
t0 = time.perf_counter()
for b in buttons:
    _, _, term, trunc, _ = env.step(int(b))
    if term or trunc:
        env.reset()
print(n / (time.perf_counter() - t0))
'''


def raw_frames_per_s(python: str, frames: int) -> float:
    out = subprocess.run([python, '-I', '-c', _RAW, str(frames)], capture_output=True, text=True,
                         check=True, timeout=600)
    return float(out.stdout.strip().splitlines()[-1])


def env_steps_per_s(env: MarioVectorEnv, steps: int, rng: np.random.Generator) -> float:
    """Env steps per second summed over the copies."""
    env.reset(seed=int(rng.integers(1 << 31)))
    acts = rng.integers(env.spec.n_actions, size=(steps, env.num_envs))
    t0 = time.perf_counter()
    for k in range(steps):
        _, _, term, trunc = env.step(acts[k])
        done = term | trunc
        if done.any():
            env.reset_where(done)
    return steps * env.num_envs / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true')
    args = p.parse_args()
    missing = emulator_missing()
    if missing is not None:
        print(json.dumps({'bench': 'mario_emulator', 'skipped': missing}))
        return
    python = str(find_worker_python())
    rounds, steps = (2, 150) if args.quick else (5, 600)
    rng = np.random.default_rng(0)
    results: dict[str, list[float]] = {'raw': [], 'one_fs1': [], 'one_fs2': [], 'two_fs2': []}
    envs = {
        'one_fs1': MarioVectorEnv(1, frame_skip=1, max_episode_steps=1000),
        'one_fs2': MarioVectorEnv(1, frame_skip=2, max_episode_steps=500),
        'two_fs2': MarioVectorEnv(2, frame_skip=2, max_episode_steps=500),
    }
    try:
        for env in envs.values():  # build every stage's emulator before timing
            for seed in range(6):
                env.reset(seed=seed)
        for _ in range(rounds):
            results['raw'].append(raw_frames_per_s(python, steps * 2))
            for name, env in envs.items():
                results[name].append(env_steps_per_s(env, steps, rng))
    finally:
        for env in envs.values():
            env.close()
    med = {k: statistics.median(v) for k, v in results.items()}
    out = {
        'bench': 'mario_emulator',
        'quick': args.quick,
        'rounds': rounds,
        'steps_per_round': steps,
        'raw_frames_per_s': round(med['raw'], 1),
        'one_worker': {
            'frame_skip_1_steps_per_s': round(med['one_fs1'], 1),
            'frame_skip_2_steps_per_s': round(med['one_fs2'], 1),
            'frame_skip_2_frames_per_s': round(2 * med['one_fs2'], 1),
        },
        'two_workers': {
            'frame_skip_2_steps_per_s': round(med['two_fs2'], 1),
            'frame_skip_2_steps_per_s_per_copy': round(med['two_fs2'] / 2, 1),
            'speedup_over_one_worker': round(med['two_fs2'] / med['one_fs2'], 2),
        },
        'pipe_overhead_per_frame_us': round(1e6 / med['one_fs1'] - 1e6 / med['raw'], 1),
    }
    print(json.dumps(out))


if __name__ == '__main__':
    main()
