"""The named experiments: each a set of conditions run with many seeded learners.

Each experiment reproduces one figure of the thesis; ``claims`` turn the measured
per-run metrics into statements beside the thesis's own words (see ``report.py``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from idrrl_learner.config import QLearningConfig, TileCodingConfig
from idrrl_learner.config import for_reading as cfg_for_reading
from idrrl_learner.errors import ConfigError


@dataclass(frozen=True)
class Condition:
    """One learning curve: an algorithm with its reducer and demonstrations."""

    label: str
    algo: str                    # 'q', 'drrl', 'idrrl', or 'sb3-dqn' (a peer: sb3_baseline.py)
    reducer: str = 'pca'
    d: int = 0                   # DRRL's fixed dimension
    demos: str = 'good'          # demonstration quality: good, bad, random
    n_demo_states: int = 10000
    # IDRRLConfig fields this condition sets differently from the run's, e.g. (('r_max', 0.0),)
    idrrl_overrides: tuple[tuple[str, Any], ...] = ()
    # QLearningConfig fields this condition's learners set differently from the experiment's
    # (its demonstrations keep the experiment's), e.g. (('operator', 'al'),): for ablations
    # of the learning rule itself.
    q_overrides: tuple[tuple[str, Any], ...] = ()
    # Simulation steps per decision of the learner (control_period.py; beyond the thesis: 1).
    control_period: int = 1
    # The learner adds its own estimates of the joint speeds to the code arm's state
    # (speed_estimates.py; beyond the thesis). Its tiling then needs widths for 14 variables.
    speed_estimates: bool = False


@dataclass(frozen=True)
class Claim:
    """A thesis claim checked on metrics: ``kind`` compares conditions ``a`` and ``b``.

    Kinds: ``faster`` (a's area under the curve is greater than b's, p < 0.05),
    ``same_final`` (final performance not significantly different, or within ``tol``),
    ``worse_final`` (a's final performance significantly below b's),
    ``no_difference`` (area under the curve not significantly different),
    ``slower`` (a's area under the curve below b's; 'slightly' allows p >= 0.05),
    ``fewer_states`` (a visited significantly fewer distinct full-space tiles than b, p < 0.05;
    needs ``Experiment.count_states``).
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
    # Count the distinct tiles each run visits (Fig 4.9; experiments/visits.py): adds the
    # 'states' metrics, visits.npz and states.png.
    count_states: bool = False
    # Keyword arguments of the domain's environments (learners and demonstrations alike), as
    # (name, value) pairs. For 'arm', ('params', ((field, value), ...)) builds an
    # arm_sim.physics.ArmParams (demos.domain_kwargs), so this module need not import arm_sim.
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    # 'text' (the thesis's text, the registered default) or 'code' (as the author coded it:
    # see CodeReading and for_reading).
    reading: str = 'text'
    # How this figure runs in the code reading; None: it has no code reading here.
    code: CodeReading | None = None
    # Arm experiments: episodes between greedy evaluations from a fixed start set (0: none).
    eval_every: int = 0


@dataclass(frozen=True)
class CodeReading:
    """A figure as the thesis author's code (GitHub curranw/Core) runs it.

    The learners get the 'code' bundles of IDRRLConfig / DRRLConfig / QLearningConfig
    (config.for_reading); this holds what is the domain's: its '-code' variant, the
    Q-learning tiling, the episode length and budget, and per-figure IDRRL settings.
    """

    domain: str
    q: QLearningConfig
    max_episode_steps: int
    episodes: int
    runs: int = 20
    # IDRRLConfig fields the figure sets differently from the code bundle (e.g. MC4D's 20
    # intervals for the lower levels).
    idrrl: tuple[tuple[str, Any], ...] = ()
    # Demonstration qualities renamed for the code's rules (e.g. good -> good-code).
    demos: tuple[tuple[str, str], ...] = ()
    note: str = ''
    # Demonstration states per set where the code collects another number (0: the figure's).
    n_demo_states: int = 0
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    eval_every: int = 0
    # Replacements in the figure's title where the code's domain differs (e.g. the state and
    # action counts of the swimmers): ((old, new), ...).
    title_edits: tuple[tuple[str, str], ...] = ()


def for_reading(exp: Experiment, reading: str) -> Experiment:
    """``exp`` in ``reading``: itself for 'text'; its code reading for 'code'."""
    if reading == 'text':
        return exp
    if reading != 'code':
        msg = f"reading = {reading!r} is invalid: expected 'text' or 'code'"
        raise ConfigError(msg)
    if exp.reading == 'code':  # registered in the code reading already (a cross term)
        return exp
    if exp.code is None:
        msg = f'experiment {exp.name!r} has no code reading here'
        raise ConfigError(msg)
    c = exp.code
    renames = dict(c.demos)
    title = exp.title
    for old, new in c.title_edits:
        title = title.replace(old, new)
    conditions = tuple(
        dataclasses.replace(cond, demos=renames.get(cond.demos, cond.demos),
                            idrrl_overrides=(*c.idrrl, *cond.idrrl_overrides),
                            n_demo_states=c.n_demo_states or cond.n_demo_states)
        for cond in exp.conditions)
    return dataclasses.replace(exp, name=exp.name, domain=c.domain, q=c.q,
                               max_episode_steps=c.max_episode_steps, episodes=c.episodes,
                               runs=c.runs, conditions=conditions, reading='code',
                               eval_every=c.eval_every or exp.eval_every,
                               env_kwargs=c.env_kwargs if c.domain != exp.domain
                               else exp.env_kwargs,
                               title=title + ' [code reading]')


