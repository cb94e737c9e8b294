"""Plants that are not the model: the mismatch options, the free fit and ``model_mismatch``."""
import dataclasses
import math

import numpy as np
import pytest

from adl_slew.core.estimators import (EstimationWindow, FrequencyEstimate, model_fit,
                                      model_mismatch)
from adl_slew.core.frequency_equation import free_hub_frequencies
from adl_slew.core.params import EstimatorParams, PlantParams, load_config
from adl_slew.core.plant import Plant, modal_model
from adl_slew.core.simulate import simulate
from adl_slew.tools.cli import main

CFG = load_config()
TABLE1 = PlantParams()
MODEL = modal_model(TABLE1)
DT_S = 1e-3
T_N_M = 0.15
NOISE_N_M = 5.58e-4


def quasi_static_root_moment(p: PlantParams) -> float:
    """Root moment per unit torque of the beam turning rigidly (independent of the modes)."""
    ell, radius = p.beam_length_m, p.hub_radius_m
    outer = radius + ell
    inertia = (p.hub_inertia_kg_m2 + p.mass_per_length_kg_m * (outer ** 3 - radius ** 3) / 3.0
               + p.tip_mass_kg * outer ** 2 + p.tip_inertia_kg_m2)
    return (p.mass_per_length_kg_m * (radius * ell ** 2 / 2.0 + ell ** 3 / 3.0)
            + p.tip_mass_kg * outer * ell + p.tip_inertia_kg_m2) / inertia


def test_with_changes_defaults_change_nothing():
    base = PlantParams(tip_mass_kg=0.003, tip_inertia_kg_m2=1e-6, damping_ratio=0.01)
    assert base.with_changes() == base


@pytest.mark.parametrize('changes, field, value', [
    ({'hub_inertia_scale': 0.8}, 'hub_inertia_kg_m2', 0.8 * 0.14),
    ({'beam_mass_scale': 1.1}, 'mass_per_length_kg_m', 1.1 * 9.16e-2),
    ({'damping_ratio': 0.02}, 'damping_ratio', 0.02),
    ({'tip_inertia_kg_m2': 2e-6}, 'tip_inertia_kg_m2', 2e-6),
])
def test_with_changes_changes_only_its_field(changes, field, value):
    changed = TABLE1.with_changes(**changes)
    assert getattr(changed, field) == pytest.approx(value, rel=1e-15)
    assert dataclasses.replace(changed, **{field: getattr(TABLE1, field)}) == TABLE1


def test_the_mismatch_fields_are_what_with_changes_changes():
    """``PlantParams.MISMATCH_FIELDS`` (what the bringup gives plant_sim) is exactly what
    :meth:`with_changes` can change."""
    every = TABLE1.with_changes(ei_scale=1.1, tip_mass_kg=0.001, tip_inertia_kg_m2=1e-6,
                                hub_inertia_scale=0.9, beam_mass_scale=1.05, damping_ratio=0.01)
    changed = {f.name for f in dataclasses.fields(PlantParams)
               if getattr(every, f.name) != getattr(TABLE1, f.name)}
    assert changed == set(PlantParams.MISMATCH_FIELDS)


@pytest.mark.parametrize('changes, words', [
    ({}, 'as the model'),
    ({'ei_scale': 1.2}, 'EI x1.200'),
    ({'tip_mass_kg': 0.005, 'tip_inertia_kg_m2': 2e-6, 'damping_ratio': 0.005},
     'tip mass 0.005 kg, tip inertia 2e-06 kg m^2, damping 0.005'),
    ({'hub_inertia_scale': 0.9, 'beam_mass_scale': 1.1}, 'hub inertia x0.900, beam mass x1.100'),
])
def test_changes_from_the_model_undo_with_changes(changes, words):
    """What a recording tells of its plant: the keywords that made it from the model."""
    plant = TABLE1.with_changes(**changes)
    back = plant.changes_from(TABLE1)
    for name, value in changes.items():
        assert back[name] == pytest.approx(value, rel=1e-14)
    again = TABLE1.with_changes(**back)
    for field in dataclasses.fields(PlantParams):
        assert getattr(again, field.name) == pytest.approx(getattr(plant, field.name),
                                                           rel=1e-14)
    assert plant.describe_changes(TABLE1) == words


