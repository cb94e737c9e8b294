"""Command generators: bang-bang, ZV/ZVD/EI-shaped bang-bang, traditional DL and ADL.

Every generator has the same sample-synchronous interface, used by the offline simulation (in
chunks) and by the controller node (one sample at a time), with the same results:

- ``command_run(max_samples) -> (torque_n_m, n)``: the torque for the next sample and for how
  many samples it stays so, given the measurements observed so far;
- ``observe(measurement) -> consumed``: feed measurements of the following samples; the
  generator stops after the first sample that changes its plan (a trigger) and says how many
  it consumed. The command for sample k depends on measurements up to k - 1 (one sample of
  computation delay, as on the real testbed).

Grid rounding rule: switch times computed from frequencies (t2, t3, the half period of
eq 15) are rounded to the nearest sample; A3 and t3 are then recomputed from the rounded t2
(:func:`~adl_slew.core.dl.first_half_from_t2`, or with ADL's first-coast pulse
:func:`~adl_slew.core.dl.hold_from_phasor`) so that the vibration cancellation is exact
for the switches that really happen. Durations copied by symmetry (eqs 12-13, 15) are copied
in samples, so the torque integral of a rest-to-rest command is exactly zero. Bang-bang
rounds its switch time up to the grid and lowers the torque so the rigid slew is exact.
"""
from __future__ import annotations

import cmath
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from . import dl
from .estimators import FrequencyEstimate, model_mismatch
from .params import TestbedConfig, check_choice
from .plant import ModalModel
from .sensors import Measurement
from .shapers import SHAPERS, convolve_on_grid

#: ADL phases in order; torque level of each in units of T_max (A3 for the hold phases).
ADL_PHASES = ('accel', 'coast_1', 'hold', 'coast_mid', 'decel_hold', 'coast_2', 'decel',
              'done')
NO_TRIGGER_DECEL = 'no_trigger_decel'
# First-mode residual of the first half, relative to the hold, below which the mid coast stays
# pi / w: grid rounding leaves ~0.3 %.
_MID_CORRECTION_MIN = 0.01
#: A hold within this fraction of its target level, with a first-mode residual as small, is
#: left as it is (the gain's own uncertainty is larger).
_HOLD_CORRECTION_MIN = 0.005
#: Step of the search for the first correction step's sample [samples].
_HOLD_SEARCH_STEP = 40
#: Spacing of the samples on which a correction's first-mode peak is evaluated [samples]; the
#: mode's period is ~860 samples, so the peak is missed by < 1e-4 of its amplitude.
_PEAK_GRID = 4
#: How far ahead a hold correction predicts t4 [samples at 1 kHz: 3 s].
_T4_HORIZON = 3000
#: A second-mode residual of the first half (units of a full-torque step's mode-2 static
#: deflection) below which the hold gets no mode-2 pulse; the first coast leaves 0.13-0.21
#: on the model, 0.6-0.9 on a hub x 1.2 (omega_2 of the t* estimate off by 8-13 %).
_MODE2_PULSE_MIN = 0.05


@dataclass(frozen=True)
class ControllerStatus:
    """What a command generator has decided so far (published as the controller status).

    Attributes
    ----------
    controller : str
        Generator name.
    phase : str
        Current phase (ADL phases, or ``running``/``done`` for open-loop commands).
    sample : int
        Index of the next sample to command.
    switch_times_s : tuple of float
        Switch times known so far, t1 = 0 first [s].
    dl_ratio, a3_ratio : float or None
        Deflection limit and third-impulse amplitude in use [-].
    omega_1_rad_s : float or None
        First-mode frequency the shaper uses [rad/s].
    t_star_s : float or None
        Time the moment reached the trigger level [s].
    flags : tuple of str
        Exceptional events: ``estimate_late``, ``estimate_rejected``, ``fallback_model``,
        ``no_trigger``, ``dl_capped``, ``a3_capped``, ``estimate_after_commit``,
        ``estimate_refined``, ``estimate_early_ignored``, ``estimator_failed``, ``timeout``,
        ``model_mismatch`` (a refinement found the plant's static gain or mode ratio at odds
        with the model beyond what the noise explains; its identified omega_1 is used),
        ``first_half_retimed`` (real time: the hold re-timed for a first coast the driver
        executed late, :meth:`AdlController.adopt_executed`).
    finished : bool
        True once the command is zero for good.
    end_time_s : float or None
        Time from which the command is zero for good [s].
    """

    controller: str
    phase: str
    sample: int
    switch_times_s: tuple
    dl_ratio: float | None
    a3_ratio: float | None
    omega_1_rad_s: float | None
    t_star_s: float | None
    flags: tuple
    finished: bool
    end_time_s: float | None


class TStarDetector:
    """Finds t*: the first sample at which |root moment| reaches the trigger level (step 1)."""

    def __init__(self, level_n_m: float):
        self.level_n_m = float(level_n_m)
        self.sample = 0
        self.k_star: int | None = None

    def observe(self, root_moment_n_m: np.ndarray) -> int:
        """Consume samples up to and including the trigger sample; return how many."""
        moment = np.asarray(root_moment_n_m)
        if self.k_star is not None:
            self.sample += moment.size
            return moment.size
        hits = np.flatnonzero(np.abs(moment) >= self.level_n_m)
        if hits.size == 0:
            self.sample += moment.size
            return moment.size
        self.k_star = self.sample + int(hits[0])
        self.sample += int(hits[0]) + 1
        return int(hits[0]) + 1


def _run_length(values: np.ndarray) -> int:
    """Number of leading samples equal to the first."""
    change = np.flatnonzero(values != values[0])
    return int(change[0]) if change.size else int(values.size)


class SampledCommand:
    """An open-loop command given as one torque per sample, zero afterwards."""

    def __init__(self, name: str, torque_n_m: np.ndarray, dt_s: float):
        self.name = name
        self.torque_n_m = np.asarray(torque_n_m, dtype=float)
        self.dt_s = dt_s
        self.sample = 0
        change = np.flatnonzero(np.diff(np.concatenate([[0.0], self.torque_n_m, [0.0]])))
        self._switch_samples = change

    def command_run(self, max_samples: int) -> tuple[float, int]:
        """Torque for the next sample and how long it lasts (see module docstring)."""
        k = self.sample
        if k >= self.torque_n_m.size:
            return 0.0, max_samples
        ahead = self.torque_n_m[k:k + max_samples]
        return float(ahead[0]), _run_length(ahead)

    def observe(self, measurement: Measurement) -> int:
        """Open loop: every measurement is consumed and changes nothing."""
        n = int(np.asarray(measurement.root_moment_n_m).size)
        self.sample += n
        return n

    @property
    def finished(self) -> bool:
        """True once the command is zero for good."""
        return self.sample >= self.torque_n_m.size

    def decision_key(self) -> object:
        """What the generator has decided about its future command: open loop, nothing."""
        return None

    def status(self) -> ControllerStatus:
        """Current status; the switch times are those of the whole command."""
        return ControllerStatus(
            controller=self.name, phase='done' if self.finished else 'running',
            sample=self.sample,
            switch_times_s=tuple(float(k) * self.dt_s for k in self._switch_samples),
            dl_ratio=None, a3_ratio=None, omega_1_rad_s=None, t_star_s=None, flags=(),
            finished=self.finished, end_time_s=self.torque_n_m.size * self.dt_s)


