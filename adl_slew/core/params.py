"""Parameters of the testbed: one frozen, validating dataclass per group, loaded from YAML.

The YAML files in ``config/`` are ROS 2 parameter files (``/**: ros__parameters:``) so that the
same file feeds the rclpy nodes (``--ros-args --params-file``) and the offline tools. Every
value is in SI units named in the key, except ``slew_angle_deg`` which a person types.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Iterable, Mapping

from .rcl_yaml import load_rcl_yaml

DEFAULT_CONFIG_NAME = 'table1.yaml'


def check_range(name: str, value: Any, low: float | None = None, high: float | None = None,
                low_open: bool = False, high_open: bool = False) -> None:
    """Raise ``ValueError`` naming ``name``, ``value`` and the allowed range if out of it.

    Parameters
    ----------
    name : str
        Dotted parameter name used in the message, e.g. ``plant.beam_length_m``.
    value : float
        The value to check; non-finite values are always refused.
    low, high : float or None
        Bounds; ``None`` means unbounded on that side.
    low_open, high_open : bool
        Whether the corresponding bound is excluded.
    """
    # The message is built only when it is needed (the core checks ~400 values a maneuver).
    if type(value) is float:  # the core's own values: nothing to convert
        number = value
    else:
        try:
            # A boolean (``yes``, ``on``: booleans to rcl) or a string (``'1e-400'``, a string
            # to rcl) is not a number, though float() takes it.
            if isinstance(value, (bool, str)):
                raise TypeError
            number = float(value)
        except (TypeError, ValueError):
            raise ValueError(f'{name} = {value!r} is not a number; allowed range '
                             f'{_interval(low, high, low_open, high_open)}') from None
    bad = not math.isfinite(number)
    if low is not None:
        bad = bad or number < low or (low_open and number == low)
    if high is not None:
        bad = bad or number > high or (high_open and number == high)
    if bad:
        raise ValueError(f'{name} = {value!r} is out of range; allowed range '
                         f'{_interval(low, high, low_open, high_open)}')


def check_choice(name: str, value: Any, choices) -> None:
    """Raise ``ValueError`` naming ``name`` and ``value`` unless ``value`` is in ``choices``."""
    if value not in choices:
        raise ValueError(f'{name} = {value!r} is not allowed; choose one of {sorted(choices)}')


def _check_int(name: str, value: Any, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f'{name} = {value!r} is not an integer; allowed range [{low}, {high}]')
    check_range(name, value, low, high)


def _interval(low, high, low_open: bool, high_open: bool) -> str:
    lo = '-inf' if low is None else repr(low)
    hi = 'inf' if high is None else repr(high)
    return (f"{'(' if low_open or low is None else '['}{lo}, {hi}"
            f"{')' if high_open or high is None else ']'}")


@dataclass(frozen=True)
class Rule:
    """The allowed values of one parameter, as data (checked here, shown by the nodes).

    Attributes
    ----------
    kind : str
        ``range`` (a finite number in [low, high]), ``integer`` (an int in [low, high]),
        ``boolean`` or ``choice`` (one of ``choices``).
    low, high : float or None
        Bounds (None: unbounded).
    low_open, high_open : bool
        Whether a bound is excluded.
    choices : tuple
        The allowed values of a ``choice``.
    note : str
        A further condition in words (checked by the dataclass itself).
    """

    kind: str
    low: Any = None
    high: Any = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    note: str = ''

    @classmethod
    def range(cls, low=None, high=None, low_open: bool = False, high_open: bool = False,
              note: str = '') -> 'Rule':
        """A number in [low, high] (open where said); ``note`` states a further condition
        that ``__post_init__`` checks."""
        return cls('range', low, high, low_open, high_open, note=note)

    @classmethod
    def integer(cls, low: int, high: int) -> 'Rule':
        """An integer in [low, high]."""
        return cls('integer', low, high)

    @classmethod
    def boolean(cls) -> 'Rule':
        """True or false."""
        return cls('boolean')

    @classmethod
    def choice(cls, choices) -> 'Rule':
        """One of ``choices``."""
        return cls('choice', choices=tuple(choices))

    def check(self, name: str, value: Any) -> None:
        """Raise ``ValueError`` naming ``name``, ``value`` and the allowed values."""
        if self.kind == 'boolean':
            if not isinstance(value, bool):
                raise ValueError(f'{name} = {value!r} is not a boolean; allowed values '
                                 '[true, false]')
        elif self.kind == 'choice':
            check_choice(name, value, self.choices)
        elif self.kind == 'integer':
            _check_int(name, value, self.low, self.high)
        else:
            check_range(name, value, self.low, self.high, self.low_open, self.high_open)

    def text(self) -> str:
        """The allowed values in words."""
        if self.kind == 'boolean':
            return 'true or false'
        if self.kind == 'choice':
            return f'one of {sorted(self.choices)}'
        interval = _interval(self.low, self.high, self.low_open, self.high_open)
        return (('integer, ' if self.kind == 'integer' else '') + 'allowed range ' + interval
                + (f', {self.note}' if self.note else ''))


def check_rules(params, group: str, separator: str = '.') -> None:
    """Check every field of a parameter dataclass that has a :class:`Rule` in its ``RULES``
    (named ``<group><separator><field>`` in the messages)."""
    for name, rule in type(params).RULES.items():
        rule.check(f'{group}{separator}{name}', getattr(params, name))


@dataclass(frozen=True)
class PlantParams:
    """Hub + cantilever beam (Table 1 of the paper) and the torque motor.

    Parameters
    ----------
    beam_length_m : float
        Beam length l [m].
    flexural_rigidity_n_m2 : float
        Bending stiffness EI [N m^2].
    mass_per_length_kg_m : float
        Beam mass per unit length rho [kg/m].
    hub_inertia_kg_m2 : float
        Hub moment of inertia I_r about the slew axis [kg m^2].
    hub_radius_m : float
        Hub radius L, where the beam is clamped [m].
    tip_mass_kg : float
        Point mass at the beam tip [kg] (0 for Table 1).
    tip_inertia_kg_m2 : float
        Rotary inertia of the tip mass about its own centre [kg m^2].
    damping_ratio : float
        Modal damping ratio applied to every flexible system mode [-].
    n_modes : int
        Number of assumed (clamped-free) beam modes in the model.
    max_torque_n_m : float
        Motor torque limit [N m]; commands are saturated to +/- this value.
    """

    beam_length_m: float = 0.845
    flexural_rigidity_n_m2: float = 0.175
    mass_per_length_kg_m: float = 9.16e-2
    hub_inertia_kg_m2: float = 0.14
    hub_radius_m: float = 0.0338
    tip_mass_kg: float = 0.0
    tip_inertia_kg_m2: float = 0.0
    damping_ratio: float = 0.0
    n_modes: int = 8
    max_torque_n_m: float = 0.15

    #: Allowed value of each field (validated by check_rules; read by the node descriptors).
    RULES: ClassVar[dict] = {
        'beam_length_m': Rule.range(0.0, 100.0, low_open=True),
        'flexural_rigidity_n_m2': Rule.range(0.0, 1e9, low_open=True),
        'mass_per_length_kg_m': Rule.range(0.0, 1e6, low_open=True),
        'hub_inertia_kg_m2': Rule.range(0.0, 1e9, low_open=True),
        'hub_radius_m': Rule.range(0.0, 100.0),
        'tip_mass_kg': Rule.range(0.0, 1e6),
        'tip_inertia_kg_m2': Rule.range(0.0, 1e6),
        'damping_ratio': Rule.range(0.0, 0.5),
        'n_modes': Rule.integer(1, 40),
        'max_torque_n_m': Rule.range(0.0, 1e6, low_open=True),
    }

    def __post_init__(self):
        check_rules(self, 'plant')

    def with_changes(self, ei_scale: float = 1.0, tip_mass_kg: float | None = None,
                     tip_inertia_kg_m2: float | None = None, hub_inertia_scale: float = 1.0,
                     beam_mass_scale: float = 1.0, damping_ratio: float | None = None
                     ) -> 'PlantParams':
        """A copy of the plant with the mismatches a lab meets; every default is no change.

        Used for the simulated plant only (the model the controllers assume stays as it is).
        Each keyword is validated by name: a scale as ``plant_<keyword>``, an absolute value
        by the copy's own validation (``plant.<field>``), each with its allowed range.

        Parameters
        ----------
        ei_scale : float
            Factor on the bending stiffness EI, in (0, 100] [-].
        tip_mass_kg : float or None
            Point mass at the tip (a payload, an accelerometer) [kg]; None keeps it.
        tip_inertia_kg_m2 : float or None
            Rotary inertia of that payload about its own centre [kg m^2]; None keeps it.
        hub_inertia_scale : float
            Factor on the hub inertia I_r, in (0, 100] [-].
        beam_mass_scale : float
            Factor on the beam mass per length rho, in (0, 100] [-].
        damping_ratio : float or None
            Modal damping ratio of every flexible mode, in [0, 0.5] [-]; None keeps it.
        """
        check_range('plant_ei_scale', ei_scale, 0.0, 100.0, low_open=True)
        check_range('plant_hub_inertia_scale', hub_inertia_scale, 0.0, 100.0, low_open=True)
        check_range('plant_beam_mass_scale', beam_mass_scale, 0.0, 100.0, low_open=True)
        changes = {'flexural_rigidity_n_m2': self.flexural_rigidity_n_m2 * ei_scale,
                   'hub_inertia_kg_m2': self.hub_inertia_kg_m2 * hub_inertia_scale,
                   'mass_per_length_kg_m': self.mass_per_length_kg_m * beam_mass_scale}
        # The absolute values are checked by the copy's own validation (plant.<field>).
        absolute = {'tip_mass_kg': tip_mass_kg, 'tip_inertia_kg_m2': tip_inertia_kg_m2,
                    'damping_ratio': damping_ratio}
        for name, value in absolute.items():
            if value is not None:
                changes[name] = value
        return dataclasses.replace(self, **changes)

    #: The fields :meth:`with_changes` can change (what a simulated plant may differ in).
    MISMATCH_FIELDS = ('flexural_rigidity_n_m2', 'tip_mass_kg', 'tip_inertia_kg_m2',
                       'hub_inertia_kg_m2', 'mass_per_length_kg_m', 'damping_ratio')

    def changes_from(self, model: 'PlantParams') -> dict:
        """How this plant differs from ``model``, as :meth:`with_changes` keywords (the scales
        as ratios, the rest as values): what a recording tells of its simulated plant."""
        return {'ei_scale': self.flexural_rigidity_n_m2 / model.flexural_rigidity_n_m2,
                'tip_mass_kg': self.tip_mass_kg, 'tip_inertia_kg_m2': self.tip_inertia_kg_m2,
                'hub_inertia_scale': self.hub_inertia_kg_m2 / model.hub_inertia_kg_m2,
                'beam_mass_scale': self.mass_per_length_kg_m / model.mass_per_length_kg_m,
                'damping_ratio': self.damping_ratio}

    def describe_changes(self, model: 'PlantParams') -> str:
        """The mismatches of this plant against ``model`` in words (``as the model`` if none);
        the other fields (length, hub radius, modes, torque) are not compared."""
        c = self.changes_from(model)
        words = [f'EI x{c["ei_scale"]:.3f}' if c['ei_scale'] != 1.0 else '',
                 f'tip mass {c["tip_mass_kg"]:g} kg' if c['tip_mass_kg'] != model.tip_mass_kg
                 else '',
                 f'tip inertia {c["tip_inertia_kg_m2"]:g} kg m^2'
                 if c['tip_inertia_kg_m2'] != model.tip_inertia_kg_m2 else '',
                 f'hub inertia x{c["hub_inertia_scale"]:.3f}'
                 if c['hub_inertia_scale'] != 1.0 else '',
                 f'beam mass x{c["beam_mass_scale"]:.3f}' if c['beam_mass_scale'] != 1.0 else '',
                 f'damping {c["damping_ratio"]:g}' if c['damping_ratio'] != model.damping_ratio
                 else '']
        return ', '.join(w for w in words if w) or 'as the model'


@dataclass(frozen=True)
class SensorParams:
    """Strain-gauge bridge with ADC, and hub encoder.

    Parameters
    ----------
    gauge_gain_v_per_n_m : float
        Bridge + amplifier sensitivity [V per N m of root bending moment].
    gauge_offset_v : float
        Bridge output at zero moment [V]; removed by the calibration.
    gauge_noise_v : float
        Standard deviation of white Gaussian noise at the amplifier output [V].
    adc_bits : int
        ADC resolution [bits].
    adc_min_v, adc_max_v : float
        ADC input range [V]; the output saturates outside it.
    encoder_counts_per_rev : int
        Hub encoder resolution [counts per revolution].
    rate_window_samples : int
        Length of the least-squares (Savitzky-Golay, quadratic) differentiator window that
        turns encoder angle into hub rate [samples].
    """

    gauge_gain_v_per_n_m: float = 10.0
    gauge_offset_v: float = 0.0
    gauge_noise_v: float = 0.0
    adc_bits: int = 12
    adc_min_v: float = -5.0
    adc_max_v: float = 5.0
    encoder_counts_per_rev: int = 65536
    rate_window_samples: int = 21

    #: Allowed value of each field (validated by check_rules; read by the node descriptors).
    RULES: ClassVar[dict] = {
        'gauge_gain_v_per_n_m': Rule.range(0.0, 1e9, low_open=True),
        'gauge_offset_v': Rule.range(-1e3, 1e3),
        'gauge_noise_v': Rule.range(0.0, 1e3),
        'adc_bits': Rule.integer(2, 32),
        'adc_min_v': Rule.range(-1e3, 1e3),
        'adc_max_v': Rule.range(-1e3, 1e3, note='above sensors.adc_min_v'),
        'encoder_counts_per_rev': Rule.integer(4, 2 ** 40),
        'rate_window_samples': Rule.integer(3, 1000),
    }

    def __post_init__(self):
        check_rules(self, 'sensors')
        # The ADC range must not be empty.
        check_range('sensors.adc_max_v', self.adc_max_v, self.adc_min_v, 1e3, low_open=True)


@dataclass(frozen=True)
class ManeuverParams:
    """The rest-to-rest slew.

    Parameters
    ----------
    slew_angle_deg : float
        Desired slew angle theta_f [deg] (typed by a person; see ``slew_angle_rad``).
    sample_rate_hz : float
        Control and measurement sample rate [Hz].
    residual_window_s : float
        Length of the window after the last switch in which residual vibration is measured [s].
    """

    slew_angle_deg: float = 60.0
    sample_rate_hz: float = 1000.0
    residual_window_s: float = 3.0

    #: Allowed value of each field (validated by check_rules; read by the node descriptors).
    RULES: ClassVar[dict] = {
        'slew_angle_deg': Rule.range(0.0, 360.0, low_open=True),
        'sample_rate_hz': Rule.range(10.0, 1e5),
        'residual_window_s': Rule.range(0.0, 60.0, low_open=True),
    }

    def __post_init__(self):
        check_rules(self, 'maneuver')

    @property
    def slew_angle_rad(self) -> float:
        """Desired slew angle theta_f [rad]."""
        return math.radians(self.slew_angle_deg)

    @property
    def dt_s(self) -> float:
        """Sample period [s]."""
        return 1.0 / self.sample_rate_hz


DL_RULES = ('eq11', 'estimator')


def check_estimator_used(controller: str, estimator: str | None) -> None:
    """Refuse ``--estimator`` with a controller that uses no estimator (only ADL does), so
    that an option is never ignored silently."""
    if estimator is not None and controller != 'adl':
        raise ValueError(f'--estimator = {estimator!r} is not used by --controller = '
                         f'{controller!r}; only adl uses an estimator (leave --estimator out)')


@dataclass(frozen=True)
class ControllerParams:
    """Settings of the command generators (bang-bang, ZV/ZVD/EI, DL and ADL).

    Parameters
    ----------
    allowable_root_moment_n_m : float
        Allowable root bending moment D_lim [N m] (absolute value).
    trigger_fraction : float
        Fraction of the allowable moment at which t* is taken (0.4 in the paper) [-].
    dl_ratio : float
        Deflection limit DL used by the traditional (non-adaptive) DL shaper [-].
    ei_vtol_ratio : float
        Vibration tolerance of the EI shaper [-].
    adl_dl_rule : str
        ``eq11``: DL from t* by eq (11) (the paper); ``estimator``: A3 from the static
        moment gain the estimator identified (when it provides one, else eq 11).
    adl_mode2_shaping : bool
        Convolve the ADL command with a ZV shaper at the estimated second mode so that the
        switches do not excite it (not in the paper).
    adl_mid_coast_correction : bool
        Lengthen or shorten the mid coast t5 - t4 so that the t4/t5 pair cancels the
        first-mode vibration the first half left (t3 timed on an omega_1 less accurate than
        the last refinement's); the command stays antisymmetric (not in the paper).
    adl_hold_correction : bool
        Once the hold has begun, correct it from each later estimate's static gain and
        omega_1: two or three steps bring it to (1 - limit_margin_ratio) x the allowable
        moment for the identified gain with the first mode cancelled, the first-mode moment
        never above that level in between (or, where it already is, as little as such steps
        allow); for a plant whose gain is not the model's (a tip mass, the hub's inertia,
        the beam's mass); mirrored in the deceleration hold (not in the paper).
    adl_hold_mode2_pulse : bool
        With the hold correction, also cancel the second-mode vibration the first half
        leaves at the omega_2 identified in the hold (the first coast cancelled it at the
        omega_2 of the t* estimate, off by several per cent where the gain is not the
        model's): a dip of the hold to zero torque, before the first mode's correction steps
        (which include its first-mode effect), mirrored in the deceleration hold; and the
        correction steps' own mode-2 and mode-3 splits spaced for the hold's estimate (not in
        the paper).
    adl_hold_gain_margin_ratio : float
        With the hold correction (and its estimate, ``estimator.refine_hold_delay_s``) on,
        the hold step at t3 is A3 / (1 + this), so that a plant whose gain is this much above
        the estimate's stays below the target until the correction [-].
    plausible_omega_min_ratio, plausible_omega_max_ratio : float
        An estimate of omega_1 outside [min, max] x the model's omega_1 is rejected.
    fallback_margin_ratio : float
        When no usable estimate is available when t2 is due, the controller uses the model's
        omega_1 multiplied by this factor (>= 1 switches earlier, i.e. more conservative).
    limit_margin_ratio : float
        With ``adl_dl_rule: estimator`` the hold level is designed for
        (1 - limit_margin_ratio) x the allowable moment, a margin for estimation error [-].
    residual_tolerance_ratio : float
        Largest residual vibration accepted after the command, as a fraction of the
        allowable moment: a run whose residual estimated from the measured moment is above
        it is flagged ``residual_exceeded`` (``core.guards.ResidualMonitor``); nothing is
        commanded from it [-].
    estimate_latency_s : float
        Modelled delay from the end of an estimation window to its estimate reaching the
        controller (the estimator's compute time and the transport): the estimate is applied
        this long after its window in every mode (offline, lockstep, real time) [s].
    last_estimate_latency_s : float
        The same for the last refinement (the ``estimator.refine_late_delay_s`` window, when
        there is one), which only t4..t8 use, a few hundred ms later: the longest window,
        whose estimate takes the longest to compute, gets a budget a loaded machine meets
        [s].
    plan_lead_s : float
        A decision changes the torque plan no earlier than this long after the last sample
        it is based on, so that the revision reaches the driver before it takes effect (the
        transport from the sensors to the controller and from the controller to the driver
        must fit in it); it is also how far the lockstep plant may run ahead [s].
    t4_lead_s : float
        The same for the t4 decision of ADL (eq 14, taken from the rigid state extrapolated
        this far ahead under the hold torque), at least ``plan_lead_s``: t4 is the one
        decision whose revision otherwise has exactly ``plan_lead_s`` to reach the driver,
        and the rigid extrapolation costs nothing measurable over tens of ms [s].
    """

    allowable_root_moment_n_m: float = 1.0
    trigger_fraction: float = 0.4
    dl_ratio: float = 0.5
    ei_vtol_ratio: float = 0.05
    adl_dl_rule: str = 'estimator'
    adl_mode2_shaping: bool = True
    adl_mid_coast_correction: bool = False
    adl_hold_correction: bool = False
    adl_hold_mode2_pulse: bool = False
    adl_hold_gain_margin_ratio: float = 0.0
    plausible_omega_min_ratio: float = 0.5
    plausible_omega_max_ratio: float = 2.0
    fallback_margin_ratio: float = 1.0
    limit_margin_ratio: float = 0.0
    residual_tolerance_ratio: float = 0.05
    estimate_latency_s: float = 0.0
    last_estimate_latency_s: float = 0.0
    plan_lead_s: float = 0.0
    t4_lead_s: float = 0.0

    #: Allowed value of each field (validated by check_rules; read by the node descriptors).
    RULES: ClassVar[dict] = {
        'allowable_root_moment_n_m': Rule.range(0.0, 1e9, low_open=True),
        'trigger_fraction': Rule.range(0.0, 1.0, low_open=True, high_open=True),
        'dl_ratio': Rule.range(0.0, 0.5, low_open=True),
        'ei_vtol_ratio': Rule.range(0.0, 0.5, low_open=True),
        'adl_dl_rule': Rule.choice(DL_RULES),
        'adl_mode2_shaping': Rule.boolean(),
        'adl_mid_coast_correction': Rule.boolean(),
        'adl_hold_correction': Rule.boolean(),
        'adl_hold_mode2_pulse': Rule.boolean(),
        'adl_hold_gain_margin_ratio': Rule.range(0.0, 10.0),
        'plausible_omega_min_ratio': Rule.range(0.0, 1.0, low_open=True),
        'plausible_omega_max_ratio': Rule.range(1.0, 100.0),
        'fallback_margin_ratio': Rule.range(1.0, 10.0),
        'limit_margin_ratio': Rule.range(0.0, 0.5),
        'residual_tolerance_ratio': Rule.range(0.0, 10.0, low_open=True),
        'estimate_latency_s': Rule.range(0.0, 1.0),
        'last_estimate_latency_s': Rule.range(0.0, 1.0),
        'plan_lead_s': Rule.range(0.0, 1.0),
        't4_lead_s': Rule.range(0.0, 1.0),
    }

    def __post_init__(self):
        check_rules(self, 'controller')


@dataclass(frozen=True)
class EstimatorParams:
    """Frequency estimator settings.

    Parameters
    ----------
    name : str
        Estimator name (see ``adl_slew.core.estimators.ESTIMATORS``).
    etfe_n_fft : int
        FFT length of the ETFE; the data window is zero-padded to it (1024 in the paper).
    search_min_ratio, search_max_ratio : float
        The frequency search band, as multiples of the model's frequencies.
    gain_prior_ratio : float
        Relative standard deviation of the prior on the static root-moment gain (moment per
        unit torque) around the model's value, used by ``model_fit``; 0 takes the model's gain
        as exact, a large value (e.g. 100) leaves it free [-].
    refine_delay_s : float
        Time after t* at which the estimator runs again on the grown window (which then holds
        the free first-mode oscillation after t2), so the controller can re-time t3 and use
        the refined omega_1 for the second half; 0 disables it (the paper has no refinement)
        [s].
    refine_hold_delay_s : float
        Time after t* of an estimate on a window that holds the start of the hold, where the
        static gain and omega_1 are told apart to 1-2 %: the hold correction
        (``controller.adl_hold_correction``) uses it; 0 disables it, else between
        ``refine_delay_s`` and ``refine_late_delay_s`` [s].
    refine_late_delay_s : float
        Time after t* of a last estimate on the window that now holds the whole first coast;
        too late to re-time t3, it sets omega_1 for t4..t8 (where a 1 % error leaves ~4 % of
        first-mode residual); 0 disables it [s].
    free_fit_min_samples : int
        ``model_fit`` on a window at least this long (the refinements) also fits the static
        gain without its prior and the ratio omega_2 / omega_1, and reports them instead of
        the model-bound fit when the data disagree with the model beyond what the noise
        explains (``model_mismatch``); 0 never does [samples].
    mismatch_chi2 : float
        Threshold of that consistency check: the drop of the least-squares cost (in units
        of the noise variance) from the model-bound fit to the free one, a chi-square with 2
        degrees of freedom when the model is right (30: a false alarm rate of 3e-7) [-].
    """

    name: str = 'model_fit'
    etfe_n_fft: int = 1024
    search_min_ratio: float = 0.5
    search_max_ratio: float = 2.0
    gain_prior_ratio: float = 0.01
    refine_delay_s: float = 0.1
    refine_hold_delay_s: float = 0.0
    refine_late_delay_s: float = 0.0
    free_fit_min_samples: int = 0
    mismatch_chi2: float = 30.0

    #: Allowed value of each field (validated by check_rules; read by the node descriptors).
    RULES: ClassVar[dict] = {
        'etfe_n_fft': Rule.integer(16, 2 ** 20),
        'search_min_ratio': Rule.range(0.0, 1.0, low_open=True),
        'search_max_ratio': Rule.range(1.0, 100.0),
        'gain_prior_ratio': Rule.range(0.0, 1e6),
        'refine_delay_s': Rule.range(0.0, 10.0),
        'refine_hold_delay_s': Rule.range(0.0, 10.0),
        'refine_late_delay_s': Rule.range(0.0, 10.0),
        'free_fit_min_samples': Rule.integer(0, 10 ** 7),
        'mismatch_chi2': Rule.range(0.0, 1e9, low_open=True),
    }

    def __post_init__(self):
        check_rules(self, 'estimator')
        # The name is checked against the registry where it is used
        # (adl_slew.core.estimators.check_estimator), which this module cannot import.
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ValueError(f'estimator.name = {self.name!r} is not an estimator name '
                             '(a non-empty identifier)')
        if 0.0 < self.refine_late_delay_s <= self.refine_delay_s:
            raise ValueError(f'estimator.refine_late_delay_s = {self.refine_late_delay_s!r} '
                             'is not allowed; allowed: 0 (off) or more than '
                             f'estimator.refine_delay_s = {self.refine_delay_s!r}')
        if 0.0 < self.refine_hold_delay_s and not (
                self.refine_delay_s < self.refine_hold_delay_s
                and (self.refine_late_delay_s == 0.0
                     or self.refine_hold_delay_s < self.refine_late_delay_s)):
            raise ValueError(f'estimator.refine_hold_delay_s = {self.refine_hold_delay_s!r} '
                             'is not allowed; allowed: 0 (off) or more than '
                             f'estimator.refine_delay_s = {self.refine_delay_s!r} and less '
                             'than estimator.refine_late_delay_s = '
                             f'{self.refine_late_delay_s!r} (when that is on)')


def estimation_window_latencies_s(params: EstimatorParams, controller: ControllerParams
                                  ) -> list[float]:
    """The modelled latency of each window of :func:`estimation_window_ends`, in order [s]:
    ``controller.estimate_latency_s``, and ``controller.last_estimate_latency_s`` for the
    ``refine_late_delay_s`` window."""
    out = [controller.estimate_latency_s]
    for delay in (params.refine_delay_s, params.refine_hold_delay_s):
        if delay > 0.0:
            out.append(controller.estimate_latency_s)
    if params.refine_late_delay_s > 0.0:
        out.append(controller.last_estimate_latency_s)
    return out


def estimation_window_ends(k_star: int, params: EstimatorParams, dt_s: float) -> list[int]:
    """Samples (exclusive ends) of the windows the estimator runs on after t* = k_star dt.

    The first ends just after t* (step 2 of the paper); the refinements, when enabled, end
    ``refine_delay_s``, ``refine_hold_delay_s`` and ``refine_late_delay_s`` later. The offline
    simulation and the estimator node both use this, so they estimate on the same windows.
    """
    ends = [k_star + 1]
    for delay in (params.refine_delay_s, params.refine_hold_delay_s,
                  params.refine_late_delay_s):
        if delay > 0.0:
            ends.append(k_star + 1 + int(round(delay / dt_s)))
    return ends


@dataclass(frozen=True)
class TestbedConfig:
    """Everything that defines a scenario; ``plant`` is also the model the controllers use."""

    plant: PlantParams = field(default_factory=PlantParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    maneuver: ManeuverParams = field(default_factory=ManeuverParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)

    def to_dict(self) -> dict:
        """Nested plain dict (the ``ros__parameters`` layout)."""
        return dataclasses.asdict(self)


_GROUPS = {'plant': PlantParams, 'sensors': SensorParams, 'maneuver': ManeuverParams,
           'controller': ControllerParams, 'estimator': EstimatorParams}


#: Values a parameter file (or a node's parameters) must give: the limits, the sensor
#: calibration, the plant the model is built from and the maneuver itself. A run must never
#: take one of these from a built-in default (README: "Which values have defaults, and why
#: each is safe"); the dataclass defaults stay for code and tests that build configs directly.
REQUIRED = {
    'plant': ('beam_length_m', 'flexural_rigidity_n_m2', 'mass_per_length_kg_m',
              'hub_inertia_kg_m2', 'hub_radius_m', 'tip_mass_kg', 'tip_inertia_kg_m2',
              'max_torque_n_m'),
    'sensors': ('gauge_gain_v_per_n_m', 'gauge_offset_v', 'gauge_noise_v', 'adc_bits',
                'adc_min_v', 'adc_max_v', 'encoder_counts_per_rev'),
    'maneuver': ('slew_angle_deg', 'sample_rate_hz'),
    'controller': ('allowable_root_moment_n_m', 'trigger_fraction', 'limit_margin_ratio'),
    'estimator': (),
}


def required_names(groups: Iterable[str] | None = None) -> list[str]:
    """Dotted names of the :data:`REQUIRED` values of ``groups`` (default: all groups)."""
    return [f'{group}.{key}' for group in (REQUIRED if groups is None else groups)
            for key in REQUIRED[group]]


def config_from_dict(params: Mapping[str, Any], source: str = 'config',
                     complete: Iterable[str] | None = None) -> TestbedConfig:
    """Build a :class:`TestbedConfig` from a nested ``{group: {key: value}}`` mapping.

    Unknown groups or keys are refused by name, so that a typo never silently falls back to a
    default; so is a missing :data:`REQUIRED` value of the groups in ``complete`` (default:
    every group), after the values given have been validated.
    """
    if not isinstance(params, Mapping):
        raise ValueError(f'{source}: the parameters must be a mapping of groups, '
                         f'got {type(params).__name__}')
    groups = {}
    for group, values in params.items():
        if group not in _GROUPS:
            raise ValueError(f'{source}: unknown parameter group {group!r}; '
                             f'known groups {sorted(_GROUPS)}')
        if not isinstance(values, Mapping):
            raise ValueError(f'{source}: parameter group {group!r} must be a mapping, '
                             f'got {values!r}')
        cls = _GROUPS[group]
        names = {f.name for f in dataclasses.fields(cls)}
        for key in values:
            if key not in names:
                raise ValueError(f'{source}: unknown parameter {group}.{key}; '
                                 f'known {sorted(names)}')
        groups[group] = cls(**values)
    missing = [name for name in required_names(complete)
               if name.partition('.')[2] not in params.get(name.partition('.')[0], {})]
    if missing:
        raise ValueError(f'{source}: missing required parameter(s) {", ".join(missing)}; '
                         'safety values (limits, sensor calibration, plant, maneuver) have '
                         'no default and must be given')
    return TestbedConfig(**groups)


def default_config_path() -> Path:
    """Locate ``config/table1.yaml``: ADL_SLEW_CONFIG, the source tree, or an install share."""
    candidates = []
    if os.environ.get('ADL_SLEW_CONFIG'):
        candidates.append(Path(os.environ['ADL_SLEW_CONFIG']))
    candidates.append(Path(__file__).resolve().parents[2] / 'config' / DEFAULT_CONFIG_NAME)
    for prefix in [sys.prefix] + os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / 'adl_slew' / 'config' /
                              DEFAULT_CONFIG_NAME)
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError('config: cannot find ' + DEFAULT_CONFIG_NAME + ' in ' +
                            ', '.join(str(p) for p in candidates))


def load_config(path: str | os.PathLike | None = None, *more: str | os.PathLike
                ) -> TestbedConfig:
    """Load ROS 2 parameter YAML files into one validated :class:`TestbedConfig`.

    Parameters
    ----------
    path : path-like or None
        The file; ``None`` loads the package's ``table1.yaml``.
    *more : path-like
        Later files (like further ``--params-file``): their parameter groups override the
        earlier ones parameter by parameter; their other parameters (a node's own, e.g.
        ``mode``) are not part of the scenario and are skipped.

    Raises
    ------
    FileNotFoundError
        If a file does not exist (the message names it).
    ValueError
        If a file is not valid YAML or not a parameter file, a parameter is unknown or out of
        range (the message names it, its value and the allowed range), or the first file
        lacks a :data:`REQUIRED` value (the message names every one missing).
    """
    path = Path(path) if path is not None else default_config_path()
    params = _read_params(path)
    if not params:
        raise ValueError(f'config: {str(path)!r} has no "<node>: ros__parameters:" section')
    cfg = config_from_dict(params, source=str(path))
    for extra in more:
        cfg = with_params_file(cfg, extra)
    return cfg


def with_params_file(cfg: TestbedConfig, path: str | os.PathLike) -> TestbedConfig:
    """``cfg`` with the parameter groups of a later parameter file applied over it.

    The file's other parameters (a node's own, e.g. ``mode``) are not part of the scenario
    and are skipped; unknown keys inside a group are refused by name.
    """
    params = cfg.to_dict()
    for group, values in _read_params(Path(path)).items():
        if group in _GROUPS and isinstance(values, dict):
            params[group].update(values)
    return config_from_dict(params, source=str(path))


def _read_params(path: Path) -> dict:
    """The ``ros__parameters`` of every section of a parameter file, merged in order.

    The file is read as rcl reads it (:func:`adl_slew.core.rcl_yaml.load_rcl_yaml`); a file
    that is not a mapping of node sections is refused by name.
    """
    if path.is_dir():
        raise ValueError(f'config: {str(path)!r} is a directory; give a parameter file')
    if not path.is_file():
        raise FileNotFoundError(f'config: file {str(path)!r} does not exist')
    try:
        text = path.read_text(encoding='utf-8')
    except UnicodeDecodeError as exc:
        raise ValueError(f'config: {str(path)!r} is not UTF-8 text (byte {exc.start})') \
            from None
    except OSError as exc:
        raise ValueError(f'config: {str(path)!r} cannot be read: {exc.strerror}') from None
    document = load_rcl_yaml(text, f'config: {str(path)!r}')
    if document is None:
        document = {}
    if not isinstance(document, dict):
        raise ValueError(f'config: {str(path)!r} must map node names to '
                         f'"ros__parameters:" sections; its top level is a '
                         f'{type(document).__name__}')
    params: dict = {}
    for section in document.values():
        if isinstance(section, dict) and 'ros__parameters' in section:
            values = section['ros__parameters'] or {}
            if not isinstance(values, dict):
                raise ValueError(f'config: {str(path)!r}: ros__parameters must be a mapping, '
                                 f'got {values!r}')
            # Later sections override earlier ones parameter by parameter, as ROS 2 does.
            for group, values in values.items():
                if isinstance(values, dict):
                    params.setdefault(group, {}).update(values)
                else:
                    params[group] = values
    return params
