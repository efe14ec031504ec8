"""The cascade of autoencoders as the thesis author coded it (``architecture='code'``).

Layer sizes and activations, the fused numpy encoder against torch and against a plain
sigmoid reference, nesting, persistence (and old state dicts loading as ``'text'``),
determinism, Eq. 4.4 residual training and Keras's last-20% hold-out. Every fit trains a few
dozen epochs on a few hundred states (the keyword overrides of the author's 1,000 epochs of
batch 2,048), so the file runs in seconds; margins are noted where they were measured.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from idrrl_learner.agents import IDRRLAgent
from idrrl_learner.config import IDRRLConfig, QLearningConfig, TileCodingConfig
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.errors import ConfigError
from idrrl_learner.reducers import Reducer
from idrrl_learner.reducers_cae import (
    ARCHITECTURE_DEFAULTS,
    CAEReducer,
    code_layer_sizes,
    split_index,
)

# A small budget: a few hundred RMSprop steps per autoencoder.
QUICK = {'architecture': 'code', 'max_epochs': 40, 'batch_size': 32, 'learning_rate': 3e-2}


def correlated(n_samples: int = 300, n: int = 4, seed: int = 0) -> np.ndarray:
    """Linearly mixed Gaussian data, offset from 0, whose n directions have std 2, 1, 1/2, ...

    Raw (unscaled) like the states the author's code fed its network; every direction carries
    variance, so each further autoencoder has something left to encode.
    """
    rng = np.random.default_rng(seed)
    latent = rng.normal(size=(n_samples, n)) * 2.0 ** -np.arange(-1, n - 1)
    mix, _ = np.linalg.qr(rng.normal(size=(n, n)))
    x: np.ndarray = latent @ mix.T + np.linspace(-1.0, 2.0, n)
    return x


def sigmoid(u: np.ndarray) -> np.ndarray:
    out: np.ndarray = 1.0 / (1.0 + np.exp(-u))
    return out


def reference_codes(r: CAEReducer, x: np.ndarray) -> np.ndarray:
    """The codes computed layer by layer from the exported weights, encoder by encoder."""
    w = r.weights
    z = (x - r.state_dict()['mean']) / r.state_dict()['scale']
    codes = []
    for i in range(r.n_components):
        h1 = sigmoid(z @ w['enc_w1'][i].T + w['enc_b1'][i])
        h2 = sigmoid(h1 @ w['enc_w2'][i].T + w['enc_b2'][i])
        codes.append(sigmoid(h2 @ w['enc_w3'][i] + w['enc_b3'][i]))
    return np.stack(codes, axis=-1)


@pytest.fixture(scope='module')
def code4() -> CAEReducer:
    return CAEReducer(seed=0, **QUICK).fit(correlated())


@pytest.fixture(scope='module')
def code8() -> CAEReducer:
    return CAEReducer(seed=1, **{**QUICK, 'max_epochs': 5}).fit(correlated(200, n=8))


# -- the architecture -------------------------------------------------------------------------


def test_code_defaults_follow_the_authors_file() -> None:
    r = CAEReducer(architecture='code')
    assert (r.max_epochs, r.batch_size, r.learning_rate, r.optimizer) == (1000, 2048, 1e-3,
                                                                          'rmsprop')
    assert (r.validation, r.early_stopping, r.standardize, r.hidden) == ('split', False,
                                                                         False, None)
    # Each is the architecture's default only: its own keyword overrides it.
    o = CAEReducer(architecture='code', max_epochs=3, batch_size=7, learning_rate=0.5,
                   optimizer='adam', validation='grid', early_stopping=True, standardize=True)
    assert (o.max_epochs, o.batch_size, o.learning_rate, o.optimizer, o.validation,
            o.early_stopping, o.standardize) == (3, 7, 0.5, 'adam', 'grid', True, True)
    # The default architecture is unchanged.
    t = CAEReducer()
    assert t.architecture == 'text'
    assert {k: getattr(t, k) for k in ARCHITECTURE_DEFAULTS['text']} == {
        'hidden': 16, 'max_epochs': 200, 'batch_size': 128, 'learning_rate': 5e-3,
        'optimizer': 'adam', 'validation': 'grid', 'early_stopping': True, 'standardize': True}


@pytest.mark.parametrize('kw, match', [
    ({'architecture': 'keras'}, 'architecture'),
    ({'architecture': 'code', 'hidden': 4}, 'hidden does not apply'),
    ({'optimizer': 'sgd'}, 'optimizer'),
    ({'early_stopping': 'no'}, 'early_stopping'),
    ({'architecture': 'code', 'validation': 'last'}, 'validation'),
])
def test_bad_code_settings_are_refused(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        CAEReducer(**kw)  # type: ignore[arg-type]


def test_layer_widths_halve_with_integer_division() -> None:
    assert code_layer_sizes(4) == (2, 1)
    assert code_layer_sizes(8) == (4, 2)
    assert code_layer_sizes(6) == (3, 1)
    assert code_layer_sizes(3) == (1, 1)  # int(3 / 4) == 0 units: raised to 1
    assert code_layer_sizes(1) == (1, 1)


@pytest.mark.parametrize('fixture, n, h1, h2', [('code4', 4, 2, 1), ('code8', 8, 4, 2)])
def test_layer_sizes_and_sigmoid_activations(fixture: str, n: int, h1: int, h2: int,
                                             request: pytest.FixtureRequest) -> None:
    r: CAEReducer = request.getfixturevalue(fixture)
    shapes = {k: v.shape for k, v in r.weights.items()}
    # Encoder n -> n/2 -> n/4 -> 1, decoder one linear layer 1 -> n, n autoencoders.
    assert shapes == {'enc_w1': (n, h1, n), 'enc_b1': (n, h1), 'enc_w2': (n, h2, h1),
                      'enc_b2': (n, h2), 'enc_w3': (n, h2), 'enc_b3': (n,),
                      'dec_w': (n, n), 'dec_b': (n, n)}
    x = correlated(50, n=n, seed=9)
    codes = r.transform(x, n)
    # The sigmoid code unit: every code strictly inside (0, 1), and the fused tanh encoder is
    # the three sigmoid layers (to rounding).
    assert np.all((codes > 0.0) & (codes < 1.0))
    np.testing.assert_allclose(codes, reference_codes(r, x), rtol=0, atol=1e-12)
    # Raw inputs: no centring, no scaling.
    sd = r.state_dict()
    np.testing.assert_array_equal(sd['mean'], np.zeros(n))
    np.testing.assert_array_equal(sd['scale'], np.ones(n))
    assert 'hidden' not in sd and 'dec_w1' not in sd


def test_inverse_transform_sums_the_linear_decoders(code4: CAEReducer) -> None:
    w = code4.weights
    codes = code4.transform(correlated(5, seed=4), 3)
    expected = sum(codes[:, i:i + 1] * w['dec_w'][i] + w['dec_b'][i] for i in range(3))
    np.testing.assert_allclose(code4.inverse_transform(codes), expected, rtol=0, atol=1e-12)


def test_codes_are_nested_prefixes_exactly(code4: CAEReducer, code8: CAEReducer) -> None:
    for r, n in ((code4, 4), (code8, 8)):
        x = correlated(40, n=n, seed=5)
        full = r.transform(x, n)
        one = r.transform(x[3], n)
        for d in range(1, n + 1):
            np.testing.assert_array_equal(r.transform(x, d), full[:, :d])
            np.testing.assert_array_equal(r.transform(x[3], d), one[:d])
        for d in range(2, n + 1):
            np.testing.assert_array_equal(r.transform(x, d)[..., :d - 1], r.transform(x, d - 1))
        np.testing.assert_allclose(one, full[3], rtol=0, atol=1e-12)


def test_numpy_encoder_matches_the_torch_encoder(code4: CAEReducer, code8: CAEReducer) -> None:
    for r, n in ((code4, 4), (code8, 8)):
        x = correlated(64, n=n, seed=6)
        assert np.max(np.abs(r.transform(x, n) - r.transform_torch(x, n))) < 1e-12
        np.testing.assert_allclose(r.transform(x[0], 2), r.transform_torch(x[0], 2),
                                   rtol=0, atol=1e-12)


def test_stacked_encoder_equals_each_learners_own(code4: CAEReducer) -> None:
    other = CAEReducer(seed=4, **{**QUICK, 'max_epochs': 2}).fit(correlated(seed=1))
    reducers = [code4, other, code4]
    encode = CAEReducer.stacked_transform(reducers)
    assert encode is not None
    x = correlated(3, seed=7)
    expected = np.stack([r.transform(x[b], 4) for b, r in enumerate(reducers)])
    np.testing.assert_allclose(encode(x), expected, rtol=0, atol=1e-15)
    # A 'text' CAE has other matrices: no common stacked form.
    text = CAEReducer(seed=0, hidden=1, max_epochs=1).fit(correlated())
    assert CAEReducer.stacked_transform([code4, text]) is None


def test_agent_batches_per_learner_code_caes(code4: CAEReducer) -> None:
    x = correlated()
    spec = DomainSpec('corr4', x.min(axis=0) - 1, x.max(axis=0) + 1,
                      tuple(f's{i}' for i in range(4)), 3, ('a', 'b', 'c'), 100, 1.0)
    other = CAEReducer(seed=4, **{**QUICK, 'max_epochs': 2}).fit(x)
    reducers = [code4, other]
    cfg = IDRRLConfig(q=QLearningConfig(tiles=TileCodingConfig(n_tilings=4, intervals=4)))
    agent = IDRRLAgent(spec, cfg, reducers, num_learners=2, seed=0)
    assert agent._batched_encoder is not None
    s = correlated(2, seed=8)
    expected = np.stack([r.transform(s[b], 3) for b, r in enumerate(reducers)])
    np.testing.assert_allclose(agent.codes(s, 3), expected, rtol=0, atol=1e-15)


# -- training -------------------------------------------------------------------------------


def test_residual_training_lowers_the_reconstruction_error_with_d() -> None:
    # Eq. 4.4 with one linear decoder per code: AE_d fits what AE_1..AE_{d-1} left. Seeds 0-4:
    # the RMS falls at every step and d = 4 keeps 41-52% of the d = 1 error; later AEs that
    # learned nothing would leave it flat, AEs that all refitted x would overshoot.
    x = correlated()
    r = CAEReducer(seed=0, **QUICK).fit(x)
    rms = [r.reconstruction_rms(x, d) for d in range(1, 5)]
    assert all(b < a for a, b in zip(rms, rms[1:], strict=False)), rms
    assert rms[3] < 0.65 * rms[0], rms


def test_the_last_20_percent_are_held_out_in_order(code4: CAEReducer) -> None:
    assert split_index(10_000) == 8_000
    assert split_index(300) == 240
    assert split_index(11) == 8  # Keras: int(11 * 0.8), the rest validates
    x = correlated()
    fit, held = x[:240], x[240:]
    hist = code4.training_history
    # No early stopping: every AE ran all its epochs and kept the last one's weights, and its
    # validation loss is the MSE of the cumulative residual on the last 60 states (Eq. 4.4),
    # its training loss the same on the first 240.
    np.testing.assert_array_equal(hist['epochs'], QUICK['max_epochs'])
    np.testing.assert_array_equal(hist['best_epoch'], QUICK['max_epochs'])
    for d in range(1, 5):
        for part, key in ((held, 'val_loss'), (fit, 'train_loss')):
            recon = code4.inverse_transform(code4.transform(part, d))
            assert np.mean((recon - part) ** 2) == pytest.approx(hist[key][d - 1], rel=1e-9)
    # The held-out states are never trained on: other states in their place change nothing.
    swapped = np.vstack([fit, correlated(60, seed=5)])
    r = CAEReducer(seed=0, **{**QUICK, 'max_epochs': 3}).fit(x)
    s = CAEReducer(seed=0, **{**QUICK, 'max_epochs': 3}).fit(swapped)
    for key, value in r.weights.items():
        np.testing.assert_array_equal(value, s.weights[key])


def test_early_stopping_can_be_switched_on() -> None:
    r = CAEReducer(seed=0, early_stopping=True, patience=1, min_epochs=0,
                   **{**QUICK, 'max_epochs': 60, 'learning_rate': 0.5}).fit(correlated())
    hist = r.training_history
    assert np.all(hist['best_epoch'] <= hist['epochs'])
    assert np.any(hist['epochs'] < 60)


def test_fitting_is_deterministic_given_the_seed() -> None:
    import torch

    x = correlated()
    before = torch.random.get_rng_state()
    kw = {**QUICK, 'max_epochs': 3}
    a = CAEReducer(seed=7, **kw).fit(x)
    b = CAEReducer(seed=7, **kw).fit(x)
    c = CAEReducer(seed=8, **kw).fit(x)
    for key, value in a.weights.items():
        np.testing.assert_array_equal(value, b.weights[key])
    assert not np.array_equal(a.weights['enc_w1'], c.weights['enc_w1'])
    assert torch.equal(torch.random.get_rng_state(), before)


# -- persistence ----------------------------------------------------------------------------


def test_state_dict_round_trip_through_npz_without_pickle(code4: CAEReducer,
                                                          tmp_path: Path) -> None:
    path = tmp_path / 'r.npz'
    np.savez(path, **{k: np.asarray(v) for k, v in code4.state_dict().items()})
    with np.load(path, allow_pickle=False) as data:
        loaded = Reducer.from_state_dict(dict(data))
    assert isinstance(loaded, CAEReducer)
    assert (loaded.architecture, loaded.optimizer, loaded.early_stopping, loaded.validation,
            loaded.standardize) == ('code', 'rmsprop', False, 'split', False)
    x = correlated(20, seed=3)
    np.testing.assert_array_equal(loaded.transform(x, 4), code4.transform(x, 4))
    np.testing.assert_array_equal(loaded.inverse_transform(loaded.transform(x, 2)),
                                  code4.inverse_transform(code4.transform(x, 2)))
    for d in range(1, 5):
        np.testing.assert_array_equal(loaded.code_bounds(d)[0], code4.code_bounds(d)[0])


def test_torch_file_round_trip(code8: CAEReducer, tmp_path: Path) -> None:
    loaded = CAEReducer.load_torch(code8.save_torch(tmp_path / 'cae.pt'))
    assert loaded.architecture == 'code'
    x = correlated(30, n=8, seed=2)
    np.testing.assert_array_equal(loaded.transform(x, 8), code8.transform(x, 8))
    np.testing.assert_array_equal(loaded.transform_torch(x, 8), code8.transform_torch(x, 8))


def test_an_old_state_dict_loads_as_the_text_architecture(tmp_path: Path) -> None:
    x = correlated()
    text = CAEReducer(seed=2, hidden=4, max_epochs=3).fit(x)
    new_keys = ('architecture', 'optimizer', 'early_stopping')
    old = {k: v for k, v in text.state_dict().items() if k not in new_keys}
    loaded = Reducer.from_state_dict(old)
    assert isinstance(loaded, CAEReducer)
    assert (loaded.architecture, loaded.optimizer, loaded.early_stopping,
            loaded.hidden) == ('text', 'adam', True, 4)
    np.testing.assert_array_equal(loaded.transform(x, 4), text.transform(x, 4))
    assert {k: v for k, v in loaded.state_dict().items() if k not in new_keys}.keys() == \
        old.keys()
