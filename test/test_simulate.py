"""Offline closed-loop simulation: chunk invariance, seeding, bookkeeping and the documented
definitions of the default allowable moment and noise level."""
import dataclasses
import json
import math

import numpy as np
import pytest

from adl_slew.core.controllers import bang_bang_torque
from adl_slew.core.frequency_equation import free_hub_frequencies
from adl_slew.core.params import load_config
from adl_slew.core.plant import Plant, modal_model
from adl_slew.core.simulate import simulate

CFG = load_config()
DT_S = CFG.maneuver.dt_s
SUMMARY_KEYS = {'controller', 'estimator', 'allowable_root_moment_n_m', 'max_root_moment_n_m',
                'max_root_moment_ratio', 'residual_root_moment_n_m', 'residual_ratio',
                'maneuver_time_s', 'final_angle_error_rad', 'omega_1_true_rad_s',
                'omega_1_estimate_rad_s', 't_star_s', 'switch_times_s'}


@pytest.fixture(scope='module')
def runs():
    """One default run per controller, seed 3 (cached: the runs are reused by several tests)."""
    return {name: simulate(CFG, name, seed=3) for name in ('bang_bang', 'dl', 'adl')}


def replay(torque: np.ndarray, plant=CFG.plant):
    """The true outputs of an open-loop replay of a torque sequence, sample by sample."""
    sim = Plant(plant, DT_S)
    outs = [sim.advance(u, 1) for u in torque]
    return (np.array([o.hub_angle_rad[0] for o in outs]),
            np.array([o.root_moment_n_m[0] for o in outs]))


def bang_bang_true_moment() -> tuple[np.ndarray, int]:
    """Noise-free root moment of the bang-bang maneuver, and the samples per half."""
    torque = bang_bang_torque(CFG, modal_model(CFG.plant))
    _, moment = replay(torque)
    return moment, torque.size // 2


