#!/usr/bin/env python3
"""Figure ``docs/etfe_window_artifact.png``: what the paper's ETFE peak on the t* window tracks.

(a) ``|G| = |Y / U|`` of the ETFE (1024-point, zero-padded, as in Sec IV) on the t* window and
on a 2 s window of the same constant-torque response, with the plant's exact transfer function;
(b) ``|U|`` of the t* window, whose first zero sits at ``2 pi / (N dt)``; (c) over a sweep of
the plant's EI, the ETFE pick against the true omega_2 and the input-spectrum zeros
``2 pi m / (N dt)``.

Usage::

    PYTHONPATH=. python scripts/plot_etfe.py [--out docs/etfe_window_artifact.png]
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import matplotlib
import numpy as np

from bench_estimators import (CONFIG, DT_S, MODEL, TORQUE_N_M, measured_moment_n_m, noise_std_n_m,
                              t_star_window, trigger_index, true_moment_n_m,
                              true_omega_1_rad_s)
from adl_slew.core.estimators import EstimationWindow, etfe
from adl_slew.core.plant import modal_model

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (after selecting the backend)

LONG_SAMPLES = 2000
SWEEP_SCALES = np.round(np.arange(0.6, 1.4001, 0.02), 2)
SWEEP_SEEDS = 10


def plant_transfer(ei_scale: float, omega_rad_s: np.ndarray) -> np.ndarray:
    """|G(e^(j w dt))| of the zero-order-hold plant, torque to root moment [N m / N m].

    Each undamped mode of static gain mu and frequency w gives
    ``mu (1 - cos(w dt)) (z + 1) / (z^2 - 2 cos(w dt) z + 1)``.
    """
    model = modal_model(MODEL.with_changes(ei_scale=ei_scale))
    z = np.exp(1j * omega_rad_s * DT_S)[:, None]
    c = np.cos(model.flexible_omega_rad_s * DT_S)
    with np.errstate(divide='ignore', invalid='ignore'):
        modes = (1.0 - c) * (z + 1.0) / (z ** 2 - 2.0 * c * z + 1.0)
    return np.abs(modes @ model.static_moment_gain_n_m_per_n_m)


def search_band_rad_s(model) -> tuple[float, float]:
    """The ETFE's search band around the model's omega_2 [rad/s]."""
    omega_2 = float(model.flexible_omega_rad_s[1])
    return (CONFIG.estimator.search_min_ratio * omega_2,
            CONFIG.estimator.search_max_ratio * omega_2)


def spectra_panels(ax_g, ax_u, model, omega_2_true: float) -> None:
    """Panels (a) and (b): nominal plant, noise seed 0."""
    moment = measured_moment_n_m(1.0, 0, LONG_SAMPLES)
    k_star = trigger_index(moment)
    short = EstimationWindow(np.full(k_star + 1, TORQUE_N_M), moment[:k_star + 1], DT_S,
                             noise_std_n_m())
    long = EstimationWindow(np.full(LONG_SAMPLES, TORQUE_N_M), moment, DT_S, noise_std_n_m())
    n_fft = CONFIG.estimator.etfe_n_fft
    est_short = etfe(short, model, CONFIG.estimator)
    est_long = etfe(long, model, dataclasses.replace(CONFIG.estimator, etfe_n_fft=4096))
    d_s, d_l = est_short.diagnostics, est_long.diagnostics
    fine = np.linspace(0.5, 130.0, 4000)
    ax_g.semilogy(d_l['frequency_rad_s'], d_l['magnitude'], color='0.65', lw=0.8,
                  label=f'ETFE, 2 s window ({LONG_SAMPLES} samples, 4096-pt FFT)')
    ax_g.semilogy(fine, plant_transfer(1.0, fine), 'k--', lw=1.0,
                  label='plant transfer function (exact)')
    ax_g.semilogy(d_s['frequency_rad_s'], d_s['magnitude'], 'o-', color='C0', ms=4,
                  label=f't* window ({short.n_samples} samples, {n_fft}-pt FFT, as the paper)')
    for ax in (ax_g, ax_u):
        ax.axvspan(*search_band_rad_s(model), color='C2', alpha=0.07, label='search band')
        ax.axvline(omega_2_true, color='C3', lw=1.5, label=f'true omega_2 = {omega_2_true:.1f}')
        ax.axvline(d_s['input_zero_rad_s'], color='C1', ls=':', lw=2,
                   label=f"2 pi/(N dt) of the t* window = {d_s['input_zero_rad_s']:.1f}")
    ax_g.plot(d_s['pick_rad_s'], d_s['magnitude'][d_s['pick_index']], 'v', color='C1', ms=11,
              label=f"ETFE pick, t* window = {d_s['pick_rad_s']:.1f} rad/s")
    ax_g.plot(d_l['pick_rad_s'], d_l['magnitude'][d_l['pick_index']], 'v', color='0.4', ms=8,
              label=f"ETFE pick, 2 s window = {d_l['pick_rad_s']:.1f} rad/s "
                    f"= {d_l['pick_rad_s'] / d_l['input_zero_rad_s']:.2f} x its 2 pi/(N dt)")
    ax_g.set_xlim(0.0, 130.0)
    ax_g.set_ylim(1e-4, max(1e1, 3.0 * d_l['magnitude'][d_l['pick_index']]))
    ax_g.set_ylabel('|G| = |Y/U|  [N m / N m]')
    ax_g.set_title('(a) ETFE at nominal EI: t* window vs long window', loc='left')
    ax_g.legend(fontsize=7.5, loc='upper right', framealpha=0.9)
    ax_g.grid(True, which='both', alpha=0.3)
    ax_u.plot(d_s['frequency_rad_s'], d_s['input_magnitude'], 'o-', color='C0', ms=3,
              label='|U| of the t* window (rectangle of N samples)')
    ax_u.set_xlim(0.0, 130.0)
    ax_u.set_xlabel(f'frequency  [rad/s]  (bins 2 pi k / ({n_fft} dt) = '
                    f'{2 * np.pi / (n_fft * DT_S):.2f} k rad/s)')
    ax_u.set_ylabel('|U|  [N m]')
    ax_u.set_title('(b) input spectrum of the t* window: zeros at 2 pi m / (N dt)', loc='left')
    ax_u.grid(True, alpha=0.3)
    ax_u.legend(fontsize=7.5, loc='upper right', framealpha=0.9)


def sweep_panel(ax, model) -> None:
    """Panel (c): ETFE pick over the EI sweep, noise-free and with noise."""
    ratio = model.flexible_omega_rad_s[1] / model.flexible_omega_rad_s[0]
    omega_1 = np.array([true_omega_1_rad_s(float(s)) for s in SWEEP_SCALES])
    truth = ratio * omega_1
    zero, picks_clean, noisy_x, noisy_pick, on_zero, k_stars = [], [], [], [], [], []
    bin_rad_s = 2.0 * np.pi / (CONFIG.estimator.etfe_n_fft * DT_S)
    for scale in SWEEP_SCALES:
        for seed in range(SWEEP_SEEDS):
            window = t_star_window(scale, seed)
            result = etfe(window, model, CONFIG.estimator)
            noisy_x.append(scale)
            noisy_pick.append(result.omega_2_rad_s)
            zeros = result.diagnostics['input_zero_rad_s'] * np.arange(1, 4)
            on_zero.append(np.min(np.abs(result.omega_2_rad_s - zeros)) <= bin_rad_s / 2)
        moment = true_moment_n_m(float(scale))
        k_star = trigger_index(moment)
        clean = EstimationWindow(np.full(k_star + 1, TORQUE_N_M), moment[:k_star + 1], DT_S,
                                 0.0)
        result = etfe(clean, model, CONFIG.estimator)
        picks_clean.append(result.omega_2_rad_s)
        zero.append(result.diagnostics['input_zero_rad_s'])
        k_stars.append(k_star)
    zero = np.array(zero)
    omega_1_t_star = omega_1 * np.array(k_stars) * DT_S
    for value in bin_rad_s * np.arange(1, 20):
        ax.axhline(value, color='0.85', lw=0.6, zorder=0)
    ax.axhspan(*search_band_rad_s(model), color='C2', alpha=0.07,
               label='search band around the model omega_2')
    ax.plot(SWEEP_SCALES, truth, color='C3', lw=2, label='true omega_2 of the plant')
    ax.plot(SWEEP_SCALES, zero, color='C1', ls=':', lw=2,
            label='input zero 2 pi/(N dt), N = samples 0..t* (noise-free t*)')
    ax.plot(SWEEP_SCALES, 2 * zero, color='C1', ls='--', lw=1.2,
            label='second input zero 4 pi/(N dt)')
    ax.plot(noisy_x, noisy_pick, '.', color='C0', alpha=0.25, ms=6,
            label=f'ETFE pick, with noise ({SWEEP_SEEDS} seeds per EI)')
    ax.plot(SWEEP_SCALES, picks_clean, 's', color='C0', ms=5, mfc='none',
            label='ETFE pick, noise-free')
    ax.text(0.98, 0.03, f'pick = FFT bin nearest to an input zero 2 pi m/(N dt)\n'
            f'in {sum(on_zero)} of {len(on_zero)} noisy windows '
            f'(m = 2 only at the softest plants)\n'
            f'omega_1 t* = {np.median(omega_1_t_star):.2f} rad at every EI (trigger level), so\n'
            f'2 pi/(N dt) = {np.median(zero / truth):.2f} x omega_2: '
            'a bias, not a measurement',
            transform=ax.transAxes, ha='right', va='bottom', fontsize=8.5,
            bbox={'facecolor': 'white', 'edgecolor': '0.6'})
    ax.set_xlabel('plant EI / model EI  [-]')
    ax.set_ylabel(f'omega_2  [rad/s]  (grey lines: {CONFIG.estimator.etfe_n_fft}-pt FFT bins)')
    ax.set_ylim(15.0, 100.0)
    ax.set_title('(c) the t* ETFE peak follows the input zero, not omega_2', loc='left')
    ax.legend(fontsize=7.5, loc='upper left', framealpha=0.9)
    ax.grid(False)


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', default=str(Path(__file__).resolve().parents[1] / 'docs'
                                             / 'etfe_window_artifact.png'))
    args = parser.parse_args(argv)
    model = modal_model(MODEL)
    omega_2_true = float(model.flexible_omega_rad_s[1])
    fig = plt.figure(figsize=(15, 8.5), layout='constrained')
    grid = fig.add_gridspec(2, 2, height_ratios=[2.2, 1.0], width_ratios=[1.15, 1.0])
    ax_g = fig.add_subplot(grid[0, 0])
    ax_u = fig.add_subplot(grid[1, 0], sharex=ax_g)
    ax_s = fig.add_subplot(grid[:, 1])
    spectra_panels(ax_g, ax_u, model, omega_2_true)
    sweep_panel(ax_s, model)
    fig.suptitle('ETFE of the paper on the t* window (constant 0.15 N m torque, 1 kHz, '
                 'noise 5.58e-4 N m)', fontsize=12)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f'wrote {out}')


if __name__ == '__main__':
    main()
