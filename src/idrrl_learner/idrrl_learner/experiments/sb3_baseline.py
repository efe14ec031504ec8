"""A peer the field knows beside IDRRL: Stable-Baselines3's DQN, through the Gymnasium interface.

A condition of algorithm ``'sb3-dqn'`` trains one SB3 DQN per run on the experiment's domain
(``gym.make('idrrl/<domain>-v0')``, idrrl_learner.gymnasium_envs) for the experiment's number of
episodes, and logs each episode as the project's learners do (return, length, goal reached), so
that the summary, the curves and the claims treat it like any other condition.

Its settings are RL Baselines3 Zoo's tuned DQN for Gymnasium's MountainCar-v0 (the nearest task
with published tuned settings): a 256-256 MLP, learning rate 4e-3, batch 128, a 10,000-step
buffer, learning from step 1,000, gamma 0.98, 8 gradient steps every 16 steps, the target net
updated every 600 steps, and epsilon from 1 to 0.07 over the first 24,000 steps (the zoo's 0.2 of
its 120,000-step budget). Each run is seeded (``settings.seed + run``) and uses one torch thread
(the runs of a condition are sequential; on two cores torch's own pool made them ~10x slower).
"""

from __future__ import annotations

import time
from typing import Any

from idrrl_learner.errors import ConfigError
from idrrl_learner.runner import TrainingLog, empty_log

ALGO = 'sb3-dqn'
# RL Baselines3 Zoo, hyperparams/dqn.yml, MountainCar-v0.
DQN_SETTINGS: dict[str, Any] = {
    'learning_rate': 4e-3, 'batch_size': 128, 'buffer_size': 10_000, 'learning_starts': 1000,
    'gamma': 0.98, 'target_update_interval': 600, 'train_freq': 16, 'gradient_steps': 8,
    'exploration_final_eps': 0.07, 'policy_kwargs': {'net_arch': [256, 256]},
}
EXPLORATION_STEPS = 24_000   # 0.2 x the zoo's 1.2e5 steps


def _imports() -> tuple[Any, Any, Any]:
    try:
        import gymnasium as gym
        import stable_baselines3 as sb3
        import torch
    except ImportError as err:
        msg = (f'the {ALGO} condition needs gymnasium and stable-baselines3 '
               f'(requirements.txt): {err}')
        raise ConfigError(msg) from err
    return gym, sb3, torch


def run_sb3_condition(domain: str, runs: int, episodes: int, max_episode_steps: int,
                      seed: int, env_kwargs: dict[str, Any], quick: bool = False,
                      progress: Any = None) -> tuple[TrainingLog, float]:
    """Train ``runs`` SB3 DQNs for ``episodes`` episodes each; per-episode log and seconds."""
    gym, sb3, torch = _imports()
    from stable_baselines3.common.callbacks import BaseCallback

    from idrrl_learner import gymnasium_envs

    log = empty_log(runs, episodes)

    class Episodes(BaseCallback):
        """Logs each finished episode; stops learning after ``episodes``."""

        def __init__(self, run: int) -> None:
            super().__init__()
            self.run, self.k, self.ret, self.len = run, 0, 0.0, 0

        def _on_step(self) -> bool:
            self.ret += float(self.locals['rewards'][0])
            self.len += 1
            if self.locals['dones'][0]:
                info = self.locals['infos'][0]
                log.returns[self.run, self.k] = self.ret
                log.lengths[self.run, self.k] = self.len
                log.reached[self.run, self.k] = not info.get('TimeLimit.truncated', False)
                self.k += 1
                self.ret, self.len = 0.0, 0
                if progress is not None:
                    progress(1)
            return self.k < episodes

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        for run in range(runs):
            env = gym.make(gymnasium_envs.env_id(domain), max_episode_steps=max_episode_steps,
                           **env_kwargs)
            budget = episodes * max_episode_steps
            settings = dict(DQN_SETTINGS)
            if quick:
                settings.update(learning_starts=50, buffer_size=1000)
            model = sb3.DQN('MlpPolicy', env, seed=seed + run, verbose=0, device='cpu',
                            exploration_fraction=min(1.0, EXPLORATION_STEPS / budget),
                            **settings)
            cb = Episodes(run)
            model.learn(total_timesteps=budget, callback=cb)
            if cb.k < episodes:  # cannot happen: the budget holds every episode at its limit
                msg = f'{ALGO} run {run}: {cb.k} of {episodes} episodes within {budget} steps'
                raise RuntimeError(msg)
            log.dims[run] = env.observation_space.shape[0]
            env.close()
    finally:
        torch.set_num_threads(threads)
    return log, time.perf_counter() - t0
