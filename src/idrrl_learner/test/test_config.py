"""Config dataclasses: thesis defaults, validation naming the field, flat dicts, CLI flags."""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from idrrl_learner.config import (
    DRRLConfig,
    IDRRLConfig,
    QLearningConfig,
    TileCodingConfig,
    add_arguments,
    flat_fields,
    from_arguments,
    from_flat_dict,
    to_flat_dict,
)
from idrrl_learner.errors import ConfigError, IdrrlError

ALL_CONFIGS = [TileCodingConfig, QLearningConfig, DRRLConfig, IDRRLConfig]


def test_defaults_are_the_thesis_values() -> None:
    q = QLearningConfig()
    assert q.alpha == 0.1          # Sec 4.4.3
    assert q.gamma == 0.99         # Sec 4.4.3
    assert q.epsilon == 0.1        # not stated by the thesis; documented default
    assert q.tiles.n_tilings == 16  # "16 tiles and a 10^n tiling"
    assert q.tiles.intervals == 10
    assert q.tiles.weight_dtype == 'float64'
    idrrl = IDRRLConfig()
    assert idrrl.convergence_threshold == 0.9   # Alg. 4 line 23
    assert idrrl.q == q
    # The thesis rule: test after every episode, no forced rise, start in one dimension.
    assert idrrl.min_episodes_per_dim == 1
    assert idrrl.max_episodes_per_dim == 0
    assert idrrl.start_dim == 1
    assert idrrl.r_max is None          # the domain's largest one-step reward (Sec 4.3.3)
    assert DRRLConfig().q == q


@pytest.mark.parametrize('cls', ALL_CONFIGS)
def test_configs_are_frozen_and_every_field_documented(cls: type) -> None:
    cfg = cls()
    first = dataclasses.fields(cls)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(cfg, first, getattr(cfg, first))
    for name, (_, _, help_text) in flat_fields(cls).items():
        assert help_text, f'{cls.__name__}.{name} has no help text'


