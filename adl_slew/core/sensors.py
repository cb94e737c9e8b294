"""The testbed's sensors: DAQ hardware model and the calibration that undoes it.

Two halves of one signal path, kept apart because they run in different processes: the plant
simulator plays the DAQ (:class:`Daq`: strain-gauge bridge through an ADC, and the hub encoder),
and the sensor node turns raw ADC codes and encoder counts back into physical quantities
(:class:`SensorProcessor`). :class:`SensorChain` joins them for offline simulation.

Both classes are chunk-invariant: feeding N consecutive samples in one call, or split in any
way (one at a time in a 1 kHz node, blocks in offline simulation), gives bit-identical output.
That is what lets an offline run and a graph run of the same scenario agree.

The hub rate is a causal Savitzky-Golay differentiator: the slope at the newest sample of the
least-squares quadratic through the last ``W`` encoder readings. Its weights are rational, so
it is evaluated exactly in integer arithmetic on the counts and scaled to rad/s once.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from adl_slew.core.params import SensorParams, check_range

# Counts are kept within +/- 2**62 so that any difference of two of them fits in int64.
_COUNT_LIMIT = 2 ** 62
_INT64_LIMIT = 2 ** 63 - 1


def _readonly(array: np.ndarray) -> np.ndarray:
    # The dataclasses are frozen; make their arrays so too, since the same result object is
    # handed to several consumers (publisher, recorder, estimator).
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class DaqSample:
    """Raw DAQ readings for a block of samples (what the hardware would deliver).

    Parameters
    ----------
    adc_code : numpy.ndarray of int64
        ADC output code of the strain-gauge channel, in ``[0, 2**adc_bits - 1]`` [-].
    gauge_v : numpy.ndarray of float
        The quantised bridge voltage the code stands for, ``adc_min_v + code * lsb`` [V].
    adc_saturated : numpy.ndarray of bool
        True where the ADC clipped the input to its lowest or highest code.
    encoder_counts : numpy.ndarray of int64
        Multi-turn hub encoder reading [counts].
    """

    adc_code: np.ndarray
    gauge_v: np.ndarray
    adc_saturated: np.ndarray
    encoder_counts: np.ndarray


@dataclass(frozen=True, eq=False)
class Measurement:
    """Calibrated measurements for a block of samples.

    Parameters
    ----------
    gauge_v : numpy.ndarray of float
        Quantised bridge voltage [V].
    root_moment_n_m : numpy.ndarray of float
        Beam root bending moment, ``(gauge_v - gauge_offset_v) / gauge_gain_v_per_n_m`` [N m].
    hub_angle_rad : numpy.ndarray of float
        Hub angle, ``counts * 2 pi / encoder_counts_per_rev`` [rad].
    hub_rate_rad_s : numpy.ndarray of float
        Hub angular rate from the Savitzky-Golay differentiator [rad/s].
    """

    gauge_v: np.ndarray
    root_moment_n_m: np.ndarray
    hub_angle_rad: np.ndarray
    hub_rate_rad_s: np.ndarray


def _adc_lsb_v(params: SensorParams) -> float:
    """ADC step [V]: the range split into ``2**adc_bits`` equal codes."""
    return (params.adc_max_v - params.adc_min_v) / 2 ** params.adc_bits


def _code_to_v(adc_code: np.ndarray, params: SensorParams) -> np.ndarray:
    # One formula shared by the DAQ and the processor, so both report the same gauge_v bits.
    return params.adc_min_v + adc_code * _adc_lsb_v(params)


def adc_code(gauge_v: float, params: SensorParams) -> int:
    """The ADC code a quantised bridge voltage stands for (inverse of :func:`_code_to_v`).

    The DAQ publishes ``adc_min_v + code * lsb``; rounding recovers the code exactly as long
    as the float error is below half an LSB, i.e. for any practical ADC.
    """
    top = 2 ** params.adc_bits - 1
    code = (gauge_v - params.adc_min_v) / _adc_lsb_v(params)
    # Saturated as the ADC is, before the conversion to int (which refuses inf): a reading
    # far outside the range (another DAQ's, a corrupted one) gives the end code.
    if not code < top:
        return top
    return int(round(code)) if code > 0 else 0


def _float_vectors(**arrays) -> list[np.ndarray]:
    """Validate equal-length, finite 1-D float inputs, naming the offending argument."""
    out = []
    for name, value in arrays.items():
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f'{name} = {value!r} is not a numeric array') from None
        if array.ndim != 1:
            raise ValueError(f'{name} must be a 1-D array; got shape {array.shape}')
        if not np.isfinite(array).all():
            bad = np.flatnonzero(~np.isfinite(array))
            raise ValueError(f'{name} has a non-finite value {array[bad[0]]!r} at index '
                             f'{bad[0]}; all values must be finite')
        out.append(array)
    _check_same_length(arrays, out)
    return out


def _int_vectors(limits: dict[str, tuple[int, int]], **arrays) -> list[np.ndarray]:
    """Validate equal-length 1-D integer inputs within ``limits``; return them as int64."""
    out = []
    for name, value in arrays.items():
        array = np.asarray(value)
        if array.ndim != 1:
            raise ValueError(f'{name} must be a 1-D array; got shape {array.shape}')
        # Floats are refused rather than rounded: a fractional count or code means the caller
        # has mixed up raw and calibrated data.
        if array.size and array.dtype.kind not in 'iu':
            raise ValueError(f'{name} must hold integers; got dtype {array.dtype}')
        low, high = limits[name]
        if array.size and (array.min() < low or array.max() > high):
            raise ValueError(f'{name} has values in [{array.min()}, {array.max()}]; '
                             f'allowed range [{low}, {high}]')
        out.append(array.astype(np.int64))
    _check_same_length(arrays, out)
    return out


def _check_same_length(arrays: dict, values: list[np.ndarray]) -> None:
    lengths = {name: value.shape[0] for name, value in zip(arrays, values)}
    if len(set(lengths.values())) > 1:
        raise ValueError(f'inputs must have the same length; got {lengths}')


def _check_window(window_samples: int) -> None:
    if isinstance(window_samples, bool) or not isinstance(window_samples, (int, np.integer)):
        raise ValueError(f'window_samples = {window_samples!r} is not an integer; '
                         'allowed range [3, inf)')
    if window_samples < 3:
        raise ValueError(f'window_samples = {window_samples!r} is out of range; a quadratic '
                         'fit needs at least 3 points; allowed range [3, inf)')


def _det3(m: list[list[Fraction]]) -> Fraction:
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))


@functools.lru_cache(maxsize=32)
def _exact_weights(window_samples: int) -> list[Fraction]:
    """Endpoint-slope weights ``h[k]`` of the quadratic least-squares fit, as fractions.

    Sample ``x[n-k]`` sits at time ``t_k = -k`` [samples]; the fit ``a + b t + c t**2`` has
    ``b = sum_k h[k] x[n-k]`` with ``h[k] = r0 + r1 t_k + r2 t_k**2`` where ``r`` is the
    middle row of the inverse normal matrix (found by Cramer's rule on exact fractions).
    """
    times = [Fraction(-k) for k in range(window_samples)]
    moments = [sum(t ** j for t in times) for j in range(5)]
    normal = [[moments[i + j] for j in range(3)] for i in range(3)]
    det = _det3(normal)
    row = []
    for col in range(3):
        replaced = [[Fraction(int(i == 1)) if j == col else normal[i][j] for j in range(3)]
                    for i in range(3)]
        row.append(_det3(replaced) / det)
    return [row[0] + row[1] * t + row[2] * t * t for t in times]


def rate_filter_coefficients(window_samples: int) -> tuple[np.ndarray, int]:
    """Integer weights of the causal Savitzky-Golay (quadratic) endpoint differentiator.

    The slope at the newest sample of the least-squares quadratic through the last
    ``window_samples`` samples is ``sum_k numerators[k] * x[n-k] / denominator`` per sample
    period (``k = 0`` is the newest sample, as for the ``b`` of ``scipy.signal.lfilter``).

    Parameters
    ----------
    window_samples : int
        Window length W >= 3 [samples].

    Returns
    -------
    numerators : numpy.ndarray of int64
        Shape ``(W,)``; they sum to 0, and ``sum_k numerators[k] * (-k) == denominator``.
    denominator : int
        Smallest common denominator of the exact rational weights.

    Examples
    --------
    >>> rate_filter_coefficients(3)
    (array([ 3, -4,  1]), 2)
    """
    _check_window(window_samples)
    weights = _exact_weights(int(window_samples))
    denominator = math.lcm(*(w.denominator for w in weights))
    numerators = [int(w * denominator) for w in weights]
    if max(denominator, *map(abs, numerators)) > _INT64_LIMIT:
        raise ValueError(f'window_samples = {window_samples!r} is too long: its weights do not '
                         'fit in int64')
    return np.array(numerators, dtype=np.int64), denominator


def rate_filter_properties(window_samples: int, dt_s: float, counts_per_rev: int) -> dict:
    """Figures of merit of the hub-rate differentiator (for the README and for tests).

    Parameters
    ----------
    window_samples : int
        Window length W [samples].
    dt_s : float
        Sample period [s].
    counts_per_rev : int
        Encoder resolution [counts per revolution].

    Returns
    -------
    dict
        ``window_s`` : float
            Window duration ``W * dt_s`` [s].
        ``denominator`` : int
            Common denominator of the integer weights.
        ``ramp_lag_s`` : float
            Lag of the rate estimate behind a rate ramp (constant acceleration),
            ``-dt_s * sum_k h[k] k**2 / 2`` [s]; exactly 0, since a quadratic fit reproduces a
            quadratic angle exactly.
        ``white_noise_gain_per_s`` : float
            rms of the rate output per unit rms of white noise on the angle input,
            ``sqrt(sum_k h[k]**2) / dt_s`` [1/s].
        ``quantisation_rate_noise_rms_rad_s`` : float
            rms rate noise caused by encoder quantisation, modelled as white and uniform over
            one count (``q / sqrt(12)``, ``q = 2 pi / counts_per_rev``) [rad/s]. The model holds
            when the hub moves many counts per window; at rest or crawling the error is
            correlated instead and the output is a steady value or a slow staircase.
    """
    _check_window(window_samples)
    check_range('dt_s', dt_s, 0.0, None, low_open=True)
    check_range('counts_per_rev', counts_per_rev, 1.0, None)
    weights = _exact_weights(int(window_samples))
    _, denominator = rate_filter_coefficients(window_samples)
    # Exact sums first, one conversion to float at the end.
    second_moment = sum(w * k * k for k, w in enumerate(weights))
    gain = math.sqrt(sum(w * w for w in weights)) / dt_s
    count_rad = 2.0 * math.pi / counts_per_rev
    return {
        'window_s': window_samples * dt_s,
        'denominator': denominator,
        'ramp_lag_s': float(-second_moment / 2) * dt_s,
        'white_noise_gain_per_s': gain,
        'quantisation_rate_noise_rms_rad_s': count_rad / math.sqrt(12.0) * gain,
    }


class Daq:
    """Model of the DAQ hardware: strain-gauge bridge through an ADC, and the hub encoder.

    Bridge voltage ``v = gauge_offset_v + gauge_gain_v_per_n_m * moment + noise`` with white
    Gaussian noise of standard deviation ``gauge_noise_v`` (set it to 0 for a noise-free DAQ).
    The ADC is a mid-tread quantiser with ``lsb = (adc_max_v - adc_min_v) / 2**adc_bits``:
    ``code = clip(rint((v - adc_min_v) / lsb), 0, 2**adc_bits - 1)``, where ``rint`` rounds
    half to even (``numpy.rint``). The top code thus stands for ``adc_max_v - lsb`` and inputs
    from ``adc_max_v - lsb / 2`` up are flagged as saturated. The encoder reads
    ``rint(angle * counts_per_rev / (2 pi))`` counts, multi-turn.

    Parameters
    ----------
    params : SensorParams
        Sensor parameters.
    seed : int
        Seed of the gauge noise generator (``numpy.random.default_rng``) [-].

    Notes
    -----
    The noise is drawn with ``rng.standard_normal(n)`` for each block; numpy's Generator
    yields the same sequence whether it is drawn in one call or many, which makes the DAQ
    chunk-invariant.
    """

    def __init__(self, params: SensorParams, seed: int):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f'seed = {seed!r} is not allowed; use an integer in [0, inf)')
        self._params = params
        self._rng = np.random.default_rng(seed)
        self._lsb_v = _adc_lsb_v(params)
        self._max_code = 2 ** params.adc_bits - 1
        self._counts_per_rad = params.encoder_counts_per_rev / (2.0 * math.pi)

    @property
    def counts_per_rad(self) -> float:
        """Encoder counts per radian of hub angle [1/rad]."""
        return self._counts_per_rad

    def noise_state(self) -> dict:
        """The position of the noise stream, for :meth:`rewind`."""
        return self._rng.bit_generator.state

    def rewind(self, state: dict, n_samples: int) -> None:
        """Put the noise stream back to ``state`` and past ``n_samples`` samples' draws."""
        self._rng.bit_generator.state = state
        if self._params.gauge_noise_v > 0.0 and n_samples > 0:
            self._rng.standard_normal(int(n_samples))

    def sample(self, root_moment_n_m: np.ndarray, hub_angle_rad: np.ndarray) -> DaqSample:
        """Digitise a block of true root moments and hub angles.

        Parameters
        ----------
        root_moment_n_m : array_like, shape (n,)
            True beam root bending moment [N m].
        hub_angle_rad : array_like, shape (n,)
            True hub angle [rad].

        Returns
        -------
        DaqSample
            The raw readings.

        Raises
        ------
        ValueError
            If an input is not 1-D, not finite, the lengths differ, or an angle is beyond the
            encoder counter's range (the message names the argument).
        """
        moment, angle = _float_vectors(root_moment_n_m=root_moment_n_m,
                                       hub_angle_rad=hub_angle_rad)
        p = self._params
        volts = p.gauge_offset_v + p.gauge_gain_v_per_n_m * moment
        if p.gauge_noise_v > 0.0:
            volts = volts + p.gauge_noise_v * self._rng.standard_normal(moment.shape[0])
        raw_code = np.rint((volts - p.adc_min_v) / self._lsb_v)
        # clip(raw, 0, top) as two ufuncs (np.clip's wrapper costs more than both); the code
        # differs from the rounded input exactly where that is below 0 or above the top.
        clipped = np.minimum(np.maximum(raw_code, 0.0), float(self._max_code))
        saturated = clipped != raw_code
        code = clipped.astype(np.int64)
        counts = np.rint(angle * self._counts_per_rad)
        if counts.size and np.abs(counts).max() > _COUNT_LIMIT:
            raise ValueError(f'hub_angle_rad reaches {np.abs(angle).max()!r} rad, beyond the '
                             f'encoder counter range of +/- {_COUNT_LIMIT} counts')
        return DaqSample(adc_code=_readonly(code), gauge_v=_readonly(_code_to_v(code, p)),
                         adc_saturated=_readonly(saturated),
                         encoder_counts=_readonly(counts.astype(np.int64)))


class SensorProcessor:
    """Calibration of raw DAQ readings into moment, hub angle and hub rate (the sensor node).

    The rate is the causal Savitzky-Golay differentiator of :func:`rate_filter_coefficients`
    over the last ``rate_window_samples`` encoder readings, computed exactly on the integer
    counts and then scaled by ``2 pi / (counts_per_rev * denominator * dt_s)``. Until a window's
    worth of samples has been seen, the history is padded with the first sample of the
    maneuver, i.e. the hub is taken to have been at rest there before it, so the rate starts
    at 0 rather than with a transient from made-up data.

    Parameters
    ----------
    params : SensorParams
        Sensor parameters (the calibration the DAQ model is built from).
    dt_s : float
        Sample period [s].
    """

    def __init__(self, params: SensorParams, dt_s: float):
        check_range('dt_s', dt_s, 0.0, None, low_open=True)
        self._params = params
        numerators, denominator = rate_filter_coefficients(params.rate_window_samples)
        # Oldest-first, to match the rows of a sliding window over the history.
        self._weights = numerators[::-1].copy()
        self._weight_list = [int(w) for w in self._weights]
        self._weight_abs_sum = int(np.abs(numerators).sum())
        self._rate_scale = 2.0 * math.pi / (params.encoder_counts_per_rev * denominator * dt_s)
        self._rad_per_count = 2.0 * math.pi / params.encoder_counts_per_rev
        self._limits = {'adc_code': (0, 2 ** params.adc_bits - 1),
                        'encoder_counts': (-_COUNT_LIMIT, _COUNT_LIMIT)}
        # The last rate_window_samples - 1 encoder readings, oldest first (Python ints).
        self._history: list[int] | None = None

    def reset(self) -> None:
        """Forget the encoder history, for a new maneuver (the next sample pads it again)."""
        self._history = None

    def process(self, adc_code: np.ndarray, encoder_counts: np.ndarray) -> Measurement:
        """Calibrate a block of consecutive raw readings.

        Parameters
        ----------
        adc_code : array_like of int, shape (n,)
            ADC codes of the gauge channel, in ``[0, 2**adc_bits - 1]`` [-].
        encoder_counts : array_like of int, shape (n,)
            Multi-turn hub encoder readings [counts].

        Returns
        -------
        Measurement
            The calibrated block.

        Raises
        ------
        ValueError
            If an input is not 1-D, not integer, out of range, or the lengths differ (the
            message names the argument).
        """
        code, counts = _int_vectors(self._limits, adc_code=adc_code, encoder_counts=encoder_counts)
        return self._calibrate(code, counts)

    def _calibrate(self, code: np.ndarray, counts: np.ndarray,
                   gauge_v: np.ndarray | None = None) -> Measurement:
        """:meth:`process` on validated int64 arrays (``gauge_v``: ``_code_to_v(code)``, if
        the caller has it already)."""
        p = self._params
        if gauge_v is None:
            gauge_v = _code_to_v(code, p)
        moment = (gauge_v - p.gauge_offset_v) / p.gauge_gain_v_per_n_m
        angle = counts * self._rad_per_count
        return Measurement(gauge_v=_readonly(gauge_v), root_moment_n_m=_readonly(moment),
                           hub_angle_rad=_readonly(angle),
                           hub_rate_rad_s=_readonly(self._rate(counts)))

    def process_one(self, adc_code: int, encoder_counts: int) -> tuple:
        """Calibrate one raw reading, in plain Python: the 1 kHz path of the sensor node.

        Returns
        -------
        tuple
            ``(gauge_v [V], root moment [N m], hub angle [rad], hub rate [rad/s])``, the same
            floats :meth:`process` gives for the reading (the same operations on the same
            exact integers), and the history moves on as it does there.

        Raises
        ------
        ValueError
            As :meth:`process`, naming the argument.
        """
        for name, value in (('adc_code', adc_code), ('encoder_counts', encoder_counts)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f'{name} must hold integers; got {value!r}')
            low, high = self._limits[name]
            if not low <= value <= high:
                raise ValueError(f'{name} has values in [{value}, {value}]; '
                                 f'allowed range [{low}, {high}]')
        code, counts = int(adc_code), int(encoder_counts)
        p = self._params
        gauge_v = _code_to_v(code, p)
        moment = (gauge_v - p.gauge_offset_v) / p.gauge_gain_v_per_n_m
        history = self._history
        if history is None:
            history = self._history = [counts] * (len(self._weight_list) - 1)
        history.append(counts)
        numerator = sum(w * c for w, c in zip(self._weight_list, history))
        del history[0]
        return gauge_v, moment, counts * self._rad_per_count, float(numerator) * self._rate_scale

    def _rate(self, counts: np.ndarray) -> np.ndarray:
        if counts.size == 0:
            return np.zeros(0)
        n_history = self._weights.size - 1
        if self._history is None:
            self._history = [int(counts[0])] * n_history
        extended = np.concatenate([np.array(self._history, dtype=np.int64), counts])
        self._history = extended[extended.size - n_history:].tolist()
        # The weights sum to zero, so removing a constant leaves the result unchanged and keeps
        # the int64 products small. If even then the sum could overflow, use Python integers:
        # all paths give the same exact integer, so the choice (which depends on the block)
        # does not break chunk invariance.
        low, high = int(extended.min()), int(extended.max())
        if max(high, -low) * self._weight_abs_sum <= _INT64_LIMIT:
            # No partial sum can overflow even without the shift (the common case).
            numerators = np.correlate(extended, self._weights, 'valid')
        elif (high - low) * self._weight_abs_sum <= _INT64_LIMIT:
            # The integer sums of products over each window (exact, as the object path).
            numerators = np.correlate(extended - low, self._weights, 'valid')
        else:
            windows = np.lib.stride_tricks.sliding_window_view(extended - low,
                                                               self._weights.size)
            numerators = windows.astype(object) @ self._weights.astype(object)
            return numerators.astype(np.float64) * self._rate_scale
        # int64 to float64 and scaled in one ufunc: the same casts and products as astype, *.
        return np.multiply(numerators, self._rate_scale, dtype=np.float64)


class SensorChain:
    """DAQ followed by calibration, for offline simulation: true values in, measurements out.

    Parameters
    ----------
    params : SensorParams
        Sensor parameters.
    dt_s : float
        Sample period [s].
    seed : int
        Seed of the gauge noise [-].

    Attributes
    ----------
    daq : Daq
        The hardware model.
    processor : SensorProcessor
        The calibration.
    """

    def __init__(self, params: SensorParams, dt_s: float, seed: int):
        self.daq = Daq(params, seed)
        self.processor = SensorProcessor(params, dt_s)

    def measure(self, root_moment_n_m: np.ndarray, hub_angle_rad: np.ndarray) -> Measurement:
        """Measure a block of true root moments [N m] and hub angles [rad].

        See :meth:`Daq.sample` for the inputs and errors.
        """
        raw = self.daq.sample(root_moment_n_m, hub_angle_rad)
        # The DAQ's codes and counts are in range by construction: no second validation, and
        # its gauge_v is what the processor computes from the codes (the same formula).
        return self.processor._calibrate(raw.adc_code, raw.encoder_counts, raw.gauge_v)

    def reset(self) -> None:
        """Start a new maneuver: reset the rate history; the gauge noise stream continues."""
        self.processor.reset()

    def snapshot(self) -> tuple:
        """The chain's state (noise stream position, rate history), for :meth:`restore`.

        Lets a chunked simulation measure ahead speculatively and rewind to the sample where
        a trigger cut the chunk, much cheaper than a deep copy.
        """
        history = self.processor._history
        return (self.daq.noise_state(), None if history is None else list(history))

    def restore(self, state: tuple) -> None:
        """Return to a state taken by :meth:`snapshot`."""
        self.daq.rewind(state[0], 0)
        self.processor._history = None if state[1] is None else list(state[1])
