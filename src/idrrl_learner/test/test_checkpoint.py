"""Checkpoints: exact round trips for every agent kind, mismatch and corruption errors, and
saves that fail without harming the previous checkpoint."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from idrrl_learner.agents import DRRLAgent, IDRRLAgent, QLearningAgent, ReuseAgent
from idrrl_learner.checkpoint import FORMAT_VERSION, load_agent, save_agent
from idrrl_learner.config import DRRLConfig, IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains import make_vector_env
from idrrl_learner.errors import CheckpointError, IdrrlError
from idrrl_learner.reducers import Reducer, make_reducer
from idrrl_learner.runner import train

# Small tables (5^4 * 4 = 2,500 rows) keep the files and the tests small.
Q_CFG = QLearningConfig(tiles=TileCodingConfig(n_tilings=4, intervals=4))
STEPS = 120


@pytest.fixture(scope='module')
def reducer() -> Reducer:
    rng = np.random.default_rng(0)
    spec = make_vector_env('mc3d', 1).spec
    states = rng.uniform(spec.state_low, spec.state_high, size=(2000, 4))
    return make_reducer('pca').fit(states)


def make_agent(kind: str, reducer: Reducer, b: int = 3, seed: int = 4,
               cfg: Any = None) -> ReuseAgent:
    spec = make_vector_env('mc3d', b, max_episode_steps=STEPS).spec
    if kind == 'q':
        return QLearningAgent(spec, cfg or Q_CFG, b, seed)
    if kind == 'drrl':
        return DRRLAgent(spec, cfg or DRRLConfig(q=Q_CFG, d=3), reducer, b, seed)
    return IDRRLAgent(spec, cfg or IDRRLConfig(q=Q_CFG, max_episodes_per_dim=2), reducer, b,
                      seed)


def trained(kind: str, reducer: Reducer, episodes: int = 3) -> ReuseAgent:
    agent = make_agent(kind, reducer)
    train(agent, make_vector_env('mc3d', agent.num_learners, max_episode_steps=STEPS),
          episodes, seed=9)
    return agent


def next_actions(agent: ReuseAgent, n: int = 30) -> np.ndarray:
    rng = np.random.default_rng(123)
    spec = agent.spec
    out = []
    for _ in range(n):
        s = rng.uniform(spec.state_low, spec.state_high, size=(agent.num_learners, 4))
        out.append(agent.select(agent.q_values(agent.features(s))))
    return np.stack(out)


@pytest.fixture(params=['q', 'drrl', 'idrrl'])
def kind(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope='module')
def saved_bytes(tmp_path_factory: pytest.TempPathFactory, reducer: Reducer) -> bytes:
    """A trained IDRRL agent's checkpoint, trained and saved once for the module (training is
    seeded: every test would save the same bytes)."""
    path = save_agent(trained('idrrl', reducer), tmp_path_factory.mktemp('ckpt') / 'agent.npz')
    return path.read_bytes()


@pytest.fixture
def saved(tmp_path: Path, saved_bytes: bytes) -> Path:
    """That checkpoint as a file of the test's own, alone in its directory."""
    path = tmp_path / 'agent.npz'
    path.write_bytes(saved_bytes)
    return path


def rewrite(src: Path, dst: Path, **changes: Any) -> Path:
    """Copy a checkpoint with some arrays replaced (``meta`` may be given as a dict)."""
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files}
    for key, value in changes.items():
        if key == 'meta' and isinstance(value, dict | list):
            value = np.array(json.dumps(value))
        arrays[key] = value
    with open(dst, 'wb') as fh:
        np.savez(fh, **arrays)
    return dst


def meta_of(path: Path) -> dict[str, Any]:
    with np.load(path) as data:
        return dict(json.loads(str(data['meta'])))


# --- round trips --------------------------------------------------------------------------------

