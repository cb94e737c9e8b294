"""``adl-slew sweep``: its options and the command (no ROS).

The sweep itself is :mod:`adl_slew.tools.sweep`; where its tasks run,
:mod:`adl_slew.tools.backends`; its results file, :mod:`adl_slew.tools.sweep_file`.
"""
from __future__ import annotations

import sys
from pathlib import Path

from adl_slew.core.params import load_config
from adl_slew.tools.plant_grid import plant_parameters
from adl_slew.tools.runs import RUN_LABELS, default_runs
from adl_slew.tools.sweep import EI_SCALES, SweepSpec, bag_name, run_sweep


def add_arguments(p) -> None:
    """The sweep's own options on its argparse (sub)parser ``p``."""
    p.add_argument('--seeds', type=int, default=5, help='noise seeds 0..N-1 per plant')
    p.add_argument('--vary', action='append', metavar='NAME=VALUES',
                   help='a plant mismatch to sweep (repeat for the grid product): NAME a '
                   f'keyword of PlantParams.with_changes ({", ".join(plant_parameters())}), '
                   'VALUES a comma list or start:stop:step (default ei_scale=0.6:1.4:0.1)')
    p.add_argument('--runs', metavar='LABEL,...',
                   help='only these of the comparison set (default all: '
                   + ','.join(RUN_LABELS) + ')')
    p.add_argument('--workers', type=int, default=None,
                   help='local worker processes (default every core; 1: serial, here)')
    p.add_argument('--scheduler', metavar='ADDRESS',
                   help='run on the Dask cluster of this scheduler (e.g. tcp://127.0.0.1:8786)')
    p.add_argument('--out', metavar='DIR', help='directory for sweep.jsonl (rows as they '
                   'arrive, after a header line with the sweep) and sweep.png')
    p.add_argument('--resume', action='store_true',
                   help='continue the sweep in --out DIR: run only the runs not in it')
    p.add_argument('--overwrite', action='store_true', help='replace existing output files')
    p.add_argument('--progress', action='store_true', help='show progress even if not a tty')
    p.add_argument('--record', metavar='DIR', help='write every run as an MCAP bag '
                   '<run>_ei<scale>_seed<seed>.mcap (other mismatches: <run>_<name><value>..'
                   '._seed<seed>.mcap) in DIR, by the worker that ran it (for adl-slew compare)')


def _select_runs(runs, text: str | None) -> list:
    if text is None:
        return runs
    labels = [label for label, *_ in runs]
    chosen = [t.strip() for t in text.split(',')]
    for label in chosen:
        if label not in labels:
            raise ValueError(f'--runs: unknown run {label!r} (allowed: {", ".join(labels)})')
    return [r for r in runs if r[0] in chosen]


def _check_outputs(args, spec: SweepSpec, record: Path | None, results_name: str) -> None:
    """Refuse outputs that exist unless ``--resume`` or ``--overwrite`` says what to do."""
    if args.resume and not args.out:
        raise ValueError('--resume needs --out DIR (the directory of the sweep to continue)')
    if args.overwrite or args.resume:
        return
    for name in (results_name, 'sweep.png'):
        if args.out and (Path(args.out) / name).exists():
            raise ValueError(f'output {str(Path(args.out) / name)!r} exists (allowed: '
                             '--resume to continue its sweep, --overwrite to replace it)')
    if record is not None:
        for task in spec.tasks():
            for index in task.runs:
                label = spec.controllers[index % len(spec.controllers)][0]
                bag = record / bag_name(label, dict(task.point), task.seed)
                if bag.exists():
                    raise ValueError(f'output {str(bag)!r} exists (allowed: --overwrite to '
                                     'replace the recordings, --resume to continue)')


def cmd_sweep(args) -> int:
    """Every controller over a grid of plant mismatches and seeds, on the chosen backend."""
    from adl_slew.tools.backends import make_backend
    from adl_slew.tools.plant_grid import parse_vary
    from adl_slew.tools.progress import ProgressBar
    from adl_slew.tools.sweep_file import RESULTS_NAME, ResultsFile
    from adl_slew.tools.sweep_report import plot_sweep, print_sweep

    cfg = load_config(args.config)
    if args.seeds < 1:
        raise ValueError(f'--seeds = {args.seeds} is out of range; allowed range [1, inf)')
    vary = parse_vary(args.vary, cfg.plant) if args.vary else {'ei_scale': EI_SCALES}
    # Absolute, so that workers with another working directory write to the same place.
    record = Path(args.record).resolve() if args.record else None
    spec = SweepSpec(cfg=cfg, controllers=tuple(_select_runs(default_runs(cfg), args.runs)),
                     seeds=tuple(range(args.seeds)), vary=vary,
                     record=None if record is None else str(record))
    _check_outputs(args, spec, record, RESULTS_NAME)
    out = Path(args.out) if args.out else None
    backend = make_backend(args.workers, args.scheduler)
    where = f'backend {backend.name} ({backend.workers} worker(s))'
    results = bar = None
    try:
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            results = ResultsFile(out / RESULTS_NAME, spec, resume=args.resume,
                                  overwrite=args.overwrite)
        done = results.done if results else {}
        if record is not None:
            record.mkdir(parents=True, exist_ok=True)
        if sys.stderr.isatty() or args.progress:
            bar = ProgressBar(initial=len(done))
        rows = run_sweep(spec, backend, done=done, progress=bar,
                         on_rows=results.write if results else None)
    except KeyboardInterrupt:
        if bar:
            bar.close()
        kept = f'{results.count} of {spec.total_runs} runs' if results else 'nothing'
        print(f'adl-slew sweep: interrupted; {kept} kept'
              + (f' in {results.path} (the same command with --resume finishes it)'
                 if results else ' (give --out DIR to keep runs as they finish)'),
              file=sys.stderr)
        return 130
    finally:
        backend.close()
        if results:
            results.close()
    print(f'sweep: {len(rows)} runs ({len(done)} from the file), {where}')
    print_sweep(rows, list(vary))
    if results:
        plot_sweep(out / 'sweep.png', rows, list(vary))
        print(f'wrote {results.path} and {out / "sweep.png"}')
    if record is not None:
        print(f'recorded {len(rows)} runs in {record} (adl-slew compare {record} --out DIR)')
    return 0
