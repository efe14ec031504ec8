"""The n-link swimmer: physics checks a wrong implementation fails, the environments' contract.

The physics tests compare against quantities computed here independently of the module (an
energy and momentum bookkeeping, a Lagrangian form of the same dynamics, the closed-form decay
of a single rod under explicit Euler) and against the symmetries of the problem.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from idrrl_learner.domains import known_domains, make_env, make_vector_env
from idrrl_learner.domains.swimmer import (
    SwimmerEnv,
    SwimmerParams,
    SwimmerVectorEnv,
    _Consts,
    accelerations,
    action_torques,
    center_of_mass,
    center_velocity,
    control_step,
    torques_to_action,
    wrap_angle,
)
from idrrl_learner.errors import ConfigError, IdrrlError

# --- helpers computed independently of the module ---------------------------------------------


def _frames(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along (u) and normal to (n) each link, shape (n, 2)."""
    u = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return u, np.stack([-u[:, 1], u[:, 0]], axis=1)


def _midpoint_velocities(p: SwimmerParams, theta: np.ndarray, omega: np.ndarray,
                         v0: np.ndarray) -> np.ndarray:
    """Velocity of every link's mid point (n, 2), walking along the chain from A_0."""
    _, nrm = _frames(theta)
    out = np.empty((p.n_links, 2))
    end = np.array(v0, dtype=float)
    for i in range(p.n_links):
        out[i] = end + 0.5 * p.lengths[i] * omega[i] * nrm[i]
        end = end + p.lengths[i] * omega[i] * nrm[i]
    return out


def _kinetic_energy(p: SwimmerParams, theta: np.ndarray, omega: np.ndarray,
                    v0: np.ndarray) -> float:
    g = _midpoint_velocities(p, theta, omega, v0)
    inertia = p.masses * p.lengths**2 / 12.0
    return float(0.5 * (p.masses * (g * g).sum(axis=1)).sum() + 0.5 * (inertia * omega**2).sum())


def _drag_power(p: SwimmerParams, theta: np.ndarray, omega: np.ndarray, v0: np.ndarray) -> float:
    """Power the fluid takes out: normal drag on each mid point plus the drag moment."""
    _, nrm = _frames(theta)
    vn = (_midpoint_velocities(p, theta, omega, v0) * nrm).sum(axis=1)
    return float((p.k * p.lengths * vn**2).sum() + (p.k * p.lengths**3 / 12.0 * omega**2).sum())


def _lagrangian_accelerations(p: SwimmerParams, theta: np.ndarray, omega: np.ndarray,
                              v0: np.ndarray, torques: np.ndarray) -> np.ndarray:
    """(A_0'', theta'') from M(q) q'' = Q with q = (A_0, theta): another route to the same
    dynamics (no joint forces at all), one swimmer at a time."""
    n = p.n_links
    u, nrm = _frames(theta)
    qd = np.concatenate([v0, omega])
    mass = np.zeros((n + 2, n + 2))
    force = np.zeros(n + 2)
    for i in range(n):
        jac = np.zeros((2, n + 2))
        jac[:, :2] = np.eye(2)
        bias = np.zeros(2)
        for j in range(i + 1):
            w = p.lengths[j] if j < i else 0.5 * p.lengths[i]
            jac[:, 2 + j] = w * nrm[j]
            bias -= w * omega[j] ** 2 * u[j]
        vel = jac @ qd
        drag = -p.k * p.lengths[i] * (vel @ nrm[i]) * nrm[i]
        mass += p.masses[i] * jac.T @ jac
        mass[2 + i, 2 + i] += p.masses[i] * p.lengths[i] ** 2 / 12.0
        force += jac.T @ (drag - p.masses[i] * bias)
        force[2 + i] -= p.k * p.lengths[i] ** 3 / 12.0 * omega[i]
    for j, tau in enumerate(torques):
        force[2 + j] -= tau      # joint j + 1 turns link j + 2 against link j + 1
        force[3 + j] += tau
    return np.linalg.solve(mass, force)


class _Sim:
    """One swimmer driven by the module's control step, from a chosen state."""

    def __init__(self, n: int, theta: np.ndarray | None = None, **kw: float) -> None:
        self.p = SwimmerParams.make(n, **kw)
        self.c = _Consts(self.p)
        self.theta = np.zeros((1, n)) if theta is None else np.array(theta, float).reshape(1, n)
        self.omega = np.zeros((1, n))
        self.v0 = np.zeros((1, 2))
        self.pos0 = np.zeros((1, 2))

    def step(self, torques: np.ndarray | list[float]) -> None:
        tau = np.asarray(torques, dtype=float).reshape(1, self.p.n_joints)
        control_step(self.c, self.p, self.pos0, self.v0, self.theta, self.omega, tau)

    @property
    def com(self) -> np.ndarray:
        return center_of_mass(self.c, self.pos0, self.theta)[0]


