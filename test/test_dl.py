"""Deflection-limiting equations (eqs 7, 8, 11, 15, 16, 18) against closed forms and a
single-mode oscillator solved analytically."""
import math

import numpy as np
import pytest

from adl_slew.core import dl

OMEGA = 7.3  # [rad/s]
DLS = [0.05, 0.2, 0.3, 0.4, 0.45, 0.5]


def oscillator(levels, switch_times, t):
    """x'' + w^2 x = w^2 u from rest, u = levels[i] on [switch_times[i], switch_times[i+1]).

    Exact piecewise solution: about each level u, x - u rotates at w. Returns x, x'/w at t.
    """
    bounds = list(switch_times) + [math.inf]
    x0, v0 = 0.0, 0.0  # v is x'/w
    x = np.empty_like(t)
    v = np.empty_like(t)
    for u, start, stop in zip(levels, bounds[:-1], bounds[1:]):
        mask = (t >= start) & (t < stop)
        tau = OMEGA * (t[mask] - start)
        x[mask] = u + (x0 - u) * np.cos(tau) + v0 * np.sin(tau)
        v[mask] = -(x0 - u) * np.sin(tau) + v0 * np.cos(tau)
        if math.isfinite(stop):
            tau = OMEGA * (stop - start)
            x0, v0 = u + (x0 - u) * math.cos(tau) + v0 * math.sin(tau), \
                -(x0 - u) * math.sin(tau) + v0 * math.cos(tau)
    return x, v


@pytest.mark.parametrize('dl_ratio', DLS)
def test_a3_is_twice_dl_and_times_are_eq8(dl_ratio):
    first = dl.dl_first_half(OMEGA, dl_ratio)
    assert first.a3_ratio == pytest.approx(2.0 * dl_ratio, rel=1e-15)  # eq 7
    assert first.dl_ratio == dl_ratio
    a3 = 2.0 * dl_ratio
    # Eq 8a/8b in both of the paper's forms.
    assert first.t2_s == pytest.approx(math.acos(1.0 - a3 ** 2 / 2.0) / OMEGA, rel=1e-12)
    assert first.t3_s == pytest.approx(math.acos(-a3 / 2.0) / OMEGA, rel=1e-12)
    # Derived independently: the free oscillation after t2 has amplitude 2 sin(w t2 / 2),
    # which must equal A3, and t3 is its next peak, a quarter period after mid-t2.
    assert first.t2_s == pytest.approx(2.0 * math.asin(dl_ratio) / OMEGA, rel=1e-9)
    assert first.t3_s == pytest.approx(first.t2_s / 2.0 + math.pi / (2.0 * OMEGA), rel=1e-12)


@pytest.mark.parametrize('dl_ratio', DLS)
def test_eq6_holds_at_t3(dl_ratio):
    f = dl.dl_first_half(OMEGA, dl_ratio)
    w2, w3 = OMEGA * f.t2_s, OMEGA * f.t3_s
    assert 1.0 - math.cos(w2) + f.a3_ratio * math.cos(w3) == pytest.approx(0.0, abs=1e-12)
    assert -math.sin(w2) + f.a3_ratio * math.sin(w3) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('dl_ratio', DLS)
def test_first_half_from_eq8a_t2_reproduces_eq8b(dl_ratio):
    ref = dl.dl_first_half(OMEGA, dl_ratio)
    got = dl.first_half_from_t2(OMEGA, ref.t2_s)
    assert got.a3_ratio == pytest.approx(ref.a3_ratio, rel=1e-12)
    assert got.t3_s == pytest.approx(ref.t3_s, rel=1e-12)
    assert got.dl_ratio == pytest.approx(dl_ratio, rel=1e-12)


@pytest.mark.parametrize('dl_ratio', DLS)
def test_dl_first_half_is_static_at_a3_and_never_exceeds_it(dl_ratio):
    f = dl.dl_first_half(OMEGA, dl_ratio)
    t = np.linspace(0.0, f.t3_s + 5.0, 200001)
    x, v = oscillator([1.0, 0.0, f.a3_ratio], [0.0, f.t2_s, f.t3_s], t)
    after = t >= f.t3_s
    np.testing.assert_allclose(x[after], f.a3_ratio, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v[after], 0.0, rtol=0, atol=1e-12)
    assert x.max() <= f.a3_ratio + 1e-12
    # The limit is reached (at t3), i.e. the deflection is DL times bang-bang's peak of 2.
    assert x.max() == pytest.approx(2.0 * dl_ratio, rel=1e-9)