@pytest.mark.parametrize('changes, name', [
    ({'hub_inertia_scale': 0.0}, 'plant_hub_inertia_scale'),
    ({'beam_mass_scale': -1.0}, 'plant_beam_mass_scale'),
    ({'hub_inertia_scale': math.nan}, 'plant_hub_inertia_scale'),
    ({'damping_ratio': 0.6}, r'plant\.damping_ratio'),
    ({'tip_inertia_kg_m2': -1e-6}, r'plant\.tip_inertia_kg_m2'),
])
def test_with_changes_refuses_values_by_name_with_the_range(changes, name):
    with pytest.raises(ValueError, match=name + '.*allowed range'):
        TABLE1.with_changes(**changes)


@pytest.mark.parametrize('changes', [
    {'hub_inertia_scale': 0.8}, {'hub_inertia_scale': 1.2}, {'beam_mass_scale': 0.9},
    {'beam_mass_scale': 1.1}, {'tip_mass_kg': 0.005, 'tip_inertia_kg_m2': 5e-6},
    {'tip_inertia_kg_m2': 2e-5},
])
def test_mismatched_plants_match_the_exact_frequency_equation(changes):
    plant = dataclasses.replace(TABLE1.with_changes(**changes), n_modes=12)
    model = modal_model(plant)
    np.testing.assert_allclose(model.flexible_omega_rad_s[:3], free_hub_frequencies(plant, 3),
                               rtol=1e-3)
    # The static gain is the inertial load of the rigidly turning beam and tip body.
    assert model.static_moment_gain_n_m_per_n_m.sum() == pytest.approx(
        quasi_static_root_moment(plant), rel=1e-3)


def test_tip_inertia_lowers_the_frequencies_as_the_boundary_condition_says():
    # EI X''(l) = J_t w^2 X'(l): a rotary inertia at the tip can only lower each frequency.
    with_inertia = free_hub_frequencies(TABLE1.with_changes(tip_mass_kg=0.005,
                                                            tip_inertia_kg_m2=2e-5), 3)
    without = free_hub_frequencies(TABLE1.with_changes(tip_mass_kg=0.005), 3)
    assert np.all(with_inertia < without)


def test_beam_mass_scales_every_frequency_of_the_clamped_beam_exactly():
    # omega = (b l)^2 sqrt(EI / rho) / l^2 with b l fixed by the boundary conditions.
    scaled = modal_model(TABLE1.with_changes(beam_mass_scale=1.1)).clamped_omega_rad_s
    np.testing.assert_allclose(scaled, MODEL.clamped_omega_rad_s / math.sqrt(1.1), rtol=1e-12)


@pytest.mark.parametrize('zeta', [0.005, 0.02])
def test_damped_plant_is_the_analytic_damped_step_response_in_any_chunking(zeta):
    plant_params = TABLE1.with_changes(damping_ratio=zeta)
    n = 3000
    t = np.arange(n) * DT_S
    w = MODEL.flexible_omega_rad_s
    wd = w * math.sqrt(1.0 - zeta ** 2)
    step = 1.0 - np.exp(-zeta * w * t[:, None]) * (np.cos(wd * t[:, None]) + zeta
                                                   / math.sqrt(1.0 - zeta ** 2)
                                                   * np.sin(wd * t[:, None]))
    truth = T_N_M * step @ MODEL.static_moment_gain_n_m_per_n_m
    whole = Plant(plant_params, DT_S).advance(T_N_M, n).root_moment_n_m
    np.testing.assert_allclose(whole, truth, rtol=0.0, atol=1e-12)
    chunked = Plant(plant_params, DT_S)
    parts = np.concatenate([chunked.advance(T_N_M, m).root_moment_n_m
                            for m in (1, 7, 400, 1592, 1000)])
    np.testing.assert_allclose(parts, truth, rtol=0.0, atol=1e-12)


def test_simulate_cli_takes_the_plant_options(capsys):
    assert main(['simulate', '--controller', 'bang_bang', '--json', '--plant-tip-mass-kg',
                 '0.005', '--plant-hub-inertia-scale', '0.9']) == 0
    assert '"plant_tip_mass_kg": 0.005' in capsys.readouterr().out
    assert main(['simulate', '--plant-beam-mass-scale', '0']) == 2
    err = capsys.readouterr().err
    assert 'plant_beam_mass_scale = 0.0' in err and 'allowed range' in err


