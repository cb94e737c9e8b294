"""Tests of the DAQ model and the sensor calibration against analytic truths."""
import dataclasses
import math
from fractions import Fraction

import numpy as np
import pytest

from adl_slew.core.params import SensorParams
from adl_slew.core.sensors import (Daq, DaqSample, Measurement, SensorChain, SensorProcessor,
                                   rate_filter_coefficients, rate_filter_properties)

DT_S = 1e-3
NOISY = SensorParams(gauge_offset_v=0.3, gauge_noise_v=0.02)
QUIET = SensorParams(gauge_offset_v=0.3)


def lsb_v(params: SensorParams) -> float:
    return (params.adc_max_v - params.adc_min_v) / 2 ** params.adc_bits


def slew(n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """A moment that goes past both ADC rails and a multi-turn bang-bang-like hub angle."""
    t = np.arange(n) * DT_S
    moment = 0.7 * np.sin(2 * np.pi * 3.0 * t) + 0.05 * np.sin(2 * np.pi * 40.0 * t)
    angle = 40.0 * np.minimum(t, 0.4) ** 2 - 20.0 * np.maximum(t - 0.4, 0.0) ** 2
    return moment, angle


def split(n: int, size: int) -> list[slice]:
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


def run_in_chunks(step, arrays, size):
    """Feed ``arrays`` to ``step`` in chunks of ``size`` (with an empty call in between)."""
    parts = []
    n = arrays[0].shape[0]
    for i, part in enumerate(split(n, size)):
        if i == 1:
            parts.append(step(*(a[:0] for a in arrays)))
        parts.append(step(*(a[part] for a in arrays)))
    return {field.name: np.concatenate([getattr(p, field.name) for p in parts])
            for field in dataclasses.fields(parts[0])}


def assert_same(result, reference):
    for name, value in result.items():
        expected = getattr(reference, name)
        assert value.dtype == expected.dtype, name
        assert np.array_equal(value, expected), name


# --- rate differentiator -------------------------------------------------------------------

def test_three_point_filter_is_the_backward_difference_formula():
    numerators, denominator = rate_filter_coefficients(3)
    assert numerators.tolist() == [3, -4, 1]
    assert denominator == 2


@pytest.mark.parametrize('window', [3, 4, 5, 21, 50, 1000])
def test_coefficient_moments(window):
    numerators, denominator = rate_filter_coefficients(window)
    assert numerators.dtype == np.int64 and numerators.shape == (window,)
    times = [-k for k in range(window)]
    # Exact integer arithmetic (Python ints), no float rounding in the check.
    nums = [int(v) for v in numerators]
    assert sum(nums) == 0                                    # constant -> zero rate
    assert sum(v * t for v, t in zip(nums, times)) == denominator     # d(t)/dt = 1
    assert sum(v * t * t for v, t in zip(nums, times)) == 0  # d(t^2)/dt = 0 at t = 0


def test_coefficients_are_the_least_squares_fit():
    window = 21
    numerators, denominator = rate_filter_coefficients(window)
    t = -np.arange(window, dtype=float)
    design = np.vander(t, 3, increasing=True)
    slope_row = np.linalg.pinv(design)[1]
    np.testing.assert_allclose(numerators / denominator, slope_row, rtol=0, atol=1e-12)
    assert math.gcd(denominator, *map(int, numerators)) == 1


def test_filter_properties_w21():
    props = rate_filter_properties(21, DT_S, 65536)
    numerators, denominator = rate_filter_coefficients(21)
    assert props['ramp_lag_s'] == 0.0
    assert props['denominator'] == denominator
    assert props['window_s'] == pytest.approx(0.021)
    gain = math.sqrt(sum(Fraction(int(v), denominator) ** 2 for v in numerators)) / DT_S
    assert props['white_noise_gain_per_s'] == pytest.approx(gain, rel=1e-15)
    q_rad = 2 * math.pi / 65536
    assert props['quantisation_rate_noise_rms_rad_s'] == pytest.approx(
        q_rad / math.sqrt(12) * gain, rel=1e-15)


def test_quantisation_noise_prediction_holds_for_a_moving_hub():
    # With the hub moving many counts per window (dither of several counts makes the rounding
    # errors independent and uniform), the rate error from quantisation alone must match
    # q / sqrt(12) through the filter.
    params = SensorParams(encoder_counts_per_rev=4096)
    rng = np.random.default_rng(7)
    n = 100_000
    true_counts = 1000.0 + 0.37 * np.arange(n) + 5.0 * rng.standard_normal(n)
    processor = SensorProcessor(params, DT_S)
    measured = processor.process(np.zeros(n, dtype=np.int64),
                                 np.rint(true_counts).astype(np.int64)).hub_rate_rad_s
    numerators, denominator = rate_filter_coefficients(params.rate_window_samples)
    weights = numerators / denominator
    exact = np.convolve(true_counts, weights, mode='valid') * (2 * np.pi / 4096) / DT_S
    error = measured[weights.size - 1:] - exact
    predicted = rate_filter_properties(params.rate_window_samples, DT_S,
                                       4096)['quantisation_rate_noise_rms_rad_s']
    assert np.std(error) == pytest.approx(predicted, rel=0.05)


def test_rate_is_exact_for_constant_acceleration():
    # An integer-valued quadratic in counts has no quantisation error, and the quadratic fit
    # reproduces it exactly: no lag, no bias, only float rounding of the final scaling.
    params = SensorParams(encoder_counts_per_rev=65536)
    n = np.arange(300)
    counts = 3 * n ** 2 + 5 * n - 70_000
    processor = SensorProcessor(params, DT_S)
    rate = processor.process(np.zeros(n.size, dtype=np.int64), counts).hub_rate_rad_s
    window = params.rate_window_samples
    expected = (6 * n + 5) * (2 * np.pi / 65536) / DT_S
    np.testing.assert_allclose(rate[window - 1:], expected[window - 1:], rtol=1e-13, atol=0)


def test_rate_is_exact_on_a_smooth_quadratic_with_a_fine_encoder():
    # A quadratic in radians seen through a very fine encoder: the residual error is the
    # quantisation (half a count of 2**40 per rev), far below the rate itself.
    params = SensorParams(encoder_counts_per_rev=2 ** 40)
    t = np.arange(400) * DT_S
    angle = 0.2 + 0.5 * t + 7.5 * t ** 2
    measured = SensorChain(params, DT_S, seed=1).measure(np.zeros(t.size), angle)
    window = params.rate_window_samples
    expected = 0.5 + 15.0 * t
    bound = rate_filter_properties(window, DT_S, 2 ** 40)['white_noise_gain_per_s'] * \
        math.sqrt(window) * 2 * math.pi / 2 ** 40
    np.testing.assert_allclose(measured.hub_rate_rad_s[window - 1:], expected[window - 1:],
                               rtol=0, atol=bound)


def test_rate_uses_python_integers_when_int64_could_overflow():
    # Counts this large make the int64 dot product unsafe; the exact fallback must still
    # differentiate the quadratic exactly and stay chunk-invariant.
    params = SensorParams(encoder_counts_per_rev=2 ** 40)
    n = np.arange(120)
    counts = 10 ** 13 * n ** 2 + 3
    codes = np.zeros(n.size, dtype=np.int64)
    whole = SensorProcessor(params, DT_S).process(codes, counts)
    expected = 2 * 10 ** 13 * n * (2 * np.pi / 2 ** 40) / DT_S
    window = params.rate_window_samples
    np.testing.assert_allclose(whole.hub_rate_rad_s[window - 1:], expected[window - 1:],
                               rtol=1e-13, atol=0)
    chunked = run_in_chunks(SensorProcessor(params, DT_S).process, (codes, counts), 7)
    assert_same(chunked, whole)


def test_history_is_padded_with_the_first_sample():
    processor = SensorProcessor(QUIET, DT_S)
    window = QUIET.rate_window_samples
    counts = np.array([500] * 5 + [510, 530, 560], dtype=np.int64)
    codes = np.zeros(counts.size, dtype=np.int64)
    rate = processor.process(codes, counts).hub_rate_rad_s
    assert np.all(rate[:5] == 0.0)
    padded = SensorProcessor(QUIET, DT_S).process(
        np.zeros(window - 1 + counts.size, dtype=np.int64),
        np.concatenate([np.full(window - 1, 500), counts])).hub_rate_rad_s
    assert np.array_equal(rate, padded[window - 1:])


def test_reset_starts_a_new_maneuver():
    moment, angle = slew(200)
    raw = Daq(QUIET, seed=0).sample(moment, angle)
    processor = SensorProcessor(QUIET, DT_S)
    first = processor.process(raw.adc_code, raw.encoder_counts)
    processor.process(raw.adc_code[:50], raw.encoder_counts[:50] + 12345)
    processor.reset()
    again = processor.process(raw.adc_code, raw.encoder_counts)
    assert_same({f.name: getattr(again, f.name) for f in dataclasses.fields(again)}, first)


# --- DAQ and calibration ---------------------------------------------------------------------

def test_calibration_recovers_the_moment_within_half_an_lsb():
    moment = np.linspace(-0.45, 0.45, 1001)
    measured = SensorChain(QUIET, DT_S, seed=0).measure(moment, np.zeros(moment.size))
    half_lsb_n_m = 0.5 * lsb_v(QUIET) / QUIET.gauge_gain_v_per_n_m
    assert np.max(np.abs(measured.root_moment_n_m - moment)) <= half_lsb_n_m * (1 + 1e-9)


def test_gauge_voltage_is_the_code_times_the_lsb():
    raw = Daq(NOISY, seed=3).sample(*slew())
    assert np.array_equal(raw.gauge_v, NOISY.adc_min_v + raw.adc_code * lsb_v(NOISY))
    measured = SensorProcessor(NOISY, DT_S).process(raw.adc_code, raw.encoder_counts)
    assert np.array_equal(measured.gauge_v, raw.gauge_v)


def test_adc_saturation_is_flagged_and_clipped():
    params = QUIET
    max_code = 2 ** params.adc_bits - 1
    gain, offset = params.gauge_gain_v_per_n_m, params.gauge_offset_v
    # Moments giving -7 V, +9 V (beyond the +/- 5 V range), and two lsb inside each rail.
    inside_low = (params.adc_min_v + 2 * lsb_v(params) - offset) / gain
    inside_high = (params.adc_max_v - 2 * lsb_v(params) - offset) / gain
    moment = np.array([(-7.0 - offset) / gain, (9.0 - offset) / gain, inside_low, inside_high])
    raw = Daq(params, seed=0).sample(moment, np.zeros(4))
    assert raw.adc_code.dtype == np.int64
    assert raw.adc_code.tolist() == [0, max_code, 2, max_code - 1]
    assert raw.adc_saturated.tolist() == [True, True, False, False]
    assert raw.gauge_v[0] == params.adc_min_v
    assert raw.gauge_v[1] == pytest.approx(params.adc_max_v - lsb_v(params), abs=1e-12)


def test_encoder_quantisation_error_is_at_most_half_a_count():
    params = SensorParams(encoder_counts_per_rev=1000)
    angle = np.linspace(-20.0, 20.0, 100_003)          # several turns either way
    raw = Daq(params, seed=0).sample(np.zeros(angle.size), angle)
    assert raw.encoder_counts.dtype == np.int64
    assert raw.encoder_counts.max() > 3 * 1000 and raw.encoder_counts.min() < -3 * 1000
    measured = SensorProcessor(params, DT_S).process(raw.adc_code, raw.encoder_counts)
    count_rad = 2 * np.pi / 1000
    assert np.max(np.abs(measured.hub_angle_rad - angle)) <= 0.5 * count_rad * (1 + 1e-9)
    assert np.array_equal(measured.hub_angle_rad, raw.encoder_counts * count_rad)


def test_gauge_noise_has_the_configured_std():
    params = SensorParams(gauge_offset_v=0.5, gauge_noise_v=0.05)
    n = 100_000
    raw = Daq(params, seed=11).sample(np.full(n, 0.1), np.zeros(n))
    assert not raw.adc_saturated.any()
    # Quantisation adds lsb^2 / 12 of variance to the gauge noise.
    expected = math.sqrt(params.gauge_noise_v ** 2 + lsb_v(params) ** 2 / 12)
    assert np.std(raw.gauge_v) == pytest.approx(expected, rel=0.05)
    assert np.mean(raw.gauge_v) == pytest.approx(1.5, abs=5 * expected / math.sqrt(n))


def test_numpy_normal_draws_do_not_depend_on_the_split():
    # The DAQ's chunk invariance rests on this property of numpy's Generator.
    whole = np.random.default_rng(5).standard_normal(1000)
    rng = np.random.default_rng(5)
    parts = [rng.standard_normal(s.stop - s.start) for s in split(1000, 7)]
    rng1 = np.random.default_rng(5)
    ones = [rng1.standard_normal(1) for _ in range(1000)]
    assert np.array_equal(np.concatenate(parts), whole)
    assert np.array_equal(np.concatenate(ones), whole)


def test_same_seed_same_output_different_seed_different():
    moment, angle = slew()
    a = SensorChain(NOISY, DT_S, seed=42).measure(moment, angle)
    b = SensorChain(NOISY, DT_S, seed=42).measure(moment, angle)
    c = SensorChain(NOISY, DT_S, seed=43).measure(moment, angle)
    assert np.array_equal(a.gauge_v, b.gauge_v)
    assert np.array_equal(a.hub_rate_rad_s, b.hub_rate_rad_s)
    assert not np.array_equal(a.gauge_v, c.gauge_v)
    # The encoder is noise-free, so the angle channel does not depend on the seed.
    assert np.array_equal(a.hub_angle_rad, c.hub_angle_rad)


# --- chunk invariance ------------------------------------------------------------------------

@pytest.mark.parametrize('size', [1, 7])
def test_daq_is_chunk_invariant(size):
    moment, angle = slew()
    whole = Daq(NOISY, seed=9).sample(moment, angle)
    assert whole.adc_saturated.any() and not whole.adc_saturated.all()
    assert_same(run_in_chunks(Daq(NOISY, seed=9).sample, (moment, angle), size), whole)


@pytest.mark.parametrize('size', [1, 7])
def test_sensor_processor_is_chunk_invariant(size):
    raw = Daq(NOISY, seed=9).sample(*slew())
    whole = SensorProcessor(NOISY, DT_S).process(raw.adc_code, raw.encoder_counts)
    assert np.ptp(whole.hub_rate_rad_s) > 1.0
    chunked = run_in_chunks(SensorProcessor(NOISY, DT_S).process,
                            (raw.adc_code, raw.encoder_counts), size)
    assert_same(chunked, whole)


@pytest.mark.parametrize('size', [1, 7])
def test_sensor_chain_is_chunk_invariant(size):
    moment, angle = slew()
    whole = SensorChain(NOISY, DT_S, seed=9).measure(moment, angle)
    assert_same(run_in_chunks(SensorChain(NOISY, DT_S, seed=9).measure, (moment, angle), size),
                whole)


def test_results_are_read_only():
    raw = Daq(QUIET, seed=0).sample([0.1], [0.2])
    assert isinstance(raw, DaqSample)
    measured = SensorProcessor(QUIET, DT_S).process(raw.adc_code, raw.encoder_counts)
    assert isinstance(measured, Measurement)
    with pytest.raises(ValueError):
        measured.hub_rate_rad_s[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        raw.adc_code = np.zeros(1, dtype=np.int64)


# --- bad inputs ------------------------------------------------------------------------------

@pytest.mark.parametrize('moment, angle, name', [
    ([0.0, np.nan], [0.0, 0.0], 'root_moment_n_m'),
    ([0.0, 0.0], [0.0, np.inf], 'hub_angle_rad'),
    ([[0.0]], [0.0], 'root_moment_n_m'),
    ([0.0], 0.0, 'hub_angle_rad'),
    (['a'], [0.0], 'root_moment_n_m'),
    ([0.0], [1e30], 'hub_angle_rad'),
    ([0.0, 0.0], [0.0], 'same length'),
])
def test_daq_refuses_bad_inputs(moment, angle, name):
    with pytest.raises(ValueError, match=name):
        Daq(QUIET, seed=0).sample(moment, angle)


@pytest.mark.parametrize('code, counts, name', [
    ([0, 1], [0.0, 1.0], 'encoder_counts'),
    ([0.0], [0], 'adc_code'),
    ([-1], [0], 'adc_code'),
    ([4096], [0], 'adc_code'),
    ([0], [2 ** 63 - 1], 'encoder_counts'),
    ([[0]], [0], 'adc_code'),
    ([0, 0], [0], 'same length'),
])
def test_processor_refuses_bad_inputs(code, counts, name):
    processor = SensorProcessor(QUIET, DT_S)
    with pytest.raises(ValueError, match=name):
        processor.process(code, counts)


@pytest.mark.parametrize('make, name', [
    (lambda: SensorProcessor(QUIET, 0.0), 'dt_s'),
    (lambda: SensorProcessor(QUIET, float('nan')), 'dt_s'),
    (lambda: Daq(QUIET, seed=-1), 'seed'),
    (lambda: Daq(QUIET, seed=1.5), 'seed'),
    (lambda: SensorChain(QUIET, -1e-3, seed=0), 'dt_s'),
    (lambda: rate_filter_coefficients(2), 'window_samples'),
    (lambda: rate_filter_coefficients(True), 'window_samples'),
    (lambda: rate_filter_properties(21, 0.0, 65536), 'dt_s'),
    (lambda: rate_filter_properties(21, DT_S, 0), 'counts_per_rev'),
])
def test_bad_construction_is_refused(make, name):
    with pytest.raises(ValueError, match=name):
        make()
