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
from typing import Any, Mapping

import yaml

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
    lo_txt = '-inf' if low is None else repr(low)
    hi_txt = 'inf' if high is None else repr(high)
    allowed = f"{'(' if low_open or low is None else '['}{lo_txt}, {hi_txt}" \
              f"{')' if high_open or high is None else ']'}"
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} = {value!r} is not a number; allowed range {allowed}') from None
    bad = not math.isfinite(number)
    if low is not None:
        bad = bad or number < low or (low_open and number == low)
    if high is not None:
        bad = bad or number > high or (high_open and number == high)
    if bad:
        raise ValueError(f'{name} = {value!r} is out of range; allowed range {allowed}')


def check_choice(name: str, value: Any, choices) -> None:
    """Raise ``ValueError`` naming ``name`` and ``value`` unless ``value`` is in ``choices``."""
    if value not in choices:
        raise ValueError(f'{name} = {value!r} is not allowed; choose one of {sorted(choices)}')


def _check_int(name: str, value: Any, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f'{name} = {value!r} is not an integer; allowed range [{low}, {high}]')
    check_range(name, value, low, high)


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

    def __post_init__(self):
        check_range('plant.beam_length_m', self.beam_length_m, 0.0, 100.0, low_open=True)
        check_range('plant.flexural_rigidity_n_m2', self.flexural_rigidity_n_m2, 0.0, 1e9,
                    low_open=True)
        check_range('plant.mass_per_length_kg_m', self.mass_per_length_kg_m, 0.0, 1e6,
                    low_open=True)
        check_range('plant.hub_inertia_kg_m2', self.hub_inertia_kg_m2, 0.0, 1e9, low_open=True)
        check_range('plant.hub_radius_m', self.hub_radius_m, 0.0, 100.0)
        check_range('plant.tip_mass_kg', self.tip_mass_kg, 0.0, 1e6)
        check_range('plant.tip_inertia_kg_m2', self.tip_inertia_kg_m2, 0.0, 1e6)
        check_range('plant.damping_ratio', self.damping_ratio, 0.0, 0.5)
        _check_int('plant.n_modes', self.n_modes, 1, 40)
        check_range('plant.max_torque_n_m', self.max_torque_n_m, 0.0, 1e6, low_open=True)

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

    def __post_init__(self):
        check_range('sensors.gauge_gain_v_per_n_m', self.gauge_gain_v_per_n_m, 0.0, 1e9,
                    low_open=True)
        check_range('sensors.gauge_offset_v', self.gauge_offset_v, -1e3, 1e3)
        check_range('sensors.gauge_noise_v', self.gauge_noise_v, 0.0, 1e3)
        _check_int('sensors.adc_bits', self.adc_bits, 2, 32)
        check_range('sensors.adc_min_v', self.adc_min_v, -1e3, 1e3)
        check_range('sensors.adc_max_v', self.adc_max_v, self.adc_min_v, 1e3, low_open=True)
        _check_int('sensors.encoder_counts_per_rev', self.encoder_counts_per_rev, 4, 2 ** 40)
        _check_int('sensors.rate_window_samples', self.rate_window_samples, 3, 1000)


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

    def __post_init__(self):
        check_range('maneuver.slew_angle_deg', self.slew_angle_deg, 0.0, 360.0, low_open=True)
        check_range('maneuver.sample_rate_hz', self.sample_rate_hz, 10.0, 1e5)
        check_range('maneuver.residual_window_s', self.residual_window_s, 0.0, 60.0,
                    low_open=True)

    @property
    def slew_angle_rad(self) -> float:
        """Desired slew angle theta_f [rad]."""
        return math.radians(self.slew_angle_deg)

    @property
    def dt_s(self) -> float:
        """Sample period [s]."""
        return 1.0 / self.sample_rate_hz


