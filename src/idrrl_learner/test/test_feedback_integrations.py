"""The feedback integrations besides per-step shaping (FeedbackConfig.integration):
'direct_q_code' (the author's maze: s' = s, every action, through the traces, earlier
sessions again), 'near_state' (the author's switched-off shaping) and 'potential'."""

from __future__ import annotations

import numpy as np
import pytest

from idrrl_interfaces.annotations import Annotation, AnnotationSet
from idrrl_learner.agents import QLearningAgent
from idrrl_learner.config import QLearningConfig, TileCodingConfig
from idrrl_learner.domains.maze import maze_spec
from idrrl_learner.errors import ConfigError
from idrrl_learner.feedback import (
    EpisodeStates,
    FeedbackConfig,
    FeedbackSourceError,
    HumanFeedback,
    ShapedReward,
    apply_direct_updates,
)

SPEC = maze_spec()   # x, y in [0, 10] m, heading in [-pi, pi); 9 actions
DT = 250_000_000
T0 = 10**9


def episode(states: np.ndarray) -> EpisodeStates:
    stamps = T0 + DT * np.arange(len(states), dtype=np.int64)
    return EpisodeStates(stamps, np.asarray(states, dtype=np.float64), None,
                         int(stamps[0]), int(stamps[-1]))


class Source:
    def __init__(self, episodes: dict) -> None:
        self.episodes = episodes

    def __call__(self, run_id: str, ep: int) -> EpisodeStates:
        if (run_id, ep) not in self.episodes:
            raise FeedbackSourceError('unknown_episode', f'no episode {ep} of {run_id}')
        return self.episodes[(run_id, ep)]


def ann(i: int, ep: int, first: int, last: int, reward: float, edited: int = 0) -> Annotation:
    """Annotation of the recorded states first..last of episode ``ep`` of run r1."""
    return Annotation(f'a{i}', 'r1', ep, T0 + first * DT, T0 + last * DT, reward, 1, 1 + edited)


POINTS = np.array([[2.0, 5.0, 0.0], [4.0, 5.0, 0.0], [6.0, 5.0, 0.0], [8.0, 5.0, 0.0]])
SOURCE = Source({('r1', 0): episode(POINTS[:2]), ('r1', 1): episode(POINTS[2:])})


def feedback(integration: str, b: int = 1, **kw: object) -> HumanFeedback:
    cfg = FeedbackConfig(integration=integration, variables='0,1', **kw)  # type: ignore[arg-type]
    return HumanFeedback(SPEC, cfg, SOURCE, num_learners=b)


def agent(b: int = 1, traces: str = 'none') -> QLearningAgent:
    q = QLearningConfig(alpha=0.5, epsilon=0.0, traces=traces, trace_lambda=0.5,
                        tiles=TileCodingConfig(n_tilings=1, intervals=10))  # 1 m x 1 m cells
    return QLearningAgent(SPEC, q, b, 0)


def q_at(a: QLearningAgent, points: np.ndarray) -> np.ndarray:
    return np.stack([a.q_values(a.features(p[None]))[0] for p in points])


# --- 'direct_q_code' ------------------------------------------------------------------------

def test_direct_q_code_updates_every_action_with_s_prime_equal_to_s() -> None:
    fb, ag = feedback('direct_q_code'), agent()
    rep = fb.apply(AnnotationSet('r1', 1, (ann(0, 0, 0, 0, 2.0),)))
    assert rep.new_direct_samples == 1
    assert apply_direct_updates(ag, fb) == SPEC.n_actions
    q = q_at(ag, POINTS[:1])[0]
    # Q = 0 everywhere before: each action's target is 2 + 0.99 max Q(s); the first update
    # gives 1.0 to action 0; the later ones bootstrap from that same state's new values.
    expected = np.zeros(SPEC.n_actions)
    for a in range(SPEC.n_actions):
        expected[a] += 0.5 * (2.0 + 0.99 * expected.max() - expected[a])
    np.testing.assert_allclose(q, expected)
    # the other states are untouched (s' = s: nothing is learned about a next state)
    np.testing.assert_array_equal(q_at(ag, POINTS[1:]), 0.0)