def refinement_window(plant: PlantParams, seed: int, n: int = 400) -> EstimationWindow:
    """Full torque from rest, then coasting: the kind of window a refinement sees."""
    torque = np.concatenate([np.full(110, T_N_M), np.zeros(n - 110)])
    sim = Plant(plant, DT_S)
    moment = np.concatenate([sim.advance(u, 1).root_moment_n_m for u in torque])
    moment = moment + NOISE_N_M * np.random.default_rng(seed).standard_normal(n)
    return EstimationWindow(torque, moment, DT_S, NOISE_N_M)


@pytest.mark.parametrize('seed', range(4))
def test_free_fit_identifies_a_tip_mass_plant_within_its_noise(seed):
    plant = TABLE1.with_changes(tip_mass_kg=0.005)
    truth = modal_model(plant)
    result = model_fit(refinement_window(plant, seed), MODEL, EstimatorParams(
        free_fit_min_samples=180))
    d = result.diagnostics
    assert d['model_mismatch'] and model_mismatch(result, MODEL)
    omega = truth.flexible_omega_rad_s
    assert abs(result.omega_1_rad_s - omega[0]) < 4.0 * d['omega_1_std_rad_s']
    gain = truth.static_moment_gain_n_m_per_n_m.sum() / MODEL.static_moment_gain_n_m_per_n_m.sum()
    assert abs(d['gain_ratio'] - gain) < 4.0 * d['gain_std_ratio']
    assert abs(result.omega_2_rad_s / result.omega_1_rad_s - omega[1] / omega[0]) < \
        4.0 * d['omega_2_ratio_std']
    # The model-bound fit, for comparison, is many of its own deviations off.
    bound = model_fit(refinement_window(plant, seed), MODEL, EstimatorParams())
    assert abs(bound.omega_1_rad_s - omega[0]) > 4.0 * d['omega_1_std_rad_s']


@pytest.mark.parametrize('seed', range(4))
def test_free_fit_on_the_model_plant_keeps_the_model_bound_estimate(seed):
    window = refinement_window(TABLE1, seed)
    free = model_fit(window, MODEL, EstimatorParams(free_fit_min_samples=180))
    bound = model_fit(window, MODEL, EstimatorParams())
    assert not free.diagnostics['model_mismatch'] and not model_mismatch(free, MODEL)
    assert free.diagnostics['chi2_drop'] < 30.0
    assert (free.omega_1_rad_s, free.omega_2_rad_s, free.static_gain_n_m_per_n_m) == (
        bound.omega_1_rad_s, bound.omega_2_rad_s, bound.static_gain_n_m_per_n_m)


def test_short_windows_are_not_free_fitted():
    window = refinement_window(TABLE1.with_changes(tip_mass_kg=0.005), 0, n=150)
    result = model_fit(window, MODEL, EstimatorParams(free_fit_min_samples=180))
    assert 'chi2_drop' not in result.diagnostics and not model_mismatch(result, MODEL)


def test_model_mismatch_reads_the_ratio_of_an_estimate():
    ratio = float(MODEL.flexible_omega_rad_s[1] / MODEL.flexible_omega_rad_s[0])
    same = FrequencyEstimate('model_fit', 7.0, 7.0 * ratio, 0.12, 500)
    other = FrequencyEstimate('model_fit', 7.0, 7.0 * ratio * 1.01, 0.12, 500)
    assert not model_mismatch(same, MODEL) and model_mismatch(other, MODEL)


@pytest.mark.parametrize('changes, flagged', [
    ({}, False), ({'ei_scale': 1.3}, False), ({'tip_mass_kg': 0.005}, True),
    ({'hub_inertia_scale': 0.8}, True),
])
def test_adl_flags_model_mismatch_on_mismatched_plants_only(changes, flagged):
    plant = CFG.plant.with_changes(**changes)
    for seed in range(3):
        result = simulate(CFG, 'adl', plant=plant, seed=seed)
        assert ('model_mismatch' in result.status.flags) == flagged, (changes, seed)
        assert result.status.finished


def test_paper_variant_never_free_fits():
    from adl_slew.tools.runs import paper_variant

    paper = paper_variant(CFG)
    assert not paper.controller.adl_mid_coast_correction
    result = simulate(paper, 'adl', 'etfe', plant=CFG.plant.with_changes(tip_mass_kg=0.005))
    assert 'model_mismatch' not in result.status.flags
    assert result.refined_estimate is None