def _code_q(n_tilings: int, intervals: int, **tiles: Any) -> QLearningConfig:
    """The author's Q-learning (alpha 0.1, gamma 0.99, epsilon 0.1, U[0, 1/32] initial
    tiles, bootstrapping through terminals) on a tiling of ``intervals`` over the box."""
    return cfg_for_reading(QLearningConfig, 'code', alpha=0.1, gamma=0.99, epsilon=0.1,
                           tiles=TileCodingConfig(n_tilings=n_tilings, intervals=intervals,
                                                  **tiles))


# Mountain Car 3D in the author's code (AAAI2015.cpp): 32 tilings of widths 0.45 (position)
# and 0.035 (velocity) = 4 intervals over the box; 2,000-step episodes; 5,000 episodes there.
# 400 episodes here: IDRRL reaches d = 4 after at least 315 under the code's switching rule.
_MC3D_CODE = CodeReading(
    domain='mc3d-code', q=_code_q(32, 4), max_episode_steps=2000, episodes=400,
    demos=(('good', 'good-code'),),
    note='mc3d-code; 32 tilings x 4 intervals; 2,000-step episodes; 400 of the code\'s 5,000 '
         'episodes')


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

# A peer the field knows (issue 15): Stable-Baselines3's DQN with RL Zoo's tuned MountainCar
# settings (experiments/sb3_baseline.py), through the Gymnasium interface, beside the quick
# main job's two learners on MC3D. The same episode budget for all three; DQN's cost per episode
# is far higher (the summary's seconds say how much).
_register(Experiment(
    name='baseline-sb3', figure='Beyond the thesis: SB3 DQN', domain='mc3d',
    title='MC3D: IDRRL (PCA, random demos) and Q-learning vs Stable-Baselines3 DQN '
          '(RL Zoo MountainCar settings)',
    conditions=(_Q, Condition('IDRRL', 'idrrl', demos='random'),
                Condition('SB3 DQN', 'sb3-dqn')),
    claims=(Claim('IDRRL converges faster than a tuned DQN', 'faster', 'IDRRL', 'SB3 DQN'),
            Claim('Q-learning converges faster than a tuned DQN', 'faster', 'Q-learning',
                  'SB3 DQN')),
    episodes=300, runs=10, quick_episodes=3, quick_runs=2, max_episode_steps=1000, q=_MC_Q))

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

# Fig 4.11 with the two IDRRL settings our investigation found to matter (docs/reproduction.md,
# "Ball balancing"). Rewards here are +1 per step, so each update raises the value of the
# action just taken: with epsilon = 0.1 the greedy action survives ~99% of updates and the
# thesis's 90% test passes after every episode (d = 12 after 11 episodes). A guard of 200
# episodes per dimension lets each level learn first. The R_max optimism is off: on the arm it
# only adds r_max * (d - 1) to every action alike, biasing the TD targets without changing any
# greedy choice. Everything else (tiles, alpha, gamma, epsilon, physics) is the thesis's.
_register(Experiment(
    name='fig4.11-tuned', figure='Fig 4.11 (tuned)', domain='arm',
    title='Ball balancing: IDRRL with >= 200 episodes per dimension and no R_max vs Q-learning',
    conditions=(_Q, Condition('IDRRL, 200 episodes per d, no R_max', 'idrrl', demos='learned',
                              idrrl_overrides=(('min_episodes_per_dim', 200),
                                               ('r_max', 0.0)))),
    claims=(
        Claim('IDRRL balances the ball longer than Q-learning (mean return over all '
              'episodes)', 'faster', 'IDRRL, 200 episodes per d, no R_max', 'Q-learning'),
        Claim('Q-learning ends with a worse policy than IDRRL (mean return, last 10% of '
              'episodes)', 'worse_final', 'Q-learning', 'IDRRL, 200 episodes per d, no R_max'),
    ),
    episodes=2000, runs=5, quick_episodes=3, quick_runs=2, max_episode_steps=6000, q=_ARM_Q,
    thesis=(('IDRRL', 'balances the ball for the full 60 s (quickly converged to the optimum)'),
            ('Q-learning', 'improved, but never balanced the ball longer than ~8 s'))))

