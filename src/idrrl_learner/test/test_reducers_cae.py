"""The cascade of autoencoders (Sec 4.4): nesting, Eq. 4.4 residual training, persistence.

Every CAE here trains for a few dozen epochs on a few hundred states (about a second each), so
the file stays fast; the claims are checked with fixed seeds and margins measured on seeds 0-4
(noted at each test) that a broken cascade would miss by far.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from idrrl_learner.agents import IDRRLAgent
from idrrl_learner.checkpoint import load_agent, save_agent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.errors import ConfigError, ReducerError, StateError
from idrrl_learner.reducers import REDUCERS, PCAReducer, Reducer, make_reducer
from idrrl_learner.reducers_cae import CAEReducer, validation_grid

# Small, quick training: 3-4 autoencoders of 8 hidden units, a few hundred Adam steps each.
TINY = {'hidden': 8, 'max_epochs': 30, 'batch_size': 32, 'learning_rate': 1e-2}


def curve(n_samples: int = 400, seed: int = 0) -> np.ndarray:
    """Points near the twisted cubic (t, t^2, t^3 / 2), t in [-1, 1]: one non-linear dimension."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1.0, 1.0, n_samples)
    x = np.stack([t, t**2, 0.5 * t**3], axis=1)
    noisy: np.ndarray = x + 0.01 * rng.normal(size=x.shape)
    return noisy


def blob4(n_samples: int = 300, seed: int = 1) -> np.ndarray:
    """Correlated 4-D data with unequal scales (all four directions carry variance)."""
    rng = np.random.default_rng(seed)
    mix = rng.normal(size=(4, 4))
    x: np.ndarray = np.tanh(rng.normal(size=(n_samples, 4)) @ mix) * np.array([1.0, 3.0, 0.2,
                                                                              1.0])
    return x


@pytest.fixture(scope='module')
def cae_curve() -> CAEReducer:
    return CAEReducer(seed=0, validation='holdout', **TINY).fit(curve())


@pytest.fixture(scope='module')
def cae_blob() -> CAEReducer:
    return CAEReducer(seed=3, **TINY).fit(blob4())


def z_rms(r: Reducer, x: np.ndarray, d: int, scale: np.ndarray) -> float:
    return float(np.sqrt(np.mean(((x - r.inverse_transform(r.transform(x, d))) / scale) ** 2)))


# -- registry and lazy torch ------------------------------------------------------------------


def test_registry_knows_cae() -> None:
    assert REDUCERS['cae'] is CAEReducer
    assert isinstance(make_reducer('cae', seed=2), CAEReducer)


def _python(code: str) -> str:
    src = Path(__file__).resolve().parents[2]
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(src / 'idrrl_learner'), str(src / 'idrrl_common'), env.get('PYTHONPATH', '')])
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=env, timeout=120, check=True)
    return done.stdout.strip()


def test_the_registry_and_a_loaded_cae_do_not_import_torch(cae_blob: CAEReducer,
                                                           tmp_path: Path) -> None:
    path = tmp_path / 'cae.npz'
    np.savez(path, **{k: np.asarray(v) for k, v in cae_blob.state_dict().items()})
    code = (
        'import sys, numpy as np\n'
        'from idrrl_learner.reducers import REDUCERS, Reducer, make_reducer\n'
        'make_reducer("cae")\n'
        'before = "torch" in sys.modules\n'
        f'd = dict(np.load({str(path)!r}, allow_pickle=False))\n'
        'r = Reducer.from_state_dict(d)\n'
        'r.transform(np.zeros(4), 4)\n'
        'print(before, "torch" in sys.modules, type(r).__name__)\n'
    )
    assert _python(code) == 'False False CAEReducer'


# -- the cascade ----------------------------------------------------------------------------


