"""Offline simulation of one maneuver: plant -> DAQ/sensors -> estimator -> controller.

The same core objects the nodes wrap are driven here in chunks: the plant propagates exactly
over as many samples as the command stays constant, the sensors process the chunk, the
t* detector and the controller consume it up to their first trigger, and the loop resumes
from there. Every object is chunk-invariant, so the result equals a sample-by-sample run
(which is what the node graph does), at a fraction of the cost.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .controllers import ControllerStatus, TStarDetector, make_controller
from .estimators import EstimationWindow, FrequencyEstimate, estimate
from .guards import LIMIT_FLAG, LimitMonitor
from .metrics import ManeuverMetrics, maneuver_metrics
from .params import (ESTIMATOR_NAMES, PlantParams, TestbedConfig, check_choice,
                     estimation_window_ends)
from .plant import Plant, modal_model
from .sensors import Measurement, SensorChain

#: A maneuver that has not finished after this long is stopped and flagged ``timeout``.
MAX_MANEUVER_S = 60.0


@dataclass(frozen=True)
class SimulationResult:
    """Signals, decisions and metrics of one simulated maneuver (arrays per sample)."""

    controller: str
    estimator: str | None
    seed: int
    t_s: np.ndarray
    torque_n_m: np.ndarray
    root_moment_n_m: np.ndarray
    hub_angle_rad: np.ndarray
    measured: Measurement
    status: ControllerStatus
    estimate: FrequencyEstimate | None
    metrics: ManeuverMetrics
    omega_1_true_rad_s: float
    plant: PlantParams
    refined_estimate: FrequencyEstimate | None = None
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """The JSON object printed by ``adl-slew simulate --json``."""
        est = self.estimate
        out = {'controller': self.controller, 'estimator': self.estimator, 'seed': self.seed}
        out.update(self.metrics.to_dict())
        out.update({
            'omega_1_true_rad_s': self.omega_1_true_rad_s,
            'omega_1_estimate_rad_s': None if est is None else est.omega_1_rad_s,
            'omega_2_estimate_rad_s': None if est is None else est.omega_2_rad_s,
            'omega_1_refined_rad_s': (None if self.refined_estimate is None
                                      else self.refined_estimate.omega_1_rad_s),
            'omega_1_used_rad_s': self.status.omega_1_rad_s,
            't_star_s': self.status.t_star_s,
            'dl_ratio': self.status.dl_ratio,
            'a3_ratio': self.status.a3_ratio,
            'switch_times_s': list(self.status.switch_times_s),
            'flags': list(self.status.flags),
            'plant_ei_n_m2': self.plant.flexural_rigidity_n_m2,
            'plant_tip_mass_kg': self.plant.tip_mass_kg,
        })
        return out


def table_row(result: SimulationResult, bb: SimulationResult | None) -> dict:
    """``result.summary()`` with the max and residual moments in % of bang-bang ``bb`` on the
    same plant and seed (None without it) and in % of the allowable level (Table 2's columns)."""
    m = result.metrics
    row = result.summary()
    allow = m.allowable_root_moment_n_m
    row['max_pct_of_bang_bang'] = (100 * m.max_root_moment_n_m / bb.metrics.max_root_moment_n_m
                                   if bb else None)
    row['residual_pct_of_bang_bang'] = (100 * m.residual_root_moment_n_m
                                        / bb.metrics.residual_root_moment_n_m if bb else None)
    row['max_pct_of_allowable'] = 100 * m.max_root_moment_n_m / allow
    row['residual_pct_of_allowable'] = 100 * m.residual_root_moment_n_m / allow
    return row


def _concat(parts: list[Measurement]) -> Measurement:
    return Measurement(**{name: np.concatenate([getattr(p, name) for p in parts])
                          for name in ('gauge_v', 'root_moment_n_m', 'hub_angle_rad',
                                       'hub_rate_rad_s')})


def noise_std_n_m(cfg: TestbedConfig) -> float:
    """Moment noise standard deviation the sensors add, incl. ADC quantisation [N m]."""
    s = cfg.sensors
    lsb = (s.adc_max_v - s.adc_min_v) / 2 ** s.adc_bits
    return math.sqrt(s.gauge_noise_v ** 2 + lsb ** 2 / 12.0) / s.gauge_gain_v_per_n_m


def simulate(cfg: TestbedConfig, controller: str = 'adl', estimator: str | None = None,
             plant: PlantParams | None = None, seed: int = 0,
             max_chunk_samples: int = 400) -> SimulationResult:
    """Simulate one maneuver offline and measure it.

    Parameters
    ----------
    cfg : TestbedConfig
        Scenario; ``cfg.plant`` is the model every controller and estimator assumes.
    controller : str
        ``bang_bang``, ``zv``, ``zvd``, ``ei``, ``dl`` or ``adl``.
    estimator : str or None
        Estimator name for ADL (default ``cfg.estimator.name``); ignored otherwise.
    plant : PlantParams or None
        The simulated plant (default: the model itself).
    seed : int
        Seed of the sensor noise.
    max_chunk_samples : int
        Largest chunk; 1 reproduces the sample-by-sample loop of the node graph.
    """
    plant_params = cfg.plant if plant is None else plant
    model = modal_model(cfg.plant)
    dt = cfg.maneuver.dt_s
    sim = Plant(plant_params, dt)
    sensors = SensorChain(cfg.sensors, dt, seed)
    ctrl = make_controller(controller, cfg, model)
    is_adl = controller == 'adl'
    est_name = (estimator or cfg.estimator.name) if is_adl else None
    if est_name is not None:
        check_choice('estimator', est_name, ESTIMATOR_NAMES)
    detector = TStarDetector(cfg.controller.trigger_fraction
                             * cfg.controller.allowable_root_moment_n_m)
    latency = int(round(cfg.controller.estimate_latency_s / dt))
    # Estimator runs: (sample at which the window ends, exclusive) -> estimate, applied
    # `latency` samples later (see estimation_window_ends).
    runs_due: list[int] = []
    to_apply: list[tuple[int, FrequencyEstimate]] = []
    found: FrequencyEstimate | None = None
    refined: FrequencyEstimate | None = None
    failures: list[str] = []

    torques: list[np.ndarray] = []
    truth: list = []
    measured: list[Measurement] = []
    k = 0
    k_max = int(MAX_MANEUVER_S / dt)
    residual_samples = int(round(cfg.maneuver.residual_window_s / dt))
    k_stop = None
    timed_out = False
    monitor = LimitMonitor(cfg.controller.allowable_root_moment_n_m, noise_std_n_m(cfg))
    while k_stop is None or k < k_stop:
        while to_apply and to_apply[0][0] == k:
            ctrl.apply_estimate(to_apply.pop(0)[1])
        limit = max_chunk_samples
        for due in runs_due[:1] + [a for a, _ in to_apply[:1]]:
            limit = min(limit, due - k)
        if k_stop is not None:
            limit = min(limit, k_stop - k)
        torque, n = ctrl.command_run(limit)
        n = min(n, limit)
        states = sim.trajectory(torque, n)
        out = sim.outputs(states[:, :-1])
        snapshot = sensors.snapshot()
        meas = sensors.measure(out.root_moment_n_m, out.hub_angle_rad)
        used = ctrl.observe(meas)
        if is_adl and detector.k_star is None:
            # The controller stops at its own t* (same detector), so both agree on the chunk.
            used = detector.observe(meas.root_moment_n_m[:used])
            if detector.k_star is not None:
                runs_due = estimation_window_ends(detector.k_star, cfg.estimator, dt)
        if used < n:
            sensors.restore(snapshot)
            meas = sensors.measure(out.root_moment_n_m[:used], out.hub_angle_rad[:used])
        sim.state = states[:, used].copy()
        monitor.observe(meas.root_moment_n_m)
        torques.append(np.full(used, torque))
        truth.append((out.hub_angle_rad[:used], out.root_moment_n_m[:used]))
        measured.append(meas)
        k += used
        if runs_due and k == runs_due[0]:
            try:
                result = _estimate(cfg, model, est_name, torques, measured, runs_due.pop(0))
            except ValueError as exc:
                # e.g. a window too short for the estimator: the controller falls back.
                failures.append(str(exc))
                result = None
            if result is not None:
                if found is None:
                    found = result
                else:
                    refined = result
                to_apply.append((k + latency, result))
        if k_stop is None and ctrl.finished:
            k_stop = k + residual_samples
        elif k_stop is None and k >= k_max:
            k_stop = k
            timed_out = True
    torque_all = np.concatenate(torques)
    angle = np.concatenate([a for a, _ in truth])
    moment = np.concatenate([m for _, m in truth])
    t = np.arange(torque_all.size) * dt
    status = ctrl.status()
    if timed_out:
        status = dataclasses.replace(status, flags=status.flags + ('timeout',))
    if failures:
        status = dataclasses.replace(status, flags=status.flags + ('estimator_failed',))
    if monitor.exceeded:
        status = dataclasses.replace(status, flags=status.flags + (LIMIT_FLAG,))
    metrics = maneuver_metrics(t, torque_all, moment, angle, cfg.maneuver.slew_angle_rad,
                               cfg.controller.allowable_root_moment_n_m,
                               cfg.maneuver.residual_window_s)
    return SimulationResult(
        controller=controller, estimator=est_name, seed=seed, t_s=t, torque_n_m=torque_all,
        root_moment_n_m=moment, hub_angle_rad=angle, measured=_concat(measured),
        status=status, estimate=found, metrics=metrics, refined_estimate=refined,
        omega_1_true_rad_s=float(modal_model(plant_params).flexible_omega_rad_s[0]),
        plant=plant_params, extra={'estimator_errors': failures})


def _slice(meas: Measurement, n: int) -> Measurement:
    return Measurement(gauge_v=meas.gauge_v[:n], root_moment_n_m=meas.root_moment_n_m[:n],
                       hub_angle_rad=meas.hub_angle_rad[:n],
                       hub_rate_rad_s=meas.hub_rate_rad_s[:n])


def _estimate(cfg: TestbedConfig, model, name: str, torques, measured, n: int
              ) -> FrequencyEstimate:
    """Run the estimator on samples 0..n-1 (the data up to and including t*)."""
    torque = np.concatenate(torques)[:n]
    moment = np.concatenate([m.root_moment_n_m for m in measured])[:n]
    window = EstimationWindow(torque_n_m=torque, moment_n_m=moment, dt_s=cfg.maneuver.dt_s,
                              noise_std_n_m=noise_std_n_m(cfg))
    return estimate(name, window, model, cfg.estimator)