def _wave(period: int, lag: int, n_joints: int):
    """Square-wave torques, joint j + 1 ``lag`` steps ahead of joint j: a wave from A_n back to
    A_0 along the body (the best 3-link stroke of this family, swept over period and lag)."""
    def torques(t: int) -> list[float]:
        return [3.0 if (t + j * lag) % period < period / 2 else -3.0 for j in range(n_joints)]
    return torques


def _swim(n: int, stroke, steps: int = 500, **kw: float) -> tuple[np.ndarray, _Sim]:
    sim = _Sim(n, **kw)
    start = sim.com
    for t in range(steps):
        sim.step(stroke(t))
    return sim.com - start, sim


# --- the dynamics ------------------------------------------------------------------------------


@pytest.mark.parametrize('physics', [None, 'numpy'])  # the default, and the numpy reference
@pytest.mark.parametrize('n', [1, 2, 3, 6])
def test_the_n_plus_2_equations_agree_with_a_lagrangian_formulation(n: int,
                                                                    physics: str | None) -> None:
    rng = np.random.default_rng(n)
    p = SwimmerParams.make(n, lengths=rng.uniform(0.5, 1.5, n).tolist(),
                           masses=rng.uniform(0.5, 2.0, n).tolist(), k=7.0)
    b = 6
    theta = rng.uniform(-3.0, 3.0, (b, n))
    omega = rng.normal(0.0, 2.0, (b, n))
    v0 = rng.normal(0.0, 1.0, (b, 2))
    tau = rng.choice([-3.0, 0.0, 3.0], (b, n - 1))
    a0, alpha = accelerations(_Consts(p), theta, omega, v0, tau, physics=physics)
    for i in range(b):
        ref = _lagrangian_accelerations(p, theta[i], omega[i], v0[i], tau[i])
        np.testing.assert_allclose(np.concatenate([a0[i], alpha[i]]), ref, rtol=1e-9,
                                   atol=1e-9)


def test_from_rest_without_torque_nothing_moves() -> None:
    env = SwimmerEnv(3, start_angle=0.5)
    obs0, _ = env.reset(seed=2)
    com0 = env.center_of_mass
    assert np.all(obs0[3:] == 0.0)
    for _ in range(100):
        obs, reward, *_ = env.step(0)
        assert reward == 0.0
        np.testing.assert_array_equal(obs, obs0)
    np.testing.assert_array_equal(env.center_of_mass, com0)


def test_kinetic_energy_decays_by_exactly_what_the_fluid_dissipates() -> None:
    rng = np.random.default_rng(0)
    sim = _Sim(3, theta=rng.uniform(-1.0, 1.0, 3))
    sim.omega[:] = rng.normal(0.0, 3.0, (1, 3))
    sim.v0[:] = rng.normal(0.0, 1.0, (1, 2))
    p = sim.p
    energy = [_kinetic_energy(p, sim.theta[0], sim.omega[0], sim.v0[0])]
    dissipated = []
    h = p.dt_s / p.substeps
    for _ in range(50):
        lost = 0.0
        for _ in range(p.substeps):
            # Integrate the drag power sub-step by sub-step beside the module's own integration.
            lost += h * _drag_power(p, sim.theta[0], sim.omega[0], sim.v0[0])
            control_step(sim.c, SwimmerParams.make(3, dt_s=h, substeps=1), sim.pos0, sim.v0,
                         sim.theta, sim.omega, np.zeros((1, 2)))
        dissipated.append(lost)
        energy.append(_kinetic_energy(p, sim.theta[0], sim.omega[0], sim.v0[0]))
    energy_arr = np.array(energy)
    assert np.all(np.diff(energy_arr) < 0.0), 'kinetic energy must fall at every step'
    assert energy_arr[-1] < 0.3 * energy_arr[0]
    # Energy balance: what was lost is what the fluid took (explicit Euler: O(h) error).
    np.testing.assert_allclose(-np.diff(energy_arr), dissipated, rtol=0.05)