def test_codes_are_nested_prefixes_exactly(cae_blob: CAEReducer) -> None:
    x = blob4(50, seed=9)
    full = cae_blob.transform(x, 4)
    one = cae_blob.transform(x[7], 4)
    for d in range(1, 5):
        np.testing.assert_array_equal(cae_blob.transform(x, d), full[:, :d])
        np.testing.assert_array_equal(cae_blob.transform(x[7], d), one[:d])
    # One state and a batch go through different BLAS kernels: equal to rounding.
    np.testing.assert_allclose(one, full[7], rtol=0, atol=1e-12)


def test_residual_training_reduces_the_reconstruction_error_with_d() -> None:
    # Eq. 4.4: AE_d fits what AE_1..AE_{d-1} left. Seeds 0-4: the RMS falls at every step and
    # d = 4 keeps 13-53% of the d = 1 error; a cascade whose later AEs learned nothing would
    # stay flat, and one whose AEs all refitted x would overshoot and rise.
    x = blob4()
    r = CAEReducer(seed=0, validation='holdout', **TINY).fit(x)
    scale = x.std(axis=0)
    rms = [z_rms(r, x, d, scale) for d in range(1, 5)]
    assert all(b < a for a, b in zip(rms, rms[1:], strict=False)), rms
    assert rms[3] < 0.6 * rms[0], rms


def test_each_autoencoder_was_validated_on_the_residual_of_the_grid(cae_blob: CAEReducer) -> None:
    # With the thesis's grid, AE_d's validation loss is the MSE between the grid and the sum of
    # the first d reconstructions (standardised units): Eq. 4.4 applied to the grid.
    x = blob4()
    mean, scale = x.mean(axis=0), x.std(axis=0)
    lo, hi = cae_blob.box
    np.testing.assert_allclose(lo, x.min(axis=0))  # no box given: the data's bounding box
    grid = validation_grid(lo, hi, 4, 4096, 3)
    assert grid.shape == (256, 4)
    hist = cae_blob.training_history
    for d in range(1, 5):
        recon = cae_blob.inverse_transform(cae_blob.transform(grid, d))
        mse = np.mean(((recon - grid) / scale) ** 2)
        assert mse == pytest.approx(hist['val_loss'][d - 1], rel=1e-9)
    z_fit = (x - mean) / scale
    recon_fit = (cae_blob.inverse_transform(cae_blob.transform(x, 4)) - mean) / scale
    assert np.mean((recon_fit - z_fit) ** 2) == pytest.approx(hist['train_loss'][3], rel=1e-9)
    assert np.all(hist['best_epoch'] <= hist['epochs'])
    assert np.all(hist['epochs'] <= TINY['max_epochs'])


def test_cae_beats_pca_at_one_dimension_on_a_curve(cae_curve: CAEReducer) -> None:
    # One non-linear dimension: PCA's first component leaves the curvature (RMS 0.19 here),
    # one autoencoder follows the curve (0.026-0.058 on seeds 0-4). A linear code could not go
    # below PCA.
    x = curve()
    pca = PCAReducer().fit(x)
    cae_rms = cae_curve.reconstruction_rms(x, 1)
    pca_rms = pca.reconstruction_rms(x, 1)
    assert cae_rms < 0.5 * pca_rms, (cae_rms, pca_rms)


def test_inverse_transform_sums_the_decoders(cae_curve: CAEReducer) -> None:
    w = cae_curve.weights
    codes = cae_curve.transform(curve(5, seed=4), 2)
    z = np.zeros((5, 3))
    for i in range(2):
        hid = np.tanh(codes[:, i:i + 1] * w['dec_w1'][i] + w['dec_b1'][i])
        z += hid @ w['dec_w2'][i].T + w['dec_b2'][i]
    x = curve()
    expected = x.mean(axis=0) + z * x.std(axis=0)
    np.testing.assert_allclose(cae_curve.inverse_transform(codes), expected, atol=1e-12)