def drive_adl(cfg, plant_params, hooks) -> np.ndarray:
    """The ADL controller on a noise-free plant, sample by sample; the torque sequence."""
    from adl_slew.core.controllers import AdlController
    from adl_slew.core.sensors import Measurement

    ctrl = AdlController(cfg, MODEL)
    plant = Plant(plant_params, DT_S)
    torques = []
    for k in range(20000):
        if k in hooks:
            hooks[k](ctrl)
        if ctrl.finished:
            break
        torque, _ = ctrl.command_run(1)
        out = plant.advance(torque, 1)
        ctrl.observe(Measurement(gauge_v=out.root_moment_n_m, root_moment_n_m=out.root_moment_n_m,
                                 hub_angle_rad=out.hub_angle_rad,
                                 hub_rate_rad_s=out.hub_rate_rad_s))
        torques.append(torque)
    assert ctrl.finished
    return np.array(torques)


def first_mode_residual_ratio(torque: np.ndarray, omega: float, model) -> float:
    steps = np.diff(np.concatenate([[0.0], torque, [0.0]]))
    phasor = np.exp(-1j * omega * np.arange(steps.size) * DT_S) @ steps
    return float(abs(phasor) * model.static_moment_gain_n_m_per_n_m[0]
                 / CFG.controller.allowable_root_moment_n_m)


@pytest.mark.parametrize('error', [0.97, 1.03])
def test_mid_coast_cancels_the_first_mode_left_by_an_early_omega_error(error):
    # The first half is designed on an omega_1 3 % off (as the t* estimate and the first
    # refinement may be); the late refinement brings the truth before t4.
    omega = float(MODEL.flexible_omega_rad_s[0])
    gain = float(MODEL.static_moment_gain_n_m_per_n_m.sum())
    level = CFG.controller.trigger_fraction * CFG.controller.allowable_root_moment_n_m
    k_star = int(np.flatnonzero(Plant(TABLE1, DT_S).advance(T_N_M, 1000).root_moment_n_m
                                >= level)[0])

    def hooks():
        return {k_star + 1: lambda c: c.apply_estimate(FrequencyEstimate(
                    'model_fit', error * omega, error * omega * 5.88, gain, 100)),
                k_star + 450: lambda c: c.apply_estimate(FrequencyEstimate(
                    'model_fit', omega, omega * 5.88, gain, 560))}

    residual = {}
    for on in (False, True):
        # The hold correction off: it would cancel the mode before t4 as well.
        cfg = dataclasses.replace(CFG, controller=dataclasses.replace(
            CFG.controller, adl_mid_coast_correction=on, adl_hold_correction=False))
        torque = drive_adl(cfg, TABLE1, hooks())
        assert torque.sum() == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_array_equal(torque[::-1], -torque)  # still antisymmetric
        residual[on] = first_mode_residual_ratio(torque, omega, MODEL)
    assert residual[False] > 0.02
    assert residual[True] < 0.005


def assert_antisymmetric_within_the_torque_range(r) -> None:
    """The command of run ``r`` is exactly antisymmetric with an exactly zero sum, and the
    torque stays within [0, T_max] through the (corrected) hold."""
    assert math.fsum(r.torque_n_m) == 0.0 and r.torque_n_m[-1] == 0.0
    end = int(round(r.status.end_time_s / CFG.maneuver.dt_s))
    np.testing.assert_array_equal(r.torque_n_m[:end][::-1], -r.torque_n_m[:end])
    k3, k4 = (int(round(t / CFG.maneuver.dt_s)) for t in r.status.switch_times_s[2:4])
    hold = r.torque_n_m[k3:k4]
    assert hold.min() >= 0.0 and hold.max() <= CFG.plant.max_torque_n_m


@pytest.mark.parametrize('changes', [{'tip_mass_kg': 0.002}, {'hub_inertia_scale': 0.9}])
def test_the_hold_correction_holds_the_limit_where_the_gain_is_not_the_models(changes):
    """A 2 g tip mass (gain +6 %) or a hub 10 % lighter (+9 %): the hold designed on the
    model's gain exceeds the allowable moment (seeds 0-2: 1.03-1.07x, 1.07-1.12x); corrected
    for the gain identified in the hold it stays within it, and the command is still exactly
    antisymmetric with zero net impulse. (The residual is not within 5 % on every such
    plant: hub x0.9 reaches 6.5 % at seed 2.)"""
    plant = CFG.plant.with_changes(**changes)
    off = dataclasses.replace(CFG, controller=dataclasses.replace(
        CFG.controller, adl_hold_correction=False))
    for seed in range(3):
        r = simulate(CFG, 'adl', plant=plant, seed=seed)
        assert 'hold_corrected' in r.status.flags
        assert r.metrics.max_root_moment_ratio < 1.0
        assert r.metrics.residual_ratio < 0.07
        assert_antisymmetric_within_the_torque_range(r)
        before = simulate(off, 'adl', plant=plant, seed=seed)
        assert 'hold_corrected' not in before.status.flags
        assert before.metrics.max_root_moment_ratio > 1.02