@pytest.mark.parametrize('phase', [0.1, 0.5, 0.9, math.pi / 3.0])
def test_first_half_from_any_t2_cancels_the_vibration(phase):
    f = dl.first_half_from_t2(OMEGA, phase / OMEGA)
    assert f.t2_s == phase / OMEGA
    t = np.linspace(0.0, f.t3_s + 3.0, 50001)
    x, v = oscillator([1.0, 0.0, f.a3_ratio], [0.0, f.t2_s, f.t3_s], t)
    after = t >= f.t3_s
    np.testing.assert_allclose(x[after], f.a3_ratio, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v[after], 0.0, rtol=0, atol=1e-12)


def test_first_half_from_late_t2_caps_a3_at_the_torque_limit():
    f = dl.first_half_from_t2(OMEGA, 1.5 / OMEGA)  # w t2 > pi / 3 needs A3 > 1
    assert 2.0 * math.sin(0.75) > 1.0
    assert f.a3_ratio == 1.0 and f.dl_ratio == 0.5


@pytest.mark.parametrize('phase, split_phase', [(0.4, 0.3), (0.9, 0.5), (0.2, 1.0)])
def test_first_half_with_a_split_t3_step_cancels_the_vibration(phase, split_phase):
    # The hold step is applied as two half steps at t3 -/+ split/2.
    split = split_phase / OMEGA
    f = dl.first_half_from_t2(OMEGA, phase / OMEGA, split)
    assert f.a3_ratio < 1.0
    t = np.linspace(0.0, f.t3_s + 3.0, 50001)
    times = [0.0, f.t2_s, f.t3_s - split / 2.0, f.t3_s + split / 2.0]
    x, v = oscillator([1.0, 0.0, f.a3_ratio / 2.0, f.a3_ratio], times, t)
    after = t >= times[-1]
    np.testing.assert_allclose(x[after], f.a3_ratio, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v[after], 0.0, rtol=0, atol=1e-12)
    # Without a split it is the sharp case.
    assert dl.first_half_from_t2(OMEGA, phase / OMEGA, 0.0) == dl.first_half_from_t2(
        OMEGA, phase / OMEGA)


@pytest.mark.parametrize('a3', [0.2, 0.6, 0.95])
@pytest.mark.parametrize('split_phase', [0.0, 0.4])
def test_t2_for_a3_inverts_first_half_from_t2(a3, split_phase):
    split = split_phase / OMEGA
    t2 = dl.t2_for_a3(OMEGA, a3, split)
    assert dl.first_half_from_t2(OMEGA, t2, split).a3_ratio == pytest.approx(a3, rel=1e-12)
    if split == 0.0:
        assert t2 == pytest.approx(dl.dl_first_half(OMEGA, a3 / 2.0).t2_s, rel=1e-12)  # eq 8a


@pytest.mark.parametrize('phase', [0.3, 1.0, 2.0])
@pytest.mark.parametrize('split_phase', [0.0, 0.5])
def test_hold_from_phasor_generalises_first_half_from_t2(phase, split_phase):
    t2, split = phase / OMEGA, split_phase / OMEGA
    phasor = dl.mode_phasor(OMEGA, [(0.0, 1.0), (t2, -1.0)])
    a3, t3 = dl.hold_from_phasor(OMEGA, phasor, t2, split)
    ref = dl.first_half_from_t2(OMEGA, t2, split)
    assert min(a3, 1.0) == pytest.approx(ref.a3_ratio, rel=1e-12)
    assert t3 == pytest.approx(ref.t3_s, rel=1e-12)