def test_round_trip_restores_everything(kind: str, reducer: Reducer, tmp_path: Path) -> None:
    agent = trained(kind, reducer)
    assert any(np.any(level.weights != 0) for level in agent.levels)
    if kind == 'idrrl':
        assert agent.level_of.max() > 0   # the forced rises happened
    path = save_agent(agent, tmp_path / f'{kind}.npz')
    cfg = agent.cfg  # type: ignore[attr-defined]
    loaded = load_agent(path, expected_config=cfg, expected_spec=agent.spec)
    assert type(loaded) is type(agent)
    assert loaded.cfg == cfg  # type: ignore[attr-defined]
    assert loaded.dims == agent.dims
    assert loaded.num_learners == agent.num_learners and loaded.seed == agent.seed
    assert loaded.r_max == agent.r_max
    for a, b in zip(agent.levels, loaded.levels, strict=True):
        assert b.weights.dtype == a.weights.dtype
        np.testing.assert_array_equal(b.weights, a.weights)
        assert b.coder.hashed == a.coder.hashed and b.coder.n_rows == a.coder.n_rows
    np.testing.assert_array_equal(loaded.level_of, agent.level_of)
    np.testing.assert_array_equal(loaded.episodes_in_level, agent.episodes_in_level)
    states = np.random.default_rng(1).uniform(agent.spec.state_low, agent.spec.state_high,
                                              size=(50, 4))
    np.testing.assert_array_equal(loaded.reducers[0].transform(states, 4),
                                  agent.reducers[0].transform(states, 4))
    # Same RNG state and values: the next exploratory actions are the same.
    np.testing.assert_array_equal(next_actions(loaded), next_actions(agent))


def test_training_resumes_identically_after_loading(kind: str, reducer: Reducer,
                                                    tmp_path: Path) -> None:
    agent = trained(kind, reducer)
    loaded = load_agent(save_agent(agent, tmp_path / 'a.npz'))
    logs = [train(a, make_vector_env('mc3d', 3, max_episode_steps=STEPS), 2, seed=21)
            for a in (agent, loaded)]
    for field in ('returns', 'lengths', 'dims', 'unchanged'):
        np.testing.assert_array_equal(getattr(logs[0], field), getattr(logs[1], field))
    for a, b in zip(agent.levels, loaded.levels, strict=True):
        np.testing.assert_array_equal(a.weights, b.weights)


def test_hashed_float32_tables_round_trip(reducer: Reducer, tmp_path: Path) -> None:
    # 7^3 * 8 = 2,744 and 7^4 * 8 = 19,208 tiles: both levels hashed into 2,048 rows.
    tiles = TileCodingConfig(n_tilings=8, intervals=6, memory_size=2048, hash_seed=5,
                             weight_dtype='float32')
    cfg = IDRRLConfig(q=QLearningConfig(tiles=tiles), start_dim=3)
    agent = make_agent('idrrl', reducer, cfg=cfg)
    assert all(level.coder.hashed for level in agent.levels)
    train(agent, make_vector_env('mc3d', 3, max_episode_steps=STEPS), 2, seed=3)
    loaded = load_agent(save_agent(agent, tmp_path / 'h.npz'))
    for a, b in zip(agent.levels, loaded.levels, strict=True):
        assert b.weights.dtype == np.float32
        np.testing.assert_array_equal(a.weights, b.weights)
    s = np.random.default_rng(2).uniform(-1, 0.5, size=(3, 4))
    # The hash is rebuilt from hash_seed: the same rows are addressed after loading.
    for fa, fb in zip(agent.features(s).tiles, loaded.features(s).tiles, strict=True):
        np.testing.assert_array_equal(fa, fb)


def test_numpy_scalar_seed_can_be_saved(reducer: Reducer, tmp_path: Path) -> None:
    agent = make_agent('q', reducer, seed=np.int64(7))  # type: ignore[arg-type]
    loaded = load_agent(save_agent(agent, tmp_path / 'np.npz'))
    assert loaded.seed == 7


def test_overwrite_false_refuses_an_existing_file(saved: Path, reducer: Reducer) -> None:
    before = saved.read_bytes()
    with pytest.raises(FileExistsError, match=r'already exists'):
        save_agent(make_agent('q', reducer), saved, overwrite=False)
    assert saved.read_bytes() == before


