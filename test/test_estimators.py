"""Frequency estimators on synthetic t* windows with known answers (no ROS needed)."""
import dataclasses
import math

import numpy as np
import pytest

from adl_slew.core.estimators import (ESTIMATORS, EstimationWindow, FrequencyEstimate,
                                      crb_omega_1, estimate, etfe, model_fit)
from adl_slew.core.params import EstimatorParams, PlantParams
from adl_slew.core.plant import Plant, modal_model

DT_S = 1e-3
TORQUE_N_M = 0.15
TRIGGER_N_M = 0.4 * 0.01769  # 40 % of the allowable root moment (step 1 of Sec II.C)
NOISE_N_M = 5.58e-4
TABLE1 = PlantParams()
MODEL = modal_model(TABLE1)
BIN_RAD_S = 2.0 * math.pi / (EstimatorParams().etfe_n_fft * DT_S)


def true_omega_1(ei_scale: float, plant: PlantParams = TABLE1) -> float:
    return float(modal_model(plant.with_changes(ei_scale=ei_scale)).omega_rad_s[1])


def response(ei_scale: float, n_samples: int = 400, plant: PlantParams = TABLE1) -> np.ndarray:
    """Exact noise-free root moment from rest under the held maximum torque [N m]."""
    return Plant(plant.with_changes(ei_scale=ei_scale), DT_S).advance(
        TORQUE_N_M, n_samples).root_moment_n_m


def t_star_window(ei_scale: float, seed: int | None = None,
                  noise_n_m: float = NOISE_N_M) -> EstimationWindow:
    """Samples 0..k* (first |moment| >= trigger), noise-free if ``seed`` is None."""
    moment = response(ei_scale)
    if seed is not None:
        moment = moment + noise_n_m * np.random.default_rng(seed).standard_normal(moment.size)
    k_star = int(np.argmax(np.abs(moment) >= TRIGGER_N_M))
    return EstimationWindow(np.full(k_star + 1, TORQUE_N_M), moment[:k_star + 1], DT_S,
                            noise_n_m)


@pytest.mark.parametrize('ei_scale', [0.6, 1.0, 1.4])
@pytest.mark.parametrize('gain_prior_ratio', [0.0, 0.05, 100.0])
def test_model_fit_recovers_noise_free_frequency_and_gain(ei_scale, gain_prior_ratio):
    window = t_star_window(ei_scale)
    result = model_fit(window, MODEL, EstimatorParams(gain_prior_ratio=gain_prior_ratio))
    omega_1 = true_omega_1(ei_scale)
    assert result.omega_1_rad_s == pytest.approx(omega_1, rel=1e-6)
    ratio = MODEL.flexible_omega_rad_s[1] / MODEL.flexible_omega_rad_s[0]
    assert result.omega_2_rad_s == pytest.approx(omega_1 * ratio, rel=1e-6)
    # The static gain depends on mass properties only, so the EI-scaled plant has the model's.
    gain = MODEL.static_moment_gain_n_m_per_n_m.sum()
    assert result.static_gain_n_m_per_n_m == pytest.approx(gain, rel=1e-6)
    assert result.n_samples == window.n_samples
    assert not result.diagnostics['at_search_bound']


@pytest.mark.parametrize('torques', [
    [0.15] * 60 + [-0.05] * 30 + [0.1] * 50,  # a few switches
    list(0.15 * np.random.default_rng(5).uniform(-1.0, 1.0, 140)),  # a new value every sample
], ids=['switched', 'random'])
def test_model_fit_handles_a_general_torque_sequence_with_damping(torques):
    """Any held torque and a damped plant: the ZOH modal response is still exact."""
    plant_params = dataclasses.replace(TABLE1, damping_ratio=0.02)
    plant = Plant(plant_params.with_changes(ei_scale=1.3), DT_S)
    moment = np.concatenate([plant.advance(u, 1).root_moment_n_m for u in torques])
    window = EstimationWindow(torques, moment, DT_S, NOISE_N_M)
    result = model_fit(window, modal_model(plant_params), EstimatorParams())
    assert result.omega_1_rad_s == pytest.approx(true_omega_1(1.3, plant_params), rel=1e-6)


def test_model_fit_with_noise_is_unbiased_and_reaches_the_bound():
    params = EstimatorParams(gain_prior_ratio=0.0)
    omega_1 = true_omega_1(1.0)
    clean = t_star_window(1.0)
    bound = crb_omega_1(clean, omega_1, MODEL, gain_prior_ratio=0.0)
    assert 0.005 * omega_1 < bound < 0.02 * omega_1
    rng = np.random.default_rng(7)
    errors = []
    for _ in range(200):
        noisy = clean.moment_n_m + NOISE_N_M * rng.standard_normal(clean.n_samples)
        window = dataclasses.replace(clean, moment_n_m=noisy)
        result = model_fit(window, MODEL, params)
        errors.append(result.omega_1_rad_s - omega_1)
        # The posterior std it reports is the bound evaluated at its own estimate.
        assert result.diagnostics['omega_1_std_rad_s'] == pytest.approx(bound, rel=0.1)
        assert 0.5 < result.diagnostics['chi2_per_sample'] < 1.5
    errors = np.array(errors)
    assert np.abs(errors).max() < 4.0 * bound
    assert abs(errors.mean()) < 3.0 * bound / math.sqrt(errors.size)
    assert 0.85 < math.sqrt(np.mean(errors ** 2)) / bound < 1.15


