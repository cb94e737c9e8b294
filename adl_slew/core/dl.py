"""Deflection-limiting shaper equations (eqs 5-18 of the paper) as pure functions.

Conventions: every switch time is measured from the start of the maneuver (t_1 = 0) and the
shaper of eq (5) acts on a bang-bang torque of amplitude T_max, so the torque levels are
+1, 0, +A3, 0, -A3, 0, -1, 0 (times T_max) between consecutive switches.
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

from .params import check_range

#: DL can never exceed this: A3 = 2 DL is a torque fraction and the motor is torque limited.
DL_TORQUE_CAP = 0.5


@dataclass(frozen=True)
class DlFirstHalf:
    """First-half DL shaper parameters (eqs 7, 8a, 8b).

    Attributes
    ----------
    dl_ratio : float
        Deflection limit DL [-].
    a3_ratio : float
        Amplitude of the third impulse A3 = 2 DL, as a fraction of T_max [-].
    t2_s, t3_s : float
        Second and third command switch times [s].
    """

    dl_ratio: float
    a3_ratio: float
    t2_s: float
    t3_s: float


def dl_first_half(omega_1_rad_s: float, dl_ratio: float) -> DlFirstHalf:
    """A3, t2 and t3 for a deflection limit DL (eqs 7, 8a, 8b).

    Parameters
    ----------
    omega_1_rad_s : float
        First modal frequency [rad/s] (damping neglected, omega_d = omega_1).
    dl_ratio : float
        Deflection limit DL in (0, 0.5] [-].
    """
    check_range('omega_1_rad_s', omega_1_rad_s, 0.0, None, low_open=True)
    check_range('dl_ratio', dl_ratio, 0.0, DL_TORQUE_CAP, low_open=True)
    return DlFirstHalf(dl_ratio=dl_ratio, a3_ratio=2.0 * dl_ratio,
                       t2_s=math.acos(1.0 - 2.0 * dl_ratio ** 2) / omega_1_rad_s,
                       t3_s=math.acos(-dl_ratio) / omega_1_rad_s)


def first_half_from_t2(omega_1_rad_s: float, t2_s: float, split_s: float = 0.0
                       ) -> DlFirstHalf:
    """A3 and t3 that cancel the vibration left by a switch-off at ``t2_s``.

    After full torque on [0, t2) the first mode, normalised by its static deflection,
    oscillates about zero as R cos(w (t - t2) - phi) with R = 2 sin(w t2 / 2) and
    phi = pi/2 - w t2 / 2. Applying A3 = R at its peak, t3 = t2 + phi / w, leaves it static at
    A3: the same result as eqs (7)-(8) when t2 comes from eq (8a), and exact for any t2, e.g.
    one rounded to the sample grid or one forced by a late estimate.

    When the t3 step is split into two half steps at t3 -/+ ``split_s``/2 (to spare the second
    mode), the first mode sees it with weight cos(w split / 2), so A3 = R / cos(w split / 2)
    cancels it exactly. A3 is capped at 1 (the torque limit); the caller flags it.
    """
    check_range('omega_1_rad_s', omega_1_rad_s, 0.0, None, low_open=True)
    check_range('t2_s', t2_s, 0.0, math.pi / omega_1_rad_s, low_open=True)
    check_range('split_s', split_s, 0.0, math.pi / omega_1_rad_s, high_open=True)
    half_phase = 0.5 * omega_1_rad_s * t2_s
    a3 = 2.0 * math.sin(half_phase) / math.cos(0.5 * omega_1_rad_s * split_s)
    return DlFirstHalf(dl_ratio=0.5 * min(a3, 1.0), a3_ratio=min(a3, 1.0), t2_s=t2_s,
                       t3_s=t2_s + (0.5 * math.pi - half_phase) / omega_1_rad_s)


def t2_for_a3(omega_1_rad_s: float, a3_ratio: float, split_s: float = 0.0) -> float:
    """The t2 whose first half ends in a hold at ``a3_ratio`` (inverse of the above) [s].

    Without a split this is eq (8a) with A3 = 2 DL.
    """
    check_range('omega_1_rad_s', omega_1_rad_s, 0.0, None, low_open=True)
    check_range('a3_ratio', a3_ratio, 0.0, 1.0, low_open=True)
    amplitude = a3_ratio * math.cos(0.5 * omega_1_rad_s * split_s)
    return 2.0 * math.asin(min(0.5 * amplitude, 1.0)) / omega_1_rad_s


def mode_phasor(omega_rad_s: float, steps: list[tuple[float, float]]) -> complex:
    """Residual phasor sum a exp(-i w t) of torque steps (t [s], a) at frequency ``omega_rad_s``.

    Once the torque is constant, an undamped mode of frequency w that started at rest
    oscillates about its static level as -Re(Z exp(i w t)), in units of its static
    deflection per unit step: |Z| is the vibration amplitude, zero when cancelled.
    """
    # The parts of sum(a * cmath.exp(-1j * w * t)), term by term and in order (the same
    # floats: exp(i y) is cos y + i sin y with y = -(w t)), without the complex objects.
    real = imag = 0.0
    for t, a in steps:
        phase = -(omega_rad_s * t)
        real += a * math.cos(phase)
        imag += a * math.sin(phase)
    return complex(real, imag)


def first_time_along(omega_rad_s: float, direction: complex, t_after_s: float) -> float:
    """The first time t >= ``t_after_s`` at which exp(-i w t) points along ``direction`` [s]:
    when a step at t cancels a phasor (the step's own phasor a exp(-i w t) then lies on the
    given direction)."""
    period = 2.0 * math.pi / omega_rad_s
    t = (-math.atan2(direction.imag, direction.real) / omega_rad_s) % period
    return t + period * math.ceil((t_after_s - t) / period)


def hold_from_phasor(omega_1_rad_s: float, phasor: complex, t_after_s: float,
                     split_s: float = 0.0) -> tuple[float, float]:
    """The hold step (A3, t3) that cancels a first-mode residual ``phasor`` (raw A3, t3 [s]).

    A step A3 at t3, split into two half steps at t3 -/+ ``split_s``/2 (weight
    cos(w split / 2)), cancels the vibration when A3 cos(w split / 2) exp(-i w t3) = -Z:
    :func:`first_half_from_t2` is the case Z = 1 - exp(-i w t2). t3 is the first such time
    after ``t_after_s``; A3 is not capped (the caller caps it at 1 and flags it).
    """
    check_range('omega_1_rad_s', omega_1_rad_s, 0.0, None, low_open=True)
    check_range('split_s', split_s, 0.0, math.pi / omega_1_rad_s, high_open=True)
    a3 = abs(phasor) / math.cos(0.5 * omega_1_rad_s * split_s)
    return a3, first_time_along(omega_1_rad_s, -phasor, t_after_s)


def level_change(omega_1_rad_s: float, phasor: complex, level: float, target: float,
                 t_a_s: float, weight: float, t_after_s: float
                 ) -> tuple[float, float, float] | None:
    """Two steps that take a held level to ``target`` with the first mode cancelled.

    A mode oscillating as -Re(Z exp(i w t)) about ``level`` (``phasor`` Z, units of the
    static deflection per unit step) ends at rest about ``target`` after steps a1 centred
    at ``t_a_s`` and a2 at tb when a1 + a2 = D = target - level and
    c a1 exp(-i w ta) + c a2 exp(-i w tb) = -Z (c = ``weight``, cos(w h) of a step split
    into halves h either side): |c a2| = |Z + c a1 exp(-i w ta)| gives
    a1 = (c^2 D^2 - |Z|^2) / (2 c (c D + R)), R = Re(Z exp(i w ta)), and tb is the first
    time after ``t_after_s`` that cancels the rest.

    Returns
    -------
    tuple or None
        ``(a1, a2, tb [s])``; None when c D + R = 0 (no pair) or a2 = 0.
    """
    check_range('omega_1_rad_s', omega_1_rad_s, 0.0, None, low_open=True)
    diff = target - level
    rotated = (phasor * cmath.exp(1j * omega_1_rad_s * t_a_s)).real
    denom = 2.0 * weight * (weight * diff + rotated)
    if denom == 0.0:
        return None
    a1 = (weight * weight * diff * diff - abs(phasor) ** 2) / denom
    a2 = diff - a1
    if a2 == 0.0:
        return None
    rest = phasor + weight * a1 * cmath.exp(-1j * omega_1_rad_s * t_a_s)
    # c a2 exp(-i w tb) = -rest
    return a1, a2, first_time_along(omega_1_rad_s, -rest / (weight * a2), t_after_s)


def three_step_change(omega_1_rad_s: float, phasor: complex, levels: tuple[float, float, float,
                      float], t_a_s: float, weight: float, gap_s: float
                      ) -> list[tuple[float, float]] | None:
    """Three steps through two intermediate levels that end at rest about a target level.

    ``levels`` = (S, L1, L2, A): from the held level S, step to L1 centred at ``t_a_s``, to L2
    at tb and to A at tc, with c (b2 exp(-i w tb) + b3 exp(-i w tc)) = -(Z + c b1
    exp(-i w ta)) (b the three steps, c = ``weight``, Z = ``phasor``, see
    :func:`level_change`): two sides of fixed length closing a triangle, so tb and tc follow
    from its angles: of the two mirror solutions, with tb the first such time at least
    ``gap_s`` after ta and tc the first at least ``gap_s`` after tb, the one that ends
    first.

    Returns
    -------
    list or None
        ``[(ta, b1), (tb, b2), (tc, b3)]`` [s, units of the static step]; None when the
        triangle does not close or a step is zero.
    """
    check_range('omega_1_rad_s', omega_1_rad_s, 0.0, None, low_open=True)
    level, l1, l2, target = levels
    b1, b2, b3 = l1 - level, l2 - l1, target - l2
    if 0.0 in (b2, b3):
        return None
    w = omega_1_rad_s
    rest = -(phasor + weight * b1 * cmath.exp(-1j * w * t_a_s))
    r2, r3, d = weight * abs(b2), weight * abs(b3), abs(rest)
    if d == 0.0 or not abs(r2 - r3) <= d <= r2 + r3:
        return None
    # Angle at the origin between `rest` and the side c b2 exp(-i w tb).
    spread = math.acos(max(-1.0, min(1.0, (r2 * r2 + d * d - r3 * r3) / (2.0 * r2 * d))))
    base = math.atan2(rest.imag, rest.real)
    best = None
    for sign in (1.0, -1.0):
        side = r2 * cmath.exp(1j * (base + sign * spread))
        third = rest - side
        # c b exp(-i w t) = side: -w t = arg(side / b) (mod 2 pi)
        times = []
        after = t_a_s
        for vec, b in ((side, b2), (third, b3)):
            after = first_time_along(w, vec / b, after + gap_s)
            times.append(after)
        if best is None or times[-1] < best[-1]:
            best = times
    return [(t_a_s, b1), (best[0], b2), (best[1], b3)]


def first_mode_level(omega_1_rad_s: float, steps: list[tuple[float, float]], t_s: np.ndarray
                     ) -> np.ndarray:
    """Undamped mode response to torque steps ``(t [s], a)`` at times ``t_s``, in units of its
    static deflection per unit step: sum of a (1 - cos w (t - t_a)) over the steps before t."""
    t = np.asarray(t_s, dtype=float)[:, None]
    times = np.array([s for s, _ in steps])[None, :]
    amps = np.array([a for _, a in steps])[None, :]
    on = t >= times
    return np.sum(np.where(on, amps * (1.0 - np.cos(omega_1_rad_s * (t - times))), 0.0), axis=1)


def cancelling_pulse(omega_rad_s: float, phasor: complex, level: float, t_after_s: float
                     ) -> tuple[float, float] | None:
    """Start and end [s] of a torque pulse at ``level`` that cancels a residual ``phasor``.

    A pulse of level q on [tb, tc), centred at m with width w, adds
    2 i q sin(w omega / 2) exp(-i omega m) to the phasor (:func:`mode_phasor`); it cancels Z
    for sin(w omega / 2) = |Z| / (2 |q|) and the first centre m with tb >= ``t_after_s``.
    None when |Z| > 2 |q| (no pulse of that level can do it).
    """
    check_range('omega_rad_s', omega_rad_s, 0.0, None, low_open=True)
    if abs(phasor) > 2.0 * abs(level) or level == 0.0:
        return None
    half_width = math.asin(abs(phasor) / (2.0 * abs(level))) / omega_rad_s
    target = 1j * phasor / level  # exp(-i omega m) up to a positive factor
    centre = first_time_along(omega_rad_s, target, t_after_s + half_width)
    return centre - half_width, centre + half_width


def second_half(t2_s: float, t3_s: float, t4_s: float, omega_1_rad_s: float
                ) -> tuple[float, float, float, float]:
    """t5..t8 from t2, t3, t4 and omega_1 (eq 15, equivalent to eqs 12-13)."""
    half_period = math.pi / omega_1_rad_s
    t5 = t4_s + half_period
    return (t5, 2.0 * t4_s + half_period - t3_s, 2.0 * t4_s + half_period - t2_s,
            2.0 * t4_s + half_period)


def dl_from_t_star(omega_1_rad_s: float, t_star_s: float, trigger_fraction: float = 0.4
                   ) -> float:
    """Deflection limit from the time t* at which the moment reached the trigger (eq 11).

    DL = (1 - cos(w1 t*)) / (2 f) with f the trigger fraction (f = 0.4 gives 1.25 (1 - cos)).
    """
    check_range('omega_1_rad_s', omega_1_rad_s, 0.0, None, low_open=True)
    check_range('t_star_s', t_star_s, 0.0, None)
    check_range('trigger_fraction', trigger_fraction, 0.0, 1.0, low_open=True)
    return (1.0 - math.cos(omega_1_rad_s * t_star_s)) / (2.0 * trigger_fraction)


def t_star_from_dl(omega_1_rad_s: float, dl_ratio: float, trigger_fraction: float = 0.4
                   ) -> float:
    """Time at which the trigger fraction of the allowable deflection appears (eq 16)."""
    check_range('omega_1_rad_s', omega_1_rad_s, 0.0, None, low_open=True)
    check_range('trigger_fraction', trigger_fraction, 0.0, 1.0, low_open=True)
    check_range('dl_ratio', dl_ratio, 0.0, 1.0 / trigger_fraction, low_open=True)
    arg = 1.0 - 2.0 * trigger_fraction * dl_ratio
    return math.acos(arg) / omega_1_rad_s


def feasible_dl_band(frequency_ratio: float, trigger_fraction: float = 0.4
                     ) -> tuple[float, float]:
    """The band of DL for which ADL can work (eq 18 with the torque cap A3 = 2 DL <= 1).

    Lower bound (eq 17-18): t* must exceed half a period of the second mode so that the ETFE
    can see it, and t* must come before t2 (DL > trigger fraction). Upper bound: the torque
    cap. The band is empty (low >= high) when the frequency ratio is too small.

    Parameters
    ----------
    frequency_ratio : float
        omega_2 / omega_1 [-], > 1.
    trigger_fraction : float
        Fraction of the allowable deflection that triggers the estimate (0.4) [-].

    Returns
    -------
    (dl_min, dl_max) : tuple of float
        DL must satisfy dl_min < DL <= dl_max.
    """
    check_range('frequency_ratio', frequency_ratio, 1.0, None, low_open=True)
    check_range('trigger_fraction', trigger_fraction, 0.0, 0.5, low_open=True)
    etfe_bound = (1.0 - math.cos(math.pi / frequency_ratio)) / (2.0 * trigger_fraction)
    return max(etfe_bound, trigger_fraction), DL_TORQUE_CAP


def bang_bang_switch_time_s(slew_angle_rad: float, inertia_kg_m2: float, torque_n_m: float
                            ) -> float:
    """Rigid-body time-optimal switch time sqrt(theta_f J / T) [s] (total time is twice it)."""
    check_range('slew_angle_rad', slew_angle_rad, 0.0, None, low_open=True)
    return math.sqrt(slew_angle_rad * inertia_kg_m2 / torque_n_m)
