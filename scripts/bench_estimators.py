#!/usr/bin/env python3
"""Benchmark the frequency estimators on t* windows over a sweep of the plant's EI.

For each EI scale the exact plant (``Plant``, zero-order hold at 1 kHz) is driven from rest by
the maximum torque, the root moment goes through the DAQ model (``SensorChain``: Gaussian
gauge noise, 12-bit ADC), and the window runs from the torque onset to t*, the first sample
where the measured moment reaches ``trigger_fraction`` x the allowable moment (step 1 of
Sec II.C of the paper), that sample included. The model the estimators use stays at Table 1.

Usage::

    PYTHONPATH=. python scripts/bench_estimators.py [--seeds 200] [--priors 0,0.01,0.05,100]
        [--gain-error-ratio 0.0]

Prints one row per EI scale: true omega_1, t* [samples], the ETFE's and ``model_fit``'s
errors on omega_1 (signed mean, mean and 95th percentile of the absolute error, in % of the
true value) and, for ``model_fit``, RMSE / CRB with the bound of ``crb_omega_1`` for the same
gain prior, the same window and the true omega_1.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import time

import numpy as np

from adl_slew.core.estimators import EstimationWindow, crb_omega_1, estimate
from adl_slew.core.params import ControllerParams, SensorParams, load_config
from adl_slew.core.plant import Plant, modal_model
from adl_slew.core.sensors import SensorChain

# The Table 1 scenario, from config/table1.yaml: 1 kHz, maximum torque, gauge noise 1 % of
# the bang-bang peak moment through a 56.5 V/(N m) bridge into a 12-bit +/- 5 V ADC.
CONFIG = load_config()
DT_S = CONFIG.maneuver.dt_s
MODEL = CONFIG.plant
TORQUE_N_M = MODEL.max_torque_n_m
SENSORS = CONFIG.sensors
CONTROLLER = CONFIG.controller
EI_SCALES = tuple(round(0.6 + 0.1 * i, 1) for i in range(9))
# Long enough for the trigger at the softest plant (t* ~ 165 samples at EI x 0.6).
RESPONSE_SAMPLES = 400


def noise_std_n_m(sensors: SensorParams = SENSORS) -> float:
    """White noise std on the calibrated moment: gauge noise plus ADC quantisation [N m]."""
    lsb_v = (sensors.adc_max_v - sensors.adc_min_v) / 2 ** sensors.adc_bits
    return math.sqrt(sensors.gauge_noise_v ** 2 + lsb_v ** 2 / 12.0) \
        / sensors.gauge_gain_v_per_n_m


def true_omega_1_rad_s(ei_scale: float) -> float:
    """First flexible modal frequency of the plant at this EI scale [rad/s]."""
    return float(modal_model(MODEL.with_changes(ei_scale=ei_scale)).omega_rad_s[1])


@functools.lru_cache(maxsize=64)
def true_moment_n_m(ei_scale: float, n_samples: int = RESPONSE_SAMPLES) -> np.ndarray:
    """Noise-free root moment of the exact plant from the torque onset [N m] (cached)."""
    plant = Plant(MODEL.with_changes(ei_scale=ei_scale), DT_S)
    return plant.advance(TORQUE_N_M, n_samples).root_moment_n_m


def measured_moment_n_m(ei_scale: float, seed: int, n_samples: int = RESPONSE_SAMPLES,
                        gain_error_ratio: float = 0.0) -> np.ndarray:
    """Measured root moment from the torque onset under the held maximum torque [N m].

    ``gain_error_ratio`` scales the moment seen by the gauge by ``1 + gain_error_ratio``,
    i.e. a calibration error of the bridge.
    """
    moment = true_moment_n_m(ei_scale, n_samples) * (1.0 + gain_error_ratio)
    return SensorChain(SENSORS, DT_S, seed).measure(moment, np.zeros(n_samples)).root_moment_n_m


def trigger_index(moment_n_m: np.ndarray, controller: ControllerParams = CONTROLLER) -> int:
    """Index k* of the first sample with ``|moment| >= trigger_fraction x allowable`` [-]."""
    above = np.abs(moment_n_m) >= controller.trigger_fraction \
        * controller.allowable_root_moment_n_m
    if not above.any():
        raise RuntimeError('the moment never reaches the trigger level; simulate longer')
    return int(np.argmax(above))


def t_star_window(ei_scale: float, seed: int, gain_error_ratio: float = 0.0
                  ) -> EstimationWindow:
    """Samples 0..k* of the measured response: the estimator's input at t*."""
    moment = measured_moment_n_m(ei_scale, seed, gain_error_ratio=gain_error_ratio)
    k_star = trigger_index(moment)
    return EstimationWindow(np.full(k_star + 1, TORQUE_N_M), moment[:k_star + 1], DT_S,
                            noise_std_n_m())


