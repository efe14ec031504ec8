"""The swimmer's compiled kernel (physics='numba') against the numpy reference (physics='numpy').

The two implementations solve the same equations with different rounding (loops and Gaussian
elimination against numpy's array operations and LAPACK's LU), so they agree to rounding, not
bit for bit: here to 1e-9 relative (they are within ~1e-13 absolute), from identical states
and along 500-step trajectories. The physics tests of test_swimmer.py run the default.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from idrrl_learner.domains import make_env, make_vector_env
from idrrl_learner.domains import swimmer as sw
from idrrl_learner.domains.swimmer import (
    SwimmerEnv,
    SwimmerParams,
    SwimmerVectorEnv,
    _Consts,
    accelerations,
    action_table,
    control_step,
)
from idrrl_learner.errors import ConfigError

# numba is in requirements.txt but optional for the package: without it only these are skipped.
needs_numba = pytest.mark.skipif(importlib.util.find_spec('numba') is None,
                                 reason='numba is not installed')

RTOL = 1e-9
ATOL = 1e-12


def _random_swimmer(n: int, rng: np.random.Generator, b: int, actions: str):
    p = SwimmerParams.make(n, lengths=rng.uniform(0.5, 1.5, n).tolist(),
                           masses=rng.uniform(0.5, 2.0, n).tolist(), k=rng.uniform(0.0, 20.0),
                           substeps=int(rng.integers(1, 12)))
    state = (rng.normal(0.0, 1.0, (b, 2)), rng.normal(0.0, 1.0, (b, 2)),
             rng.uniform(-7.0, 7.0, (b, n)), rng.normal(0.0, 3.0, (b, n)))
    table = action_table(n, p.torque, actions)
    return p, state, table[rng.integers(len(table), size=b)]


@needs_numba
@pytest.mark.parametrize('actions', ['full', 'small'])
@pytest.mark.parametrize('n', [1, 2, 3, 6, 10])
def test_one_control_step_from_identical_states_agrees(n: int, actions: str) -> None:
    rng = np.random.default_rng(100 + n)
    for _ in range(5):
        p, state, tau = _random_swimmer(n, rng, 64, actions)
        c = _Consts(p)
        ref = [x.copy() for x in state]
        out = [x.copy() for x in state]
        control_step(c, p, *ref, tau, physics='numpy')
        control_step(c, p, *out, tau, physics='numba')
        for got, want in zip(out, ref, strict=True):
            np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL)
        a_ref = accelerations(c, state[2], state[3], state[1], tau, physics='numpy')
        a_out = accelerations(c, state[2], state[3], state[1], tau, physics='numba')
        for got, want in zip(a_out, a_ref, strict=True):
            np.testing.assert_allclose(got, want, rtol=RTOL, atol=1e-11)


@needs_numba
def test_accelerations_leave_the_state_alone() -> None:
    rng = np.random.default_rng(0)
    p, (_, v0, theta, omega), tau = _random_swimmer(3, rng, 4, 'full')
    before = [x.copy() for x in (v0, theta, omega)]
    accelerations(_Consts(p), theta, omega, v0, tau, physics='numba')
    for x, y in zip((v0, theta, omega), before, strict=True):
        np.testing.assert_array_equal(x, y)


@needs_numba
def test_the_kernel_in_plain_python_gives_the_compiled_numbers() -> None:
    rng = np.random.default_rng(1)
    p, state, tau = _random_swimmer(4, rng, 3, 'full')
    c = _Consts(p)
    py = [x.copy() for x in state]
    jit = [x.copy() for x in state]
    last_py = np.empty((3, 6))
    last_jit = np.empty((3, 6))
    h = p.dt_s / p.substeps
    sw._control_step_kernel(*py, tau, *c.kernel_args, h, p.substeps, last_py)
    sw._numba_kernel()(*jit, tau, *c.kernel_args, h, p.substeps, last_jit)
    for got, want in zip([*jit, last_jit], [*py, last_py], strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-14)


def _code_order(n: int) -> list[int]:
    """Indices into the text observation [theta, omega, vx, vy] giving the author's order."""
    return [2 * n, 2 * n + 1] + [i for k in range(n) for i in (k, n + k)]


def _step(env: SwimmerVectorEnv, acts: np.ndarray) -> tuple[np.ndarray, ...]:
    """One step: copies of the observation, reward and truncation flags."""
    obs, reward, _, trunc = env.step(acts)
    return obs.copy(), np.array(reward, copy=True), np.array(trunc, copy=True)