def bang_bang_torque(cfg: TestbedConfig, model: ModalModel) -> np.ndarray:
    """Rigid-body time-optimal bang-bang torque on the sample grid [N m per sample].

    The switch time sqrt(theta_f J / T) is rounded up to N samples and the torque lowered to
    theta_f J / (N dt)^2 <= T_max, so the rigid slew is exactly theta_f.
    """
    dt = cfg.maneuver.dt_s
    inertia = model.rigid_inertia_kg_m2
    t_switch = dl.bang_bang_switch_time_s(cfg.maneuver.slew_angle_rad, inertia,
                                          cfg.plant.max_torque_n_m)
    n = int(math.ceil(t_switch / dt - 1e-9))
    torque = cfg.maneuver.slew_angle_rad * inertia / (n * dt) ** 2
    return np.concatenate([np.full(n, torque), np.full(n, -torque)])


def _shaper_for(name: str, cfg: TestbedConfig, omega_rad_s: float):
    """The shaper ``name`` at the model's frequency and damping; its other design parameters
    are the ``controller.<name>_<parameter>`` settings (e.g. ``ei_vtol_ratio``)."""
    prefix = name + '_'
    options = {f.name[len(prefix):]: getattr(cfg.controller, f.name)
               for f in dataclasses.fields(cfg.controller) if f.name.startswith(prefix)}
    return SHAPERS[name](omega_rad_s, cfg.plant.damping_ratio, **options)


def dl_torque(cfg: TestbedConfig, model: ModalModel) -> np.ndarray:
    """Traditional (non-adaptive) DL command from the model's omega_1 and a given DL.

    Eqs (7)-(8) give t2 and t3 (rounded, see module docstring); t4 solves eq (14) for the
    rigid model in closed form (no measurement); eqs (12)-(15) give the rest.
    """
    dt = cfg.maneuver.dt_s
    omega = float(model.flexible_omega_rad_s[0])
    torque = cfg.plant.max_torque_n_m
    accel = torque / model.rigid_inertia_kg_m2
    first = dl.dl_first_half(omega, cfg.controller.dl_ratio)
    k2 = max(1, int(round(first.t2_s / dt)))
    first = dl.first_half_from_t2(omega, k2 * dt)
    k3 = max(k2, int(round(first.t3_s / dt)))
    t2, t3 = k2 * dt, k3 * dt
    a3 = first.a3_ratio
    # Rigid motion after t3: v = a (t2 + A3 (t - t3)); theta = a (t2^2/2 + t2 (t - t2)
    # + A3 (t - t3)^2 / 2). Eq (14): theta + v pi / (2 w) = theta_f / 2, a quadratic in
    # s = t - t3.
    lead = math.pi / (2.0 * omega)
    c2 = 0.5 * a3
    c1 = t2 + a3 * lead
    c0 = 0.5 * t2 ** 2 + t2 * (t3 - t2) + t2 * lead - cfg.maneuver.slew_angle_rad / (2 * accel)
    s = (-c1 + math.sqrt(c1 ** 2 - 4.0 * c2 * c0)) / (2.0 * c2) if c0 < 0 else 0.0
    k4 = k3 + int(round(s / dt))
    return _dl_profile(k2, k3, k4, int(round(math.pi / (omega * dt))), a3) * torque


def _dl_profile(k2: int, k3: int, k4: int, half_period_samples: int, a3: float
                ) -> np.ndarray:
    """Eq (5) on the grid: levels 1, 0, A3, 0, -A3, 0, -1 between the switch samples."""
    k5 = k4 + half_period_samples
    k6 = k5 + (k4 - k3)
    k7 = k6 + (k3 - k2)
    k8 = k7 + k2
    levels = (1.0, 0.0, a3, 0.0, -a3, 0.0, -1.0)
    bounds = (0, k2, k3, k4, k5, k6, k7, k8)
    out = np.zeros(k8)
    for level, start, stop in zip(levels, bounds[:-1], bounds[1:]):
        out[start:stop] = level
    return out