def test_the_deceleration_mirrors_the_acceleration_up_to_the_residual_vibration():
    """Why the deceleration hold's crest can exceed the acceleration hold's (README, "Plants
    that are not the model"): an undamped mode is time-reversible, so under a command
    antisymmetric about its centre (u(T - t) = -u(t), T its end) x(t) + x(T - t) solves the
    free equation, from the state the command leaves at T: the deceleration is the
    acceleration's mirror image plus the residual vibration run backwards, and its crest can
    exceed the acceleration's by at most the residual's amplitude. Checked on hub x 0.9,
    seed 10 (accel crest 1.002x, decel 1.015x, the residual's moment amplitude 0.023x): the
    command exactly antisymmetric on the sample grid, the identity per mode to rounding, the
    plant replayed segment by segment equal to the simulated moment."""
    plant = CFG.plant.with_changes(hub_inertia_scale=0.9)
    dt = CFG.maneuver.dt_s
    r = simulate(CFG, 'adl', plant=plant, seed=10)
    u = r.torque_n_m
    end = int(np.flatnonzero(u)[-1]) + 1
    np.testing.assert_array_equal(u[:end][::-1], -u[:end])
    sim = Plant(plant, dt)
    states = [sim.state.copy()]
    bounds = [0, *(np.flatnonzero(np.diff(u[:end])) + 1), end]
    for a, b in zip(bounds[:-1], bounds[1:]):
        segment = sim.trajectory(u[a], b - a)
        states.extend(np.moveaxis(segment[:, 1:], 1, 0))
        sim.state = segment[:, -1].copy()
    x = np.array(states)[:, :, 1:]  # (sample 0..end, displacement/velocity, flexible mode)
    model = modal_model(plant)
    omega = model.omega_rad_s[1:]
    t = np.arange(end + 1)[:, None] * dt
    x_end, v_end = x[end, 0], x[end, 1]
    free = x_end * np.cos(omega * t) - v_end / omega * np.sin(omega * t)
    scale = np.max(np.abs(x[:, 0]), axis=0)
    assert np.all(np.abs(x[:, 0] + x[::-1, 0] - free) <= 1e-9 * scale)
    gain = model.moment_gain[1:]
    moment = x[:, 0] @ gain
    np.testing.assert_allclose(moment[:end], r.root_moment_n_m[:end], rtol=0, atol=1e-15)
    allow = CFG.controller.allowable_root_moment_n_m
    half = end // 2
    accel, decel = (float(np.max(np.abs(part))) / allow
                    for part in (moment[:half + 1], moment[half:]))
    residual = float(np.sum(np.abs(gain) * np.hypot(x_end, v_end / omega))) / allow
    assert accel < 1.005 < 1.01 < decel <= accel + residual < accel + 0.03


def _mode_phasor_of(torque: np.ndarray, omega: float) -> float:
    """|sum of the torque steps exp(-i omega t)| in units of T_max: the vibration the command
    leaves in a mode of frequency omega once it is over (0: cancelled)."""
    steps = np.diff(np.concatenate([[0.0], torque])) / CFG.plant.max_torque_n_m
    t = np.arange(steps.size) * CFG.maneuver.dt_s
    return abs(np.sum(steps * np.exp(-1j * omega * t)))