def test_a_single_rod_decays_as_explicit_euler_predicts() -> None:
    # One free rod: no tangential drag, so it glides along itself; the normal motion and the
    # rotation each decay by the factor (1 - h k l / m) per sub-step.
    sim = _Sim(1, theta=[0.3], k=10.0)
    along, across = np.array([np.cos(0.3), np.sin(0.3)]), np.array([-np.sin(0.3), np.cos(0.3)])
    sim.v0[0] = 0.7 * along + 0.4 * across
    for _ in range(10):
        sim.step([])
    v = center_velocity(sim.c, sim.v0, sim.theta, sim.omega)[0]
    decay = (1.0 - 0.0025 * 10.0) ** 80
    assert v @ along == pytest.approx(0.7, rel=1e-12)
    assert v @ across == pytest.approx(0.4 * decay, rel=1e-9)
    spin = _Sim(1, theta=[0.0])
    spin.omega[0, 0] = 2.0
    spin.v0[0] = [0.0, -1.0]          # A_0 moves so that the mid point stays still
    for _ in range(10):
        spin.step([])
    assert spin.omega[0, 0] == pytest.approx(2.0 * decay, rel=1e-9)
    # It spins in place (Euler integrates A_0, not G: an O(h) wobble of the centre).
    np.testing.assert_allclose(spin.com, [0.5, 0.0], atol=1e-3)


def test_without_fluid_the_joint_torques_cannot_move_the_centre_of_mass() -> None:
    # Internal forces cancel: in vacuum (k = 0) the centre of mass of a swimmer started at rest
    # stays put whatever the torques. Explicit Euler leaves an O(h) drift, so the drift must
    # shrink with the sub-step; a bookkeeping error would not.
    drift = {}
    for substeps in (8, 64):
        sim = _Sim(3, k=0.0, substeps=substeps)
        start = sim.com
        worst = 0.0
        for t in range(200):
            sim.step(_wave(40, 1, 2)(t))
            worst = max(worst, float(np.abs(sim.com - start).max()))
        drift[substeps] = worst
        assert np.ptp(sim.theta) > 1.0   # the body did move
    assert drift[8] < 0.05
    assert drift[64] < drift[8] / 5.0


def test_a_positive_torque_turns_the_next_link_counter_clockwise() -> None:
    sim = _Sim(3)
    sim.step([3.0, 0.0])
    assert sim.theta[0, 1] - sim.theta[0, 0] > 0.0
    assert sim.omega[0, 1] > 0.0 > sim.omega[0, 0]
    sim = _Sim(3)
    sim.step([0.0, -3.0])
    assert sim.theta[0, 2] - sim.theta[0, 1] < 0.0


def test_a_travelling_wave_swims_forward_and_the_reversed_wave_backward() -> None:
    forward, _ = _swim(3, _wave(40, 1, 2))
    backward, _ = _swim(3, lambda t: _wave(40, 1, 2)(t)[::-1])
    assert forward[0] > 2.0          # > 0.2 m/s over 10 s
    # Reversing the joint order is the same stroke seen from the other end: the same distance
    # the other way (up to explicit Euler's O(h) asymmetry: A_0 is the integrated point).
    assert backward[0] < -2.0
    assert abs(forward[0] + backward[0]) < 0.03 * forward[0]


def test_a_stroke_and_its_mirror_image_drift_sideways_in_opposite_directions() -> None:
    # Mirror y -> -y: negated torques from the (mirror-symmetric) straight start. The x motion
    # is the same, the sideways motion exactly opposite, so the pair has no net sideways drift.
    stroke = _wave(40, 1, 2)
    d, sim = _swim(3, stroke)
    dm, simm = _swim(3, lambda t: [-u for u in stroke(t)])
    assert abs(d[1]) > 0.1                 # the stroke alone does drift sideways
    np.testing.assert_allclose(dm, [d[0], -d[1]], atol=1e-12)
    np.testing.assert_allclose(simm.theta, -sim.theta, atol=1e-12)


def test_a_fore_aft_symmetric_stroke_does_not_swim() -> None:
    # Both joints in phase: the stroke looks the same from either end, so it cannot prefer +x
    # over -x (zero up to explicit Euler's asymmetry), while the travelling wave swims > 2 m.
    d, sim = _swim(3, _wave(40, 0, 2))
    assert np.ptp(sim.theta) > 0.5
    assert abs(d[0]) < 0.03


def test_the_six_link_swimmer_swims_with_a_travelling_wave() -> None:
    d, _ = _swim(6, _wave(40, 11, 5))
    assert d[0] > 1.5


# --- actions -----------------------------------------------------------------------------------