class AdlController:
    """Adaptive deflection-limiting shaper (Sec. II.C), as an online state machine.

    Steps 1-3 (t*, omega_2, omega_1) come from an estimator through :meth:`apply_estimate`;
    the controller also detects t* itself so that it can fall back on the model when no
    usable estimate arrives before t2 is due. Steps 4-6 (DL, A3, t2, t3, the online t4 of
    eq 14 and t5..t8 of eq 15) are here.

    Beyond the paper (each switchable in ``ControllerParams``):

    - ``adl_dl_rule: estimator``: A3 from the static moment gain the estimator identified,
      so that the hold moment equals the allowable one, instead of eq (11)'s single-mode
      reading of t*, which noise on the moment makes very uncertain;
    - ``adl_mode2_shaping``: the switches t4 and t5, half a first-mode period apart, excite
      the second mode in phase when omega_2/omega_1 is near an even number (5.88 for Table
      1); each is split into two half steps centred on it, half a period of the *estimated*
      omega_2 apart (a centred ZV shaper), and so are t3 and t6, with A3 raised to keep the
      first mode cancelled. Centred splits leave the first-mode cancellation of the (t4, t5)
      pair, the antisymmetry and the zero net impulse exact. The identification step t1
      stays sharp (a shaped onset would delay t* past t2); the mode-2 vibration of t1 and
      t2 is cancelled in the first coast by a short full-torque pulse, with t2 co-designed
      so that the hold keeps its target and t3, A3 recomputed exactly for the first mode;
      t2 and the pulse edges are split at the mode-3 ZV spacing (:meth:`_co_design`). The
      second half is the mirror image of the first. The t4 rule accounts for the split;
    - the t4 rule uses the rigid-body angle: the hub angle minus the quasi-static flexible
      offset the model predicts for the hold torque (scaled by the estimated stiffness);
    - ``adl_hold_correction``: the hold step at t3 is lowered by the gain margin, and an
      estimate inside the hold (where the static gain and omega_1 are told apart) brings
      it to the target for the gain identified, the first mode cancelled, with two or three
      steps that the deceleration hold mirrors (:meth:`_correct_hold`);
    - ``adl_hold_mode2_pulse``: with it, a dip of the hold to zero torque cancels the
      second-mode vibration the first half left at the omega_2 identified in the hold
      (:meth:`_mode2_pulse`), mirrored as well; after the fallback, whose first coast has
      no mode-2 pulse, the same dip at the model's omega_2 (or a late estimate's) as soon
      as it can fall in the hold, with the model's gain (:meth:`_fallback_hold`, flag
      ``fallback_hold``).
    """

    name = 'adl'

    def __init__(self, cfg: TestbedConfig, model: ModalModel):
        self.cfg = cfg
        self.model = model
        ctl = cfg.controller
        self.dt_s = cfg.maneuver.dt_s
        self.torque_n_m = cfg.plant.max_torque_n_m
        self.omega_model = float(model.flexible_omega_rad_s[0])
        self.ratio_2_1, self.ratio_3_1 = (
            float(model.flexible_omega_rad_s[r] / self.omega_model)
            if model.flexible_omega_rad_s.size > r else math.inf for r in (1, 2))
        self.accel_rad_s2 = self.torque_n_m / model.rigid_inertia_kg_m2
        # The model's static root moment per unit torque (what a design without an
        # estimate assumes).
        self.model_gain_n_m_per_n_m = float(np.sum(model.static_moment_gain_n_m_per_n_m))
        flex = slice(1, None)
        # Hub angle per unit constant torque due to the quasi-static beam deflection.
        self.hub_offset_rad_per_n_m = float(np.sum(
            model.angle_gain[flex] * model.input_gain[flex] / model.omega_rad_s[flex] ** 2))
        self.detector = TStarDetector(ctl.trigger_fraction * ctl.allowable_root_moment_n_m)
        # A decision changes the command no earlier than this many samples after the last
        # sample it is based on, so that a plan the driver executes on its own clock can
        # carry it in time (0: the next sample, as a sample-synchronous loop).
        self.lead = int(round(ctl.plan_lead_s / self.dt_s))
        # t4 is decided this many samples ahead (controller.t4_lead_s, at least the lead).
        self.t4_lead = max(self.lead, int(round(ctl.t4_lead_s / self.dt_s)))
        self.sample = 0
        self.schedule: list[tuple[int, str]] = [(0, 'accel')]
        # Output torque steps (sample, amplitude [N m]); the output is their running sum.
        self.edges: list[tuple[int, float]] = [(0, self.torque_n_m)]
        self.half_split_samples = 0
        self.half_split_3_samples = 0
        # Steps from t2 to the first-coast pulse (sample, step in units of T_max).
        self.coast_steps: list[tuple[int, float]] = []
        # The hold corrections' steps (centre sample, amplitude [N m]), each split as the
        # hold's own switch, a step of `a3_switch` (units T_max); mirrored in the
        # deceleration hold.
        self.hold_steps: list[tuple[int, float]] = []
        # The hold's mode-2 pulses (``controller.adl_hold_mode2_pulse``): their output steps
        # (sample, amplitude [N m]) in time order, mirrored in the deceleration hold.
        self.mode2_edges: list[tuple[int, float]] = []
        # (mode-2, mode-3) half splits of the hold corrections' steps once the hold's estimate
        # set them (``adl_hold_mode2_pulse``), else those of the other steps.
        self.correction_split: tuple[int, int] | None = None
        self.a3_switch = None
        # Hub angle and rate of the last observed sample once t2 is committed (t4's bound).
        self.last_rigid: tuple[float, float] | None = None
        self.flags: list[str] = []
        self.a3 = None
        self.dl_ratio = None
        self.omega = None
        self.omega_second = None
        self.omega_2_second = None  # omega_2 of the estimate omega_second came from
        self.t_star_s = None
        self.k2_deadline = None
        self.pending: FrequencyEstimate | None = None
        self.end_sample = None

    # ----------------------------------------------------------------- schedule helpers
    def _phase_at(self, k: int) -> str:
        phase = self.schedule[0][1]
        for start, name in self.schedule:
            if start <= k:
                phase = name
        return phase

    def _start_of(self, phase: str) -> int | None:
        for start, name in self.schedule:
            if name == phase:
                return start
        return None

    def _level(self, phase: str) -> float:
        a3 = self.a3 if self.a3 is not None else 0.0
        return {'accel': 1.0, 'coast_1': 0.0, 'hold': a3, 'coast_mid': 0.0,
                'decel_hold': -a3, 'coast_2': 0.0, 'decel': -1.0, 'done': 0.0,
                NO_TRIGGER_DECEL: -1.0}[phase] * self.torque_n_m

    def _add(self, k: int, phase: str, how: str) -> None:
        """Append a switch of the command to ``phase`` at sample k.

        ``how`` places its output step: ``sharp`` at k, ``split`` as two half steps at
        k - h and k + h (h = half the mode-2 split), or ``none`` when the caller places it.
        """
        step = self._level(phase) - self._level(self.schedule[-1][1])
        self.schedule.append((k, phase))
        if how != 'none':
            self.edges += self._step_edges(k, step, how == 'split')
        self.end_sample = max(s for s, _ in self.edges) if phase == 'done' else None

    def _step_edges(self, k: int, step: float, split: bool = True, half: int | None = None
                    ) -> list[tuple[int, float]]:
        """A step at sample k: two half steps at k -/+ the mode-2 half split (``split``
        and a split in use; ``half`` samples instead of the current one), else one."""
        h = self.half_split_samples if half is None else half
        if split and h > 0:
            return [(k - h, 0.5 * step), (k + h, 0.5 * step)]
        return [(k, step)]

    def _correction_split(self) -> tuple[int, int]:
        """Half the mode-2 and the mode-3 split of a hold correction's step [samples]."""
        if self.correction_split is not None:
            return self.correction_split
        h = self.half_split_samples
        return h, (self.half_split_3_samples if h else 0)

    def _correction_edges(self, k: int, step: float) -> list[tuple[int, float]]:
        """A hold correction's step centred at sample k: split at the mode-2 and the mode-3
        ZV spacings (four quarter steps; two halves or one without those splits)."""
        h, h3 = self._correction_split()
        halves = self._step_edges(k, step, half=h)
        if h3 == 0 or h == 0:
            return halves
        return [(j + d, 0.25 * step) for j, _ in halves for d in (-h3, h3)]

    def _flag(self, flag: str) -> None:
        if flag not in self.flags:
            self.flags.append(flag)

    # ----------------------------------------------------------------- estimate handling
    def apply_estimate(self, estimate: FrequencyEstimate) -> None:
        """Hand over an estimate; it takes effect before the next command."""
        self.pending = estimate

    def _plausible(self, omega: float) -> bool:
        ctl = self.cfg.controller
        return (math.isfinite(omega) and ctl.plausible_omega_min_ratio * self.omega_model
                <= omega <= ctl.plausible_omega_max_ratio * self.omega_model)

    def _dl_for(self, omega: float, estimate: FrequencyEstimate | None) -> float:
        """DL of the hold: from the identified static gain (``adl_dl_rule: estimator``; the
        model's gain without an estimate) or from t* by eq (11)."""
        ctl = self.cfg.controller
        gain = (estimate.static_gain_n_m_per_n_m if estimate is not None
                else self.model_gain_n_m_per_n_m)
        if ctl.adl_dl_rule == 'estimator' and gain is not None and gain > 0.0:
            # The hold moment is A3 T g; A3 = 2 DL.
            target = (1.0 - ctl.limit_margin_ratio) * ctl.allowable_root_moment_n_m
            return target / (2.0 * gain * self.torque_n_m)
        return dl.dl_from_t_star(omega, self.t_star_s, ctl.trigger_fraction)

    def _update(self) -> None:
        """Apply a pending estimate or the fallback deadline before commanding a sample."""
        if self.pending is not None and 'no_trigger' in self.flags:
            self.pending = None  # the maneuver no longer needs one
        if self.pending is not None and self.t_star_s is None:
            # Before this maneuver's t* an estimate can only be stale (e.g. a latched one from
            # a previous maneuver): it is ignored, never used.
            self.pending = None
            self._flag('estimate_early_ignored')
        if self.pending is not None:
            estimate, self.pending = self.pending, None
            omega = float(estimate.omega_1_rad_s)
            if not self._plausible(omega):
                self._flag('estimate_rejected')
                if self.omega is None and self.t_star_s is not None:
                    self._commit_fallback()
            elif self.omega is None:
                self._commit(omega, self._dl_for(omega, estimate))
            else:
                if model_mismatch(estimate, self.model):
                    self._flag('model_mismatch')
                self._refine(omega, estimate.static_gain_n_m_per_n_m,
                             float(estimate.omega_2_rad_s))
        if (self.omega is None and self.k2_deadline is not None
                and self.sample >= self.k2_deadline - self.lead):
            self._flag('fallback_model')
            self._commit_fallback()
        self._fallback_hold()

    def _refine(self, omega: float, gain: float | None = None,
                omega_2: float | None = None) -> None:
        """Use a later estimate: re-time t3 and A3 if still in time, else correct the hold
        (:meth:`_correct_hold`, from the estimate's static ``gain``) and the second half.

        With t2 already executed, ``first_half_from_t2`` gives the A3 and t3 that cancel the
        first-mode vibration for the refined omega_1 exactly.
        """
        self._flag('estimate_after_commit' if 'fallback_model' in self.flags
                   else 'estimate_refined')
        if self._start_of('coast_mid') is not None:
            return
        self.omega_second = omega
        self.omega_2_second = omega_2
        k2, k3 = self._start_of('coast_1'), self._start_of('hold')
        h = self.half_split_samples
        earliest = self.sample + self.lead
        if k3 is not None and k3 - h <= earliest:
            self._correct_hold(omega, gain)
            return
        if k3 is None or omega * k2 * self.dt_s >= math.pi:
            return
        a3, k3_new = self._hold(omega, self.coast_steps)
        k3_new = max(self._pulse_end(self.coast_steps) + h + 1, k3_new)
        if k3_new - h <= earliest:
            return
        self.omega = omega
        self._replace_hold(a3, k3_new)

    def _replace_hold(self, a3: float, k3: int) -> None:
        """Replace the pending hold switch (the last one added) by A3 at sample ``k3``."""
        self.schedule.pop()
        del self.edges[-(2 if self.half_split_samples > 0 else 1):]
        self.a3 = self.a3_switch = self._first_hold(a3)
        self.dl_ratio = 0.5 * self.a3
        self._add(k3, 'hold', 'split')

    def _first_hold(self, a3: float) -> float:
        """The hold step at t3: A3, or with the hold correction on, A3 / (1 + m) (m =
        ``controller.adl_hold_gain_margin_ratio``), so that a plant whose gain is up to m
        above the estimate's stays below the target until the correction re-levels it; not
        after the fallback, which no estimate corrects."""
        if self._correcting():
            return a3 / (1.0 + self.cfg.controller.adl_hold_gain_margin_ratio)
        return a3

    def _correcting(self) -> bool:
        """Whether the hold will be corrected: the correction on, with its estimate."""
        return (self.cfg.controller.adl_hold_correction
                and self.cfg.estimator.refine_hold_delay_s > 0.0
                and 'fallback_model' not in self.flags)

    def _fallback_hold(self) -> None:
        """After the fallback, the hold's mode-2 pulse at the model's omega_2 (no estimate
        tells a better one), once, as soon as it can fall in the hold: the first coast's
        pulse did not fit at the fallback's deadline (t2 could only come later there, which
        raises A3 above its target), so t1's and t2's mode-2 vibration is still there."""
        due = self._fallback_hold_due()
        if due is None or self.sample < due:
            return
        self._flag('fallback_hold')
        if self.omega_2_second is None:
            self.omega_2_second = self.omega_second * self.ratio_2_1
        self._correct_hold(self.omega_second, self.model_gain_n_m_per_n_m, fallback=True)

    def _fallback_hold_due(self) -> int | None:
        """The sample from which :meth:`_fallback_hold` is due (its pulse's first sample,
        the t4 lead later, in the hold), or None when it is not (or no longer) pending."""
        ctl = self.cfg.controller
        # Asked before every command: the flags first, the schedule only after the fallback.
        if ('fallback_model' not in self.flags or 'fallback_hold' in self.flags
                or self.mode2_edges or self.hold_steps or self.half_split_samples == 0
                or not (ctl.adl_hold_correction and ctl.adl_hold_mode2_pulse)
                or self._start_of('coast_mid') is not None):
            return None
        k3 = self._start_of('hold')
        return None if k3 is None else k3 + self.half_split_samples - self.t4_lead

    def _correct_hold(self, omega: float, gain: float | None, fallback: bool = False) -> None:
        """Bring the hold, already fixed, to the level for the identified gain (see
        ``controller.adl_hold_correction``), and cancel the second mode the first half left
        (``controller.adl_hold_mode2_pulse``, :meth:`_mode2_pulse`).

        The target level A is (1 - ``limit_margin_ratio``) x the allowable moment for the
        identified gain g, the first mode to be cancelled there. The candidates: two steps,
        a1 centred at ta and a2 at tb (:func:`~adl_slew.core.dl.level_change`, ta searched
        over half a period from the t4 lead on), and three steps through full torque and
        none, or none and full torque (:func:`~adl_slew.core.dl.three_step_change`, the
        moment's fastest ways to its target). The one whose first-mode moment (identified
        gain and omega_1) stays lowest from now until its end, at most A (or as low as any
        keeps it where the moment is above A already), ending first, is taken; the torque
        stays within [0, T_max] and every step ends before t4 could be due. Corrections of
        an earlier estimate not yet begun are replaced, and so are its mode-2 pulses. The
        mode-2 pulse comes first, at the earliest sample; the candidates, designed on the
        steps with it, include its first-mode effect (when none fits beside it, the hold is
        corrected without it). Nothing is done to the first mode when the hold is within
        0.5 % of A with as small a residual, or when no candidate keeps the moment lower than
        leaving the hold alone (flags ``hold_corrected``, ``hold_correction_refused``,
        ``hold_mode2_pulse``).
        """
        ctl = self.cfg.controller
        if (not ctl.adl_hold_correction or gain is None or not gain > 0.0
                or self._start_of('coast_mid') is not None
                or ('fallback_model' in self.flags and not fallback)):
            return
        if (ctl.adl_hold_mode2_pulse and self.correction_split is None
                and self.omega_2_second and self.half_split_samples):
            # The corrections' mode-2 and mode-3 splits spaced for the hold's estimate (the
            # others' were for the t* estimate's), fixed from the first correction on so that
            # every correction step and its mirror image share them.
            dt = self.dt_s
            self.correction_split = (
                int(round(0.5 * math.pi / (self.omega_2_second * dt))),
                int(round(0.5 * math.pi / (omega * self.ratio_3_1 * dt)))
                if self.half_split_3_samples else 0)
        reach = sum(self._correction_split())
        # Decided the t4 lead ahead (at least the lead), as t4: not urgent to the sample, it
        # rides out a longer transport.
        earliest = self.sample + self.t4_lead + 1
        # Corrections of an earlier estimate not yet begun are replaced, and so are its mode-2
        # pulses (each pulse is its edges, in time order).
        kept = [(k, a) for k, a in self.hold_steps if k - reach < earliest]
        dropped = [e for k, a in self.hold_steps[len(kept):]
                   for e in self._correction_edges(k, a)]
        begun = [e for pulse in self._mode2_pulses() if min(k for k, _ in pulse) < earliest
                 for e in pulse]
        edges = _without(_without(self.edges, dropped), self.mode2_edges[len(begun):])
        pulse = self._mode2_pulse(edges, earliest)
        if pulse and self._level_hold(omega, gain, kept, edges + pulse, earliest,
                                      begun + pulse):
            return
        if not self._level_hold(omega, gain, kept, edges, earliest, begun):
            self._flag('hold_correction_refused')

    def _level_hold(self, omega: float, gain: float, kept: list, edges: list,
                    earliest: int, mode2_edges: list) -> bool:
        """:meth:`_correct_hold`'s first-mode part on the output ``edges`` (the kept hold
        corrections and mode-2 pulses ``mode2_edges`` among them): False if refused, else
        True with the output, the hold steps and A3 updated (unchanged if nothing is to be
        done)."""
        ctl = self.cfg.controller
        dt, torque = self.dt_s, self.torque_n_m
        h, h3 = self._correction_split()
        reach = h + h3  # a correction step's edges span its centre -/+ this
        steps = [(k * dt, a / torque) for k, a in edges]
        level = math.fsum(a for _, a in edges) / torque
        phasor = dl.mode_phasor(omega, steps)
        target = min((1.0 - ctl.limit_margin_ratio) * ctl.allowable_root_moment_n_m
                     / (gain * torque), 1.0)
        tol = _HOLD_CORRECTION_MIN * target
        if abs(phasor) <= tol and abs(target - level) <= tol:
            # The first mode needs nothing: the hold corrections stay as they are (those not
            # yet begun too), the mode-2 pulses are replaced.
            stale = [e for e in self.mode2_edges if e not in mode2_edges]
            new = [e for e in mode2_edges if e not in self.mode2_edges]
            self.edges = _without(self.edges, stale) + new
            self.mode2_edges = mode2_edges
            if new:
                self._flag('hold_mode2_pulse')
            return True
        c = math.cos(omega * h * dt) * math.cos(omega * h3 * dt)
        half_period = math.pi / (omega * dt)
        candidates = []
        for ka in range(earliest + reach, earliest + reach + int(half_period) + 1,
                        _HOLD_SEARCH_STEP):
            pair = dl.level_change(omega, phasor, level, target, ka * dt, c,
                                   (ka + 2 * reach + 1) * dt)
            if pair is not None:
                candidates.append([(ka * dt, pair[0]), (pair[2], pair[1])])
        # Faster, through full torque or none: the moment's fastest way to its target.
        for l1, l2 in ((1.0, 0.0), (0.0, 1.0)):
            triple = dl.three_step_change(omega, phasor, (level, l1, l2, target),
                                          (earliest + reach) * dt, c, dt)
            if triple is not None:
                candidates.append(triple)
        # The first-mode moment of the steps so far, on the grid up to the last candidate's
        # end; each candidate adds its own steps' response to it.
        timed = [([int(round(t / dt)) for t, _ in c], [b for _, b in c]) for c in candidates]
        horizon = max((max(ks) + reach for ks, _ in timed), default=earliest)
        grid = np.arange(earliest, horizon + 1, _PEAK_GRID)
        base = dl.first_mode_level(omega, steps, grid * dt)
        own = [(k, a / torque) for k, a in edges]
        # Levels from the last edge before the earliest sample on (the ones before are done).
        first = max(0, sum(1 for k, _ in own if k < earliest) - 1)
        scored = []
        for ks, bs in timed:
            end = max(ks) + reach
            steps_k = list(zip(ks, bs))
            added = sorted(e for k, b in steps_k for e in self._correction_edges(k, b))
            # The torque stays within [0, T_max] (the steps' parts may interleave with each
            # other, with the hold switch's second half and with a mode-2 pulse).
            merged = sorted(own + added)
            levels = np.cumsum([b for _, b in merged])[first:]
            if levels.min() < -1e-12 or levels.max() > 1.0 + 1e-12:
                continue
            n = int(np.searchsorted(grid, end, side='right'))
            peak = float(np.max(base[:n] + dl.first_mode_level(
                omega, [(j * dt, b) for j, b in added], grid[:n] * dt)))
            scored.append(((max(peak, target + tol), end), steps_k, added))
        # The best whose last step ends before t4's first half step, t4 predicted for it and
        # without it (a correction that would only delay t4 past itself is not one).
        plain_t4 = self._t4_due(edges)
        best = next((entry for entry in sorted(scored, key=lambda e: e[0])
                     if entry[0][1] < min(plain_t4, self._t4_due(
                         edges + [(j, b * torque) for j, b in entry[2]]))), None)
        # Refused when even the best would keep the moment above the target and no lower
        # than the crest the hold reaches if left alone.
        if best is None or best[0][0] > max(target + tol, level + abs(phasor)):
            return False
        self.hold_steps = kept + [(k, b * torque) for k, b in best[1]]
        self.edges = edges + [e for k, a in self.hold_steps[len(kept):]
                              for e in self._correction_edges(k, a)]
        if any(e not in self.mode2_edges for e in mode2_edges):
            self._flag('hold_mode2_pulse')
        self.mode2_edges = mode2_edges
        self.a3 = math.fsum(a for _, a in self.edges) / torque
        self.dl_ratio = 0.5 * self.a3
        self.omega = omega
        self._flag('hold_corrected')
        return True

    def _mode2_pulses(self) -> list[list[tuple[int, float]]]:
        """The mode-2 pulses of the hold, each as its output steps."""
        size = 4 if self.half_split_3_samples else 2
        return [self.mode2_edges[i:i + size] for i in range(0, len(self.mode2_edges), size)]

    def _mode2_pulse(self, edges: list[tuple[int, float]], earliest: int
                     ) -> list[tuple[int, float]]:
        """A dip of the hold to zero torque that cancels the second-mode vibration the first
        half ``edges`` leave at the identified omega_2 (``controller.adl_hold_mode2_pulse``):
        its output steps from sample ``earliest`` on, or none.

        The first-coast pulse cancels the mode-2 vibration of t1 and t2 at the omega_2 of
        the estimate at t*, which on a plant whose gain is not the model's is several per
        cent off (the ~100 samples before t2 pin down g omega^2: hub inertia x 1.2, omega_1
        at t* 7-12 % low), leaving up to ~0.9 of a full-torque step's mode-2 deflection; the
        mirrored second half adds its image. The estimate inside the hold has omega_2 to
        about 1 %: a dip of width w to zero torque adds 2 i q sin(w omega_2 / 2)
        exp(-i omega_2 m) (q = -A3, centre m; :func:`~adl_slew.core.dl.cancelling_pulse`),
        its edges split at the mode-3 ZV spacing. A dip rather than a rise: the first mode's
        correction, whose steps rise, may then overlap it within [0, T_max], so the hold is
        raised no later. The deceleration hold mirrors it, so the command stays
        antisymmetric (the t4 rule and the zero net impulse exact) and the second half
        cancels the mode as the first does. None without an omega_2, with a residual below
        ``_MODE2_PULSE_MIN``, or when the dip would not end before t4 could be due.
        """
        omega_2 = self.omega_2_second
        if (not self.cfg.controller.adl_hold_mode2_pulse or omega_2 is None
                or not self.half_split_samples):
            return []
        dt, torque = self.dt_s, self.torque_n_m
        phasor = dl.mode_phasor(omega_2, [(k * dt, a / torque) for k, a in edges])
        level = math.fsum(a for _, a in edges) / torque
        if abs(phasor) < _MODE2_PULSE_MIN or not level > 0.0:
            return []
        span = dl.cancelling_pulse(omega_2, phasor * self._split_3_weight(omega_2), -level,
                                   earliest * dt)
        if span is None:
            return []
        kb, kc = (int(round(t / dt)) for t in span)
        pulse = [(k, a * torque) for k, a in self._split_3(kb, -level) + self._split_3(kc, level)]
        pulse.sort()
        end = pulse[-1][0] + self.half_split_samples + self.half_split_3_samples
        return pulse if end < self._t4_due(edges + pulse) else []

    def _t4_due(self, edges: list[tuple[int, float]]) -> float:
        """The sample of t4's first half step if the torque were ``edges`` from now on: the
        rigid state of the last observed sample (the t4 rule's, less the quasi-static beam
        offset) flown under them until the mid-coast angle predicted reaches theta_f / 2
        (inf before t2's data or beyond :data:`_T4_HORIZON`)."""
        if self.last_rigid is None:
            return math.inf
        angle, rate = self.last_rigid
        dt = self.dt_s
        starts = np.array([k for k, _ in edges])
        order = np.argsort(starts, kind='stable')
        levels = np.cumsum(np.array([a for _, a in edges])[order])
        ks = np.arange(self.sample - 1, self.sample + _T4_HORIZON)
        index = np.searchsorted(starts[order], ks, side='right') - 1
        torque = np.where(index >= 0, levels[np.maximum(index, 0)], 0.0)
        scale = (self.omega_model / self.omega_second) ** 2
        angle -= self.hub_offset_rad_per_n_m * torque[0] * scale
        accel = torque[1:] * (self.accel_rad_s2 / self.torque_n_m)
        rates = rate + np.cumsum(accel) * dt
        angles = angle + np.cumsum(rates) * dt
        # The t4 rule's prediction with the mid coast pi / w; t4 is then one sample and half
        # the split after the crossing.
        centre = self._centre_angle(angles, rates, accel, math.pi / self.omega_second)
        hits = np.flatnonzero(centre >= 0.5 * self.cfg.maneuver.slew_angle_rad)
        return math.inf if hits.size == 0 else self.sample + int(hits[0]) + 1

    def adopt_executed(self, steps: list[tuple[int, float]], k: int) -> None:
        """Re-time the hold for the first coast the driver executed up to sample ``k``.

        ``steps`` are the executed torque steps after t1 (sample, step in units of T_max),
        different from this generator's own when a revision reached the driver late: it
        applied the revision from its arrival, so t2 (or the pulse) came later than planned.
        A3 and t3 are then recomputed (:meth:`_hold`) for the executed steps and the
        planned ones after ``k``, so that the hold still cancels the first mode for the t2
        that really happened, if the hold's first half step is still at least the lead
        ahead; the second half mirrors the executed first half (flag
        ``first_half_retimed``). Nothing changes before t2 is committed or once the hold
        has begun.
        """
        k3 = self._start_of('hold')
        h = self.half_split_samples
        if self.omega is None or k3 is None or k3 - h <= self.sample + self.lead:
            return
        effective = [(j, a) for j, a in steps if j <= k] + [
            (j, a) for j, a in self.coast_steps if j > k]
        if not effective or (len(effective) == len(self.coast_steps) and all(
                j == i and abs(a - b) < 1e-9
                for (j, a), (i, b) in zip(effective, self.coast_steps))):
            return
        a3, k3_new = self._hold(self.omega, effective)
        k3_new = max(self._pulse_end(effective) + h + 1, k3_new)
        if k3_new - h <= self.sample + self.lead:
            return
        self._flag('first_half_retimed')
        # The output: t1, the executed first coast, then the pending hold (replaced below).
        hold_edges = self.edges[-(2 if h > 0 else 1):]
        self.coast_steps = effective
        self.edges = ([(0, self.torque_n_m)]
                      + [(j, a * self.torque_n_m) for j, a in effective] + hold_edges)
        self.schedule[1] = (effective[0][0], 'coast_1')
        self._replace_hold(a3, k3_new)

    def _fallback_omega(self) -> float:
        return self.omega_model * self.cfg.controller.fallback_margin_ratio

    def _commit_fallback(self) -> None:
        omega = self._fallback_omega()
        self._commit(omega, self._dl_for(omega, None))

    def _commit(self, omega: float, dl_ratio: float) -> None:
        """Fix omega_1, DL, A3, t2, the first-coast pulse, t3 (steps 4-5) and the splits."""
        if dl_ratio > dl.DL_TORQUE_CAP:
            self._flag('dl_capped')
            dl_ratio = dl.DL_TORQUE_CAP
        k2 = self._k2_for(omega, dl_ratio)
        late = k2 < self.sample + self.lead
        if late:
            self._flag('estimate_late')
            k2 = self.sample + self.lead
        self.coast_steps = self._co_design(omega, k2, min(2.0 * dl_ratio, 1.0), late)
        a3, k3 = self._hold(omega, self.coast_steps)
        k3 = max(self._pulse_end(self.coast_steps) + self.half_split_samples + 1, k3)
        self.omega = self.omega_second = omega
        self.a3 = self.a3_switch = self._first_hold(a3)
        self.dl_ratio = 0.5 * self.a3
        self._add(self.coast_steps[0][0], 'coast_1', 'none')
        self.edges += [(k, step * self.torque_n_m) for k, step in self.coast_steps]
        self._add(k3, 'hold', 'split')

    def _split_3_weight(self, omega_2: float) -> complex:
        """What a sharp pulse placed at k must cancel, per unit of the mode-2 phasor, for its
        edges split from k on at the mode-3 spacing: such an edge acts on mode 2 as a sharp
        one at k + shift weighted by cos(omega_2 shift)."""
        shift = self.half_split_3_samples * self.dt_s
        return cmath.exp(1j * omega_2 * shift) / math.cos(omega_2 * shift)

    def _split_3(self, k: int, step: float) -> list[tuple[int, float]]:
        """A step at sample k as two half steps a mode-3 ZV spacing apart (from k on)."""
        d = 2 * self.half_split_3_samples
        return [(k, 0.5 * step), (k + d, 0.5 * step)] if d > 0 else [(k, step)]

    def _co_design(self, omega: float, k2: int, a3_target: float, late: bool
                   ) -> list[tuple[int, float]]:
        """t2 and a first-coast pulse that cancel the mode-2 vibration of t1 and t2.

        The identification step t1 is a sharp full-torque step; t2 and the pulse edges are
        split at the mode-3 ZV spacing (model ratios omega_r / omega_1). The mode-2 vibration
        left by t1 and t2 is cancelled in the first coast by a full-torque pulse
        (:func:`~adl_slew.core.dl.cancelling_pulse`) that must end before the split t3
        starts (:meth:`_pulse_end`: the second halves of its split edges may fall after it,
        the torque staying within +/- T_max); cancelling it there, a fraction of a second
        after it arose, keeps the cancellation insensitive to the error of omega_2. The
        pulse moves the first mode, so t2 is re-chosen on the grid near ``k2`` (at ``k2``
        when ``late``) for the hold closest to ``a3_target``; the hold is then exact
        (:meth:`_hold`). Without a fitting pulse the plan is a sharp t2 at ``k2``. The second
        coast mirrors all of it.

        Returns the steps (sample, step in units of T_max), t2 first.
        """
        plain = [(k2, -1.0)]
        if self.half_split_samples == 0:
            return plain
        dt = self.dt_s
        omega_2 = omega * self.ratio_2_1
        weight = self._split_3_weight(omega_2)
        best = None
        # The pulse moves A3 by omega_1 x its impulse, a few per cent, i.e. t2 by a few
        # samples: a mode-2 quarter period either side is ample.
        reach = 0 if late else self.half_split_samples
        for k in range(max(self.sample + self.lead, 1, k2 - reach), k2 + reach + 1):
            if omega * k * dt >= math.pi:
                break
            t2_steps = self._split_3(k, -1.0)
            phasor = dl.mode_phasor(omega_2, [(0.0, 1.0)] + [(j * dt, a) for j, a in t2_steps])
            for level in (-1.0, 1.0):
                span = dl.cancelling_pulse(omega_2, phasor * weight, level,
                                           (t2_steps[-1][0] + 1) * dt)
                if span is None:
                    continue
                kb, kc = (int(round(t / dt)) for t in span)
                steps = t2_steps + self._split_3(kb, level) + self._split_3(kc, -level)
                a3, k3 = self._hold(omega, steps, flag=False)
                if k3 - self.half_split_samples <= self._pulse_end(steps):
                    continue
                miss = abs(a3 - a3_target)
                if (late or miss <= omega * dt) and (best is None or miss < best[0]):
                    best = (miss, steps)
        return plain if best is None else best[1]

    def _pulse_end(self, steps: list[tuple[int, float]]) -> int:
        """The last sample the hold's first half step must come after: the end of the
        first-coast pulse itself (its sharp edge, the first half of the mode-3 split), or
        t2 when there is no pulse.

        The second halves of the pulse's split edges may then fall inside the hold's split:
        the torque is a sum of steps, and there it is at most half a pulse level (+/- T/2)
        plus half the hold (A3 T / 2), within +/- T_max. Waiting for those second halves
        as well (2 x the mode-3 half split later, 26 samples for Table 1) held back the t3
        a refinement re-times in 7 of 20 runs at EI x1.0 and 8 of 15 at x1.4, which then
        cancelled the first mode only in part (worst of 20 seeds at EI x1.4: max 1.084,
        residual 8.8 %; with this rule 1.036 and 6.6 %).
        """
        if len(steps) <= 2:
            return steps[-1][0]
        return steps[-1][0] - 2 * self.half_split_3_samples

    def _k2_for(self, omega: float, dl_ratio: float) -> int:
        """Sample of t2 for a DL (eq 8a, with the t3 split); sets the split for omega."""
        self._set_split(omega)
        dl_ratio = min(max(dl_ratio, 1e-6), dl.DL_TORQUE_CAP)
        t2 = dl.t2_for_a3(omega, 2.0 * dl_ratio, self._split_s())
        return max(1, int(round(t2 / self.dt_s)))

    def _split_s(self) -> float:
        return 2 * self.half_split_samples * self.dt_s

    def _hold(self, omega: float, steps: list[tuple[int, float]], flag: bool = True
              ) -> tuple[float, int]:
        """A3 and the t3 sample after t1 and the coast ``steps`` (t2 first), with the t3 split.

        The hold cancels the first-mode vibration the steps before it leave, exactly for the
        switches on the grid (:func:`~adl_slew.core.dl.hold_from_phasor`; for a sharp t2
        alone this is :func:`~adl_slew.core.dl.first_half_from_t2`).
        """
        dt = self.dt_s
        k2 = steps[0][0]
        if omega * k2 * dt >= math.pi:
            if flag:
                self._flag('a3_capped')
            return 1.0, k2
        a3, t3 = dl.hold_from_phasor(
            omega, dl.mode_phasor(omega, [(0.0, 1.0)] + [(k * dt, a) for k, a in steps]),
            k2 * dt, self._split_s())
        if a3 > 1.0 and flag:
            self._flag('a3_capped')
        return min(a3, 1.0), int(round(t3 / dt))

    def _set_split(self, omega: float) -> None:
        if not self.cfg.controller.adl_mode2_shaping:
            return
        # Half of the ZV spacing pi / omega_r, on the grid (the split must be centred).
        self.half_split_samples, self.half_split_3_samples = (
            int(round(0.5 * math.pi / (omega * ratio * self.dt_s))) if math.isfinite(ratio)
            else 0 for ratio in (self.ratio_2_1, self.ratio_3_1))

    # ----------------------------------------------------------------- interface
    def _next_change(self, k: int) -> int | None:
        later = [start for start, _ in self.edges if start > k]
        if self.omega is None and self.k2_deadline is not None:
            later.append(max(k + 1, self.k2_deadline - self.lead))
        due = self._fallback_hold_due()
        if due is not None:
            later.append(max(k + 1, due))
        return min(later) if later else None

    def _output(self, k: int) -> float:
        # fsum: the steps cancel exactly, so the command is exactly zero after the end.
        return math.fsum(step for start, step in self.edges if start <= k)

    def command_run(self, max_samples: int) -> tuple[float, int]:
        """Torque for the next sample and how long it lasts (see module docstring)."""
        self._update()
        k = self.sample
        change = self._next_change(k)
        n = max_samples if change is None else max(1, min(max_samples, change - k))
        return self._output(k), n

    def observe(self, measurement: Measurement) -> int:
        """Consume measurements up to the first trigger (t*, half slew or t4)."""
        moment = np.asarray(measurement.root_moment_n_m)
        n = moment.size
        k = self.sample
        consumed = n
        if (self._phase_at(k) == 'accel' and self.omega is None and self.t_star_s is None
                and 'no_trigger' not in self.flags):
            consumed = self.detector.observe(moment)
            angle = np.asarray(measurement.hub_angle_rad[:consumed])
            if self.lead:
                # The switch takes effect `lead` samples after its data: decided from the
                # angle predicted that far ahead under full torque, so that it falls where
                # the hub crosses half the slew (not `lead` samples past it).
                ahead = self.lead * self.dt_s
                angle = (angle + np.asarray(measurement.hub_rate_rad_s[:consumed]) * ahead
                         + 0.5 * self.accel_rad_s2 * ahead ** 2)
            half = np.flatnonzero(angle >= 0.5 * self.cfg.maneuver.slew_angle_rad)
            if half.size:
                consumed = int(half[0]) + 1
                self._no_trigger(k + consumed)
            elif self.detector.k_star is not None:
                self._on_t_star(self.detector.k_star)
        else:
            hold = self._start_of('hold')
            if hold is not None and self._start_of('coast_mid') is None and k + n >= hold:
                consumed = self._observe_hold(measurement, k, hold)
            if consumed and self.omega is not None:
                self.last_rigid = (float(measurement.hub_angle_rad[consumed - 1]),
                                   float(measurement.hub_rate_rad_s[consumed - 1]))
        self.sample = k + consumed
        return consumed

    def _on_t_star(self, k_star: int) -> None:
        self.t_star_s = k_star * self.dt_s
        omega = self._fallback_omega()
        dl_fb = self._dl_for(omega, None)
        # The sample at which the fallback's own t2 falls: the last moment to wait (its
        # decision is taken `lead` samples before).
        self.k2_deadline = max(k_star + 1 + self.lead, self._k2_for(omega, dl_fb))

    def _no_trigger(self, k_switch: int) -> None:
        """Half the slew reached before t*: deflection limiting is not needed (Sec. II.C).

        The controller mirrors the acceleration (rigid bang-bang about this instant);
        documented choice, as the paper leaves the case open. With a plan lead the crossing
        is predicted that far ahead (:meth:`observe`), so the switch still falls on it.
        """
        self._flag('no_trigger')
        self.a3 = 1.0
        k_switch += self.lead
        self._add(k_switch, NO_TRIGGER_DECEL, 'sharp')
        self._add(2 * k_switch, 'done', 'sharp')

    def _observe_hold(self, measurement: Measurement, k: int, hold: int) -> int:
        """Eq (14), generalised: switch when the predicted mid-coast angle reaches theta_f/2.

        With the t4 switch split into half steps at t4 - D/2 and t4 + D/2, the decision is
        taken at t4 - D/2 from the rigid prediction of the angle at the centre of antisymmetry
        (the middle of the coast): theta + rate (pi/(2 w) + D/2) + a A3 D pi / (4 w), theta
        being the hub angle less the quasi-static beam offset (eq 14 when D = 0). The switch
        is commanded one sample after the measurement, hence the extra lead, and the crossing
        is rounded to the nearest sample. With a t4 lead of L samples (``controller.t4_lead_s``,
        at least the plan lead) the decision is taken L samples earlier still, from the rigid
        state L dt ahead under the hold torque.
        """
        omega = self.omega_second
        dt = self.dt_s
        scale = (self.omega_model / omega) ** 2
        offset = self.hub_offset_rad_per_n_m * self.a3 * self.torque_n_m * scale
        index = np.arange(k, k + np.asarray(measurement.hub_angle_rad).size)
        coast_s = self._mid_coast_s(index + 1 + self.t4_lead + self.half_split_samples)
        angle = np.asarray(measurement.hub_angle_rad) - offset
        rate = np.asarray(measurement.hub_rate_rad_s)
        if self.t4_lead:
            ahead, accel = self.t4_lead * dt, self.accel_rad_s2 * self.a3
            angle = angle + rate * ahead + 0.5 * accel * ahead ** 2
            rate = rate + accel * ahead
        predicted = self._centre_angle(angle, rate, self.accel_rad_s2 * self.a3, coast_s)
        # t4's first half step comes after the last hold correction's steps.
        reach = sum(self._correction_split())
        first = max([hold - 1] + [j + reach - self.t4_lead for j, _ in self.hold_steps]
                    + [j + self.half_split_samples - self.t4_lead
                       for j, _ in self.mode2_edges])
        hits = np.flatnonzero((index >= first)
                              & (predicted >= 0.5 * self.cfg.maneuver.slew_angle_rad))
        if hits.size == 0:
            return predicted.size
        self._schedule_second_half(k + int(hits[0]) + 1 + self.t4_lead + self.half_split_samples,
                                   int(round(coast_s[hits[0]] / dt)))
        return int(hits[0]) + 1

    def _centre_angle(self, angle, rate, accel, coast_s):
        """The t4 rule's rigid prediction of the angle at the centre of antisymmetry, from
        the rigid ``angle`` and ``rate`` at the decision, under the hold's acceleration
        ``accel`` [rad/s^2], for a mid coast ``coast_s`` (see :meth:`_observe_hold`)."""
        dt = self.dt_s
        delay = 2 * self.half_split_samples * dt
        lead = 0.5 * coast_s + 0.5 * delay + 1.5 * dt
        return angle + rate * lead + accel * delay * coast_s / 4.0

    def _mid_coast_s(self, k4: np.ndarray) -> np.ndarray:
        """Length t5 - t4 of the mid coast for each candidate t4 sample ``k4`` [s].

        pi / w (eq 15a), or with ``adl_mid_coast_correction`` pi / w + e chosen so that the
        t4/t5 pair cancels the first-mode vibration the first half left (its t3 designed on
        a less accurate omega_1): a first-half residual phasor Z and its mirror image add up
        to 2 exp(-i w tc) Re(Z exp(i w tc)) (tc the centre of antisymmetry), and the pair,
        two steps -A3 a coast pi / w + e apart, adds 2 A3 c exp(-i w tc) sin(w e / 2), c
        being the weight of a split step; both real multiples of one phasor, so
        sin(w e / 2) = -Re(Z exp(i w tc)) / (A3 c) cancels the mode and keeps the command
        antisymmetric (zero net impulse, the t4 rule about the new centre). Residuals below
        ``_MID_CORRECTION_MIN`` of the hold are left alone (grid rounding), and so is a first
        half the fallback designed (no estimate came in time: eq 15a with the late estimate,
        the documented fallback behaviour).
        """
        omega = self.omega_second
        dt = self.dt_s
        plain = np.full(k4.shape, math.pi / omega)
        if not self.cfg.controller.adl_mid_coast_correction or 'fallback_model' in self.flags:
            return plain
        phasor = dl.mode_phasor(omega, [(j * dt, step / self.torque_n_m)
                                        for j, step in self.edges])
        weight = self.a3 * math.cos(omega * self.half_split_samples * dt)
        coast = plain
        for _ in range(2):  # the centre depends on the coast: a fixed point, fast to reach
            centre = k4 * dt + 0.5 * coast
            miss = (phasor * np.exp(1j * omega * centre)).real / weight
            sine = np.where(np.abs(miss) < _MID_CORRECTION_MIN, 0.0, -np.clip(miss, -1.0, 1.0))
            coast = plain + 2.0 / omega * np.arcsin(sine)
        return coast

    def _schedule_second_half(self, k4: int, coast_samples: int) -> None:
        """t5..t8 (eq 15): the mirror image of the first half about the middle of the coast.

        A step at sample k of the first half reappears at k8 - k with the same sign, so the
        command is antisymmetric and its net impulse exactly zero. ``coast_samples`` is
        t5 - t4 (:meth:`_mid_coast_s`).
        """
        k3 = self._start_of('hold')
        k5 = k4 + coast_samples
        k8 = k5 + k4
        # The t4/t5 pair: each the hold's switch and its corrections undone (the same steps,
        # so that the command is exactly antisymmetric and its sum exactly zero).
        hold = [self.a3_switch * self.torque_n_m] + [a for _, a in self.hold_steps]
        for k, phase in ((k4, 'coast_mid'), (k5, 'decel_hold')):
            self._add(k, phase, 'none')
            self.edges += [e for a in hold for e in self._step_edges(k, -a)]
        self.edges += [e for k, a in self.hold_steps
                       for e in self._correction_edges(k8 - k, a)]
        self.edges += [(k8 - k, a) for k, a in self.mode2_edges]
        self._add(k8 - k3, 'coast_2', 'none')
        self.edges += self._step_edges(k8 - k3, hold[0])
        self._add(k8 - self.coast_steps[-1][0], 'decel', 'none')
        self.edges += [(k8 - k, step * self.torque_n_m) for k, step in self.coast_steps]
        self._add(k8, 'done', 'sharp')

    @property
    def finished(self) -> bool:
        """True once the command is zero for good."""
        return self.end_sample is not None and self.sample >= self.end_sample

    def decision_key(self) -> object:
        """What the generator has decided about its future command (the output steps, the
        fallback deadline and the frequencies in use), for comparing two generators."""
        return (tuple(self.edges), self.k2_deadline, self.omega, self.omega_second)

    def status(self) -> ControllerStatus:
        """Current decisions (phase, switch times, DL, A3, omega_1, flags)."""
        end = self.end_sample
        return ControllerStatus(
            controller=self.name, phase=self._phase_at(self.sample), sample=self.sample,
            switch_times_s=tuple(start * self.dt_s for start, _ in self.schedule),
            dl_ratio=self.dl_ratio, a3_ratio=self.a3, omega_1_rad_s=self.omega,
            t_star_s=self.t_star_s, flags=tuple(self.flags), finished=self.finished,
            end_time_s=None if end is None else end * self.dt_s)


