"""``adl-slew demo``: every run of the comparison set through the ROS 2 graph, then compare.

For each run of :data:`adl_slew.tools.runs.RUNS` (every controller, the paper's ADL as
printed and ours) one ``adl-slew bringup`` records the maneuver to ``OUT/<label>.mcap`` and
prints its live summary to ``OUT/<label>.json``; ``adl-slew compare`` then builds Table 2 and
the figures from the recordings in ``OUT``. Arguments after ``--`` go to every bringup (e.g.
``-- --mode realtime``).

A run that exceeded its limit (bringup exit status 3) is part of the comparison: the
baselines do. A disturbed run (status 4) is compared too, and named; the demo then ends with
status 4. Any other failing bringup ends the demo with its status at once.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from adl_slew.tools.runs import RUNS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='adl-slew demo', description=__doc__.split('\n')[0])
    parser.add_argument('--out', default='out/demo', help='output directory (default %(default)s)')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace the recordings and figures of an earlier demo in OUT')
    parser.add_argument('--only', nargs='+', metavar='LABEL',
                        choices=[run.label for run in RUNS], help='run only these')
    parser.add_argument('bringup_args', nargs=argparse.REMAINDER,
                        help='after --: arguments for every bringup')
    return parser


def main(argv=None) -> int:
    """Entry point of ``adl-slew demo``; the exit status of the first failing step, else 4 if a
    run was disturbed, else 0."""
    from adl_slew.graph.outcome import DISTURBED, LIMIT_EXCEEDED

    args = build_parser().parse_args(argv)
    extra = [a for a in args.bringup_args if a != '--']
    overwrite = ['--overwrite'] if args.overwrite else []
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [run for run in RUNS if not args.only or run.label in args.only]
    disturbed = []
    for run in runs:
        argv_run = (run.bringup_arguments() + ['--record', str(out / f'{run.label}.mcap'),
                                               '--json'] + overwrite + extra)
        print(f'== {run.label}: adl-slew bringup {" ".join(argv_run)}', flush=True)
        with open(out / f'{run.label}.json', 'w') as summary:
            status = subprocess.run([sys.executable, '-m', 'adl_slew.graph.bringup', *argv_run],
                                    stdout=summary).returncode
        if status == DISTURBED:
            disturbed.append(run.label)
        elif status not in (0, LIMIT_EXCEEDED):
            print(f'adl-slew demo: bringup of {run.label} exited with status {status}',
                  file=sys.stderr)
            return status
    from adl_slew.tools import compare

    status = compare.main([str(out / f'{run.label}.mcap') for run in runs]
                          + ['--out', str(out)] + overwrite)
    if status == 0 and disturbed:
        print(f'adl-slew demo: disturbed runs (bringup exit status {DISTURBED}): '
              f'{", ".join(disturbed)}', file=sys.stderr)
        return DISTURBED
    return status


if __name__ == '__main__':
    sys.exit(main())
