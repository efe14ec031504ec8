"""The virtual user: judging steps, stretches, coarse vs fine, the time bound, files only."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from idrrl_bags.run_index import open_run
from idrrl_interfaces.annotations import annotations_path, load_annotations
from idrrl_learner.domains.maze import DEFAULT_LAYOUT, MazeEnv, maze_spec, wrap_angle
from idrrl_learner.domains.maze_code import CODE_LAYOUT, START, MazeCodeEnv, maze_code_spec
from idrrl_learner.domains.maze_code import move as code_move
from idrrl_learner.errors import ConfigError
from idrrl_learner.experiments.maze_oracles import pursue_true_path, rollout
from idrrl_learner.experiments.virtual_user import (
    CODE_JUDGE,
    CODE_USER,
    CORRECT,
    INCORRECT,
    UNCLEAR,
    CodeMazeJudgeLayout,
    Stretch,
    VirtualUserConfig,
    classify_steps,
    find_stretches,
    plan_episode,
    recorded_episodes,
    review_session,
    scaled_config,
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


def test_a_session_does_not_write_while_a_reel_window_holds_the_file(tmp_path,
                                                                     monkeypatch) -> None:
    from filelock import FileLock

    from idrrl_interfaces.annotations import AnnotationError, lock_path
    from idrrl_learner.experiments import virtual_user as vu

    run_dir, _ = record(tmp_path, steer(DEFAULT_LAYOUT.goal), 8)
    monkeypatch.setattr(vu, 'LOCK_TIMEOUT_S', 0.2)
    path = annotations_path(run_dir)
    with FileLock(lock_path(path), thread_local=False):   # what an open reel window holds
        with pytest.raises(AnnotationError, match='open for writing elsewhere'):
            review_session(run_dir, 8, CFG)
        assert not path.exists()
    assert review_session(run_dir, 8, CFG).revision == 1   # free again: it writes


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


# --- the author's maze (the code reading) ------------------------------------------------------

def code_greedy(obs: np.ndarray, unsafe: bool) -> int:
    """The lure: the action whose next position is nearest the target in a straight line."""
    v = np.zeros(3) if unsafe else np.full(3, 0.5)
    nxt = code_move(np.repeat(obs[None], 3, axis=0), v, np.array([0.0, 1.0, -1.0]))
    return int(np.argmin(CODE_LAYOUT.distance_to_target(nxt[:, :2])))


def code_episode(driver: str, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """One episode of the code's maze: the pure-pursuit true-path driver or the lured one."""
    return rollout(MazeCodeEnv(), lambda obs, env: pursue_true_path(obs) if driver == 'true path'
                   else code_greedy(obs, env.unsafe), seed)


CODE_DT = 100_000_000


def as_code_episode(states: np.ndarray) -> EpisodeStates:
    stamps = 10**9 + CODE_DT * np.arange(len(states), dtype=np.int64)
    return EpisodeStates(stamps, states, None, int(stamps[0]), int(stamps[-1]))


def test_the_code_users_settings_are_the_texts_scaled_to_its_step() -> None:
    # 0.1 s and 0.05 m a step against 0.25 s and 0.25 m: the same 2 s window, 5 s for coarse,
    # 2 s minimum, 0.5 s gaps, and 0.375 of the window's longest move.
    assert (CODE_USER.window_steps, CODE_USER.coarse_steps, CODE_USER.min_steps,
            CODE_USER.gap_steps, CODE_USER.hold_steps) == (20, 50, 20, 5, 50)
    assert CODE_USER.min_move_m == pytest.approx(0.375)
    assert CFG.min_move_m / (CFG.window_steps * 0.25) == pytest.approx(
        CODE_USER.min_move_m / (CODE_USER.window_steps * 0.05))
    for name in ('corridor_m', 'trap_m', 'budget_s', 'playback_speed', 'coarse_s', 'fine_s',
                 'progress_fraction', 'lure_fraction', 'sessions', 'review_episodes'):
        assert getattr(CODE_USER, name) == getattr(CFG, name), name
    # The text's own step changes nothing.
    assert scaled_config(0.25, 0.25) == CFG
    with pytest.raises(ConfigError, match='step_s = 0 is invalid'):
        scaled_config(0, 0.05)
    with pytest.raises(ConfigError, match='hold_steps = -1 is invalid'):
        VirtualUserConfig(hold_steps=-1)


def test_the_code_judge_layout_answers_the_five_questions() -> None:
    judge = CodeMazeJudgeLayout()
    length = CODE_LAYOUT.true_path_length_m
    pts = np.array([START, (6.4, 0.0), (-4.5, 0.0), (-2.0, -4.0), (1.0, 4.0)])
    # The lure: the straight line to the target, 7.63 m from the start.
    np.testing.assert_allclose(judge.distance_to_goal(pts[:1]), [7.6322], atol=1e-4)
    # Along the true path: all of it left at the start, less up the right corridor, little
    # in the left corridor; against the inner left wall still near the start of the path.
    g = judge.geodesic_distance(pts)
    assert g[0] == pytest.approx(length, abs=1e-9)
    assert g[3] > length - 3.0 and g[2] < 13.0 < g[1] < length - 6.0
    assert math.isnan(g[4])                          # inside the inner top wall
    on_path = CODE_LAYOUT.path_point(np.linspace(0.0, length, 9))
    np.testing.assert_allclose(judge.geodesic_distance(on_path),
                               length - np.linspace(0.0, length, 9), atol=1e-9)
    np.testing.assert_allclose(judge.distance_to_path(on_path), 0.0, atol=1e-9)
    assert judge.distance_to_path(pts[3:4])[0] > 1.0
    # The wrong side is the inside of the inner U.
    assert judge.sees_goal(pts).tolist() == [False, True, True, False, True]
    np.testing.assert_allclose(judge.distance_to_walls(pts[:1]), [2.539], atol=0.005)
    with pytest.raises(ConfigError, match='layout must be a CodeMazeLayout, got MazeLayout'):
        CodeMazeJudgeLayout(DEFAULT_LAYOUT)