@pytest.mark.parametrize('changes', [{}, {'hub_inertia_scale': 1.2}])
def test_the_hold_mode2_pulse_cancels_the_second_mode_the_first_coast_left(changes):
    """The first-coast pulse cancels mode 2 at the omega_2 of the t* estimate, 2-3 % off on
    the model and 7-12 % low on a hub x 1.2 (its gain is 15 % below the model's); the dip in
    the hold, designed at the omega_2 identified there, cancels what it left, and the hold
    corrections' own mode-2 splits are spaced for that omega_2 too. Measured on seeds 0-1:
    the command's mode-2 phasor at the plant's own omega_2 0.19-0.21 -> 0.002-0.011 on the
    model, 1.18-1.90 -> 0.38-0.88 on hub x 1.2 (0.72-1.13 with the splits left at the t*
    estimate's spacing), the residual lower in every run. The command stays exactly
    antisymmetric, with zero net impulse, the hold within [0, T]."""
    plant = CFG.plant.with_changes(**changes)
    omega_2 = float(modal_model(plant).flexible_omega_rad_s[1])
    off = dataclasses.replace(CFG, controller=dataclasses.replace(
        CFG.controller, adl_hold_mode2_pulse=False))
    assert CFG.controller.adl_hold_mode2_pulse  # on in table1.yaml
    for seed in range(2):
        r = simulate(CFG, 'adl', plant=plant, seed=seed)
        before = simulate(off, 'adl', plant=plant, seed=seed)
        assert 'hold_mode2_pulse' in r.status.flags
        assert 'hold_mode2_pulse' not in before.status.flags
        assert_antisymmetric_within_the_torque_range(r)
        now, was = _mode_phasor_of(r.torque_n_m, omega_2), _mode_phasor_of(
            before.torque_n_m, omega_2)
        assert now < (0.1 if not changes else 0.5) * was
        assert r.metrics.residual_ratio < before.metrics.residual_ratio
        assert r.metrics.max_root_moment_ratio < 1.0


def test_without_an_estimate_in_the_hold_the_first_hold_is_not_lowered():
    """The first hold is lowered only when the hold's own estimate will come to correct it
    (the last refinement, at t* + 0.45 s, may still correct it later)."""
    no_window = dataclasses.replace(CFG, estimator=dataclasses.replace(
        CFG.estimator, refine_hold_delay_s=0.0))
    plain = dataclasses.replace(CFG, controller=dataclasses.replace(
        CFG.controller, adl_hold_correction=False))
    on = simulate(CFG, 'adl', seed=0)
    a = simulate(no_window, 'adl', seed=0)
    b = simulate(plain, 'adl', seed=0)
    k = int(round((a.status.t_star_s + 0.45) / CFG.maneuver.dt_s))
    np.testing.assert_array_equal(a.torque_n_m[:k], b.torque_n_m[:k])
    assert np.any(on.torque_n_m[:k] != b.torque_n_m[:k])


def test_the_fallback_cancels_the_first_coasts_mode_2_in_the_hold():
    """With no estimate at all (the estimator dead), the fallback's first coast has no
    mode-2 pulse (at its deadline t2 can only come later, which raises A3 above its
    target): the command left a mode-2 phasor of 1.55 and 7.95 % of residual on the model
    (seeds 0-2). The hold's dip at the model's omega_2 cancels it: the same in any
    chunking, exactly antisymmetric, the residual within 5 % (not flagged)."""
    from unittest import mock

    from adl_slew.core.maneuver import ManeuverSession

    apply = ManeuverSession.apply
    omega_2 = float(MODEL.flexible_omega_rad_s[1])
    off = dataclasses.replace(CFG, controller=dataclasses.replace(
        CFG.controller, adl_hold_mode2_pulse=False))
    with mock.patch.object(ManeuverSession, 'apply', lambda self, e: apply(self, None)):
        runs = [simulate(CFG, 'adl', seed=1, max_chunk_samples=n) for n in (400, 37, 1)]
        before = simulate(off, 'adl', seed=1)
    r = runs[0]
    for other in runs[1:]:
        np.testing.assert_array_equal(other.torque_n_m, r.torque_n_m)
        assert other.status.flags == r.status.flags
    assert {'fallback_model', 'estimator_failed', 'fallback_hold',
            'hold_mode2_pulse'} <= set(r.status.flags)
    assert 'fallback_hold' not in before.status.flags
    assert_antisymmetric_within_the_torque_range(r)
    assert _mode_phasor_of(before.torque_n_m, omega_2) > 1.0
    assert _mode_phasor_of(r.torque_n_m, omega_2) < 0.1
    assert before.metrics.residual_ratio > 0.07 and 'residual_exceeded' in before.status.flags
    assert r.metrics.residual_ratio < 0.05 and 'residual_exceeded' not in r.status.flags
    assert r.metrics.max_root_moment_ratio < 1.0
