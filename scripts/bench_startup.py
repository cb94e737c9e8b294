#!/usr/bin/env python3
"""Start-up time of the package: imports and one offline command, each in a fresh process.

Times, in fresh interpreter processes (median of ``--repeat``): ``import numpy`` (the floor:
every process of the package pays it), ``import adl_slew.contract`` (what every node imports
beside rclpy), ``import adl_slew.tools.cli`` (what every ``adl-slew`` command imports) and
``adl-slew simulate --json`` end to end (import, one ADL maneuver, JSON out). Wall time and
the child's CPU time (user + system) are printed, with the ratio of the wall time to the floor
measured in the same run, and the load average (other users of the machine slow any of them).

Each ``--tree`` is a source tree put first on ``PYTHONPATH`` (default: the environment's own
path, i.e. whatever ``import adl_slew`` finds): several trees are measured in the same run,
interleaved, so a before / after comparison sees the same load::

    OPENBLAS_NUM_THREADS=1 python scripts/bench_startup.py [--repeat 5] [--tree DIR ...]
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time

#: Label -> arguments after the interpreter.
CASES = {
    'import numpy': ['-c', 'import numpy'],
    'import adl_slew.contract': ['-c', 'import adl_slew.contract'],
    'import adl_slew.tools.cli': ['-c', 'import adl_slew.tools.cli'],
    'adl-slew simulate --json': ['-c', 'import sys; from adl_slew.tools.cli import main; '
                                 'sys.exit(main(["simulate", "--json"]))'],
}


def load() -> str:
    """Load average (1/5/15 min) as text."""
    return '/'.join(f'{x:.2f}' for x in os.getloadavg())


def timed(argv: list, env: dict) -> tuple[float, float]:
    """(wall, CPU) seconds of one fresh process running ``argv``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # -P: the working directory must not come before PYTHONPATH (it may be another tree).
    subprocess.run([sys.executable, '-P', *argv], env=env, check=True,
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5)
    parser.add_argument('--tree', action='append', default=[],
                        help='source tree to put first on PYTHONPATH (repeatable)')
    args = parser.parse_args()
    trees = args.tree or [None]
    envs = {}
    for tree in trees:
        env = dict(os.environ)
        if tree is not None:
            env['PYTHONPATH'] = os.pathsep.join(
                [os.path.abspath(tree)] + [p for p in [os.environ.get('PYTHONPATH')] if p])
        envs[tree] = env
    print(f'{os.cpu_count()} cores; OPENBLAS_NUM_THREADS='
          f'{os.environ.get("OPENBLAS_NUM_THREADS", "(default)")}; load average {load()}')
    samples = {(tree, case): [] for tree in trees for case in CASES}
    for _ in range(args.repeat):
        for case, argv in CASES.items():
            for tree in trees:
                samples[tree, case].append(timed(argv, envs[tree]))
    for tree in trees:
        print(f'tree {tree or "(PYTHONPATH as set)"}')
        floor = statistics.median(w for w, _ in samples[tree, 'import numpy'])
        for case in CASES:
            wall = statistics.median(w for w, _ in samples[tree, case])
            cpu = statistics.median(c for _, c in samples[tree, case])
            print(f'  {case:26s} wall {wall:6.3f} s  CPU {cpu:6.3f} s  '
                  f'{wall / floor:5.2f}x import numpy')

    def median_wall(tree, case):
        return statistics.median(w for w, _ in samples[tree, case])

    for tree in trees[1:]:
        print(f'{tree} / {trees[0]}, wall: ' + ', '.join(
            f'{case} {median_wall(tree, case) / median_wall(trees[0], case):.2f}'
            for case in CASES))
    print(f'median of {args.repeat}; load average at the end {load()}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