def test_default_model_fit_with_noise_stays_within_a_few_bounds():
    params = EstimatorParams()
    for ei_scale in (0.6, 1.4):
        omega_1 = true_omega_1(ei_scale)
        errors, bounds = [], []
        for seed in range(20):
            window = t_star_window(ei_scale, seed)
            errors.append(model_fit(window, MODEL, params).omega_1_rad_s - omega_1)
            bounds.append(crb_omega_1(window, omega_1, MODEL, gain_prior_ratio=None))
        assert np.all(np.abs(errors) < 4.0 * np.array(bounds))
        assert abs(np.mean(errors)) < 3.0 * np.mean(bounds) / math.sqrt(len(errors))


def test_etfe_picks_the_discrete_peak_of_the_padded_spectra():
    window = t_star_window(1.0, seed=3)
    params = EstimatorParams()
    result = etfe(window, MODEL, params)
    y_f = np.fft.fft(window.moment_n_m, params.etfe_n_fft)
    u_f = np.fft.fft(window.torque_n_m, params.etfe_n_fft)
    omega = 2.0 * np.pi * np.fft.fftfreq(params.etfe_n_fft, DT_S)
    omega_2_model = MODEL.flexible_omega_rad_s[1]
    band = (omega >= 0.5 * omega_2_model) & (omega <= 2.0 * omega_2_model)
    expected = omega[band][np.argmax(np.abs(y_f[band] / u_f[band]))]
    assert result.omega_2_rad_s == pytest.approx(expected, rel=1e-12)
    assert result.diagnostics['pick_rad_s'] == result.omega_2_rad_s
    ratio = MODEL.flexible_omega_rad_s[1] / MODEL.flexible_omega_rad_s[0]
    assert result.omega_1_rad_s == pytest.approx(result.omega_2_rad_s / ratio, rel=1e-12)
    assert result.static_gain_n_m_per_n_m is None
    assert result.diagnostics['input_zero_rad_s'] == pytest.approx(
        2.0 * math.pi / (window.n_samples * DT_S))


@pytest.mark.parametrize('ei_scale', [0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4])
def test_etfe_pick_is_the_bin_nearest_the_input_zero_not_omega_2(ei_scale):
    """With the t* window the ETFE peak is where |U| vanishes, 2 pi / (N dt)."""
    ratio = MODEL.flexible_omega_rad_s[1] / MODEL.flexible_omega_rad_s[0]
    omega_2 = true_omega_1(ei_scale) * ratio
    for seed in (None, 0, 1, 2):
        result = etfe(t_star_window(ei_scale, seed), MODEL, EstimatorParams())
        zero = result.diagnostics['input_zero_rad_s']
        assert abs(result.omega_2_rad_s - zero) <= 0.5 * BIN_RAD_S + 1e-9
        # ... which the trigger level puts some 18 % above omega_2, more than a bin away.
        assert result.omega_2_rad_s - omega_2 > 0.6 * BIN_RAD_S


def test_etfe_pick_jumps_to_the_second_input_zero_on_the_softest_plant():
    result = etfe(t_star_window(0.6), MODEL, EstimatorParams())
    zero = result.diagnostics['input_zero_rad_s']
    assert abs(result.omega_2_rad_s - 2.0 * zero) <= 0.5 * BIN_RAD_S


def test_crb_decreases_with_window_length_and_grows_with_noise_and_gain_freedom():
    omega_1 = true_omega_1(1.0)

    def bound(n, noise=NOISE_N_M, prior=0.05):
        return crb_omega_1(n, omega_1, MODEL, noise, TORQUE_N_M, DT_S, prior)

    lengths = [40, 80, 120, 160, 400]
    values = [bound(n) for n in lengths]
    assert all(a > b for a, b in zip(values, values[1:]))
    assert bound(120, 2.0 * NOISE_N_M, 0.0) == pytest.approx(2.0 * bound(120, NOISE_N_M, 0.0))
    assert bound(120, 0.0) == 0.0
    priors = [0.0, 0.01, 0.05, 100.0]
    values = [bound(120, prior=p) for p in priors]
    assert all(a < b for a, b in zip(values, values[1:]))
    window = t_star_window(1.0)
    assert crb_omega_1(window, omega_1, MODEL, gain_prior_ratio=0.05) == pytest.approx(
        bound(window.n_samples))