@pytest.mark.parametrize(('cls', 'kw', 'match'), [
    (TileCodingConfig, {'n_tilings': 0}, r'n_tilings = 0 is invalid: expected a positive integer'),
    (TileCodingConfig, {'n_tilings': -4}, r'n_tilings = -4 is invalid'),
    (TileCodingConfig, {'n_tilings': 16.0}, r'n_tilings = 16.0 is invalid: expected a positive '
                                            r'integer'),
    (TileCodingConfig, {'n_tilings': True}, r'n_tilings = True is invalid'),
    (TileCodingConfig, {'intervals': 0}, r'intervals = 0 is invalid: expected a positive integer'),
    (TileCodingConfig, {'intervals': 2.5}, r'intervals = 2.5 is invalid'),
    (TileCodingConfig, {'memory_size': 15}, r'memory_size = 15 is invalid: expected at least '
                                            r'n_tilings = 16'),
    (TileCodingConfig, {'hash_seed': -1}, r'hash_seed = -1 is invalid: expected a non-negative '
                                          r'integer'),
    (TileCodingConfig, {'weight_dtype': 'float16'}, r"weight_dtype = 'float16' is invalid: "
                                                    r"expected 'float64' or 'float32'"),
    (QLearningConfig, {'alpha': 0.0}, r'alpha = 0.0 is invalid: expected a value in \(0, 1\]'),
    (QLearningConfig, {'alpha': 1.5}, r'alpha = 1.5 is invalid'),
    (QLearningConfig, {'alpha': -0.1}, r'alpha = -0.1 is invalid'),
    (QLearningConfig, {'alpha': math.nan}, r'alpha = nan is invalid'),
    (QLearningConfig, {'alpha': '0.1'}, r"alpha = '0.1' is invalid"),
    (QLearningConfig, {'gamma': 1.01}, r'gamma = 1.01 is invalid: expected a value in \[0, 1\]'),
    (QLearningConfig, {'gamma': -0.5}, r'gamma = -0.5 is invalid'),
    (QLearningConfig, {'epsilon': -0.01}, r'epsilon = -0.01 is invalid: expected a value in '
                                          r'\[0, 1\]'),
    (QLearningConfig, {'epsilon': 1.2}, r'epsilon = 1.2 is invalid'),
    (DRRLConfig, {'d': 0}, r'd = 0 is invalid: expected a dimension >= 1'),
    (DRRLConfig, {'d': 2.0}, r'd = 2.0 is invalid'),
    (IDRRLConfig, {'convergence_threshold': 0.0},
     r'convergence_threshold = 0.0 is invalid: expected a fraction in \(0, 1\]'),
    (IDRRLConfig, {'convergence_threshold': 1.1}, r'convergence_threshold = 1.1 is invalid'),
    (IDRRLConfig, {'min_episodes_per_dim': 0},
     r'min_episodes_per_dim = 0 is invalid: expected an integer >= 1'),
    (IDRRLConfig, {'min_episodes_per_dim': 5, 'max_episodes_per_dim': 4},
     r'max_episodes_per_dim = 4 is invalid: expected 0 \(no limit\) or >= '
     r'min_episodes_per_dim = 5'),
    (IDRRLConfig, {'max_episodes_per_dim': -1}, r'max_episodes_per_dim = -1 is invalid'),
    (IDRRLConfig, {'r_max': math.inf}, r'r_max = inf is invalid: expected None or a finite '
                                       r'number'),
    (IDRRLConfig, {'r_max': 'big'}, r"r_max = 'big' is invalid"),
    (IDRRLConfig, {'start_dim': 0}, r'start_dim = 0 is invalid: expected a dimension >= 1'),
])
def test_invalid_field_raises_config_error_naming_it(cls: type, kw: dict[str, Any],
                                                     match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        cls(**kw)
    # One root for the family, and still a ValueError for generic callers.
    assert isinstance(info.value, IdrrlError)
    assert isinstance(info.value, ValueError)


def test_nested_invalid_field_is_caught_when_the_inner_config_is_built() -> None:
    with pytest.raises(ConfigError, match=r'n_tilings = 0'):
        IDRRLConfig(q=QLearningConfig(tiles=TileCodingConfig(n_tilings=0)))


@pytest.mark.parametrize('kw', [
    {'max_episodes_per_dim': 0},
    {'min_episodes_per_dim': 3, 'max_episodes_per_dim': 3},
    {'convergence_threshold': 1.0, 'r_max': 0.0, 'start_dim': 2},
])
def test_valid_edges_are_accepted(kw: dict[str, Any]) -> None:
    IDRRLConfig(**kw)


def test_numpy_scalars_are_accepted() -> None:
    cfg = TileCodingConfig(n_tilings=np.int64(8), intervals=np.int32(4))
    assert cfg.n_tilings == 8
    assert QLearningConfig(alpha=np.float64(0.5)).alpha == 0.5


# --- flat dicts ---------------------------------------------------------------------------------

def custom_idrrl() -> IDRRLConfig:
    return IDRRLConfig(
        q=QLearningConfig(alpha=0.05, gamma=0.9, epsilon=0.2,
                          tiles=TileCodingConfig(n_tilings=8, intervals=6, memory_size=4096,
                                                 hash_seed=3, weight_dtype='float32')),
        convergence_threshold=0.8, min_episodes_per_dim=2, max_episodes_per_dim=7, r_max=50.0,
        start_dim=2)


def test_flat_dict_uses_dotted_names() -> None:
    flat = to_flat_dict(custom_idrrl())
    assert flat['q.alpha'] == 0.05
    assert flat['q.tiles.n_tilings'] == 8
    assert flat['q.tiles.weight_dtype'] == 'float32'
    assert flat['convergence_threshold'] == 0.8
    assert set(flat) == set(flat_fields(IDRRLConfig))
    assert all(not dataclasses.is_dataclass(v) for v in flat.values())


@pytest.mark.parametrize('cfg', [TileCodingConfig(n_tilings=4), QLearningConfig(gamma=0.5),
                                 DRRLConfig(d=3), IDRRLConfig(), custom_idrrl()])
def test_flat_dict_round_trip(cfg: Any) -> None:
    assert from_flat_dict(type(cfg), to_flat_dict(cfg)) == cfg


def test_from_flat_dict_fills_missing_keys_with_defaults() -> None:
    cfg = from_flat_dict(IDRRLConfig, {'q.tiles.n_tilings': 4, 'start_dim': 2})
    assert cfg == IDRRLConfig(q=QLearningConfig(tiles=TileCodingConfig(n_tilings=4)),
                              start_dim=2)


@pytest.mark.parametrize(('values', 'match'), [
    ({'q.alhpa': 0.2}, r'unknown IDRRLConfig field\(s\): q.alhpa'),
    ({'threshold': 0.9, 'q.alpha': 0.2}, r'unknown IDRRLConfig field\(s\): threshold'),
    ({'q': 1, 'zz': 2}, r'unknown IDRRLConfig field\(s\): q, zz'),
    ({'q.tiles.n_tiles': 4}, r'unknown IDRRLConfig field\(s\): q.tiles.n_tiles'),
])
def test_from_flat_dict_rejects_unknown_keys(values: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        from_flat_dict(IDRRLConfig, values)


def test_from_flat_dict_reports_an_invalid_value_by_field() -> None:
    with pytest.raises(ConfigError, match=r'alpha = 2.0 is invalid: expected a value in \(0, 1\]'):
        from_flat_dict(IDRRLConfig, {'q.alpha': 2.0})


# --- argparse -------------------------------------------------------------------------------

def parser_for(cls: type, prefix: str = '') -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='test', exit_on_error=False)
    add_arguments(parser, cls, prefix=prefix)
    return parser


@pytest.mark.parametrize('prefix', ['', 'idrrl.'])
def test_arguments_round_trip_with_dotted_flags(prefix: str) -> None:
    cfg = custom_idrrl()
    argv: list[str] = []
    for key, value in to_flat_dict(cfg).items():
        argv += [f'--{prefix}{key}', str(value)]
    assert f'--{prefix}q.tiles.n_tilings' in argv
    ns = parser_for(IDRRLConfig, prefix).parse_args(argv)
    assert from_arguments(IDRRLConfig, ns, prefix=prefix) == cfg


def test_unset_flags_keep_the_defaults() -> None:
    ns = parser_for(IDRRLConfig, 'idrrl.').parse_args(['--idrrl.q.alpha', '0.25'])
    assert from_arguments(IDRRLConfig, ns, prefix='idrrl.') == IDRRLConfig(
        q=QLearningConfig(alpha=0.25))
    ns = parser_for(IDRRLConfig, 'idrrl.').parse_args([])
    assert from_arguments(IDRRLConfig, ns, prefix='idrrl.') == IDRRLConfig()


def test_optional_float_flag_accepts_none() -> None:
    parser = parser_for(IDRRLConfig)
    assert from_arguments(IDRRLConfig, parser.parse_args(['--r_max', '12.5'])).r_max == 12.5
    assert from_arguments(IDRRLConfig, parser.parse_args(['--r_max', 'None'])).r_max is None


def test_flag_help_shows_the_default() -> None:
    text = parser_for(QLearningConfig).format_help()
    assert '--tiles.n_tilings' in text
    assert '(default: 0.99)' in text


def test_flag_of_the_wrong_type_is_refused_by_argparse() -> None:
    with pytest.raises(argparse.ArgumentError, match=r'n_tilings'):
        parser_for(IDRRLConfig).parse_args(['--q.tiles.n_tilings', '2.5'])


def test_out_of_range_flag_raises_config_error_naming_the_field() -> None:
    ns = parser_for(IDRRLConfig, 'idrrl.').parse_args(['--idrrl.convergence_threshold', '0'])
    with pytest.raises(ConfigError, match=r'convergence_threshold = 0.0 is invalid'):
        from_arguments(IDRRLConfig, ns, prefix='idrrl.')