# Fig 4.11 with the thesis's action printed as "0.5 theta/s^2" read as 0.5 deg/s^2 (0.008727
# rad/s^2) instead of rad/s^2: the arm moves 57x more slowly, and uniformly random actions keep
# the ball on for 5.8 s (docs/reproduction.md, "Ball balancing"), close to the thesis's
# "Q-learning never above ~8 s". IDRRL keeps fig4.11-tuned's guard and no R_max, with a
# shorter guard of 100 episodes per dimension (the small studies: d = 4-6 learned best).
_DEG_IDRRL = 'IDRRL, 100 episodes per d, no R_max'
_register(Experiment(
    name='fig4.11-deg', figure='Fig 4.11 (0.5 deg/s^2)', domain='arm',
    title='Ball balancing with actions of 0.5 deg/s^2: IDRRL (>= 100 episodes per dimension, '
          'no R_max) vs Q-learning',
    conditions=(_Q, Condition(_DEG_IDRRL, 'idrrl', demos='learned',
                              idrrl_overrides=(('min_episodes_per_dim', 100),
                                               ('r_max', 0.0)))),
    claims=(
        Claim('IDRRL balances the ball longer than Q-learning (mean return over all '
              'episodes)', 'faster', _DEG_IDRRL, 'Q-learning'),
        Claim('Q-learning ends with a worse policy than IDRRL (mean return, last 10% of '
              'episodes)', 'worse_final', 'Q-learning', _DEG_IDRRL),
    ),
    episodes=2000, runs=5, quick_episodes=3, quick_runs=2, max_episode_steps=6000, q=_ARM_Q,
    env_kwargs=(('params', (('accel_rad_s2', 0.008727),)),),
    thesis=(('IDRRL', 'balances the ball for the full 60 s (quickly converged to the optimum)'),
            ('Q-learning', 'improved, but never balanced the ball longer than ~8 s'))))


# Swimmers (Sec 4.2.1.2): "32 tiles and a 10^n tiling" = 32 tilings of 10 intervals per state
# variable. "6 state variables and 9 actions in the 3-link swimmer and 12 state variables and 243
# actions per state in the 6-link swimmer": the links' angles and angular velocities without the
# centre's velocity (the '-body' domains; Sec 3.3's 2n + 2 = 8 variables are Sec 4.4.3's).
# Demonstrations "by learning in the domain with Q-Learning ... the best policies found with
# Q-Learning": 'best' (experiments/demos.py). The thesis gives no episode, step or run counts
# for these figures: 400 episodes of 500 steps (10 s), 20 runs as in Sec 4.4.3 (what ~30 min of
# CPU affords here; the 6-link swimmer 150 episodes). Levels of 4+ dimensions
# (11^4 tiles per tiling and more) are hashed into 2^18 rows of 9 float32 weights (9 MiB per
# level and run).
_SWIM3_Q = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                           tiles=TileCodingConfig(n_tilings=32, intervals=10, memory_size=2**18,
                                                  weight_dtype='float32'))
_SWIM_FASTER = Claim('IDRRL learns faster than Q-learning (mean distance swum per episode)',
                     'faster', 'IDRRL', 'Q-learning')
_SWIM_STATES = Claim('IDRRL explores fewer states than Q-learning (distinct full-space tiles '
                     'visited per run; thesis: about half)', 'fewer_states', 'IDRRL',
                     'Q-learning')
_SWIM3_THESIS = (('IDRRL vs Q-learning', 'IDRRL converges faster (Fig 4.8)'),
                 ('states explored', 'IDRRL explored half as many states as Q-learning (Fig 4.9)'))


def _swimmer3(name: str, figure: str, claims: tuple[Claim, ...]) -> Experiment:
    """Fig 4.8 and Fig 4.9 are one experiment (the same runs); each name checks its claims."""
    return Experiment(
        name=name, figure=figure, domain='swimmer3-body',
        title='3-link swimmer (6 states, 9 actions): IDRRL (PCA, best Q-learning demos) vs '
              'Q-learning',
        conditions=(_Q, Condition('IDRRL', 'idrrl', demos='best')), claims=claims,
        episodes=400, runs=20, quick_episodes=6, quick_runs=4, max_episode_steps=500,
        q=_SWIM3_Q, count_states=True, thesis=_SWIM3_THESIS)


_register(_swimmer3('fig4.8', 'Fig 4.8-4.9', (_SWIM_FASTER, _SWIM_STATES)))
_register(_swimmer3('fig4.9', 'Fig 4.9', (_SWIM_STATES,)))

# 6-link swimmer (Fig 4.10): 12 states, 243 actions. A row holds 243 weights, so every level
# with more than 2^15 / 32 tiles per tiling (d >= 3) is hashed into 2^15 rows of float32
# (32 MiB per level and run: IDRRL's 12 levels take ~330 MiB per run, 6.5 GB for the 20 runs).
_SWIM6_Q = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                           tiles=TileCodingConfig(n_tilings=32, intervals=10, memory_size=2**15,
                                                  weight_dtype='float32'))

_register(Experiment(
    name='fig4.10', figure='Fig 4.10', domain='swimmer6-body',
    title='6-link swimmer (12 states, 243 actions): IDRRL (PCA, best Q-learning demos) vs '
          'Q-learning',
    conditions=(_Q, Condition('IDRRL', 'idrrl', demos='best')),
    claims=(_SWIM_FASTER, _SWIM_STATES),
    episodes=150, runs=20, quick_episodes=2, quick_runs=2, max_episode_steps=500, q=_SWIM6_Q,
    count_states=True,
    thesis=(('IDRRL', 'learns a control policy quickly in 12 state dimensions and 243 actions'),
            ('policies', 'highly suboptimal due to the large state and action space'))))

# Cascade of autoencoders (Sec 4.4.3): "16 tiles and a 8^n tiling" on Mountain Car (8, not the
# 10 intervals of Sec 4.1), alpha 0.1, gamma 0.99, 20 runs; demonstrations "by learning in the
# domain with Q-Learning" (the good ones, as in Fig 4.4). IDRRL-CAE fits one cascade per
# demonstration set, validated on the 4^4 grid over the MC3D state box.
_MC_CAE_Q = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                            tiles=TileCodingConfig(n_tilings=16, intervals=8))