@pytest.mark.parametrize('prior', [0.0, 100.0])
def test_crb_matches_a_fisher_matrix_from_finite_differences_of_the_plant(prior):
    """Independent check: differentiate the exact plant in EI instead of the modal formula."""
    n = 125
    omega_1 = true_omega_1(1.0)
    step = 1e-4
    z_plus = response((1.0 + step) ** 2, n)
    z_minus = response((1.0 - step) ** 2, n)
    d_moment = (z_plus - z_minus) / (2.0 * step * omega_1)  # omega_1 ~ sqrt(EI)
    moment = response(1.0, n)
    jac = np.column_stack([d_moment, moment / MODEL.static_moment_gain_n_m_per_n_m.sum()])
    fisher = jac.T @ jac / NOISE_N_M ** 2
    if prior == 0.0:
        expected = 1.0 / math.sqrt(fisher[0, 0])
    else:
        expected = math.sqrt(np.linalg.inv(fisher)[0, 0])
    got = crb_omega_1(n, omega_1, MODEL, NOISE_N_M, TORQUE_N_M, DT_S, prior)
    assert got == pytest.approx(expected, rel=1e-4)


def test_estimate_dispatches_by_name_and_refuses_unknown_names():
    window = t_star_window(1.0, seed=0)
    params = EstimatorParams()
    assert set(ESTIMATORS) == {'etfe', 'model_fit'}
    assert estimate('etfe', window, MODEL, params).omega_2_rad_s == \
        etfe(window, MODEL, params).omega_2_rad_s
    assert estimate(None, window, MODEL, params).estimator == params.name
    with pytest.raises(ValueError, match=r"'fft'.*etfe.*model_fit"):
        estimate('fft', window, MODEL, params)


def test_window_arrays_are_read_only_copies():
    torque = np.full(10, TORQUE_N_M)
    window = EstimationWindow(torque, np.arange(10.0), DT_S, 0.0)
    torque[0] = 0.0
    assert window.torque_n_m[0] == TORQUE_N_M
    with pytest.raises(ValueError):
        window.moment_n_m[0] = 1.0
    assert window.duration_s == pytest.approx(10 * DT_S)


@pytest.mark.parametrize('kwargs, field', [
    ({'torque_n_m': np.ones(7), 'moment_n_m': np.ones(7)}, 'torque_n_m'),
    ({'moment_n_m': np.ones(9)}, 'moment_n_m'),
    ({'moment_n_m': np.r_[np.ones(9), np.nan]}, r'moment_n_m\[9\]'),
    ({'torque_n_m': np.ones((2, 5))}, 'torque_n_m'),
    ({'dt_s': 0.0}, 'dt_s'),
    ({'dt_s': math.inf}, 'dt_s'),
    ({'noise_std_n_m': -1e-3}, 'noise_std_n_m'),
])
def test_bad_windows_are_refused_by_field(kwargs, field):
    args = {'torque_n_m': np.ones(10), 'moment_n_m': np.ones(10), 'dt_s': DT_S,
            'noise_std_n_m': NOISE_N_M}
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        EstimationWindow(**args)


@pytest.mark.parametrize('name', sorted(ESTIMATORS))
def test_windows_without_excitation_or_response_are_refused(name):
    quiet = EstimationWindow(np.zeros(50), np.ones(50), DT_S, NOISE_N_M)
    with pytest.raises(ValueError, match='torque_n_m is all zero'):
        estimate(name, quiet, MODEL, EstimatorParams())
    dead = EstimationWindow(np.full(50, TORQUE_N_M), np.zeros(50), DT_S, NOISE_N_M)
    with pytest.raises(ValueError, match='moment_n_m is all zero'):
        estimate(name, dead, MODEL, EstimatorParams())


def test_etfe_refuses_a_window_longer_than_its_fft():
    window = EstimationWindow(np.full(40, TORQUE_N_M), response(1.0, 40), DT_S, NOISE_N_M)
    with pytest.raises(ValueError, match='etfe_n_fft'):
        etfe(window, MODEL, EstimatorParams(etfe_n_fft=32))


def test_crb_refuses_incomplete_arguments():
    with pytest.raises(ValueError, match='dt_s'):
        crb_omega_1(100, 7.0, MODEL, NOISE_N_M, TORQUE_N_M)
    with pytest.raises(ValueError, match='window_or_length'):
        crb_omega_1(4, 7.0, MODEL, NOISE_N_M, TORQUE_N_M, DT_S)
    with pytest.raises(ValueError, match='torque_n_m'):
        crb_omega_1(100, 7.0, MODEL, NOISE_N_M, 0.0, DT_S)


def test_frequency_estimate_validates_frequencies():
    with pytest.raises(ValueError, match='omega_1_rad_s'):
        FrequencyEstimate('etfe', 0.0, 40.0, None, 100)


def test_an_estimator_name_outside_the_registry_is_refused_by_name():
    import dataclasses

    from adl_slew.core.maneuver import ManeuverSession
    from adl_slew.core.params import load_config

    cfg = load_config()
    bad = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, name='fft'))
    with pytest.raises(ValueError, match=r"estimator.name = 'fft' is not allowed.*etfe"):
        ManeuverSession(bad, 'adl')
    ManeuverSession(bad, 'bang_bang')  # an estimator the run does not use is not looked up
    with pytest.raises(ValueError, match='estimator.name'):
        dataclasses.replace(cfg.estimator, name='')
