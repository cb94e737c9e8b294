"""The package's own numerics against scipy's, on the package's calls and on edge cases."""
import math

import numpy as np
import pytest
from scipy.linalg import eigh
from scipy.optimize import brentq, minimize_scalar

from adl_slew.core import estimators, frequency_equation, plant
from adl_slew.core.estimators import EstimationWindow, model_fit
from adl_slew.core.numerics import (eigh_generalized, find_root, gauss_legendre,
                                    minimize_bounded)
from adl_slew.core.params import EstimatorParams, PlantParams, load_config

SQRT_EPS = math.sqrt(np.finfo(float).eps)

FUNCTIONS = {
    'quadratic': (lambda x: (x - 1.3) ** 2, 0.0, 3.0),
    'cosine': (math.cos, 0.0, 6.0),
    'kink': (lambda x: abs(x - 0.7), 0.0, 1.0),
    'minimum at the low bound': (lambda x: x, 0.0, 1.0),
    'minimum at the high bound': (lambda x: -x, 0.0, 1.0),
    'constant': (lambda x: 1.0, 0.0, 1.0),
    'quartic with ripple': (lambda x: (x - 7.27) ** 4 + 1e-3 * math.sin(50.0 * x), 6.0, 8.0),
    'narrow bracket far from 0': (lambda x: (x - 1e4 - 1e-3) ** 2, 1e4, 1e4 + 1e-2),
}


@pytest.mark.parametrize('name', FUNCTIONS)
@pytest.mark.parametrize('xatol', [1e-5, 1e-10 * 7.27, 0.0])
def test_minimize_bounded_agrees_with_scipy(name, xatol):
    func, low, high = FUNCTIONS[name]
    ref = minimize_scalar(func, bounds=(low, high), method='bounded',
                          options={'xatol': xatol})
    x, fx = minimize_bounded(func, low, high, xatol=xatol)
    # Both stop within the same tolerance of the minimum.
    assert abs(x - ref.x) <= 2.0 * (2.0 * (SQRT_EPS * abs(ref.x) + xatol / 3.0))
    assert fx == func(x)
    assert fx <= ref.fun + 1e-12 * max(1.0, abs(ref.fun))
    assert low < x < high


def test_minimize_bounded_refuses_bad_input():
    with pytest.raises(ValueError, match='bounds'):
        minimize_bounded(math.cos, 1.0, 1.0)
    with pytest.raises(ValueError, match='bounds'):
        minimize_bounded(math.cos, 0.0, math.inf)
    with pytest.raises(ValueError, match='xatol'):
        minimize_bounded(math.cos, 0.0, 1.0, xatol=-1.0)


def test_minimize_bounded_stops_at_the_evaluation_limit():
    calls = []

    def func(x):
        calls.append(x)
        return (x - 0.3) ** 2

    minimize_bounded(func, 0.0, 1.0, xatol=0.0, max_evaluations=4)
    assert len(calls) == 4


ROOTS = {
    'cube root': (lambda x: x ** 3 - 2.0, 0.0, 3.0),
    'cosine': (math.cos, 0.0, 3.0),
    'tan x = x': (lambda x: math.tan(x) - x, 4.0, 4.7),
    'root near 0': (lambda x: x - 1e-300, 0.0, 1.0),
    'steep': (lambda x: math.exp(x) - 1e5, 0.0, 20.0),
    'step (no root, a sign change)': (lambda x: -1.0 if x < 0.3 else 1.0, 0.0, 1.0),
    'flat then steep': (lambda x: x ** 9 - 1e-3, 0.0, 2.0),
}


@pytest.mark.parametrize('name', ROOTS)
@pytest.mark.parametrize('xtol, rtol', [(2e-12, 8.9e-16), (1e-14, 1e-15), (1e-6, 1e-10)])
def test_find_root_agrees_with_brentq(name, xtol, rtol):
    func, low, high = ROOTS[name]
    ref = brentq(func, low, high, xtol=xtol, rtol=rtol)
    root = find_root(func, low, high, xtol=xtol, rtol=rtol)
    assert abs(root - ref) <= 2.0 * (xtol + rtol * abs(ref))
    assert low <= root <= high


def test_find_root_edge_cases():
    assert find_root(lambda x: x - 1.0, 1.0, 2.0) == 1.0
    assert find_root(lambda x: x - 2.0, 1.0, 2.0) == 2.0
    with pytest.raises(ValueError, match='same sign'):
        find_root(lambda x: x * x + 1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match='xtol'):
        find_root(math.cos, 0.0, 3.0, xtol=0.0)
    with pytest.raises(ValueError, match='rtol'):
        find_root(math.cos, 0.0, 3.0, rtol=1e-17)
    with pytest.raises(ValueError, match='convergence'):
        find_root(math.cos, 0.0, 3.0, max_iterations=2)


