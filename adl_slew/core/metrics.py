"""Maneuver metrics with explicit definitions (the paper's Table 2 made precise).

Definitions, all on the root bending moment of the run (the plant's true moment offline; the
calibrated measurement when only a recording is available):

- ``max_root_moment_n_m``: max |M| over the whole maneuver, from t = 0 to the end of the
  command (the last sample of non-zero torque);
- ``max_root_moment_accel_n_m``: max |M| over the accelerating half, t < end / 2;
- ``residual_root_moment_n_m``: max |M| in the residual window after the end of the command
  (3 s by default, ``maneuver.residual_window_s``); NaN when the run holds no sample of that
  window (a maneuver stopped before its command ended, e.g. on timeout), never 0;
- ratios to the allowable moment (``*_ratio``), and to bang-bang on the same plant when
  supplied;
- ``maneuver_time_s``: the end of the command (time of the last switch);
- ``final_angle_error_rad``: mean hub angle over the residual window minus theta_f (the mean
  removes the residual vibration);
- ``overshoot_rad``: max(0, max hub angle - theta_f) over the whole run.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class ManeuverMetrics:
    """Table 2 quantities of one run (see the module docstring for the definitions)."""

    allowable_root_moment_n_m: float
    max_root_moment_n_m: float
    max_root_moment_accel_n_m: float
    residual_root_moment_n_m: float
    max_root_moment_ratio: float
    residual_ratio: float
    maneuver_time_s: float
    final_angle_error_rad: float
    overshoot_rad: float

    def to_dict(self) -> dict:
        """Plain dict with the field names as keys."""
        return asdict(self)


def end_of_command_s(t_s: np.ndarray, torque_n_m: np.ndarray) -> float:
    """Time at which the last non-zero torque sample ends [s] (0 if none)."""
    nonzero = np.flatnonzero(np.asarray(torque_n_m) != 0.0)
    if nonzero.size == 0:
        return 0.0
    dt = float(t_s[1] - t_s[0]) if len(t_s) > 1 else 0.0
    return float(t_s[nonzero[-1]]) + dt


def maneuver_metrics(t_s: np.ndarray, torque_n_m: np.ndarray, root_moment_n_m: np.ndarray,
                     hub_angle_rad: np.ndarray, slew_angle_rad: float,
                     allowable_root_moment_n_m: float, residual_window_s: float,
                     end_time_s: float | None = None) -> ManeuverMetrics:
    """Compute :class:`ManeuverMetrics` from sampled signals of one run.

    Parameters
    ----------
    t_s : np.ndarray
        Sample times from the maneuver start [s].
    torque_n_m, root_moment_n_m, hub_angle_rad : np.ndarray
        Applied torque [N m], root bending moment [N m] and hub angle [rad] per sample.
    slew_angle_rad : float
        Desired slew theta_f [rad].
    allowable_root_moment_n_m : float
        Allowable root moment [N m].
    residual_window_s : float
        Residual window after the end of the command [s].
    end_time_s : float, optional
        End of the command [s]; by default the end of the last non-zero torque sample.
    """
    t = np.asarray(t_s, dtype=float)
    moment = np.abs(np.asarray(root_moment_n_m, dtype=float))
    angle = np.asarray(hub_angle_rad, dtype=float)
    end = end_of_command_s(t, torque_n_m) if end_time_s is None else float(end_time_s)
    during = t < end
    accel = t < 0.5 * end
    residual = (t >= end) & (t < end + residual_window_s)

    def peak(mask, empty=0.0):
        return float(moment[mask].max()) if np.any(mask) else empty

    max_m = peak(during)
    # No sample after the command: the residual is unknown, not zero.
    res_m = peak(residual, math.nan)
    final = float(angle[residual].mean()) if np.any(residual) else float(angle[-1])
    return ManeuverMetrics(
        allowable_root_moment_n_m=float(allowable_root_moment_n_m),
        max_root_moment_n_m=max_m, max_root_moment_accel_n_m=peak(accel),
        residual_root_moment_n_m=res_m,
        max_root_moment_ratio=max_m / allowable_root_moment_n_m,
        residual_ratio=res_m / allowable_root_moment_n_m, maneuver_time_s=end,
        final_angle_error_rad=final - slew_angle_rad,
        overshoot_rad=max(0.0, float(angle.max()) - slew_angle_rad))


def worst(values) -> float:
    """The largest of ``values``; NaN if any is NaN or None (an unknown value is not hidden
    behind the known ones)."""
    values = list(values)
    if any(v is None or math.isnan(v) for v in values):
        return math.nan
    return max(values)