def test_action_table_three_links() -> None:
    table = action_torques(3)
    assert table.shape == (9, 2)
    np.testing.assert_array_equal(table[0], [0.0, 0.0])
    np.testing.assert_array_equal(table[1], [-3.0, 0.0])
    np.testing.assert_array_equal(table[5], [3.0, -3.0])
    np.testing.assert_array_equal(table[8], [3.0, 3.0])
    assert len({tuple(r) for r in table}) == 9


@pytest.mark.parametrize('n', [2, 3, 6])
def test_every_action_is_one_torque_pattern_and_back(n: int) -> None:
    table = action_torques(n)
    assert table.shape == (3 ** (n - 1), n - 1)
    assert set(np.unique(table)) == {-3.0, 0.0, 3.0}
    for a, row in enumerate(table):
        assert torques_to_action(np.sign(row).astype(int).tolist()) == a


def test_the_environment_applies_the_table() -> None:
    env = SwimmerEnv(3, start_angle=0.0)
    env.reset(seed=0)
    env.step(torques_to_action([0, 1]))       # +3 N m at joint 2 only
    theta = env._b.theta[0]
    assert theta[2] - theta[1] > 0.0
    assert theta[1] - theta[0] < 0.0          # the reaction turns link 2 the other way
    assert env.spec.action_names[torques_to_action([0, 1])] == 'u=(0,+3)'


# --- the environments --------------------------------------------------------------------------


def test_spec_three_and_six_links() -> None:
    s3 = make_env('swimmer3').spec
    assert (s3.n_states, s3.n_actions) == (8, 9)
    assert s3.state_names[-2:] == ('vx_m_s', 'vy_m_s')
    np.testing.assert_allclose(s3.state_low[:3], -math.pi)
    assert s3.r_max == pytest.approx(s3.state_high[-1] * 0.02)
    s6 = make_vector_env('swimmer6', 2).spec
    assert (s6.n_states, s6.n_actions) == (14, 243)
    body = make_env('swimmer6-body').spec
    assert (body.name, body.n_states, body.n_actions) == ('swimmer6-body', 12, 243)
    assert body.state_names == s6.state_names[:12]
    assert {'swimmer3', 'swimmer6', 'swimmer3-body', 'swimmer6-body', 'swimmer4'} <= set(
        known_domains())


def test_reward_is_the_step_of_the_centre_of_mass_in_x_and_episodes_only_truncate() -> None:
    env = SwimmerEnv(3, max_episode_steps=60)
    obs, _ = env.reset(seed=1)
    np.testing.assert_allclose(env.center_of_mass, 0.0, atol=1e-12)
    x = 0.0
    stroke = _wave(40, 1, 2)
    for t in range(60):
        obs, reward, terminated, truncated, info = env.step(
            torques_to_action(np.sign(stroke(t)).astype(int).tolist()))
        assert reward == pytest.approx(info['x_m'] - x, abs=1e-12)
        x = info['x_m']
        assert terminated is False
        assert truncated is (t == 59)
        assert np.all(obs[:3] >= -math.pi) and np.all(obs[:3] < math.pi)
    np.testing.assert_allclose(obs[-2:], center_velocity(env._b._consts, env._b.v0,
                                                         env._b.theta, env._b.omega)[0])
    with pytest.raises(IdrrlError, match='after the episode ended'):
        env.step(0)


def test_start_states_are_seeded_at_rest_and_within_the_start_angle() -> None:
    env = SwimmerVectorEnv(64, 3, start_angle=0.3)
    obs = env.reset(seed=7)
    assert np.all(np.abs(obs[:, :3]) <= 0.3)
    assert np.all(obs[:, 3:] == 0.0)
    assert np.ptp(obs[:, 0]) > 0.4          # postures differ between copies
    np.testing.assert_allclose(env.center_of_mass, 0.0, atol=1e-12)
    np.testing.assert_array_equal(obs, SwimmerVectorEnv(64, 3, start_angle=0.3).reset(seed=7))
    assert not np.array_equal(obs, env.reset(seed=8))


def test_same_seed_same_trajectory() -> None:
    def run(seed: int) -> np.ndarray:
        env = make_env('swimmer3', max_episode_steps=50)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = [obs]
        for _ in range(50):
            out.append(env.step(int(rng.integers(9)))[0])
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


