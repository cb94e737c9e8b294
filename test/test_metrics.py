"""Maneuver metrics on hand-made signals whose answers are known by construction."""
import math

import numpy as np
import pytest

from adl_slew.core.metrics import end_of_command_s, maneuver_metrics

DT_S = 0.125  # exact in binary, so every window edge below is exact
N = 80  # 10 s
T_S = np.arange(N) * DT_S
THETA_F = 1.0
ALLOWABLE = 2.0
WINDOW_S = 3.0


def signals():
    """Command on samples 0..15 (end 2.0 s, accel half t < 1.0 s, residual [2.0, 5.0))."""
    torque = np.zeros(N)
    torque[:8] = 0.1
    torque[8:15] = -0.1
    torque[15] = -0.05  # the last non-zero sample, [1.875, 2.0)
    moment = np.zeros(N)
    moment[3] = 3.0     # accel-half peak, t = 0.375
    moment[7] = -3.5    # still accel half (t = 0.875), negative: |M| counts
    moment[8] = -3.8    # t = 1.0 = end / 2: no longer the accelerating half
    moment[12] = -4.0   # whole-maneuver peak, t = 1.5, decelerating half
    moment[15] = 1.0
    moment[16] = 4.5    # first residual sample, t = 2.0 = end: residual peak
    moment[17] = 0.5
    moment[30] = -0.7   # t = 3.75
    moment[39] = 0.6    # last residual sample, t = 4.875
    moment[40] = 9.0    # t = 5.0: outside the residual window, ignored everywhere
    angle = np.linspace(0.0, THETA_F, 16).tolist() + [0.0] * (N - 16)
    angle = np.array(angle)
    angle[5] = 1.25  # overshoot of 0.25 during the maneuver
    # Residual window (24 samples): mean 1.1 with a +-0.05 oscillation that averages out.
    angle[16:40] = 1.1 + 0.05 * np.tile([1.0, -1.0], 12)
    angle[40:] = 7.0  # after the window: not part of the final angle
    return torque, moment, angle


def test_end_of_command():
    torque, _, _ = signals()
    assert end_of_command_s(T_S, torque) == 2.0
    assert end_of_command_s(T_S, np.zeros(N)) == 0.0
    single = np.zeros(N)
    single[0] = 1.0
    assert end_of_command_s(T_S, single) == DT_S


def test_metrics_of_hand_made_signals():
    torque, moment, angle = signals()
    m = maneuver_metrics(T_S, torque, moment, angle, THETA_F, ALLOWABLE, WINDOW_S)
    assert m.maneuver_time_s == 2.0
    assert m.max_root_moment_n_m == 4.0
    assert m.max_root_moment_accel_n_m == 3.5
    assert m.residual_root_moment_n_m == 4.5
    assert m.max_root_moment_ratio == pytest.approx(2.0, rel=1e-15)
    assert m.residual_ratio == pytest.approx(2.25, rel=1e-15)
    assert m.final_angle_error_rad == pytest.approx(0.1, rel=1e-12)
    assert m.overshoot_rad == pytest.approx(6.0, rel=1e-15)  # max angle 7.0 over the run
    assert m.allowable_root_moment_n_m == ALLOWABLE
    assert set(m.to_dict()) == {
        'allowable_root_moment_n_m', 'max_root_moment_n_m', 'max_root_moment_accel_n_m',
        'residual_root_moment_n_m', 'max_root_moment_ratio', 'residual_ratio',
        'maneuver_time_s', 'final_angle_error_rad', 'overshoot_rad'}


def test_overshoot_during_the_maneuver_and_none():
    torque, moment, angle = signals()
    angle[40:] = 1.1
    m = maneuver_metrics(T_S, torque, moment, angle, THETA_F, ALLOWABLE, WINDOW_S)
    assert m.overshoot_rad == pytest.approx(0.25, rel=1e-12)
    below = np.minimum(angle, 0.9)
    m = maneuver_metrics(T_S, torque, moment, below, THETA_F, ALLOWABLE, WINDOW_S)
    assert m.overshoot_rad == 0.0
    assert m.final_angle_error_rad == pytest.approx(-0.1, rel=1e-12)


def test_explicit_end_time_moves_the_windows():
    torque, moment, angle = signals()
    m = maneuver_metrics(T_S, torque, moment, angle, THETA_F, ALLOWABLE, WINDOW_S,
                         end_time_s=1.5)
    # During [0, 1.5): peak |M| 3.8 (sample 12 at t = 1.5 is now residual); accel t < 0.75.
    assert m.maneuver_time_s == 1.5
    assert m.max_root_moment_n_m == 3.8
    assert m.max_root_moment_accel_n_m == 3.0
    assert m.residual_root_moment_n_m == 4.5  # residual window [1.5, 4.5)


def test_short_residual_window_and_no_residual_samples():
    torque, moment, angle = signals()
    m = maneuver_metrics(T_S, torque, moment, angle, THETA_F, ALLOWABLE, 0.25)
    assert m.residual_root_moment_n_m == 4.5  # samples 16, 17 only
    moment[16] = 0.0
    m = maneuver_metrics(T_S, torque, moment, angle, THETA_F, ALLOWABLE, 0.25)
    assert m.residual_root_moment_n_m == 0.5
    m = maneuver_metrics(T_S, torque, moment, angle, THETA_F, ALLOWABLE, WINDOW_S)
    assert m.residual_root_moment_n_m == 0.7
    assert m.final_angle_error_rad == pytest.approx(0.1, rel=1e-12)
    # A record that stops at the end of the command: the final angle is the last sample.
    cut = 16
    m = maneuver_metrics(T_S[:cut], torque[:cut], moment[:cut], angle[:cut], THETA_F,
                         ALLOWABLE, WINDOW_S)
    # No residual sample: unknown (NaN), not 0.
    assert math.isnan(m.residual_root_moment_n_m) and math.isnan(m.residual_ratio)
    assert m.final_angle_error_rad == pytest.approx(angle[cut - 1] - THETA_F, abs=1e-15)
