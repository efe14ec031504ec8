"""Demonstrations for the experiments, collected as the thesis defines them (Sec 4.1.1.2).

- ``random``: a uniformly random policy; episodes run to the random-demonstration step
  limit (the thesis: "approximately 2,000 samples" per trajectory, none reaching the goal).
- ``good`` / ``bad``: "We define good and bad policies by the reward they received during
  learning": the episodes of Q-learning runs, recorded while they learn, that reach the goal
  within 300 steps (good) or in 500-1000 steps (bad). Each demonstration set comes from its own
  Q-learning run; several sets are collected in one vectorised batch.
- ``learned``: every episode of those Q-learning runs, recorded while they learn, whatever its
  outcome (ball balancing, Sec 4.2.1.3: "learned trajectories from Q-Learning").
- ``best``: for domains without a goal (the swimmers, Sec 4.2.1.2: "we gather demonstrations
  by learning in the domain with Q-Learning ... These demonstrations represent the best
  policies found with Q-Learning"): the highest-return episodes among the first
  :data:`BEST_DEMO_EPISODES` episodes of a learning Q-learning run, best first, until the set
  is full (10,000 states are the best 20 of 200 swimmer episodes of 500 steps). In quick mode
  (``quick=True``) the pool is only :data:`QUICK_BEST_DEMO_EPISODES` episodes and a set holds
  what they hold if that is fewer than asked; such sets are cached apart ('best-quick').

Domains that live in another package ('arm' and 'arm-code', from ``arm_sim``, a declared
dependency) are registered by entry point (:mod:`idrrl_learner.domains`), so importing the core
never imports them.

Every set has its own seed, so that experiments can fit one reducer per group of runs and the
spread over runs includes the spread over demonstrations. Sets are cached as ``.npz`` files
(no pickle) named by domain, quality, size and seed.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_learner.agents import QLearningAgent
from idrrl_learner.config import QLearningConfig
from idrrl_learner.demonstrations import (
    BAD,
    GOOD,
    AcceptRule,
    Demonstrations,
    collect,
    random_policy,
)
from idrrl_learner.domains import (
    make_env,
    make_vector_env,
)
from idrrl_learner.errors import ConfigError, DemonstrationError
from idrrl_learner.runner import train

RANDOM_DEMO_STEPS = 2000
LEARNING_DEMO_MAX_EPISODES = 5000
BEST_DEMO_EPISODES = 200
QUICK_BEST_DEMO_EPISODES = 4
LEARNED = AcceptRule('learned')
"""Every episode of a learning Q-learner, accepted whatever its length or outcome."""
GOOD_CODE = AcceptRule('good-code', need_goal=True, min_steps=100, max_steps=300)
"""The author's code (AAAI2015.cpp): good = return > -300 from episodes of >= 100 states; with
-1 per step and 0 at the goal that is a goal reached in 100-300 steps. (Its bad rule, -1000 <
return < -500, is the text's 500-1000 steps.)"""
GOOD_ARM_CODE = AcceptRule('good-arm-code', min_steps=1017)
"""The author's arm (BallBalanceExperiment.cpp): good = return > 15. With +1 per step on the plate
and -1000 for the fall that is an episode of at least 1,017 steps (10.17 s), or one the 100 s
limit ended."""
BAD_ARM_CODE = AcceptRule('bad-arm-code', max_steps=1010)
"""Its bad rule: return < 10, i.e. a fall within 1,010 steps."""
_RULES: dict[str, AcceptRule] = {'good': GOOD, 'bad': BAD, 'learned': LEARNED,
                                 'good-code': GOOD_CODE, 'good-arm-code': GOOD_ARM_CODE,
                                 'bad-arm-code': BAD_ARM_CODE}


def domain_kwargs(domain: str, pairs: tuple[tuple[str, Any], ...]) -> dict[str, Any]:
    """Environment keyword arguments from an experiment's ``env_kwargs`` pairs.

    For 'arm', a 'params' entry given as ``((field, value), ...)`` becomes an
    ``arm_sim.physics.ArmParams`` (imported here, on use, like the arm's domains).
    """
    kw = dict(pairs)
    if domain == 'arm-code' and isinstance(kw.get('params'), tuple):
        kw['params'] = dict(kw['params'])  # CodeArmEnv builds (and checks) its CodeArmParams
    if domain == 'arm' and isinstance(kw.get('params'), tuple):
        from arm_sim.physics import ArmParams
        try:
            kw['params'] = ArmParams(**dict(kw['params']))
        except (TypeError, ValueError) as err:
            msg = f"env_kwargs params = {kw['params']!r} is not a valid ArmParams: {err}"
            raise ConfigError(msg) from err
    return kw


def _env_tag(env_kwargs: dict[str, Any] | None) -> str:
    """Cache-name suffix for non-default environment arguments ('' for none)."""
    if not env_kwargs:
        return ''
    text = repr(sorted(env_kwargs.items()))
    return '-env' + hashlib.sha256(text.encode()).hexdigest()[:10]


def _q_tag(quality: str, q_cfg: QLearningConfig) -> str:
    """Cache-name suffix naming the Q-learning settings that learned-from demonstrations used.

    Sets of the same quality learned with other settings (e.g. 8 instead of 10 intervals) are
    other data and must not be found under the same name; random sets do not depend on them.
    """
    if quality == 'random':
        return ''
    return '-q' + hashlib.sha256(repr(q_cfg).encode()).hexdigest()[:10]


def _cache_path(cache_dir: Path, domain: str, quality: str, n_states: int, seed: int) -> Path:
    return Path(cache_dir) / f'{domain}-{quality}-{n_states}-seed{seed}.npz'


def make_demonstration_sets(domain: str, quality: str, n_states: int, seeds: list[int], *,
                            q_cfg: QLearningConfig, cache_dir: Path | None = None,
                            quick: bool = False,
                            env_kwargs: dict[str, Any] | None = None) -> list[Demonstrations]:
    """One set of ``n_states`` demonstration states per seed (loaded from the cache if there).

    ``quick`` only changes 'best' sets (a smaller pool of Q-learning episodes, see above).
    ``env_kwargs`` go to every environment built (e.g. other arm physics); sets collected
    with them are cached under their own names.
    """
    env_kw = dict(env_kwargs or {})
    if quality not in ('random', 'best', *_RULES):
        msg = (f'unknown demonstration quality {quality!r}: expected one of '
               f'{", ".join([*_RULES, "best", "random"])}')
        raise DemonstrationError(msg)
    label = 'best-quick' if quality == 'best' and quick else quality   # cache file name only
    label += _env_tag(env_kw) + _q_tag(quality, q_cfg)
    found: dict[int, Demonstrations] = {}
    if cache_dir is not None:
        for s in seeds:
            path = _cache_path(cache_dir, domain, label, n_states, s)
            if path.is_file():
                found[s] = Demonstrations.load(path)
    missing = [s for s in seeds if s not in found]
    if missing:
        if quality == 'random':
            env = make_env(domain, max_episode_steps=RANDOM_DEMO_STEPS, **env_kw)
            fresh = {s: collect(env, random_policy(env.spec.n_actions), n_states, seed=s,
                                quality='random') for s in missing}
        elif quality == 'best':
            pool = QUICK_BEST_DEMO_EPISODES if quick else BEST_DEMO_EPISODES
            fresh = dict(zip(missing, _best_of_learning(domain, n_states, missing, q_cfg, pool,
                                                        strict=not quick, env_kw=env_kw),
                             strict=True))
        else:
            fresh = dict(zip(missing, _from_learning(domain, _RULES[quality], n_states,
                                                     missing, q_cfg, env_kw), strict=True))
        for s, demos in fresh.items():
            if cache_dir is not None:
                path = _cache_path(cache_dir, domain, label, n_states, s)
                path.parent.mkdir(parents=True, exist_ok=True)
                demos.save(path, overwrite=True)
            found[s] = demos
    return [found[s] for s in seeds]


def _best_of_learning(domain: str, n_states: int, seeds: list[int], q_cfg: QLearningConfig,
                      pool: int, *, strict: bool = True,
                      env_kw: dict[str, Any] | None = None) -> list[Demonstrations]:
    """The best episodes (by return) of the first ``pool`` episodes of each Q-learning run;
    with ``strict=False`` a pool too small for ``n_states`` gives all it has."""
    env_kw = env_kw or {}
    steps = make_env(domain, **env_kw).spec.max_episode_steps
    # Every state of the first `pool` episodes (at most pool * (steps + 1) of them: fewer
    # where episodes end early, as the arm's falls do).
    everything = _from_learning(domain, LEARNED, pool * (steps + 1), seeds, q_cfg, env_kw,
                                max_episodes=pool)
    out = []
    for demos in everything:
        # Only whole episodes compete (the set gathered for "learned" may end mid-episode).
        complete = [e for e in range(demos.n_episodes)
                    if len(demos.episode_states(e)) == demos.episode_length[e] + 1]
        order = sorted(complete, key=lambda e: -demos.episode_return[e])
        chosen, total = [], 0
        for e in order:
            if total >= n_states:
                break
            chosen.append(e)
            total += demos.episode_length[e] + 1
        if total < n_states and strict:
            msg = (f'best demonstrations: {len(complete)} Q-learning episodes on {domain} hold '
                   f'only {total} states, {n_states} wanted')
            raise DemonstrationError(msg)
        states = np.concatenate([demos.episode_states(e) for e in chosen])[:n_states]
        index = np.concatenate([np.full(len(demos.episode_states(e)), k)
                                for k, e in enumerate(chosen)])[:n_states]
        out.append(Demonstrations(
            states=states, episode_index=index,
            episode_return=demos.episode_return[chosen],
            episode_length=demos.episode_length[chosen],
            reached_goal=demos.reached_goal[chosen], quality='best', domain=domain))
    return out


def _from_learning(domain: str, rule: AcceptRule, n_states: int, seeds: list[int],
                   q_cfg: QLearningConfig,
                   env_kw: dict[str, Any] | None = None, *,
                   max_episodes: int | None = None) -> list[Demonstrations]:
    """Record the accepted episodes of len(seeds) Q-learning runs while they learn.

    Until each run holds ``n_states`` accepted states (an error if 5,000 episodes do not give
    them), or, with ``max_episodes``, from each run's first ``max_episodes`` episodes only
    (however many states they hold).
    """
    b = len(seeds)
    env = make_vector_env(domain, b, **(env_kw or {}))
    agent = QLearningAgent(env.spec, q_cfg, num_learners=b, seed=seeds[0])
    current: list[list[np.ndarray]] = [[] for _ in range(b)]
    kept: list[list[np.ndarray]] = [[] for _ in range(b)]
    lengths: list[list[int]] = [[] for _ in range(b)]
    returns: list[list[float]] = [[] for _ in range(b)]
    ended_by_termination: list[list[bool]] = [[] for _ in range(b)]
    count = np.zeros(b, dtype=np.int64)
    ep_return = np.zeros(b)
    episodes_seen = np.zeros(b, dtype=np.int64)
    cap = LEARNING_DEMO_MAX_EPISODES if max_episodes is None else max_episodes

    def observe(next_obs: np.ndarray, rewards: np.ndarray | None,
                terminated: np.ndarray | None, truncated: np.ndarray | None,
                obs: np.ndarray) -> bool:
        if rewards is None or terminated is None or truncated is None:
            for i in range(b):
                current[i] = [obs[i].copy()]
            return False
        ep_return[:] += rewards
        for i in range(b):
            current[i].append(next_obs[i].copy())
            if terminated[i] or truncated[i]:
                length = len(current[i]) - 1
                episodes_seen[i] += 1
                # (A run past its cap keeps stepping, ignored, until the others finish.)
                if (count[i] < n_states and episodes_seen[i] <= cap
                        and rule(length, bool(terminated[i]))):
                    kept[i].append(np.asarray(current[i]))
                    lengths[i].append(length)
                    returns[i].append(float(ep_return[i]))
                    ended_by_termination[i].append(bool(terminated[i]))
                    count[i] += len(current[i])
                current[i] = [obs[i].copy()]
                ep_return[i] = 0.0
        return bool(np.all(count >= n_states))

    train(agent, env, cap, seed=seeds[0], observer=observe)
    if max_episodes is None and np.any(count < n_states):
        msg = (f'{rule.label} demonstrations: Q-learning on {domain} produced only '
               f'{count.tolist()} accepted states of {n_states} per set in '
               f'{LEARNING_DEMO_MAX_EPISODES} episodes')
        raise DemonstrationError(msg)
    out = []
    for i in range(b):
        states = np.concatenate(kept[i])[:n_states]
        index = np.concatenate([np.full(len(e), k) for k, e in enumerate(kept[i])])[:n_states]
        out.append(Demonstrations(
            states=states, episode_index=index, episode_return=np.asarray(returns[i]),
            episode_length=np.asarray(lengths[i], dtype=np.int64),
            # Termination (the goal in Mountain Car, a fall in ball balancing), not truncation.
            reached_goal=np.asarray(ended_by_termination[i], dtype=bool), quality=rule.label,
            domain=domain))
    return out
