"""Benchmark of ADL and the shapers on plants that are not the model: figures and a plot.

Scenario: Table 1 model, 60 deg, 1 kHz, default sensor noise; the simulated plant differs by
one or two of the mismatches of ``PlantParams.with_changes`` (EI x 0.6..1.4, a tip mass of
0..10 g, hub inertia x 0.8..1.2, beam mass x 0.9..1.1, modal damping 0..2 %, a few
combinations), ``--seeds`` seeds per case (default 20). Prints, per case and controller, the
worst over seeds of max root moment / allowable, residual / allowable and maneuver time /
bang-bang (same plant and seed; also against the plant's own bang-bang, the time-optimal
rigid slew designed on the plant's true inertia), and the counts of the ``model_mismatch``,
``limit_exceeded``, ``limit_unverified`` and ``residual_exceeded`` flags; per controller,
what the limit monitor made of the runs over the allowable level (flagged
``limit_exceeded``, flagged ``limit_unverified``, unflagged and the worst of those) and of
the runs within it that it warned ``limit_unverified`` (and the lowest of them), and the
same for the residual check (runs whose true residual is over
``controller.residual_tolerance_ratio``, flagged ``residual_exceeded`` or not, and those
within it flagged); then the speed of one ADL and one
bang-bang maneuver as a multiple of real time (median of 20, same run). Writes
``mismatch.json`` (the per-case summary, the limit monitor's counts under ``silent``, the
residual check's under ``residual``, the speed) and ``mismatch.png`` (max moment and
residual vs each mismatch, worst over seeds) to ``--out``.

    python scripts/bench_mismatch.py [--seeds N] [--processes 2] [--out DIR]
"""
import argparse
import dataclasses
import json
import multiprocessing
import os
import statistics
import time
from pathlib import Path

from adl_slew.core.guards import LIMIT_FLAG, RESIDUAL_FLAG, UNVERIFIED_FLAG
from adl_slew.core.params import load_config
from adl_slew.core.simulate import simulate
from adl_slew.tools.runs import paper_variant

CONTROLLERS = ('adl', 'adl_paper', 'dl', 'zv', 'zvd', 'ei')
#: (family, value shown on the plot's axis, with_changes keywords); the first family of a
#: combination is the one it is listed under.
EI_SCALES = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4)
CASES = ([('ei_scale', s, {'ei_scale': s}) for s in EI_SCALES]
         + [('tip_mass_g', m, {'tip_mass_kg': m / 1e3}) for m in (1.0, 2.0, 5.0, 10.0)]
         + [('hub_inertia_scale', s, {'hub_inertia_scale': s}) for s in (0.8, 0.9, 1.1, 1.2)]
         + [('beam_mass_scale', s, {'beam_mass_scale': s}) for s in (0.9, 0.95, 1.05, 1.1)]
         + [('damping_pct', z, {'damping_ratio': z / 100}) for z in (0.5, 1.0, 2.0)]
         + [('combination', 1, {'ei_scale': 1.2, 'tip_mass_kg': 0.002, 'damping_ratio': 0.01}),
            ('combination', 2, {'ei_scale': 0.8, 'hub_inertia_scale': 1.1,
                                'beam_mass_scale': 1.05}),
            ('combination', 3, {'tip_mass_kg': 0.005, 'tip_inertia_kg_m2': 2e-6,
                                'damping_ratio': 0.005})])


def _run(job):
    """One (case, seed): bang-bang and every controller on the same plant and seed."""
    index, seed = job
    cfg = load_config()
    _, _, changes = CASES[index]
    plant = cfg.plant.with_changes(**changes)
    bb = simulate(cfg, 'bang_bang', plant=plant, seed=seed)
    # The plant's own time-optimal rigid slew (bang-bang designed on its true inertia): the
    # model's bang-bang does not end at 60 deg on a plant of another inertia (hub x 1.2:
    # 8.9 deg short), so its time is no measure of what the plant allows.
    own = simulate(dataclasses.replace(cfg, plant=plant), 'bang_bang', plant=plant, seed=seed)
    rows = []
    for name in CONTROLLERS:
        if name == 'adl_paper':
            r = simulate(paper_variant(cfg), 'adl', 'etfe', plant=plant, seed=seed)
        else:
            r = simulate(cfg, name, plant=plant, seed=seed)
        m = r.metrics
        rows.append({'case': index, 'seed': seed, 'run': name,
                     'max_ratio': m.max_root_moment_ratio, 'residual_ratio': m.residual_ratio,
                     'time_ratio': m.maneuver_time_s / bb.metrics.maneuver_time_s,
                     'time_ratio_plant': m.maneuver_time_s / own.metrics.maneuver_time_s,
                     'flags': list(r.status.flags)})
    return rows