_register(Experiment(
    name='fig4.16', figure='Fig 4.16', domain='mc3d',
    title='MC3D: IDRRL-CAE vs IDRRL-PCA vs Q-learning vs IDRRL with sparse random projection',
    conditions=(_Q, Condition('IDRRL-CAE', 'idrrl', reducer='cae'),
                Condition('IDRRL-PCA', 'idrrl', reducer='pca'),
                Condition('IDRRL random projection', 'idrrl', reducer='random')),
    claims=(
        Claim('IDRRL-CAE converges faster than IDRRL-PCA', 'faster', 'IDRRL-CAE', 'IDRRL-PCA'),
        Claim('IDRRL-CAE converges faster than Q-learning', 'faster', 'IDRRL-CAE',
              'Q-learning'),
        Claim('IDRRL with sparse random projection learns slower than IDRRL-CAE', 'slower',
              'IDRRL random projection', 'IDRRL-CAE'),
        Claim('IDRRL with sparse random projection learns slower than IDRRL-PCA', 'slower',
              'IDRRL random projection', 'IDRRL-PCA'),
    ),
    episodes=1000, runs=20, quick_episodes=30, quick_runs=4, q=_MC_CAE_Q,
    thesis=(('IDRRL-CAE', 'learns an optimal policy faster than IDRRL-PCA and Q-learning'),
            ('IDRRL random projection', 'a baseline showing the use of an accurate projection'))))


# Fig 4.18 (Sec 4.4.3): the 3-link swimmer with its "8 state variables and 9 actions" (the
# 2n + 2 state of Sec 3.3, with the centre's velocity: domain 'swimmer3'), "32 tiles and a 2^n
# tiling" = 32 tilings of 2 intervals per variable (dense: 32 x 3^8 rows), demonstrations "the
# best policies found with Q-Learning" ('best'), 20 runs. Episode counts are not given: 500
# episodes of 500 steps as for Fig 4.8. "71% better than Q-learning, 26% better than IDRRL-PCA"
# is read as the final distance per episode (last 10% of episodes) relative to the other's.
_SWIM3_CAE_Q = QLearningConfig(alpha=0.1, gamma=0.99, epsilon=0.1,
                               tiles=TileCodingConfig(n_tilings=32, intervals=2))

_register(Experiment(
    name='fig4.18', figure='Fig 4.18', domain='swimmer3',
    title='3-link swimmer (8 states, 9 actions): IDRRL-CAE vs IDRRL-PCA vs Q-learning',
    conditions=(_Q, Condition('IDRRL-CAE', 'idrrl', reducer='cae', demos='best'),
                Condition('IDRRL-PCA', 'idrrl', reducer='pca', demos='best')),
    claims=(
        Claim('IDRRL-CAE learns faster than Q-learning (mean distance per episode)', 'faster',
              'IDRRL-CAE', 'Q-learning'),
        Claim('IDRRL-CAE learns faster than IDRRL-PCA', 'faster', 'IDRRL-CAE', 'IDRRL-PCA'),
        Claim('Q-learning ends with a worse policy than IDRRL-CAE (last 10% of episodes)',
              'worse_final', 'Q-learning', 'IDRRL-CAE'),
        Claim('IDRRL-PCA ends with a worse policy than IDRRL-CAE (last 10% of episodes)',
              'worse_final', 'IDRRL-PCA', 'IDRRL-CAE'),
    ),
    episodes=500, runs=20, quick_episodes=4, quick_runs=2, max_episode_steps=500,
    q=_SWIM3_CAE_Q,
    thesis=(('IDRRL-CAE vs Q-learning', 'a 71% better policy, at a faster rate'),
            ('IDRRL-CAE vs IDRRL-PCA', 'a 26% better policy'))))


# Beyond the thesis: does IDRRL-CAE's top level keep the whole state? PCA's n codes are a
# rotation of the (standardised) state, but the cascade's n codes reconstruct it only to an
# RMS of ~0.2 (Fig 4.17), so learning "in the full space" at d = n over CAE codes may alias
# states. DRRL at d = n over each reducer's codes, beside Q-learning on the raw state, with
# Fig 4.16's settings.
_register(Experiment(
    name='ablation-cae-top', figure='Sec 4.4 ablation', domain='mc3d',
    title='MC3D: learning at d = n over CAE codes vs PCA codes vs the raw state (good demos)',
    conditions=(_Q, Condition('DRRL-CAE d=4', 'drrl', reducer='cae', d=4),
                Condition('DRRL-PCA d=4', 'drrl', reducer='pca', d=4)),
    claims=(
        Claim('learning over the 4 CAE codes ends worse than over the 4 PCA codes (ours)',
              'worse_final', 'DRRL-CAE d=4', 'DRRL-PCA d=4'),
        Claim('learning over the 4 CAE codes ends worse than Q-learning on the state (ours)',
              'worse_final', 'DRRL-CAE d=4', 'Q-learning'),
    ),
    episodes=1000, runs=10, quick_episodes=30, quick_runs=4, q=_MC_CAE_Q))


