"""Assumed-modes plant against the exact frequency equation, statics and scipy's ZOH."""
import dataclasses

import numpy as np
import pytest
from scipy.signal import cont2discrete

from adl_slew.core.frequency_equation import free_hub_frequencies
from adl_slew.core.params import PlantParams
from adl_slew.core.plant import Plant, modal_model

TABLE1 = PlantParams()
DT_S = 1e-3
GEOMETRIES = {
    'table1': TABLE1,
    'short_stiff_beam': dataclasses.replace(TABLE1, beam_length_m=0.4,
                                            flexural_rigidity_n_m2=1.2),
    'big_hub_radius': dataclasses.replace(TABLE1, hub_radius_m=0.25),
    'light_hub': dataclasses.replace(TABLE1, hub_inertia_kg_m2=0.005, hub_radius_m=0.1),
    'tip_mass': dataclasses.replace(TABLE1, tip_mass_kg=0.05),
    'tip_mass_and_inertia': dataclasses.replace(TABLE1, tip_mass_kg=0.05,
                                                tip_inertia_kg_m2=2e-4),
}


def j_total(p: PlantParams) -> float:
    """I_r + rho ((L+l)^3 - L^3) / 3 + m_t (L+l)^2 + J_t [kg m^2]."""
    outer = p.hub_radius_m + p.beam_length_m
    return (p.hub_inertia_kg_m2 + p.mass_per_length_kg_m * (outer ** 3 - p.hub_radius_m ** 3)
            / 3.0 + p.tip_mass_kg * outer ** 2 + p.tip_inertia_kg_m2)


def quasi_static_root_moment(p: PlantParams) -> float:
    """Root moment per unit torque of the beam turning rigidly at alpha = 1/J_total.

    The inertial load rho (L + x) alpha at arm x, the tip force m_t (L + l) alpha at arm l and
    the tip couple J_t alpha.
    """
    ell, radius = p.beam_length_m, p.hub_radius_m
    alpha = 1.0 / j_total(p)
    return alpha * (p.mass_per_length_kg_m * (radius * ell ** 2 / 2.0 + ell ** 3 / 3.0)
                    + p.tip_mass_kg * (radius + ell) * ell + p.tip_inertia_kg_m2)


def state_space(p: PlantParams):
    """Continuous modal state space x = [eta_0..eta_n, eta_0'..eta_n'] built from ModalModel."""
    m = modal_model(p)
    n = m.omega_rad_s.size
    zeta = np.where(m.omega_rad_s > 0.0, m.damping_ratio, 0.0)
    a = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.diag(m.omega_rad_s ** 2), -np.diag(2.0 * zeta * m.omega_rad_s)]])
    b = np.concatenate([np.zeros(n), m.input_gain])[:, None]
    c = np.vstack([np.concatenate([m.angle_gain, np.zeros(n)]),
                   np.concatenate([np.zeros(n), m.angle_gain]),
                   np.concatenate([m.moment_gain, np.zeros(n)])])
    return a, b, c


def zoh_outputs(p: PlantParams, x0: np.ndarray, torques: np.ndarray) -> np.ndarray:
    """Outputs (angle, rate, moment) at the start of each sample, by scipy's ZOH."""
    a, b, c = state_space(p)
    ad, bd, *_ = cont2discrete((a, b, c, np.zeros((3, 1))), DT_S, method='zoh')
    x = x0.copy()
    out = []
    for u in torques:
        out.append(c @ x)
        x = ad @ x + bd[:, 0] * u
    return np.array(out).T


def plant_outputs(plant: Plant, torques: np.ndarray) -> np.ndarray:
    outs = [plant.advance(u, 1) for u in torques]
    return np.array([[o.hub_angle_rad[0], o.hub_rate_rad_s[0], o.root_moment_n_m[0]]
                     for o in outs]).T


@pytest.mark.parametrize('name', GEOMETRIES)
def test_modal_frequencies_match_exact_frequency_equation(name):
    p = dataclasses.replace(GEOMETRIES[name], n_modes=12)
    m = modal_model(p)
    assert m.omega_rad_s[0] == 0.0
    assert np.all(np.diff(m.omega_rad_s) > 0.0)
    np.testing.assert_allclose(m.flexible_omega_rad_s[:3], free_hub_frequencies(p, 3),
                               rtol=1e-3)


def test_table1_frequencies_are_the_papers_order_of_magnitude():
    # The paper reports 6.75 and 39.4 rad/s "analytically", ratio 5.84; the exact equation
    # on the same Table 1 numbers gives 7.27 and 42.75 (ratio 5.88): within 10 %.
    omega = modal_model(TABLE1).flexible_omega_rad_s
    assert omega[0] == pytest.approx(6.75, rel=0.1)
    assert omega[1] == pytest.approx(39.4, rel=0.1)
    assert omega[1] / omega[0] == pytest.approx(5.84, rel=0.02)


@pytest.mark.parametrize('name', GEOMETRIES)
def test_rigid_inertia_is_the_analytic_total(name):
    p = GEOMETRIES[name]
    assert modal_model(p).rigid_inertia_kg_m2 == pytest.approx(j_total(p), rel=1e-12)


@pytest.mark.parametrize('name', GEOMETRIES)
def test_static_root_moment_is_the_quasi_static_inertial_load(name):
    p = dataclasses.replace(GEOMETRIES[name], n_modes=12)
    mu = modal_model(p).static_moment_gain_n_m_per_n_m
    assert mu.sum() == pytest.approx(quasi_static_root_moment(p), rel=1e-3)


def test_rigid_mode_gain_is_one_over_inertia():
    m = modal_model(TABLE1)
    # Hub acceleration of the rigid mode per unit torque: angle_gain * input_gain = 1/J.
    assert m.angle_gain[0] * m.input_gain[0] == pytest.approx(1.0 / j_total(TABLE1), rel=1e-9)