def _speed(cfg, name: str, reps: int = 20) -> tuple[float, float]:
    """Median wall time of one maneuver [s] and the simulated duration [s]."""
    simulate(cfg, name, seed=0)
    walls = []
    for seed in range(reps):
        t0 = time.perf_counter()
        result = simulate(cfg, name, seed=seed)
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls), result.t_s[-1] + cfg.maneuver.dt_s


def _plot(path: Path, summary: list) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    families = [f for f in dict.fromkeys(c[0] for c in CASES) if f != 'combination']
    # The model plant (EI x 1) is every family's nominal point.
    nominal = {'tip_mass_g': 0.0, 'hub_inertia_scale': 1.0, 'beam_mass_scale': 1.0,
               'damping_pct': 0.0}
    summary = summary + [dict(s, family=f, value=v) for s in summary
                         if s['family'] == 'ei_scale' and s['value'] == 1.0
                         for f, v in nominal.items()]
    fig, axes = plt.subplots(2, len(families), figsize=(3.2 * len(families), 6.4),
                             sharey='row')
    for col, family in enumerate(families):
        for name in CONTROLLERS:
            rows = sorted((s for s in summary if s['family'] == family and s['run'] == name),
                          key=lambda s: s['value'])
            x = [s['value'] for s in rows]
            axes[0, col].plot(x, [s['max_ratio'] for s in rows], marker='o', ms=3, label=name)
            axes[1, col].plot(x, [s['residual_ratio'] for s in rows], marker='o', ms=3)
        axes[0, col].axhline(1.0, color='k', ls='--', lw=1)
        axes[1, col].axhline(0.05, color='k', ls='--', lw=1)
        axes[1, col].set_yscale('log')
        axes[1, col].set_xlabel(family)
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel('max root moment / allowable')
    axes[1, 0].set_ylabel('residual / allowable')
    axes[0, 0].legend(fontsize=7)
    fig.suptitle('Plant is not the model (worst over seeds; model: Table 1)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, default=20)
    parser.add_argument('--processes', type=int, default=2)
    parser.add_argument('--out', default='out/mismatch')
    args = parser.parse_args()
    jobs = [(i, seed) for i in range(len(CASES)) for seed in range(args.seeds)]
    t0 = time.perf_counter()
    with multiprocessing.Pool(args.processes) as pool:
        rows = [row for part in pool.map(_run, jobs, chunksize=4) for row in part]
    wall = time.perf_counter() - t0
    print(f'scenario: Table 1 model, 1 kHz, default noise, {args.seeds} seeds per case, '
          f'{len(jobs) * (len(CONTROLLERS) + 1)} maneuvers in {wall:.0f} s on '
          f'{args.processes} processes (load average {os.getloadavg()[0]:.2f})')
    print(f'{"case":44s} {"run":9s} {"max/allow":>9s} {"resid/allow":>11s} {"time/BB":>7s} '
          f'{"time/BBp":>8s} {"mismatch":>8s} {"exceeded":>8s} {"unverif":>7s} '
          f'{"residual":>8s}   (BB: the '
          'model\'s bang-bang, BBp: the plant\'s own)')
    summary = []
    for i, (family, value, changes) in enumerate(CASES):
        label = ', '.join(f'{k}={v:g}' for k, v in changes.items())
        for name in CONTROLLERS:
            sel = [r for r in rows if r['case'] == i and r['run'] == name]
            s = {'family': family, 'value': value, 'changes': changes, 'run': name,
                 'max_ratio': max(r['max_ratio'] for r in sel),
                 'residual_ratio': max(r['residual_ratio'] for r in sel),
                 'time_ratio': max(r['time_ratio'] for r in sel),
                 'time_ratio_plant': max(r['time_ratio_plant'] for r in sel),
                 'model_mismatch': sum('model_mismatch' in r['flags'] for r in sel),
                 'limit_exceeded': sum(LIMIT_FLAG in r['flags'] for r in sel),
                 'limit_unverified': sum(UNVERIFIED_FLAG in r['flags'] for r in sel),
                 'residual_exceeded': sum(RESIDUAL_FLAG in r['flags'] for r in sel),
                 'seeds': len(sel)}
            summary.append(s)
            print(f'{label:44s} {name:9s} {s["max_ratio"]:9.3f} {s["residual_ratio"]:11.3f} '
                  f'{s["time_ratio"]:7.3f} {s["time_ratio_plant"]:8.3f} {s["model_mismatch"]:8d} '
                  f'{s["limit_exceeded"]:8d} {s["limit_unverified"]:7d} '
                  f'{s["residual_exceeded"]:8d}')
    adl = [s for s in summary if s['run'] == 'adl']
    held = [s for s in adl if s['max_ratio'] <= 1.0 and s['residual_ratio'] <= 0.05]
    print(f'\nADL holds max <= 1.00 and residual <= 5 % in {len(held)} of {len(adl)} cases; '
          f'worst time / bang-bang {max(s["time_ratio"] for s in adl):.3f}')
    for key, what in (('time_ratio', 'the model\'s bang-bang'),
                      ('time_ratio_plant', 'the plant\'s own bang-bang')):
        fast = [s for s in held if s[key] <= 1.25]
        print(f'  and time <= 1.25x {what} too in {len(fast)} of {len(adl)}; time <= 1.25x in '
              f'{sum(s[key] <= 1.25 for s in adl)} of {len(adl)} cases')
    for s in adl:
        if s not in held:
            flagged = (s['model_mismatch'] + s['limit_exceeded'] + s['limit_unverified']
                       + s['residual_exceeded'])
            print(f'  not held: {s["changes"]}: max {s["max_ratio"]:.3f}, residual '
                  f'{s["residual_ratio"]:.3f}, flagged runs model_mismatch '
                  f'{s["model_mismatch"]}/{s["seeds"]}, limit_exceeded '
                  f'{s["limit_exceeded"]}/{s["seeds"]}, limit_unverified '
                  f'{s["limit_unverified"]}/{s["seeds"]}, residual_exceeded '
                  f'{s["residual_exceeded"]}/{s["seeds"]}' + ('' if flagged else ' (UNFLAGGED)'))
    # What the limit monitor makes of the runs, per controller: those over the allowable
    # level (ground truth) flagged limit_exceeded, limit_unverified or not at all, and those
    # within it warned limit_unverified.
    silent = {}
    for name in CONTROLLERS:
        mine = [r for r in rows if r['run'] == name]
        over = [r for r in mine if r['max_ratio'] > 1.0]
        exceeded = sum(LIMIT_FLAG in r['flags'] for r in over)
        unverified = sum(UNVERIFIED_FLAG in r['flags'] for r in over)
        quiet = [r['max_ratio'] for r in over
                 if LIMIT_FLAG not in r['flags'] and UNVERIFIED_FLAG not in r['flags']]
        warned = [r['max_ratio'] for r in mine
                  if r['max_ratio'] <= 1.0 and UNVERIFIED_FLAG in r['flags']]
        silent[name] = {'over': len(over), 'limit_exceeded': exceeded,
                        'limit_unverified': unverified, 'unflagged': len(quiet),
                        'worst_unflagged_max_ratio': max(quiet, default=None),
                        'held_unverified': len(warned),
                        'lowest_held_unverified_max_ratio': min(warned, default=None)}
        print(f'limit monitor, {name:9s}: {len(over)} of {len(jobs)} runs over the allowable '
              f'level, {exceeded} flagged limit_exceeded, {unverified} limit_unverified; '
              'unflagged ' + (f'{len(quiet)}, the worst {max(quiet):.3f}x' if quiet else 'none')
              + f'; within it {len(mine) - len(over)}, warned limit_unverified '
              + (f'{len(warned)}, the lowest {min(warned):.3f}x' if warned else 'none'))
    # The residual check, per controller: runs whose true residual is over the tolerance,
    # flagged residual_exceeded or not; runs within it flagged.
    tolerance = load_config().controller.residual_tolerance_ratio
    residual = {}
    for name in CONTROLLERS:
        mine = [r for r in rows if r['run'] == name]
        over = [r['residual_ratio'] for r in mine if r['residual_ratio'] > tolerance]
        missed = [r['residual_ratio'] for r in mine
                  if r['residual_ratio'] > tolerance and RESIDUAL_FLAG not in r['flags']]
        false = [r['residual_ratio'] for r in mine
                 if r['residual_ratio'] <= tolerance and RESIDUAL_FLAG in r['flags']]
        residual[name] = {'over': len(over), 'unflagged': len(missed),
                          'worst_unflagged_residual_ratio': max(missed, default=None),
                          'within_flagged': len(false),
                          'lowest_within_flagged_residual_ratio': min(false, default=None)}
        print(f'residual check, {name:9s}: {len(over)} runs over {tolerance:g}, '
              f'{len(over) - len(missed)} flagged residual_exceeded, unflagged '
              + (f'{len(missed)}, the worst {max(missed):.3f}' if missed else 'none')
              + f'; within it {len(mine) - len(over)}, flagged '
              + (f'{len(false)}, the lowest {min(false):.3f}' if false else 'none'))
    cfg = load_config()
    speeds = {name: _speed(cfg, name) for name in ('bang_bang', 'adl')}
    for name, (median_s, sim_s) in speeds.items():
        print(f'speed {name:9s}: {sim_s:.2f} s simulated, median of 20 {median_s * 1e3:.1f} ms '
              f'= {sim_s / median_s:.0f}x real time')
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    speed = {name: {'median_wall_s': m, 'simulated_s': d} for name, (m, d) in speeds.items()}
    (out / 'mismatch.json').write_text(json.dumps(
        {'summary': summary, 'silent': silent, 'residual': residual, 'speed': speed},
        indent=1))
    _plot(out / 'mismatch.png', summary)
    print(f'wrote {out / "mismatch.json"} and {out / "mismatch.png"}')


if __name__ == '__main__':
    main()