@needs_numba
@pytest.mark.parametrize('actions', ['full', 'small'])
@pytest.mark.parametrize('n', [2, 3, 6, 10])
def test_500_step_trajectories_agree_at_every_step(n: int, actions: str) -> None:
    # The reference in the text layout; the kernel in both layouts (the code one rewarded with
    # the velocity, as the '-code' domains are). Random actions held for 10 steps.
    b, steps = 3, 500
    kw = {'start_angle': 1.0, 'max_episode_steps': steps, 'actions': actions}
    ref = SwimmerVectorEnv(b, n, physics='numpy', **kw)
    text = SwimmerVectorEnv(b, n, physics='numba', **kw)
    code = SwimmerVectorEnv(b, n, physics='numba', layout='code', reward='velocity', **kw)
    order = _code_order(n)
    obs_ref = ref.reset(seed=n)
    np.testing.assert_array_equal(text.reset(seed=n), obs_ref)
    np.testing.assert_array_equal(code.reset(seed=n), obs_ref[:, order])
    rng = np.random.default_rng(n)
    # Every step's numbers, compared after the run (each step's, element by element, to the
    # same tolerances): one comparison per quantity instead of 3,500 small ones.
    seen: dict[str, list[np.ndarray]] = {k: [] for k in (
        'obs_ref', 'r_ref', 'trunc_ref', 'obs_text', 'r_text', 'trunc_text', 'obs_code',
        'r_code', 'theta_text', 'theta_code', 'pos0_text', 'pos0_code')}
    for t in range(steps):
        if t % 10 == 0:
            acts = rng.integers(ref.spec.n_actions, size=b)
        for key, value in zip(('obs_ref', 'r_ref', 'trunc_ref'), _step(ref, acts), strict=True):
            seen[key].append(value)
        for key, value in zip(('obs_text', 'r_text', 'trunc_text'), _step(text, acts),
                              strict=True):
            seen[key].append(value)
        obs_code, r_code, _ = _step(code, acts)
        seen['obs_code'].append(obs_code)
        seen['r_code'].append(r_code)
        for key, env in (('text', text), ('code', code)):
            seen[f'theta_{key}'].append(env._b.theta.copy())
            seen[f'pos0_{key}'].append(env._b.pos0.copy())
    got = {k: np.stack(v) for k, v in seen.items()}     # (steps, b, ...)
    obs_ref = got['obs_ref']
    np.testing.assert_allclose(got['obs_text'], obs_ref, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(got['r_text'], got['r_ref'], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(got['obs_code'], obs_ref[..., order], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(got['r_code'], obs_ref[..., 2 * n], rtol=RTOL, atol=ATOL)
    np.testing.assert_array_equal(got['trunc_text'], got['trunc_ref'])
    # The layouts share one kernel: the same state bit for bit.
    np.testing.assert_array_equal(got['theta_code'], got['theta_text'])
    np.testing.assert_array_equal(got['pos0_code'], got['pos0_text'])
    assert not got['trunc_ref'][:-1].any() and got['trunc_ref'][-1].all()
    assert np.ptp(ref._b.theta) > 0.5          # the bodies did move
    np.testing.assert_allclose(text.center_of_mass, ref.center_of_mass, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize('physics', [pytest.param('numba', marks=needs_numba), 'numpy'])
def test_copy_zero_matches_the_single_env_bit_for_bit_in_either_physics(physics: str) -> None:
    env = make_env('swimmer3-code', physics=physics)
    venv = make_vector_env('swimmer3-code', 4, physics=physics)
    assert env.physics == venv.physics == physics
    obs, _ = env.reset(seed=5)
    np.testing.assert_array_equal(venv.reset(seed=5)[0], obs)
    rng = np.random.default_rng(2)
    for _ in range(100):
        acts = rng.integers(5, size=4)
        obs, reward, _, _, _ = env.step(int(acts[0]))
        vobs, vrew, _, _ = venv.step(acts)
        np.testing.assert_array_equal(vobs[0], obs)
        assert vrew[0] == reward


@needs_numba
def test_the_default_is_numba_and_a_bad_choice_is_refused() -> None:
    assert sw.default_physics() == 'numba'
    assert SwimmerEnv(3).physics == 'numba'
    assert make_vector_env('swimmer6-code', 2).physics == 'numba'
    with pytest.raises(ConfigError, match='physics must be one of'):
        SwimmerVectorEnv(2, 3, physics='fortran')


def test_without_numba_the_default_is_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sw, '_numba_kernel', lambda: None)
    assert sw.default_physics() == 'numpy'
    env = SwimmerVectorEnv(2, 3)
    assert env.physics == 'numpy'
    env.reset(seed=0)
    env.step(np.array([1, 2]))
    with pytest.raises(ConfigError, match='needs the numba package'):
        SwimmerEnv(3, physics='numba')


def test_numba_is_imported_only_when_a_swimmer_needs_it() -> None:
    # In a fresh interpreter: importing the domains does not import numba, and with numba made
    # unimportable a swimmer still builds and steps (with numpy), without an error.
    src = Path(sw.__file__).resolve().parents[2]
    common = src.parent / 'idrrl_common'
    code = (
        'import sys\n'
        'import numpy as np\n'
        'import idrrl_learner.domains as d\n'
        "assert 'numba' not in sys.modules\n"
        "sys.modules['numba'] = None\n"
        "env = d.make_vector_env('swimmer3-code', 2)\n"
        "assert env.physics == 'numpy', env.physics\n"
        'env.reset(seed=0)\n'
        'env.step(np.array([1, 2]))\n'
        "print('ok')\n"
    )
    path = os.pathsep.join([str(src), str(common), os.environ.get('PYTHONPATH', '')])
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env={**os.environ, 'PYTHONPATH': path}, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'ok'