# --- The figures as the thesis author's code runs them (``--reading code``) ----------------
# Budgets: the author ran 5,000 (MC3D), 200,000 (MC4D), 50,000 / 100,000 (3- / 6-link
# swimmer) episodes; here each figure gets just enough episodes for IDRRL to reach d = n under
# the code's switching rule (25 n (n - 1) + 5 (n - 1) episodes at least), as two cores allow.

# Mountain Car 4D (AAAI2015.cpp): 10 tilings; the lower IDRRL levels 20 intervals; Q-learning
# "0.1 in every variable", read here as 10 intervals over the box (the author's states are
# normalised there). 11^6 x 10 = 17.7M tiles do not fit densely for 20 runs: levels above
# 2^24 rows are hashed into 2^24 rows of float32 weights (448 MiB per level and run; 0.75% of
# the tiles a Q-learner visits in 20 episodes collide, bench/collision_rates.py; summary.json
# reports the rate measured in the run). IDRRL then takes ~1 GB per run, 19 GB for 20.
_MC4D_CODE = CodeReading(
    domain='mc4d-code', q=_code_q(10, 10, memory_size=2**24, weight_dtype='float32'),
    max_episode_steps=2000, episodes=800, idrrl=(('level_intervals', 20),),
    note='mc4d-code; 10 tilings, 10 intervals (Q, top level) and 20 (lower levels); '
         '800 of the code\'s 200,000 episodes')

# Swimmers (IROS2015.cpp): 32 tilings, 4 intervals over the box vG +-1, theta +-3.2,
# theta_dot +-8; 1,500-step episodes; the 2(n-1)+1 "small" actions. The 3-link swimmer's
# 5^8 x 32 = 12.5M tiles are stored densely (float32: 250 MB per run and level d = 8).
_SWIM3_CODE = CodeReading(
    domain='swimmer3-code', q=_code_q(32, 4, memory_size=2**24, weight_dtype='float32'),
    max_episode_steps=1500, episodes=1500,
    title_edits=(('(6 states, 9 actions)', '(8 states, 5 actions)'),
                 ('(8 states, 9 actions)', '(8 states, 5 actions)')),
    note='swimmer3-code (8 states, 5 actions); 32 tilings x 4 intervals; 1,500-step '
         'episodes; 1,500 of the code\'s 50,000 episodes')
_SWIM6_CODE = CodeReading(
    domain='swimmer6-code', q=_code_q(32, 4, memory_size=2**20, weight_dtype='float32'),
    max_episode_steps=1500, episodes=4700,
    title_edits=(('(12 states, 243 actions)', '(14 states, 11 actions)'),),
    note='swimmer6-code (14 states, 11 actions); 32 tilings x 4 intervals hashed into 2^20 '
         'rows; 4,700 of the code\'s 100,000 episodes')

# Ball balancing (RobotExperiments.cpp, BallBalanceExperiment.cpp; arm_sim.task_code): the
# code's task (5 joints, 9 states, 11 actions with a no-op, 0.25 m plate, 100 s episodes) and
# Q-learning with 32 tilings at absolute widths of 0.025 rad per joint angle and 0.03125 m,
# m/s for the ball, unbounded and hashed (into 2^22 rows of 11 float32 weights here, 185 MB per
# level and run; summary.json reports the collision rate measured in the run). IDRRL's
# demonstrations in the code: the Q-learning run's episodes of return > 15 (>= 1,017 steps),
# 5,000 states ('good-arm-code'). The code's Q-learner never balances 10 s within 5,000
# episodes (2 runs, 0 accepted states: docs/reproduction.md), so here they are the best
# episodes of 200 of that Q-learning ('best', as for the swimmers), 5,000 states.
# The code ran 100,000 episodes; 3,000 here let IDRRL reach d = 9 under the code's rule
# (>= 1,840 episodes), as the two cores allow.
ARM_CODE_WIDTHS = ','.join(['0.025'] * 5 + ['0.03125'] * 4)
_ARM_CODE = CodeReading(
    domain='arm-code', q=_code_q(32, 4, widths=ARM_CODE_WIDTHS, memory_size=2**22,
                                 weight_dtype='float32'),
    max_episode_steps=10_000, episodes=3000, runs=10,
    demos=(('learned', 'best'),), n_demo_states=5000, eval_every=500,
    title_edits=(('the arm:', "the arm as coded (9 states, 11 actions):"),
                 ('learned Q-learning demos', 'best Q-learning demos')),
    note='arm-code (5 joints, 9 states, 11 actions); 32 tilings at the code\'s absolute widths; '
         '100 s episodes; 3,000 of the code\'s 100,000 episodes')

for _name, _code in (('fig4.11', _ARM_CODE),
                     ('fig4.4', _MC3D_CODE), ('fig4.5', _MC3D_CODE), ('fig4.6', _MC3D_CODE),
                     ('main', dataclasses.replace(_MC3D_CODE, runs=10)),
                     ('fig4.16', _MC3D_CODE), ('ablation-cae-top', _MC3D_CODE),
                     ('fig4.7', _MC4D_CODE), ('fig4.8', _SWIM3_CODE), ('fig4.9', _SWIM3_CODE),
                     ('fig4.18', _SWIM3_CODE), ('fig4.10', _SWIM6_CODE)):
    EXPERIMENTS[_name] = dataclasses.replace(EXPERIMENTS[_name], code=_code)
