"""The virtual user: judging steps, stretches, coarse vs fine, the time bound, files only."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arm_sim.recording import open_run
from idrrl_learner.annotations import annotations_path, load_annotations
from idrrl_learner.domains.maze import DEFAULT_LAYOUT, MazeEnv, maze_spec, wrap_angle
from idrrl_learner.errors import ConfigError
from idrrl_learner.experiments.virtual_user import (
    CORRECT,
    INCORRECT,
    UNCLEAR,
    Stretch,
    VirtualUserConfig,
    classify_steps,
    find_stretches,
    plan_episode,
    recorded_episodes,
    review_session,
    session_after,
)
from idrrl_learner.feedback import EpisodeStates, FeedbackConfig, HumanFeedback
from idrrl_learner.feedback_bags import BagEpisodeSource, MazeDecoder, write_maze_episode

DT = 250_000_000
CFG = VirtualUserConfig()


def straight(p0, heading: float, n: int, step: float = 0.25) -> np.ndarray:
    k = np.arange(n + 1)[:, None]
    xy = np.asarray(p0) + step * k * np.array([math.cos(heading), math.sin(heading)])
    return np.column_stack([xy, np.full(n + 1, heading)])


def as_episode(states: np.ndarray) -> EpisodeStates:
    stamps = 10**9 + DT * np.arange(len(states), dtype=np.int64)
    return EpisodeStates(stamps, states, None, int(stamps[0]), int(stamps[-1]))


def test_judging_motion() -> None:
    s = DEFAULT_LAYOUT.start
    assert set(classify_steps(straight(s, 0.0, 8)).tolist()) == {INCORRECT}      # at the wall
    assert set(classify_steps(straight(s, math.pi / 2, 8)).tolist()) == {CORRECT}  # up
    assert set(classify_steps(straight(s, math.pi, 8)).tolist()) == {UNCLEAR}      # away
    # Down from the top of the start side: back towards the goal through the wall, the lure.
    assert set(classify_steps(straight((2.5, 8.0), -math.pi / 2, 8)).tolist()) == {INCORRECT}
    # Left, away from both the goal and the true path: unclear.
    assert set(classify_steps(straight((2.5, 5.0), math.pi, 6)).tolist()) == {UNCLEAR}
    # Along the wall's foot on the start side, 2.2 m from the true path: outside its corridor.
    assert set(classify_steps(straight((4.7, 2.0), math.pi / 2, 4)).tolist()) == {UNCLEAR}
    # On the goal side, heading down to the goal: right.
    assert set(classify_steps(straight((7.0, 7.0), -1.45, 8)).tolist()) == {CORRECT}
    # Turning on the spot moves nothing: unclear.
    spin = np.array([[*s, a] for a in np.linspace(0, 3, 6)])
    assert set(classify_steps(spin).tolist()) == {UNCLEAR}


def test_stretches_tolerate_short_gaps_only() -> None:
    lab = np.array([1, 1, 0, 1, 1, 0, 0, 0, 1, -1, -1, 0, 0, -1])
    assert find_stretches(lab, gap_steps=2) == [Stretch(1, 0, 4), Stretch(1, 8, 8),
                                                Stretch(-1, 9, 13)]
    assert find_stretches(lab, gap_steps=0) == [Stretch(1, 0, 1), Stretch(1, 3, 4),
                                                Stretch(1, 8, 8), Stretch(-1, 9, 10),
                                                Stretch(-1, 13, 13)]


def test_coarse_for_long_fine_for_short_none_for_tiny_or_dithering() -> None:
    s = DEFAULT_LAYOUT.start
    to_corner = math.atan2(8.0 - s[1], 5.0 - s[0])
    # 24 steps up the true path (towards the top of the wall): coarse +1 on all of it.
    plans = plan_episode(3, as_episode(straight(s, to_corner, 24)), CFG)
    assert [(p.coarse, p.reward, p.stretch.steps) for p in plans] == [(True, 1.0, 24)]
    assert plans[0].start_ns == 10**9 + DT and plans[0].end_ns == 10**9 + 24 * DT
    assert plans[0].episode == 3
    # 8 steps at the wall, then 12 up: fine -0.5, then fine +0.5 (both shorter than 20).
    lured = straight(s, 0.0, 8)
    climb = straight(lured[-1, :2], math.pi / 2, 12)[1:]
    plans = plan_episode(0, as_episode(np.vstack([lured, climb])), CFG)
    assert sorted((p.coarse, p.reward, p.stretch.steps) for p in plans) == [
        (False, -0.5, 8), (False, 0.5, 12)]
    # 3 steps: too brief.
    assert plan_episode(0, as_episode(straight(s, math.pi / 2, 3)), CFG) == []
    # Driving forward and back on the spot facing up: each forward step alone looks right,
    # but the robot goes nowhere -- no feedback.
    fwd = straight(s, math.pi / 2, 1)
    dither = np.vstack([fwd if i % 2 == 0 else fwd[::-1] for i in range(20)])
    assert set(classify_steps(dither).tolist()) == {UNCLEAR}
    assert plan_episode(0, as_episode(dither), CFG) == []
    # Jittering while going somewhere (3 forward, 1 back, net 0.5 m per 4 steps) is judged by
    # where it goes: towards the wall, so negative.
    jitter = [np.array([*s, 0.0])]
    for i in range(24):
        step = -0.25 if i % 4 == 3 else 0.25
        jitter.append(jitter[-1] + np.array([step, 0.0, 0.0]))
    plans = plan_episode(0, as_episode(np.array(jitter)), CFG)
    assert [(p.coarse, p.reward) for p in plans] == [(True, -1.0)]


def record(tmp_path, policy, number: int, seed: int = 0, run_id: str = 'vu-run'):
    env = MazeEnv(max_episode_steps=200)
    obs, _ = env.reset(seed=seed)
    states, actions, rewards = [obs], [], []
    while True:
        a = policy(obs)
        obs, r, term, trunc, _ = env.step(a)
        states.append(obs)
        actions.append(a)
        rewards.append(r)
        if term or trunc:
            break
    run = open_run(tmp_path, run_id)
    write_maze_episode(run, number, stamps_ns=number * 10**12 + DT * np.arange(len(states)),
                       states=np.array(states), actions=np.array(actions),
                       rewards=np.array(rewards), terminated=term, sim_episode=number + 1)
    return run.run_dir, np.array(states)


def steer(target):
    def policy(o):
        want = math.atan2(target[1] - o[1], target[0] - o[0])
        err = float(wrap_angle(want - o[2]))
        return 3 * (0 if err < -0.3 else 2 if err > 0.3 else 1) + (0 if abs(err) < 1.2 else 1)
    return policy


def test_a_session_reads_bags_and_writes_the_annotation_file(tmp_path) -> None:
    run_dir, lured = record(tmp_path, steer(DEFAULT_LAYOUT.goal), 8)
    _, climbing = record(tmp_path, steer((2.5, 9.5)), 9)
    rep = review_session(run_dir, 9, CFG, clock=lambda: 123)
    assert rep.reviewed == [9, 8] and rep.revision == 1
    aset = load_annotations(annotations_path(run_dir))
    assert aset.revision == 1 and len(aset.annotations) == len(rep.planned) >= 2
    by_ep = {9: [a.reward for a in aset.annotations if a.episode == 9],
             8: [a.reward for a in aset.annotations if a.episode == 8]}
    assert by_ep[9] and all(r > 0 for r in by_ep[9])   # climbing: positive
    assert by_ep[8] and all(r < 0 for r in by_ep[8])   # lured to the wall: negative
    assert all(a.created_ns == 123 for a in aset.annotations)
    assert rep.seconds <= CFG.budget_s
    # The learner side takes the file as it is: every annotation resolves.
    fb = HumanFeedback(maze_spec(), FeedbackConfig(), BagEpisodeSource(tmp_path, MazeDecoder()))
    applied = fb.apply(aset)
    assert applied.rejected_total == 0 and applied.accepted == len(aset.annotations)
    # A later session adds to the file under a higher revision and keeps what was there.
    record(tmp_path, steer(DEFAULT_LAYOUT.goal), 49, seed=3)
    rep2 = review_session(run_dir, 49, CFG)
    aset2 = load_annotations(annotations_path(run_dir))
    assert aset2.revision == 2 and rep2.reviewed == [49, 9]
    assert {a.id for a in aset.annotations} <= {a.id for a in aset2.annotations}
    assert len({a.id for a in aset2.annotations}) == len(aset2.annotations)


def test_the_five_minute_bound(tmp_path) -> None:
    run_dir, _ = record(tmp_path, steer(DEFAULT_LAYOUT.goal), 0)
    record(tmp_path, steer((2.5, 9.5)), 1)
    full = review_session(run_dir, 1, CFG)
    assert full.reviewed == [1, 0] and len(full.planned) >= 2
    # Half the time the full session took: something is left out, and the bound holds.
    budget = full.seconds / 2
    tight = review_session(run_dir, 1, VirtualUserConfig(budget_s=budget))
    assert tight.seconds <= budget
    assert len(tight.planned) < len(full.planned)
    assert tight.skipped_for_time + len(tight.unwatched_for_time) >= 1
    # The bound as stated: watch time + 10 s per coarse, 20 s per fine <= 300 s.
    watch = sum(200 * 0.25 / CFG.playback_speed for _ in full.reviewed)
    cost = sum(CFG.coarse_s if p.coarse else CFG.fine_s for p in full.planned)
    assert full.seconds == pytest.approx(watch + cost) and full.seconds <= 300.0


def test_sessions_schedule() -> None:
    assert [e for e in range(120) if session_after(e, CFG)] == [9, 49, 99]
    assert recorded_episodes(CFG) == {8, 9, 48, 49, 98, 99}


@pytest.mark.parametrize(('kw', 'match'), [
    ({'sessions': ()}, 'sessions'),
    ({'min_steps': 30}, 'min_steps'),
    ({'budget_s': 0}, 'budget_s'),
])
def test_config_validation(kw, match) -> None:
    with pytest.raises(ConfigError, match=match):
        VirtualUserConfig(**kw)