def test_positive_torque_gives_positive_moment_and_angle():
    plant = Plant(TABLE1, DT_S)
    out = plant.advance(0.1, 400)
    assert out.hub_angle_rad[0] == 0.0 and out.root_moment_n_m[0] == 0.0
    assert np.all(out.hub_angle_rad[1:] > 0.0)
    assert out.root_moment_n_m[1:50].min() > 0.0


@pytest.mark.parametrize('zeta', [0.0, 0.02])
def test_trajectory_equals_scipy_zoh(zeta):
    p = dataclasses.replace(TABLE1, damping_ratio=zeta)
    rng = np.random.default_rng(1)
    torques = np.repeat(rng.uniform(-0.15, 0.15, 10), 50)  # 500 steps, 10 levels
    outputs = plant_outputs(Plant(p, DT_S), torques)
    n = modal_model(p).omega_rad_s.size
    expected = zoh_outputs(p, np.zeros(2 * n), torques)
    for got, want in zip(outputs, expected):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * np.abs(want).max())


@pytest.mark.parametrize('zeta', [0.0, 0.02])
def test_trajectory_from_a_nonzero_state_equals_scipy_zoh(zeta):
    p = dataclasses.replace(TABLE1, damping_ratio=zeta)
    plant = Plant(p, DT_S)
    rng = np.random.default_rng(2)
    n = plant.model.omega_rad_s.size
    plant.state = rng.normal(size=(2, n)) * 1e-3
    x0 = plant.state.reshape(-1).copy()
    states = plant.trajectory(0.07, 500)
    a, b, c = state_space(p)
    ad, bd, *_ = cont2discrete((a, b, c, np.zeros((3, 1))), DT_S, method='zoh')
    x = x0
    for k in range(501):
        np.testing.assert_allclose(states[:, k].reshape(-1), x, rtol=0,
                                   atol=1e-10 * np.abs(x).max())
        x = ad @ x + bd[:, 0] * 0.07
    assert np.array_equal(plant.state.reshape(-1), x0)  # trajectory() does not mutate


@pytest.mark.parametrize('zeta', [0.0, 0.02])
def test_advance_is_chunk_invariant(zeta):
    p = dataclasses.replace(TABLE1, damping_ratio=zeta)
    one, many = Plant(p, DT_S), Plant(p, DT_S)
    for plant in (one, many):
        plant.advance(0.15, 137)  # leave the beam vibrating
    big = one.advance(-0.1, 300)
    small = [many.advance(-0.1, 1) for _ in range(300)]
    for field in ('hub_angle_rad', 'hub_rate_rad_s', 'root_moment_n_m'):
        got = np.concatenate([getattr(o, field) for o in small])
        want = getattr(big, field)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(many.state, one.state, rtol=0,
                               atol=1e-12 * np.abs(one.state).max())


def test_torque_is_saturated_at_the_motor_limit():
    limit = TABLE1.max_torque_n_m
    for command, applied in ((10.0, limit), (-3.0, -limit), (0.5 * limit, 0.5 * limit)):
        saturated, exact = Plant(TABLE1, DT_S), Plant(TABLE1, DT_S)
        got = saturated.advance(command, 300)
        want = exact.advance(applied, 300)
        np.testing.assert_array_equal(got.hub_angle_rad, want.hub_angle_rad)
        np.testing.assert_array_equal(saturated.state, exact.state)
    assert Plant(TABLE1, DT_S).saturate(-1e9) == -limit
    # Rigid check of the saturated run: theta = (T / J) t^2 / 2 to first order in the beam.
    plant = Plant(TABLE1, DT_S)
    plant.advance(100.0, 1000)
    rigid = modal_model(TABLE1).angle_gain[0] * plant.state[0, 0]
    assert rigid == pytest.approx(0.5 * limit / j_total(TABLE1) * 1.0 ** 2, rel=1e-9)


def test_reset_returns_to_rest():
    plant = Plant(TABLE1, DT_S)
    plant.advance(0.1, 50)
    plant.reset()
    assert not plant.state.any()


@pytest.mark.parametrize('scale', [0.25, 2.0, 9.0])
def test_ei_scale_scales_frequencies_by_sqrt_and_keeps_static_gains(scale):
    base = modal_model(TABLE1)
    scaled = modal_model(TABLE1.with_changes(scale))
    np.testing.assert_allclose(scaled.flexible_omega_rad_s,
                               np.sqrt(scale) * base.flexible_omega_rad_s, rtol=1e-9)
    np.testing.assert_allclose(scaled.static_moment_gain_n_m_per_n_m,
                               base.static_moment_gain_n_m_per_n_m, rtol=1e-9)
    assert scaled.rigid_inertia_kg_m2 == pytest.approx(base.rigid_inertia_kg_m2, rel=1e-12)
    # And the exact equation agrees on the scaling.
    np.testing.assert_allclose(free_hub_frequencies(TABLE1.with_changes(scale), 2),
                               np.sqrt(scale) * free_hub_frequencies(TABLE1, 2), rtol=1e-9)


def test_step_moment_is_undamped_modal_sum():
    m = modal_model(TABLE1)
    plant = Plant(TABLE1, DT_S)
    out = plant.advance(0.1, 2000)
    t = np.arange(2000) * DT_S
    np.testing.assert_allclose(m.step_moment_n_m(t, 0.1), out.root_moment_n_m, rtol=0,
                               atol=1e-12)
    # Its mean over a long time is the quasi-static moment.
    long_t = np.linspace(0.0, 500.0, 500001)
    assert m.step_moment_n_m(long_t, 1.0).mean() == pytest.approx(
        quasi_static_root_moment(TABLE1), rel=2e-3)