@pytest.mark.parametrize('center', [True, False])
def test_vector_env_copy_zero_matches_the_single_env_bit_for_bit(center: bool) -> None:
    env = SwimmerEnv(3, max_episode_steps=120, center_velocity=center)
    venv = SwimmerVectorEnv(5, 3, max_episode_steps=120, center_velocity=center)
    obs1, _ = env.reset(seed=11)
    obs = venv.reset(seed=11)
    np.testing.assert_array_equal(obs1, obs[0])
    rng = np.random.default_rng(1)
    for _ in range(120):
        actions = rng.integers(0, 9, size=5)
        obs1, r1, term1, trunc1, _ = env.step(int(actions[0]))
        obs, r, term, trunc = venv.step(actions)
        np.testing.assert_array_equal(obs1, obs[0])
        assert r1 == r[0] and term1 == term[0] and trunc1 == trunc[0]
    assert trunc.all() and not term.any()
    with pytest.raises(IdrrlError, match='have ended'):
        venv.step(np.zeros(5, dtype=np.int64))
    obs = venv.reset_where(np.array([True, False, False, False, True]))
    np.testing.assert_array_equal(venv.elapsed_steps, [0, 120, 120, 120, 0])
    assert np.all(obs[[0, 4], 3:] == 0.0)


def test_wrap_angle() -> None:
    np.testing.assert_allclose(wrap_angle(np.array([0.0, math.pi, -math.pi, 3 * math.pi + 0.1,
                                                    -0.5])),
                               [0.0, -math.pi, -math.pi, -math.pi + 0.1, -0.5], atol=1e-12)


# --- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize('action', [-1, 9, 2.0, True, '1', None])
def test_bad_action_index(action: object) -> None:
    env = SwimmerEnv(3)
    env.reset(seed=0)
    with pytest.raises(ConfigError, match=r'action must be an int in 0\.\.8'):
        env.step(action)  # type: ignore[arg-type]


def test_bad_vector_actions_and_masks() -> None:
    venv = SwimmerVectorEnv(3, 3)
    with pytest.raises(IdrrlError, match='before reset'):
        venv.step(np.zeros(3, dtype=np.int64))
    venv.reset(seed=0)
    with pytest.raises(ConfigError, match='shape'):
        venv.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(ConfigError, match='int array'):
        venv.step(np.zeros(3))
    with pytest.raises(ConfigError, match='got 9 for copy 1'):
        venv.step(np.array([0, 9, 0]))
    with pytest.raises(ConfigError, match='mask'):
        venv.reset_where(np.array([1, 0, 0]))


def test_step_before_reset() -> None:
    with pytest.raises(IdrrlError, match='before reset'):
        SwimmerEnv(3).step(0)


@pytest.mark.parametrize(('kw', 'match'), [
    ({'n_links': 0}, 'n_links must be in 1..10, got 0'),
    ({'n_links': 11}, 'n_links must be in 1..10, got 11'),
    ({'n_links': 2.0}, 'n_links must be an int'),
    ({'k': -1.0}, 'k must be finite and >= 0'),
    ({'k': math.nan}, 'k must be finite'),
    ({'lengths': [1.0, 1.0]}, r'one value per link \(3\)'),
    ({'lengths': -1.0}, 'lengths must be finite and > 0'),
    ({'masses': [1.0, 0.0, 1.0]}, r'masses\[1\] must be finite and > 0'),
    ({'masses': 'heavy'}, 'masses'),
    ({'dt_s': 0.0}, 'dt_s must be finite and > 0'),
    ({'substeps': 0}, 'substeps must be >= 1'),
    ({'torque': math.inf}, 'torque must be finite'),
    ({'omega_bound': 0.0}, 'omega_bound'),
    ({'velocity_bound': -1.0}, 'velocity_bound'),
    ({'start_angle': 4.0}, r'start_angle must be in \[0, pi\]'),
    ({'start_angle': -0.1}, 'start_angle must be finite and >= 0'),
    ({'max_episode_steps': 0}, 'max_episode_steps must be >= 1'),
    ({'center_velocity': 1}, 'center_velocity must be a bool'),
])
def test_bad_parameters(kw: dict[str, object], match: str) -> None:
    args = {'n_links': 3, **kw}
    with pytest.raises(ConfigError, match=match):
        SwimmerEnv(**args)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=match):
        SwimmerVectorEnv(2, **args)  # type: ignore[arg-type]


def test_registered_names_fix_the_number_of_links() -> None:
    with pytest.raises(ConfigError, match='fixes n_links=3'):
        make_env('swimmer3', n_links=4)
    with pytest.raises(ConfigError, match="unknown domain 'swimmer11'"):
        make_env('swimmer11')
    with pytest.raises(ConfigError, match='torque signs must be -1, 0 or \\+1'):
        torques_to_action([0, 2])
