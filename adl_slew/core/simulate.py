"""Offline simulation of one maneuver: plant -> DAQ/sensors -> estimator -> controller.

The same core objects the nodes wrap are driven here in chunks: the plant propagates exactly
over as many samples as the command stays constant, the sensors process the chunk, the
t* detector and the controller consume it up to their first trigger, and the loop resumes
from there. Every object is chunk-invariant, so the result equals a sample-by-sample run
(which is what the node graph does), at a fraction of the cost.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .controllers import ControllerStatus
from .estimators import FrequencyEstimate
from .maneuver import ManeuverSession, WindowResult, estimate_window
from .metrics import ManeuverMetrics, maneuver_metrics
from .estimators import check_estimator
from .params import PlantParams, TestbedConfig, estimation_window_ends
from .plant import Plant, modal_model
from .sensors import Measurement, SensorChain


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
            'plant_tip_inertia_kg_m2': self.plant.tip_inertia_kg_m2,
            'plant_hub_inertia_kg_m2': self.plant.hub_inertia_kg_m2,
            'plant_mass_per_length_kg_m': self.plant.mass_per_length_kg_m,
            'plant_damping_ratio': self.plant.damping_ratio,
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
    dt = cfg.maneuver.dt_s
    sim = Plant(plant_params, dt)
    sensors = SensorChain(cfg.sensors, dt, seed)
    session = ManeuverSession(cfg, controller)
    est_name = (estimator or cfg.estimator.name) if session.is_adl else None
    if est_name is not None:
        check_estimator(est_name, 'estimator')
    results: list[WindowResult] = []
    torques: list[np.ndarray] = []
    truth: list = []
    measured: list[Measurement] = []
    while not session.done:
        k = session.k_commanded
        for _ in session.due_windows(k):
            # The window ended `latency` samples ago: its data are all measured.
            result = session.schedule.run(est_name, np.concatenate(torques),
                                          np.concatenate([m.root_moment_n_m for m in measured]))
            results.append(result)
            session.apply(result.estimate)
        torque, n = session.command_run(max_chunk_samples)
        states = sim.trajectory(torque, n)
        out = sim.outputs(states[:, :-1])
        hub_angle, root_moment = out.hub_angle_rad, out.root_moment_n_m
        snapshot = sensors.snapshot()
        meas = sensors.measure(root_moment, hub_angle)
        used = session.observe(meas)
        if used < n:
            sensors.restore(snapshot)
            meas = sensors.measure(root_moment[:used], hub_angle[:used])
        session.commanded(used)
        sim.state = states[:, used].copy()
        torques.append(np.full(used, torque))
        truth.append((hub_angle[:used], root_moment[:used]))
        measured.append(meas)
    torque_all = np.concatenate(torques)
    angle = np.concatenate([a for a, _ in truth])
    moment = np.concatenate([m for _, m in truth])
    t = np.arange(torque_all.size) * dt
    metrics = maneuver_metrics(t, torque_all, moment, angle, cfg.maneuver.slew_angle_rad,
                               cfg.controller.allowable_root_moment_n_m,
                               cfg.maneuver.residual_window_s)
    found = [r.estimate for r in results if r.estimate is not None]
    return SimulationResult(
        controller=controller, estimator=est_name, seed=seed, t_s=t, torque_n_m=torque_all,
        root_moment_n_m=moment, hub_angle_rad=angle, measured=_concat(measured),
        status=session.status(), estimate=found[0] if found else None, metrics=metrics,
        refined_estimate=found[-1] if len(found) > 1 else None,
        omega_1_true_rad_s=float(modal_model(plant_params).flexible_omega_rad_s[0]),
        plant=plant_params, extra={'estimator_errors': [r.error for r in results if r.error],
                                   'estimator_time_s': math.fsum(r.compute_time_s
                                                                 for r in results)})


#: t* of the extra warm-up windows, relative to the model's own: where t* falls on plants
#: from EI x 0.6 (about 1.3) to x 1.4 (about 0.9), the band the ADL figures cover [-].
WARM_UP_K_STAR_RATIOS = (0.85, 0.95, 1.05, 1.15, 1.25, 1.35)


def warm_up_estimator(cfg: TestbedConfig, estimator: str | None = None) -> float:
    """Run the estimator the way a maneuver will, once, before the first maneuver.

    An estimator's first call in a process costs far more than the later ones: measured in
    a fresh process, the t* window 22-53 ms against 1.5-2.7 ms, the last refinement 15-30 ms
    against 5-11 ms (code paths run for the first time, and ``model_fit``'s grid kernels,
    cached per window length and grid). A node that estimates on its first maneuver cold
    misses the ``controller.estimate_latency_s`` (15 ms) it is modelled with. This runs
    ``simulate`` of ADL on the model (``cfg.plant``, seed 0), then the estimator on the
    windows of a t* at each of :data:`WARM_UP_K_STAR_RATIOS` x the model's (from the same
    data), so that the windows of plants in that band find their kernels cached. Results do
    not depend on it (the kernels are the same values, computed once).

    Returns
    -------
    float
        Wall time it took [s].

    Raises
    ------
    ValueError
        If the configuration cannot fly ADL on its own model.
    """
    t0 = time.perf_counter()
    result = simulate(cfg, 'adl', estimator=estimator, seed=0)
    name = result.estimator
    dt = cfg.maneuver.dt_s
    k_star = result.status.t_star_s
    if k_star is not None:
        moment = result.measured.root_moment_n_m
        ends = sorted({n for ratio in WARM_UP_K_STAR_RATIOS
                       for n in estimation_window_ends(int(round(ratio * k_star / dt)),
                                                       cfg.estimator, dt)
                       if n <= moment.size})
        for n in ends:
            try:
                estimate_window(cfg, name, result.torque_n_m, moment, n)
            except ValueError:
                pass  # a window this estimator refuses: so would it in a maneuver
    return time.perf_counter() - t0