CONTROLLERS = ('bang_bang', 'zv', 'zvd', 'ei', 'dl', 'adl')
#: Estimator names (``adl_slew.core.estimators.ESTIMATORS`` has one function per name).
ESTIMATOR_NAMES = ('etfe', 'model_fit')
DL_RULES = ('eq11', 'estimator')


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
    plausible_omega_min_ratio, plausible_omega_max_ratio : float
        An estimate of omega_1 outside [min, max] x the model's omega_1 is rejected.
    fallback_margin_ratio : float
        When no usable estimate is available when t2 is due, the controller uses the model's
        omega_1 multiplied by this factor (>= 1 switches earlier, i.e. more conservative).
    limit_margin_ratio : float
        With ``adl_dl_rule: estimator`` the hold level is designed for
        (1 - limit_margin_ratio) x the allowable moment, a margin for estimation error [-].
    estimate_latency_s : float
        Offline simulation only: delay between t* and the estimate reaching the controller,
        standing in for the estimator process and the transport [s].
    """

    allowable_root_moment_n_m: float = 1.0
    trigger_fraction: float = 0.4
    dl_ratio: float = 0.5
    ei_vtol_ratio: float = 0.05
    adl_dl_rule: str = 'estimator'
    adl_mode2_shaping: bool = True
    adl_mid_coast_correction: bool = False
    plausible_omega_min_ratio: float = 0.5
    plausible_omega_max_ratio: float = 2.0
    fallback_margin_ratio: float = 1.0
    limit_margin_ratio: float = 0.0
    estimate_latency_s: float = 0.0

    def __post_init__(self):
        check_range('controller.allowable_root_moment_n_m', self.allowable_root_moment_n_m,
                    0.0, 1e9, low_open=True)
        check_range('controller.trigger_fraction', self.trigger_fraction, 0.0, 1.0,
                    low_open=True, high_open=True)
        check_range('controller.dl_ratio', self.dl_ratio, 0.0, 0.5, low_open=True)
        check_range('controller.ei_vtol_ratio', self.ei_vtol_ratio, 0.0, 0.5, low_open=True)
        check_choice('controller.adl_dl_rule', self.adl_dl_rule, DL_RULES)
        if not isinstance(self.adl_mode2_shaping, bool):
            raise ValueError(f'controller.adl_mode2_shaping = {self.adl_mode2_shaping!r} '
                             'is not a boolean; allowed values [true, false]')
        if not isinstance(self.adl_mid_coast_correction, bool):
            raise ValueError('controller.adl_mid_coast_correction = '
                             f'{self.adl_mid_coast_correction!r} is not a boolean; allowed '
                             'values [true, false]')
        check_range('controller.plausible_omega_min_ratio', self.plausible_omega_min_ratio,
                    0.0, 1.0, low_open=True)
        check_range('controller.plausible_omega_max_ratio', self.plausible_omega_max_ratio,
                    1.0, 100.0)
        check_range('controller.fallback_margin_ratio', self.fallback_margin_ratio, 1.0, 10.0)
        check_range('controller.limit_margin_ratio', self.limit_margin_ratio, 0.0, 0.5)
        check_range('controller.estimate_latency_s', self.estimate_latency_s, 0.0, 1.0)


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
    refine_late_delay_s: float = 0.0
    free_fit_min_samples: int = 0
    mismatch_chi2: float = 30.0

    def __post_init__(self):
        check_choice('estimator.name', self.name, ESTIMATOR_NAMES)
        _check_int('estimator.etfe_n_fft', self.etfe_n_fft, 16, 2 ** 20)
        check_range('estimator.search_min_ratio', self.search_min_ratio, 0.0, 1.0,
                    low_open=True)
        check_range('estimator.search_max_ratio', self.search_max_ratio, 1.0, 100.0)
        check_range('estimator.gain_prior_ratio', self.gain_prior_ratio, 0.0, 1e6)
        check_range('estimator.refine_delay_s', self.refine_delay_s, 0.0, 10.0)
        check_range('estimator.refine_late_delay_s', self.refine_late_delay_s, 0.0, 10.0)
        _check_int('estimator.free_fit_min_samples', self.free_fit_min_samples, 0, 10 ** 7)
        check_range('estimator.mismatch_chi2', self.mismatch_chi2, 0.0, 1e9, low_open=True)
        if 0.0 < self.refine_late_delay_s <= self.refine_delay_s:
            raise ValueError(f'estimator.refine_late_delay_s = {self.refine_late_delay_s!r} '
                             'is not allowed; allowed: 0 (off) or more than '
                             f'estimator.refine_delay_s = {self.refine_delay_s!r}')


def estimation_window_ends(k_star: int, params: EstimatorParams, dt_s: float) -> list[int]:
    """Samples (exclusive ends) of the windows the estimator runs on after t* = k_star dt.

    The first ends just after t* (step 2 of the paper); the refinements, when enabled, end
    ``refine_delay_s`` and ``refine_late_delay_s`` later. The offline simulation and the
    estimator node both use this, so they estimate on the same windows.
    """
    ends = [k_star + 1]
    for delay in (params.refine_delay_s, params.refine_late_delay_s):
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


def config_from_dict(params: Mapping[str, Any], source: str = 'config') -> TestbedConfig:
    """Build a :class:`TestbedConfig` from a nested ``{group: {key: value}}`` mapping.

    Unknown groups or keys are refused by name, so that a typo never silently falls back to a
    default.
    """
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
        If a parameter is unknown or out of range (the message names it, its value and the
        allowed range).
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
    """The ``ros__parameters`` of every section of a parameter file, merged in order."""
    if not path.is_file():
        raise FileNotFoundError(f'config: file {str(path)!r} does not exist')
    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream) or {}
    params: dict = {}
    for section in document.values():
        if isinstance(section, dict) and 'ros__parameters' in section:
            # Later sections override earlier ones parameter by parameter, as ROS 2 does.
            for group, values in (section['ros__parameters'] or {}).items():
                if isinstance(values, dict):
                    params.setdefault(group, {}).update(values)
                else:
                    params[group] = values
    return params