def test_numpy_encoder_matches_the_torch_encoder(cae_curve: CAEReducer,
                                                 cae_blob: CAEReducer) -> None:
    for r, x in ((cae_curve, curve(64, seed=5)), (cae_blob, blob4(64, seed=6))):
        n = r.n_components
        np.testing.assert_allclose(r.transform(x, n), r.transform_torch(x, n), atol=1e-6,
                                   rtol=0)
        assert np.max(np.abs(r.transform(x, n) - r.transform_torch(x, n))) < 1e-12
        np.testing.assert_allclose(r.transform(x[0], 2), r.transform_torch(x[0], 2),
                                   atol=1e-12)


def test_stacked_encoder_equals_each_learners_own(cae_blob: CAEReducer) -> None:
    other = CAEReducer(seed=4, **{**TINY, 'max_epochs': 2}).fit(blob4())
    reducers = [cae_blob, other, cae_blob]
    encode = CAEReducer.stacked_transform(reducers)
    assert encode is not None
    x = blob4(3, seed=7)
    expected = np.stack([r.transform(x[b], 4) for b, r in enumerate(reducers)])
    np.testing.assert_array_equal(encode(x), expected)
    # Shapes that differ (another hidden size) have no stacked form.
    odd = CAEReducer(seed=4, hidden=3, max_epochs=1).fit(blob4())
    assert CAEReducer.stacked_transform([cae_blob, odd]) is None


def _spec4() -> DomainSpec:
    x = blob4()
    return DomainSpec('blob4', x.min(axis=0) - 1, x.max(axis=0) + 1,
                      tuple(f's{i}' for i in range(4)), 3, ('a', 'b', 'c'), 100, 1.0)


def test_agent_batches_per_learner_caes_and_checkpoints_them(cae_blob: CAEReducer,
                                                             tmp_path: Path) -> None:
    other = CAEReducer(seed=4, **{**TINY, 'max_epochs': 2}).fit(blob4())
    reducers = [cae_blob, other, cae_blob, other]
    cfg = IDRRLConfig(q=QLearningConfig(tiles=TileCodingConfig(n_tilings=4, intervals=4)))
    agent = IDRRLAgent(_spec4(), cfg, reducers, num_learners=4, seed=0)
    assert agent._batched_encoder is not None
    x = blob4(4, seed=8)
    expected = np.stack([r.transform(x[b], 3) for b, r in enumerate(reducers)])
    np.testing.assert_array_equal(agent.codes(x, 3), expected)
    path = save_agent(agent, tmp_path / 'agent.npz')
    loaded = load_agent(path)
    assert all(isinstance(r, CAEReducer) for r in loaded.reducers)
    np.testing.assert_array_equal(loaded.codes(x, 3), expected)


def test_fitting_is_deterministic_given_the_seed() -> None:
    import torch

    x = blob4()
    before = torch.random.get_rng_state()
    threads = torch.get_num_threads()
    a = CAEReducer(seed=7, **{**TINY, 'max_epochs': 3}).fit(x)
    b = CAEReducer(seed=7, **{**TINY, 'max_epochs': 3}).fit(x)
    c = CAEReducer(seed=8, **{**TINY, 'max_epochs': 3}).fit(x)
    for key, value in a.weights.items():
        np.testing.assert_array_equal(value, b.weights[key])
    assert not np.array_equal(a.weights['enc_w1'], c.weights['enc_w1'])
    # The caller's torch state is left alone.
    assert torch.equal(torch.random.get_rng_state(), before)
    assert torch.get_num_threads() == threads
    assert not torch.are_deterministic_algorithms_enabled()


