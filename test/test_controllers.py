"""Command generators: rigid-body truths, DL levels, and the ADL state machine on synthetic
measurements (no ROS needed)."""
import dataclasses
import math

import numpy as np
import pytest

from adl_slew.core.controllers import (AdlController, SampledCommand, TStarDetector,
                                       bang_bang_torque, dl_torque, make_controller)
from adl_slew.core.estimators import FrequencyEstimate
from adl_slew.core.frequency_equation import free_hub_frequencies
from adl_slew.core.params import load_config
from adl_slew.core.plant import Plant, modal_model
from adl_slew.core.sensors import Measurement
from adl_slew.core.simulate import simulate

#: The sample-synchronous timing these tests were written for (no plan lead, estimates at
#: once, t* at 35 %); the plan lead's own behaviour is tested in test_plan.py. The hold
#: correction (which needs an estimate inside the hold, which these tests do not give) is
#: off: it is tested in test_mismatch.py.
CFG = load_config()
CFG = dataclasses.replace(CFG, controller=dataclasses.replace(
    CFG.controller, plan_lead_s=0.0, estimate_latency_s=0.0, trigger_fraction=0.35,
    adl_hold_correction=False))
MODEL = modal_model(CFG.plant)
DT_S = CFG.maneuver.dt_s
T_MAX = CFG.plant.max_torque_n_m
THETA_F = math.pi / 3.0  # 60 deg, typed in
OMEGA_1 = float(MODEL.flexible_omega_rad_s[0])
# Static root moment per unit torque of the rigidly accelerating beam (Table 1, no tip mass):
# rho (L l^2 / 2 + l^3 / 3) / J_total, J_total = I_r + rho ((L + l)^3 - L^3) / 3.
_L, _ELL, _RHO = 0.0338, 0.845, 9.16e-2
J_TOTAL = 0.14 + _RHO * ((_L + _ELL) ** 3 - _L ** 3) / 3.0
STATIC_GAIN = _RHO * (_L * _ELL ** 2 / 2.0 + _ELL ** 3 / 3.0) / J_TOTAL


def with_controller(cfg=CFG, **changes):
    return dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, **changes))


def rigid_final(torque: np.ndarray, inertia: float = J_TOTAL) -> tuple[float, float]:
    """Rigid angle and rate at the end of a zero-order-held torque sequence from rest."""
    n = torque.size
    k = np.arange(n)
    angle = DT_S ** 2 / inertia * np.sum(torque * (n - k - 0.5))
    rate = DT_S / inertia * np.sum(torque)
    return angle, rate


