"""The online learner: bit-identical to runner.train with one learner, its run directory
(CSV + checkpoint per episode), resume, the demonstration phase and crash recovery."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from idrrl_learner import online
from idrrl_learner.agents import DRRLAgent, IDRRLAgent, QLearningAgent, ReuseAgent
from idrrl_learner.checkpoint import load_agent
from idrrl_learner.config import (
    DRRLConfig,
    IDRRLConfig,
    QLearningConfig,
    TileCodingConfig,
    to_flat_dict,
)
from idrrl_learner.demonstrations import Demonstrations, collect, random_policy
from idrrl_learner.domains import Env, make_env, make_vector_env
from idrrl_learner.episode_log import CSV_COLUMNS, EpisodeRecord, read_episodes
from idrrl_learner.errors import CheckpointError, ConfigError, IdrrlError, StateError
from idrrl_learner.online import OnlineConfig, OnlineLearner, config_conflicts
from idrrl_learner.reducers import make_reducer
from idrrl_learner.run_directory import RunDirectory
from idrrl_learner.runner import train

Q = QLearningConfig(tiles=TileCodingConfig(n_tilings=8, intervals=6))
STEPS = 200
SEED = 7
ENV_SEED = 11


def make_config(algo: str, **kw: object) -> OnlineConfig:
    # max_episodes_per_dim forces IDRRL up a level every few episodes, so that the runs
    # compared below cross level changes.
    return OnlineConfig(algo=algo, seed=SEED, q=Q, drrl=DRRLConfig(q=Q, d=2),
                        idrrl=IDRRLConfig(q=Q, max_episodes_per_dim=3), **kw)  # type: ignore[arg-type]


@pytest.fixture(scope='module')
def demos_mc3d() -> Demonstrations:
    env = make_env('mc3d', max_episode_steps=STEPS)
    return collect(env, random_policy(env.spec.n_actions), 400, seed=5)


def drive(learner: OnlineLearner, env: Env, episodes: int, *, first_seed: int | None
          ) -> list[EpisodeRecord]:
    """Run episodes the way a simulator would feed them to the learner."""
    records = []
    for k in range(episodes):
        obs, _ = env.reset(seed=first_seed if k == 0 else None)
        action = learner.start_episode(obs)
        while action is not None:
            obs, reward, terminated, truncated, _ = env.step(action)
            action = learner.step(reward, obs, terminated, truncated)
        assert learner.last_record is not None
        records.append(learner.last_record)
    return records


def batch_agent(algo: str, domain: str, config: OnlineConfig,
                demos: Demonstrations | None) -> ReuseAgent:
    spec = make_vector_env(domain, 1).spec
    if algo == 'q':
        return QLearningAgent(spec, config.q, 1, SEED)
    assert demos is not None
    reducer = make_reducer('pca').fit(demos.states)
    if algo == 'drrl':
        return DRRLAgent(spec, config.drrl, reducer, 1, SEED)
    return IDRRLAgent(spec, config.idrrl, reducer, 1, SEED)


@pytest.mark.parametrize(('domain', 'algo'), [('mc2d', 'q'), ('mc3d', 'q'), ('mc3d', 'drrl'),
                                              ('mc3d', 'idrrl')])
def test_same_returns_as_batched_train(domain: str, algo: str,
                                       demos_mc3d: Demonstrations) -> None:
    # IDRRL: 12 episodes, up a level after episodes 3, 6 and 9 (to d = 4). One level: 6 (on
    # mc2d episodes 3 and 5 reach the goal, so both endings are compared; the mc3d runs end
    # by the step limit only, as they do in 12).
    episodes = 12 if algo == 'idrrl' else 6
    config = make_config(algo)
    demos = demos_mc3d if algo != 'q' else None
    env = make_env(domain, max_episode_steps=STEPS)
    learner = OnlineLearner(env.spec, config, demonstrations=demos)
    records = drive(learner, env, episodes, first_seed=ENV_SEED)

    agent = batch_agent(algo, domain, config, demos)
    log = train(agent, make_vector_env(domain, 1, max_episode_steps=STEPS), episodes,
                seed=ENV_SEED)
    np.testing.assert_array_equal([r.episode_return for r in records], log.returns[0])
    np.testing.assert_array_equal([r.steps for r in records], log.lengths[0])
    np.testing.assert_array_equal([r.dim for r in records], log.dims[0])
    np.testing.assert_array_equal([r.unchanged_fraction for r in records], log.unchanged[0])
    np.testing.assert_array_equal([r.reason == 'terminated' for r in records], log.reached[0])
    for a, b in zip(learner.agent.levels, agent.levels, strict=True):
        np.testing.assert_array_equal(a.weights, b.weights)
    if algo == 'idrrl':
        assert len(set(log.dims[0])) > 1  # the comparison crossed level changes


def test_csv_and_checkpoint_after_every_episode(tmp_path: Path,
                                                demos_mc3d: Demonstrations) -> None:
    env = make_env('mc3d', max_episode_steps=60)
    run = RunDirectory.of(tmp_path, 'run-a')
    learner = OnlineLearner(env.spec, make_config('idrrl'), run, demonstrations=demos_mc3d)
    # The run is resumable before its first episode.
    assert json.loads(run.sidecar.read_text())['episodes_done'] == 0
    assert Demonstrations.load(run.demonstrations).states.shape == demos_mc3d.states.shape
    for k in range(3):
        drive(learner, env, 1, first_seed=ENV_SEED if k == 0 else None)
        rows = read_episodes(run.episodes_csv)
        assert [int(r['episode']) for r in rows] == list(range(k + 1))
        meta = json.loads(run.sidecar.read_text())
        assert meta['episodes_done'] == k + 1
        assert meta['total_steps'] == learner.total_steps
        saved = load_agent(run.checkpoint)
        for a, b in zip(saved.levels, learner.agent.levels, strict=True):
            np.testing.assert_array_equal(a.weights, b.weights)
        np.testing.assert_array_equal(saved.level_of, learner.agent.level_of)
    learner.close()
    header = run.episodes_csv.read_text().splitlines()[0]
    assert header == ','.join(CSV_COLUMNS)
    row = read_episodes(run.episodes_csv)[-1]
    assert row['phase'] == 'learn' and row['algo'] == 'idrrl'
    assert row['reason'] in ('terminated', 'truncated') and row['segment'] == '0'
    assert float(row['return']) == learner.last_record.episode_return  # type: ignore[union-attr]
    assert not run.staged_checkpoint.exists()


def test_resume_continues_numbering_weights_and_rng(tmp_path: Path,
                                                    demos_mc3d: Demonstrations) -> None:
    config = make_config('idrrl')
    env_a = make_env('mc3d', max_episode_steps=60)
    straight = OnlineLearner(env_a.spec, config, demonstrations=demos_mc3d)
    expected = drive(straight, env_a, 6, first_seed=ENV_SEED)

    env = make_env('mc3d', max_episode_steps=60)
    run = RunDirectory.of(tmp_path, 'run-b')
    first = OnlineLearner(env.spec, config, run, demonstrations=demos_mc3d)
    part1 = drive(first, env, 3, first_seed=ENV_SEED)
    first.close()
    csv_before = run.episodes_csv.read_bytes()

    resumed = OnlineLearner.resume(run, expected_spec=env.spec)
    assert resumed.episodes_done == 3 and resumed.segment == 1 and resumed.orphan_rows == 0
    assert resumed.config == config
    for a, b in zip(resumed.agent.levels, first.agent.levels, strict=True):
        np.testing.assert_array_equal(a.weights, b.weights)
    part2 = drive(resumed, env, 3, first_seed=None)  # the same env goes on
    resumed.close()

    assert [r.episode for r in part1 + part2] == list(range(6))
    assert [r.segment for r in part2] == [1, 1, 1]
    # Same weights, level and exploration generator: the same episodes as without a pause.
    assert [r.episode_return for r in part1 + part2] == [r.episode_return for r in expected]
    assert [r.dim for r in part1 + part2] == [r.dim for r in expected]
    text = run.episodes_csv.read_bytes()
    assert text.startswith(csv_before)  # appended, never truncated
    assert [int(r['episode']) for r in read_episodes(run.episodes_csv)] == list(range(6))


def test_corrupt_checkpoint_fails_and_leaves_the_files_untouched(
        tmp_path: Path, demos_mc3d: Demonstrations) -> None:
    env = make_env('mc3d', max_episode_steps=40)
    run = RunDirectory.of(tmp_path, 'run-c')
    learner = OnlineLearner(env.spec, make_config('drrl'), run, demonstrations=demos_mc3d)
    drive(learner, env, 2, first_seed=ENV_SEED)
    learner.close()
    data = bytearray(run.checkpoint.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(b ^ 0xFF for b in data[mid:mid + 64])  # flip, not zero: the
    # middle of a young checkpoint is mostly zero weights
    run.checkpoint.write_bytes(bytes(data))
    before = {p.name: p.read_bytes() for p in run.path.iterdir()}
    with pytest.raises(CheckpointError, match='corrupt'):
        OnlineLearner.resume(run)
    assert {p.name: p.read_bytes() for p in run.path.iterdir()} == before


def test_truncated_checkpoint_and_missing_run_fail_with_checkpoint_error(
        tmp_path: Path) -> None:
    env = make_env('mc2d', max_episode_steps=40)
    run = RunDirectory.of(tmp_path, 'run-d')
    OnlineLearner(env.spec, make_config('q'), run).close()
    run.checkpoint.write_bytes(run.checkpoint.read_bytes()[:100])
    with pytest.raises(CheckpointError, match='matches'):
        OnlineLearner.resume(run)
    with pytest.raises(CheckpointError, match='does not exist'):
        OnlineLearner.resume(RunDirectory.of(tmp_path, 'nothing-here'))
    run.sidecar.write_text('{not json')
    with pytest.raises(CheckpointError, match='corrupt'):
        OnlineLearner.resume(run)


def test_crash_between_commit_and_rename_resumes_from_the_staged_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, demos_mc3d: Demonstrations) -> None:
    env = make_env('mc3d', max_episode_steps=40)
    run = RunDirectory.of(tmp_path, 'run-e')
    learner = OnlineLearner(env.spec, make_config('idrrl'), run, demonstrations=demos_mc3d)
    drive(learner, env, 1, first_seed=ENV_SEED)
    real_replace = os.replace

    def crash(src: object, dst: object) -> None:
        if Path(str(src)) == run.staged_checkpoint:
            raise OSError('simulated crash before the rename')
        real_replace(src, dst)  # type: ignore[arg-type]

    monkeypatch.setattr(online.os, 'replace', crash)
    with pytest.raises(CheckpointError, match='episode 1 ended but checkpoint not written'):
        drive(learner, env, 1, first_seed=None)
    monkeypatch.undo()
    learner.close()
    assert run.staged_checkpoint.exists()
    resumed = OnlineLearner.resume(run)
    assert resumed.episodes_done == 2
    for a, b in zip(resumed.agent.levels, learner.agent.levels, strict=True):
        np.testing.assert_array_equal(a.weights, b.weights)
    resumed.close()


def test_crash_before_commit_replays_the_episode_in_a_new_segment(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    env = make_env('mc2d', max_episode_steps=30)
    run = RunDirectory.of(tmp_path, 'run-f')
    learner = OnlineLearner(env.spec, make_config('q'), run)
    drive(learner, env, 1, first_seed=ENV_SEED)

    def no_save(*args: object, **kw: object) -> None:
        raise OSError('disk full')

    monkeypatch.setattr(online, 'save_agent', no_save)
    with pytest.raises(CheckpointError, match='disk full'):
        drive(learner, env, 1, first_seed=None)
    assert learner.unsaved
    monkeypatch.undo()
    learner.close()
    resumed = OnlineLearner.resume(run)
    assert resumed.episodes_done == 1 and resumed.orphan_rows == 1
    drive(resumed, env, 1, first_seed=None)
    resumed.close()
    rows = read_episodes(run.episodes_csv)
    assert [(r['episode'], r['segment']) for r in rows] == [('0', '0'), ('1', '0'), ('1', '1')]


def test_demonstration_phase_then_idrrl_and_resume_within_it(tmp_path: Path) -> None:
    env = make_env('mc3d', max_episode_steps=50)
    run = RunDirectory.of(tmp_path, 'run-g')
    config = make_config('idrrl', demo_episodes=2)
    learner = OnlineLearner(env.spec, config, run)
    assert learner.phase == 'demo' and learner.agent.kind == 'q'
    first = drive(learner, env, 1, first_seed=ENV_SEED)
    learner.close()
    demos = Demonstrations.load(run.demonstrations)
    assert len(demos) == first[0].steps + 1 and demos.n_episodes == 1

    resumed = OnlineLearner.resume(run)
    assert resumed.phase == 'demo' and resumed.demo_states == first[0].steps + 1
    second = drive(resumed, env, 1, first_seed=None)
    assert resumed.phase == 'learn' and resumed.agent.kind == 'idrrl'
    assert resumed.current_dim == 1
    third = drive(resumed, env, 1, first_seed=None)
    resumed.close()
    assert [r.phase for r in first + second + third] == ['demo', 'demo', 'learn']
    assert [r.algo for r in first + second + third] == ['q', 'q', 'idrrl']
    demos = Demonstrations.load(run.demonstrations)
    assert len(demos) == first[0].steps + second[0].steps + 2
    assert demos.quality == 'online-q-learning' and demos.domain == 'mc3d'
    meta = json.loads(run.sidecar.read_text())
    assert meta['phase'] == 'learn' and meta['agent_kind'] == 'idrrl'
    assert load_agent(run.checkpoint).kind == 'idrrl'
    # The reducer is the one fitted on the saved demonstrations.
    expected = make_reducer('pca').fit(demos.states)
    probe = demos.states[:5]
    np.testing.assert_allclose(resumed.agent.reducers[0].transform(probe, 4),
                               expected.transform(probe, 4))


def test_aborted_episode_is_recorded_without_the_convergence_test() -> None:
    env = make_env('mc3d', max_episode_steps=50)
    config = make_config('q')
    learner = OnlineLearner(env.spec, config)
    obs, _ = env.reset(seed=1)
    action = learner.start_episode(obs, stamp_ns=1_000, source_episode=4)
    obs, reward, *_ = env.step(action)
    learner.step(reward, obs, False, False, stamp_ns=11_000)
    record = learner.abort_episode()
    assert record is not None and record.reason == 'aborted' and record.steps == 1
    assert record.source_episode == 4 and record.sim_s == pytest.approx(1e-5)
    assert learner.episodes_done == 1 and not learner.in_episode
    assert int(learner.agent.episodes_in_level[0]) == 0
    assert learner.abort_episode() is None


def test_misuse_and_bad_input_raise_clear_errors(tmp_path: Path,
                                                 demos_mc3d: Demonstrations) -> None:
    spec = make_env('mc3d').spec
    with pytest.raises(ConfigError, match='needs demonstrations'):
        OnlineLearner(spec, make_config('idrrl', demo_episodes=0))
    with pytest.raises(ConfigError, match='algo'):
        make_config('sarsa')
    with pytest.raises(ConfigError, match='domain'):
        OnlineLearner(make_env('mc3d').spec, make_config('drrl'),
                      demonstrations=Demonstrations(demos_mc3d.states, demos_mc3d.episode_index,
                                                    demos_mc3d.episode_return,
                                                    demos_mc3d.episode_length,
                                                    demos_mc3d.reached_goal, 'random', 'mc4d'))
    with pytest.raises(ConfigError, match='run_id'):
        RunDirectory.of(tmp_path, '../escape')
    run = RunDirectory.of(tmp_path, 'taken')
    OnlineLearner(spec, make_config('q'), run).close()
    with pytest.raises(ConfigError, match='already exists'):
        OnlineLearner(spec, make_config('q'), run)
    learner = OnlineLearner(spec, make_config('q'))
    with pytest.raises(IdrrlError, match='start_episode'):
        learner.step(-1.0, np.zeros(4), False, False)
    with pytest.raises(StateError, match='non-finite'):
        learner.start_episode([0.0, np.nan, 0.0, 0.0])
    learner.start_episode(np.zeros(4))
    with pytest.raises(IdrrlError, match='is running'):
        learner.start_episode(np.zeros(4))
    with pytest.raises(StateError, match='finite'):
        learner.step(float('inf'), np.zeros(4), False, False)
    with pytest.raises(StateError, match='components'):
        learner.step(-1.0, np.zeros(3), False, False)
    with pytest.raises(ConfigError, match='no run directory'):
        learner.checkpoint()


def test_resume_refuses_a_checkpoint_of_another_config(tmp_path: Path) -> None:
    env = make_env('mc2d', max_episode_steps=30)
    run = RunDirectory.of(tmp_path, 'run-h')
    OnlineLearner(env.spec, make_config('q'), run).close()
    meta = json.loads(run.sidecar.read_text())
    meta['config']['q.alpha'] = 0.5
    run.sidecar.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match='another config'):
        OnlineLearner.resume(run)
    with pytest.raises(CheckpointError, match='domain'):
        meta['config']['q.alpha'] = Q.alpha
        run.sidecar.write_text(json.dumps(meta))
        OnlineLearner.resume(run, expected_spec=make_env('mc3d').spec)


def test_config_conflicts_ignores_defaults_and_equal_values() -> None:
    saved = make_config('idrrl')
    defaults = to_flat_dict(OnlineConfig())
    requested = dict(defaults)
    assert config_conflicts(saved, requested, defaults) == []
    requested['idrrl.q.tiles.n_tilings'] = 8  # what the run has
    requested['idrrl.q.alpha'] = 0.3          # a contradiction
    conflicts = config_conflicts(saved, requested, defaults)
    assert len(conflicts) == 1 and conflicts[0].startswith('idrrl.q.alpha')


def _committed(run: RunDirectory) -> tuple[dict[str, object], list[dict[str, str]], dict]:
    """What a run directory holds, without the times: the commit record, the CSV rows, and
    every kept checkpoint's arrays."""
    meta = json.loads(run.sidecar.read_text())
    for key in ('created_utc', 'updated_utc', 'run_id', 'checkpoint_sha256'):
        meta.pop(key)
    rows = [{k: v for k, v in r.items() if k != 'wall_s'} for r in read_episodes(run.episodes_csv)]
    kept = {}
    for k, path in run.kept_checkpoints().items():
        with np.load(path) as z:
            kept[k] = {name: z[name] for name in z.files}
    return meta, rows, kept