#: Every command generator: bang-bang, each shaper of :data:`~adl_slew.core.shapers.SHAPERS`
#: convolved with it, traditional DL and ADL.
CONTROLLERS = ('bang_bang',) + tuple(SHAPERS) + ('dl', 'adl')


def _without(edges: list, removed: list) -> list:
    """``edges`` less one occurrence of each of ``removed``, the last one first."""
    out = list(edges)
    for edge in removed:
        for i in range(len(out) - 1, -1, -1):
            if out[i] == edge:
                del out[i]
                break
    return out


def make_controller(name: str, cfg: TestbedConfig, model: ModalModel):
    """Build the command generator ``name`` for the model the controllers assume.

    Parameters
    ----------
    name : str
        One of :data:`CONTROLLERS`.
    cfg : TestbedConfig
        Scenario; ``cfg.plant`` is the model.
    model : ModalModel
        ``modal_model(cfg.plant)``.
    """
    check_choice('controller', name, CONTROLLERS)
    dt = cfg.maneuver.dt_s
    if name == 'adl':
        return AdlController(cfg, model)
    if name == 'dl':
        return SampledCommand(name, dl_torque(cfg, model), dt)
    torque = bang_bang_torque(cfg, model)
    if name != 'bang_bang':
        shaper = _shaper_for(name, cfg, float(model.flexible_omega_rad_s[0]))
        torque = convolve_on_grid(torque, shaper, dt)
    return SampledCommand(name, torque, dt)