del _name, _code


# Fig 4.11's cross terms (issue 12): what of the code reading makes the difference on the arm.
# (a) The code's task with the text's learner: 64 tilings of 8 intervals over the box (the
#     joints' box is nominal, +-1 rad: tiles of 0.25 rad) and the text's IDRRL.
# (b) The code's task and learner without the no-op (10 actions).
_FIG411 = EXPERIMENTS['fig4.11']
_register(dataclasses.replace(
    _FIG411, name='fig4.11-codetask', figure='Fig 4.11 (code task, text learner)',
    domain='arm-code', title="Ball balancing, the code's task with the text's learner: IDRRL "
    '(PCA, learned Q-learning demos) vs Q-learning', max_episode_steps=10_000,
    episodes=_ARM_CODE.episodes, runs=_ARM_CODE.runs, eval_every=_ARM_CODE.eval_every,
    code=None))
_register(dataclasses.replace(
    for_reading(_FIG411, 'code'), name='fig4.11-nonoop',
    figure='Fig 4.11 (code reading, no no-op)',
    title="Ball balancing in the code reading without the no-op action (10 actions): IDRRL "
          '(PCA, best Q-learning demos) vs Q-learning [code reading]',
    env_kwargs=(('params', (('noop', False),)),), code=None))
del _FIG411


# Beyond the thesis (issue 12, item 3): studies of the learner on the code's arm task. Each
# is the code's task and Q-learning (32 tilings at the code's widths) with one change per
# condition, 10 runs of 1,500 episodes, greedy evaluations every 250 episodes from the fixed
# starts; each claim compares a condition with the study's first.
def _arm_study(name: str, title: str, conditions: tuple[Condition, ...], versus: str) -> None:
    _register(Experiment(
        name=name, figure='Fig 4.11 beyond the thesis', domain='arm-code', title=title,
        conditions=conditions,
        claims=tuple(Claim(f'{c.label} balances longer than {versus} (ours)', 'faster',
                           c.label, conditions[0].label) for c in conditions[1:]),
        episodes=1500, runs=10, quick_episodes=3, quick_runs=2, max_episode_steps=10_000,
        q=_ARM_CODE.q, reading='code', eval_every=250))


# The learning rule. Every start is an equilibrium, and one 0.01 s step moves a joint by
# ~2.5e-5 rad: s' has the same tiles as s (0.025 rad wide) for hundreds of steps, so Q-learning
# cannot tell the no-op from a push (its action gap is ~0). The gap-increasing operators of
# Bellemare et al. (AAAI 2016) are made for exactly this (small time steps, aliased states).
_ARM_OPS = tuple(Condition(f'Q-learning, {op}', 'q', q_overrides=(('operator', op),))
                 for op in ('bellman', 'consistent', 'al', 'pal'))
_arm_study('arm-operators',
           "the code's arm, Q-learning: Bellman vs consistent, AL and PAL operators",
           _ARM_OPS, 'the Bellman operator')


# ... and the horizon: gamma = 0.99 per 0.01-s step looks 1 s ahead, while a push at the
# equilibrium drops the ball only after ~1-3 s. Two ways to look further, both changes to the
# learner: a control period of 10 steps (one decision per 0.1 s, the action held; gamma per
# decision) and gamma = 0.999 per step. Q-learning as in arm-operators.
_ARM_HORIZON = (
    Condition('Q-learning, 0.01 s, gamma 0.99', 'q'),
    Condition('Q-learning, 0.1 s, gamma 0.99', 'q', control_period=10),
    Condition('Q-learning, 0.01 s, gamma 0.999', 'q', q_overrides=(('gamma', 0.999),)),
    Condition('Q-learning, 0.1 s, gamma 0.999', 'q', control_period=10,
              q_overrides=(('gamma', 0.999),)),
)
_arm_study('arm-horizon',
           "the code's arm, Q-learning: a decision per 0.01 s or 0.1 s, gamma 0.99 or 0.999",
           _ARM_HORIZON, 'one decision per step at gamma 0.99')


# ... and what the code's state leaves out: the joint speeds. The no-op keeps a joint's speed,
# so the arm at rest and the arm drifting through the same angles share their tiles. The
# learner adds its own estimates, (q_t - q_{t-1}) / dt (speed_estimates.py), tiled at
# 0.0125 rad/s (2.5 pushes of one step), or at 0.05 rad/s with a 0.1-s control period (one
# push of a decision). Everything else as in arm-operators.
def _speed_tiles(width: str) -> TileCodingConfig:
    return dataclasses.replace(_ARM_CODE.q.tiles, widths=f'{ARM_CODE_WIDTHS},'
                               + ','.join([width] * 5))


_ARM_SPEEDS = (
    Condition('Q-learning, the code\'s state', 'q'),
    Condition('Q-learning, + speed estimates', 'q', speed_estimates=True,
              q_overrides=(('tiles', _speed_tiles('0.0125')),)),
    Condition('Q-learning, + speed estimates, 0.1 s', 'q', speed_estimates=True,
              control_period=10, q_overrides=(('tiles', _speed_tiles('0.05')),)),
)
_arm_study('arm-speeds',
           "the code's arm, Q-learning: the code's state vs added joint-speed estimates",
           _ARM_SPEEDS, "on the code's state")