@pytest.mark.parametrize('algo', ['q', 'idrrl'])
def test_background_checkpoints_commit_what_synchronous_ones_do(tmp_path: Path,
                                                                algo: str) -> None:
    """The same run with checkpoints written in a worker thread: the same commit record, CSV
    and kept checkpoints (each the agent before its episode, though the agent learned on while
    it was written), and it resumes to the same agent."""
    env = make_env('mc3d', max_episode_steps=60)
    runs = []
    for background in (False, True):
        run = RunDirectory.of(tmp_path, f'bg-{background}', keep_checkpoints='all')
        learner = OnlineLearner(env.spec, make_config(algo, demo_episodes=2), run)
        learner.background_checkpoints = background
        drive(learner, env, 7, first_seed=ENV_SEED)
        learner.close()
        assert not learner.unsaved
        runs.append(run)
    (meta_a, rows_a, kept_a), (meta_b, rows_b, kept_b) = (_committed(r) for r in runs)
    assert meta_a == meta_b and meta_a['episodes_done'] == 7
    assert rows_a == rows_b and len(rows_a) == 7
    assert sorted(kept_a) == sorted(kept_b) == list(range(8))
    for k in kept_a:
        assert sorted(kept_a[k]) == sorted(kept_b[k])
        for name in kept_a[k]:
            np.testing.assert_array_equal(kept_a[k][name], kept_b[k][name], err_msg=f'{k} {name}')
    a, b = (OnlineLearner.resume(r) for r in runs)
    for la, lb in zip(a.agent.levels, b.agent.levels, strict=True):
        np.testing.assert_array_equal(la.weights, lb.weights)
    a.close()
    b.close()


