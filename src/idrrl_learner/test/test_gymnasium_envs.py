"""Every domain as a registered Gymnasium environment (idrrl_learner.gymnasium_envs)."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from idrrl_learner import gymnasium_envs as ge
from idrrl_learner.domains import known_domains, make_env
from idrrl_learner.errors import ConfigError

# The swimmers of every length share one class: 3 and 6 links (the thesis's) stand for them.
# Mario's emulator workers need .venv-mario: its checker test is in test_mario_worker.py.
IDS = [i for i in ge.IDS if ('swimmer' not in i or any(f'swimmer{n}' in i for n in (3, 6)))
       and i != 'idrrl/mario-v0']


def test_every_domain_has_an_id() -> None:
    assert sorted(ge.IDS) == sorted(ge.env_id(d) for d in known_domains())
    assert {'idrrl/mc3d-v0', 'idrrl/arm-v0', 'idrrl/arm-code-v0', 'idrrl/maze-code-v0',
            'idrrl/swimmer6-body-v0'} <= set(ge.IDS)


@pytest.mark.parametrize('eid', IDS)
def test_each_env_passes_gymnasiums_checker(eid: str) -> None:
    env = gym.make(eid)
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # a checker warning is a failure here, except:
        if not env.unwrapped.domain.startswith(('mc', 'maze')):
            # the deliberate unbounded spaces of the swimmers and the arm (module docstring)
            warnings.filterwarnings('ignore', message=r'.*Box observation space (min|max)imum '
                                    r'value is (-)?infinity')
        check_env(env.unwrapped, skip_render_check=True)
    assert env.spec is not None and env.spec.max_episode_steps == make_env(
        env.unwrapped.domain).spec.max_episode_steps
    env.close()


@pytest.mark.parametrize('eid', [i for i in IDS if i.startswith(('idrrl/mc', 'idrrl/maze'))])
def test_bounded_domains_keep_every_observation_in_the_space(eid: str) -> None:
    env = gym.make(eid)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=3)
    for _ in range(3000):
        assert env.observation_space.contains(obs), obs
        obs, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:
            obs, _ = env.reset()


def test_same_trajectory_as_the_projects_env() -> None:
    env = gym.make('idrrl/swimmer3-v0')
    own = make_env('swimmer3')
    a, _ = env.reset(seed=11)
    b, _ = own.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(200):
        np.testing.assert_array_equal(a, b)
        act = int(rng.integers(9))
        a, ra, ta, _, _ = env.step(act)
        b, rb, tb, _, _ = own.step(act)
        assert (ra, ta) == (rb, tb)


def test_gymnasiums_time_limit_truncates_at_the_registered_or_given_length() -> None:
    env = gym.make('idrrl/mc3d-v0', max_episode_steps=7)
    env.reset(seed=0)
    steps = [env.step(2)[3] for _ in range(7)]
    assert steps == [False] * 6 + [True]
    # Longer than the domain's own 1,000: the domain's limit no longer cuts it at 1,000.
    env = gym.make('idrrl/mc3d-v0', max_episode_steps=1200)
    env.reset(seed=0)
    length = 0
    for length in range(1, 1201):  # noqa: B007 (its last value is the episode's length)
        _, _, term, trunc, _ = env.step(2)   # the no-op: never reaches the goal
        assert not term
        if trunc:
            break
    assert length == 1200
    with pytest.raises(ConfigError, match='max_episode_steps=N'):
        ge.DomainEnv('mc3d', max_episode_steps=5)


def test_bad_actions_and_options_are_refused_by_name() -> None:
    env = gym.make('idrrl/mc3d-v0').unwrapped
    env.reset(seed=0)
    with pytest.raises(ConfigError, match=r'action 9 is not in 0\.\.4'):
        env.step(9)
    with pytest.raises(ConfigError, match='takes no options'):
        env.reset(seed=0, options={'x': 1})
    with pytest.raises(ConfigError, match='no render modes'):
        ge.DomainEnv('mc3d', render_mode='human')


def test_the_vector_entry_point_autoresets_in_the_same_step() -> None:
    envs = gym.make_vec('idrrl/mc3d-v0', num_envs=4, vectorization_mode='vector_entry_point',
                        max_episode_steps=5)
    assert isinstance(envs, ge.DomainVectorEnv)
    obs, _ = envs.reset(seed=2)
    assert obs.shape == (4, 4) and envs.single_action_space.n == 5
    for t in range(1, 6):
        obs, rew, term, trunc, infos = envs.step(np.zeros(4, dtype=np.int64))
        assert rew.shape == (4,) and trunc.all() == (t == 5)
    assert trunc.all() and infos['_final_obs'].all()
    final = np.stack(list(infos['final_obs']))
    assert not np.allclose(final, obs)  # restarted: the returned obs are the new starts
    assert all(envs.single_observation_space.contains(o) for o in obs)
    with pytest.raises(ConfigError, match='actions must be 4 ints'):
        envs.step(np.full(4, 7))


def test_stable_baselines3_dqn_trains_through_the_interface() -> None:
    sb3 = pytest.importorskip('stable_baselines3')
    import torch

    threads = torch.get_num_threads()
    # One thread: on a busy 2-core machine torch's default pool makes 2,000 steps take
    # minutes instead of seconds (measured: 159 s against 12 s).
    torch.set_num_threads(1)
    try:
        _train_dqn(sb3, torch)
    finally:
        torch.set_num_threads(threads)


# 4 episodes of 200 steps: 200 steps to fill the buffer, then a gradient step every 4 (150) and
# the target network copied every 250; each layer changes at the first gradient step already.
DQN_STEPS = 800


def _train_dqn(sb3: Any, torch: Any) -> None:
    torch.manual_seed(0)
    env = gym.make('idrrl/mc3d-v0', max_episode_steps=200)
    model = sb3.DQN('MlpPolicy', env, learning_starts=200, buffer_size=5000,
                    train_freq=4, target_update_interval=250, seed=0, verbose=0,
                    device='cpu')
    before = [p.detach().clone() for p in model.q_net.parameters()]
    model.learn(total_timesteps=DQN_STEPS)
    assert model.num_timesteps == DQN_STEPS
    assert model.replay_buffer.size() == DQN_STEPS
    stored = model.replay_buffer.observations[:DQN_STEPS, 0]
    assert all(env.observation_space.contains(o.astype(np.float64)) for o in stored[::50])
    changed = [not torch.equal(a, b) for a, b in zip(before, model.q_net.parameters(),
                                                      strict=True)]
    assert all(changed)  # it learned (gradient steps on every layer)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))
