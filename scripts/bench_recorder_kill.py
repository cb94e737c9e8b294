"""How much a recorder killed with SIGKILL loses: real-time ADL bringups at 1 kHz, the
recorder killed at a random moment of each maneuver, the file recovered.

The loss of one kill is the plant's time at the kill (real-time mode stamps samples with the
wall clock) minus the last recovered stamp of the plant's streams (``daq/raw``,
``ground_truth/joint_states``): everything the plant had produced and the file lacks,
transport lag included. Also shown: the kill time minus the last recovered log time (what the
recorder had received and lost), and the lag of the last recovered stamp of the downstream
streams (``sensors/joint_states``, ``driver/plan_events``; these also lag by their nodes' own
delay on a loaded machine). Prints min / median / max over the kills and one JSON line.

    AMENT_PREFIX_PATH=$VIRTUAL_ENV ROS_DOMAIN_ID=53 python scripts/bench_recorder_kill.py \
        --kills 5 [--flush-period-s 0.1]
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from adl_slew.graph.bringup import node_pids, ros_environment
from adl_slew.recording.mcap_files import read_recording, recover_file

STREAMS = ('daq', 'ground_truth', 'measurement', 'command')
PLANT_STREAMS = ('daq', 'ground_truth')


def recorder_pid(domain_id: int) -> int | None:
    """PID of the recorder node process on ``domain_id`` (by command line and environment)."""
    pids = node_pids(domain_id, 'recorder')
    return pids[0] if pids else None


def one_kill(work: Path, domain_id: int, delay_s: float, params: list) -> dict:
    """One real-time bringup, the recorder killed ``delay_s`` after the maneuver started."""
    path, logs = work / 'killed.mcap', work / 'logs'
    env = ros_environment(domain_id=domain_id)
    extra = [a for p in params for a in ('--params-file', str(p))]
    proc = subprocess.Popen([sys.executable, '-m', 'adl_slew.graph.bringup', '--controller', 'adl',
                             '--mode', 'realtime', '--record', str(path), '--keep-logs',
                             str(logs), *extra],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    try:
        log = logs / 'adl_controller.log'
        while not (log.is_file() and 'maneuver started' in log.read_text()):
            if proc.poll() is not None:
                raise RuntimeError(f'bringup ended early: {proc.communicate()[1]}')
            time.sleep(0.02)
        time.sleep(delay_s)
        pid = recorder_pid(domain_id)
        kill_ns = time.time_ns()
        os.kill(pid, signal.SIGKILL)
        proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    repaired = work / 'repaired.mcap'
    recovered = recover_file(path, repaired).messages
    rec = read_recording(repaired)
    lost = {name: (kill_ns - int(getattr(rec, name)['stamp_ns'].max())) / 1e9
            if getattr(rec, name)['stamp_ns'].size else None for name in STREAMS}
    with open(repaired, 'rb') as stream:
        last_log = max(m.log_time for _, _, m in make_reader(stream).iter_messages())
    return {'delay_s': delay_s, 'recovered_messages': recovered,
            'file_bytes': path.stat().st_size, 'lost_s': lost,
            'plant_lost_s': max(lost[name] for name in PLANT_STREAMS),
            'log_lost_s': (kill_ns - last_log) / 1e9}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--kills', type=int, default=5)
    parser.add_argument('--flush-period-s', type=float, default=None,
                        help="the recorder's flush_period_s (default: config/testbed.yaml)")
    parser.add_argument('--seed', type=int, default=0, help='seed of the kill moments')
    args = parser.parse_args(argv)
    domain_id = int(os.environ.get('ROS_DOMAIN_ID', '0'))
    rng = random.Random(args.seed)
    results = []
    with tempfile.TemporaryDirectory(prefix='bench_kill_') as tmp:
        params = []
        if args.flush_period_s is not None:
            params.append(Path(tmp) / 'flush.yaml')
            params[0].write_text('/**/recorder:\n  ros__parameters:\n'
                                 f'    flush_period_s: {args.flush_period_s!r}\n')
        for i in range(args.kills):
            work = Path(tmp) / f'kill{i}'
            work.mkdir()
            result = one_kill(work, domain_id, rng.uniform(0.3, 2.0), params)
            results.append(result)
            streams = ', '.join(f'{k} {"-" if v is None else f"{1e3 * v:.0f}"}'
                                for k, v in result['lost_s'].items())
            print(f'kill {i}: {result["delay_s"]:.2f} s into the maneuver: plant time lost '
                  f'{1e3 * result["plant_lost_s"]:.0f} ms, received and lost '
                  f'{1e3 * result["log_lost_s"]:.0f} ms (last stamps [ms]: {streams})',
                  flush=True)
    for key, what in (('plant_lost_s', 'plant time lost'),
                      ('log_lost_s', 'received and lost')):
        ms = 1e3 * np.array([r[key] for r in results])
        print(f'{what} over {len(results)} kills [ms]: min {ms.min():.0f}, median '
              f'{np.median(ms):.0f}, max {ms.max():.0f}')
    print(json.dumps({'flush_period_s': args.flush_period_s, 'kills': results}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
