"""Demonstrations: collection with acceptance rules, atomic save, careful load."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from idrrl_learner.atomic import FILE_MODE, atomic_open, atomic_write_bytes
from idrrl_learner.demonstrations import (
    BAD,
    GOOD,
    RANDOM,
    AcceptRule,
    Demonstrations,
    Policy,
    collect,
    random_policy,
)
from idrrl_learner.domains.mountain_car import MountainCarEnv
from idrrl_learner.errors import ConfigError, DemonstrationError


def pump_policy(n_axes: int) -> Policy:
    def policy(obs: np.ndarray, rng: np.random.Generator) -> int:
        pos, vel = obs[:n_axes], obs[n_axes:]
        axis = int(np.argmin(np.where(pos >= 0.5, np.inf, np.abs(vel))))
        return 2 * axis + (2 if vel[axis] >= 0.0 else 1)

    return policy


def small_demos(n_states: int = 123, seed: int = 0) -> Demonstrations:
    env = MountainCarEnv(n_axes=2, max_episode_steps=50)
    return collect(env, random_policy(5), n_states, seed=seed, accept=RANDOM)


@pytest.mark.parametrize('n_states', [1, 50, 51, 52, 123, 1000])
def test_collect_gathers_exactly_n_states(n_states: int) -> None:
    demos = small_demos(n_states)
    assert len(demos) == n_states
    assert demos.states.shape == (n_states, 4)
    assert demos.state_dim == 4
    assert demos.domain == 'mc3d'
    assert demos.quality == 'random'
    counts = np.bincount(demos.episode_index)
    assert counts.sum() == n_states
    assert demos.n_episodes == len(counts)
    # Whole episodes (T steps, T + 1 states) except the last, which may be cut short.
    length = demos.episode_length
    np.testing.assert_array_equal(counts[:-1], length[:-1] + 1)
    assert 1 <= counts[-1] <= length[-1] + 1
    # A random start can be close enough to the goal for a random walk to reach it.
    assert np.all(length <= 50)
    np.testing.assert_array_equal(demos.reached_goal, length < 50)
    expected = np.where(demos.reached_goal, -(length - 1) + 100.0, -length.astype(float))
    np.testing.assert_array_equal(demos.episode_return, expected)


def test_collected_states_are_the_trajectory() -> None:
    demos = small_demos(120)
    first = demos.episode_states(0)
    assert first.shape == (51, 4)
    # Consecutive states differ by one step of the dynamics: x' - x == v' on every axis
    # (the walls are the only exception, and a clipped step shows as a smaller |dx|).
    dx = np.diff(first[:, :2], axis=0)
    v_next = first[1:, 2:]
    clipped = np.isclose(first[1:, :2], -1.2) | np.isclose(first[1:, :2], 0.6)
    np.testing.assert_allclose(dx[~clipped], v_next[~clipped], atol=1e-12)


def test_collect_is_deterministic_by_seed() -> None:
    a, b, c = small_demos(200, seed=3), small_demos(200, seed=3), small_demos(200, seed=4)
    np.testing.assert_array_equal(a.states, b.states)
    assert not np.array_equal(a.states, c.states)


def test_accept_rule_filters_episodes() -> None:
    env = MountainCarEnv(n_axes=1, start='random', max_episode_steps=1000)
    everything = collect(env, pump_policy(1), 3000, seed=1)
    assert everything.quality == 'unlabelled'
    assert everything.episode_length.max() > 80  # so that the rule below has work to do
    short = AcceptRule('short', need_goal=True, max_steps=80)
    kept = collect(env, pump_policy(1), 3000, seed=1, accept=short)
    assert kept.quality == 'short'
    assert np.all(kept.episode_length <= 80)
    assert kept.reached_goal.all()
    assert len(kept) == 3000


def test_good_demonstrations_from_a_good_policy() -> None:
    env = MountainCarEnv(n_axes=2, start='valley', max_episode_steps=1000)
    demos = collect(env, pump_policy(2), 2000, seed=0, accept=GOOD)
    assert demos.quality == 'good'
    assert demos.reached_goal.all()
    assert np.all(demos.episode_length <= 300)
    np.testing.assert_array_equal(demos.episode_return, -(demos.episode_length - 1) + 100.0)


def test_acceptance_rules_follow_the_thesis() -> None:
    assert GOOD(300, True) and GOOD(1, True)
    assert not GOOD(301, True) and not GOOD(100, False)
    assert BAD(500, True) and BAD(1000, True)
    assert not BAD(499, True) and not BAD(1001, True) and not BAD(700, False)
    assert RANDOM(5, False) and RANDOM(5000, True)


def test_collect_gives_up_after_max_episodes() -> None:
    env = MountainCarEnv(n_axes=1, max_episode_steps=10)
    with pytest.raises(
        DemonstrationError,
        match='collected only 0 of 10 states from 0 accepted episodes in 3 episodes',
    ):
        collect(
            env, random_policy(3), 10, seed=0, accept=lambda length, goal: False, max_episodes=3
        )
    with pytest.raises(DemonstrationError, match='collected only 22 of 100 states from 2'):
        collect(env, random_policy(3), 100, seed=0, max_episodes=2)


def test_collect_checks_its_arguments() -> None:
    env = MountainCarEnv(n_axes=1, max_episode_steps=10)
    with pytest.raises(ConfigError, match='n_states must be an int >= 1, got 0'):
        collect(env, random_policy(3), 0, seed=0)
    with pytest.raises(ConfigError, match='n_actions must be >= 1, got 0'):
        random_policy(0)


def test_save_load_round_trip(tmp_path: Path) -> None:
    demos = small_demos(130)
    path = tmp_path / 'demos.npz'
    demos.save(path)
    back = Demonstrations.load(path)
    for name in ('states', 'episode_index', 'episode_return', 'episode_length', 'reached_goal'):
        a, b = getattr(demos, name), getattr(back, name)
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    assert (back.quality, back.domain) == (demos.quality, demos.domain)
    assert sorted(os.listdir(tmp_path)) == ['demos.npz']
    assert path.stat().st_mode & 0o777 == FILE_MODE


def test_save_uses_the_path_as_given(tmp_path: Path) -> None:
    path = tmp_path / 'demos.bin'
    small_demos(5).save(path)
    assert sorted(os.listdir(tmp_path)) == ['demos.bin']
    assert len(Demonstrations.load(path)) == 5


def test_save_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / 'demos.npz'
    small_demos(60).save(path)
    before = path.read_bytes()
    with pytest.raises(DemonstrationError, match='file exists'):
        small_demos(70).save(path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ['demos.npz']
    small_demos(70).save(path, overwrite=True)
    assert len(Demonstrations.load(path)) == 70


def test_load_missing_file(tmp_path: Path) -> None:
    path = tmp_path / 'nope.npz'
    with pytest.raises(DemonstrationError, match=r'nope\.npz: no such file'):
        Demonstrations.load(path)
    assert not path.exists()
    with pytest.raises(DemonstrationError, match='not a regular file'):
        Demonstrations.load(tmp_path)


@pytest.mark.parametrize(
    'content',
    [b'garbage bytes, not an archive' * 10, b'', b'PK\x03\x04' + b'\x00' * 40],
    ids=['garbage', 'empty', 'fake-zip'],
)
def test_load_corrupt_file_raises_and_leaves_it(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / 'bad.npz'
    path.write_bytes(content)
    with pytest.raises(DemonstrationError, match=r'bad\.npz: corrupt or unreadable'):
        Demonstrations.load(path)
    assert path.read_bytes() == content


def test_load_truncated_archive(tmp_path: Path) -> None:
    path = tmp_path / 'demos.npz'
    small_demos(300).save(path)
    data = path.read_bytes()
    cut = tmp_path / 'cut.npz'
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DemonstrationError, match=r'cut\.npz: corrupt or unreadable'):
        Demonstrations.load(cut)
    assert cut.read_bytes() == data[: len(data) // 2]


def test_load_npy_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / 'arr.npy'
    np.save(path, np.zeros(3))
    with pytest.raises(DemonstrationError, match=r'not an \.npz archive'):
        Demonstrations.load(path)


def _fields(demos: Demonstrations) -> dict[str, Any]:
    return {
        'magic': np.array('idrrl-demonstrations'),
        'format_version': np.array(1),
        'states': demos.states,
        'episode_index': demos.episode_index,
        'episode_return': demos.episode_return,
        'episode_length': demos.episode_length,
        'reached_goal': demos.reached_goal,
        'quality': np.array(demos.quality),
        'domain': np.array(demos.domain),
    }


def test_load_missing_fields_and_unknown_version(tmp_path: Path) -> None:
    fields = _fields(small_demos(20))
    path = tmp_path / 'partial.npz'
    np.savez_compressed(path, **{k: v for k, v in fields.items() if k != 'reached_goal'})
    with pytest.raises(DemonstrationError, match=r"partial\.npz: missing fields \['reached_goal'"):
        Demonstrations.load(path)
    path = tmp_path / 'future.npz'
    np.savez_compressed(path, **{**fields, 'format_version': np.array(99)})
    with pytest.raises(DemonstrationError, match=r'future\.npz: format version 99, expected 1'):
        Demonstrations.load(path)
    path = tmp_path / 'other.npz'
    np.savez_compressed(path, **{**fields, 'magic': np.array('something else')})
    with pytest.raises(DemonstrationError, match='not a demonstrations file'):
        Demonstrations.load(path)
    path = tmp_path / 'inconsistent.npz'
    np.savez_compressed(path, **{**fields, 'episode_index': fields['episode_index'] + 1})
    with pytest.raises(DemonstrationError, match=r'inconsistent\.npz: episode_index must start'):
        Demonstrations.load(path)
    path = tmp_path / 'objects.npz'
    np.savez_compressed(path, **{**fields, 'quality': np.array(['a', 1], dtype=object)})
    with pytest.raises(DemonstrationError, match=r'objects\.npz: corrupt or unreadable'):
        Demonstrations.load(path)


def test_empty_and_malformed_demonstrations_are_refused() -> None:
    empty = np.zeros(0, dtype=np.int64)
    with pytest.raises(DemonstrationError, match='at least one state'):
        Demonstrations(np.zeros((0, 4)), empty, np.zeros(0), empty, np.zeros(0, bool), 'r', 'd')
    one = np.zeros(1, dtype=np.int64)
    with pytest.raises(DemonstrationError, match='non-finite value in row 0'):
        Demonstrations(np.full((1, 2), np.nan), one, np.zeros(1), one, np.zeros(1, bool), 'r', 'd')
    with pytest.raises(DemonstrationError, match='has 3 states but length 1'):
        Demonstrations(
            np.zeros((3, 2)),
            np.zeros(3, np.int64),
            np.zeros(1),
            np.ones(1, np.int64),
            np.zeros(1, bool),
            'r',
            'd',
        )
    with pytest.raises(DemonstrationError, match='quality must be a non-empty string'):
        Demonstrations(np.zeros((1, 2)), one, np.zeros(1), one, np.zeros(1, bool), '', 'd')


def test_demonstrations_are_read_only() -> None:
    demos = small_demos(10)
    with pytest.raises(ValueError, match='read-only'):
        demos.states[0, 0] = 1.0


def test_atomic_write_leaves_no_temp_files_on_failure(tmp_path: Path) -> None:
    path = tmp_path / 'out.bin'
    with pytest.raises(RuntimeError, match='boom'), atomic_open(path) as handle:
        handle.write(b'partial')
        raise RuntimeError('boom')
    assert os.listdir(tmp_path) == []
    atomic_write_bytes(path, b'old')
    with pytest.raises(RuntimeError, match='boom'), atomic_open(path, overwrite=True) as handle:
        handle.write(b'new')
        raise RuntimeError('boom')
    assert path.read_bytes() == b'old'
    assert os.listdir(tmp_path) == ['out.bin']


def test_atomic_write_refuses_existing_and_replaces_when_asked(tmp_path: Path) -> None:
    path = tmp_path / 'out.txt'
    with atomic_open(path, 'w') as handle:
        handle.write('one')
    assert path.read_text() == 'one'
    with pytest.raises(FileExistsError, match='already exists'):
        atomic_write_bytes(path, b'two')
    assert path.read_text() == 'one'
    atomic_write_bytes(path, b'two', overwrite=True)
    assert path.read_bytes() == b'two'
    assert os.listdir(tmp_path) == ['out.txt']
    with pytest.raises(ValueError, match="mode must be 'wb' or 'w'"):
        with atomic_open(tmp_path / 'x', 'ab'):
            pass


def test_failed_demonstration_save_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def boom(*args: object, **kwargs: object) -> None:
        raise OSError('disk full')

    monkeypatch.setattr(np, 'savez_compressed', boom)
    with pytest.raises(DemonstrationError, match='disk full'):
        small_demos(10).save(tmp_path / 'demos.npz')
    assert os.listdir(tmp_path) == []