def runs(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Levels and start samples of the constant runs of a sequence."""
    starts = np.flatnonzero(np.concatenate([[True], values[1:] != values[:-1]]))
    return values[starts], starts


def measurement(out, moment=None) -> Measurement:
    m = out.root_moment_n_m if moment is None else moment
    return Measurement(gauge_v=m * CFG.sensors.gauge_gain_v_per_n_m, root_moment_n_m=m,
                       hub_angle_rad=out.hub_angle_rad, hub_rate_rad_s=out.hub_rate_rad_s)


def drive(ctrl, plant=None, hooks=None, moment=None, max_samples=10000) -> np.ndarray:
    """Run a controller sample by sample on a noise-free plant; return the torque sequence.

    ``hooks[k](ctrl)`` runs before sample k is commanded; ``moment(k, true_moment)`` replaces
    the measured moment.
    """
    plant = Plant(CFG.plant, DT_S) if plant is None else plant
    hooks = hooks or {}
    torques = []
    for k in range(max_samples):
        if k in hooks:
            hooks[k](ctrl)
        if ctrl.finished:
            break
        torque, n = ctrl.command_run(1)
        assert n == 1
        out = plant.advance(torque, 1)
        measured = None if moment is None else np.array([moment(k, out.root_moment_n_m[0])])
        assert ctrl.observe(measurement(out, measured)) == 1
        torques.append(torque)
    assert ctrl.finished, 'controller did not finish'
    return np.array(torques)


def estimate(omega: float, gain=None) -> FrequencyEstimate:
    return FrequencyEstimate(estimator='test', omega_1_rad_s=omega,
                             omega_2_rad_s=omega * 5.88, static_gain_n_m_per_n_m=gain,
                             n_samples=100)


def t_star_sample() -> int:
    """First sample whose true moment reaches the trigger under full torque (independent)."""
    level = CFG.controller.trigger_fraction * CFG.controller.allowable_root_moment_n_m
    out = Plant(CFG.plant, DT_S).advance(T_MAX, 1000)
    return int(np.flatnonzero(np.abs(out.root_moment_n_m) >= level)[0])


# ----------------------------------------------------------------------------- bang-bang
@pytest.mark.parametrize('slew_deg', [10.0, 60.0, 137.0])
def test_bang_bang_is_exact_rigid_slew_within_the_limit(slew_deg):
    cfg = dataclasses.replace(CFG, maneuver=dataclasses.replace(CFG.maneuver,
                                                                slew_angle_deg=slew_deg))
    torque = bang_bang_torque(cfg, MODEL)
    assert np.abs(torque).max() <= T_MAX
    assert torque.sum() == pytest.approx(0.0, abs=1e-15 * torque.size)
    angle, rate = rigid_final(torque)
    assert angle == pytest.approx(math.radians(slew_deg), rel=1e-12)
    assert rate == pytest.approx(0.0, abs=1e-15)
    # Time optimal on the grid: N = ceil(sqrt(theta J / T) / dt) samples per half.
    n = math.ceil(math.sqrt(math.radians(slew_deg) * J_TOTAL / T_MAX) / DT_S)
    assert torque.size == 2 * n
    assert np.all(torque[:n] == torque[0]) and np.all(torque[n:] == -torque[0])


@pytest.mark.parametrize('name', ['zv', 'zvd', 'ei'])
def test_shaped_commands_keep_the_rigid_slew(name):
    torque = make_controller(name, CFG, MODEL).torque_n_m
    bang = bang_bang_torque(CFG, MODEL)
    assert torque.size > bang.size
    assert np.abs(torque).max() <= T_MAX + 1e-15
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)
    angle, rate = rigid_final(torque)
    assert angle == pytest.approx(THETA_F, rel=1e-10)
    assert rate == pytest.approx(0.0, abs=1e-12)


# ----------------------------------------------------------------------------- DL
@pytest.mark.parametrize('dl_ratio', [0.3, 0.45, 0.5])
def test_dl_torque_levels_and_zero_impulse(dl_ratio):
    torque = dl_torque(with_controller(dl_ratio=dl_ratio), MODEL)
    levels, starts = runs(torque)
    k2 = starts[1]
    assert k2 == round(2.0 * math.asin(dl_ratio) / OMEGA_1 / DT_S)  # eq 8a on the grid
    a3 = min(1.0, 2.0 * math.sin(0.5 * OMEGA_1 * k2 * DT_S))  # exact for the grid t2
    assert a3 == pytest.approx(2.0 * dl_ratio, rel=0.01)  # eq 7, up to grid rounding
    np.testing.assert_allclose(levels / T_MAX, [1.0, 0.0, a3, 0.0, -a3, 0.0, -1.0],
                               rtol=0, atol=1e-12)
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)
    # t5 - t4 is half a first-mode period, t7 - t6 = t3 - t2 and t8 - t7 = t2 (eqs 12-15).
    durations = np.diff(np.append(starts, torque.size))
    assert durations[3] == round(math.pi / OMEGA_1 / DT_S)
    assert durations[5] == durations[1] and durations[6] == durations[0]
    assert durations[4] == durations[2]
    # Eq 14 on the rigid model, to the grid: the rigid slew is within a sample's worth.
    angle, rate = rigid_final(torque)
    assert rate == pytest.approx(0.0, abs=1e-12)
    v_hold = T_MAX / J_TOTAL * (k2 + a3 * (starts[3] - starts[2])) * DT_S
    assert abs(angle - THETA_F) <= 2.0 * v_hold * DT_S


def single_mode_amplitude(levels: np.ndarray, omega: float) -> np.ndarray:
    """Vibration amplitude of x'' + w^2 x = w^2 u (u held per sample) after each sample.

    Exact per sample: (x - u, x'/w) rotates by w dt about the held level u.
    """
    c, s = math.cos(omega * DT_S), math.sin(omega * DT_S)
    x, v = 0.0, 0.0
    amplitude = np.empty(levels.size)
    for k, u in enumerate(levels):
        x, v = u + (x - u) * c + v * s, -(x - u) * s + v * c
        amplitude[k] = math.hypot(x - u, v)
    return amplitude


@pytest.mark.parametrize('dl_ratio', [0.3, 0.45])
def test_dl_torque_cancels_the_first_mode_up_to_grid_rounding(dl_ratio):
    # Rounding a switch of amplitude A3 by at most dt/2 leaves at most A3 w dt / 2; the first
    # half has one such switch (t3, t2 being exact by construction), the (t4, t5) pair one,
    # the mirrored half one.
    torque = dl_torque(with_controller(dl_ratio=dl_ratio), MODEL) / T_MAX
    levels, starts = runs(torque)
    a3 = levels[2]
    amplitude = single_mode_amplitude(np.append(torque, np.zeros(10)), OMEGA_1)
    bound = a3 * OMEGA_1 * DT_S / 2.0
    assert amplitude[starts[3] - 1] <= bound * (1.0 + 1e-9)  # hold phase, before t4
    assert amplitude[-1] <= 3.0 * bound * (1.0 + 1e-9)
    # Bang-bang, for scale, leaves |1 - exp(i w t_s)|^2 = 4 sin(w t_s / 2)^2 ~ 1.7.
    assert single_mode_amplitude(np.append(bang_bang_torque(CFG, MODEL) / T_MAX,
                                           np.zeros(10)), OMEGA_1)[-1] > 100.0 * bound


RIGID_LIKE = dataclasses.replace(CFG, plant=dataclasses.replace(
    CFG.plant, flexural_rigidity_n_m2=CFG.plant.flexural_rigidity_n_m2 * 1e4))


@pytest.mark.parametrize('name', ['bang_bang', 'zv', 'zvd', 'ei', 'dl', 'adl'])
def test_rigid_like_plant_reaches_the_slew_angle(name):
    result = simulate(RIGID_LIKE, name, seed=1)
    assert abs(result.metrics.final_angle_error_rad) < 2e-3
    assert result.status.finished and 'timeout' not in result.status.flags
    if name == 'adl':
        # t* comes at sample 2, too early for an estimation window of >= 8 samples: the
        # estimator fails and the controller must fall back on the model, and say so.
        assert result.status.t_star_s < 8 * DT_S
        assert 'estimator_failed' in result.status.flags
        assert 'fallback_model' in result.status.flags


# ----------------------------------------------------------------------------- helpers
def test_t_star_detector_finds_first_crossing_in_any_chunking():
    rng = np.random.default_rng(4)
    moment = np.abs(rng.normal(size=300)) * 0.5
    moment[173] = -2.0  # |M| counts; the first sample >= 1.0 in magnitude
    first = int(np.flatnonzero(np.abs(moment) >= 1.0)[0])
    for chunk in (1, 7, 64, 300):
        det = TStarDetector(1.0)
        consumed = 0
        while consumed < moment.size:
            used = det.observe(moment[consumed:consumed + chunk])
            consumed += used
            if det.k_star is not None and consumed == det.k_star + 1:
                break
        assert det.k_star == first
        assert consumed == first + 1  # it stops right after the trigger sample


def test_sampled_command_runs_and_status():
    cmd = SampledCommand('x', np.array([1.0, 1.0, 0.0, 0.0, 0.0, -1.0, -1.0]), 0.5)
    assert cmd.command_run(10) == (1.0, 2)
    assert cmd.command_run(1) == (1.0, 1)
    moment = np.zeros(2)
    cmd.observe(Measurement(gauge_v=moment, root_moment_n_m=moment, hub_angle_rad=moment,
                            hub_rate_rad_s=moment))
    assert cmd.command_run(10) == (0.0, 3)
    assert cmd.status().switch_times_s == (0.0, 1.0, 2.5, 3.5)
    assert not cmd.finished
    five = np.zeros(5)
    cmd.observe(Measurement(gauge_v=five, root_moment_n_m=five, hub_angle_rad=five,
                            hub_rate_rad_s=five))
    assert cmd.finished and cmd.command_run(4) == (0.0, 4)
    assert cmd.status().end_time_s == 3.5


def test_make_controller_refuses_unknown_name():
    with pytest.raises(ValueError, match="'pid'"):
        make_controller('pid', CFG, MODEL)


# ----------------------------------------------------------------------------- ADL
def hold_amplitude(torque: np.ndarray, omega: float) -> tuple[float, float, float]:
    """First-mode vibration amplitude at the end of the full-level hold, and after the end.

    Returns (A3, amplitude in the hold, amplitude after the command), in units of T_max.
    """
    levels = torque / T_MAX
    values, starts = runs(levels)
    lengths = np.diff(np.append(starts, levels.size))
    first = int(np.argmax(values != 1.0))  # t2: the first run after the full-torque one
    # The hold is the longest run after t2 (the first-coast pulse is short).
    hold_run = first + int(np.argmax(lengths[first:] * (values[first:] > 0.0)))
    a3 = float(values[hold_run])
    hold = np.arange(starts[hold_run], starts[hold_run] + lengths[hold_run])
    amplitude = single_mode_amplitude(np.append(levels, np.zeros(10)), omega)
    return a3, float(amplitude[hold[-1]]), float(amplitude[-1])


def assert_first_mode_cancelled(torque: np.ndarray, omega: float, rounded_switches: int = 3):
    """Each switch rounded to the grid by <= dt/2 leaves <= A3 w dt / 2 (cf. the DL test)."""
    a3, in_hold, after = hold_amplitude(torque, omega)
    bound = a3 * omega * DT_S / 2.0 * (1.0 + 1e-9)
    assert in_hold <= bound
    assert after <= rounded_switches * bound


def test_adl_with_no_estimate_falls_back_on_the_model():
    ctrl = AdlController(CFG, MODEL)
    torque = drive(ctrl)
    status = ctrl.status()
    assert 'fallback_model' in status.flags
    assert status.omega_1_rad_s == pytest.approx(OMEGA_1, rel=1e-12)
    assert status.t_star_s == pytest.approx(t_star_sample() * DT_S, abs=1e-12)
    # Eq 11 with the model omega gives the DL it used, up to grid rounding of t2.
    # The fallback's hold from the model's static gain (adl_dl_rule: estimator): A3 T g =
    # (1 - margin) x allowable, A3 = 2 DL (the split weight and the grid move it < 3 %).
    ctl = CFG.controller
    gain = float(np.sum(modal_model(CFG.plant).static_moment_gain_n_m_per_n_m))
    assert status.dl_ratio == pytest.approx(
        (1 - ctl.limit_margin_ratio) * ctl.allowable_root_moment_n_m
        / (2 * gain * CFG.plant.max_torque_n_m), rel=0.03)
    assert len(status.switch_times_s) == 8
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)
    assert np.abs(torque).max() <= T_MAX
    assert_first_mode_cancelled(torque, OMEGA_1)


@pytest.mark.parametrize('ratio', [0.95, 1.0])
def test_adl_timely_estimate_is_used(ratio):
    omega = ratio * OMEGA_1
    ctrl = AdlController(CFG, MODEL)
    torque = drive(ctrl, hooks={t_star_sample() + 1: lambda c: c.apply_estimate(
        estimate(omega, STATIC_GAIN))})
    status = ctrl.status()
    assert status.flags == ()
    assert status.omega_1_rad_s == omega
    # adl_dl_rule 'estimator': the hold moment A3 T g is (1 - margin) x the allowable.
    target = (1.0 - CFG.controller.limit_margin_ratio) * CFG.controller.allowable_root_moment_n_m
    assert status.a3_ratio * T_MAX * STATIC_GAIN == pytest.approx(target, rel=0.01)
    t = status.switch_times_s
    assert t[4] - t[3] == pytest.approx(math.pi / omega, abs=0.5 * DT_S + 1e-12)  # eq 15a
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)
    assert_first_mode_cancelled(torque, omega)


def test_adl_rejects_an_implausible_estimate():
    k_star = t_star_sample()
    ctrl = AdlController(CFG, MODEL)
    torque = drive(ctrl, hooks={k_star + 1: lambda c: c.apply_estimate(estimate(100.0))})
    status = ctrl.status()
    assert 'estimate_rejected' in status.flags
    assert status.omega_1_rad_s == pytest.approx(OMEGA_1, rel=1e-12)  # the model instead
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)
    assert_first_mode_cancelled(torque, OMEGA_1)


def test_adl_without_trigger_mirrors_the_acceleration():
    ctrl = AdlController(CFG, MODEL)
    torque = drive(ctrl, moment=lambda k, true: 0.0)
    status = ctrl.status()
    assert 'no_trigger' in status.flags
    assert status.t_star_s is None
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)
    levels, starts = runs(torque)
    np.testing.assert_allclose(levels, [T_MAX, -T_MAX])
    # Switch one sample after the measured hub angle first reaches half the slew.
    angle = Plant(CFG.plant, DT_S).advance(T_MAX, 3000).hub_angle_rad
    k_half = int(np.flatnonzero(angle >= 0.5 * THETA_F)[0])
    assert starts[1] == k_half + 1
    assert torque.size == 2 * starts[1]


def test_adl_without_trigger_predicts_the_half_slew_over_its_plan_lead():
    # With a plan lead L the switch takes effect L samples after its data: decided from the
    # angle predicted L samples ahead, it still falls one sample after the crossing, so the
    # mirrored slew ends at theta_f (deciding on the crossing itself ends 2 rate L dt past:
    # 1.7 deg at Table 1's 15 ms).
    cfg = dataclasses.replace(CFG, controller=dataclasses.replace(CFG.controller,
                                                                  plan_lead_s=0.015))
    ctrl = AdlController(cfg, MODEL)
    torque = drive(ctrl, moment=lambda k, true: 0.0)
    assert 'no_trigger' in ctrl.status().flags
    levels, starts = runs(torque)
    np.testing.assert_allclose(levels, [T_MAX, -T_MAX])
    out = Plant(CFG.plant, DT_S).advance(T_MAX, 3000)
    k_half = int(np.flatnonzero(out.hub_angle_rad >= 0.5 * THETA_F)[0])
    assert abs(starts[1] - (k_half + 1)) <= 1
    plant = Plant(CFG.plant, DT_S)
    for level, n in zip(*_run_lengths(torque)):
        plant.advance(level, n)
    final = plant.advance(0.0, 2000).hub_angle_rad.mean()
    assert final == pytest.approx(THETA_F, abs=0.003)


def _run_lengths(torque):
    levels, starts = runs(torque)
    return levels, np.diff(np.append(starts, torque.size))
    final, _ = rigid_final(torque)
    assert final == pytest.approx(THETA_F, rel=0.01)


def fallback_run():
    """The no-estimate run: its switch samples and the fallback deadline."""
    ctrl = AdlController(CFG, MODEL)
    drive(ctrl)
    return [round(t / DT_S) for t in ctrl.status().switch_times_s], ctrl.k2_deadline


def test_adl_estimate_after_the_fallback_deadline_re_times_t3():
    # t2 has happened on the model's omega; t3 is still ahead, so the late estimate re-times
    # the hold for its omega: the first mode at that omega must then be static in the hold.
    switches, deadline = fallback_run()
    assert switches[1] == deadline  # the fallback switched at its deadline
    omega = 0.9 * OMEGA_1
    ctrl = AdlController(CFG, MODEL)
    torque = drive(ctrl, hooks={deadline + 20: lambda c: c.apply_estimate(
        estimate(omega, STATIC_GAIN))})
    status = ctrl.status()
    assert 'fallback_model' in status.flags
    assert 'estimate_after_commit' in status.flags
    assert 'a3_capped' not in status.flags
    assert round(status.switch_times_s[1] / DT_S) == deadline
    assert status.omega_1_rad_s == omega
    t = status.switch_times_s
    assert t[4] - t[3] == pytest.approx(math.pi / omega, abs=0.5 * DT_S + 1e-12)
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)
    assert_first_mode_cancelled(torque, omega)


def test_adl_refinement_that_needs_a3_above_one_is_flagged():
    _, deadline = fallback_run()
    omega = 1.3 * OMEGA_1
    assert 2.0 * math.sin(0.5 * omega * deadline * DT_S) > 1.0  # more than the motor has
    ctrl = AdlController(CFG, MODEL)
    torque = drive(ctrl, hooks={deadline + 20: lambda c: c.apply_estimate(
        estimate(omega, STATIC_GAIN))})
    status = ctrl.status()
    assert status.omega_1_rad_s == omega and status.a3_ratio == 1.0
    assert 'a3_capped' in status.flags
    assert np.abs(torque).max() <= T_MAX
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)


def test_adl_estimate_after_t3_only_changes_the_second_half():
    switches, _ = fallback_run()
    omega = 0.9 * OMEGA_1
    ctrl = AdlController(CFG, MODEL)
    torque = drive(ctrl, hooks={switches[2] + 60: lambda c: c.apply_estimate(
        estimate(omega, STATIC_GAIN))})
    status = ctrl.status()
    assert 'fallback_model' in status.flags and 'estimate_after_commit' in status.flags
    got = [round(t / DT_S) for t in status.switch_times_s]
    assert got[:3] == switches[:3]  # t2, t3 as the fallback had them
    assert status.omega_1_rad_s == pytest.approx(OMEGA_1, rel=1e-12)
    assert got[4] - got[3] == round(math.pi / omega / DT_S)  # eq 15a with the estimate
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)


def test_adl_estimate_after_its_own_t2_switches_at_once():
    # A stiffer estimate wants t2 earlier than the model's deadline; arriving between the two
    # it is late: t2 is the current sample, A3 exceeds 1 and is capped.
    k_star = t_star_sample()
    omega = 1.3 * OMEGA_1
    k_apply = k_star + 6
    gain_dl = 0.5 * CFG.controller.allowable_root_moment_n_m / (STATIC_GAIN * T_MAX)
    assert math.acos(1.0 - 2.0 * gain_dl ** 2) / omega / DT_S < k_apply  # its own t2 passed
    ctrl = AdlController(CFG, MODEL)
    torque = drive(ctrl, hooks={k_apply: lambda c: c.apply_estimate(
        estimate(omega, STATIC_GAIN))})
    status = ctrl.status()
    assert k_apply < ctrl.k2_deadline
    assert 'estimate_late' in status.flags and 'a3_capped' in status.flags
    assert 'fallback_model' not in status.flags
    assert status.switch_times_s[1] == pytest.approx(k_apply * DT_S, abs=1e-12)
    assert status.a3_ratio == 1.0
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('rule, gain', [('eq11', STATIC_GAIN), ('estimator', None),
                                        ('estimator', STATIC_GAIN)])
def test_adl_estimate_before_t_star_is_ignored(rule, gain):
    # Before this maneuver's t* an estimate can only be stale (e.g. a latched one).
    ctrl = AdlController(with_controller(adl_dl_rule=rule), MODEL)
    torque = drive(ctrl, hooks={50: lambda c: c.apply_estimate(estimate(0.8 * OMEGA_1, gain))})
    status = ctrl.status()
    assert 'estimate_early_ignored' in status.flags and 'fallback_model' in status.flags
    assert status.omega_1_rad_s == pytest.approx(OMEGA_1, rel=1e-12)
    assert status.finished
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('ei_scale', [0.7, 1.0, 1.3, 1.8])
def test_adl_with_a_perfect_estimate_limits_the_moment_and_the_residual(ei_scale):
    # The plant differs from the model; the estimate is the truth: the exact frequency
    # equation's omega_1 and the static gain (independent of EI).
    truth = CFG.plant.with_changes(ei_scale)
    omega = float(free_hub_frequencies(truth, 1)[0])
    allowable = CFG.controller.allowable_root_moment_n_m
    level = CFG.controller.trigger_fraction * allowable
    k_star = int(np.flatnonzero(Plant(truth, DT_S).advance(T_MAX, 1000).root_moment_n_m
                                >= level)[0])
    plant = Plant(truth, DT_S)
    moments = []

    def moment(k, true_moment):
        moments.append(true_moment)
        return true_moment

    ctrl = AdlController(CFG, MODEL)
    drive(ctrl, plant=plant, moment=moment,
          hooks={k_star + 1: lambda c: c.apply_estimate(estimate(omega, STATIC_GAIN))})
    assert ctrl.status().flags == ()
    assert ctrl.status().t_star_s == pytest.approx(k_star * DT_S, abs=1e-12)
    residual = plant.advance(0.0, 3000)
    assert np.abs(moments).max() <= allowable
    # Bang-bang leaves about 1.7 x the allowable moment here.
    assert np.abs(residual.root_moment_n_m).max() < 0.15 * allowable
    assert abs(residual.hub_angle_rad.mean() - THETA_F) < 2e-3


def modal_residual_ratio(torque: np.ndarray, model) -> np.ndarray:
    """Residual amplitude of each flexible mode after a torque sequence, / the allowable.

    A step a at sample k leaves mu_r a exp(-i omega_r k dt) (zero-order hold, undamped).
    """
    steps = np.diff(np.concatenate([[0.0], torque, [0.0]]))
    t = np.arange(steps.size) * DT_S
    phasors = np.exp(-1j * np.outer(model.flexible_omega_rad_s, t)) @ steps
    return (np.abs(phasors * model.static_moment_gain_n_m_per_n_m)
            / CFG.controller.allowable_root_moment_n_m)


@pytest.mark.parametrize('ei_scale', [0.6, 1.0, 1.4])
def test_adl_with_the_true_omega_cancels_the_first_and_second_modes(ei_scale):
    # Noise-free plant, estimate = truth: the first half cancels the first mode exactly on the
    # grid and the first-coast pulse the mode-2 vibration of t1 and t2; what is left comes from
    # rounding t4..t8 to the grid.
    truth = CFG.plant.with_changes(ei_scale)
    truth_model = modal_model(truth)
    omega = float(truth_model.flexible_omega_rad_s[0])
    ctrl = AdlController(CFG, MODEL)
    plant = Plant(truth, DT_S)
    k_star = int(np.flatnonzero(Plant(truth, DT_S).advance(T_MAX, 1000).root_moment_n_m
                                >= ctrl.detector.level_n_m)[0])
    torque = drive(ctrl, plant=plant, hooks={k_star + 1: lambda c: c.apply_estimate(
        estimate(omega, STATIC_GAIN))})
    assert ctrl.status().flags == ()
    assert len(ctrl.coast_steps) > 1  # the pulse is there
    assert np.abs(torque).max() <= T_MAX
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_array_equal(torque[::-1], -torque)  # antisymmetric
    assert_first_mode_cancelled(torque, omega)
    first, second = modal_residual_ratio(torque, truth_model)[:2]
    assert first < 0.01 and second < 0.005
    residual = plant.advance(0.0, 3000)
    assert np.abs(residual.root_moment_n_m).max() < 0.03 * CFG.controller.allowable_root_moment_n_m
    assert abs(residual.hub_angle_rad.mean() - THETA_F) < 2e-3


def test_adl_without_mode2_shaping_has_no_pulse():
    ctrl = AdlController(with_controller(adl_mode2_shaping=False), MODEL)
    torque = drive(ctrl, hooks={t_star_sample() + 1: lambda c: c.apply_estimate(
        estimate(OMEGA_1, STATIC_GAIN))})
    assert ctrl.coast_steps == [(ctrl.schedule[1][0], -1.0)]
    levels, _ = runs(torque / T_MAX)
    assert levels.size == 7  # eq (5): 1, 0, A3, 0, -A3, 0, -1
    assert torque.sum() == pytest.approx(0.0, abs=1e-12)
    assert_first_mode_cancelled(torque, OMEGA_1)


@pytest.mark.parametrize('ei_scale', [1.0, 1.4])
def test_adl_refined_hold_cancels_the_first_mode_of_the_executed_first_half(ei_scale):
    """The refinement re-times t3 and A3 for the steps really executed; the hold's split may
    begin before the second halves of the first-coast pulse's split edges, so the re-timed
    t3 is never held back (it was in 7 of these 20 runs at EI x1.0 and 8 at x1.4, leaving up
    to 5.6 % / 7.7 % of the hold as first-mode vibration). The first-half steps then leave no
    first-mode residual at the controller's omega_1 beyond grid rounding, and the torque stays
    within the motor's limit."""
    from adl_slew.core import dl

    cfg = load_config()
    torque = cfg.plant.max_torque_n_m
    dt = cfg.maneuver.dt_s
    worst = 0.0
    for seed in range(20):
        r = simulate(cfg, 'adl', plant=cfg.plant.with_changes(ei_scale=ei_scale), seed=seed)
        assert np.abs(r.torque_n_m).max() <= torque * (1.0 + 1e-12)
        st = r.status
        assert 'estimate_refined' in st.flags
        # Everything before the (split) t4 switch: t1, t2, the pulse, the hold.
        k4 = int(round(st.switch_times_s[3] / dt))
        steps = np.diff(np.concatenate([[0.0], r.torque_n_m[:k4 - 40] / torque]))
        z = dl.mode_phasor(st.omega_1_rad_s,
                           [(k * dt, steps[k]) for k in np.flatnonzero(steps)])
        worst = max(worst, abs(z) / st.a3_ratio)
    assert worst < 0.01, worst