# --- mismatches ---------------------------------------------------------------------------------

def test_mismatched_expected_config_names_the_field(saved: Path) -> None:
    other = IDRRLConfig(q=Q_CFG, max_episodes_per_dim=2, convergence_threshold=0.8)
    match = r'saved with another config \(convergence_threshold: saved 0.9 != expected 0.8\)'
    with pytest.raises(CheckpointError, match=match):
        load_agent(saved, expected_config=other)
    nested = IDRRLConfig(q=QLearningConfig(alpha=0.2, tiles=Q_CFG.tiles), max_episodes_per_dim=2)
    with pytest.raises(CheckpointError, match=r'q.alpha: saved 0.1 != expected 0.2'):
        load_agent(saved, expected_config=nested)


def test_mismatched_expected_spec_names_the_domains(saved: Path) -> None:
    with pytest.raises(CheckpointError, match=r"is for domain 'mc3d', expected 'mc2d'"):
        load_agent(saved, expected_spec=make_vector_env('mc2d', 1).spec)


# --- corrupt, missing, foreign files ------------------------------------------------------------

def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r'does not exist'):
        load_agent(tmp_path / 'nope.npz')


def test_garbage_bytes(tmp_path: Path) -> None:
    path = tmp_path / 'garbage.npz'
    path.write_bytes(bytes(range(256)) * 20)
    with pytest.raises(CheckpointError, match=r'is corrupt or not a checkpoint'):
        load_agent(path)


@pytest.mark.parametrize('keep', [0.0, 0.1, 0.5, 0.99])
def test_truncated_file(saved: Path, tmp_path: Path, keep: float) -> None:
    raw = saved.read_bytes()
    path = tmp_path / 'cut.npz'
    path.write_bytes(raw[:int(len(raw) * keep)])
    with pytest.raises(CheckpointError, match=r'is corrupt or not a checkpoint'):
        load_agent(path)


def test_flipped_byte_inside_the_weights(saved: Path, tmp_path: Path) -> None:
    raw = bytearray(saved.read_bytes())
    raw[len(raw) // 3] ^= 0xFF   # inside level0's data: the zip CRC catches it
    path = tmp_path / 'flip.npz'
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match=r'corrupt|cannot be restored'):
        load_agent(path)


def test_wrong_format_version(saved: Path, tmp_path: Path) -> None:
    meta = meta_of(saved)
    meta['format_version'] = FORMAT_VERSION + 1
    path = rewrite(saved, tmp_path / 'v2.npz', meta=meta)
    with pytest.raises(CheckpointError, match=rf'has format version {FORMAT_VERSION + 1}; '
                                              rf'this build reads version {FORMAT_VERSION}'):
        load_agent(path)


@pytest.mark.parametrize(('meta', 'match'), [
    ([1, 2, 3], r'meta is a JSON list, expected an object'),
    ('"text"', r'meta is a JSON str, expected an object'),
])
def test_meta_that_is_not_an_object(saved: Path, tmp_path: Path, meta: Any, match: str) -> None:
    value = np.array(meta) if isinstance(meta, str) else meta
    path = rewrite(saved, tmp_path / 'm.npz', meta=value)
    with pytest.raises(CheckpointError, match=match):
        load_agent(path)


def test_npz_without_meta(saved: Path, tmp_path: Path) -> None:
    with np.load(saved) as data:
        arrays = {k: data[k] for k in data.files if k != 'meta'}
    path = tmp_path / 'nometa.npz'
    np.savez(path, **arrays)
    with pytest.raises(CheckpointError, match=r'is corrupt or not a checkpoint'):
        load_agent(path)


def test_weights_shape_mismatch(saved: Path, tmp_path: Path) -> None:
    with np.load(saved) as data:
        w = data['level1']
    path = rewrite(saved, tmp_path / 'shape.npz', level1=w[:, :-1])
    with pytest.raises(CheckpointError, match=r'level 1 weights are \(\(3, \d+, 5\), '
                                              r"'float64'\), expected \(\(3, \d+, 5\)"):
        load_agent(path)