def test_validation_grid_is_uniform_and_subsampled_reproducibly() -> None:
    g = validation_grid(np.array([0.0, -1.0]), np.array([3.0, 1.0]), 4, 4096, 0)
    assert g.shape == (16, 2)
    assert sorted(set(g[:, 0])) == [0.0, 1.0, 2.0, 3.0]
    np.testing.assert_allclose(sorted(set(g[:, 1])), [-1.0, -1 / 3, 1 / 3, 1.0])
    lo, hi = np.zeros(7), np.full(7, 3.0)
    sub = validation_grid(lo, hi, 4, 1000, 5)
    assert sub.shape == (1000, 7)
    assert np.unique(sub, axis=0).shape[0] == 1000  # distinct points
    assert set(np.unique(sub)) <= {0.0, 1.0, 2.0, 3.0}  # all on the 4^7 grid
    np.testing.assert_array_equal(sub, validation_grid(lo, hi, 4, 1000, 5))
    assert not np.array_equal(sub, validation_grid(lo, hi, 4, 1000, 6))


def test_the_given_state_box_sets_the_grid() -> None:
    x = blob4()
    low, high = x.min(axis=0) - 2.0, x.max(axis=0) + 2.0
    r = CAEReducer(low, high, seed=0, **{**TINY, 'max_epochs': 1}).fit(x)
    np.testing.assert_array_equal(r.box[0], low)
    np.testing.assert_array_equal(r.box[1], high)
    with pytest.raises(ReducerError, match='box of 4 variables'):
        CAEReducer(low, high, max_epochs=1).fit(curve())


# -- persistence ----------------------------------------------------------------------------


def test_state_dict_round_trip_through_npz_without_pickle(cae_blob: CAEReducer,
                                                          tmp_path: Path) -> None:
    path = tmp_path / 'r.npz'
    np.savez(path, **{k: np.asarray(v) for k, v in cae_blob.state_dict().items()})
    with np.load(path, allow_pickle=False) as data:
        loaded = Reducer.from_state_dict(dict(data))
    assert isinstance(loaded, CAEReducer)
    x = blob4(20, seed=3)
    np.testing.assert_array_equal(loaded.transform(x, 4), cae_blob.transform(x, 4))
    np.testing.assert_array_equal(loaded.inverse_transform(loaded.transform(x, 2)),
                                  cae_blob.inverse_transform(cae_blob.transform(x, 2)))
    for d in range(1, 5):
        np.testing.assert_array_equal(loaded.code_bounds(d)[0], cae_blob.code_bounds(d)[0])
    np.testing.assert_array_equal(loaded.training_history['val_loss'],
                                  cae_blob.training_history['val_loss'])
    assert loaded.validation == cae_blob.validation and loaded.hidden == cae_blob.hidden


def test_torch_file_round_trip(cae_curve: CAEReducer, tmp_path: Path) -> None:
    import torch

    path = cae_curve.save_torch(tmp_path / 'cae.pt')
    payload = torch.load(path, weights_only=True)  # loadable without pickle's full power
    assert payload['format'] == 'idrrl-cae'
    loaded = CAEReducer.load_torch(path)
    x = curve(30, seed=2)
    np.testing.assert_array_equal(loaded.transform(x, 3), cae_curve.transform(x, 3))
    assert loaded.validation == 'holdout'


def test_corrupt_or_foreign_torch_files_fail_clearly(cae_curve: CAEReducer,
                                                     tmp_path: Path) -> None:
    import torch

    with pytest.raises(ReducerError, match='does not exist'):
        CAEReducer.load_torch(tmp_path / 'missing.pt')
    garbage = tmp_path / 'garbage.pt'
    garbage.write_bytes(b'not a torch file at all')
    with pytest.raises(ReducerError, match='corrupt'):
        CAEReducer.load_torch(garbage)
    good = cae_curve.save_torch(tmp_path / 'good.pt')
    truncated = tmp_path / 'truncated.pt'
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(ReducerError, match='corrupt'):
        CAEReducer.load_torch(truncated)
    foreign = tmp_path / 'foreign.pt'
    torch.save({'weights': torch.zeros(3)}, foreign)
    with pytest.raises(ReducerError, match='not a CAE reducer file'):
        CAEReducer.load_torch(foreign)
    newer = tmp_path / 'newer.pt'
    payload = torch.load(good, weights_only=True)
    payload['format_version'] = 99
    torch.save(payload, newer)
    with pytest.raises(ReducerError, match='format version 99'):
        CAEReducer.load_torch(newer)
    broken = tmp_path / 'broken.pt'
    payload = torch.load(good, weights_only=True)
    payload['format_version'] = 1
    payload['state']['enc_w1'] = torch.zeros(2, 2)
    torch.save(payload, broken)
    with pytest.raises(ReducerError, match='enc_w1'):
        CAEReducer.load_torch(broken)


