"""Benchmark of the offline core: the robustness scenario (EI x 0.6-1.4), its goals and speed,
printed as figures.

Scenario: Table 1, 60 deg, 1 kHz, default sensor noise, plant EI scale 0.6..1.4 in steps of
0.1 (model fixed at Table 1), ``--seeds`` seeds each (default 5). Prints, per EI scale, the
worst case over seeds of: max root moment / allowable, residual / allowable, maneuver time /
bang-bang, and the p95 of |omega_1 error|; then the speed of one simulated maneuver as a
multiple of real time (median of ``--speed-runs`` maneuvers, seeds 0.., wall and CPU time,
bang-bang and ADL in the same run, with the load average), against the same maneuver run
sample by sample (the node graph's loop) measured in the same run, and the estimator's
share of ADL's time (its windows' wall time, summed) beside what 1000x real time allows.

    python scripts/bench_core.py [--seeds N] [--speed-only] [--speed-runs 20]
"""
import argparse
import os
import statistics
import time

import numpy as np

from adl_slew.tools.runs import default_runs
from adl_slew.tools.sweep import EI_SCALES, sweep
from adl_slew.core.estimators import EstimationWindow, crb_omega_1
from adl_slew.core.params import estimation_window_ends, load_config
from adl_slew.core.plant import modal_model
from adl_slew.core.maneuver import noise_std_n_m
from adl_slew.core.simulate import simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, default=5)
    parser.add_argument('--speed-only', action='store_true',
                        help='only the speed figures, not the scenario')
    parser.add_argument('--speed-runs', type=int, default=20)
    args = parser.parse_args()
    cfg = load_config()
    if not args.speed_only:
        scenario(cfg, args.seeds)
    speed(cfg, args.speed_runs)


def scenario(cfg, seeds: int) -> None:
    """The goals' figures over the EI scales."""
    runs = [r for r in default_runs(cfg) if r[0] in ('bang_bang', 'dl', 'adl_paper', 'adl')]
    rows = sweep(cfg, runs, list(range(seeds)))
    print(f'scenario: Table 1, EI scale {EI_SCALES[0]}..{EI_SCALES[-1]}, {seeds} seeds')
    print(f'{"run":10s} {"EI":>4s} {"max/allow":>9s} {"resid/allow":>11s} {"time/BB":>8s} '
          f'{"w1 err p95 %":>12s} {"flags":s}')
    for label, *_ in runs:
        for scale in EI_SCALES:
            sel = [r for r in rows if r['run'] == label and r['ei_scale'] == scale]
            bb = [r for r in rows if r['run'] == 'bang_bang' and r['ei_scale'] == scale]
            t_bb = max(r['maneuver_time_s'] for r in bb)
            errs = [abs(r['omega_1_estimate_rad_s'] / r['omega_1_true_rad_s'] - 1) * 100
                    for r in sel if r['omega_1_estimate_rad_s'] is not None]
            refined = [abs(r['omega_1_refined_rad_s'] / r['omega_1_true_rad_s'] - 1) * 100
                       for r in sel if r['omega_1_refined_rad_s'] is not None]
            if refined:
                flags_note = f' refined p95 {np.percentile(refined, 95):.2f} %'
            else:
                flags_note = ''
            p95 = f'{np.percentile(errs, 95):12.2f}' if errs else f'{"-":>12s}'
            flags = sorted({f for r in sel for f in r['flags']})
            print(f'{label:10s} {scale:4.1f} {max(r["max_root_moment_ratio"] for r in sel):9.3f} '
                  f'{max(r["residual_ratio"] for r in sel):11.3f} '
                  f'{max(r["maneuver_time_s"] for r in sel) / t_bb:8.3f} {p95} {",".join(flags)}'
                  f'{flags_note}')
    for label, *_ in runs:
        sel = [r for r in rows if r['run'] == label]
        worst = max(r['max_root_moment_ratio'] for r in sel)
        print(f'overall worst {label:10s}: max/allow {worst:.3f}'
              f'  resid/allow {max(r["residual_ratio"] for r in sel):.3f}')

    # Estimator accuracy against the Cramer-Rao bound of the very windows the ADL used: the
    # first estimate (samples 0..t*) and the last refinement (which holds the t2 switch and
    # the free oscillation after it).
    print('\nomega_1 estimates of the ADL runs vs the Cramer-Rao bound of their own windows')
    print(f'{"EI":>4s} {"first p95 %":>11s} {"RMSE/CRB":>8s} {"refined p95 %":>13s} '
          f'{"RMSE/CRB":>8s}')
    dt = cfg.maneuver.dt_s
    model = modal_model(cfg.plant)
    for scale in EI_SCALES:
        plant = cfg.plant.with_changes(ei_scale=scale)
        truth = float(modal_model(plant).flexible_omega_rad_s[0])
        stats = {'first': ([], []), 'refined': ([], [])}
        for seed in range(seeds):
            r = simulate(cfg, 'adl', plant=plant, seed=seed)
            ends = estimation_window_ends(int(round(r.status.t_star_s / dt)), cfg.estimator, dt)
            for key, est, n in (('first', r.estimate, ends[0]),
                                ('refined', r.refined_estimate, ends[-1])):
                if est is None:
                    continue
                window = EstimationWindow(torque_n_m=r.torque_n_m[:n],
                                          moment_n_m=r.measured.root_moment_n_m[:n],
                                          dt_s=dt, noise_std_n_m=noise_std_n_m(cfg))
                stats[key][0].append(est.omega_1_rad_s - truth)
                stats[key][1].append(crb_omega_1(window, truth, model,
                                                 gain_prior_ratio=cfg.estimator.gain_prior_ratio))
        cells = []
        for key in ('first', 'refined'):
            err, crb = (np.array(v) for v in stats[key])
            cells.append(f'{np.percentile(np.abs(err) / truth * 100, 95):11.2f} '
                         f'{np.sqrt(np.mean(err ** 2)) / np.sqrt(np.mean(crb ** 2)):8.2f}')
        print(f'{scale:4.1f} {cells[0]}   {cells[1]}')


