"""Human feedback H: resolution of spans, generalisation, replacement, rejections, shaping."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from idrrl_interfaces.annotations import Annotation, AnnotationSet
from idrrl_learner.agents import QLearningAgent
from idrrl_learner.config import QLearningConfig, TileCodingConfig
from idrrl_learner.domains.maze import MazeVectorEnv, maze_spec
from idrrl_learner.errors import ConfigError
from idrrl_learner.feedback import (
    EpisodeStates,
    FeedbackConfig,
    FeedbackSourceError,
    HumanFeedback,
    ShapedReward,
    apply_direct_updates,
    span_indices,
)
from idrrl_learner.runner import train

SPEC = maze_spec()
MS = 1_000_000
DT = 250 * MS


def episode(states, actions=None, t0: int = 10**9) -> EpisodeStates:
    states = np.asarray(states, dtype=np.float64)
    stamps = t0 + DT * np.arange(len(states), dtype=np.int64)
    acts = None if actions is None else np.asarray(actions, dtype=np.int64)
    return EpisodeStates(stamps, states, acts, int(stamps[0]), int(stamps[-1]))


class DictSource:
    """Episodes in memory; ``errors`` maps (run, episode) to an exception to raise."""

    def __init__(self, episodes=None, errors=None) -> None:
        self.episodes = dict(episodes or {})
        self.errors = dict(errors or {})
        self.calls = 0

    def __call__(self, run_id: str, ep: int) -> EpisodeStates:
        self.calls += 1
        if (run_id, ep) in self.errors:
            raise self.errors[(run_id, ep)]
        if (run_id, ep) not in self.episodes:
            raise FeedbackSourceError('unknown_episode', f'no episode {ep} of {run_id}')
        return self.episodes[(run_id, ep)]


def ann(i: int, ep: int, start_ns: int, end_ns: int, reward: float, run: str = 'r1',
        edited: int = 0) -> Annotation:
    return Annotation(f'a{i}', run, ep, start_ns, end_ns, reward, 1, 1 + edited)


def line(n: int, x0: float, y: float = 5.0, dx: float = 0.25) -> np.ndarray:
    return np.column_stack([x0 + dx * np.arange(n), np.full(n, y), np.zeros(n)])


CFG = FeedbackConfig(width=0.1, n_tilings=16, variables='0,1')


def make(cfg: FeedbackConfig = CFG, source=None, b: int = 1) -> HumanFeedback:
    return HumanFeedback(SPEC, cfg, source or DictSource(), num_learners=b)


def h1(fb: HumanFeedback, points, learner: int = 0) -> np.ndarray:
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    return fb.value_at(learner, pts)


def test_span_covers_the_state_shown_at_its_start_and_those_in_it() -> None:
    stamps = np.array([100, 200, 300, 400])
    assert span_indices(stamps, 250, 350).tolist() == [1, 2]   # 200 is shown at 250
    assert span_indices(stamps, 200, 200).tolist() == [1]      # a zero-length span
    assert span_indices(stamps, 50, 250).tolist() == [0, 1]    # before the first: from it
    assert span_indices(stamps, 50, 60).tolist() == []         # entirely before any state
    assert span_indices(stamps, 410, 500).tolist() == [3]


def test_h_learns_the_sign_of_the_feedback() -> None:
    src = DictSource({('r1', 0): episode(line(8, 1.0, 2.0)),
                      ('r1', 1): episode(line(8, 1.0, 8.0))})
    fb = make(source=src)
    t0 = 10**9
    rep = fb.apply(AnnotationSet('r1', 1, (ann(0, 0, t0, t0 + 7 * DT, -1.0),
                                           ann(1, 1, t0, t0 + 7 * DT, 0.5))))
    assert rep.status == 'applied' and rep.accepted == 2 and rep.rejected_total == 0
    assert rep.samples == 16 == fb.samples_held()
    np.testing.assert_allclose(h1(fb, line(8, 1.0, 2.0)[:, :2]), -1.0)
    np.testing.assert_allclose(h1(fb, line(8, 1.0, 8.0)[:, :2]), 0.5)
    # Far from both: nothing.
    assert h1(fb, [(8.0, 5.0)])[0] == 0.0


def test_h_generalises_within_the_width_and_not_beyond() -> None:
    src = DictSource({('r1', 0): episode([[3.0, 3.0, 0.0]])})
    fb = make(source=src)
    fb.apply(AnnotationSet('r1', 1, (ann(0, 0, 10**9, 10**9, -1.0),)))
    w = fb.tile_width  # 1 m in x and y (width 0.1 of 10 m)
    np.testing.assert_allclose(w, [1.0, 1.0])
    assert h1(fb, [(3.0, 3.0)])[0] == -1.0
    near = h1(fb, [(3.25, 3.0), (3.0, 3.25), (2.75, 2.75)])
    # A quarter width away about 3/4 of the tilings still share the tile.
    assert np.all((near < -0.6) & (near > -0.9)), near
    half = h1(fb, [(3.5, 3.0)])[0]
    assert -0.6 < half < -0.4
    # One full width away in any chosen variable, no tiling shares a tile: exactly 0.
    assert np.all(h1(fb, [(4.01, 3.0), (1.99, 3.0), (3.0, 4.01), (3.0, 1.99)]) == 0.0)
    # The heading is not a chosen variable: H ignores it.
    assert fb.value_at(0, np.array([[3.0, 3.0, 2.5]]))[0] == -1.0
    # |H| <= the largest |reward| given: overlapping feedback is averaged, not summed.
    src.episodes[('r1', 1)] = episode([[3.0, 3.0, 0.0]] * 5)
    fb.apply(AnnotationSet('r1', 2, (ann(0, 0, 10**9, 10**9, -1.0),
                                     ann(1, 1, 10**9, 10**9 + 4 * DT, -1.0))))
    assert h1(fb, [(3.0, 3.0)])[0] == -1.0


def test_wider_width_reaches_further() -> None:
    src = DictSource({('r1', 0): episode([[3.0, 3.0, 0.0]])})
    narrow, wide = make(source=src), make(FeedbackConfig(width=0.25, variables='0,1'), src)
    aset = AnnotationSet('r1', 1, (ann(0, 0, 10**9, 10**9, 1.0),))
    narrow.apply(aset)
    wide.apply(aset)
    assert h1(narrow, [(4.5, 3.0)])[0] == 0.0
    assert h1(wide, [(4.5, 3.0)])[0] > 0.3


def test_edits_and_deletions_replace_by_id_and_revision() -> None:
    src = DictSource({('r1', 0): episode(line(4, 2.0)), ('r1', 1): episode(line(4, 6.0))})
    t0 = 10**9
    a = ann(0, 0, t0, t0 + 3 * DT, -1.0)
    b = ann(1, 1, t0, t0 + 3 * DT, 1.0)
    fb = make(source=src)
    assert fb.apply(AnnotationSet('r1', 1, (a, b))).status == 'applied'
    assert h1(fb, [(2.5, 5.0)])[0] == -1.0
    # Edit: a's reward becomes +0.5 (same id): it replaces, it is not averaged in.
    a2 = a.edited(now_ns=5, reward=0.5)
    fb.apply(AnnotationSet('r1', 2, (a2, b)))
    assert h1(fb, [(2.5, 5.0)])[0] == 0.5 and fb.annotations_held() == 2
    # The same revision again, or an older one, changes nothing.
    table = fb._table.copy()
    assert fb.apply(AnnotationSet('r1', 2, (a2, b))).status == 'stale'
    assert fb.apply(AnnotationSet('r1', 1, (a, b))).status == 'stale'
    np.testing.assert_array_equal(fb._table, table)
    # Delete a: absent from the next revision.
    fb.apply(AnnotationSet('r1', 3, (b,)))
    assert h1(fb, [(2.5, 5.0)])[0] == 0.0 and h1(fb, [(6.5, 5.0)])[0] == 1.0
    assert fb.samples_held() == 4 and fb.annotations_held() == 1
    # Order independence: the newest set alone gives the same H.
    fresh = make(source=src)
    fresh.apply(AnnotationSet('r1', 3, (b,)))
    np.testing.assert_array_equal(fresh._table, fb._table)
    # Another run's set is held beside it, not instead.
    src.episodes[('r2', 0)] = episode(line(4, 2.0, 1.0))
    fb.apply(AnnotationSet('r2', 1, (ann(7, 0, t0, t0 + 3 * DT, -1.0, run='r2'),)))
    assert fb.runs() == {'r1': 3, 'r2': 1} and fb.annotations_held() == 2


def test_rejections_are_counted_with_reasons_and_nothing_raises() -> None:
    t0 = 10**9
    src = DictSource({('r1', 0): episode(line(4, 2.0)),
                      ('r1', 1): EpisodeStates(np.array([t0 + DT]), np.array([[2.0, 5.0, 0.0]]),
                                               None, t0, t0 + 2 * DT)},
                     errors={('r1', 5): OSError('disk on fire'),
                             ('r1', 6): FeedbackSourceError('unreadable_bag', 'corrupt chunk')})
    nan = ann(3, 0, t0, t0 + DT, -1.0)
    object.__setattr__(nan, 'reward', math.nan)  # bypass the contract's own check
    anns = (ann(0, 0, t0, t0 + DT, -1.0),                 # fine
            ann(1, 9, t0, t0 + DT, -1.0),                 # unknown episode
            ann(2, 0, t0 - 5, t0 + DT, -1.0),             # starts before the episode
            nan,                                          # non-finite reward
            ann(4, 5, t0, t0 + DT, -1.0),                 # source raised OSError
            ann(5, 6, t0, t0 + DT, -1.0),                 # unreadable bag
            ann(6, 1, t0, t0 + 10, -1.0),                 # no state at or before the span
            ann(7, 0, t0, t0 + 4 * DT, -1.0))             # ends after the episode
    fb = make(source=src)
    rep = fb.apply(AnnotationSet('r1', 1, anns))
    assert rep.status == 'applied' and rep.accepted == 1
    assert dict(rep.rejected) == {'unknown_episode': 1, 'span_outside_episode': 2,
                                  'non_finite_reward': 1, 'unreadable_bag': 2,
                                  'no_states_in_span': 1}
    assert fb.rejected_counts() == rep.rejected
    msgs = {r.annotation_id: r.message for r in rep.rejections}
    assert 'disk on fire' in msgs['a4'] and 'OSError' in msgs['a4']
    assert f'[{t0 - 5}, {t0 + DT}]' in msgs['a2'] and 'covers' in msgs['a2']
    assert 'unknown episode' not in msgs['a0'] if 'a0' in msgs else True
    assert 'rejected: no_states_in_span 1' in rep.summary()
    # Not a set at all, or a bad learner: reported, not raised.
    bad = fb.apply(42)  # type: ignore[arg-type]
    assert bad.status == 'invalid' and bad.rejected['malformed'] == 1
    assert fb.apply(AnnotationSet('r1', 9, ()), learner=3).status == 'invalid'
    # The accepted annotation still counts.
    assert h1(fb, [(2.0, 5.0)])[0] == -1.0


def test_a_source_that_returns_garbage_is_an_unreadable_bag() -> None:
    src = DictSource({('r1', 0): EpisodeStates(np.array([1, 2]), np.zeros((2, 5)), None, 1, 2)})
    rep = make(source=src).apply(AnnotationSet('r1', 1, (ann(0, 0, 1, 2, 1.0),)))
    assert rep.rejected == {'unreadable_bag': 1}
    assert 'expected (K, 3)' in rep.rejections[0].message


def test_state_action_feedback_uses_the_recorded_action() -> None:
    t0 = 10**9
    src = DictSource({('r1', 0): episode(line(4, 2.0), actions=[0, 0, 0, -1])})
    fb = make(FeedbackConfig(width=0.1, variables='0,1', target='state_action'), src)
    fb.apply(AnnotationSet('r1', 1, (ann(0, 0, t0, t0 + 2 * DT, -1.0),)))
    s = np.array([[2.25, 5.0, 0.0]])
    assert fb.value(s, np.array([0]))[0] == -1.0
    assert fb.value(s, np.array([4]))[0] == 0.0
    # A state without a recorded action counts for every action.
    fb.apply(AnnotationSet('r1', 2, (ann(0, 0, t0 + 3 * DT, t0 + 3 * DT, 1.0),)))
    s3 = np.array([[2.75, 5.0, 0.0]])
    assert fb.value(s3, np.array([4]))[0] == 1.0 and fb.value(s3, np.array([0]))[0] == 1.0
    shaped = ShapedReward(fb)
    # State-action shaping reads H(s, a), not H(s').
    assert shaped(s3, np.array([4]), np.array([0.5]), np.array([[9.0, 9.0, 0.0]]))[0] == 1.5


def test_shaping_changes_the_update_by_exactly_w_h_of_s_next() -> None:
    t0 = 10**9
    src = DictSource({('r1', 0): episode(line(4, 2.0)), ('r2', 0): episode(line(4, 6.0))})
    w = 2.5
    fb = make(FeedbackConfig(shaping_weight=w, width=0.1, variables='0,1'), src, b=2)
    fb.apply(AnnotationSet('r1', 1, (ann(0, 0, t0, t0 + 3 * DT, -1.0),)), learner=0)
    fb.apply(AnnotationSet('r2', 1, (ann(0, 0, t0, t0 + 3 * DT, 0.6, run='r2'),)), learner=1)
    q_cfg = QLearningConfig(tiles=TileCodingConfig(n_tilings=8, intervals=8))
    agent = QLearningAgent(SPEC, q_cfg, 2, seed=0)
    rng = np.random.default_rng(1)
    agent.levels[0].weights[:] = rng.normal(size=agent.levels[0].weights.shape)
    s = np.array([[2.0, 4.9, 0.1], [6.0, 4.9, 0.1]])
    s2 = np.array([[2.25, 5.0, 0.1], [6.25, 5.0, 0.1]])
    a = np.array([3, 3])
    r = np.array([0.2, -0.1])
    shaped = ShapedReward(fb)(s, a, r, s2)
    term = shaped - r
    np.testing.assert_allclose(term, [w * -1.0, w * 0.6])
    np.testing.assert_array_equal(term, w * fb.value(s2))

    def delta(agent_, rewards):
        f, f2 = agent_.features(s), agent_.features(s2)
        return agent_.update(f, agent_.q_values(f), a, rewards, f2, agent_.q_values(f2),
                             np.zeros(2, dtype=bool)).td_error

    d_plain = delta(copy.deepcopy(agent), r)
    d_shaped = delta(copy.deepcopy(agent), shaped)
    np.testing.assert_allclose(d_shaped - d_plain, term, rtol=0, atol=1e-12)
    # Without feedback (or in direct_q mode) shaping adds nothing.
    assert np.all(ShapedReward(make(b=2))(s, a, r, s2) == r)
    direct = make(FeedbackConfig(integration='direct_q', variables='0,1'), src, b=2)
    direct.apply(AnnotationSet('r1', 1, (ann(0, 0, t0, t0 + 3 * DT, -1.0),)))
    assert np.all(ShapedReward(direct)(s, a, r, s2) == r)
    assert ShapedReward(fb).one(s[0], 3, 0.2, s2[0], learner=0) == pytest.approx(0.2 - w)
    assert ShapedReward(fb).one(s[1], 3, 0.2, s2[1], learner=1) == pytest.approx(0.2 + 0.6 * w)


def test_runner_passes_the_acting_state_and_logs_both_returns() -> None:
    env = MazeVectorEnv(2, max_episode_steps=20)
    agent = QLearningAgent(env.spec, QLearningConfig(
        tiles=TileCodingConfig(n_tilings=4, intervals=4)), 2, seed=0)
    calls = []

    def shaping(states, actions, rewards, next_states):
        calls.append((states.copy(), next_states.copy()))
        return rewards + 0.5

    log = train(agent, env, 3, seed=0, shaping=shaping)
    starts = 0
    for (_, nxt), (cur, _) in zip(calls[:-1], calls[1:], strict=True):
        same = np.all(cur == nxt, axis=1)
        # Each step's state is the previous step's next state, unless the copy restarted.
        starts += int((~same).sum())
        assert np.all(same | (cur[:, :2] == env.layout.start).all(axis=1))
    assert starts >= 2
    np.testing.assert_allclose(log.shaped_returns - log.returns, 0.5 * log.lengths)


def test_direct_q_updates_the_annotated_learner_once_per_version() -> None:
    t0 = 10**9
    src = DictSource({('r1', 0): episode(line(4, 2.0))})
    fb = make(FeedbackConfig(integration='direct_q', variables='0,1', shaping_weight=1.0),
              src, b=2)
    agent = QLearningAgent(SPEC, QLearningConfig(tiles=TileCodingConfig(n_tilings=8,
                                                                        intervals=8)), 2, 0)
    s = np.array([[2.25, 5.0, 0.0], [2.25, 5.0, 0.0]])
    before = agent.q_values(agent.features(s)).copy()
    a = ann(0, 0, t0, t0 + 3 * DT, -1.0)
    rep = fb.apply(AnnotationSet('r1', 1, (a,)), learner=1)
    assert rep.new_direct_samples == 4
    assert apply_direct_updates(agent, fb, learner=1) == 4 * 9  # every action, each sample
    after = agent.q_values(agent.features(s))
    np.testing.assert_array_equal(after[0], before[0])  # learner 0 untouched
    assert np.all(after[1] < before[1])                 # negative feedback lowered Q
    # The same content again (a new revision, unchanged annotation): no new updates.
    fb.apply(AnnotationSet('r1', 2, (a,)), learner=1)
    assert apply_direct_updates(agent, fb, learner=1) == 0
    # An edit is a new version: applied once more.
    fb.apply(AnnotationSet('r1', 3, (a.edited(now_ns=9, reward=1.0),)), learner=1)
    assert apply_direct_updates(agent, fb, learner=1) == 36


@pytest.mark.parametrize(('kw', 'match'), [
    ({'width': 0.0}, 'width'),
    ({'width': 1.5}, 'width'),
    ({'shaping_weight': -1.0}, 'shaping_weight'),
    ({'shaping_weight': math.inf}, 'shaping_weight'),
    ({'variables': 'x,y'}, 'variables'),
    ({'variables': '0,0'}, 'variables'),
    ({'target': 'action'}, 'target'),
    ({'integration': 'policy'}, 'integration'),
    ({'n_tilings': 0}, 'n_tilings'),
])
def test_config_validation(kw, match) -> None:
    with pytest.raises(ConfigError, match=match):
        FeedbackConfig(**kw)


def test_variables_out_of_range_for_the_domain() -> None:
    with pytest.raises(ConfigError, match='below 3'):
        make(FeedbackConfig(variables='0,3'))
    assert FeedbackConfig(width=0.3).intervals == 3


def test_config_feeds_ros_parameters_and_flags() -> None:
    import argparse

    from idrrl_learner.config import (
        add_arguments,
        flat_fields,
        from_arguments,
        from_flat_dict,
        to_flat_dict,
    )

    fields = flat_fields(FeedbackConfig)
    assert set(fields) == {'shaping_weight', 'width', 'n_tilings', 'variables', 'target',
                           'integration', 'memory_size', 'near_radius', 'near_uses',
                           'gamma_phi'}
    assert all(help_text for _, _, help_text in fields.values())
    cfg = FeedbackConfig(shaping_weight=3.0, variables='0,1', target='state_action')
    assert from_flat_dict(FeedbackConfig, to_flat_dict(cfg)) == cfg
    parser = argparse.ArgumentParser()
    add_arguments(parser, FeedbackConfig, prefix='feedback.')
    ns = parser.parse_args(['--feedback.width', '0.2', '--feedback.integration', 'direct_q'])
    got = from_arguments(FeedbackConfig, ns, prefix='feedback.')
    assert got.width == 0.2 and got.integration == 'direct_q' and got.n_tilings == 16