@pytest.mark.parametrize('z', [0.4 + 0.3j, -1.2j, -0.9 + 0.1j])
def test_hold_from_phasor_cancels_any_state(z):
    split = 0.3 / OMEGA
    a3, t3 = dl.hold_from_phasor(OMEGA, z, 0.5, split)
    assert 0.5 <= t3 < 0.5 + 2.0 * math.pi / OMEGA
    hold = [(t3 - split / 2, a3 / 2), (t3 + split / 2, a3 / 2)]
    assert abs(z + dl.mode_phasor(OMEGA, hold)) < 1e-12


@pytest.mark.parametrize('level', [-1.0, 1.0, 0.6])
@pytest.mark.parametrize('z', [0.9 + 0.2j, -0.3j, 1.0])
def test_cancelling_pulse_cancels_the_phasor(level, z):
    omega_2 = 5.88 * OMEGA
    tb, tc = dl.cancelling_pulse(omega_2, z, level, 0.12)
    assert 0.12 <= tb < tc <= 0.12 + 2.0 * math.pi / omega_2 + (tc - tb)
    assert abs(z + dl.mode_phasor(omega_2, [(tb, level), (tc, -level)])) < 1e-12


def test_cancelling_pulse_too_weak_is_none():
    assert dl.cancelling_pulse(40.0, 1.5 + 0j, 0.5, 0.1) is None


def test_mode_phasor_of_a_zv_pair_is_zero():
    assert abs(dl.mode_phasor(OMEGA, [(0.2, 0.5), (0.2 + math.pi / OMEGA, 0.5)])) < 1e-12


@pytest.mark.parametrize('dl_ratio', [0.3, 0.5])
@pytest.mark.parametrize('coast_s', [0.0, 0.37, 1.2])
def test_full_command_with_eq15_is_rest_to_rest(dl_ratio, coast_s):
    f = dl.dl_first_half(OMEGA, dl_ratio)
    t4 = f.t3_s + coast_s
    t5, t6, t7, t8 = dl.second_half(f.t2_s, f.t3_s, t4, OMEGA)
    # Eq 15 as printed.
    half = math.pi / OMEGA
    assert (t5, t6, t7, t8) == pytest.approx((t4 + half, 2 * t4 + half - f.t3_s,
                                              2 * t4 + half - f.t2_s, 2 * t4 + half), rel=1e-14)
    # Eqs 12-13: mirror durations.
    assert t7 - t6 == pytest.approx(f.t3_s - f.t2_s, rel=1e-12)
    assert t8 - t7 == pytest.approx(f.t2_s, rel=1e-12)
    a3 = f.a3_ratio
    levels = [1.0, 0.0, a3, 0.0, -a3, 0.0, -1.0, 0.0]
    times = [0.0, f.t2_s, f.t3_s, t4, t5, t6, t7, t8]
    t = np.linspace(0.0, t8 + 3.0, 100001)
    x, v = oscillator(levels, times, t)
    np.testing.assert_allclose(x[t >= t8], 0.0, atol=1e-12)
    np.testing.assert_allclose(v[t >= t8], 0.0, atol=1e-12)
    assert np.abs(x).max() <= a3 + 1e-12
    # Zero net impulse: sum of level x duration.
    durations = np.diff(times + [t8])
    assert np.dot(levels, durations) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('fraction', [0.2, 0.4, 0.45])
@pytest.mark.parametrize('dl_ratio', [0.1, 0.3, 0.5])
def test_eq11_inverts_eq16(fraction, dl_ratio):
    t_star = dl.t_star_from_dl(OMEGA, dl_ratio, fraction)
    assert dl.dl_from_t_star(OMEGA, t_star, fraction) == pytest.approx(dl_ratio, rel=1e-12)
    # Eq 16 means: the step response k (1 - cos w t) reaches f D_lim = f 2 DL k at t*.
    expected = fraction * 2.0 * dl_ratio
    assert 1.0 - math.cos(OMEGA * t_star) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize('t_star', [0.01, 0.1, 0.2])
def test_eq11_with_the_papers_fraction(t_star):
    assert dl.dl_from_t_star(OMEGA, t_star) == pytest.approx(
        1.25 * (1.0 - math.cos(OMEGA * t_star)), rel=1e-12)
    assert dl.t_star_from_dl(OMEGA, 0.3) == pytest.approx(
        math.acos(1.0 - 0.3 / 1.25) / OMEGA, rel=1e-12)


