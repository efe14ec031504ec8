"""The arm's personal preference, in process (docs/reproduction.md, "Personal preference").

Fast, fixed-seed checks of the findings of :mod:`idrrl_learner.experiments.region`:

* the time in the strip y < -0.05 m depends on what the learner does: constant actions that
  tilt the plate away from the strip keep the ball there 7x less than those that tilt it
  towards the strip, so a learner that cannot yet balance can still respect the preference;
* IDRRL given r + w H(s') with the ideal H of the preference (-1 in the strip) spends a much
  smaller share of its time on the plate in the strip than the same learners without it,
  with the same seeds, while the ball stays on the plate as long.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip('arm_sim.env')

from idrrl_learner.experiments.region import reference, run_batch

STEPS = 300


def test_what_the_plate_tilt_does_to_the_time_in_the_strip() -> None:
    ref = reference(STEPS, episodes=100)
    shares = {name: r['share'] for name, r in ref.items()}
    # +joint_2_l / +joint_4_r pitch the plate one way, -joint_2_l / -joint_4_r the other.
    away, towards = min(shares.values()), max(shares.values())
    assert away < 0.06 and towards > 0.25, shares
    assert shares['random'] > 2 * away, shares


def test_idrrl_keeps_the_ball_out_of_the_annotated_strip() -> None:
    runs, episodes, seed = 10, 300, 0
    half = episodes // 2
    out = {}
    for weight in (0.0, 5.0):
        inside, total = run_batch('idrrl', weight, runs, episodes, STEPS, seed, d=2)
        out[weight] = (inside[:, half:].sum() / total[:, half:].sum(),
                       total[:, half:].mean())
    (share0, plate0), (share5, plate5) = out[0.0], out[5.0]
    # Measured (seed 0, 10 learners, episodes 150-299): share 0.088 -> 0.052 (0.60x), time on
    # the plate 1.76 -> 1.72 s. Shaping that did nothing or pushed the wrong way (Q-learning
    # does: docs/reproduction.md) gives a ratio near or above 1.
    assert share5 < 0.8 * share0, out
    assert plate5 > 0.9 * plate0, out
    assert np.isfinite([share0, share5]).all()


def test_the_potential_integration_runs_and_is_not_the_shaping() -> None:
    a = run_batch('q', 5.0, 4, 6, 100, 0, d=2, integration='shaping')
    b = run_batch('q', 5.0, 4, 6, 100, 0, d=2, integration='potential')
    none = run_batch('q', 0.0, 4, 6, 100, 0, d=2)
    assert a[1].sum() > 0 and b[1].sum() > 0
    # the same seeds: a different learned-from reward changes what the learners do
    assert not np.array_equal(a[0], b[0]) or not np.array_equal(a[1], b[1])
    assert not np.array_equal(b[1], none[1]) or not np.array_equal(b[0], none[0])
    with pytest.raises(ValueError, match='integration'):
        run_batch('q', 5.0, 2, 1, 10, 0, d=2, integration='direct_q')