def test_a_failed_background_checkpoint_is_raised_and_nothing_is_lost(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    env = make_env('mc2d', max_episode_steps=30)
    run = RunDirectory.of(tmp_path, 'bg-fail')
    learner = OnlineLearner(env.spec, make_config('q'), run)
    learner.background_checkpoints = True
    learner.background_min_interval_s = 0.0  # a copy after every episode the worker is idle
    drive(learner, env, 1, first_seed=ENV_SEED)
    learner.flush()

    def no_write(*args: object, **kw: object) -> None:
        raise OSError('disk full')

    monkeypatch.setattr(online, 'write_snapshot', no_write)
    drive(learner, env, 1, first_seed=None)  # its commit fails in the worker
    with pytest.raises(CheckpointError,
                       match='background checkpoint after episode 2 was not written: disk full'):
        learner.flush()
    assert learner.unsaved  # episode 2 is not committed: the next checkpoint takes it
    assert json.loads(run.sidecar.read_text())['episodes_done'] == 1
    drive(learner, env, 1, first_seed=None)  # fails in the worker again ...
    learner._wait_idle()
    with pytest.raises(CheckpointError, match='after episode 3 was not written'):
        drive(learner, env, 1, first_seed=None)  # ... and is raised at the next episode's end
    monkeypatch.undo()
    drive(learner, env, 1, first_seed=None)
    learner.close()
    assert not learner.unsaved
    resumed = OnlineLearner.resume(run)
    assert resumed.episodes_done == 5 and resumed.orphan_rows == 0
    for a, b in zip(resumed.agent.levels, learner.agent.levels, strict=True):
        np.testing.assert_array_equal(a.weights, b.weights)
    resumed.close()


def test_a_slow_disk_commits_the_newest_copy_and_skips_the_ones_it_covers(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Episodes shorter than a commit: no copy is taken while the worker writes or within its
    interval after (the next copy holds those episodes; close() commits the last ones); kept
    checkpoints ('all') are each committed instead."""
    import time as _time

    written: list[int] = []
    real = online.write_snapshot

    def slow(snap: object, path: object, **kw: object) -> object:
        _time.sleep(0.2)
        written.append(1)
        return real(snap, path, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(online, 'write_snapshot', slow)
    env = make_env('mc2d', max_episode_steps=20)
    for keep, episodes in (('last', 8), ('all', 4)):
        written.clear()
        run = RunDirectory.of(tmp_path, f'slow-{keep}', keep_checkpoints=keep)
        learner = OnlineLearner(env.spec, make_config('q'), run)
        learner.background_checkpoints = True
        drive(learner, env, episodes, first_seed=ENV_SEED)
        learner.close()
        meta = json.loads(run.sidecar.read_text())
        assert meta['episodes_done'] == episodes
        if keep == 'last':
            assert 1 <= len(written) < episodes, written
        else:
            assert len(written) == episodes and sorted(run.kept_checkpoints()) == list(
                range(episodes + 1))
        resumed = OnlineLearner.resume(run)
        for a, b in zip(resumed.agent.levels, learner.agent.levels, strict=True):
            np.testing.assert_array_equal(a.weights, b.weights)
        resumed.close()