def _scipy_root(func, low, high, xtol, rtol):
    return brentq(func, low, high, xtol=xtol, rtol=rtol)


PLANTS = {
    'table1': PlantParams(),
    'soft': PlantParams().with_changes(ei_scale=0.6),
    'tip mass 10 g': PlantParams().with_changes(tip_mass_kg=0.01),
    'tip mass and inertia': PlantParams().with_changes(tip_mass_kg=0.005,
                                                       tip_inertia_kg_m2=2e-6),
    'light hub, 20 modes': PlantParams(n_modes=20).with_changes(hub_inertia_scale=0.5),
}


@pytest.mark.parametrize('name', PLANTS)
def test_the_plants_roots_equal_brentqs(name, monkeypatch):
    p = PLANTS[name]
    mu = p.tip_mass_kg / (p.mass_per_length_kg_m * p.beam_length_m)
    j = p.tip_inertia_kg_m2 / (p.mass_per_length_kg_m * p.beam_length_m ** 3)
    ours = plant._clamped_roots(p.n_modes, mu, j)
    free = frequency_equation.free_hub_frequencies(p, 5)
    clamped = frequency_equation.clamped_frequencies(p, 5)
    monkeypatch.setattr(plant, 'find_root', _scipy_root)
    monkeypatch.setattr(frequency_equation, 'find_root', _scipy_root)
    np.testing.assert_allclose(ours, plant._clamped_roots(p.n_modes, mu, j), rtol=4e-15)
    np.testing.assert_allclose(free, frequency_equation.free_hub_frequencies(p, 5), rtol=4e-15)
    np.testing.assert_allclose(clamped, frequency_equation.clamped_frequencies(p, 5),
                               rtol=4e-15)


def _check_generalized(k, m):
    values, vectors = eigh_generalized(k, m)
    ref_values, ref_vectors = eigh(k, m)
    scale = np.abs(ref_values).max()
    np.testing.assert_allclose(values, ref_values, rtol=0.0, atol=1e-13 * scale)
    assert np.all(np.diff(values) >= 0.0)
    # M-orthonormal, as scipy's, and eigenvectors of the pencil.
    np.testing.assert_allclose(vectors.T @ m @ vectors, np.eye(len(k)), atol=1e-12)
    np.testing.assert_allclose(k @ vectors, m @ vectors * values, atol=1e-11 * scale)
    # The same vectors up to sign where the eigenvalues are apart.
    signs = np.sign(np.sum(vectors * ref_vectors, axis=0))
    gaps = np.diff(ref_values)
    apart = np.ones(len(k), dtype=bool)
    apart[:-1] &= gaps > 1e-6 * scale
    apart[1:] &= gaps > 1e-6 * scale
    np.testing.assert_allclose((vectors * signs)[:, apart], ref_vectors[:, apart],
                               atol=1e-9 * np.abs(ref_vectors).max())


@pytest.mark.parametrize('seed', range(5))
@pytest.mark.parametrize('n', [1, 2, 9, 21])
def test_eigh_generalized_agrees_with_scipy_on_random_pencils(seed, n):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n))
    b = rng.standard_normal((n, n))
    _check_generalized(a + a.T, b @ b.T + n * np.eye(n))


def test_eigh_generalized_with_a_null_space_and_graded_scales():
    # The plant's shape: a rigid mode (K e_0 = 0), flexible frequencies over four decades.
    k = np.diag([0.0, 1.0, 1e2, 1e4, 1e8])
    m = np.eye(5)
    m[0, 1:] = m[1:, 0] = [0.3, -0.1, 0.05, 0.01]
    m[0, 0] = 2.0
    _check_generalized(k, m)


def test_eigh_generalized_refuses_an_indefinite_mass():
    with pytest.raises(np.linalg.LinAlgError):
        eigh_generalized(np.eye(2), np.diag([1.0, -1.0]))


@pytest.mark.parametrize('name', PLANTS)
def test_modal_model_agrees_with_scipys_eigh(name, monkeypatch):
    p = PLANTS[name]
    pencils = []

    def recording(k, m):
        pencils.append((k.copy(), m.copy()))
        return eigh_generalized(k, m)

    monkeypatch.setattr(plant, 'eigh_generalized', recording)
    ours = plant.modal_model.__wrapped__(p)
    _check_generalized(*pencils[0])
    monkeypatch.setattr(plant, 'eigh_generalized', eigh)
    ref = plant.modal_model.__wrapped__(p)
    # Frequencies to 1e-11 relative each, gains to 1e-11 of their largest (both solvers err
    # by up to ~1e-12 on the light hub with 20 modes, whose stiffness spans eight decades).
    np.testing.assert_allclose(ours.omega_rad_s, ref.omega_rad_s, rtol=1e-11, atol=0.0)
    for field in ('input_gain', 'angle_gain', 'moment_gain'):
        ours_v, ref_v = getattr(ours, field), getattr(ref, field)
        np.testing.assert_allclose(ours_v, ref_v, rtol=0.0,
                                   atol=1e-11 * np.abs(ref_v).max(), err_msg=field)
    # What the plant relies on: the rigid mode is the hub rotation exactly, so it bends nothing.
    assert ours.omega_rad_s[0] == 0.0 and ours.moment_gain[0] == 0.0
    assert np.all(ours.input_gain > 0.0)


