"""The Mario domain on the real NES emulator: worker processes under .venv-mario stepped as a
VectorEnv, and how they fail.

Needs ``.venv-mario`` (``make mario-setup``: Python 3.13 with nes-py and gym-super-mario-bros);
where it is missing the emulator tests skip and say what is missing. Marked slow (the study
lane): each test starts emulator processes (about 1 s each) and runs them for hundreds of steps.
"""

from __future__ import annotations

import os
import signal
import sys

import numpy as np
import pytest

from idrrl_learner.domains import make_env, make_vector_env
from idrrl_learner.domains.mario import (
    MarioEnv,
    MarioSetupError,
    MarioVectorEnv,
    MarioWorkerError,
    emulator_missing,
    find_worker_python,
)
from idrrl_learner.domains.mario import ram as m
from idrrl_learner.domains.mario import worker as proto

pytestmark = pytest.mark.slow




MISSING = emulator_missing()
needs_emulator = pytest.mark.skipif(MISSING is not None, reason=f'Mario emulator: {MISSING}')

RIGHT_RUN = m.ACTION_NAMES.index('right+run')
NONE = m.ACTION_NAMES.index('none')


def _alive(pid: int) -> bool:
    """Whether ``pid`` exists at all (a zombie still does: only a reaped process is gone)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@needs_emulator
def test_vector_of_two_workers_runs_hundreds_of_steps() -> None:
    rng = np.random.default_rng(0)
    with make_vector_env('mario', 2, max_episode_steps=150) as env:
        assert isinstance(env, MarioVectorEnv) and env.spec.name == 'mario'
        assert [h['nes_py'] for h in env.hello] == ['9.0.1', '9.0.1']
        assert [h['gym_super_mario_bros'] for h in env.hello] == ['9.1.0', '9.1.0']
        assert len(set(env.pids)) == 2
        obs = env.reset(seed=1)
        ends = 0
        xs = [env.x_pos.copy()]
        for _ in range(300):
            obs, reward, term, trunc = env.step(rng.integers(0, m.N_ACTIONS, 2))
            assert obs.shape == (2, 10) and np.all(obs == np.round(obs))
            assert np.all(obs >= env.spec.state_low) and np.all(obs <= env.spec.state_high)
            # every reward is a sum of the thesis's event rewards
            assert np.allclose(reward, env.last_events @ np.array(m.EVENT_REWARDS))
            xs.append(env.x_pos.copy())
            done = term | trunc
            if done.any():
                ends += int(done.sum())
                env.reset_where(done)
        assert ends >= 2  # 300 steps, episodes of at most 150
        assert np.ptp(np.array(xs), axis=0).min() > 16  # both Marios moved
    assert not any(_alive(p) for p in env.pids)


@needs_emulator
def test_running_right_moves_mario_right() -> None:
    with MarioEnv(stages=[(1, 1)], modes=[m.SMALL]) as env:
        obs, info = env.reset(seed=0)
        names = m.FEATURE_NAMES
        assert obs[names.index('direction')] == 4 and obs[names.index('on_ground')] == 1
        assert info['stage'] == (1, 1) and info['start_mode'] == 0
        x0 = info['x_pos']
        for _ in range(30):
            obs, reward, term, trunc, info = env.step(RIGHT_RUN)
            assert not term and not trunc and reward == 0.0
        assert info['x_pos'] > x0 + 40
        assert obs[names.index('direction')] == 5


@needs_emulator
@pytest.mark.parametrize('mode', [m.SMALL, m.LARGE, m.FIRE])
def test_start_mode_is_the_emulators_mode(mode: int) -> None:
    with MarioEnv(stages=[(1, 1)], modes=[mode], record_ram=True) as env:
        obs, _ = env.reset(seed=0)
        for _ in range(5):
            obs, *_ = env.step(NONE)
        assert obs[m.FEATURE_NAMES.index('mode')] == mode
        assert obs[m.FEATURE_NAMES.index('can_shoot')] == (mode == m.FIRE)
        assert env.vector.last_ram[0, m.PLAYER_STATUS] == mode


@needs_emulator
def test_large_start_is_hurt_not_killed_by_the_first_goomba() -> None:
    # the start mode written into RAM is the game's own: a large Mario survives a goomba
    with MarioEnv(stages=[(1, 1)], modes=[m.LARGE]) as env:
        env.reset(seed=0)
        events = m.MarioEvents()
        info: dict[str, object] = {}
        for _ in range(400):
            act = RIGHT_RUN if int(env.vector.x_pos[0]) < 200 else NONE
            _, _, term, _, info = env.step(act)
            events = m.add_events(events, info['events'])  # type: ignore[arg-type]
            if events.hurt or term:
                break
        assert events.hurt == 1 and events.died == 0 and not term


@needs_emulator
def test_same_seed_same_episode_and_random_stages() -> None:
    stages = [(1, 1), (1, 2), (2, 1)]
    with MarioVectorEnv(1, stages=stages, record_ram=True) as env:
        runs = []
        for _ in range(2):
            env.reset(seed=7)
            traj = [env.stage[0]]
            for a in [RIGHT_RUN] * 20 + [NONE] * 5:
                obs, r, *_ = env.step(np.array([a]))
                traj.append((obs.tobytes(), float(r[0]), int(env.x_pos[0])))
            runs.append(traj)
        assert runs[0] == runs[1]
        seen = set()
        for seed in range(8):
            env.reset(seed=seed)
            seen.add(env.stage[0])
            assert m.stage_of(env.last_ram[0]) == env.stage[0]  # the emulator is on that stage
        assert len(seen) >= 2 and seen <= set(stages)


@needs_emulator
def test_frames_are_downscaled_screens() -> None:
    with MarioVectorEnv(1, stages=[(1, 1)], frames=True, frame_stride=4) as env:
        env.reset(seed=0)
        frame = env.last_frames[0]
        assert frame is not None and frame.shape == (60, 64, 3) and frame.dtype == np.uint8
        assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3  # sky, ground, Mario, ...


@needs_emulator
def test_a_killed_worker_raises_a_named_error_and_leaves_no_zombie() -> None:
    env = MarioVectorEnv(2, stages=[(1, 1)])
    pids = env.pids
    env.reset(seed=0)
    os.kill(pids[1], signal.SIGKILL)
    with pytest.raises(MarioWorkerError, match=r'Mario worker 1 \(pid \d+\) .*(died|pipe)'):
        for _ in range(10):
            env.step(np.array([NONE, NONE]))
    assert env.closed
    assert not any(_alive(p) for p in pids)
    with pytest.raises(Exception, match='closed'):
        env.reset(seed=0)


@needs_emulator
def test_an_emulator_error_is_reported_with_its_text() -> None:
    env = MarioVectorEnv(1, stages=[(1, 1)])
    pid = env.pids[0]
    # a step before any reset: the worker's emulator refuses it and the worker exits
    with pytest.raises(MarioWorkerError, match='failed in the emulator: .*step before reset'):
        env._exchange({0: proto.REQUEST.pack(proto.STEP, 0, 0, 0, 0)})
    assert env.closed and not _alive(pid)


@needs_emulator
def test_registry_builds_the_single_env() -> None:
    env = make_env('mario', stages=[(1, 1)])
    try:
        assert isinstance(env, MarioEnv)
        assert env.spec.n_actions == 12 and env.spec.state_names == m.FEATURE_NAMES
        assert env.spec.r_max == 1024
    finally:
        env.close()


# --- no emulator needed: what is missing is named -----------------------------------------------

def test_an_interpreter_without_the_emulator_is_named() -> None:
    # this Python (the learner's) has numpy but neither nes_py nor gym_super_mario_bros
    with pytest.raises(MarioSetupError, match=r'cannot run the emulator: ModuleNotFoundError.*'
                                              r'make mario-setup'):
        MarioVectorEnv(1, python=sys.executable, timeout_s=60)


def test_a_wrong_explicit_interpreter_is_named(monkeypatch: pytest.MonkeyPatch,
                                               tmp_path: os.PathLike[str]) -> None:
    monkeypatch.setenv('IDRRL_MARIO_PYTHON', os.path.join(tmp_path, 'python3.13'))
    with pytest.raises(MarioSetupError, match='IDRRL_MARIO_PYTHON=.* is not an executable'):
        find_worker_python()


@pytest.mark.parametrize(('kw', 'match'), [
    ({'stages': [(9, 1)]}, 'stages must be'),
    ({'modes': [3]}, 'modes must be'),
    ({'frame_skip': 0}, 'frame_skip'),
])
def test_bad_arguments_are_refused_before_any_worker_starts(kw: dict[str, object],
                                                            match: str) -> None:
    with pytest.raises(Exception, match=match):
        MarioVectorEnv(1, python=sys.executable, **kw)  # type: ignore[arg-type]


@needs_emulator
def test_the_gymnasium_env_passes_the_checker_and_closes_its_worker() -> None:
    """idrrl/mario-v0 like every domain (test_gymnasium_envs.py): Gymnasium's checker, the
    registered episode length, and close() ending the emulator worker at once."""
    import warnings

    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    from idrrl_learner import gymnasium_envs  # noqa: F401  (registers the ids)

    env = gym.make('idrrl/mario-v0')
    pids = env.unwrapped._env.vector.pids
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        # observation_space leaves every domain but Mountain Car's and the mazes' unbounded
        warnings.filterwarnings('ignore', message=r'.*Box observation space (min|max)imum '
                                r'value is (-)?infinity')
        check_env(env.unwrapped, skip_render_check=True)
    assert env.spec is not None
    assert env.spec.max_episode_steps == make_env('mario').spec.max_episode_steps
    env.close()
    assert pids and not any(_alive(p) for p in pids)