def test_t_star_comes_before_t2_exactly_when_dl_exceeds_the_fraction():
    for dl_ratio in (0.3, 0.39, 0.41, 0.5):
        before = dl.t_star_from_dl(OMEGA, dl_ratio) < dl.dl_first_half(OMEGA, dl_ratio).t2_s
        assert before == (dl_ratio > 0.4)


def test_feasible_band_for_table1_ratio():
    low, high = dl.feasible_dl_band(5.84)
    # 1.25 (1 - cos(pi / 5.84)) = 0.177 < 0.4, so the 0.4 bound holds (eq 18).
    assert 1.25 * (1.0 - math.cos(math.pi / 5.84)) < 0.4
    assert (low, high) == (pytest.approx(0.4, rel=1e-15), 0.5)


@pytest.mark.parametrize('ratio', [3.0, 3.5, 3.75])
def test_feasible_band_small_ratio_is_etfe_bound(ratio):
    low, high = dl.feasible_dl_band(ratio)
    etfe = 1.25 * (1.0 - math.cos(math.pi / ratio))
    assert etfe > 0.4
    assert low == pytest.approx(etfe, rel=1e-12)
    assert high == 0.5
    # At the bound, t* equals half a period of mode 2 (eq 17, left inequality).
    assert dl.t_star_from_dl(1.0, low) == pytest.approx(math.pi / ratio, rel=1e-9)


def test_feasible_band_is_empty_for_a_very_small_ratio():
    low, high = dl.feasible_dl_band(2.5)
    assert low >= high


def test_feasible_band_other_trigger_fraction():
    low, _ = dl.feasible_dl_band(5.84, trigger_fraction=0.25)
    assert low == pytest.approx(max((1.0 - math.cos(math.pi / 5.84)) / 0.5, 0.25), rel=1e-12)


def test_bang_bang_switch_time_is_rigid_half_slew():
    t_s = dl.bang_bang_switch_time_s(math.pi / 3.0, 0.16, 0.15)
    # theta_f / 2 = (T / J) t_s^2 / 2.
    assert 0.5 * (0.15 / 0.16) * t_s ** 2 == pytest.approx(math.pi / 6.0, rel=1e-14)


@pytest.mark.parametrize('call, name', [
    (lambda: dl.dl_first_half(-1.0, 0.3), 'omega_1_rad_s'),
    (lambda: dl.dl_first_half(0.0, 0.3), 'omega_1_rad_s'),
    (lambda: dl.dl_first_half(OMEGA, 0.6), 'dl_ratio'),
    (lambda: dl.dl_first_half(OMEGA, 0.0), 'dl_ratio'),
    (lambda: dl.first_half_from_t2(OMEGA, 0.0), 't2_s'),
    (lambda: dl.first_half_from_t2(OMEGA, 1.01 * math.pi / OMEGA), 't2_s'),
    (lambda: dl.first_half_from_t2(math.nan, 0.1), 'omega_1_rad_s'),
    (lambda: dl.dl_from_t_star(OMEGA, -0.1), 't_star_s'),
    (lambda: dl.dl_from_t_star(-OMEGA, 0.1), 'omega_1_rad_s'),
    (lambda: dl.t_star_from_dl(OMEGA, 0.0), 'dl_ratio'),
    (lambda: dl.t_star_from_dl(OMEGA, 3.0), 'dl_ratio'),
    (lambda: dl.t_star_from_dl(-OMEGA, 0.3), 'omega_1_rad_s'),
    (lambda: dl.t_star_from_dl(0.0, 0.3), 'omega_1_rad_s'),
    (lambda: dl.t_star_from_dl(OMEGA, 0.3, 0.0), 'trigger_fraction'),
    (lambda: dl.dl_from_t_star(OMEGA, 0.1, 0.0), 'trigger_fraction'),
    (lambda: dl.dl_from_t_star(OMEGA, 0.1, -0.4), 'trigger_fraction'),
    (lambda: dl.first_half_from_t2(OMEGA, 0.1, -0.01), 'split_s'),
    (lambda: dl.first_half_from_t2(OMEGA, 0.1, math.pi / OMEGA), 'split_s'),
    (lambda: dl.t2_for_a3(OMEGA, 1.5), 'a3_ratio'),
    (lambda: dl.t2_for_a3(OMEGA, 0.0), 'a3_ratio'),
    (lambda: dl.t2_for_a3(0.0, 0.5), 'omega_1_rad_s'),
    (lambda: dl.feasible_dl_band(1.0), 'frequency_ratio'),
    (lambda: dl.feasible_dl_band(5.84, 0.6), 'trigger_fraction'),
    (lambda: dl.bang_bang_switch_time_s(0.0, 0.16, 0.15), 'slew_angle_rad'),
])
def test_bad_inputs_raise_naming_the_parameter(call, name):
    with pytest.raises(ValueError, match=name) as info:
        call()
    assert 'allowed' in str(info.value)


