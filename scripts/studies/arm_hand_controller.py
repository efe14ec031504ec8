"""Is ball balancing solvable in our simulator? Hand-coded controllers over the 8 actions.

Investigation script for Fig 4.11 (issue 3, section 5); not part of the packages. It runs
fixed policies in :class:`arm_sim.env.ArmBalanceVectorEnv` and prints, per start ('left',
'middle', 'right', 'random'), how long the ball stays on the plate (at most 60 s):

* ``random``: uniform over the 8 actions (what an untrained learner does);
* ``dither``: an open-loop cycle (+a, -a, -a, +a, then -a, +a, +a, -a on one roll joint,
  interleaved with the same on one pitch joint) that keeps both plate angles level on average:
  no feedback at all, so the ball stays about where it started;
* ``lqr``: per plate axis the linearised chain ``p' = v, v' = g theta, theta' = omega,
  omega' = u`` with an LQR gain ``u = -K z``; each step the axis with the larger
  ``|u|`` gets ``sign(u) * a`` on one of its two joints; which of the two gets the
  push also steers their difference (a PD on it), which the ball does not see and which
  otherwise drifts until a joint hits its limit.

Usage::

    PYTHONPATH=src/idrrl_common:src/idrrl_learner:src/arm_sim .venv/bin/python \
        scripts/studies/arm_hand_controller.py
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
import scipy.linalg

from arm_sim.env import ArmBalanceVectorEnv
from arm_sim.physics import ArmParams

Policy = Callable[[np.ndarray, int], np.ndarray]
# LQR state weights for (p, v, theta, omega); control weight 1. Balances every start for 60 s
# (and so do the other moderate weightings tried: see the Fig 4.11 section of the report).
LQR_WEIGHTS = (100.0, 1.0, 1.0, 0.1)

# State layout (arm_sim.physics): q = 0..3 (joint_2_l, joint_3_u, joint_4_r, joint_5_b),
# w = 4..7, ball x, y = 8, 9, vx, vy = 10, 11. Roll = q1 + q3 moves x; pitch = q0 + q2 moves y.
_AXES = (
    # (ball position, ball velocity, the axis's two joints)
    (8, 10, (1, 3)),   # roll axis
    (9, 11, (0, 2)),   # pitch axis
)


def lqr_gain(g: float, q_diag: tuple[float, float, float, float], r: float) -> np.ndarray:
    """Continuous LQR gain K (4,) for z = (p, v, theta, omega), u = -K z."""
    a = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, g, 0.0], [0.0, 0.0, 0.0, 1.0],
                  [0.0, 0.0, 0.0, 0.0]])
    b = np.array([[0.0], [0.0], [0.0], [1.0]])
    p = scipy.linalg.solve_continuous_are(a, b, np.diag(q_diag), np.array([[r]]))
    return (b.T @ p / r)[0]


def random_policy(rng: np.random.Generator) -> Policy:
    def act(s: np.ndarray, t: int) -> np.ndarray:
        return rng.integers(0, 8, size=s.shape[0])
    return act


def dither_policy() -> Policy:
    # joint_3_u (roll) +a, -a, -a, +a returns the joint to the same angle and speed but tilts
    # the plate one way on average during the pattern; following it with -a, +a, +a, -a
    # cancels that mean tilt. The same on joint_2_l (pitch) in between.
    roll = [2, 3, 3, 2, 3, 2, 2, 3]
    pitch = [0, 1, 1, 0, 1, 0, 0, 1]
    cycle = np.array(roll[:4] + pitch[:4] + roll[4:] + pitch[4:])

    def act(s: np.ndarray, t: int) -> np.ndarray:
        return np.full(s.shape[0], cycle[t % len(cycle)])
    return act


def lqr_policy(params: ArmParams, q_diag: tuple[float, float, float, float],
               r: float) -> Policy:
    k = lqr_gain(params.gravity_m_s2, q_diag, r)

    def act(s: np.ndarray, t: int) -> np.ndarray:
        n = s.shape[0]
        u = np.zeros((n, 2))
        for i, (p, v, (j1, j2)) in enumerate(_AXES):
            theta = s[:, j1] + s[:, j2]
            omega = s[:, 4 + j1] + s[:, 4 + j2]
            u[:, i] = -(k[0] * s[:, p] + k[1] * s[:, v] + k[2] * theta + k[3] * omega)
        axis = np.argmax(np.abs(u), axis=1)
        ui = u[np.arange(n), axis]
        sign = np.where(ui >= 0.0, 1.0, -1.0)
        joints = np.array([_AXES[0][2], _AXES[1][2]])[axis]  # (n, 2)
        rows = np.arange(n)
        # The plate sees only the sum of an axis's two joints; their difference is invisible
        # to the ball and drifts unless held: a PD on it picks which joint to push.
        diff = s[rows, joints[:, 0]] - s[rows, joints[:, 1]]
        diff_rate = s[rows, 4 + joints[:, 0]] - s[rows, 4 + joints[:, 1]]
        wanted = -(diff + 2.0 * diff_rate)  # desired sign of the difference's acceleration
        use_second = sign * wanted < 0.0
        joint = np.where(use_second, joints[:, 1], joints[:, 0])
        # Action 2k is +a on used joint k, 2k + 1 is -a.
        return 2 * joint + (sign < 0.0).astype(np.int64)
    return act


def balance_times(policy: Policy, ball_start: str, n: int, seed: int,
                  params: ArmParams, steps: int = 6000) -> np.ndarray:
    """Seconds on the plate (at most steps * dt) for n episodes of ``policy``."""
    env = ArmBalanceVectorEnv(n, params=params, ball_start=ball_start, max_episode_steps=steps)
    s = env.reset(seed=seed)
    alive = np.ones(n, dtype=bool)
    length = np.zeros(n, dtype=np.int64)
    for t in range(steps):
        acts = policy(s, t)
        # Ended copies keep being stepped with their final state frozen (not reset).
        s2, _, term, trunc = env.step(acts)
        length += alive
        alive &= ~term
        s = s2
        if term.any() or trunc.any():
            env.reset_where(term | trunc)
            s = np.where(alive[:, None], s2, s)
        if not alive.any():
            break
    return length * params.dt_s


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--episodes', type=int, default=20)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    params = ArmParams()
    policies: dict[str, Policy] = {
        'random': random_policy(np.random.default_rng(args.seed)),
        'dither': dither_policy(),
        'lqr': lqr_policy(params, LQR_WEIGHTS, 1.0),
    }
    print(f'LQR gain K = {np.round(lqr_gain(params.gravity_m_s2, LQR_WEIGHTS, 1.0), 3)}')
    print('balance time (s), mean / min / max over', args.episodes, 'episodes, limit 60 s')
    for name, pol in policies.items():
        for start in ('left', 'middle', 'right', 'random'):
            secs = balance_times(pol, start, args.episodes, args.seed, params)
            print(f'  {name:7s} {start:7s} {secs.mean():6.2f} / {secs.min():6.2f} / '
                  f'{secs.max():6.2f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