def speed(cfg, reps: int) -> None:
    """Chunked offline simulation vs the sample-by-sample loop, same maneuvers."""
    print(f'speed: median of {reps} maneuvers (seeds 0..{reps - 1}); load average (1/5/15 min) '
          + '/'.join(f'{x:.2f}' for x in os.getloadavg()))
    for name in ('bang_bang', 'adl'):
        simulate(cfg, name, seed=0)
        walls, cpus, sims, estimating = [], [], [], []
        for i in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            result = simulate(cfg, name, seed=i)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            sims.append(result.t_s[-1] + cfg.maneuver.dt_s)
            estimating.append(result.extra['estimator_time_s'])
        chunked, cpu, sim_s, est_s = (statistics.median(v)
                                      for v in (walls, cpus, sims, estimating))
        t0 = time.perf_counter()
        simulate(cfg, name, seed=0, max_chunk_samples=1)
        per_sample = time.perf_counter() - t0
        print(f'speed {name:9s}: {sim_s:.2f} s simulated in {chunked * 1e3:.1f} ms wall '
              f'({cpu * 1e3:.1f} ms CPU) = {sim_s / chunked:.0f}x real time (sample by sample: '
              f'{per_sample * 1e3:.0f} ms, {sim_s / per_sample:.0f}x; chunking gains '
              f'{per_sample / chunked:.0f}x)')
        if est_s > 0.0:
            # The estimator's windows alone, against what 1000x real time would allow.
            print(f'speed {name:9s}: of which the estimator {est_s * 1e3:.1f} ms (wall, its '
                  f'windows summed); 1000x real time would leave {sim_s:.1f} ms for all of it')
    print('load average at the end ' + '/'.join(f'{x:.2f}' for x in os.getloadavg()))


if __name__ == '__main__':
    main()