@pytest.mark.parametrize('seed', [0, 3])
def test_the_code_user_approves_the_true_path_and_not_the_lure(seed: int) -> None:
    true_path, _, _, reached = code_episode('true path', seed)
    assert reached
    lab = classify_steps(true_path, CODE_USER, CODE_JUDGE)
    assert (lab == CORRECT).mean() >= 0.9 and (lab == INCORRECT).mean() <= 0.05
    plans = plan_episode(0, as_code_episode(true_path), CODE_USER, CODE_JUDGE)
    positive = sum(p.stretch.steps for p in plans if p.reward > 0)
    assert positive >= 0.9 * len(lab) and all(p.reward > 0 for p in plans)
    assert plans[0].coarse and plans[0].reward == 1.0
    # End to end the whole traversal points at the goal through the inner left wall (a lured
    # robot's move): without the piecewise test it gets nothing.
    whole = dataclasses.replace(CODE_USER, hold_steps=0)
    assert not any(p.reward > 0 and p.stretch.steps > 200
                   for p in plan_episode(0, as_code_episode(true_path), whole, CODE_JUDGE))

    lured, _, _, reached = code_episode('lured', seed)
    assert not reached and CODE_LAYOUT.in_trap(lured[:, :2]).all()
    lab = classify_steps(lured, CODE_USER, CODE_JUDGE)
    assert (lab == INCORRECT).mean() >= 0.9 and (lab == CORRECT).mean() <= 0.05
    plans = plan_episode(0, as_code_episode(lured), CODE_USER, CODE_JUDGE)
    negative = sum(p.stretch.steps for p in plans if p.reward < 0)
    assert negative >= 0.9 * len(lab) and all(p.reward < 0 for p in plans)
    assert plans[0].coarse and plans[0].reward == -1.0


def test_a_session_on_code_maze_bags_writes_annotations_that_resolve(tmp_path) -> None:
    run = open_run(tmp_path, 'code-run')
    eps = {8: code_episode('lured', 1), 9: code_episode('true path', 2)}
    for number, (states, actions, rewards, term) in eps.items():
        write_maze_episode(run, number,
                           stamps_ns=number * 10**12 + CODE_DT * np.arange(len(states)),
                           states=states, actions=actions, rewards=rewards, terminated=term,
                           sim_episode=number + 1, domain='maze-code')
    decoder = MazeDecoder(domain='maze-code')
    rep = review_session(run.run_dir, 9, CODE_USER, layout=CODE_JUDGE, decoder=decoder,
                         clock=lambda: 7)
    assert rep.reviewed == [9, 8] and rep.revision == 1 and not rep.unreadable
    aset = load_annotations(annotations_path(run.run_dir))
    assert aset.revision == 1 and len(aset.annotations) == len(rep.planned) >= 2
    rewards = {n: [a.reward for a in aset.annotations if a.episode == n] for n in eps}
    assert rewards[9] and all(r > 0 for r in rewards[9])     # the true path: positive
    assert rewards[8] and all(r < 0 for r in rewards[8])     # lured to the wall: negative
    # The time model at 0.1 s a step: 100 s and ~72 s of sim time watched at 16x, 10 s a
    # coarse annotation, 20 s a fine one.
    watch = sum((len(eps[n][0]) - 1) * 0.1 / CODE_USER.playback_speed for n in eps)
    cost = sum(CODE_USER.coarse_s if p.coarse else CODE_USER.fine_s for p in rep.planned)
    assert rep.seconds == pytest.approx(watch + cost) and rep.seconds <= 300.0
    # The learner side reads the file and the code maze's bags as they are: every span
    # resolves to the states it covers, with the actions recorded.
    fb = HumanFeedback(maze_code_spec(), FeedbackConfig(),
                       BagEpisodeSource(tmp_path, MazeDecoder(domain='maze-code')))
    applied = fb.apply(aset)
    assert applied.rejected_total == 0 and applied.accepted == len(aset.annotations)
    assert applied.samples == sum(p.stretch.steps for p in rep.planned)
    # Actions decoded from /maze/cmd_vel at the code's velocities; the last state of an
    # episode (no action taken in it) has none.
    acts = fb.samples().actions
    assert set(np.unique(acts).tolist()) <= {-1, 0, 1, 2} and (acts == -1).sum() <= len(eps)
    assert len(set(acts[acts >= 0].tolist())) >= 2
    assert fb.value(eps[9][0][100:101])[0] > 0.5 > -0.5 > fb.value(eps[8][0][-1:])[0]
