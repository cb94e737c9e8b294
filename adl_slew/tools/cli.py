"""adl-slew: the command line of the slewing testbed.

The offline commands (modes, feasibility, simulate, table2, sweep) work without ROS: only
numpy, PyYAML and (for plots) matplotlib. The others are delegated to their own modules
(:data:`DELEGATED`), imported only when used, so that the offline ones never import rclpy.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from adl_slew import command
from adl_slew.core import dl
from adl_slew.core.estimators import ESTIMATORS
from adl_slew.core.frequency_equation import free_hub_frequencies
from adl_slew.command import run_command
from adl_slew.core.controllers import CONTROLLERS
from adl_slew.core.params import TestbedConfig, check_estimator_used, load_config
from adl_slew.core.plant import modal_model
from adl_slew.core.simulate import simulate, table_row
from adl_slew.recording.outputs import check_output_dir, check_output_path
from adl_slew.tools import sweep_command
from adl_slew.tools.runs import default_runs, paper_variant

#: The paper's Table 2 (volts at 1 V = allowable), for the side-by-side comparison.
PAPER_TABLE2 = {'bang_bang': (2.9, 1.5), 'dl': (1.8, 0.6), 'adl_paper': (1.4, 0.4)}
#: The runs of ``adl-slew table2``: the paper's three and ours.
PAPER_TABLE2_RUNS = tuple(PAPER_TABLE2) + ('adl',)
#: Subcommands with their own module and parser: name -> (module, one-line help). Each
#: module has ``main(argv) -> int`` taking the arguments after the subcommand's name.
DELEGATED = {
    'bringup': ('adl_slew.graph.bringup', 'run one maneuver on the ROS 2 node graph'),
    'bench': ('adl_slew.graph.bench', 'real-time and lockstep benchmark of the node graph'),
    'replay': ('adl_slew.graph.replay', 'republish a recorded run onto the graph'),
    'estimate': ('adl_slew.recording.offline', 're-run an estimator on a recorded run'),
    'compare': ('adl_slew.tools.compare', "Table 2 and the paper's figures from recorded runs"),
    'bag': ('adl_slew.recording.bag', 'recording tools: bag recover IN OUT, bag info FILE'),
    'faults': ('adl_slew.graph.fault_matrix', 'run the fault matrix through the node graph'),
    'demo': ('adl_slew.tools.demo', 'every controller through the graph, recorded, compared'),
    'driver-check': ('adl_slew.graph.driver_check',
                     'exercise a running driver against the topic contract'),
}


def _config(args) -> TestbedConfig:
    return load_config(args.config)


def _plant(cfg: TestbedConfig, args):
    return cfg.plant.with_changes(**command.plant_changes(args))


def cmd_modes(args) -> int:
    cfg = _config(args)
    model = modal_model(cfg.plant)
    omega = model.flexible_omega_rad_s
    exact = free_hub_frequencies(cfg.plant, min(4, omega.size))
    out = {'omega_rad_s': omega.tolist(), 'ratio_2_1': float(omega[1] / omega[0]),
           'exact_omega_rad_s': exact.tolist(),
           'clamped_omega_rad_s': model.clamped_omega_rad_s.tolist(),
           'rigid_inertia_kg_m2': model.rigid_inertia_kg_m2,
           'static_moment_gain_n_m_per_n_m': float(model.static_moment_gain_n_m_per_n_m.sum())}
    if args.json:
        print(json.dumps(out))
        return 0
    print('flexible modes of the free hub + beam (assumed modes; exact frequency equation)')
    for i, (w, e) in enumerate(zip(omega, exact), start=1):
        print(f'  omega_{i} = {w:10.4f} rad/s   exact {e:10.4f} rad/s   '
              f'({w / 2 / math.pi:.4f} Hz)')
    print(f'  omega_2 / omega_1 = {out["ratio_2_1"]:.4f}  (paper: 6.75, 39.4 rad/s, ratio 5.84)')
    print(f'  total inertia {model.rigid_inertia_kg_m2:.5f} kg m^2, static root moment '
          f'{out["static_moment_gain_n_m_per_n_m"]:.5f} N m per N m of torque')
    return 0


def cmd_feasibility(args) -> int:
    if args.plot:
        check_output_path(args.plot, overwrite=args.overwrite, what='--plot')
    if args.trigger_fraction is None:
        # The trigger the configuration flies with, not a second default.
        args.trigger_fraction = _config(args).controller.trigger_fraction
    low, high = dl.feasible_dl_band(args.ratio, args.trigger_fraction)
    out = {'ratio_2_1': args.ratio, 'dl_min_ratio': low, 'dl_max_ratio': high,
           'feasible': low < high}
    if args.plot:
        _plot_feasibility(args.plot, args.trigger_fraction, args.ratio)
        out['plot'] = args.plot
    if args.json:
        print(json.dumps(out))
    else:
        state = 'feasible' if low < high else 'EMPTY'
        print(f'omega_2/omega_1 = {args.ratio:g}: ADL needs {low:.4f} < DL <= {high:.4f} '
              f'({state}; eq 18 with the torque cap A3 = 2 DL <= 1)')
    return 0


def _plot_feasibility(path: str, trigger_fraction: float, mark_ratio: float) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ratios = np.linspace(1.5, 12.0, 400)
    lows = np.array([dl.feasible_dl_band(r, trigger_fraction)[0] for r in ratios])
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.fill_between(ratios, lows, dl.DL_TORQUE_CAP, where=lows < dl.DL_TORQUE_CAP,
                    color='tab:green', alpha=0.3, label='feasible')
    ax.plot(ratios, 1.25 * (1 - np.cos(np.pi / ratios)) * 0.4 / trigger_fraction,
            'k--', lw=1, label='ETFE bound (eq 18)')
    ax.axhline(trigger_fraction, color='tab:blue', lw=1, label='t* before t2 (DL > 0.4)')
    ax.axhline(dl.DL_TORQUE_CAP, color='tab:red', lw=1, label='torque cap (A3 = 2 DL = 1)')
    ax.axvline(mark_ratio, color='grey', lw=1, ls=':', label=f'ratio {mark_ratio:g}')
    ax.set_xlabel('frequency ratio omega_2 / omega_1 [-]')
    ax.set_ylabel('deflection limit DL [-]')
    ax.set_ylim(0, 1.0)
    ax.set_title('Where ADL can work (Fig. 5 with the torque cap)')
    ax.legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cmd_simulate(args) -> int:
    check_estimator_used(args.controller, args.estimator)
    cfg = _config(args)
    if args.paper:
        cfg = paper_variant(cfg)
    t0 = time.perf_counter()
    result = simulate(cfg, args.controller, args.estimator, plant=_plant(cfg, args),
                      seed=args.seed)
    elapsed = time.perf_counter() - t0
    summary = result.summary()
    summary['wall_time_s'] = elapsed
    if args.json:
        print(json.dumps(summary))
    else:
        _print_runs([result], cfg)
    return 0


def _print_runs(results, cfg, labels=None, bb=None) -> list[dict]:
    gain = cfg.sensors.gauge_gain_v_per_n_m
    head = (f'{"run":14s} {"max [N m]":>10s} {"[V]":>6s} {"%BB":>6s} {"%allow":>7s} '
            f'{"resid [N m]":>11s} {"[V]":>6s} {"%BB":>6s} {"%allow":>7s} {"time [s]":>8s} '
            f'{"err [mrad]":>10s} {"w1 est":>7s}')
    print(head)
    rows = []
    for i, r in enumerate(results):
        row = table_row(r, bb)
        rows.append(row)
        m = r.metrics
        label = labels[i] if labels else r.controller
        est = r.estimate.omega_1_rad_s if r.estimate is not None else float('nan')

        def pct(value):
            return f'{value:6.1f}' if value is not None else '     -'
        print(f'{label:14s} {m.max_root_moment_n_m:10.5f} {m.max_root_moment_n_m * gain:6.2f} '
              f'{pct(row["max_pct_of_bang_bang"])} {row["max_pct_of_allowable"]:7.1f} '
              f'{m.residual_root_moment_n_m:11.5f} {m.residual_root_moment_n_m * gain:6.2f} '
              f'{pct(row["residual_pct_of_bang_bang"])} {row["residual_pct_of_allowable"]:7.1f} '
              f'{m.maneuver_time_s:8.3f} {1e3 * m.final_angle_error_rad:10.2f} {est:7.3f}')
    return rows


def cmd_table2(args) -> int:
    """Bang-bang, DL, the paper's ADL (ETFE) and our ADL on one plant: Table 2 and plots."""
    out = (check_output_dir(args.out, ('table2.json', 'runs.png'), args.overwrite)
           if args.out else None)
    cfg = _config(args)
    plant = _plant(cfg, args)
    runs = [run for run in default_runs(cfg) if run[0] in PAPER_TABLE2_RUNS]
    results = [simulate(c, name, est, plant=plant, seed=args.seed) for _, c, name, est in runs]
    labels = [label for label, *_ in runs]
    print(f'Table 2 (simulated, plant {plant.describe_changes(cfg.plant)}, seed {args.seed}; '
          f'allowable {cfg.controller.allowable_root_moment_n_m:.5f} N m = '
          f'{cfg.controller.allowable_root_moment_n_m * cfg.sensors.gauge_gain_v_per_n_m:.2f} V)')
    rows = _print_runs(results, cfg, labels, bb=results[0])
    print('\nThe paper (experiment):  max [V] (%BB)   residual [V] (%BB)')
    for label, (vmax, vres) in PAPER_TABLE2.items():
        print(f'  {label:12s} {vmax:4.1f} ({100 * vmax / 2.9:5.1f} %)   '
              f'{vres:4.1f} ({100 * vres / 1.5:5.1f} %)')
    if out is not None:
        for row, label in zip(rows, labels):
            row['run'] = label
        (out / 'table2.json').write_text(json.dumps(rows, indent=1))
        _plot_runs(out / 'runs.png', results, labels, cfg)
        print(f'\nwrote {out / "table2.json"} and {out / "runs.png"}')
    return 0


