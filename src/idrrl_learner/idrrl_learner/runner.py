"""Training loop: B learners and B environment copies stepped together.

Each learner runs its own sequence of episodes; copies end at different steps and are reset
individually. A learner that has finished its episodes stops learning (its copy keeps
stepping, ignored, until every learner is done).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from idrrl_learner.agents import Features, ReuseAgent
from idrrl_learner.domains.base import VectorEnv
from idrrl_learner.errors import ConfigError


@dataclass
class TrainingLog:
    """Per learner and episode (arrays of shape (B, episodes))."""

    returns: np.ndarray
    lengths: np.ndarray
    reached: np.ndarray      # episode ended by termination (goal), not truncation
    dims: np.ndarray         # dimension learned in during the episode
    unchanged: np.ndarray    # fraction of steps whose greedy action the update left alone
    # Return of the rewards learned from (with a ``shaping`` hook); None without one.
    shaped_returns: np.ndarray | None = None
    # Hash-table collision metrics of the run (experiments/collisions.py), if measured.
    collisions: dict[str, Any] | None = None
    # Greedy evaluations (greedy_lengths) after the episodes in ``greedy_after`` (K,): episode
    # lengths in steps, shape (B, K, starts); None without evaluations.
    greedy: np.ndarray | None = None
    greedy_after: np.ndarray | None = None

    @property
    def total_steps(self) -> int:
        return int(self.lengths.sum())


Observer = Callable[[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None,
                     np.ndarray], bool]
# shaping(states, actions, rewards, next_states) -> the rewards to learn from, shape (B,).
# shaping(states, actions, rewards, next_states[, terminated]) -> learned-from rewards
Shaping = Callable[..., np.ndarray]


@dataclass
class TrainState:
    """Where :func:`train` stands between two steps: with the agent and the env (whose own
    states go on from there), all it needs to go on as if it had not stopped.

    The arrays are the loop's own (updated in place); ``obs``, ``feats`` and ``q`` are those
    of the state each copy acts in next. ``episodes`` is the run's length in episodes.
    """

    episodes: int
    log: TrainingLog
    done_eps: np.ndarray
    ep_return: np.ndarray
    ep_shaped: np.ndarray
    ep_len: np.ndarray
    ep_decisions: np.ndarray
    ep_unchanged: np.ndarray
    obs: np.ndarray
    feats: Features
    q: np.ndarray

    @property
    def finished_episodes(self) -> int:
        return int(self.done_eps.sum())


# snapshot(state) is called after every step; it decides itself whether to keep the state
# (experiments/snapshots.py keeps one every few minutes), and must not change it.
Snapshot = Callable[[TrainState], None]


def _takes_five(hook: Callable[..., Any]) -> bool:
    """Whether a shaping hook takes ``terminated`` too (a potential needs it); four-argument
    hooks of ``(states, actions, rewards, next_states)`` keep working."""
    try:
        params = list(inspect.signature(hook).parameters.values())
    except (TypeError, ValueError):
        return False
    if any(p.kind is p.VAR_POSITIONAL for p in params):
        return True
    return len([p for p in params if p.kind in (p.POSITIONAL_ONLY,
                                                 p.POSITIONAL_OR_KEYWORD)]) >= 5


def train(agent: ReuseAgent, env: VectorEnv, episodes: int, *, seed: int,
          progress: Callable[[int], object] | None = None,
          observer: Observer | None = None, shaping: Shaping | None = None,
          snapshot: Snapshot | None = None, resume: TrainState | None = None) -> TrainingLog:
    """Run ``episodes`` episodes for each of the agent's learners in ``env``.

    ``progress`` is called with the number of newly finished episodes (summed over learners).
    ``observer(first_obs, None, None, None, first_obs)`` is called once after the first reset,
    then after every step as ``observer(next_obs, rewards, terminated, truncated, obs)``
    where ``obs`` is ``next_obs`` with ended copies already restarted; returning True stops
    training early (the log then holds zeros for episodes not run).

    ``shaping`` (e.g. :class:`idrrl_learner.feedback.ShapedReward`) turns each step's domain
    rewards into the rewards the agent learns from; ``log.returns`` stays the domain return and
    ``log.shaped_returns`` holds the return of the learned-from rewards.

    ``snapshot`` sees the loop's :class:`TrainState` after every step. ``resume`` is such a
    state, kept together with the agent and the env it belongs to (pickled and loaded as one):
    the loop goes on from it, without a reset, and ends as the uninterrupted run would have
    (``seed`` is then unused: the env's generator is in its state).
    """
    b = agent.num_learners
    if env.num_envs != b:
        msg = f'env has {env.num_envs} copies but the agent has {b} learners'
        raise ConfigError(msg)
    if episodes < 1:
        msg = f'episodes = {episodes} is invalid: expected >= 1'
        raise ConfigError(msg)
    if resume is None:
        obs = env.reset(seed=seed)
        agent.clear_traces()  # every copy starts a new episode (an earlier call may have stopped)
        if observer is not None and observer(obs, None, None, None, obs):
            return empty_log(b, episodes, shaping is not None)
        st = _start(agent, obs, episodes, shaping is not None)
    else:
        if resume.episodes != episodes or resume.done_eps.shape != (b,):
            msg = (f'the state to resume is of {resume.done_eps.shape[0]} learners x '
                   f'{resume.episodes} episodes, not {b} x {episodes}')
            raise ConfigError(msg)
        if (resume.log.shaped_returns is None) != (shaping is None):
            msg = 'the state to resume was made with shaping' + (
                ', and none is given' if shaping is None else 'out, and one is given')
            raise ConfigError(msg)
        st = resume
    log = st.log
    done_eps, ep_return, ep_shaped = st.done_eps, st.ep_return, st.ep_shaped
    ep_len, ep_decisions, ep_unchanged = st.ep_len, st.ep_decisions, st.ep_unchanged
    obs, feats, q = st.obs, st.feats, st.q
    shaping_gets_terminated = shaping is not None and _takes_five(shaping)
    # Who still learns changes only when an episode ends: recomputed then, not per step (a
    # few numpy calls a step are a tenth of a single learner's step).
    active = done_eps < episodes
    # np.count_nonzero, not ndarray.any(): a fifth of the cost on arrays of a few elements.
    while np.count_nonzero(active):
        actions = agent.select(q)
        obs2, rewards, terminated, truncated = env.step(actions)
        if shaping is None:
            learned = rewards
        elif shaping_gets_terminated:
            learned = shaping(obs, actions, rewards, obs2, terminated)
        else:
            learned = shaping(obs, actions, rewards, obs2)
        # features(obs2), q_values of them and update, in one call where it can be.
        feats2, _, res = agent.observe(feats, q, actions, learned, obs2, terminated, active)
        ep_return += rewards
        if shaping is not None:
            ep_shaped += learned
        # Lengths in the simulator's steps: a control-period wrapper (control_period.py)
        # takes several per decision and says how many.
        counts = getattr(env, 'last_step_counts', None)
        ep_len += 1 if counts is None else counts
        ep_decisions += 1
        ep_unchanged += res.greedy_unchanged
        restart = terminated | truncated
        any_restart = np.count_nonzero(restart) > 0
        ended = restart & active if any_restart else restart
        if any_restart and np.count_nonzero(ended):
            idx = np.flatnonzero(ended)
            k = done_eps[idx]
            frac = ep_unchanged / np.maximum(ep_decisions, 1)
            log.returns[idx, k] = ep_return[idx]
            if log.shaped_returns is not None:
                log.shaped_returns[idx, k] = ep_shaped[idx]
            log.lengths[idx, k] = ep_len[idx]
            log.reached[idx, k] = terminated[idx]
            log.dims[idx, k] = agent.current_dim[idx]
            log.unchanged[idx, k] = frac[idx]
            agent.end_episodes(ended, frac)
            done_eps[idx] += 1
            ep_return[idx] = 0.0
            ep_shaped[idx] = 0.0
            ep_len[idx] = 0
            ep_decisions[idx] = 0
            ep_unchanged[idx] = 0
            if progress is not None:
                progress(idx.size)
            active = done_eps < episodes
        stepped = obs2
        if any_restart:
            obs2 = env.reset_where(restart)
            feats2 = agent.features(obs2)  # levels may have changed: recompute for all
            q = agent.q_values(feats2)
        else:
            q = res.q_next
        feats = feats2
        obs = obs2  # the state the next action is taken in (restarted copies: their start)
        if observer is not None and observer(stepped, rewards, terminated, truncated, obs2):
            break
        if snapshot is not None:
            st.obs, st.feats, st.q = obs, feats, q
            snapshot(st)
    return log


def empty_log(b: int, episodes: int, shaped: bool = False) -> TrainingLog:
    """A log of ``b`` runs x ``episodes`` episodes, all zero (with a shaped-return array
    if ``shaped``), filled in as the episodes end."""
    return TrainingLog(np.zeros((b, episodes)), np.zeros((b, episodes), dtype=np.int64),
                       np.zeros((b, episodes), dtype=bool),
                       np.zeros((b, episodes), dtype=np.int64), np.zeros((b, episodes)),
                       np.zeros((b, episodes)) if shaped else None)


def _start(agent: ReuseAgent, obs: np.ndarray, episodes: int, shaped: bool) -> TrainState:
    """A new run's loop state, in the first reset's states ``obs``."""
    b = agent.num_learners
    feats = agent.features(obs)
    return TrainState(episodes, empty_log(b, episodes, shaped), np.zeros(b, dtype=np.int64),
                      np.zeros(b), np.zeros(b), np.zeros(b, dtype=np.int64),
                      np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.int64), obs, feats,
                      agent.q_values(feats))


def greedy_lengths(agent: ReuseAgent, env: Any, starts: np.ndarray, *,
                   seed: int = 0) -> np.ndarray:
    """Episode length (steps) of each learner's greedy policy from each fixed start, (B, S).

    Epsilon 0, no learning, the learner left exactly as it was: no update, the rows it looks
    at not recorded as seen, and ties between greedy actions broken by a generator of this
    call's own (seeded by ``seed``), not the agent's. ``env`` is a vector env of B copies with
    ``reset_to(states)`` (the arm's); ``starts`` (S, ...) are its start states, each given to
    every copy. An episode ends as in training (a fall, or ``env.max_episode_steps``).
    """
    b = agent.num_learners
    if env.num_envs != b:
        msg = f'env has {env.num_envs} copies but the agent has {b} learners'
        raise ConfigError(msg)
    rng = np.random.default_rng(seed)
    out = np.zeros((b, len(starts)), dtype=np.int64)
    for k, start in enumerate(starts):
        obs = env.reset_to(np.repeat(np.asarray(start)[None], b, axis=0))
        done = np.zeros(b, dtype=bool)
        length = np.zeros(b, dtype=np.int64)
        while not done.all():
            q = agent.q_values(agent.features(obs, touch=False))
            best = q == q.max(axis=1, keepdims=True)
            actions = np.argmax(rng.random(q.shape) * best, axis=1)
            obs, _, terminated, truncated = env.step(actions)
            counts = getattr(env, 'last_step_counts', None)
            length += ~done if counts is None else np.where(done, 0, counts)
            ended = terminated | truncated
            done |= ended
            if ended.any() and not done.all():
                obs = env.reset_where(ended)  # a finished copy keeps stepping, ignored
        out[:, k] = length
    return out