def _scipy_minimize(func, low, high, xatol):
    result = minimize_scalar(func, bounds=(low, high), method='bounded',
                             options={'xatol': xatol})
    return result.x, result.fun


@pytest.mark.parametrize('ei_scale', [0.6, 1.0, 1.4])
def test_model_fit_with_our_minimiser_equals_scipys(ei_scale, monkeypatch):
    """The exact call model_fit makes: the same omega_1 to the minimiser's tolerance."""
    cfg = load_config()
    model = plant.modal_model(cfg.plant)
    truth = plant.Plant(cfg.plant.with_changes(ei_scale=ei_scale), cfg.maneuver.dt_s)
    params = EstimatorParams(free_fit_min_samples=0)
    rng = np.random.default_rng(3)
    windows = []
    for n in (70, 170, 520):
        truth.reset()
        moment = truth.advance(cfg.plant.max_torque_n_m, n).root_moment_n_m
        sigma = 0.01 * np.abs(moment).max()
        windows.append(EstimationWindow(np.full(n, cfg.plant.max_torque_n_m),
                                        moment + sigma * rng.standard_normal(n),
                                        cfg.maneuver.dt_s, sigma))
    ours = [model_fit(w, model, params) for w in windows]
    monkeypatch.setattr(estimators, 'minimize_bounded', _scipy_minimize)
    for window, mine in zip(windows, ours):
        ref = model_fit(window, model, params)
        tol = 2.0 * (2.0 * (SQRT_EPS * ref.omega_1_rad_s
                            + estimators._REFINE_XTOL_RATIO * model.omega_rad_s[1] / 3.0))
        assert abs(mine.omega_1_rad_s - ref.omega_1_rad_s) <= tol
        assert mine.static_gain_n_m_per_n_m == pytest.approx(ref.static_gain_n_m_per_n_m,
                                                             rel=1e-7)


def test_model_fit_does_not_depend_on_what_ran_before():
    """The grid kernels are cached: an estimate must be the same, bit for bit, whether the
    cache is empty or holds the kernels of other windows (sweep rows equal on every backend)."""
    cfg = load_config()
    model = plant.modal_model(cfg.plant)
    truth = plant.Plant(cfg.plant.with_changes(ei_scale=1.2), cfg.maneuver.dt_s)
    rng = np.random.default_rng(5)
    windows = []
    for n in (70, 120, 170, 250):
        truth.reset()
        torque = np.full(n, cfg.plant.max_torque_n_m)
        torque[n // 2:] = 0.0
        moment = truth.advance(cfg.plant.max_torque_n_m, n).root_moment_n_m
        windows.append(EstimationWindow(torque, moment + 1e-4 * rng.standard_normal(n),
                                        cfg.maneuver.dt_s, 1e-4))
    params = EstimatorParams()
    alone = []
    for window in windows:
        estimators._GRID_KERNELS.clear()
        alone.append(model_fit(window, model, params))
    estimators._GRID_KERNELS.clear()
    after_others = [model_fit(w, model, params) for w in windows[::-1]][::-1]
    for a, b in zip(alone, after_others):
        assert a.omega_1_rad_s == b.omega_1_rad_s
        assert a.static_gain_n_m_per_n_m == b.static_gain_n_m_per_n_m
        assert a.diagnostics.get('chi2_drop') == b.diagnostics.get('chi2_drop')


@pytest.mark.parametrize('n', [1, 2, 3, 8, 64, 600])
def test_gauss_legendre_agrees_with_numpy_and_is_exact(n):
    nodes, weights = gauss_legendre(n)
    ref_nodes, ref_weights = np.polynomial.legendre.leggauss(n)
    np.testing.assert_allclose(nodes, ref_nodes, rtol=0.0, atol=4e-16)
    # numpy's weights err by up to ~2e-10 at 600 points (its companion eigenproblem).
    np.testing.assert_allclose(weights, ref_weights, rtol=1e-9)
    assert np.all(np.diff(nodes) > 0.0) and np.all(weights > 0.0)
    np.testing.assert_array_equal(nodes, -nodes[::-1])
    # Exact for x^k, k <= 2n - 1 (the odd ones vanish by symmetry).
    for k in range(0, min(2 * n - 1, 60) + 1, 2):
        assert abs(weights @ nodes ** k - 2.0 / (k + 1)) <= 4e-15


def test_gauss_legendre_refuses_bad_counts():
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match='points'):
            gauss_legendre(bad)