def test_direct_q_code_applies_earlier_sessions_again() -> None:
    fb = feedback('direct_q_code')
    first = fb.apply(AnnotationSet('r1', 1, (ann(0, 0, 0, 1, 1.0),)))
    assert first.new_direct_samples == 2
    assert fb.take_direct_samples().size == 2
    # the second session brings one more annotation: both sessions' samples are queued, the
    # first one's before
    second = fb.apply(AnnotationSet('r1', 2, (ann(0, 0, 0, 1, 1.0), ann(1, 1, 0, 0, -1.0))))
    assert second.new_direct_samples == 3
    queued = fb.take_direct_samples()
    np.testing.assert_array_equal(queued.rewards, [1.0, 1.0, -1.0])
    np.testing.assert_array_equal(queued.states, [POINTS[0], POINTS[1], POINTS[2]])
    # a resent set with nothing new is no session; an edit (a new version) is, and the
    # deleted annotation 0 is not applied again
    assert fb.apply(AnnotationSet('r1', 3, (ann(0, 0, 0, 1, 1.0), ann(1, 1, 0, 0, -1.0)))) \
        .new_direct_samples == 0
    rep = fb.apply(AnnotationSet('r1', 4, (ann(1, 1, 0, 0, -3.0, edited=1),)))
    assert rep.new_direct_samples == 1     # a0 deleted, a1's old version replaced
    np.testing.assert_array_equal(fb.take_direct_samples().rewards, [-3.0])
    # a later session applies a1's new version again, before its own
    rep = fb.apply(AnnotationSet('r1', 5, (ann(1, 1, 0, 0, -3.0, edited=1),
                                           ann(2, 0, 1, 1, 0.5))))
    np.testing.assert_array_equal(fb.take_direct_samples().rewards, [-3.0, 0.5])
    # a stale revision changes nothing
    assert fb.apply(AnnotationSet('r1', 2, ())).status == 'stale'


@pytest.mark.parametrize('epsilon', [0.0, 0.5])
def test_direct_q_code_runs_through_the_traces_as_coded(epsilon: float) -> None:
    """Against a plain re-implementation of QTiles::e_update over the sequence of direct
    updates: each update's delta moves every (row, action) still traced; after it the
    learner picks epsilon-greedily at s' = s, and a pick other than the first greedy action
    cuts the traces."""
    q = QLearningConfig(alpha=0.5, epsilon=epsilon, traces='accumulating', trace_lambda=0.5,
                        tiles=TileCodingConfig(n_tilings=1, intervals=10))
    ag = QLearningAgent(SPEC, q, 1, 0)
    rng = np.random.default_rng(1)
    ag.levels[0].weights[...] = rng.uniform(0.0, 0.01, ag.levels[0].weights.shape)  # no ties
    w = ag.levels[0].weights[0].copy()
    fb = feedback('direct_q_code')
    fb.apply(AnnotationSet('r1', 1, (ann(0, 0, 0, 1, 1.0), ann(1, 1, 0, 1, -2.0))))
    assert apply_direct_updates(ag, fb) == 4 * SPEC.n_actions
    # the reference, drawing the agent's random numbers in the agent's order
    draws = np.random.default_rng(0)
    rows = ag.levels[0].coder.indices(POINTS)[:, 0]
    trace: dict[tuple[int, int], float] = {}
    cut, cuts = False, 0
    for row, r in zip(rows, [1.0, 1.0, -2.0, -2.0], strict=True):
        for a in range(SPEC.n_actions):
            qs = w[row].copy()
            ties = draws.random(qs.shape)
            if epsilon > 0:
                u, random_a = draws.random(), int(draws.integers(0, SPEC.n_actions))
            best = np.flatnonzero(qs == qs.max())
            greedy = int(best[np.argmax(ties[best])])
            pick = random_a if epsilon > 0 and u < epsilon else greedy
            factor = 0.0 if cut else 0.99 * 0.5
            trace = {k: v * factor for k, v in trace.items() if v * factor >= 0.01}
            trace[(row, a)] = trace.get((row, a), 0.0) + 1.0
            delta = r + 0.99 * qs.max() - qs[a]
            for (rr, aa), v in trace.items():
                w[rr, aa] += 0.5 * delta * v
            cut = pick != int(np.argmax(qs))
            cuts += cut
    np.testing.assert_allclose(ag.levels[0].weights[0], w, rtol=0, atol=1e-12)
    assert (cuts > 5) == (epsilon > 0)   # the epsilon-greedy picks did cut the traces
    assert ag.traces is not None and ag.traces.count[0] == 0  # none left for the next episode


