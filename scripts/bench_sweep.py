#!/usr/bin/env python3
"""Benchmark of the sweep's backends: serial, process pool and a Dask LocalCluster, one run.

The same sweep (every controller of the comparison set x ``--scales`` x ``--seeds`` seeds) runs
serially in this process, on a process pool of ``--workers`` processes and on a LocalCluster
of ``--workers`` single-threaded worker processes bound to 127.0.0.1 (no dashboard); the three
must give identical rows. Prints runs/s of each, pool / serial and cluster / pool, and the
load average around each (other users of the machine slow any of them down).

Every process computes with one BLAS thread (set below before numpy loads, as the pool
workers and Dask's workers do), so the ratios measure the backends, not BLAS threading.
The pool's time includes starting it (as ``adl-slew sweep`` does on each call); the cluster's
does not (a cluster is started once and serves many sweeps): its start is printed apart.

    python scripts/bench_sweep.py [--seeds 20] [--scales 0.8,0.9,1,1.1,1.2] [--workers 2]
                                  [--repeat 1]
"""
import os

for _name in ('OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'OPENBLAS_NUM_THREADS'):
    os.environ.setdefault(_name, '1')

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

from adl_slew.core.params import load_config  # noqa: E402
from adl_slew.tools.backends import DaskBackend, PoolBackend, SerialBackend  # noqa: E402
from adl_slew.tools.plant_grid import parse_values  # noqa: E402
from adl_slew.tools.runs import default_runs  # noqa: E402
from adl_slew.tools.sweep import SweepSpec, run_sweep  # noqa: E402


def load() -> str:
    return '/'.join(f'{x:.2f}' for x in os.getloadavg())


def timed(spec, backend) -> tuple:
    """(rows, seconds, load average before, after)."""
    before = load()
    t0 = time.perf_counter()
    rows = run_sweep(spec, backend)
    return rows, time.perf_counter() - t0, before, load()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, default=20)
    parser.add_argument('--scales', default='0.8,0.9,1,1.1,1.2', help='plant EI scales')
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--repeat', type=int, default=1,
                        help='rounds of serial, pool, cluster (the best of each is compared)')
    args = parser.parse_args()
    from distributed import Client, LocalCluster

    cfg = load_config()
    spec = SweepSpec(cfg=cfg, controllers=tuple(default_runs(cfg)),
                     seeds=tuple(range(args.seeds)),
                     vary={'ei_scale': parse_values('ei_scale', args.scales)})
    print(f'sweep: {len(spec.controllers)} controllers x {len(spec.points)} EI scales x '
          f'{args.seeds} seeds = {spec.total_runs} runs ({len(spec.tasks())} tasks); '
          f'{os.cpu_count()} cores; BLAS threads {os.environ["OPENBLAS_NUM_THREADS"]}; '
          f'load average (1/5/15 min) {load()}')
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                           host='127.0.0.1', dashboard_address=None)
    client = Client(cluster)
    print(f'LocalCluster of {args.workers} workers at {cluster.scheduler_address} started in '
          f'{time.perf_counter() - t0:.1f} s')
    best: dict = {}
    reference = None
    try:
        for round_ in range(1, args.repeat + 1):
            for name, backend in (('serial', SerialBackend()),
                                  (f'pool({args.workers})', PoolBackend(args.workers)),
                                  (f'cluster({args.workers})', DaskBackend(client=client))):
                rows, seconds, before, after = timed(spec, backend)
                text = json.dumps(rows)
                reference = text if reference is None else reference
                same = 'rows = serial' if text == reference else 'ROWS DIFFER FROM SERIAL'
                print(f'round {round_} {name:11s} {seconds:7.2f} s {len(rows) / seconds:7.2f} '
                      f'runs/s   load {before} -> {after}   {same}')
                if text != reference:
                    return 1
                best[name.split('(')[0]] = min(seconds, best.get(name.split('(')[0], seconds))
    finally:
        client.close()
        cluster.close()
    rate = {name: spec.total_runs / seconds for name, seconds in best.items()}
    print(f'best: serial {rate["serial"]:.2f} runs/s, pool {rate["pool"]:.2f} runs/s, cluster '
          f'{rate["cluster"]:.2f} runs/s')
    print(f'pool / serial = {rate["pool"] / rate["serial"]:.2f} (goal >= 1.8); '
          f'cluster / pool = {rate["cluster"] / rate["pool"]:.2f} (goal >= 0.90)')
    print(f'load average at the end {load()}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