def _plot_runs(path: Path, results, labels, cfg) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True)
    allow = cfg.controller.allowable_root_moment_n_m
    for r, label in zip(results, labels):
        axes[0].plot(r.t_s, r.torque_n_m, label=label, lw=1.2)
        axes[1].plot(r.t_s, r.root_moment_n_m, label=label, lw=1.0)
        axes[2].plot(r.t_s, np.degrees(r.hub_angle_rad), label=label, lw=1.2)
    for sign in (1, -1):
        axes[1].axhline(sign * allow, color='k', ls='--', lw=1)
    axes[1].text(0.01, allow * 1.05, 'allowable', fontsize=8)
    axes[2].axhline(cfg.maneuver.slew_angle_deg, color='k', ls=':', lw=1)
    axes[0].set_ylabel('torque [N m]')
    axes[1].set_ylabel('root bending moment [N m]')
    axes[2].set_ylabel('hub angle [deg]')
    axes[2].set_xlabel('time [s]')
    axes[0].legend(loc='upper right', fontsize=8, ncol=2)
    axes[0].set_title('Slew of 60 deg: torque, root moment and angle (cf. Figs 10-18)')
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    parser = command.ArgumentParser(prog='adl-slew', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', required=True)

    def common(p, plant=True):
        p.add_argument('--config', help='parameter YAML (default: config/table1.yaml)')
        if plant:
            command.add_plant_options(p)
            p.add_argument('--seed', type=int, default=0, help='sensor noise seed')

    p = sub.add_parser('modes', help='modal frequencies and their ratio')
    common(p, plant=False)
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_modes)

    p = sub.add_parser('feasibility', help='feasible DL band for a frequency ratio (eq 18)')
    p.add_argument('--ratio', type=float, required=True, help='omega_2 / omega_1 [-]')
    p.add_argument('--trigger-fraction', type=float, default=None,
                   help='trigger fraction of t* (default: the configuration\'s)')
    p.add_argument('--config', help='parameter YAML (default: config/table1.yaml)')
    p.add_argument('--json', action='store_true')
    p.add_argument('--plot', help='write a Fig. 5-like PNG here')
    p.add_argument('--overwrite', action='store_true', help='replace an existing --plot file')
    p.set_defaults(func=cmd_feasibility)

    p = sub.add_parser('simulate', help='simulate one maneuver offline')
    common(p)
    p.add_argument('--controller', choices=CONTROLLERS, default='adl')
    p.add_argument('--estimator', choices=sorted(ESTIMATORS), default=None)
    p.add_argument('--paper', action='store_true',
                   help="the paper's ADL as printed (eq 11, no mode-2 split)")
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('table2', help="bang-bang, DL, the paper's ADL and ours: Table 2")
    common(p)
    p.add_argument('--out', help='directory for table2.json and runs.png')
    p.add_argument('--overwrite', action='store_true',
                   help='replace existing output files (default: refuse)')
    p.set_defaults(func=cmd_table2)

    for name, (_, text) in DELEGATED.items():
        sub.add_parser(name, add_help=False, help=f'{text} (see adl-slew {name} -h)')

    p = sub.add_parser('sweep', help='every controller over plant mismatches (default EI '
                       '0.6..1.4) and seeds, on every local core')
    common(p, plant=False)
    sweep_command.add_arguments(p)
    p.set_defaults(func=sweep_command.cmd_sweep)
    return parser


def main(argv=None) -> int:
    """Entry point of ``adl-slew``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] and argv[0] in DELEGATED:
        import importlib

        module = importlib.import_module(DELEGATED[argv[0]][0])
        return module.main(argv[1:])
    args = build_parser().parse_args(argv)
    return run_command('adl-slew', args.func, args)


if __name__ == '__main__':
    sys.exit(main())
