"""The two readings of IDRRL: the thesis's text (the defaults) and the author's code.

The switching schedule of the code reading is pinned exactly: with every episode passing the
level changes after 55, then 105, then 155 episodes (50 d + 5); with none passing after 255
for d < 5 (the 250 cap) and 50 d + 5 above; a streak of 4 passing episodes does not switch.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from idrrl_learner.agents import IDRRLAgent, QLearningAgent, corner_box
from idrrl_learner.checkpoint import load_agent, save_agent
from idrrl_learner.config import (
    DRRLConfig,
    IDRRLConfig,
    QLearningConfig,
    TileCodingConfig,
    for_reading,
    from_flat_dict,
    to_flat_dict,
)
from idrrl_learner.domains import DomainSpec, make_vector_env
from idrrl_learner.errors import ConfigError
from idrrl_learner.reducers import PCAReducer

SMALL_Q = QLearningConfig(tiles=TileCodingConfig(n_tilings=4, intervals=4))


def _spec(n: int) -> DomainSpec:
    low = -np.arange(1, n + 1, dtype=np.float64)
    return DomainSpec(f'box{n}', low, -low, tuple(f'x{i}' for i in range(n)), 3,
                      ('a', 'b', 'c'), 100, 1.0)


def _pca(n: int, seed: int = 0, standardize: bool = True, scale: float = 1.0) -> PCAReducer:
    rng = np.random.default_rng(seed)
    x = scale * rng.normal(size=(500, n)) @ rng.normal(size=(n, n))
    return PCAReducer(standardize=standardize).fit(x)


def _agent(n: int, reading: str = 'code', b: int = 1, **over: object) -> IDRRLAgent:
    # The tiling only: a whole q= would override the reading's Q-learning fields too.
    cfg = for_reading(IDRRLConfig, reading, **{'q.tiles': SMALL_Q.tiles}, **over)
    return IDRRLAgent(_spec(n), cfg, _pca(n), num_learners=b, seed=3)


def _switch_points(agent: IDRRLAgent, fractions: list[float] | float,
                   episodes: int) -> list[int]:
    """Episode numbers (1-based) after which the learner moved up."""
    out = []
    mask = np.ones(agent.num_learners, dtype=bool)
    for e in range(1, episodes + 1):
        f = fractions if isinstance(fractions, float) else fractions[(e - 1) % len(fractions)]
        if agent.end_episodes(mask, np.full(agent.num_learners, f))[0]:
            out.append(e)
    return out


# --- the bundles --------------------------------------------------------------------------

def test_the_text_reading_is_the_default_and_changes_nothing() -> None:
    assert for_reading(IDRRLConfig, 'text') == IDRRLConfig()
    assert for_reading(QLearningConfig, 'text') == QLearningConfig()
    assert IDRRLConfig().reading == 'text'


def test_the_code_reading_sets_every_field_of_its_bundle() -> None:
    c = for_reading(IDRRLConfig, 'code')
    assert (c.convergence_threshold, c.convergence_strict) == (0.9, True)
    assert (c.min_episodes_factor, c.count_cap, c.streak) == (50, 250, 5)
    assert c.r_max == 0.0 and c.top_level == 'raw' and c.level_box == 'corners'
    assert c.level_intervals == 4 and c.standardize is False
    assert c.q.init_high == pytest.approx(1 / 32) and c.q.bootstrap_terminal is True
    assert c.q.reading == 'code' and c.reading == 'code'
    d = for_reading(DRRLConfig, 'code', d=2)
    assert (d.level_box, d.level_intervals, d.standardize, d.q.init_high) == (
        'corners', 4, False, 1 / 32)


def test_each_field_of_the_bundle_stays_overridable() -> None:
    c = for_reading(IDRRLConfig, 'code', r_max=100.0, streak=2, **{'q.init_high': 0.0})
    assert c.r_max == 100.0 and c.streak == 2 and c.q.init_high == 0.0
    assert c.count_cap == 250 and c.q.bootstrap_terminal is True
    # The same through flat dotted names (CLI flags, ROS parameters).
    f = from_flat_dict(IDRRLConfig, {'reading': 'code', 'top_level': 'codes'})
    assert f.top_level == 'codes' and f.level_box == 'corners'


def test_a_config_round_trips_through_its_flat_dict() -> None:
    c = for_reading(IDRRLConfig, 'code', streak=3)
    assert from_flat_dict(IDRRLConfig, to_flat_dict(c)) == c


@pytest.mark.parametrize(('field', 'value'), [
    ('reading', 'thesis'), ('streak', 0), ('count_cap', -1), ('min_episodes_factor', 1.5),
    ('top_level', 'full'), ('level_box', 'data'), ('level_intervals', -2),
    ('convergence_strict', 'yes'), ('standardize', 1),
])
def test_bad_values_are_refused_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        IDRRLConfig(**{field: value})


def test_q_learning_fields_are_checked() -> None:
    with pytest.raises(ConfigError, match='init_high'):
        QLearningConfig(init_high=-0.1)
    with pytest.raises(ConfigError, match='bootstrap_terminal'):
        QLearningConfig(bootstrap_terminal=1)  # type: ignore[arg-type]


# --- the switching schedule ---------------------------------------------------------------

def test_always_passing_switches_after_55_then_105_then_155_episodes() -> None:
    agent = _agent(4)
    points = _switch_points(agent, 1.0, 400)
    assert points == [55, 55 + 105, 55 + 105 + 155]
    assert int(agent.current_dim[0]) == 4
    # 25 n (n - 1) + 5 (n - 1) episodes to reach d = n = 4.
    assert points[-1] == 25 * 4 * 3 + 5 * 3


def test_never_passing_is_forced_after_255_below_d5_and_50d_plus_5_above() -> None:
    agent = _agent(8)
    points = _switch_points(agent, 0.0, 2000)
    gaps = np.diff([0, *points]).tolist()
    assert gaps == [255, 255, 255, 255, 255, 305, 355]


def test_the_threshold_is_strict_in_the_code_and_not_in_the_text() -> None:
    code = _agent(4)
    assert _switch_points(code, 0.9, 60) == []         # 0.9 is not > 0.9 (and no cap yet)
    assert _switch_points(_agent(4), 0.9001, 60) == [55]
    text = _agent(4, 'text')
    assert _switch_points(text, 0.9, 3) == [1, 2, 3]   # the text: >= 0.9 after every episode


def test_a_streak_of_four_does_not_switch_and_the_fifth_does() -> None:
    # Episodes 51..: four passing, one failing, repeated: never 5 in a row before the cap.
    agent = _agent(4)
    pattern = [1.0] * 4 + [0.0]
    assert _switch_points(agent, pattern, 250) == []
    assert int(agent.current_dim[0]) == 1
    agent = _agent(4)
    assert _switch_points(agent, [1.0] * 4 + [0.0] + [1.0] * 5, 60) == [60]


def test_the_counter_and_streak_restart_at_a_switch() -> None:
    agent = _agent(4)
    _switch_points(agent, 1.0, 55)
    assert int(agent.episodes_in_level[0]) == 0 and int(agent._streak[0]) == 0
    assert int(agent.current_dim[0]) == 2


def test_learners_of_a_batch_switch_independently() -> None:
    agent = _agent(4, b=2)
    mask = np.ones(2, dtype=bool)
    for _ in range(55):
        agent.end_episodes(mask, np.array([1.0, 0.0]))
    assert agent.current_dim.tolist() == [2, 1]


def test_the_streak_is_kept_in_checkpoints(tmp_path) -> None:
    a = _agent(4)
    a.features(np.random.default_rng(0).uniform(-1, 1, (1, 4)))  # touches some tiles
    mask = np.ones(1, dtype=bool)
    for _ in range(53):
        a.end_episodes(mask, np.ones(1))
    assert int(a._streak[0]) == 3
    b = load_agent(save_agent(a, tmp_path / 'ck.npz'))
    assert int(b._streak[0]) == 3 and int(b.episodes_in_level[0]) == 53
    assert a.levels[0].touched.any()
    np.testing.assert_array_equal(a.levels[0].touched, b.levels[0].touched)
    np.testing.assert_array_equal(a.levels[0].weights, b.levels[0].weights)
    assert _switch_points(b, 1.0, 2) == [2]  # episode 55 of the level, as uninterrupted


def test_a_text_reading_checkpoint_of_an_older_build_loads_and_resumes_unchanged(
        tmp_path) -> None:
    """A checkpoint written before the code reading existed has none of its fields."""
    import json

    # 200-step episodes, not 1,000: the same paths (no level change in either; the resumed
    # episodes include goal-reaching ones, after 13 and 29 steps).
    env = make_vector_env('mc3d', 2, max_episode_steps=200)
    spec = env.spec
    red = PCAReducer().fit(np.random.default_rng(0).uniform(spec.state_low, spec.state_high,
                                                             (400, 4)))
    cfg = IDRRLConfig(q=SMALL_Q)
    agent = IDRRLAgent(spec, cfg, red, num_learners=2, seed=5)
    from idrrl_learner.runner import train
    train(agent, env, 3, seed=1)
    path = save_agent(agent, tmp_path / 'old.npz')
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays['meta']))
    new_keys = {'reading', 'convergence_strict', 'min_episodes_factor', 'count_cap', 'streak',
                'top_level', 'level_box', 'level_intervals', 'standardize', 'q.init_high',
                'q.bootstrap_terminal', 'q.reading'}
    meta['config'] = {k: v for k, v in meta['config'].items() if k not in new_keys}
    arrays['meta'] = np.array(json.dumps(meta))
    arrays.pop('state.switch.streak')
    old = tmp_path / 'older.npz'
    with open(old, 'wb') as fh:
        np.savez(fh, **arrays)
    restored = load_agent(old, expected_config=cfg)
    for la, lb in zip(agent.levels, restored.levels, strict=True):
        np.testing.assert_array_equal(la.weights, lb.weights)
    # Both continue identically.
    env_a = make_vector_env('mc3d', 2, max_episode_steps=200)
    env_b = make_vector_env('mc3d', 2, max_episode_steps=200)
    log_a = train(agent, env_a, 2, seed=9)
    log_b = train(restored, env_b, 2, seed=9)
    np.testing.assert_array_equal(log_a.returns, log_b.returns)
    np.testing.assert_array_equal(log_a.dims, log_b.dims)


# --- levels, boxes, initial values, bootstrapping ------------------------------------------

def test_the_top_level_learns_on_the_raw_state_with_the_q_tiling() -> None:
    q = dataclasses.replace(SMALL_Q, tiles=TileCodingConfig(n_tilings=4, intervals=7))
    cfg = for_reading(IDRRLConfig, 'code', **{'q.tiles': q.tiles})
    spec = _spec(3)
    agent = IDRRLAgent(spec, cfg, _pca(3), num_learners=1, seed=0)
    top = agent.levels[-1]
    assert top.raw and top.dim == 3 and top.coder.cfg.intervals == 7
    np.testing.assert_array_equal(top.coder.low, spec.state_low)
    assert all(lv.coder.cfg.intervals == 4 and not lv.raw for lv in agent.levels[:-1])
    assert all(lv.coder.cfg.n_tilings == 4 for lv in agent.levels)
    # At d = n the tiles are those of a Q-learner on the raw state with the same tiling.
    agent.level_of[:] = 2
    s = np.array([[0.3, -1.2, 2.5]])
    ql = QLearningAgent(spec, q, 1, 0)
    np.testing.assert_array_equal(agent.features(s).tiles[2], ql.features(s).tiles[0])


def test_lower_levels_tile_the_box_of_the_projected_corners_and_clip_nothing() -> None:
    spec = _spec(4)
    red = _pca(4, standardize=False, scale=0.1)  # demonstrations in a corner of the box
    low, high = corner_box(red, spec, 3)
    bits = (np.arange(16)[:, None] >> np.arange(4)) & 1
    corners = np.where(bits == 1, spec.state_high, spec.state_low)
    codes = red.transform(corners, 3)
    np.testing.assert_allclose(low, codes.min(axis=0), atol=1e-12)
    np.testing.assert_allclose(high, codes.max(axis=0), atol=1e-12)
    inside = np.random.default_rng(1).uniform(spec.state_low, spec.state_high, (2000, 4))
    c = red.transform(inside, 3)
    assert np.all(c >= low - 1e-12) and np.all(c <= high + 1e-12)
    # The text's box (demonstration codes + 10%) is much smaller here and clips.
    dlow, dhigh = red.code_bounds(3)
    assert np.any(c < dlow) or np.any(c > dhigh)


def test_new_tiles_start_uniform_in_0_to_1_32() -> None:
    agent = _agent(3, b=2)
    w = agent.levels[0].weights
    assert w.min() >= 0.0 and w.max() <= 1 / 32
    assert w.mean() == pytest.approx(1 / 64, rel=0.05)
    assert not np.array_equal(w[0], w[1])          # each learner draws its own
    text = _agent(3, 'text')
    assert not text.levels[0].weights.any()


def test_a_frozen_level_forgets_the_tiles_it_never_saw() -> None:
    agent = _agent(3)
    assert agent.levels[0].weights.all()  # every row starts non-zero
    s = np.zeros((1, 3))
    seen = agent.features(s).tiles[0][0]
    before = agent.levels[0].weights[0, seen].copy()
    _switch_points(agent, 1.0, 55)
    assert int(agent.current_dim[0]) == 2
    w = agent.levels[0].weights[0]
    np.testing.assert_array_equal(w[seen], before)
    others = np.setdiff1d(np.arange(w.shape[0]), seen)
    assert not w[others].any()


def test_q_value_reuse_adds_no_r_max_in_the_code_reading() -> None:
    agent = _agent(3)
    agent.level_of[:] = 2
    s = np.array([[0.1, 0.2, 0.3]])
    f = agent.features(s)
    parts = sum(agent.levels[j].q(f.tiles[j]) for j in range(3))
    np.testing.assert_allclose(agent.q_values(f), parts)


@pytest.mark.parametrize('bootstrap', [False, True])
def test_terminal_transitions_bootstrap_only_when_asked(bootstrap: bool) -> None:
    q = dataclasses.replace(SMALL_Q, bootstrap_terminal=bootstrap, gamma=0.5)
    agent = QLearningAgent(_spec(2), q, 1, 0)
    s, s2 = np.array([[0.0, 0.0]]), np.array([[0.9, 1.9]])
    f, f2 = agent.features(s), agent.features(s2)
    q_s, q_next = np.zeros((1, 3)), np.full((1, 3), 4.0)
    res = agent.update(f, q_s, np.array([1]), np.array([1.0]), f2, q_next,
                       np.array([True]))
    assert res.td_error[0] == pytest.approx(1.0 + (0.5 * 4.0 if bootstrap else 0.0))


# --- the reading through the learner node's parameters -------------------------------------

def test_the_reading_is_selected_by_one_ros_parameter_and_fields_still_override() -> None:
    from idrrl_learner.config import flat_fields
    from idrrl_learner.online import OnlineConfig, config_from_parameters

    defaults = {k: d for k, (_, d, _) in flat_fields(OnlineConfig).items()}
    # The node passes every declared parameter, set or not.
    requested = {**defaults, 'idrrl.reading': 'code', 'idrrl.streak': 3}
    cfg = config_from_parameters(requested, defaults)
    assert cfg.idrrl.reading == 'code' and cfg.idrrl.streak == 3
    assert cfg.idrrl.count_cap == 250 and cfg.idrrl.top_level == 'raw'
    assert cfg.idrrl.q.init_high == pytest.approx(1 / 32)
    # Left at 'text', the same parameters give the text's settings.
    assert config_from_parameters(defaults, defaults).idrrl == IDRRLConfig()


def test_node_defaults_outside_the_bundle_are_kept() -> None:
    """The node declares its own defaults (the arm's tiling): they must not fall back to the
    config classes' defaults when a reading is selected."""
    from idrrl_learner.config import flat_fields
    from idrrl_learner.online import OnlineConfig, config_from_parameters

    defaults = {k: d for k, (_, d, _) in flat_fields(OnlineConfig).items()}
    defaults['idrrl.q.tiles.n_tilings'] = 64
    requested = {**defaults, 'idrrl.reading': 'code'}
    cfg = config_from_parameters(requested, defaults)
    assert cfg.idrrl.q.tiles.n_tilings == 64 and cfg.idrrl.streak == 5


# --- the experiments in the code reading ----------------------------------------------------

def test_every_chapter4_figure_has_a_code_reading() -> None:
    from idrrl_learner.experiments.registry import EXPERIMENTS
    from idrrl_learner.experiments.registry import for_reading as exp_reading

    for name in ('fig4.4', 'fig4.5', 'fig4.6', 'fig4.7', 'fig4.8', 'fig4.9', 'fig4.10',
                 'fig4.11', 'fig4.16', 'fig4.18', 'ablation-switch'):
        exp = exp_reading(EXPERIMENTS[name], 'code')
        assert exp.reading == 'code' and exp.domain.endswith('-code'), name
        assert exp.q.reading == 'code' and exp.q.init_high == pytest.approx(1 / 32), name
        n = make_vector_env(exp.domain, 1).spec.n_states
        # Enough episodes for IDRRL to reach d = n under the code's rule.
        assert exp.episodes >= 25 * n * (n - 1) + 5 * (n - 1), name
    with pytest.raises(ConfigError, match='no code reading'):
        exp_reading(EXPERIMENTS['fig4.11-deg'], 'code')


def test_build_agent_gives_idrrl_the_code_bundle_and_unstandardised_pca(tmp_path) -> None:
    from idrrl_learner.experiments.execute import RunSettings, build_agent
    from idrrl_learner.experiments.registry import EXPERIMENTS
    from idrrl_learner.experiments.registry import for_reading as exp_reading

    exp = exp_reading(EXPERIMENTS['ablation-switch'], 'code')
    settings = RunSettings(runs=2, episodes=1, seed=0, out=tmp_path / 'x', quick=True,
                           demo_sets=1, idrrl=for_reading(IDRRLConfig, 'code'))
    head = exp.conditions[1]
    agent, venv = build_agent(exp, head, settings, tmp_path / '_demos')
    assert venv.spec.name == 'mc3d-code' and venv.max_episode_steps == 2000
    assert isinstance(agent, IDRRLAgent) and agent.cfg.streak == 5 and agent.r_max == 0.0
    assert agent.levels[-1].raw and agent.levels[0].coder.cfg.intervals == 4
    assert agent.reducers[0].standardize is False
    text_rule = exp.conditions[2]
    agent2, _ = build_agent(exp, text_rule, settings, tmp_path / '_demos')
    assert agent2.cfg.streak == 1 and agent2.cfg.convergence_strict is False
    assert agent2.levels[-1].raw  # only the switching rule differs


def test_the_cli_runs_a_figure_in_the_code_reading(tmp_path, capsys) -> None:
    import json

    from idrrl_learner.experiments.cli import main

    out = tmp_path / 'main'
    # One episode (of the code reading's 2,000 steps) per run: the settings in the summary,
    # not the learning, are checked; two runs, for the claim's t-test.
    assert main(['main', '--reading', 'code', '--runs', '2', '--episodes', '1',
                 '--jobs', '1', '--demo-sets', '1', '--out', str(out),
                 '--idrrl.streak', '2', '--q.epsilon', '0.2']) == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['reading'] == 'code' and summary['domain'] == 'mc3d-code'
    assert summary['idrrl_config']['streak'] == 2
    assert summary['idrrl_config']['top_level'] == 'raw'
    assert summary['q_config']['init_high'] == pytest.approx(1 / 32)
    assert summary['q_config']['epsilon'] == 0.2  # --q.* reaches every condition
    assert main(['fig4.11-deg', '--reading', 'code', '--out', str(tmp_path / 'n')]) == 1
    assert 'no code reading' in capsys.readouterr().err


def test_collision_rate_counts_the_tiles_that_share_a_row_with_another() -> None:
    from idrrl_learner.tilecoding import TileCoder, collision_rate

    cfg = TileCodingConfig(n_tilings=10, intervals=10, memory_size=2**16)
    coder = TileCoder(np.zeros(6), np.ones(6), cfg)
    x = np.random.default_rng(0).random((3000, 6))
    rate, distinct = collision_rate(coder, x)
    # Brute force over the coder's own rows.
    keys = coder.tile_keys(x).reshape(-1, 7)
    rows = coder.indices(x).reshape(-1)
    by_row: dict[int, set[tuple[int, ...]]] = {}
    for k, r in zip(map(tuple, keys), rows.tolist(), strict=True):
        by_row.setdefault(r, set()).add(k)
    shared = {k: len(ks) > 1 for ks in by_row.values() for k in ks}
    assert distinct == len(shared)
    assert rate == pytest.approx(np.mean(list(shared.values())))
    assert 0.1 < rate < 0.9
    dense = TileCoder(np.zeros(2), np.ones(2), cfg)
    assert collision_rate(dense, x[:, :2]) == (0.0, len(np.unique(
        dense.tile_keys(x[:, :2]).reshape(-1, 3), axis=0)))