def test_weights_dtype_mismatch_and_missing_level(saved: Path, tmp_path: Path) -> None:
    with np.load(saved) as data:
        w = data['level0']
    path = rewrite(saved, tmp_path / 'dtype.npz', level0=w.astype(np.float32))
    with pytest.raises(CheckpointError, match=r"level 0 weights are .*'float32'"):
        load_agent(path)
    with np.load(saved) as data:
        arrays = {k: data[k] for k in data.files if k != 'level2'}
    np.savez(tmp_path / 'nolevel.npz', **arrays)
    with pytest.raises(CheckpointError, match=r'level 2 weights are None'):
        load_agent(tmp_path / 'nolevel.npz')


@pytest.mark.parametrize(('change', 'match'), [
    ({'kind': 'sarsa'}, r'cannot be restored'),
    ({'config': {'q.alhpa': 0.1}}, r'unknown IDRRLConfig field\(s\): q.alhpa'),
    ({'level_of': [0, 0]}, r'cannot be restored'),
    ({'dims': [1, 2]}, r'has levels \[1, 2\], the config gives \[1, 2, 3, 4\]'),
])
def test_inconsistent_meta(saved: Path, tmp_path: Path, change: dict[str, Any],
                           match: str) -> None:
    meta = meta_of(saved)
    meta.update(change)
    path = rewrite(saved, tmp_path / 'bad.npz', meta=meta)
    with pytest.raises(CheckpointError, match=match) as info:
        load_agent(path)
    assert isinstance(info.value, IdrrlError)


# --- failed saves -------------------------------------------------------------------------------

def test_failed_save_keeps_the_old_checkpoint_and_leaves_no_temp_file(
        saved: Path, reducer: Reducer, monkeypatch: pytest.MonkeyPatch) -> None:
    before = saved.read_bytes()

    def half_written(fh: Any, **arrays: Any) -> None:
        fh.write(b'PK\x03\x04 partial zip member ...')
        raise OSError('No space left on device')

    monkeypatch.setattr(np, 'savez', half_written)
    with pytest.raises(OSError, match=r'No space left on device'):
        save_agent(trained('q', reducer, episodes=1), saved)
    monkeypatch.undo()
    assert saved.read_bytes() == before
    assert sorted(p.name for p in saved.parent.iterdir()) == [saved.name]
    load_agent(saved)  # still a valid checkpoint


def test_unserialisable_state_fails_before_touching_the_file(
        saved: Path, reducer: Reducer) -> None:
    before = saved.read_bytes()
    agent = trained('q', reducer, episodes=1)
    agent.seed = object()  # type: ignore[assignment]  # nothing JSON can hold
    with pytest.raises(TypeError, match=r'not JSON serializable'):
        save_agent(agent, saved)
    assert saved.read_bytes() == before
    assert sorted(p.name for p in saved.parent.iterdir()) == [saved.name]


def test_per_learner_reducers_round_trip(reducer: Reducer, tmp_path: Path) -> None:
    """An agent whose learners each have their own fitted reducer restores every one."""
    rng = np.random.default_rng(5)
    fits = [make_reducer('pca').fit(rng.normal(size=(500, 4)) * [1.0, 0.5, 0.05, 0.02])
            for _ in range(3)]
    agent = make_agent('idrrl', fits)  # type: ignore[arg-type]
    train(agent, make_vector_env('mc3d', 3, max_episode_steps=STEPS), 2, seed=1)
    path = save_agent(agent, tmp_path / 'ckpt.npz')
    loaded = load_agent(path)
    assert len(loaded.reducers) == 3
    states = rng.uniform(agent.spec.state_low, agent.spec.state_high, size=(7, 4))
    for a, b in zip(agent.reducers, loaded.reducers, strict=True):
        np.testing.assert_array_equal(a.transform(states, 4), b.transform(states, 4))
    np.testing.assert_array_equal(next_actions(agent), next_actions(loaded))
