"""Exact frequency equation against textbook closed forms (no ROS needed)."""
import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from adl_slew.core.frequency_equation import clamped_frequencies, free_hub_frequencies
from adl_slew.core.params import PlantParams

TABLE1 = PlantParams()
# Roots b l of 1 + cos cosh = 0 (clamped-free) and tan = tanh (pinned-free).
CLAMPED_FREE_BL = [1.87510407, 4.69409113, 7.85475744, 10.99554073]
PINNED_FREE_BL = [3.92660231, 7.06858275, 10.21017612]


def to_bl(plant: PlantParams, omega_rad_s: np.ndarray) -> np.ndarray:
    """Dimensionless frequency b l = (rho omega^2 l^4 / EI)^(1/4)."""
    return np.sqrt(omega_rad_s * plant.beam_length_m ** 2
                   * math.sqrt(plant.mass_per_length_kg_m / plant.flexural_rigidity_n_m2))


def closed_form_roots(equation, s_max: float) -> np.ndarray:
    """Sign-change roots of a scalar equation on (0, s_max]."""
    grid = np.geomspace(1e-3, s_max, 20000)
    values = equation(grid)
    return np.array([brentq(equation, grid[i], grid[i + 1], xtol=1e-15)
                     for i in np.flatnonzero(values[:-1] * values[1:] < 0.0)])


def with_tip(m_ratio: float, j_ratio: float) -> PlantParams:
    """Table 1 with a tip mass m_ratio rho l and rotary inertia j_ratio rho l^3."""
    beam_mass_kg = TABLE1.mass_per_length_kg_m * TABLE1.beam_length_m
    return dataclasses.replace(TABLE1, tip_mass_kg=m_ratio * beam_mass_kg,
                               tip_inertia_kg_m2=j_ratio * beam_mass_kg
                               * TABLE1.beam_length_m ** 2)


def test_clamped_without_tip_mass_is_the_clamped_free_beam():
    omega = clamped_frequencies(TABLE1, 4)
    np.testing.assert_allclose(to_bl(TABLE1, omega), CLAMPED_FREE_BL, rtol=1e-7)


def test_clamped_high_modes_stay_accurate():
    # 1 + cos cosh = 0 gives b_k l = (k - 1/2) pi to machine precision for large k.
    s = to_bl(TABLE1, clamped_frequencies(TABLE1, 30))
    np.testing.assert_allclose(s[10:], (np.arange(11, 31) - 0.5) * math.pi, rtol=1e-12)


@pytest.mark.parametrize('m_ratio, j_ratio', [(1.0, 0.0), (10.0, 0.0), (0.5, 0.1), (2.0, 3.0),
                                              (1e5, 0.0)])
def test_clamped_with_tip_body_matches_closed_form(m_ratio, j_ratio):
    # Cantilever with tip mass M = m rho l and rotary inertia J = j rho l^3.
    def equation(s):
        ch, c, sh, sn = np.cosh(s), np.cos(s), np.sinh(s), np.sin(s)
        return (1.0 + c * ch + m_ratio * s * (c * sh - sn * ch)
                - j_ratio * s ** 3 * (ch * sn + sh * c)
                + m_ratio * j_ratio * s ** 4 * (1.0 - c * ch))

    expected = closed_form_roots(equation, 12.0)[:4]
    plant = with_tip(m_ratio, j_ratio)
    np.testing.assert_allclose(to_bl(plant, clamped_frequencies(plant, 4)), expected, rtol=1e-9)


def test_heavy_tip_mass_approaches_massless_spring_estimate():
    plant = with_tip(10.0, 0.0)
    omega_1 = clamped_frequencies(plant, 1)[0]
    estimate = math.sqrt(3.0 * plant.flexural_rigidity_n_m2 / (
        plant.beam_length_m ** 3 * (plant.tip_mass_kg + 0.2357 * plant.mass_per_length_kg_m
                                    * plant.beam_length_m)))
    assert omega_1 < clamped_frequencies(TABLE1, 1)[0]
    assert omega_1 == pytest.approx(estimate, rel=0.01)
    assert omega_1 < estimate  # the Rayleigh quotient is an upper bound


def test_very_heavy_hub_gives_the_clamped_beam():
    for plant in (TABLE1, with_tip(0.5, 0.1)):
        heavy = dataclasses.replace(plant, hub_inertia_kg_m2=1e9)
        np.testing.assert_allclose(free_hub_frequencies(heavy, 5), clamped_frequencies(plant, 5),
                                   rtol=1e-7)


def test_massless_hub_at_the_axis_gives_the_pinned_free_beam():
    plant = dataclasses.replace(TABLE1, hub_radius_m=0.0, hub_inertia_kg_m2=1e-12)
    np.testing.assert_allclose(to_bl(plant, free_hub_frequencies(plant, 3)), PINNED_FREE_BL,
                               rtol=1e-7)


def test_hub_at_the_axis_matches_closed_form():
    # L = 0: mu s^3 (1 + cos cosh) + sin cosh - cos sinh = 0, mu = I_r / (rho l^3).
    plant = dataclasses.replace(TABLE1, hub_radius_m=0.0)
    mu = plant.hub_inertia_kg_m2 / (plant.mass_per_length_kg_m * plant.beam_length_m ** 3)

    def equation(s):
        return (mu * s ** 3 * (1.0 + np.cos(s) * np.cosh(s))
                + np.sin(s) * np.cosh(s) - np.cos(s) * np.sinh(s))

    expected = closed_form_roots(equation, 12.0)[:4]
    np.testing.assert_allclose(to_bl(plant, free_hub_frequencies(plant, 4)), expected,
                               rtol=1e-9)


@pytest.mark.parametrize('plant', [TABLE1, with_tip(0.5, 0.1), with_tip(2.0, 3.0),
                                   dataclasses.replace(TABLE1, hub_radius_m=0.2)])
def test_free_hub_frequencies_lie_above_and_interlace_with_clamped(plant):
    # One constraint removed (the hub angle): c_i < f_i < c_{i+1}, and the rigid mode is 0.
    free = free_hub_frequencies(plant, 6)
    clamped = clamped_frequencies(plant, 7)
    assert np.all(free > 0.0)
    assert np.all(np.diff(free) > 0.0)
    assert np.all(clamped[:-1] < free)
    assert np.all(free < clamped[1:])


@pytest.mark.parametrize('n', [0, -1, 1.5, True, '2'])
@pytest.mark.parametrize('function', [free_hub_frequencies, clamped_frequencies])
def test_bad_n_raises(function, n):
    with pytest.raises(ValueError, match='^n = '):
        function(TABLE1, n)


def test_numpy_integer_n_is_accepted():
    assert clamped_frequencies(TABLE1, np.int64(2)).shape == (2,)