# ... and the tiles of the ball: where the greedy policy fails from a start, the no-op's value
# there is low (~10 against ~60 elsewhere, 4 runs after 600 episodes): at 0.03125 m/s a ball at
# rest near a corner shares its tiles with balls rolling off. Finer ball-speed tiles (4x), and
# finer ball tiles in both position and speed (2x); the joints' 0.025 rad as coded.
def _ball_tiles(pos: str, vel: str) -> TileCodingConfig:
    return dataclasses.replace(_ARM_CODE.q.tiles, widths=','.join(
        ['0.025'] * 5 + [pos] * 2 + [vel] * 2))


_ARM_TILES = (
    Condition('Q-learning, the code\'s tiles', 'q'),
    Condition('Q-learning, ball speed tiles / 4', 'q',
              q_overrides=(('tiles', _ball_tiles('0.03125', '0.0078125')),)),
    Condition('Q-learning, ball tiles / 2', 'q',
              q_overrides=(('tiles', _ball_tiles('0.015625', '0.015625')),)),
)
_arm_study('arm-tiles',
           "the code's arm, Q-learning: the code's tile widths vs finer ball tiles",
           _ARM_TILES, "with the code's tiles")


# ... and the two together: the runs with the speed estimates that fail do so from a corner
# start (2.1-2.2 s), the ball-tile signature of arm-tiles. The speed estimates with the ball
# speed tiles 4x finer, and with the speed estimates' own tiles 2x finer too.
def _speeds_and_ball(speed: str) -> TileCodingConfig:
    return dataclasses.replace(_ARM_CODE.q.tiles, widths=','.join(
        ['0.025'] * 5 + ['0.03125'] * 2 + ['0.0078125'] * 2 + [speed] * 5))


_ARM_SPEEDS_TILES = (
    _ARM_SPEEDS[1],
    Condition('Q-learning, + speed estimates, ball speed tiles / 4', 'q', speed_estimates=True,
              q_overrides=(('tiles', _speeds_and_ball('0.0125')),)),
    Condition('Q-learning, + speed estimates / 2, ball speed tiles / 4', 'q',
              speed_estimates=True, q_overrides=(('tiles', _speeds_and_ball('0.00625')),)),
)
_arm_study('arm-speeds-tiles',
           "the code's arm, Q-learning with speed estimates: finer ball-speed tiles",
           _ARM_SPEEDS_TILES, 'with the speed estimates alone')


# ... and why 3 runs in 10 with the speed estimates keep failing from a start for 1,250
# episodes (the greedy trajectory is the same at every evaluation): a push chosen at the start
# whose value never falls below the no-op's. Three standard remedies, each one field of the
# learner: optimistic initial values (every weight U[0, 6.25], so Q starts near 100 =
# 1 / (1 - gamma), the value of holding still for ever; Sutton & Barto Sec 2.6), less random
# exploration (epsilon 0.01), and the persistent advantage operator (PAL) that widens the gap
# between the best action and the rest.
def _with_speeds(label: str, *overrides: tuple[str, Any]) -> Condition:
    return dataclasses.replace(_ARM_SPEEDS[1], label=label,
                               q_overrides=_ARM_SPEEDS[1].q_overrides + overrides)


_ARM_OPTIMISM = (
    _ARM_SPEEDS[1],
    _with_speeds('Q-learning, + speed estimates, optimistic Q0', ('init_high', 6.25)),
    _with_speeds('Q-learning, + speed estimates, epsilon 0.01', ('epsilon', 0.01)),
    _with_speeds('Q-learning, + speed estimates, PAL', ('operator', 'pal')),
)
_arm_study('arm-optimism',
           "the code's arm, Q-learning with speed estimates: optimistic initial values, less "
           'exploration, PAL',
           _ARM_OPTIMISM, 'with the speed estimates alone')


# ... and where the failing starts are: at the corners of the start box, whose tiles fewer
# training starts share (a corner tile of 0.03125 m lies half outside the +-0.05 m box).
# There the value of a push first raised by its +1 rewards stays above the no-op's, which is
# raised only when the 10% exploration picks it (measured after 250 episodes: push 9-13, no-op
# 0.9-5.2, against no-op 20-50 above every push at the other starts). Coarser ball-position
# tiles let the corners share the no-op's value learned at the centre.
def _speeds_ball_pos(pos: str) -> TileCodingConfig:
    return dataclasses.replace(_ARM_CODE.q.tiles, widths=','.join(
        ['0.025'] * 5 + [pos] * 2 + ['0.03125'] * 2 + ['0.0125'] * 5))


_ARM_BALL_POS = (
    _ARM_SPEEDS[1],
    dataclasses.replace(_ARM_SPEEDS[1], label='Q-learning, + speed estimates, ball position '
                        'tiles x 2', q_overrides=(('tiles', _speeds_ball_pos('0.0625')),)),
    dataclasses.replace(_ARM_SPEEDS[1], label='Q-learning, + speed estimates, ball position '
                        'tiles x 4', q_overrides=(('tiles', _speeds_ball_pos('0.125')),)),
)
_arm_study('arm-ball-pos',
           "the code's arm, Q-learning with speed estimates: coarser ball-position tiles",
           _ARM_BALL_POS, 'with the speed estimates alone')


