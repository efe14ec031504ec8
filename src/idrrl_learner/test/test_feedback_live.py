"""Live feedback for the online learner: the worker (snapshots -> frozen H), the shaping hook
of OnlineLearner and the CSV's shaped/unshaped return columns (old CSVs keep working)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from idrrl_interfaces.annotations import Annotation, AnnotationSet, dumps, save_annotations
from idrrl_learner.config import QLearningConfig, TileCodingConfig
from idrrl_learner.domains import make_env
from idrrl_learner.episode_log import LEGACY_CSV_COLUMNS, read_episodes
from idrrl_learner.feedback import EpisodeStates, FeedbackConfig, FeedbackSourceError
from idrrl_learner.feedback_live import LiveFeedback
from idrrl_learner.online import OnlineConfig, OnlineLearner
from idrrl_learner.run_directory import RunDirectory

RUN = 'r1'
N_STATES = make_env('mc3d').spec.n_states


def _env() -> object:
    return make_env('mc3d', max_episode_steps=50)


def _source(run_id: str, episode: int) -> EpisodeStates:
    if run_id != RUN or episode != 0:
        msg = f'unknown episode {episode} of run {run_id!r}'
        raise FeedbackSourceError('unknown_episode', msg)
    stamps = np.arange(10, dtype=np.int64) * 10
    states = np.zeros((10, N_STATES))
    states[:, 0] = np.linspace(0.3, 0.5, 10)  # mc3d x (the goal side)
    return EpisodeStates(stamps, states, None, 0, 90)


def _set(revision: int, *anns: tuple[int, int, int, float]) -> AnnotationSet:
    return AnnotationSet(RUN, revision, tuple(
        Annotation(f'a{i}', RUN, ep, s, e, r, 1, 1) for i, (ep, s, e, r) in enumerate(anns)))


@pytest.fixture
def live() -> LiveFeedback:
    lines: list[tuple[str, str]] = []
    spec = _env().spec  # type: ignore[attr-defined]
    lf = LiveFeedback(spec, FeedbackConfig(variables='0', width=0.1), _source, runs=[RUN],
                      log=lambda level, text: lines.append((level, text)), warn_period_s=0.0)
    lf.lines = lines  # type: ignore[attr-defined]
    yield lf
    lf.close()


def test_worker_counts_bad_snapshots_and_hands_over_only_new_feedback(live: LiveFeedback
                                                                      ) -> None:
    live.offer('{not json')
    live.offer(json.dumps({'format': 'nope'}))
    live.offer(dumps(AnnotationSet('other', 1, ())))
    live.offer(dumps(_set(2, (0, 0, 40, -1.0), (7, 0, 10, -1.0), (0, 50, 500, -1.0))))
    live.offer(dumps(_set(2, (0, 0, 90, -1.0))))  # same revision: stale
    assert live.wait_idle(10.0)
    assert live.drops == {'malformed': 2, 'other_run': 1, 'stale': 1}
    ready = live.take_ready()
    assert ready is not None and live.take_ready() is None
    assert ready.annotations == 1 and ready.samples == 5  # stamps 0..40
    assert ready.rejected == {'unknown_episode': 1, 'span_outside_episode': 1}
    levels = [level for level, _ in live.lines]  # type: ignore[attr-defined]
    assert levels.count('warning') == 3 + 2  # 3 drops (stale is not warned), 2 rejections
    # The handed-over H is frozen: a later snapshot does not change it.
    x = np.zeros((2, N_STATES))
    x[:, 0] = (0.35, -0.8)
    h_before = ready.feedback.value_at(0, x)
    assert h_before[0] < 0.0 and h_before[1] == 0.0
    live.offer(dumps(_set(3)))  # everything deleted
    assert live.wait_idle(10.0)
    newer = live.take_ready()
    assert newer is not None and newer.samples == 0
    np.testing.assert_array_equal(ready.feedback.value_at(0, x), h_before)
    assert np.all(newer.feedback.value_at(0, x) == 0.0)


def test_worker_loads_the_annotation_files_of_its_runs(tmp_path: Path,
                                                       live: LiveFeedback) -> None:
    (tmp_path / RUN).mkdir()
    save_annotations(tmp_path / RUN / 'annotations.json', _set(4, (0, 0, 90, -2.0)))
    live.load_run_files(tmp_path)
    assert live.wait_idle(10.0)
    ready = live.take_ready()
    assert ready is not None and ready.samples == 10 and ready.report.revision == 4


def test_shaping_hook_changes_what_is_learned_and_both_returns_are_logged(
        tmp_path: Path) -> None:
    env = _env()
    q = QLearningConfig(tiles=TileCodingConfig(n_tilings=4, intervals=4))
    config = OnlineConfig(algo='q', seed=3, q=q)

    def run(run_id: str, shaping: object) -> list[dict[str, str]]:
        learner = OnlineLearner(env.spec, config, RunDirectory.of(tmp_path, run_id))
        learner.shaping = shaping  # type: ignore[assignment]
        learner.feedback_samples = 7 if shaping else 0
        for ep in range(2):
            obs, _ = env.reset(seed=ep)
            action = learner.start_episode(obs)
            while action is not None:
                obs, r, term, trunc, _ = env.step(action)
                action = learner.step(r, obs, term, trunc)
        learner.close()
        return read_episodes(tmp_path / run_id / 'episodes.csv')

    plain = run('plain', None)
    shaped = run('shaped', lambda s, a, r, s2: r - 0.5)
    assert all(r['shaped_return'] == r['return'] and r['feedback_samples'] == '0'
               for r in plain)
    for row in shaped:
        assert float(row['shaped_return']) == pytest.approx(
            float(row['return']) - 0.5 * int(row['steps']))
        assert row['feedback_samples'] == '7'


def test_a_run_with_the_old_csv_header_keeps_it_on_resume(tmp_path: Path) -> None:
    env = _env()
    config = OnlineConfig(algo='q', seed=1, q=QLearningConfig(
        tiles=TileCodingConfig(n_tilings=4, intervals=4)))
    rd = RunDirectory.of(tmp_path, 'old')
    learner = OnlineLearner(env.spec, config, rd)
    learner.close()
    rd.episodes_csv.write_text(','.join(LEGACY_CSV_COLUMNS) + '\n', encoding='utf-8')
    learner = OnlineLearner.resume(rd)
    obs, _ = env.reset(seed=0)
    action = learner.start_episode(obs)
    while action is not None:
        obs, r, term, trunc, _ = env.step(action)
        action = learner.step(r, obs, term, trunc)
    learner.close()
    text = rd.episodes_csv.read_text(encoding='utf-8').splitlines()
    assert text[0] == ','.join(LEGACY_CSV_COLUMNS)
    rows = read_episodes(rd.episodes_csv)
    assert len(rows) == 1 and 'shaped_return' not in rows[0]
