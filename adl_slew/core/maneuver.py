"""One maneuver, as the offline simulation, the controller node and the estimator node run it.

Two small classes hold every rule of a maneuver that is not the physics or the command
generator itself, so that :func:`adl_slew.core.simulate.simulate`, the ``adl_controller`` and
``etfe_estimator`` nodes and the offline estimation of a recording drive the same code:

:class:`EstimationSchedule` (the estimator's side)
    t* detection on the measured root moment (step 1 of Sec. II.C) and the windows the
    estimator runs on (:func:`~adl_slew.core.params.estimation_window_ends`): the first ends
    just after t*, the refinements later. :func:`estimate_window` is the one place an
    estimation window is built from a maneuver's torque and moment.
:class:`ManeuverSession` (the controller's side)
    The command generator, the latency model of the estimates (the estimate of the window
    ending at sample n is applied before the command of sample n + L, L =
    ``controller.estimate_latency_s``, ``last_estimate_latency_s`` for the last refinement),
    the limit monitor, the stop rule (the maneuver ends
    ``maneuver.residual_window_s`` after the command has gone to zero for good, or after
    :data:`MAX_MANEUVER_S`, flag ``timeout``) and the flags of the run
    (``estimator_failed``, ``limit_exceeded`` or ``limit_unverified``, ``timeout``).

Both consume measurements in chunks of any size with the same result (a chunk stops at the
first sample that changes a decision), so a sample-by-sample node and the chunked simulation
agree exactly.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from . import dl
from .controllers import ControllerStatus, TStarDetector, make_controller
from .estimators import EstimationWindow, FrequencyEstimate, check_estimator, estimate
from .guards import LIMIT_FLAG, RESIDUAL_FLAG, UNVERIFIED_FLAG, LimitMonitor, ResidualMonitor
from .params import TestbedConfig, estimation_window_ends, estimation_window_latencies_s
from .plan import Planner, TorquePlan
from .plant import modal_model
from .sensors import Measurement

#: A maneuver that has not finished after this long is stopped and flagged ``timeout`` [s].
MAX_MANEUVER_S = 60.0
#: Lockstep: the plant runs at most this far ahead of the controller's last observed sample,
#: a quarter of the streams' history (a reliable KEEP_LAST reader drops what it has not taken
#: when its history is full, acknowledged or not) [samples].
MAX_AHEAD_SAMPLES = 250


def noise_std_n_m(cfg: TestbedConfig) -> float:
    """Moment noise standard deviation the sensors add, incl. ADC quantisation [N m]."""
    s = cfg.sensors
    lsb = (s.adc_max_v - s.adc_min_v) / 2 ** s.adc_bits
    return math.sqrt(s.gauge_noise_v ** 2 + lsb ** 2 / 12.0) / s.gauge_gain_v_per_n_m


def trigger_detector(cfg: TestbedConfig) -> TStarDetector:
    """The t* detector of a maneuver: |moment| >= ``trigger_fraction`` x allowable."""
    ctl = cfg.controller
    return TStarDetector(ctl.trigger_fraction * ctl.allowable_root_moment_n_m)


def check_adl_feasible(cfg: TestbedConfig) -> None:
    """Refuse a trigger fraction that leaves ADL no feasible DL (eq 18) for the model.

    The core refuses ``controller.dl_ratio`` outside (0, 0.5] (the torque cap A3 = 2 DL <= 1,
    the band of the traditional DL shaper); ADL needs more: a DL above the trigger fraction
    and above the bound of eqs (17)-(18) for the model's frequency ratio.

    Raises
    ------
    ValueError
        Naming ``controller.trigger_fraction``, its value and the allowed range.
    """
    ctl = cfg.controller
    omega = modal_model(cfg.plant).flexible_omega_rad_s
    if omega.size < 2:
        return
    ratio = float(omega[1] / omega[0])
    low, high = (dl.feasible_dl_band(ratio, ctl.trigger_fraction)
                 if ctl.trigger_fraction <= 0.5 else (ctl.trigger_fraction, 0.5))
    if not low < high:
        smallest = (1.0 - math.cos(math.pi / ratio)) / (2.0 * dl.DL_TORQUE_CAP)
        raise ValueError(
            f'controller.trigger_fraction = {ctl.trigger_fraction!r} leaves no feasible DL '
            f'for adl (eq 18: DL in ({low:.4g}, {high:.4g}] is empty for omega_2/omega_1 = '
            f'{ratio:.4g}); allowed range ({smallest:.4g}, 0.5)')


def estimate_window(cfg: TestbedConfig, estimator: str, torque_n_m, moment_n_m, n: int
                    ) -> FrequencyEstimate:
    """Run ``estimator`` on samples 0..n-1 of a maneuver (the data up to the window's end).

    Raises
    ------
    ValueError
        If the estimator refuses the window (e.g. too short).
    """
    window = EstimationWindow(torque_n_m=np.asarray(torque_n_m[:n], dtype=float),
                              moment_n_m=np.asarray(moment_n_m[:n], dtype=float),
                              dt_s=cfg.maneuver.dt_s, noise_std_n_m=noise_std_n_m(cfg))
    return estimate(estimator, window, modal_model(cfg.plant), cfg.estimator)


def window_name(index: int) -> str:
    """Name of estimator window number ``index`` (0: ``initial``, then ``refined_1``, ...)."""
    return 'initial' if index == 0 else f'refined_{index}'


@dataclass(frozen=True)
class WindowResult:
    """One estimator run on a window of a maneuver.

    Attributes
    ----------
    window : str
        ``initial``, ``refined_1``, ... (:func:`window_name`).
    n_samples : int
        Window length (samples 0..n-1 from the maneuver start) [-].
    estimate : FrequencyEstimate or None
        The result (None if the estimator refused the window).
    error : str or None
        The estimator's message when it failed.
    compute_time_s : float
        Wall time of the estimator call [s].
    """

    window: str
    n_samples: int
    estimate: FrequencyEstimate | None
    error: str | None
    compute_time_s: float


class EstimationSchedule:
    """t* detection and the estimation windows of one maneuver (the estimator's side).

    Parameters
    ----------
    cfg : TestbedConfig
        The run's configuration (trigger level, windows).
    """

    def __init__(self, cfg: TestbedConfig):
        self.cfg = cfg
        self.detector = trigger_detector(cfg)
        #: Window ends (exclusive) not yet run, in order; known from t* on.
        self.due: list[int] = []
        self.runs = 0

    @property
    def k_star(self) -> int | None:
        """The t* sample, once found."""
        return self.detector.k_star

    def observe(self, root_moment_n_m) -> int:
        """Consume measured moments up to and including t*; return how many were consumed."""
        if self.detector.k_star is not None:
            return np.asarray(root_moment_n_m).size
        used = self.detector.observe(root_moment_n_m)
        if self.detector.k_star is not None:
            self.due = estimation_window_ends(self.detector.k_star, self.cfg.estimator,
                                              self.cfg.maneuver.dt_s)
        return used

    def run(self, estimator: str, torque_n_m, moment_n_m) -> WindowResult:
        """Run the next due window on the maneuver's data (which must cover it)."""
        n = self.due.pop(0)
        name = window_name(self.runs)
        self.runs += 1
        t0 = time.perf_counter()
        try:
            result, error = estimate_window(self.cfg, estimator, torque_n_m, moment_n_m, n), None
        except ValueError as exc:
            result, error = None, str(exc)
        return WindowResult(name, n, result, error, time.perf_counter() - t0)

    def fail_remaining(self, reason: str) -> list[WindowResult]:
        """Give up the windows not yet run (the data cannot cover them): their failures."""
        out = []
        while self.due:
            out.append(WindowResult(window_name(self.runs), self.due.pop(0), None, reason, 0.0))
            self.runs += 1
        return out


def run_estimates(cfg: TestbedConfig, estimator: str, torque_n_m, moment_n_m) -> tuple:
    """t* and the estimator runs on every window a recorded maneuver covers.

    Returns
    -------
    tuple
        ``(k_star, [WindowResult, ...])``; ``k_star`` is None if the moment never reached the
        trigger level (then there is no window).
    """
    check_estimator(estimator, 'estimator')
    schedule = EstimationSchedule(cfg)
    schedule.observe(np.asarray(moment_n_m))
    available = min(len(torque_n_m), len(moment_n_m))
    out = []
    while schedule.due and schedule.due[0] <= available:
        out.append(schedule.run(estimator, torque_n_m, moment_n_m))
    return schedule.k_star, out


class ManeuverSession:
    """The controller's side of one maneuver (see the module docstring).

    The caller alternates :meth:`command_run` (the torque of the next samples) and
    :meth:`observe` (their measurements), handing over estimates with :meth:`apply` before
    the command of each sample :meth:`due_windows` names.

    Parameters
    ----------
    cfg : TestbedConfig
        Scenario; ``cfg.plant`` is the model.
    controller : str
        Command generator name.
    """

    def __init__(self, cfg: TestbedConfig, controller: str):
        self.cfg = cfg
        self.name = controller
        self.is_adl = controller == 'adl'
        rate = cfg.maneuver.sample_rate_hz
        model = modal_model(cfg.plant)
        self.ctrl = make_controller(controller, cfg, model)
        if self.is_adl:
            check_estimator(cfg.estimator.name)
        ctl = cfg.controller
        self.schedule = EstimationSchedule(cfg)
        #: Modelled latency of each window, in window order [samples].
        self.latencies = [int(round(s * rate))
                          for s in estimation_window_latencies_s(cfg.estimator, ctl)]
        self.residual = int(round(cfg.maneuver.residual_window_s * rate))
        self.k_max = int(MAX_MANEUVER_S * rate)
        self.k_commanded = 0
        self.k_observed = 0
        self.k_stop: int | None = None
        self.timed_out = False
        self.failed = False
        self.windows: list[int] = []
        #: {window end n: the sample its estimate is applied before} (known from t* on).
        self._due: dict[int, int] = {}
        self.applied: list[FrequencyEstimate] = []
        # The long mean's crest ratio at the model's first flexible mode.
        omegas = model.flexible_omega_rad_s
        self.limit = LimitMonitor(
            ctl.allowable_root_moment_n_m, noise_std_n_m(cfg),
            omega_rad_s=float(omegas[0]), dt_s=cfg.maneuver.dt_s)
        #: The residual vibration measured over the residual window (flag ``residual_exceeded``).
        self.residual_check = ResidualMonitor(
            ctl.allowable_root_moment_n_m, ctl.residual_tolerance_ratio, omegas[:3],
            cfg.maneuver.dt_s, self.residual)

    @property
    def done(self) -> bool:
        """Whether every sample of the maneuver (command and residual window) was observed."""
        return self.k_stop is not None and self.k_observed >= self.k_stop

    def due_at(self, n: int) -> int | None:
        """The sample before whose command the estimate of the window ending at ``n`` is
        applied: n + its modelled latency (``controller.estimate_latency_s``, or
        ``last_estimate_latency_s`` for the last refinement); None for a window this
        maneuver does not have (or not yet: before t*)."""
        return self._due.get(n)

    def due_windows(self, k: int) -> list[int]:
        """Estimator windows whose result must be applied before the command of sample k."""
        return [n for n, due in self._due.items() if due == k]

    def next_due(self) -> int | None:
        """The next sample after the one to command before whose command an estimate is due
        (None: none is)."""
        # Strictly after: the estimates due at the sample being commanded were applied
        # before it; taking one of those would let the run pass the next one.
        later = [due for due in self._due.values() if due > self.k_commanded]
        return min(later) if later else None

    def apply(self, estimate: FrequencyEstimate | None) -> None:
        """Hand an estimate (None: the estimator failed) to the generator."""
        if estimate is None:
            self.failed = True
            return
        self.applied.append(estimate)
        self.ctrl.apply_estimate(estimate)

    def command_run(self, max_samples: int) -> tuple[float, int]:
        """Torque of the next sample and for how many samples it holds (<= ``max_samples``,
        never past an estimate due or the end of the maneuver)."""
        limit = max_samples
        due = self.next_due()
        if due is not None:
            limit = min(limit, due - self.k_commanded)
        if self.k_stop is not None:
            limit = min(limit, max(1, self.k_stop - self.k_commanded))
        torque, n = self.ctrl.command_run(limit)
        return torque, min(n, limit)

    def commanded(self, n: int) -> None:
        """Note that the next ``n`` samples were commanded."""
        self.k_commanded += n

    def observe(self, measurement: Measurement) -> int:
        """Feed the measurements of the next samples; return how many were consumed.

        A chunk stops after the first sample that changes a decision (the generator's
        triggers, t*) and at the end of the maneuver.
        """
        moment = np.asarray(measurement.root_moment_n_m)
        if self.k_stop is not None:
            moment = moment[:max(0, self.k_stop - self.k_observed)]
        used = self.ctrl.observe(_head(measurement, moment.size))
        if self.is_adl and self.schedule.k_star is None:
            # The generator stops at its own t* (the same detector), so both agree; unless it
            # no longer looks for one (half the slew reached first, ``no_trigger``): the
            # estimator's t* then only starts windows whose estimates it ignores, and must
            # not cut a chunk the generator has consumed.
            seen = self.schedule.observe(moment[:used])
            if 'no_trigger' not in self.ctrl.flags:
                used = seen
            if self.schedule.k_star is not None:
                self.windows = [n for n in self.schedule.due]
                self._due = {n: n + latency for n, latency in zip(self.windows, self.latencies)}
        self.limit.observe(moment[:used])
        if self.k_stop is not None:
            # The residual window: every sample after the command ended for good.
            self.residual_check.observe(moment[:used])
        self.k_observed += used
        if self.k_stop is None and self.ctrl.finished:
            self.k_stop = self.k_observed + self.residual
        elif self.k_stop is None and self.k_observed >= self.k_max:
            self.k_stop = self.k_observed
            self.timed_out = True
        return used

    def status(self, extra_flags: tuple = ()) -> ControllerStatus:
        """The generator's status with the run's own flags (and ``extra_flags``) added.

        The limit monitor's flag is ``limit_exceeded`` when the limit was exceeded, else
        ``limit_unverified`` when it could not be verified (never both: an exceeded limit
        says more). ``residual_exceeded`` once the residual measured over the residual
        window (:class:`~adl_slew.core.guards.ResidualMonitor`, its first 2 s) is above
        ``controller.residual_tolerance_ratio``.
        """
        status = self.ctrl.status()
        limit = (LIMIT_FLAG if self.limit.exceeded
                 else UNVERIFIED_FLAG if self.limit.unverified else None)
        extra = (('timeout',) if self.timed_out else ()) + (
            ('estimator_failed',) if self.failed else ()) + (
            (limit,) if limit else ()) + (
            (RESIDUAL_FLAG,) if self.residual_check.exceeded else ()) + tuple(extra_flags)
        return dataclasses.replace(status, flags=tuple(status.flags) + extra)


def _head(measurement: Measurement, n: int) -> Measurement:
    if np.asarray(measurement.root_moment_n_m).size == n:
        return measurement
    return Measurement(gauge_v=measurement.gauge_v[:n],
                       root_moment_n_m=measurement.root_moment_n_m[:n],
                       hub_angle_rad=measurement.hub_angle_rad[:n],
                       hub_rate_rad_s=measurement.hub_rate_rad_s[:n])


class PlanningSession(ManeuverSession):
    """A maneuver whose commands go out as time-stamped torque plans (the graph's controller).

    Feed the measurements in sample order with :meth:`step`; each call returns the plan
    revision to publish (None: the published plan holds). The driver executes the plans on
    its own clock; as long as each revision reaches it before its first sample, it executes
    exactly the generator's commands, so the run equals :func:`~adl_slew.core.simulate.simulate`.

    Parameters
    ----------
    cfg : TestbedConfig
        Scenario; ``cfg.plant`` is the model.
    controller : str
        Command generator name.
    """

    def __init__(self, cfg: TestbedConfig, controller: str):
        super().__init__(cfg, controller)
        self.lead = int(round(cfg.controller.plan_lead_s * cfg.maneuver.sample_rate_hz))
        self.planner = Planner(modal_model(cfg.plant), cfg.plant, cfg.maneuver.dt_s)
        # A model that predicts a decision early would make a new plan at every sample:
        # at most every half lead (any change it implies lies at least the lead ahead).
        self.replan_interval = max(1, self.lead // 2)
        #: Samples observed more than the lead behind the driver's clock (real time).
        self.behind_samples = 0
        # Whether the driver applied another torque than the generator's at the last sample.
        self._off_command = False

    def first_plan(self) -> TorquePlan:
        """The complete plan from sample 0, before any measurement."""
        return self.planner.revision(self.ctrl, 0)

    def step(self, measurement: Measurement, applied_torque_n_m: float | None = None,
             clock_sample: int | None = None) -> TorquePlan | None:
        """Observe the measurement of the next sample (after applying the estimates due at it,
        see :meth:`due_windows`); return the revision to publish, if any.

        Parameters
        ----------
        measurement : Measurement
            The next sample's measurement (sample :attr:`k_observed`).
        applied_torque_n_m : float, optional
            The torque the driver reports it applied over the sample; the plans are flown
            from the state it gives (the command's torque when it is None or not finite,
            and always in lockstep, where the two are equal).
        clock_sample : int, optional
            Real time: the next sample the driver executes, by the caller's clock. A
            controller more than the lead behind it (:attr:`behind_samples` counts those
            samples) replans only on its generator's own decisions, as any other revision
            would be late anyway (:meth:`Planner.revision`). None (offline, lockstep): the
            driver's clock is the controller's own.

        When the driver comes back to the generator's command after applying another torque
        (a revision that reached it late, applied from its arrival), the ADL generator
        re-times its hold for the first coast the driver really executed
        (:meth:`~adl_slew.core.controllers.AdlController.adopt_executed`).
        """
        k = self.k_observed
        behind = clock_sample is not None and int(clock_sample) - k > self.lead
        self.behind_samples += behind
        torque, _ = self.ctrl.command_run(1)
        off = self._off_command
        if applied_torque_n_m is not None and math.isfinite(applied_torque_n_m):
            self.planner.executed(float(applied_torque_n_m), 1, commanded=torque)
            off = float(applied_torque_n_m) != torque
        elif off and self.planner.history:
            # Not known (a lost sample, filled): while the driver is off the command, the
            # best guess is that it still applies what it did.
            self.planner.executed(self.planner.history[-1][0], 1)
        else:
            self.planner.executed(torque, 1)
        if self._off_command and not off and hasattr(self.ctrl, 'adopt_executed'):
            # The driver is back on the generator's command after a late revision: the
            # generator re-times what is still ahead for what the driver executed.
            self.ctrl.adopt_executed(self._executed_steps(), k)
        self._off_command = off
        self.commanded(1)
        self.observe(measurement)
        if self.done:
            return None
        return self.planner.revision(self.ctrl, k + 1, self.replan_interval,
                                     follow_prediction=not behind)

    def _executed_steps(self) -> list[tuple[int, float]]:
        """The torque steps the driver executed after sample 0 (sample, step / T_max)."""
        steps, sample, level = [], 0, 0.0
        torque_max = self.cfg.plant.max_torque_n_m
        for torque, n in self.planner.history:
            if sample > 0:
                steps.append((sample, (torque - level) / torque_max))
            sample, level = sample + n, torque
        return steps

    @property
    def deciding(self) -> bool:
        """Whether the generator may still change its command (on data not yet seen)."""
        return self.ctrl.decision_key() is not None and getattr(self.ctrl, 'end_sample',
                                                                None) is None

    def final_until(self) -> int:
        """How far the lockstep plant may run: samples before this one are final (the plan
        will not change them), and it stays within :data:`MAX_AHEAD_SAMPLES` of the last
        sample observed (the 1 kHz readers' histories must not be overrun)."""
        end = self.k_stop
        if end is None:
            plan_end = self.planner.published.end() if self.planner.published else 0
            end = min(plan_end + self.residual, self.k_max)
        if self.deciding:
            end = min(end, self.k_observed + self.lead)
        return min(end, self.k_observed + MAX_AHEAD_SAMPLES)
