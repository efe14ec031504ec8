"""Swimmer physics cost: one batched control step, numpy reference vs compiled numba kernel.

For B = 20 copies of the 3- and 6-link swimmer (8 explicit-Euler sub-steps of the n + 2
equations per control step) it times ``control_step`` alone and the whole vector-env step of
'swimmer<n>-code' (physics plus observation and reward), each with ``physics='numpy'`` and
``physics='numba'``, after a warm-up (the kernel's compilation, or its load from numba's cache,
is outside the timed region). The variants are measured in interleaved rounds and the medians
reported, so that load from other processes affects each alike. Takes ~5 s (``--quick``
~2 s). Prints one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from idrrl_learner.domains import make_vector_env
from idrrl_learner.domains.swimmer import _Consts, control_step

PHYSICS = ('numpy', 'numba')


def _time_control_step(n: int, b: int, physics: str, steps: int, env) -> float:
    """Microseconds per batched control step, from a moving state of ``env``."""
    p = env.params
    consts = _Consts(p)
    st = env._b
    pos0, v0, theta, omega = (x.copy() for x in (st.pos0, st.v0, st.theta, st.omega))
    tau = st._table[np.arange(steps * b).reshape(steps, b) % len(st._table)]
    t0 = time.perf_counter()
    for k in range(steps):
        control_step(consts, p, pos0, v0, theta, omega, tau[k], physics=physics)
    return (time.perf_counter() - t0) / steps * 1e6


def _time_env_step(env, steps: int, rng: np.random.Generator) -> float:
    acts = rng.integers(env.spec.n_actions, size=(steps, env.num_envs))
    t0 = time.perf_counter()
    for a in acts:
        _, _, _, trunc = env.step(a)
        if trunc.any():
            env.reset_where(trunc)
    return (time.perf_counter() - t0) / steps * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true')
    p.add_argument('--rounds', type=int, default=5)
    p.add_argument('--steps', type=int, default=100, help='control steps per round and variant')
    p.add_argument('--num-envs', type=int, default=20)
    args = p.parse_args()
    rounds, steps = (3, 40) if args.quick else (args.rounds, args.steps)
    b = args.num_envs
    rng = np.random.default_rng(0)
    out: dict[str, object] = {'benchmark': 'swimmer_step', 'quick': args.quick, 'num_envs': b,
                              'substeps': 8, 'rounds': rounds, 'steps': steps, 'unit': 'us'}
    for n in (3, 6):
        envs = {ph: make_vector_env(f'swimmer{n}-code', b, physics=ph) for ph in PHYSICS}
        for env in envs.values():
            env.reset(seed=n)
            _time_env_step(env, 20, rng)          # warm-up: compile or load the kernel, move
        ctrl = {ph: [] for ph in PHYSICS}
        full = {ph: [] for ph in PHYSICS}
        for _ in range(rounds):
            for ph in PHYSICS:
                ctrl[ph].append(_time_control_step(n, b, ph, steps, envs[ph]))
                full[ph].append(_time_env_step(envs[ph], steps, rng))
        med = {k: {ph: float(np.median(v[ph])) for ph in PHYSICS}
               for k, v in (('control_step', ctrl), ('env_step', full))}
        for kind, m in med.items():
            out[f'n{n}_{kind}_numpy_us'] = round(m['numpy'], 1)
            out[f'n{n}_{kind}_numba_us'] = round(m['numba'], 1)
            out[f'n{n}_{kind}_speedup'] = round(m['numpy'] / m['numba'], 1)
            print(f'n={n} B={b} {kind}: numpy {m["numpy"]:.0f} us, numba {m["numba"]:.1f} us, '
                  f'x{m["numpy"] / m["numba"]:.1f}')
    print(json.dumps(out))


if __name__ == '__main__':
    main()