@pytest.mark.parametrize('name', ['bang_bang', 'dl', 'adl'])
def test_chunk_invariance(runs, name):
    chunked = runs[name]
    single = simulate(CFG, name, seed=3, max_chunk_samples=1)
    assert single.status.switch_times_s == chunked.status.switch_times_s
    np.testing.assert_array_equal(single.torque_n_m, chunked.torque_n_m)
    np.testing.assert_allclose(single.root_moment_n_m, chunked.root_moment_n_m, rtol=0,
                               atol=1e-9)
    np.testing.assert_allclose(single.hub_angle_rad, chunked.hub_angle_rad, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(single.measured.gauge_v, chunked.measured.gauge_v)
    assert single.status.flags == chunked.status.flags
    if name == 'adl':
        assert single.estimate == chunked.estimate
        assert single.refined_estimate == chunked.refined_estimate


@pytest.mark.parametrize('name', ['bang_bang', 'adl'])
def test_recorded_truth_is_the_replay_of_the_recorded_torque(runs, name):
    result = runs[name]
    angle, moment = replay(result.torque_n_m)
    np.testing.assert_allclose(result.hub_angle_rad, angle, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.root_moment_n_m, moment, rtol=0, atol=1e-12)
    assert result.t_s.size == result.torque_n_m.size == result.measured.gauge_v.size
    np.testing.assert_allclose(result.t_s, np.arange(result.t_s.size) * DT_S, atol=1e-12)
    # The run continues for the residual window after the end of the command.
    assert result.status.finished
    end_k = round(result.status.end_time_s / DT_S)
    assert np.all(result.torque_n_m[end_k:] == 0.0) and result.torque_n_m[end_k - 1] != 0.0
    assert result.t_s.size == end_k + round(CFG.maneuver.residual_window_s / DT_S)
    assert result.metrics.maneuver_time_s == pytest.approx(result.status.end_time_s, abs=1e-12)


def test_same_seed_is_identical_and_different_seed_is_not(runs):
    first = runs['adl']
    again = simulate(CFG, 'adl', seed=3)
    np.testing.assert_array_equal(again.measured.root_moment_n_m, first.measured.root_moment_n_m)
    np.testing.assert_array_equal(again.torque_n_m, first.torque_n_m)
    assert again.summary() == first.summary()
    other = simulate(CFG, 'bang_bang', seed=4)
    base = runs['bang_bang']
    np.testing.assert_array_equal(other.root_moment_n_m, base.root_moment_n_m)  # open loop
    n = base.t_s.size
    noise_a = base.measured.root_moment_n_m - base.root_moment_n_m
    noise_b = other.measured.root_moment_n_m[:n] - other.root_moment_n_m[:n]
    assert np.mean(noise_a != noise_b) > 0.9
    assert abs(np.corrcoef(noise_a, noise_b)[0, 1]) < 0.1


def test_measured_noise_has_the_configured_level(runs):
    # Gauge noise and ADC quantisation, referred to the moment.
    s = CFG.sensors
    lsb_v = (s.adc_max_v - s.adc_min_v) / 2 ** s.adc_bits
    expected = math.sqrt(s.gauge_noise_v ** 2 + lsb_v ** 2 / 12.0) / s.gauge_gain_v_per_n_m
    for result in runs.values():
        noise = result.measured.root_moment_n_m - result.root_moment_n_m
        assert abs(noise.mean()) < 5.0 * expected / math.sqrt(noise.size)
        assert noise.std() == pytest.approx(expected, rel=0.03)


def test_summary_keys(runs):
    for name, result in runs.items():
        summary = result.summary()
        assert json.loads(json.dumps(summary)) == summary  # printed as JSON by the CLI
        assert SUMMARY_KEYS <= set(summary), SUMMARY_KEYS - set(summary)
        assert summary['controller'] == name
        assert summary['switch_times_s'] == list(result.status.switch_times_s)
        assert summary['omega_1_true_rad_s'] == pytest.approx(
            free_hub_frequencies(CFG.plant, 1)[0], rel=1e-6)
    adl = runs['adl'].summary()
    assert adl['estimator'] == CFG.estimator.name
    assert adl['omega_1_estimate_rad_s'] == runs['adl'].estimate.omega_1_rad_s
    assert adl['t_star_s'] is not None
    bang = runs['bang_bang'].summary()
    assert bang['estimator'] is None and bang['omega_1_estimate_rad_s'] is None
    assert bang['t_star_s'] is None


def test_default_allowable_moment_is_half_the_bang_bang_accelerating_peak():
    moment, half = bang_bang_true_moment()
    peak_accel = np.abs(moment[:half]).max()
    assert CFG.controller.allowable_root_moment_n_m == pytest.approx(0.5 * peak_accel,
                                                                     rel=1e-3)
    # The simulation's metric says the same, with the noise switched off.
    quiet = dataclasses.replace(CFG, sensors=dataclasses.replace(CFG.sensors, gauge_noise_v=0.0))
    result = simulate(quiet, 'bang_bang', seed=0)
    assert result.metrics.max_root_moment_accel_n_m == pytest.approx(peak_accel, rel=1e-12)


def test_default_noise_is_one_percent_of_the_bang_bang_peak():
    moment, _ = bang_bang_true_moment()
    noise_n_m = CFG.sensors.gauge_noise_v / CFG.sensors.gauge_gain_v_per_n_m
    assert noise_n_m == pytest.approx(0.01 * np.abs(moment).max(), rel=1e-2)


def test_bang_bang_residual_is_large_and_adl_reduces_it(runs):
    allowable = CFG.controller.allowable_root_moment_n_m
    bang, adl = runs['bang_bang'].metrics, runs['adl'].metrics
    assert bang.residual_root_moment_n_m > allowable
    assert bang.residual_ratio == pytest.approx(bang.residual_root_moment_n_m / allowable)
    assert adl.residual_root_moment_n_m < bang.residual_root_moment_n_m
    assert adl.max_root_moment_n_m < bang.max_root_moment_n_m


def test_other_plant_reports_its_own_true_frequency():
    truth = CFG.plant.with_changes(1.3)
    result = simulate(CFG, 'bang_bang', plant=truth, seed=0)
    assert result.omega_1_true_rad_s == pytest.approx(free_hub_frequencies(truth, 1)[0],
                                                      rel=1e-6)
    _, moment = replay(result.torque_n_m, truth)
    np.testing.assert_allclose(result.root_moment_n_m, moment, rtol=0, atol=1e-12)
    assert result.plant == truth


def test_unknown_estimator_name_is_refused():
    with pytest.raises(ValueError, match='model-fit'):
        simulate(CFG, 'adl', estimator='model-fit', seed=1)


def test_the_estimator_warm_up_covers_the_windows_of_the_stiffness_band_and_changes_nothing():
    # What makes an estimator's first maneuver in a process slow, besides code run for the
    # first time, is model_fit's grid kernels, cached per window length and grid: after the
    # warm-up, the maneuvers of plants from EI x 0.6 to x 1.4 compute none of their own, and
    # fly exactly as without it.
    from adl_slew.core import estimators
    from adl_slew.core.simulate import warm_up_estimator

    plants = [CFG.plant.with_changes(ei_scale=s) for s in (0.6, 0.8, 1.0, 1.2, 1.4)]
    estimators._GRID_KERNELS.clear()
    cold = [simulate(CFG, 'adl', plant=p, seed=1) for p in plants]
    estimators._GRID_KERNELS.clear()
    assert warm_up_estimator(CFG) > 0.0
    warmed = set(estimators._GRID_KERNELS)
    assert warmed
    for plant, before in zip(plants, cold):
        after = simulate(CFG, 'adl', plant=plant, seed=1)
        np.testing.assert_array_equal(after.torque_n_m, before.torque_n_m)
        np.testing.assert_array_equal(after.root_moment_n_m, before.root_moment_n_m)
    assert set(estimators._GRID_KERNELS) == warmed


def test_a_run_from_an_estimate_due_stops_at_the_next_one():
    """A run of samples that starts where an estimate was due (and applied) stops where the
    next one is due. Taking the due of the sample being commanded as the next one let the
    run pass it: with the hold correction refused (tip 5 g, seed 0) no switch lay between
    the hold's estimate (sample 332) and the last refinement's (617), and the offline run
    never applied the latter, which the node graph does."""
    from adl_slew.core.maneuver import ManeuverSession

    cfg = load_config()
    session = ManeuverSession(cfg, 'bang_bang')
    session._due = {317: 332, 517: 617}
    session.k_commanded = 332
    _, n = session.command_run(400)
    assert n <= 617 - 332
    plant = cfg.plant.with_changes(tip_mass_kg=0.005)
    result = simulate(cfg, 'adl', plant=plant, seed=0)
    late = result.refined_estimate
    assert late is not None and late.n_samples == 517


def test_a_maneuver_without_trigger_is_the_same_in_any_chunking():
    # With the allowable moment x 10 the half slew comes before t*; the estimator's own t*
    # detector, which goes on looking, found it later in the deceleration and cut a chunk the
    # controller had consumed, shifting the rest of the offline command (final angle 5.2 deg
    # off, against 0.05 sample by sample).
    cfg = load_config()
    cfg = dataclasses.replace(cfg, controller=dataclasses.replace(
        cfg.controller,
        allowable_root_moment_n_m=10.0 * cfg.controller.allowable_root_moment_n_m))
    chunked = simulate(cfg, 'adl', seed=0)
    single = simulate(cfg, 'adl', seed=0, max_chunk_samples=1)
    assert 'no_trigger' in chunked.status.flags
    np.testing.assert_array_equal(chunked.torque_n_m, single.torque_n_m)
    assert abs(chunked.metrics.final_angle_error_rad) < 0.003
