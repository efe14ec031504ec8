"""The named experiments: each a set of conditions run with many seeded learners.

Each experiment reproduces one figure of the thesis; ``claims`` turn the measured
per-run metrics into statements beside the thesis's own words (see ``report.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from idrrl_learner.config import QLearningConfig, TileCodingConfig


@dataclass(frozen=True)
class Condition:
    """One learning curve: an algorithm with its reducer and demonstrations."""

    label: str
    algo: str                    # 'q', 'drrl' or 'idrrl'
    reducer: str = 'pca'
    d: int = 0                   # DRRL's fixed dimension
    demos: str = 'good'          # demonstration quality: good, bad, random
    n_demo_states: int = 10000
    # IDRRLConfig fields this condition sets differently from the run's, e.g. (('r_max', 0.0),)
    idrrl_overrides: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class Claim:
    """A thesis claim checked on metrics: ``kind`` compares conditions ``a`` and ``b``.

    Kinds: ``faster`` (a's area under the curve is greater than b's, p < 0.05),
    ``same_final`` (final performance not significantly different, or within ``tol``),
    ``worse_final`` (a's final performance significantly below b's),
    ``no_difference`` (area under the curve not significantly different),
    ``slower`` (a's area under the curve below b's; 'slightly' allows p >= 0.05).
    """

    text: str
    kind: str
    a: str
    b: str
    tol: float = 0.0


@dataclass(frozen=True)
class Experiment:
    name: str
    figure: str
    title: str
    domain: str
    conditions: tuple[Condition, ...]
    claims: tuple[Claim, ...]
    episodes: int
    runs: int
    quick_episodes: int
    quick_runs: int
    max_episode_steps: int = 1000
    q: QLearningConfig = field(default_factory=QLearningConfig)
    # The thesis's own numbers for this figure, (what, value) pairs copied into summary.json.
    thesis: tuple[tuple[str, Any], ...] = ()


_Q = Condition('Q-learning', 'q')
_MC_Q = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                        tiles=TileCodingConfig(n_tilings=16, intervals=10))

EXPERIMENTS: dict[str, Experiment] = {}


def _register(exp: Experiment) -> Experiment:
    EXPERIMENTS[exp.name] = exp
    return exp


_register(Experiment(
    name='fig4.4', figure='Fig 4.4', domain='mc3d',
    title='MC3D: DRRL in fixed d-dimensional PCA projections vs Q-learning (good demos)',
    conditions=(_Q, Condition('DRRL d=1', 'drrl', d=1), Condition('DRRL d=2', 'drrl', d=2),
                Condition('DRRL d=3', 'drrl', d=3)),
    claims=(
        Claim('DRRL in a 2-dim manifold converges faster than Q-learning', 'faster',
              'DRRL d=2', 'Q-learning'),
        Claim('DRRL in a 3-dim manifold converges faster than Q-learning', 'faster',
              'DRRL d=3', 'Q-learning'),
        Claim('DRRL d=2 reaches the same final performance as Q-learning', 'same_final',
              'DRRL d=2', 'Q-learning', tol=10.0),
        Claim('DRRL d=1 converges to a poorer policy than Q-learning', 'worse_final',
              'DRRL d=1', 'Q-learning'),
        Claim('DRRL d=1 converges to a poorer policy than DRRL d=3', 'worse_final',
              'DRRL d=1', 'DRRL d=3'),
    ),
    episodes=1000, runs=20, quick_episodes=150, quick_runs=4, q=_MC_Q))

_register(Experiment(
    name='fig4.5', figure='Fig 4.5', domain='mc3d',
    title='MC3D: IDRRL (PCA) with good, bad and random demonstrations vs Q-learning',
    conditions=(_Q, Condition('IDRRL good', 'idrrl', demos='good'),
                Condition('IDRRL bad', 'idrrl', demos='bad'),
                Condition('IDRRL random', 'idrrl', demos='random')),
    claims=(
        Claim('IDRRL converges faster than Q-learning', 'faster', 'IDRRL good', 'Q-learning'),
        Claim('IDRRL reaches the same final performance as Q-learning', 'same_final',
              'IDRRL good', 'Q-learning', tol=10.0),
        Claim('no significant difference between good and bad demonstrations',
              'no_difference', 'IDRRL good', 'IDRRL bad'),
        Claim('no significant difference between good and random demonstrations',
              'no_difference', 'IDRRL good', 'IDRRL random'),
    ),
    episodes=1000, runs=20, quick_episodes=150, quick_runs=4, q=_MC_Q))

_register(Experiment(
    name='fig4.6', figure='Fig 4.6', domain='mc3d',
    title='MC3D: IDRRL with 1,000 / 10,000 / 25,000 random demonstration states',
    conditions=(Condition('1,000 states', 'idrrl', demos='random', n_demo_states=1000),
                Condition('10,000 states', 'idrrl', demos='random', n_demo_states=10000),
                Condition('25,000 states', 'idrrl', demos='random', n_demo_states=25000)),
    claims=(
        Claim('no significant difference between 10,000 and 25,000 states', 'no_difference',
              '10,000 states', '25,000 states'),
        Claim('1,000 states converge slightly slower than 10,000', 'slower',
              '1,000 states', '10,000 states'),
    ),
    episodes=1000, runs=20, quick_episodes=150, quick_runs=4, q=_MC_Q))

_register(Experiment(
    name='fig4.7', figure='Fig 4.7', domain='mc4d',
    title='MC4D: IDRRL (PCA, random demos) vs Q-learning',
    conditions=(_Q, Condition('IDRRL', 'idrrl', demos='random')),
    claims=(Claim('IDRRL converges much faster than Q-learning in MC4D', 'faster', 'IDRRL',
                  'Q-learning'),),
    episodes=1000, runs=20, quick_episodes=100, quick_runs=4,
    q=QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                      tiles=TileCodingConfig(n_tilings=16, intervals=10, memory_size=2**19,
                                             weight_dtype='float32'))))

_register(Experiment(
    name='main', figure='Fig 4.5 (quick)', domain='mc3d',
    title='MC3D: IDRRL (PCA, random demos) vs Q-learning — the quick main job',
    conditions=(_Q, Condition('IDRRL', 'idrrl', demos='random')),
    claims=(Claim('IDRRL converges faster than Q-learning', 'faster', 'IDRRL', 'Q-learning'),),
    episodes=500, runs=10, quick_episodes=200, quick_runs=6, q=_MC_Q))

_register(Experiment(
    name='ablation-rmax', figure='Sec 4.3.3 ablation', domain='mc3d',
    title='MC3D: IDRRL with and without the R_max optimism of Sec 4.3.3 (random demos)',
    conditions=(_Q, Condition('IDRRL, R_max = 100 (thesis)', 'idrrl', demos='random'),
                Condition('IDRRL, no R_max', 'idrrl', demos='random',
                          idrrl_overrides=(('r_max', 0.0),)),
                Condition('DRRL d=2', 'drrl', d=2, demos='random')),
    claims=(
        Claim('IDRRL with R_max converges faster than Q-learning', 'faster',
              'IDRRL, R_max = 100 (thesis)', 'Q-learning'),
        Claim('IDRRL without R_max converges faster than IDRRL with it (ours, not the '
              "thesis's)", 'faster', 'IDRRL, no R_max', 'IDRRL, R_max = 100 (thesis)'),
    ),
    episodes=1000, runs=20, quick_episodes=150, quick_runs=4, q=_MC_Q))

# Ball balancing (Sec 4.2.1.3): "64 tiles and a 8^n tiling" = 64 tilings of 8 intervals per
# state variable. 8^12 tiles per tiling cannot be stored, so every level with more than 2^18 / 64
# tiles per tiling (d >= 4 here) is hashed into 2^18 rows of 8 float32 weights (8 MiB per level
# and learner: IDRRL's 12 levels take ~75 MiB per run, Q-learning's one 8 MiB).
_ARM_Q = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                         tiles=TileCodingConfig(n_tilings=64, intervals=8, memory_size=2**18,
                                                weight_dtype='float32'))

_register(Experiment(
    name='fig4.11', figure='Fig 4.11', domain='arm',
    title='Ball balancing on the arm: IDRRL (PCA, learned Q-learning demos) vs Q-learning',
    conditions=(_Q, Condition('IDRRL', 'idrrl', demos='learned')),
    claims=(
        # Return = steps on the plate, minus 1000 on a fall: a greater mean return is a longer
        # mean balance time (plus fewer falls).
        Claim('IDRRL balances the ball longer than Q-learning (mean return over all '
              'episodes)', 'faster', 'IDRRL', 'Q-learning'),
        Claim('Q-learning ends with a worse policy than IDRRL (mean return, last 10% of '
              'episodes)', 'worse_final', 'Q-learning', 'IDRRL'),
    ),
    episodes=4000, runs=10, quick_episodes=3, quick_runs=2, max_episode_steps=6000, q=_ARM_Q,
    thesis=(('IDRRL', 'balances the ball for the full 60 s (quickly converged to the optimum)'),
            ('Q-learning', 'improved, but never balanced the ball longer than ~8 s'))))