# --- 'near_state' ---------------------------------------------------------------------------

def test_near_state_rewards_the_first_near_feedback_state_a_limited_number_of_times() -> None:
    fb = feedback('near_state', near_uses=3, shaping_weight=2.0)
    fb.apply(AnnotationSet('r1', 1, (ann(0, 0, 0, 1, 5.0), ann(1, 1, 0, 0, -1.0))))
    shaped = ShapedReward(fb)
    s = np.array([[2.2, 4.9, 1.0]])        # within 0.25 m of (2, 5) in x and y
    far = np.array([[2.3, 5.0, 0.0]])      # 0.3 m away in x
    a, r = np.array([0]), np.array([1.0])
    assert shaped(far, a, r, far)[0] == 1.0
    got = [shaped(s, a, r, far)[0] for _ in range(4)]
    assert got == [11.0, 11.0, 11.0, 1.0]  # 1 + 2 * 5, three times, then used up
    assert shaped.one(POINTS[2], 0, 0.0, POINTS[2]) == -2.0  # the online form; (6, 5): -1
    # another revision: the used-up state stays used up, a new annotation starts afresh
    fb.apply(AnnotationSet('r1', 2, (ann(0, 0, 0, 1, 5.0), ann(2, 1, 1, 1, 4.0))))
    assert shaped(s, a, r, far)[0] == 1.0
    assert shaped.one(POINTS[3], 0, 0.0, POINTS[3]) == 8.0


def test_near_state_takes_the_lexicographically_first_match() -> None:
    src = Source({('r1', 0): episode(np.array([[5.1, 5.0, 0.0], [4.9, 5.2, 0.0]]))})
    cfg = FeedbackConfig(integration='near_state', variables='0,1')
    fb = HumanFeedback(SPEC, cfg, src)
    fb.apply(AnnotationSet('r1', 1, (Annotation('a', 'r1', 0, T0, T0, 1.0, 1, 1),
                                     Annotation('b', 'r1', 0, T0 + DT, T0 + DT, 7.0, 1, 1))))
    # both are within 0.25 of (5.0, 5.1): (4.9, 5.2) sorts first
    assert fb.near_bonus(0, np.array([5.0, 5.1, 0.0])) == 7.0


# --- 'potential' ----------------------------------------------------------------------------

def test_potential_shaping_is_gamma_phi_next_minus_phi_and_zero_after_the_end() -> None:
    fb = feedback('potential', gamma_phi=0.9, shaping_weight=2.0, width=0.1, n_tilings=1)
    fb.apply(AnnotationSet('r1', 1, (ann(0, 0, 0, 0, 3.0),)))   # H = 3 around (2, 5)
    shaped = ShapedReward(fb)
    on, off = POINTS[:1], POINTS[2:3]
    a, r = np.array([0]), np.array([0.0])
    assert fb.value(on)[0] == 3.0 and fb.value(off)[0] == 0.0
    assert shaped(off, a, r, on)[0] == pytest.approx(0.9 * 2 * 3.0)       # arriving
    assert shaped(on, a, r, off)[0] == pytest.approx(-2 * 3.0)            # leaving
    assert shaped(on, a, r, on)[0] == pytest.approx(2 * 3.0 * (0.9 - 1))  # staying costs
    assert shaped(off, a, r, on, np.array([True]))[0] == 0.0              # a terminal s'
    assert shaped.one(on[0], 0, 0.0, on[0], terminated=True) == pytest.approx(-6.0)
    # around a loop that returns to its start, the shaping sums to (gamma - 1) * stuff <= 0
    # for a positive potential: circling through feedback earns nothing
    loop = [on, off, on]
    total = sum(0.9 ** k * shaped(loop[k], a, r, loop[k + 1])[0] for k in range(2))
    assert total == pytest.approx(0.9 ** 2 * 6.0 - 6.0)


def test_potential_needs_state_feedback() -> None:
    with pytest.raises(ConfigError, match='target'):
        FeedbackConfig(integration='potential', target='state_action')


@pytest.mark.parametrize(('kw', 'match'), [({'near_radius': 0.0}, 'near_radius'),
                                           ({'near_uses': 0}, 'near_uses'),
                                           ({'gamma_phi': 1.5}, 'gamma_phi')])
def test_bad_settings_are_refused(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        FeedbackConfig(**kw)