def test_bad_state_dicts_fail_clearly(cae_blob: CAEReducer) -> None:
    good = cae_blob.state_dict()
    with pytest.raises(ReducerError, match='dec_w2'):
        Reducer.from_state_dict({k: v for k, v in good.items() if k != 'dec_w2'})
    bad = dict(good)
    bad['enc_b1'] = np.full_like(np.asarray(good['enc_b1']), np.nan)
    with pytest.raises(ReducerError, match='non-finite'):
        Reducer.from_state_dict(bad)
    bad = dict(good, hidden=0)
    with pytest.raises(ReducerError, match='hidden'):
        Reducer.from_state_dict(bad)
    with pytest.raises(ReducerError, match="not 'cae'"):
        CAEReducer.from_state_dict(PCAReducer().fit(blob4()).state_dict())


# -- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize('d', [0, 5, -1, 1.5, True, '2'])
def test_d_outside_one_to_n_is_refused(cae_blob: CAEReducer, d: object) -> None:
    with pytest.raises(ReducerError, match=r'd must be an int in 1\.\.4'):
        cae_blob.transform(np.zeros(4), d)  # type: ignore[arg-type]
    with pytest.raises(ReducerError, match=r'd must be an int in 1\.\.4'):
        cae_blob.transform_torch(np.zeros(4), d)  # type: ignore[arg-type]


def test_wrong_width_and_non_finite_states_are_refused(cae_blob: CAEReducer) -> None:
    with pytest.raises(StateError, match='4 components'):
        cae_blob.transform(np.zeros(3), 2)
    with pytest.raises(StateError, match='non-finite'):
        cae_blob.transform(np.array([0.0, np.nan, 0.0, 0.0]), 2)
    with pytest.raises(StateError, match='non-finite'):
        cae_blob.reconstruction_rms(np.array([[0.0, np.inf, 0.0, 0.0]]), 2)
    with pytest.raises(ReducerError, match=r'd must be an int in 1\.\.4'):
        cae_blob.inverse_transform(np.zeros(5))
    x = blob4()
    x[3, 1] = np.nan
    with pytest.raises(StateError, match='non-finite'):
        CAEReducer(max_epochs=1).fit(x)


def test_too_few_distinct_states_to_train() -> None:
    x = np.repeat(blob4(4), 50, axis=0)  # 200 states, 4 distinct
    with pytest.raises(ReducerError, match='at least 10 distinct states.*got 4 distinct'):
        CAEReducer(max_epochs=1).fit(x)


def test_unfitted_cae_says_so() -> None:
    with pytest.raises(ReducerError, match='not fitted'):
        CAEReducer().transform(np.zeros(4), 1)


@pytest.mark.parametrize('kw, match', [
    ({'hidden': 0}, 'hidden'), ({'learning_rate': -1.0}, 'learning_rate'),
    ({'max_epochs': 0}, 'max_epochs'), ({'batch_size': 1.5}, 'batch_size'),
    ({'grid_points': 1}, 'grid_points'), ({'validation': 'test'}, 'validation'),
    ({'low': [0.0, 0.0]}, 'both low and high'),
    ({'low': [0.0, 1.0], 'high': [1.0, 1.0]}, 'low < high'),
    ({'seed': -1}, 'seed'), ({'standardize': 'yes'}, 'standardize'),
])
def test_bad_settings_are_refused(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        CAEReducer(**kw)  # type: ignore[arg-type]