def test_the_feasibility_command_defaults_to_the_configured_trigger(capsys):
    import json

    from adl_slew.core.params import load_config
    from adl_slew.tools.cli import main

    trigger = load_config().controller.trigger_fraction
    assert main(['feasibility', '--ratio', '5.88', '--json']) == 0
    default = json.loads(capsys.readouterr().out)
    assert main(['feasibility', '--ratio', '5.88', '--json', '--trigger-fraction',
                 repr(trigger)]) == 0
    assert json.loads(capsys.readouterr().out) == default
    assert default['dl_min_ratio'] == dl.feasible_dl_band(5.88, trigger)[0]


def _after(phasor, steps, omega, weight):
    """The phasor after split steps (t, a) of weight ``weight`` on top of ``phasor``."""
    return phasor + weight * sum(a * np.exp(-1j * omega * t) for t, a in steps)


@pytest.mark.parametrize('z', [0.1 - 0.2j, -0.15 + 0.05j, 0.22j, 0.05])
@pytest.mark.parametrize('target', [0.6, 0.9])
def test_level_change_ends_at_rest_on_the_target(z, target):
    omega, weight, level = 7.27, 0.96, 0.7
    pair = dl.level_change(omega, z, level, target, 0.4, weight, 0.45)
    assert pair is not None
    a1, a2, t_b = pair
    assert level + a1 + a2 == pytest.approx(target, abs=1e-12)
    assert t_b >= 0.45
    assert abs(_after(z, [(0.4, a1), (t_b, a2)], omega, weight)) < 1e-12


@pytest.mark.parametrize('z', [0.1 - 0.2j, -0.15 + 0.05j, 0.22j])
@pytest.mark.parametrize('levels', [(1.0, 0.0), (0.0, 1.0)])
def test_three_step_change_ends_at_rest_on_the_target(z, levels):
    omega, weight, level, target = 7.27, 0.96, 0.65, 0.9
    steps = dl.three_step_change(omega, z, (level,) + levels + (target,), 0.4, weight, 0.001)
    if steps is None:  # the triangle does not close: then it cannot, by the inequality
        rest = abs(z + weight * (levels[0] - level) * np.exp(-1j * omega * 0.4))
        r2, r3 = weight * abs(levels[1] - levels[0]), weight * abs(target - levels[1])
        assert not abs(r2 - r3) <= rest <= r2 + r3
        return
    (t_a, b1), (t_b, b2), (t_c, b3) = steps
    assert t_a == 0.4 < t_b < t_c
    assert level + b1 + b2 + b3 == pytest.approx(target, abs=1e-12)
    assert abs(_after(z, steps, omega, weight)) < 1e-12


def test_first_mode_level_is_the_sum_of_step_responses():
    omega = 7.0
    steps = [(0.0, 1.0), (0.1, -1.0), (0.3, 0.8)]
    t = np.array([0.05, 0.2, 0.5])
    expected = [1 - math.cos(omega * 0.05),
                (1 - math.cos(omega * 0.2)) - (1 - math.cos(omega * 0.1)),
                (1 - math.cos(omega * 0.5)) - (1 - math.cos(omega * 0.4))
                + 0.8 * (1 - math.cos(omega * 0.2))]
    np.testing.assert_allclose(dl.first_mode_level(omega, steps, t), expected, atol=1e-14)