def _errors(errors: np.ndarray) -> str:
    """Signed mean, mean and 95th percentile of the absolute relative error [%]."""
    abs_error = np.abs(errors)
    return f'{100 * errors.mean():+6.2f} {100 * abs_error.mean():6.2f} ' \
           f'{100 * np.percentile(abs_error, 95):6.2f}'


def run(seeds: int, priors: list[float], gain_error_ratio: float) -> None:
    """Print the benchmark table."""
    model = modal_model(MODEL)
    rng = np.random.default_rng(12345)
    groups = f"{'':28}| {'etfe (paper)':<21}" + ''.join(
        f"| {'model_fit, p = ' + format(p, 'g'):<27}" for p in priors)
    head = f"{'EI':>4} {'w1 rad/s':>8} {'t* samples':>13} | {'bias':>6} {'mean':>6} {'p95':>6} " \
        + f"| {'bias':>6} {'mean':>6} {'p95':>6} {'R/CRB':>5} " * len(priors)
    print(f'{seeds} seeds per EI scale; errors of omega_1 in % of the true value (bias = mean '
          f'error, mean / p95 of |error|); R/CRB = RMSE / Cramer-Rao bound; p = '
          f'gain_prior_ratio; gauge gain error std {100 * gain_error_ratio:g} %')
    print(groups)
    print(head)
    print('-' * len(head))
    times = []
    for ei_scale in EI_SCALES:
        omega_1 = true_omega_1_rad_s(ei_scale)
        etfe_err, lengths = [], []
        fit_err = {prior: [] for prior in priors}
        crb = {prior: [] for prior in priors}
        for seed in range(seeds):
            window = t_star_window(ei_scale, seed, gain_error_ratio * rng.standard_normal())
            lengths.append(window.n_samples)
            etfe_err.append(estimate('etfe', window, model, CONFIG.estimator).omega_1_rad_s
                            / omega_1 - 1.0)
            for prior in priors:
                params = dataclasses.replace(CONFIG.estimator, gain_prior_ratio=prior)
                start = time.perf_counter()
                result = estimate('model_fit', window, model, params)
                times.append(time.perf_counter() - start)
                fit_err[prior].append(result.omega_1_rad_s / omega_1 - 1.0)
                crb[prior].append(crb_omega_1(window, omega_1, model, gain_prior_ratio=prior)
                                  / omega_1)
        lengths = np.array(lengths)
        line = f'{ei_scale:4.1f} {omega_1:8.3f} {np.median(lengths):4.0f} ' \
               f"{f'[{lengths.min()}-{lengths.max()}]':>9} | {_errors(np.array(etfe_err))} "
        for prior in priors:
            errors = np.array(fit_err[prior])
            ratio = math.sqrt(np.mean(errors ** 2) / np.mean(np.square(crb[prior])))
            line += f'| {_errors(errors)} {ratio:5.2f} '
        print(line)
    times = np.array(times) * 1e3
    print(f'model_fit time per call: median {np.median(times):.2f} ms, '
          f'99th percentile {np.percentile(times, 99):.2f} ms, max {times.max():.2f} ms')


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=200, help='noise seeds per EI scale')
    parser.add_argument('--priors', default='0,0.01,0.05,100',
                        help='comma-separated gain_prior_ratio values for model_fit [-]')
    parser.add_argument('--gain-error-ratio', type=float, default=0.0,
                        help='std of a random gauge calibration error per seed [-]')
    args = parser.parse_args(argv)
    if args.seeds < 2:
        parser.error('--seeds must be at least 2')
    run(args.seeds, [float(p) for p in args.priors.split(',')], args.gain_error_ratio)


if __name__ == '__main__':
    main()