# ... and IDRRL with the same estimates (issue 12, item 3: the change should make IDRRL
# balance). The code reading's IDRRL (HEAD's rule, no R_max, levels of 4 intervals, the raw top
# level) over 14 variables; its demonstrations are fig4.11's (the best episodes of 200 of the
# code's Q-learning, 5,000 states) with the estimates computed from each episode's angles.
# 3,000 episodes: the 250-episode cap takes IDRRL to d = 14 after ~2,800.
_ARM_IDRRL_SPEEDS = (
    _ARM_SPEEDS[1],
    dataclasses.replace(_ARM_SPEEDS[1], label='IDRRL, + speed estimates', algo='idrrl',
                        demos='best', n_demo_states=5000),
)
_register(Experiment(
    name='arm-idrrl-speeds', figure='Fig 4.11 beyond the thesis', domain='arm-code',
    title="the code's arm with speed estimates: IDRRL (PCA, best Q-learning demos) vs "
          'Q-learning',
    conditions=_ARM_IDRRL_SPEEDS,
    claims=(Claim('IDRRL with speed estimates balances longer than Q-learning with them '
                  '(mean return over all episodes)', 'faster', _ARM_IDRRL_SPEEDS[1].label,
                  _ARM_IDRRL_SPEEDS[0].label),),
    episodes=3000, runs=10, quick_episodes=3, quick_runs=2, max_episode_steps=10_000,
    q=_ARM_CODE.q, reading='code', eval_every=250))


# The switching rule alone (the minimum ablation of the code reading): MC3D in the code
# reading, IDRRL with each rule of the author's code history, everything else the code's.
def _rule(streak: int, threshold: float, factor: int = 0, cap: int = 0) -> tuple[
        tuple[str, Any], ...]:
    return (('streak', streak), ('convergence_threshold', threshold),
            ('min_episodes_factor', factor), ('count_cap', cap), ('convergence_strict', True))


_SWITCH_CONDITIONS = (
    _Q,
    Condition('HEAD: > 0.90 x 5 after 50 d, forced after 250', 'idrrl', demos='random'),
    Condition('text: >= 0.90 once', 'idrrl', demos='random',
              idrrl_overrides=(('streak', 1), ('min_episodes_factor', 0), ('count_cap', 0),
                               ('convergence_strict', False))),
    Condition('2015-09-09: > 0.95 x 5', 'idrrl', demos='random',
              idrrl_overrides=_rule(5, 0.95)),
    Condition('2015-09-23: > 0.99 x 25', 'idrrl', demos='random',
              idrrl_overrides=_rule(25, 0.99)),
    Condition('2016-01-07: > 0.99 x 5', 'idrrl', demos='random',
              idrrl_overrides=_rule(5, 0.99)),
    Condition('2016-04-26: > 0.95 x 50', 'idrrl', demos='random',
              idrrl_overrides=_rule(50, 0.95)),
)
_register(Experiment(
    name='ablation-switch', figure='Switching-rule ablation', domain='mc3d',
    title='MC3D: IDRRL (PCA, random demos) under each switching rule of the author\'s code '
          'history, vs Q-learning',
    conditions=_SWITCH_CONDITIONS,
    claims=(
        Claim("IDRRL with the code's HEAD rule converges faster than Q-learning", 'faster',
              'HEAD: > 0.90 x 5 after 50 d, forced after 250', 'Q-learning'),
        Claim("IDRRL with the text's rule converges faster than Q-learning", 'faster',
              'text: >= 0.90 once', 'Q-learning'),
        Claim("the HEAD rule converges faster than the text's rule (ours)", 'faster',
              'HEAD: > 0.90 x 5 after 50 d, forced after 250', 'text: >= 0.90 once'),
    ),
    episodes=1000, runs=20, quick_episodes=20, quick_runs=2, q=_MC_Q, code=_MC3D_CODE))


# Which field of the code reading decides (beyond the switching rule): MC3D in the code
# reading, IDRRL with random demonstrations, each condition putting back one field of the
# text reading. The code reading's own IDRRL is ablation-switch's HEAD condition (the same
# seeds and demonstrations, so the same runs): it is not repeated here.
_FIELD_CONDITIONS = (
    Condition("levels tiled over the demonstrations' box", 'idrrl', demos='random',
              idrrl_overrides=(('level_box', 'demos'),)),
    Condition('levels with 10 intervals', 'idrrl', demos='random',
              idrrl_overrides=(('level_intervals', 10),)),
    Condition('top level over the PCA codes', 'idrrl', demos='random',
              idrrl_overrides=(('top_level', 'codes'),)),
)
_register(Experiment(
    name='ablation-fields', figure='Code-reading ablation', domain='mc3d',
    title="MC3D: IDRRL (PCA, random demos) in the code reading with one field of the text's "
          'reading put back, vs Q-learning',
    conditions=(_Q, *_FIELD_CONDITIONS),
    claims=tuple(Claim(f'IDRRL in the code reading with {c.label} converges faster than '
                       'Q-learning (ours)', 'faster', c.label, 'Q-learning')
                 for c in _FIELD_CONDITIONS),
    episodes=1000, runs=20, quick_episodes=20, quick_runs=2, q=_MC_Q, code=_MC3D_CODE))
